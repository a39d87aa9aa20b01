#!/bin/sh
# A simulated six-week programme: 18 sessions of the `southampton` protocol (probe trials
# before and after) on one subject file, then the patient's history and progress chart.
#
#   assets/programme/six-weeks.sh [DIR]        (from the repository root; default DIR
#                                               /tmp/fes-ilc-six-weeks, started afresh)
#
# The simulation runs the whole programme today; each session's subject file names the
# programme day it stands for (`[day_change] day`), which the records and the history
# show as its day of the programme (docs/SUBJECT.md). The simulated person's voluntary
# effort grows with every earlier session in the records (voluntary_recovery_per_session,
# docs/SUBJECT.md — an assumption). As all of it runs on one real day, the profile's
# daily stimulation limit is raised to a day's length: 18 sessions in one real day would
# pass the default 30 minutes (docs/SAFETY.md). Each day
# the electrodes are placed anew: the profile's simulated arm is a copy of the subject file
# with that day's `[day_change]` seed (threshold ±20 %, gain ±25 %, docs/SUBJECT.md), so
# every later session meets a shifted arm and starts with the new-day check;
# `python3 assets/programme/score-day-checks.py DIR/records` scores those checks against
# the true shifts. Profiles, records and models (the pretrained prior, pretrained once
# per DIR, and the profile's model files) all stay under DIR.
set -eu
DIR=${1:-/tmp/fes-ilc-six-weeks}
BIN=${FES_ILC:-target/release/fes-ilc}
rm -rf "$DIR"
mkdir -p "$DIR"
P="$DIR/profiles" R="$DIR/records" M="$DIR/models"
SUBJECT="$DIR/recovering-stroke.toml"
# Session N's placement (seed N) on its programme day: three sessions a week, Monday,
# Wednesday and Friday (days 1, 3, 5, 8, … 40); the records keep the real date they ran on.
place_electrodes() {
    day=$(( ($1 - 1) / 3 * 7 + ($1 - 1) % 3 * 2 + 1 ))
    { cat assets/subjects/voluntary/recovering-stroke.toml
      printf '\n[day_change]\nseed = %d\nday = %d\n' "$1" "$day"; } > "$SUBJECT"
}
place_electrodes 1
"$BIN" --profiles "$P" --models "$M" profile new PROG-1 --arm left --subject "$SUBJECT"
sed -i -e 's/^\[stimulation\]$/[stimulation]\ndaily_limit_s = 86400.0/' \
       -e 's/^\[session\]$/[session]\nprotocol = "southampton"/' "$P/PROG-1.toml"
echo "== session 1"
"$BIN" --profiles "$P" --records "$R" --models "$M" script --unreachable scale assets/programme/first-day.toml
for day in $(seq 2 18); do
    echo "== session $day"
    place_electrodes "$day"
    "$BIN" --profiles "$P" --records "$R" --models "$M" script --unreachable scale assets/programme/day.toml
done
"$BIN" --records "$R" records history PROG-1
"$BIN" --records "$R" records progress PROG-1 --out "$DIR/progress.svg"
"$BIN" --records "$R" records export --profile PROG-1 --out "$DIR/programme.csv"
