//! The Lab Streaming Layer, against the reference library where it counts: a pylsl
//! recorder receives a whole `run --lsl` on the board emulator (every sample equal to
//! the record, markers in order, one monotonic timeline), a pylsl outlet drives
//! `--angle lsl:`, and an LSL angle stream that goes wrong stops stimulation the way
//! the serial goniometer does (clock backwards, not finite, silent).

use fes_ilc::session::events::StopCause;
use fes_ilc::session::record::{RecordStatus, SessionRecord};
use fes_ilc::session::sensor_watch::SensorFault;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::time::Duration;

use crate::common;
use crate::common::lab_tools;
use common::*;
use lab_tools::{python_with, script};

/// A stream name no other test (or test run) on this machine uses.
fn unique(tag: &str) -> String {
    format!("FESLAB{tag}{}", std::process::id())
}

/// Wait for a helper script's `ready` line.
fn wait_ready(child: &mut std::process::Child) {
    let mut line = String::new();
    BufReader::new(child.stdout.as_mut().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "ready", "helper did not start: {line:?}");
}

fn zero_offset_deg(rec: &SessionRecord) -> f64 {
    rec.events
        .iter()
        .find(|e| e["event"] == "zero_offset")
        .and_then(|e| e["offset_deg"].as_f64())
        .expect("the record has its zero offset")
}

/// The marker kinds the record's events stand for, in order (rests are not recorded).
fn expected_markers(rec: &SessionRecord) -> Vec<String> {
    rec.events
        .iter()
        .filter_map(|e| {
            Some(
                match e["event"].as_str()? {
                    "trial_started" => "trial_start",
                    "trial_ended" => "trial_end",
                    "model_updated" => "model_updated",
                    "stopped" => "stop",
                    "overshoot_guard" => "guard_episode",
                    "finished" => "session_end",
                    _ => return None,
                }
                .to_string(),
            )
        })
        .collect()
}

