//! A session on the Lab Streaming Layer (docs/FORMATS.md, "Lab Streaming Layer"): one
//! 100 Hz stream of the samples and one marker stream, for a lab's recorder next to EMG,
//! motion capture or EEG.
//!
//! Stimulation never waits on it: the engine's thread only stamps an event and offers it
//! to a bounded queue without blocking ([`LslPublisher::offer`]); a full queue drops the
//! item and counts it. A thread of its own publishes what the queue holds, and the
//! outlets themselves never wait for a consumer (one that stops reading loses its oldest
//! samples, in its own buffer).

use crate::session::SessionEvent;
use labstream_net::Outlet;
use labstream_wire::{Format, Sample, Value};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

/// Items the queue holds: 10 s of samples at 100 Hz, more than any stall of the
/// publisher thread that a session survives.
pub const QUEUE_CAPACITY: usize = 1000;
/// The sample stream's channels: (label, unit, type).
pub const CHANNELS: [(&str, &str, &str); 5] = [
    ("desired_angle", "degrees", "Angle"),
    ("measured_angle", "degrees", "Angle"),
    ("pulse_width", "microseconds", "Stimulation"),
    ("current", "milliamperes", "Stimulation"),
    ("iteration", "count", "Trial"),
];
/// Nominal rate of the sample stream (Hz): one sample per control tick.
pub const SAMPLE_RATE_HZ: f64 = 100.0;
/// How long the publisher keeps its outlets after the session so connected consumers
/// receive what was queued for them.
const LINGER: Duration = Duration::from_millis(500);

/// What the streams' descriptions say about the session (the subject only by its
/// pseudonymous id).
#[derive(Debug, Clone, PartialEq)]
pub struct StreamMeta {
    /// The profile id: the name of the sample stream (markers: `<id>-markers`).
    pub profile_id: String,
    pub device: String,
    pub controller: String,
    /// The stimulator's pulse current (mA) where the device has one set.
    pub current_ma: Option<f64>,
}

enum Item {
    Sample { ts: f64, values: [f64; 5] },
    Marker { ts: f64, text: String },
}

/// Counts of what reached the publisher thread and what the full queue dropped.
#[derive(Debug, Default)]
struct Counts {
    samples: AtomicU64,
    markers: AtomicU64,
    dropped: AtomicU64,
}

/// The two outlets of one profile and the thread that feeds them.
pub struct LslPublisher {
    meta: StreamMeta,
    tx: Option<SyncSender<Item>>,
    counts: Arc<Counts>,
    thread: Option<JoinHandle<()>>,
    /// LSL clock at session time 0 of the running session (set by its first event).
    origin: Option<f64>,
    /// The iteration whose rest was marked (a rest is marked once, not every tick).
    rest_marked: Option<usize>,
}

impl LslPublisher {
    /// Publish both streams now (consumers can connect before the first trial).
    pub fn open(meta: StreamMeta) -> std::io::Result<Self> {
        let data = Outlet::new(sample_info(&meta))?;
        let markers = Outlet::new(marker_info(&meta))?;
        let (tx, rx) = sync_channel(QUEUE_CAPACITY);
        let counts = Arc::new(Counts::default());
        let c2 = counts.clone();
        let thread = std::thread::Builder::new()
            .name("lsl-out".into())
            .spawn(move || publish(rx, data, markers, &c2))?;
        Ok(Self {
            meta,
            tx: Some(tx),
            counts,
            thread: Some(thread),
            origin: None,
            rest_marked: None,
        })
    }

    pub fn meta(&self) -> &StreamMeta {
        &self.meta
    }

    /// A new session starts: its session time 0 is taken at its first event.
    pub fn new_session(&mut self, controller: &str) {
        self.origin = None;
        self.rest_marked = None;
        self.meta.controller = controller.to_string();
    }

