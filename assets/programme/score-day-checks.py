#!/usr/bin/env python3
"""Score the new-day checks of a simulated programme against the true day change.

    python3 assets/programme/score-day-checks.py DIR/records     (after six-weeks.sh DIR)

Research tooling, not part of fes-ilc. Every session record of a simulated arm keeps
the day's true shift of threshold and gain (`extra.simulated_day_change` in
config.toml, docs/SUBJECT.md); its summary.json keeps the check's decision and
measured shifts (`day_check`, docs/FORMATS.md). The truth a check should find is the
change since its passive reference was set — the arm of the last session that
calibrated or adapted — classed with the check's own bounds (docs/METHOD.md, "A new
day"): reuse within ±4 % threshold and ±10 % gain, calibrate again beyond ±12 % or
±25 %, adapt between. Printed: one row per checked session, the confusion table (rows
the truth, columns the decision) and the mean first-trial RMSE after each decision.
"""
import json
import os
import sys
import tomllib

REUSE_T, REUSE_G, ADAPT_T, ADAPT_G = 0.04, 0.10, 0.12, 0.25
KINDS = ["reuse", "adapt", "recalibrate"]


def sessions(root):
    out = []
    for d in sorted(os.listdir(root)):
        p = os.path.join(root, d)
        if not os.path.isfile(os.path.join(p, "summary.json")):
            continue
        with open(os.path.join(p, "config.toml"), "rb") as f:
            cfg = tomllib.load(f)
        with open(os.path.join(p, "summary.json")) as f:
            s = json.load(f)
        extra = cfg.get("extra", {})
        shift = extra.get("simulated_day_change")
        if shift is None:
            continue
        first = None
        it = os.path.join(p, "iterations.csv")
        if os.path.isfile(it):
            with open(it) as f:
                rows = f.read().splitlines()
            if len(rows) > 1:
                head = rows[0].split(",")
                first = float(rows[1].split(",")[head.index("rmse_deg")])
        out.append((s.get("started", d), d, shift, s.get("day_check"), first))
    return sorted(out)


def cls(t, g):
    if abs(t) <= REUSE_T and abs(g) <= REUSE_G:
        return "reuse"
    if abs(t) > ADAPT_T or abs(g) > ADAPT_G:
        return "recalibrate"
    return "adapt"


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    rows = sessions(sys.argv[1])
    if not rows:
        sys.exit("no records of a simulated arm with a day change")
    ref = rows[0][2]
    conf, rmse = {}, {k: [] for k in KINDS}
    pc = lambda v: "    ?" if v is None else f"{100 * v:+5.0f}"
    print(" #  true thr  true gain  expected     decision     measured thr/gain  RMSE1 (°)")
    for i, (_, _, shift, check, first) in enumerate(rows, 1):
        if check is None or check.get("decision") not in KINDS:
            if check is None:
                ref = shift  # calibrated without a check (the first day)
            continue
        t = (1 + shift["threshold_shift"]) / (1 + ref["threshold_shift"]) - 1
        g = (1 + shift["gain_shift"]) / (1 + ref["gain_shift"]) - 1
        exp, dec = cls(t, g), check["decision"]
        conf[(exp, dec)] = conf.get((exp, dec), 0) + 1
        if first is not None:
            rmse[dec].append(first)
        r1 = "-" if first is None else f"{first:.2f}"
        print(f"{i:2d}  {100 * t:+7.1f}%  {100 * g:+8.1f}%  {exp:12s} {dec:12s}"
              f" {pc(check.get('threshold_shift'))} /{pc(check.get('gain_shift'))} %     {r1}")
        if dec in ("adapt", "recalibrate"):
            ref = shift
    right = sum(conf.get((k, k), 0) for k in KINDS)
    total = sum(conf.values())
    print("\ntrue \\ decided " + "".join(f"{k:>13s}" for k in KINDS))
    for e in KINDS:
        print(f"{e:15s}" + "".join(f"{conf.get((e, k), 0):13d}" for k in KINDS))
    print(f"right: {right}/{total}")
    print("first-trial RMSE: " + ", ".join(
        f"{k} {sum(v) / len(v):.2f}° (n={len(v)})" for k, v in rmse.items() if v))


if __name__ == "__main__":
    main()
