"""Drive `fes-ilc emulate --protocol sciencemode4` with the public `science_mode_4`
package, as a lab drives a P24: the client's own initialize (stim status, a stop if a
level is left over, device id, version), a command the device does not know, the mid
level (init, a ramp of widths and currents, the keep-alive past the device's 2 s
watchdog, stop) and, on an emulator started with `--inject electrode@S`, the electrode
error. Prints what the client saw, then one line `RESULT {json}`.

    python science_mode_4_client.py PORT STATUS_FILE [--leave-running]

With --leave-running it stops after the ramp and exits with the mid level running, as a
program that crashed would.
"""

import asyncio
import json
import sys
import time

from science_mode_4 import (
    ChannelPoint,
    DeviceP24,
    MidLevelChannelConfiguration,
    Packet,
    ProtocolError,
    ResultAndError,
    SerialPortConnection,
)


def status(path):
    """The emulator's status line as a dict."""
    try:
        with open(path, encoding="utf-8") as f:
            return dict(kv.split("=", 1) for kv in f.read().split())
    except (FileNotFoundError, ValueError):
        return {}


async def wait_status(path, pred, timeout=1.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = status(path)
        if pred(s):
            return s
        await asyncio.sleep(0.005)
    return status(path)


class UnknownCommand(Packet):
    """A command number no ScienceMode 4 device knows."""

    def __init__(self):
        super().__init__()
        self._command = 200

    def __str__(self):
        return f"command 200, nr {self._number}"

    __repr__ = __str__


def pulse(width_us, current_ma):
    """Channel 1 (red), 40 Hz, the biphasic pulse the package's examples use."""
    return [
        MidLevelChannelConfiguration(
            True, 3, 25, [ChannelPoint(width_us, current_ma), ChannelPoint(width_us, -current_ma)]
        )
    ]


async def main():
    port, status_file = sys.argv[1], sys.argv[2]
    leave_running = "--leave-running" in sys.argv[3:]
    out = {}
    conn = SerialPortConnection(port)
    conn.open()
    device = DeviceP24(conn)
    general = device.get_layer_general()
    mid = device.get_layer_mid_level()

    st = await general.get_stim_status()
    out["stim_status_at_start"] = st.stim_status.name
    await device.initialize()
    out["device_id"] = general.device_id
    out["firmware"] = general.firmware_version
    out["sciencemode_version"] = general.science_mode_version
    print(f"client: initialize: id {general.device_id}, firmware {general.firmware_version}, "
          f"ScienceMode {general.science_mode_version}, stim status was {out['stim_status_at_start']}")
    if not leave_running:
        try:
            await general.send_packet_and_wait(UnknownCommand())
            out["unknown_command"] = "acknowledged"
        except ProtocolError as e:
            out["unknown_command"] = str(e)
        print(f"client: command 200: {out['unknown_command']}")

    await mid.init(True)
    followed, ramp = 0, []
    for i in range(30):
        width, current = 100 + 10 * i, 20 + i % 5
        await mid.update(pulse(width, current))
        s = await wait_status(
            status_file,
            lambda s: s.get("pw_us") == str(width) and float(s.get("current_ma", 0)) == current,
        )
        ok = s.get("pw_us") == str(width) and float(s.get("current_ma", 0)) == current
        followed += ok
        ramp.append([width, current, ok])
        await mid.get_current_data()
    out["ramp"] = {"updates": len(ramp), "followed": followed}
    print(f"client: ramp 100-390 us, 20-24 mA: {followed}/{len(ramp)} followed by the device")
    st = await general.get_stim_status()
    out["stim_status_running"] = st.stim_status.name
    out["high_voltage_on"] = st.high_voltage_on
    if leave_running:
        conn.close()
        print("client: exit without Ml_Stop, mid level left running")
        print("RESULT " + json.dumps(out))
        return

    # The keep-alive: Ml_Get_Current_Data every 250 ms for 3 s (device watchdog: 2 s).
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        await mid.get_current_data()
        await asyncio.sleep(0.25)
    s = status(status_file)
    out["after_keep_alive"] = {k: s.get(k) for k in ("stimulating", "watchdog_stops", "pw_us")}
    print(f"client: after 3 s of keep-alive: {out['after_keep_alive']}")

    await mid.stop()
    s = await wait_status(status_file, lambda s: s.get("stimulating") == "0")
    out["after_stop"] = {k: s.get(k) for k in ("stimulating", "last_stop", "stop_frames")}
    out["stim_status_after_stop"] = (await general.get_stim_status()).stim_status.name
    print(f"client: after Ml_Stop: {out['after_stop']}, stim status {out['stim_status_after_stop']}")

    # The emulator raises an electrode error once stimulation has run its --inject time.
    await mid.init(True)
    await mid.update(pulse(300, 24))
    error = None
    end = time.monotonic() + 6.0
    while error is None and time.monotonic() < end:
        data = await mid.get_current_data()
        if data.channel_error[0] != ResultAndError.NO_ERROR:
            error = data.channel_error[0].name
        await asyncio.sleep(0.1)
    out["channel_error"] = error
    try:
        await mid.update(pulse(300, 24))
        out["update_after_error"] = "accepted"
    except ProtocolError as e:
        out["update_after_error"] = str(e)
    print(f"client: channel 1 error {error}; next update: {out['update_after_error']}")
    await mid.stop()
    s = await wait_status(status_file, lambda s: s.get("stimulating") == "0")
    out["final"] = {k: s.get(k) for k in ("stimulating", "last_stop", "bad_frames", "errors_sent")}
    conn.close()
    print("RESULT " + json.dumps(out))


asyncio.run(main())
