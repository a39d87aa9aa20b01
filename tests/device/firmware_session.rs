//! A whole headless session on the stimulator firmware: `fes-ilc run --device
//! serial:PTY` against the firmware running in simavr (`assets/firmware/build/fes_sim`),
//! with the elbow angle closing the loop through the board itself.
//!
//! The harness is started with `--arm stroke-1`: it watches the PHASE+ pin and the
//! output-stage enable, and every pulse the firmware actually delivers (PB1 phase
//! started while STIM_EN is high) sets the pulse width held by a C port of the
//! simulated forearm (docs/SUBJECT.md structure, stroke-1 parameters, goniometer offset 2.5°,
//! noise 0.3°). The forearm's angle drives the ADC0 input with the inverse of the
//! firmware's goniometer calibration, and the firmware's own 100 Hz ANGLE frames carry
//! it to the host — the host has no other angle source (no `--angle`). A pulse width
//! the host commands therefore moves the measured angle only if the firmware produced
//! it on the pins.
//!
//! Session: `tests/common::spawn_run` — npoilc, `bell:30:1:0.4`, 2 s trials (the
//! shortest the CLI takes is 1 s; 2 s holds the whole bell), 0.5 s rest, 2 iterations
//! (`FES_FW_SESSION_ITERATIONS=10` for a full session by hand), the small cached model
//! (pretrained on another subject: tracking quality is not checked). About 2.5 s of
//! zeroing plus 5 s of trials and rest, in real time (simavr runs paced to the wall
//! clock); about 7 s in all.
//!
//! Needs avr-gcc, avr-libc and libsimavr; skipped with a message when they are missing,
//! unless `CI` is set (then it fails).

use fes_ilc::device::fsp::{Accept, FrameDecoder, Msg};
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common;
use common::*;

use crate::common::avr;

/// Iterations of the session: 2 (the shortest that runs an update between trials),
/// or `FES_FW_SESSION_ITERATIONS` (1–100) for a longer run by hand.
fn iterations() -> usize {
    std::env::var("FES_FW_SESSION_ITERATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|n| (1..=100).contains(n))
        .unwrap_or(2)
}

/// Phases `(rise_cycle, width_us)` of one output pin in the harness's edge log.
/// Dropouts shorter than this inside one phase are counted, not taken as two phases.
const DROPOUT_CYCLES: u64 = 16;

/// Phases (start cycle, width µs) of `pin`, and the dropouts inside them: the recorded
/// pin can fall for under a µs in the middle of a phase (seen in some sessions, 12
/// cycles, on PB2 just after the COMPB handler switches to clear-on-match; not yet
/// explained: see the note in assets/firmware/README.md). Such a phase is measured
/// from its first rise to its last fall.
fn phases_with_dropouts(edges: &str, pin: &str) -> (Vec<(u64, f64)>, Vec<u64>) {
    let mut out: Vec<(u64, f64)> = Vec::new();
    let mut dropouts = Vec::new();
    let mut rise = None;
    let mut last_fall: Option<u64> = None;
    for l in edges.lines().skip(1) {
        let v: Vec<&str> = l.split(',').collect();
        if v[2] != pin {
            continue;
        }
        let c: u64 = v[0].parse().unwrap();
        match (v[3], rise) {
            ("1", None) => match last_fall {
                Some(f) if c - f < DROPOUT_CYCLES => {
                    let (r, _) = out.pop().unwrap();
                    dropouts.push(c - f);
                    rise = Some(r);
                }
                _ => rise = Some(c),
            },
            ("0", Some(r)) => {
                out.push((r, (c - r) as f64 / 16.0));
                rise = None;
                last_fall = Some(c);
            }
            _ => panic!("{pin}: unexpected edge {l}"),
        }
    }
    assert!(rise.is_none(), "{pin} left high at the end");
    (out, dropouts)
}

/// Host → board frames in the harness's UART log.
fn host_frames(uart: &str) -> Vec<Msg> {
    let rx: Vec<u8> = uart
        .lines()
        .skip(1)
        .filter_map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            (v[2] == "rx").then(|| v[3].parse().unwrap())
        })
        .collect();
    FrameDecoder::new(Accept::FromHost)
        .push(&rx)
        .into_iter()
        .map(|f| f.msg)
        .collect()
}

