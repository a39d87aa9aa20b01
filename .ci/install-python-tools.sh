#!/bin/sh
# The independent ScienceMode hosts the client tests drive the emulators with
# (tests/device/sciencemode_clients.rs): pysciencemode (RehaStim2) and science_mode_4 (P24),
# pinned, in a virtual environment under the repository (.ci/venv).
# Idempotent: an existing venv with both packages is kept.
set -eu
cd "$(dirname "$0")/.."
VENV=.ci/venv
if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c "import pysciencemode, science_mode_4" 2>/dev/null; then
    exit 0
fi
if ! python3 -m venv "$VENV" 2>/dev/null; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv >/dev/null
    python3 -m venv "$VENV"
fi
"$VENV/bin/pip" install --quiet --disable-pip-version-check \
    pysciencemode==1.1.5 science_mode_4==0.0.23
