"""Drive `fes-ilc emulate --protocol sciencemode2` with the public `pysciencemode`
package, as a lab drives a RehaStim2: connect (the device's Init, the client's InitAck),
InitChannelListMode at 40 Hz, a ramp of widths and currents, a pause longer than the
device's 1.2 s watchdog with the client's own keep-alive, StopChannelListMode and, on
an emulator started with `--inject electrode@S`, the device's StimulationError. Prints
what the client saw, then one line `RESULT {json}`.

    python pysciencemode_client.py PORT STATUS_FILE
"""

import json
import os
import sys
import time

from pysciencemode import Channel, Device, Modes, Rehastim2


def status(path):
    """The emulator's status line as a dict."""
    try:
        with open(path, encoding="utf-8") as f:
            return dict(kv.split("=", 1) for kv in f.read().split())
    except (FileNotFoundError, ValueError):
        return {}


def wait_status(path, pred, timeout=1.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = status(path)
        if pred(s):
            return s
        time.sleep(0.005)
    return status(path)


def main():
    port, status_file = sys.argv[1], sys.argv[2]
    out = {}
    # show_log: the package only notices a StimulationError when it logs.
    stim = Rehastim2(port, show_log=True)
    channel = Channel(
        mode=Modes.SINGLE, no_channel=1, amplitude=20, pulse_width=100,
        name="biceps", device_type=Device.Rehastim2,
    )
    stim.init_channel(stimulation_interval=25, list_channels=[channel])
    s = wait_status(status_file, lambda s: s.get("mode") == "initialised")
    out["after_init"] = s.get("mode")

    followed, n = 0, 0
    for i in range(40):
        width, current = 100 + 5 * i, 20 + i % 5
        channel.set_pulse_width(width)
        channel.set_amplitude(current)
        stim.start_stimulation(upd_list_channels=[channel])
        s = wait_status(
            status_file,
            lambda s: s.get("pw_us") == str(width) and float(s.get("current_ma", 0)) == current,
        )
        n += 1
        followed += s.get("pw_us") == str(width) and float(s.get("current_ma", 0)) == current
    out["ramp"] = {"updates": n, "followed": followed}
    print(f"client: ramp 100-295 us, 20-24 mA: {followed}/{n} followed by the device")

    # No update for 2 s: only the package's own Watchdog keeps the device going.
    time.sleep(2.0)
    s = status(status_file)
    out["after_keep_alive"] = {k: s.get(k) for k in ("stimulating", "watchdog_stops", "pw_us")}
    print(f"client: after 2 s without updates: {out['after_keep_alive']}")

    stim.end_stimulation()
    s = wait_status(status_file, lambda s: s.get("stimulating") == "0")
    out["after_stop"] = {k: s.get(k) for k in ("stimulating", "last_stop", "stop_frames")}
    print(f"client: after StopChannelListMode: {out['after_stop']}")

    # The package's GetStimulationMode: it sends command 10 (0x0A) as 0x5F, without the
    # 0x81 escape, so a device that follows the protocol description does not know it.
    # With its log on the package cannot even send it (it looks 0x5F up among its own
    # command numbers and raises ValueError): send it with the log off.
    stim.show_log = False
    try:
        stim._send_packet("GetStimulationMode")
    except ValueError as e:
        out["get_stimulation_mode_error"] = str(e)
    reply = stim._get_last_ack()
    stim.show_log = True
    out["get_stimulation_mode"] = {"command": reply[6], "data": list(reply[7:-1])}
    print(f"client: GetStimulationMode answered with {out['get_stimulation_mode']}")

    # The emulator raises an electrode error once stimulation has run its --inject time.
    stim.init_channel(stimulation_interval=25, list_channels=[channel])
    error = None
    end = time.monotonic() + 6.0
    while error is None and time.monotonic() < end:
        try:
            channel.set_pulse_width(250)
            channel.set_amplitude(24)
            stim.start_stimulation(upd_list_channels=[channel])
        except RuntimeError as e:
            error = str(e)
        time.sleep(0.05)
    out["stimulation_error"] = error
    s = status(status_file)
    out["final"] = {k: s.get(k) for k in ("stimulating", "last_stop", "bad_frames", "errors_sent")}
    print(f"client: {error}; device {out['final']}")
    print("RESULT " + json.dumps(out), flush=True)
    # The package's threads do not end on an error: leave without waiting for them.
    os._exit(0)


main()