#[test]
#[ignore = "needs avr-gcc and simavr"]
fn headless_session_on_the_simulated_firmware_completes_and_is_recorded() {
    let build = avr::build();
    let _g = serial_lock();
    let iterations = iterations();
    let model = small_model(); // pretrained (or cached) before the clock starts
    let tmp = tempfile::Builder::new()
        .disable_cleanup(std::env::var_os("FES_FW_KEEP").is_some())
        .tempdir()
        .unwrap();
    eprintln!("session files in {}", tmp.path().display());
    let (edges, uart, arm_log) = (
        tmp.path().join("edges.csv"),
        tmp.path().join("uart.csv"),
        tmp.path().join("arm.csv"),
    );
    let mut sim = Command::new(build.join("fes_sim"))
        .arg("--edges")
        .arg(&edges)
        .arg("--uart-log")
        .arg(&uart)
        .args(["--arm", "stroke-1", "--arm-log"])
        .arg(&arm_log)
        .arg(build.join("fes_stim.elf"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start fes_sim");
    let mut line = Vec::new();
    {
        let out = sim.stdout.as_mut().unwrap();
        let mut b = [0u8; 1];
        while out.read(&mut b).unwrap_or(0) == 1 && b[0] != b'\n' {
            line.push(b[0]);
        }
    }
    let pty = String::from_utf8(line).unwrap();
    assert!(pty.starts_with("/dev/"), "fes_sim printed {pty:?}");
    assert!(model.exists());

    let records = tmp.path().join("records");
    let t0 = Instant::now();
    let mut run = spawn_run(&pty, &records, &iterations.to_string(), &[]);
    let st = wait_exit(&mut run, Duration::from_secs(30 + 5 * iterations as u64));
    let secs = t0.elapsed().as_secs_f64();
    let (out, err) = output_of(run);
    // the board's last words (STOP's ACK) are in the logs once the harness has flushed
    std::thread::sleep(Duration::from_millis(100));
    // SAFETY: kill(2) on our own child process id.
    unsafe { libc::kill(sim.id() as i32, libc::SIGTERM) };
    let sim_status = sim.wait().unwrap();
    let st = st.expect("the session ends in time");
    assert!(st.success(), "fes-ilc run failed ({st}):\n{err}");
    assert!(sim_status.success(), "fes_sim exited with {sim_status}");

    // The summary and the record.
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["completed"], true, "{out}");
    assert_eq!(summary["iterations"], iterations);
    let mse: Vec<f64> = summary["mse_rad2"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(mse.len(), iterations);
    assert!(mse.iter().all(|m| m.is_finite() && *m >= 0.0), "{mse:?}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    assert_eq!(rec.config.device, format!("serial:{pty}"));
    assert_eq!(rec.iterations.len(), iterations);
    assert_eq!(rec.samples.len(), iterations * 200);
    assert!(rec.summary.stops.is_empty(), "{:?}", rec.summary.stops);
    assert!(rec.iterations.iter().all(|i| i.mse_rad2.is_finite()));

    // What the host asked for, from the UART log: one ARM, the SETs.
    let uart = std::fs::read_to_string(&uart).unwrap();
    let msgs = host_frames(&uart);
    let arms: Vec<(u16, u16)> = msgs
        .iter()
        .filter_map(|m| match m {
            Msg::Arm {
                max_pw_us,
                watchdog_ms,
            } => Some((*max_pw_us, *watchdog_ms)),
            _ => None,
        })
        .collect();
    assert!(!arms.is_empty(), "the host armed the board");
    let armed_max = arms.iter().map(|a| a.0).max().unwrap();
    let sets: Vec<u16> = msgs
        .iter()
        .filter_map(|m| match m {
            Msg::Set { pw_us } => Some(pw_us[0]),
            _ => None,
        })
        .collect();
    assert!(
        matches!(msgs.last(), Some(Msg::Stop)),
        "the host ended with STOP"
    );

    // What the board produced on its pins.
    let edges = std::fs::read_to_string(&edges).unwrap();
    let (pos, drop_pos) = phases_with_dropouts(&edges, "PB1");
    let (neg, drop_neg) = phases_with_dropouts(&edges, "PB2");
    eprintln!(
        "dropouts inside phases: PB1 {drop_pos:?} cycles, PB2 {drop_neg:?} cycles (of {} pulses)",
        pos.len()
    );
    assert_eq!(
        pos.len(),
        neg.len(),
        "every positive phase has its negative one"
    );
    assert!(pos.len() >= 40, "only {} pulses in the session", pos.len());
    let widest = pos.iter().map(|p| p.1).fold(0.0, f64::max);
    for (p, n) in pos.iter().zip(&neg) {
        assert!(
            p.1 <= f64::from(armed_max) + 0.5,
            "{} µs pulse above the armed max {armed_max} µs",
            p.1
        );
        assert!(
            (p.1 - n.1).abs() <= 0.5,
            "unbalanced pulse {} / {} µs",
            p.1,
            n.1
        );
        assert!(
            sets.iter().any(|&s| (p.1 - f64::from(s)).abs() <= 0.6),
            "{} µs pulse that the host never asked for",
            p.1
        );
    }
    let peak_cmd = rec
        .samples
        .iter()
        .map(|s| s.pulse_width_us)
        .fold(0.0, f64::max);
    assert!(
        peak_cmd > 100.0,
        "the session stimulated: peak {peak_cmd} µs"
    );
    // The board latches the command in force at each 25 ms pulse, the host commands
    // every 10 ms: of any four consecutive commands (40 ms, room for the link's delay)
    // at least one is latched, so the widest pulse is at least the best "lowest of
    // four" and never more than the widest command.
    let latched_at_least = rec
        .samples
        .windows(4)
        .map(|w| {
            w.iter()
                .map(|s| s.pulse_width_us)
                .fold(f64::INFINITY, f64::min)
        })
        .fold(0.0, f64::max);
    assert!(
        widest <= peak_cmd + 0.5 && widest >= latched_at_least - 0.5,
        "widest pulse on the pins {widest} µs; commands: widest {peak_cmd} µs, \
         widest held for 4 samples {latched_at_least} µs"
    );

    // The angle the host recorded came from the stimulated forearm: it flexed.
    let arm = std::fs::read_to_string(&arm_log).unwrap();
    let theta: Vec<(f64, f64)> = arm
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (v[1], v[2])
        })
        .collect();
    let relaxed = theta[0].1;
    let arm_peak = theta.iter().map(|t| t.1).fold(f64::MIN, f64::max);
    let stim_ms = theta.iter().filter(|t| t.0 > 0.0).count() * 10;
    let rec_peak = rec
        .samples
        .iter()
        .map(|s| s.angle_deg)
        .fold(f64::MIN, f64::max);
    assert!(
        arm_peak > relaxed + 5.0,
        "forearm {relaxed:.1}° → peak {arm_peak:.1}°: stimulation did not move it"
    );
    assert!(
        (rec_peak - (arm_peak - relaxed)).abs() < 3.0,
        "recorded (zeroed) peak {rec_peak:.1}° vs forearm flexion {:.1}°",
        arm_peak - relaxed
    );
    let rmse: Vec<f64> = rec.iterations.iter().map(|i| i.rmse_deg).collect();
    eprintln!(
        "firmware session: {iterations} × 200 samples in {secs:.1} s; ARM {arms:?}; \
         {} pulses on the pins, widest {widest:.3} µs (commanded peak {peak_cmd:.0} µs, \
         armed max {armed_max} µs); {stim_ms} ms with stimulation; forearm {relaxed:.1}° → \
         {arm_peak:.1}°, recorded peak {rec_peak:.1}°; MSE {mse:?} rad², RMSE {rmse:.2?}°",
        pos.len()
    );
}
