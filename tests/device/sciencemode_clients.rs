//! The independent ScienceMode hosts labs use with the real devices, `pysciencemode`
//! (RehaStim2) and `science_mode_4` (P24), drive `fes-ilc emulate --protocol
//! sciencemode2|sciencemode4` (the scripts in tests/clients/): connect, initialise, a
//! ramp of widths and currents, the keep-alive, stop and an injected device error, each
//! seen by the client as a device would report it. science_mode_4's encoder and decoder
//! check the general-layer golden frames, and `fes-ilc run` takes over a device that
//! such a client left with its mid level running.
//!
//! Needs the Python environment `.ci/venv` with both packages
//! (`.ci/install-python-tools.sh`, or `FES_ILC_PYTHON` naming a Python that has them).
//! The tests are `#[ignore = "needs pysciencemode and science_mode_4"]`: run with
//! `--include-ignored` (as CI does), they fail where the clients are missing.

use crate::common;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fes_ilc::device::sciencemode::sm4_codec::{Decoder, Packet, cmd};
use fes_ilc::device::sciencemode::sm4_general::{
    ExtendedVersion, HighVoltage, StimStatus, StimStatusReply, Version, device_id_payload,
};
use fes_ilc::session::record::SessionRecord;

/// The venv's Python with both clients (a failure where it is missing).
fn python(test: &str) -> PathBuf {
    let py = std::env::var_os("FES_ILC_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/venv/bin/python"));
    let ok = Command::new(&py)
        .args(["-c", "import pysciencemode, science_mode_4"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "{test}: {}: no Python with pysciencemode and science_mode_4 (run .ci/install-python-tools.sh)",
        py.display()
    );
    py
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/clients")
        .join(name)
}

/// `fes-ilc emulate --protocol P` with a status file, in a temporary directory.
struct Emulate {
    child: Child,
    stim: String,
    angle: String,
    status: PathBuf,
    dir: tempfile::TempDir,
}

impl Emulate {
    fn spawn(protocol: &str, extra: &[&str]) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let status = dir.path().join("status");
        let mut child = common::bin()
            .args([
                "emulate",
                "--quiet",
                "--protocol",
                protocol,
                "--status-file",
            ])
            .arg(&status)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let stim = lines.next().unwrap().unwrap();
        let angle = lines.next().unwrap().unwrap();
        // Keep reading the goniometer stream's pty is the host's job; nothing reads
        // stdout any more.
        Self {
            child,
            stim,
            angle,
            status,
            dir,
        }
    }

    fn field(&self, key: &str) -> Option<String> {
        let line = std::fs::read_to_string(&self.status).ok()?;
        line.split_whitespace()
            .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
            .map(str::to_string)
    }
}

