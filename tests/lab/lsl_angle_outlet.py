"""An IMU-like elbow angle outlet, with the reference liblsl (pylsl): publishes the
stream NAME (channels: elbow_angle in degrees, then a second channel in degrees) at
100 Hz for DURATION_S seconds, the angle a slow sine around ANGLE_DEG, and writes every
value it sent, with its timestamp, to OUT.json.

usage: lsl_angle_outlet.py NAME DURATION_S OUT.json
"""
import json
import math
import sys
import time

import pylsl


def main():
    name, duration, out = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    info = pylsl.StreamInfo(name, "MoCap", 2, 100.0, pylsl.cf_double64, name + "-src")
    chans = info.desc().append_child("channels")
    for label in ("wrist_angle", "elbow_angle"):
        c = chans.append_child("channel")
        c.append_child_value("label", label)
        c.append_child_value("unit", "degrees")
        c.append_child_value("type", "JointAngle")
    outlet = pylsl.StreamOutlet(info)
    print("ready", flush=True)
    sent = []
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < duration:
        k += 1
        due = t0 + 0.01 * k
        time.sleep(max(0.0, due - time.monotonic()))
        elbow = 0.4 * math.sin(0.7 * k)
        ts = pylsl.local_clock()
        outlet.push_sample([45.0, elbow], ts)
        sent.append([ts, elbow])
    with open(out, "w") as f:
        json.dump({"sent": sent}, f)


main()