#[test]
#[ignore = "needs pylsl"]
fn a_pylsl_recorder_receives_the_whole_run() {
    let py = python_with("pylsl");
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let name = unique("out");
    let received = tmp.path().join("received.json");
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let mut consumer = Command::new(py)
        .arg(script("lsl_consumer.py"))
        .arg(&name)
        .arg(&received)
        .arg("90")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut run = spawn_run(&emu.path, &records, "3", &["--lsl", "--subject-id", &name]);
    // The streams are up before the sensor is zeroed: the recorder connects meanwhile.
    wait_ready(&mut consumer);
    let st = wait_exit(&mut run, Duration::from_secs(60)).expect("run ends");
    let (_out, err) = output_of(run);
    assert!(st.success(), "{err}");
    assert!(consumer.wait().unwrap().success(), "the recorder failed");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed);
    let got: Value = serde_json::from_str(&std::fs::read_to_string(&received).unwrap()).unwrap();

    // The description: channels with their units, the pseudonymous id, no name.
    let labels: Vec<(&str, &str)> = got["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["label"].as_str().unwrap(), c["unit"].as_str().unwrap()))
        .collect();
    assert_eq!(
        labels,
        [
            ("desired_angle", "degrees"),
            ("measured_angle", "degrees"),
            ("pulse_width", "microseconds"),
            ("current", "milliamperes"),
            ("iteration", "count"),
        ]
    );
    assert_eq!(got["desc"]["subject_id"], name.as_str());
    assert_eq!(got["desc"]["controller"], "npoilc");
    assert_eq!(got["rate"], 100.0);

    // ≥ 99 % of the samples, each equal to its row of the record, in order.
    let samples = got["samples"].as_array().unwrap();
    let n = rec.samples.len();
    assert!(n >= 3 * 200, "{n} samples recorded");
    assert!(
        samples.len() as f64 >= 0.99 * n as f64,
        "received {} of {n} samples",
        samples.len()
    );
    let mut rows = rec.samples.iter();
    let mut last_t = f64::NEG_INFINITY;
    for s in samples {
        let v: Vec<f64> = s
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap_or(f64::NAN))
            .collect();
        assert!(
            v[0] > last_t,
            "timestamps not monotonic: {last_t} then {}",
            v[0]
        );
        last_t = v[0];
        let row = rows
            .find(|r| {
                r.desired_deg == v[1]
                    && r.angle_deg == v[2]
                    && r.pulse_width_us == v[3]
                    && r.iteration as f64 == v[5]
            })
            .unwrap_or_else(|| panic!("received sample {v:?} is not the record's next row"));
        assert!(v[4].is_nan(), "an FSP/1 board sets no current: {v:?}");
        let _ = row;
    }

    // Markers: the record's events in order, on the samples' timeline.
    let markers: Vec<(f64, Value)> = got["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            (
                m[0].as_f64().unwrap(),
                serde_json::from_str(m[1].as_str().unwrap()).unwrap(),
            )
        })
        .collect();
    let kinds: Vec<String> = markers
        .iter()
        .map(|(_, m)| m["marker"].as_str().unwrap().to_string())
        .filter(|k| k != "rest")
        .collect();
    assert_eq!(kinds, expected_markers(&rec));
    assert_eq!(
        markers
            .iter()
            .filter(|(_, m)| m["marker"] == "rest")
            .count(),
        2,
        "one rest marker between each two trials"
    );
    assert!(
        markers.windows(2).all(|w| w[0].0 <= w[1].0),
        "marker times in order"
    );
    let first_sample_t = samples[0][0].as_f64().unwrap();
    let start_t = markers
        .iter()
        .find(|(_, m)| m["marker"] == "trial_start")
        .unwrap()
        .0;
    assert!(
        start_t <= first_sample_t && first_sample_t - start_t < 0.05,
        "trial 1 starts at {start_t}, its first sample at {first_sample_t}"
    );
    // Stamped when taken: the spacing is the 10 ms tick, not the publisher's bursts.
    let span = last_t - first_sample_t;
    let session_span = rec.samples.last().unwrap().t_s - rec.samples[0].t_s;
    assert!(
        (span - session_span).abs() < 0.02,
        "stream spans {span} s, the record {session_span} s"
    );
    eprintln!(
        "pylsl received {} of {n} samples and {} markers",
        samples.len(),
        markers.len()
    );
}