impl Drop for Emulate {
    fn drop(&mut self) {
        // SIGTERM: the emulator zeroes its output and exits.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        if common::wait_exit(&mut self.child, Duration::from_secs(5)).is_none() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// Run a client script to completion (at most `limit`); its output is printed (the CI
/// log shows what the client saw) and its `RESULT` line returned.
fn run_client(py: &Path, name: &str, args: &[&str], limit: Duration) -> serde_json::Value {
    let t0 = Instant::now();
    let mut child = Command::new(py)
        .arg(script(name))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let done = common::wait_exit(&mut child, limit);
    let (mut out, mut err) = (String::new(), String::new());
    if done.is_none() {
        let _ = child.kill();
    }
    let _ = child.wait();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    println!(
        "--- {name} {} ({:.1} s)\n{out}--- stderr\n{err}",
        args.join(" "),
        t0.elapsed().as_secs_f64()
    );
    let status = done.unwrap_or_else(|| panic!("{name} did not finish within {limit:?}"));
    assert!(status.success(), "{name} failed ({status}):\n{out}\n{err}");
    let line = out
        .lines()
        .find_map(|l| l.strip_prefix("RESULT "))
        .unwrap_or_else(|| panic!("{name} printed no RESULT line:\n{out}"));
    serde_json::from_str(line).unwrap()
}

#[test]
#[ignore = "needs pysciencemode and science_mode_4"]
fn science_mode_4_drives_the_emulated_rehamove() {
    let py = python("science_mode_4_drives_the_emulated_rehamove");
    let emu = Emulate::spawn("sciencemode4", &["--inject", "electrode@5"]);
    let r = run_client(
        &py,
        "science_mode_4_client.py",
        &[&emu.stim, emu.status.to_str().unwrap()],
        Duration::from_secs(40),
    );
    // Its initialize: stim status, device id, firmware and ScienceMode version.
    assert_eq!(r["stim_status_at_start"], "NO_LEVEL_INITIALIZED", "{r}");
    assert_eq!(r["device_id"], "FESILC-EMU", "{r}");
    assert_eq!(r["firmware"], "0.1.0", "{r}");
    assert_eq!(r["sciencemode_version"], "4.0.0", "{r}");
    // A command the device does not know is answered UnknownCommand, invalid command.
    assert_eq!(
        r["unknown_command"], "Unknown command packet INVALID_CMD_ERROR",
        "{r}"
    );
    // Every width and current of the ramp is what the device generates.
    assert_eq!(r["ramp"]["updates"], 30, "{r}");
    assert_eq!(r["ramp"]["followed"], 30, "{r}");
    assert_eq!(r["stim_status_running"], "MID_LEVEL_RUNNING", "{r}");
    assert_eq!(r["high_voltage_on"], true, "{r}");
    // Ml_Get_Current_Data keeps the device going past its 2 s watchdog.
    assert_eq!(r["after_keep_alive"]["stimulating"], "1", "{r}");
    assert_eq!(r["after_keep_alive"]["watchdog_stops"], "0", "{r}");
    assert_eq!(r["after_stop"]["stimulating"], "0", "{r}");
    assert_eq!(r["after_stop"]["last_stop"], "host", "{r}");
    assert_eq!(r["stim_status_after_stop"], "NO_LEVEL_INITIALIZED", "{r}");
    // The injected electrode error: in the channel states, then refusing the update.
    assert_eq!(r["channel_error"], "ELECTRODE_ERROR", "{r}");
    assert_eq!(
        r["update_after_error"], "Error MidLevelUpdate ELECTRODE_ERROR",
        "{r}"
    );
    assert_eq!(r["final"]["stimulating"], "0", "{r}");
    assert_eq!(r["final"]["bad_frames"], "0", "{r}");
    assert_eq!(emu.field("bad_frames").as_deref(), Some("0"));
}

#[test]
#[ignore = "needs pysciencemode and science_mode_4"]
fn pysciencemode_drives_the_emulated_rehastim2() {
    let py = python("pysciencemode_drives_the_emulated_rehastim2");
    let emu = Emulate::spawn("sciencemode2", &["--inject", "electrode@4"]);
    let r = run_client(
        &py,
        "pysciencemode_client.py",
        &[&emu.stim, emu.status.to_str().unwrap()],
        Duration::from_secs(40),
    );
    assert_eq!(r["after_init"], "initialised", "{r}");
    assert_eq!(r["ramp"]["updates"], 40, "{r}");
    assert_eq!(r["ramp"]["followed"], 40, "{r}");
    // The client's own Watchdog keeps the device going past its 1.2 s watchdog.
    assert_eq!(r["after_keep_alive"]["stimulating"], "1", "{r}");
    assert_eq!(r["after_keep_alive"]["watchdog_stops"], "0", "{r}");
    assert_eq!(r["after_stop"]["stimulating"], "0", "{r}");
    assert_eq!(r["after_stop"]["last_stop"], "host", "{r}");
    // pysciencemode sends GetStimulationMode (10) as 0x5F with no escape: a device that
    // follows the protocol description answers UnknownCommand (3) naming that byte.
    assert_eq!(r["get_stimulation_mode"]["command"], 3, "{r}");
    assert_eq!(
        r["get_stimulation_mode"]["data"],
        serde_json::json!([0x5F]),
        "{r}"
    );
    // The injected electrode error reaches the client as a StimulationError.
    assert_eq!(r["stimulation_error"], "Stimulation error", "{r}");
    assert_eq!(r["final"]["stimulating"], "0", "{r}");
    assert_eq!(r["final"]["last_stop"], "error:electrode", "{r}");
    assert_eq!(r["final"]["bad_frames"], "0", "{r}");
}

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The general layer's golden frames (docs/STIMULATORS.md): the host's requests as
/// science_mode_4 encodes them, and the device's answers as science_mode_4 reads them.
#[test]
#[ignore = "needs pysciencemode and science_mode_4"]
fn general_layer_golden_frames_agree_with_science_mode_4() {
    let py = python("general_layer_golden_frames_agree_with_science_mode_4");
    let requests = [
        (
            1,
            cmd::GET_DEVICE_ID,
            "GetDeviceId",
            "F0 81 55 81 59 81 EF 81 46 04 34 0F",
        ),
        (
            2,
            cmd::GET_EXTENDED_VERSION,
            "GetExtendedVersion",
            "F0 81 55 81 59 81 D4 81 BC 08 44 0F",
        ),
        (
            3,
            cmd::GET_STIM_STATUS,
            "GetStimStatus",
            "F0 81 55 81 59 81 C7 81 A5 0C 3E 0F",
        ),
        (
            4,
            cmd::RESET,
            "Reset",
            "F0 81 55 81 59 81 C1 81 3F 10 3A 0F",
        ),
    ];
    let ext = ExtendedVersion {
        result: 0,
        firmware: Version::new(1, 2, 3),
        sciencemode: Version::new(4, 0, 1),
        hash: 0x1234_ABCD,
        hash_type: 1,
        hash_valid: true,
    };
    let status = StimStatusReply {
        result: 0,
        status: StimStatus::MidLevelRunning,
        high_voltage: HighVoltage::V150,
    };
    let acks = [
        Packet::new(
            1,
            cmd::GET_DEVICE_ID_ACK,
            device_id_payload(0, "FESILC-EMU"),
        ),
        Packet::new(2, cmd::GET_EXTENDED_VERSION_ACK, ext.payload()),
        Packet::new(3, cmd::GET_STIM_STATUS_ACK, status.payload()),
        Packet::new(4, cmd::RESET_ACK, vec![0]),
        Packet::new(5, cmd::UNKNOWN_COMMAND, vec![11]),
        Packet::new(6, cmd::GENERAL_ERROR, vec![1]),
    ];
    for (n, c, _, want) in requests {
        assert_eq!(hex(&Packet::new(n, c, vec![]).encode()), want);
    }
    let ack_hex: Vec<String> = acks.iter().map(|p| hex(&p.encode())).collect();
    let code = format!(
        r#"
import science_mode_4 as s
from science_mode_4.protocol.protocol import Protocol
reqs = [(1, s.PacketGeneralGetDeviceId()), (2, s.PacketGeneralGetExtendedVersion()),
        (3, s.PacketGeneralGetStimStatus()), (4, s.PacketGeneralReset())]
for n, p in reqs:
    p.number = n
    print("REQ", " ".join(f"{{b:02X}}" for b in Protocol.packet_to_bytes(p)))
f = s.PacketFactory()
for h in {ack_hex:?}:
    raw = bytes(int(x, 16) for x in h.split())
    assert Protocol.is_valid_packet_data(raw), h
    command, number, data = Protocol.extract_packet_data(raw)
    a = f.create_packet_with_data(command, number, data)
    if command == 53: print("ACK", number, a.result_error.name, a.device_id)
    elif command == 69: print("ACK", number, a.successful, a.firmware_version, a.science_mode_version, a.firmware_hash, a.hash_type.name, a.is_valid_hash)
    elif command == 63: print("ACK", number, a.successful, a.stim_status.name, a.high_voltage_on)
    else: print("ACK", number, type(a).__name__, a.result_error.name)
"#
    );
    let out = Command::new(&py).args(["-c", &code]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    let reqs: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("REQ "))
        .collect();
    let want: Vec<&str> = requests.iter().map(|r| r.3).collect();
    assert_eq!(
        reqs, want,
        "science_mode_4 encodes the requests as the golden frames"
    );
    let acks_read: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("ACK "))
        .collect();
    assert_eq!(
        acks_read,
        vec![
            "1 NO_ERROR FESILC-EMU",
            "2 True 1.2.3 4.0.1 1234abcd GIT True",
            "3 True MID_LEVEL_RUNNING True",
            "4 PacketGeneralResetAck NO_ERROR",
            "5 PacketGeneralUnknownCommand INVALID_CMD_ERROR",
            "6 PacketGeneralError TRANSFER_ERROR",
        ]
    );
    // And our decoder reads every one of them back.
    for p in acks {
        let mut d = Decoder::new();
        let mut got = vec![];
        d.push(&p.encode(), |r| got.push(r));
        assert_eq!(got, vec![Ok(p)]);
    }
}

/// A science_mode_4 program exits with its mid level running (as one that crashed
/// would); `fes-ilc run --device rehamove:PTY` on the same, still switched-on device
/// finds it, stops it before its own Ml_Init, says so and records it, then runs.
#[test]
#[ignore = "needs pysciencemode and science_mode_4"]
fn run_after_a_client_left_a_mid_level_running_stops_it_then_runs() {
    let py = python("run_after_a_client_left_a_mid_level_running_stops_it_then_runs");
    let _g = common::serial_lock();
    let emu = Emulate::spawn("sciencemode4", &["--stay-plugged"]);
    // Zeroing can refuse a goniometer stream that a loaded machine delays: that is not
    // what this test is about, so such a session is tried again (with a new client).
    for attempt in 1..=3 {
        let r = run_client(
            &py,
            "science_mode_4_client.py",
            &[&emu.stim, emu.status.to_str().unwrap(), "--leave-running"],
            Duration::from_secs(30),
        );
        assert_eq!(r["stim_status_running"], "MID_LEVEL_RUNNING", "{r}");
        let records = emu.dir.path().join(format!("records-{attempt}"));
        let stops_before: u64 = emu.field("stop_frames").unwrap().parse().unwrap();
        let t0 = Instant::now();
        let mut run = common::bin()
            .args(["run", "--subject", "stroke-1", "--controller", "npoilc"])
            .args(["--trajectory", "bell:30:1:0.4", "--trial-s", "2"])
            .args(["--rest-s", "0.5", "--iterations", "1"])
            .arg("--device")
            .arg(format!("rehamove:{}", emu.stim))
            .arg("--angle")
            .arg(format!("serial:{}", emu.angle))
            .args(["--current-ma", "24", "--calibrate", "never"])
            .arg("--model")
            .arg(common::small_model())
            .arg("--record")
            .arg(&records)
            .arg("--json")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let st = common::wait_exit(&mut run, Duration::from_secs(40)).expect("run ends");
        let (out, err) = common::output_of(run);
        let last = out.lines().last().unwrap_or("");
        println!(
            "--- fes-ilc run --device rehamove:PTY ({:.1} s), stderr:\n{err}--- last stdout line:\n{last}",
            t0.elapsed().as_secs_f64()
        );
        if !st.success() && err.contains("sensor zeroing failed") && attempt < 3 {
            continue;
        }
        assert!(st.success(), "{err}");
        assert!(
            err.contains("found mid level running") || err.contains("found mid level initialised"),
            "{err}"
        );
        assert!(
            err.contains("stopped it (Ml_Stop) before starting"),
            "{err}"
        );
        let stops: u64 = emu.field("stop_frames").unwrap().parse().unwrap();
        assert!(stops > stops_before, "Ml_Stop reached the device");
        let rec = SessionRecord::load(&common::only_record(&records)).unwrap();
        let stim = rec.config.extra["stimulation"].as_table().unwrap();
        assert_eq!(stim["device_id"].as_str(), Some("FESILC-EMU"));
        assert_eq!(stim["firmware"].as_str(), Some("0.1.0"));
        assert_eq!(stim["sciencemode_version"].as_str(), Some("4.0.0"));
        let at_connect = stim["stim_status_at_connect"].as_str().unwrap();
        assert!(at_connect.starts_with("mid level"), "{at_connect}");
        let notes = stim["connect_notes"].as_array().unwrap();
        assert!(
            notes[0].as_str().unwrap().contains("stopped it (Ml_Stop)"),
            "{notes:?}"
        );
        assert!(
            rec.samples.iter().any(|s| s.pulse_width_us > 20.0),
            "it ran"
        );
        assert_eq!(emu.field("stimulating").as_deref(), Some("0"));
        return;
    }
}