    /// Offer one event of the running session. Never blocks: the item is stamped on the
    /// LSL clock at the moment the event's sample was taken (its session time from the
    /// session's start) and dropped, counted, if the queue is full.
    pub fn offer(&mut self, ev: &SessionEvent) {
        let Some(t_s) = event_time(ev) else { return };
        let origin = *self.origin.get_or_insert_with(|| labstream::clock() - t_s);
        let ts = origin + t_s;
        let item = match ev {
            SessionEvent::Sample {
                iteration,
                desired_rad,
                angle_rad,
                pulse_width_us,
                ..
            } => Item::Sample {
                ts,
                values: [
                    desired_rad.to_degrees(),
                    angle_rad.to_degrees(),
                    *pulse_width_us,
                    self.meta.current_ma.unwrap_or(f64::NAN),
                    *iteration as f64,
                ],
            },
            _ => match self.marker(ev) {
                Some(text) => Item::Marker { ts, text },
                None => return,
            },
        };
        if let Some(tx) = &self.tx
            && let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = tx.try_send(item)
        {
            self.counts.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The marker for an event, as one JSON object (docs/FORMATS.md), if it has one.
    fn marker(&mut self, ev: &SessionEvent) -> Option<String> {
        use serde_json::json;
        let cal = crate::session::record::CALIBRATION_ITERATION;
        let v = match ev {
            SessionEvent::TrialStarted {
                iteration,
                iterations,
                ..
            } if *iteration == cal => {
                json!({"marker": "calibration_start", "iterations": iterations})
            }
            SessionEvent::TrialStarted {
                iteration,
                iterations,
                ..
            } => json!({
                "marker": "trial_start", "iteration": iteration, "iterations": iterations,
                "controller": self.meta.controller,
            }),
            SessionEvent::Calibrated { report, .. } => json!({
                "marker": "calibration_end", "threshold_us": report.fit.threshold_us,
                "top_us": report.fit.top_us, "peak_angle_deg": report.fit.peak_angle_deg,
            }),
            SessionEvent::TrialEnded {
                iteration, metrics, ..
            } if *iteration != cal => json!({
                "marker": "trial_end", "iteration": iteration,
                "rmse_deg": metrics.rmse_deg.is_finite().then_some(metrics.rmse_deg),
            }),
            SessionEvent::Resting {
                iteration,
                remaining_s,
                ..
            } => {
                if self.rest_marked == Some(*iteration) {
                    return None;
                }
                self.rest_marked = Some(*iteration);
                json!({"marker": "rest", "iteration": iteration, "seconds": remaining_s})
            }
            SessionEvent::Stopped { cause, .. } => json!({
                "marker": "stop", "cause": cause, "message": cause.to_string(),
            }),
            SessionEvent::OvershootGuard {
                iteration,
                k,
                cut_to_us,
                ..
            } => json!({
                "marker": "guard_episode", "iteration": iteration, "k": k, "cut_to_us": cut_to_us,
            }),
            SessionEvent::GuardEndedTrial { iteration, k, .. } => {
                json!({"marker": "guard_ended_trial", "iteration": iteration, "k": k})
            }
            SessionEvent::ModelUpdated {
                iteration,
                update_ms,
                beta,
                ..
            } => json!({
                "marker": "model_updated", "iteration": iteration, "update_ms": update_ms,
                "beta": beta,
            }),
            SessionEvent::Finished { completed, .. } => {
                json!({"marker": "session_end", "completed": completed})
            }
            _ => return None,
        };
        Some(v.to_string())
    }

    /// Samples and markers the publisher thread took from the queue, and items the
    /// full queue dropped.
    pub fn counts(&self) -> (u64, u64, u64) {
        (
            self.counts.samples.load(Ordering::Relaxed),
            self.counts.markers.load(Ordering::Relaxed),
            self.counts.dropped.load(Ordering::Relaxed),
        )
    }
}

impl Drop for LslPublisher {
    /// Closing the queue ends the thread once it published what was queued (and gave
    /// connected consumers [`LINGER`] to receive it). Sessions are over by then.
    fn drop(&mut self) {
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn publish(rx: Receiver<Item>, data: Outlet, markers: Outlet, counts: &Counts) {
    while let Ok(item) = rx.recv() {
        match item {
            Item::Sample { ts, values } => {
                data.push(&Sample {
                    timestamp: ts,
                    values: values.iter().map(|v| Value::F64(*v)).collect(),
                });
                counts.samples.fetch_add(1, Ordering::Relaxed);
            }
            Item::Marker { ts, text } => {
                markers.push(&Sample {
                    timestamp: ts,
                    values: vec![Value::Str(text.into_bytes())],
                });
                counts.markers.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
    if data.consumer_count() > 0 || markers.consumer_count() > 0 {
        std::thread::sleep(LINGER);
    }
}

/// Session time of an event that goes on the streams.
fn event_time(ev: &SessionEvent) -> Option<f64> {
    Some(match ev {
        SessionEvent::Sample { t_s, .. }
        | SessionEvent::TrialStarted { t_s, .. }
        | SessionEvent::Calibrated { t_s, .. }
        | SessionEvent::TrialEnded { t_s, .. }
        | SessionEvent::Resting { t_s, .. }
        | SessionEvent::Stopped { t_s, .. }
        | SessionEvent::OvershootGuard { t_s, .. }
        | SessionEvent::GuardEndedTrial { t_s, .. }
        | SessionEvent::ModelUpdated { t_s, .. }
        | SessionEvent::Finished { t_s, .. } => *t_s,
        _ => return None,
    })
}

fn describe(info: &mut labstream_net::StreamInfo, meta: &StreamMeta) {
    info.source_id = format!("fes-ilc:{}", meta.profile_id);
    let d = &mut info.desc;
    d.append_child_value("subject_id", &meta.profile_id);
    d.append_child_value("device", &meta.device);
    d.append_child_value("controller", &meta.controller);
    d.append_child_value("manufacturer", "fes-ilc");
    d.append_child_value("software_version", env!("CARGO_PKG_VERSION"));
}

fn sample_info(meta: &StreamMeta) -> labstream_net::StreamInfo {
    let mut info = labstream_net::StreamInfo::new(
        &meta.profile_id,
        "FES",
        CHANNELS.len() as u32,
        Format::Double64,
        SAMPLE_RATE_HZ,
    );
    describe(&mut info, meta);
    let list = info.desc.append_child("channels");
    for (label, unit, kind) in CHANNELS {
        let c = list.append_child("channel");
        c.append_child_value("label", label);
        c.append_child_value("unit", unit);
        c.append_child_value("type", kind);
    }
    info
}

fn marker_info(meta: &StreamMeta) -> labstream_net::StreamInfo {
    let mut info = labstream_net::StreamInfo::new(
        &format!("{}-markers", meta.profile_id),
        "Markers",
        1,
        Format::String,
        0.0,
    );
    describe(&mut info, meta);
    info.source_id = format!("fes-ilc:{}:markers", meta.profile_id);
    info
}