#[test]
#[ignore = "needs pylsl"]
fn a_pylsl_outlet_drives_the_angle() {
    let py = python_with("pylsl");
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let name = unique("imu");
    let sent_file = tmp.path().join("sent.json");
    let mut outlet = Command::new(py)
        .arg(script("lsl_angle_outlet.py"))
        .arg(&name)
        .arg("40")
        .arg(&sent_file)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    wait_ready(&mut outlet);
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let angle = format!("lsl:{name}:elbow_angle");
    let run = spawn_run(&emu.path, &records, "2", &["--angle", &angle]);
    let (out, err) = output_of(run);
    let _ = outlet.kill();
    let _ = outlet.wait();
    assert!(records.exists(), "no record: {err}\n{out}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Completed, "{err}\n{out}");
    assert!(
        err.contains("latency") || out.contains("latency"),
        "the angle's latency is shown: {out}\n{err}"
    );
    let lat = rec
        .events
        .iter()
        .find(|e| e["event"] == "angle_sensor_latency")
        .expect("the record keeps the latency");
    assert!(lat["samples"].as_u64().unwrap() > 300, "{lat}");
    assert!(lat["max_ms"].as_f64().unwrap() < 50.0, "{lat}");
    // Every recorded angle is one the outlet sent on its second channel (zeroed).
    let offset = zero_offset_deg(&rec);
    let allowed = [-0.4, 0.4];
    for s in &rec.samples {
        let raw = s.angle_deg + offset;
        assert!(
            raw >= allowed[0] - 1e-9 && raw <= allowed[1] + 1e-9,
            "angle {raw}° is not the elbow channel (the wrist sends 45°)"
        );
    }
    assert!(
        rec.samples
            .iter()
            .any(|s| (s.angle_deg + offset).abs() > 0.2),
        "the angle follows the outlet"
    );
}

/// An LSL angle stream from this process (the library's own outlet) that goes wrong
/// once the trial stimulates, in the way `fault` says.
fn session_on_lsl_angle(tag: &str, fault: u8) -> (StopCause, String) {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let name = unique(tag);
    let info = labstream::StreamInfo::builder(&name, "MoCap", labstream::Format::Double64)
        .rate(100.0)
        .source_id(&name)
        .channels([labstream::Channel::new("elbow").unit("degrees")])
        .build()
        .unwrap();
    let outlet = labstream::Outlet::new(info).unwrap();
    let mode = Arc::new(AtomicU8::new(0));
    let m2 = mode.clone();
    let pump = std::thread::spawn(move || {
        let t0 = std::time::Instant::now();
        let c0 = labstream::clock();
        for k in 1..6000u32 {
            let due = t0 + Duration::from_millis(10 * u64::from(k));
            if let Some(d) = due.checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(d);
            }
            let t = c0 + 0.01 * f64::from(k);
            let deg = 0.3 * (f64::from(k) * 0.7).sin();
            match m2.load(Ordering::SeqCst) {
                0 => outlet.push_at(&[deg], t).unwrap(),
                1 => outlet.push_at(&[deg], t - 1.0).unwrap(),
                2 => outlet.push_at(&[f64::NAN], t).unwrap(),
                3 => {}
                _ => return,
            }
        }
    });
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let angle = format!("lsl:{name}");
    let mut run = spawn_run(&emu.path, &records, "2", &["--angle", &angle]);
    wait_status(&emu.status, Duration::from_secs(30), |pw, st| {
        st == "armed" && pw > 50
    })
    .expect("the trial stimulates");
    mode.store(fault, Ordering::SeqCst);
    let st = wait_exit(&mut run, Duration::from_secs(30)).expect("run ends");
    mode.store(9, Ordering::SeqCst);
    pump.join().unwrap();
    let (_out, err) = output_of(run);
    assert_eq!(st.code(), Some(2), "stopped: {err}");
    let rec = SessionRecord::load(&only_record(&records)).unwrap();
    assert_eq!(rec.status, RecordStatus::Stopped);
    let (pw, state, _) = read_status(&emu.status).unwrap();
    assert_eq!(
        (pw, state.as_str()),
        (0, "idle"),
        "the board is left at zero; stops: {:?}",
        rec.summary.stops
    );
    (rec.summary.stops[0].cause.clone(), err)
}

#[test]
fn an_lsl_angle_whose_clock_runs_backwards_stops() {
    let (cause, err) = session_on_lsl_angle("back", 1);
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::ClockBackwards { .. }
            }
        ),
        "{cause:?}\n{err}"
    );
}

#[test]
fn an_lsl_angle_that_is_not_finite_stops() {
    let (cause, err) = session_on_lsl_angle("nan", 2);
    assert!(
        matches!(
            cause,
            StopCause::Sensor {
                fault: SensorFault::NotFinite { .. }
            }
        ),
        "{cause:?}\n{err}"
    );
}

#[test]
fn a_silent_lsl_angle_stops() {
    let (cause, err) = session_on_lsl_angle("quiet", 3);
    assert!(
        matches!(cause, StopCause::SensorSilence { .. }),
        "{cause:?}\n{err}"
    );
}

#[test]
fn an_lsl_angle_nobody_publishes_is_refused_before_anything_stimulates() {
    let _g = serial_lock();
    let tmp = tempfile::tempdir().unwrap();
    let emu = spawn_emulator(tmp.path());
    let records = tmp.path().join("records");
    let angle = format!("lsl:{}", unique("none"));
    let run = spawn_run(&emu.path, &records, "1", &["--angle", &angle]);
    let (_out, err) = output_of(run);
    assert!(err.contains("no LSL stream named"), "{err}");
    let (pw, _, _) = read_status(&emu.status).unwrap();
    assert_eq!(pw, 0);
}
