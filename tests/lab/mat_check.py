"""A researcher's first look at a fes-ilc MATLAB export, with scipy: loads FILE.mat with
scipy.io.loadmat and checks that the struct `session` holds the record's samples.csv and
iterations.csv column by column, value for value, and one event per events.jsonl line.
Prints one summary line; exits non-zero saying what differs.

usage: mat_check.py FILE.mat RECORD_DIR
"""
import csv
import json
import math
import sys

import scipy.io


def same(a, b):
    return a == b or (math.isnan(a) and math.isnan(b))


def check_table(struct, path, what):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    names = list(rows[0].keys()) if rows else []
    for name in names:
        got = [float(x) for x in getattr(struct, name).ravel()]
        want = [float(r[name]) if r[name] != "" else math.nan for r in rows]
        if len(got) != len(want):
            sys.exit(f"{what}.{name}: {len(got)} values, the CSV has {len(want)}")
        for i, (g, w) in enumerate(zip(got, want)):
            if not same(g, w):
                sys.exit(f"{what}.{name}[{i}] = {g!r}, the CSV has {w!r}")
    return len(rows), names


def main():
    mat, record = sys.argv[1], sys.argv[2]
    m = scipy.io.loadmat(mat, squeeze_me=True, struct_as_record=False)
    s = m["session"]
    n, cols = check_table(s.samples, f"{record}/samples.csv", "samples")
    it, _ = check_table(s.iterations, f"{record}/iterations.csv", "iterations")
    with open(f"{record}/events.jsonl") as f:
        events = [json.loads(line) for line in f if line.strip()]
    kinds = [str(k) for k in s.events.event.ravel()]
    if kinds != [e["event"] for e in events]:
        sys.exit(f"events: {kinds} != {[e['event'] for e in events]}")
    for i, (cell, e) in enumerate(zip(s.events.json.ravel(), events)):
        if json.loads(str(cell)) != e:
            sys.exit(f"events.json[{i}] = {cell!r}, events.jsonl has {e!r}")
    with open(f"{record}/config.toml") as f:
        subject = next(l for l in f if l.startswith("subject_id")).split("=", 1)[1]
    if str(s.config.subject_id) != subject.strip().strip('"'):
        sys.exit(f"config.subject_id {s.config.subject_id!r} != {subject!r}")
    print(f"ok: {n} samples x {len(cols)} columns, {it} iterations, {len(kinds)} events, "
          f"status {s.status}")


main()
