"""A lab's recorder, with the reference liblsl (pylsl): receives a fes-ilc session's
sample stream NAME and its NAME-markers stream until the session_end marker, and writes
what arrived as JSON: {"samples": [[t, v0, ...], ...], "markers": [[t, text], ...],
"channels": [{label, unit, type}], "desc": {...}}.

usage: lsl_consumer.py NAME OUT.json [TIMEOUT_S]
"""
import json
import math
import sys
import time

import pylsl


def resolve(name, deadline):
    while time.monotonic() < deadline:
        found = pylsl.resolve_byprop("name", name, 1, 0.5)
        if found:
            return found[0]
    sys.exit(f"no LSL stream named {name!r}")


def main():
    name, out = sys.argv[1], sys.argv[2]
    timeout = float(sys.argv[3]) if len(sys.argv) > 3 else 60.0
    deadline = time.monotonic() + timeout
    data = pylsl.StreamInlet(resolve(name, deadline), max_buflen=360)
    marks = pylsl.StreamInlet(resolve(name + "-markers", deadline), max_buflen=360)
    info = data.info(5.0)
    ch = info.desc().child("channels").child("channel")
    channels = []
    while not ch.empty():
        channels.append({k: ch.child_value(k) for k in ("label", "unit", "type")})
        ch = ch.next_sibling()
    desc = {k: info.desc().child_value(k) for k in ("subject_id", "device", "controller")}
    data.open_stream(5.0)
    marks.open_stream(5.0)
    # Ready: the test starts the session only now.
    print("ready", flush=True)
    samples, markers, ended = [], [], None
    while time.monotonic() < deadline:
        chunk, stamps = data.pull_chunk(timeout=0.05)
        # JSON has no NaN (the current of a board that sets its own): null.
        samples += [[t] + [None if math.isnan(x) else x for x in v]
                    for v, t in zip(chunk, stamps)]
        m, mt = marks.pull_chunk(timeout=0.0)
        markers += [[t, v[0]] for v, t in zip(m, mt)]
        if ended is None and any('"session_end"' in x[1] for x in markers):
            ended = time.monotonic()
        if ended is not None and time.monotonic() - ended > 1.0:
            break
    with open(out, "w") as f:
        json.dump({"samples": samples, "markers": markers, "channels": channels,
                   "desc": desc, "format": info.channel_format(),
                   "rate": info.nominal_srate()}, f)


main()
