//! The FSP/1 link state the reader thread keeps: which frames await an ACK and what
//! each ACK must report (docs/SAFETY.md, "ACK checks"), faults, the board's INFO and
//! the ANGLE samples, and the reader-thread handler that fills it.

use std::collections::VecDeque;
use std::io::{self, Write};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Instant;

use serialport::SerialPort;

use super::codec::{Accept, Frame, FrameDecoder, Msg, fault_code, state_code};
use super::host::FspConfig;
use crate::device::ports::ReadEvent;
use crate::device::{AngleSample, DeviceFault, DeviceInfo};

/// Link counters (for the session log and the supervisor).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinkStats {
    pub frames_sent: u64,
    pub acks_received: u64,
    /// ACKs that never came (timed out, or skipped by a later ACK).
    pub acks_lost: u64,
    /// ACKs that came after being counted lost.
    pub acks_late: u64,
    /// ACKs for a seq the host did not send (or sent by the stop handle unregistered).
    pub acks_unexpected: u64,
    pub lost_in_a_row: u32,
    pub faults_received: u64,
    pub angle_samples: u64,
    pub angle_samples_dropped: u64,
    /// Corrupt frames the host's decoder dropped.
    pub bad_frames: u64,
    /// Last ACKed seq and when (since open).
    pub last_ack_seq: Option<u8>,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Pending {
    pub(super) seq: u8,
    pub(super) sent: Instant,
    pub(super) expect: Expect,
}

/// What the ACK of a frame must report, fixed when the frame is sent (docs/SAFETY.md,
/// "ACK checks").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Expect {
    /// SET while armed: state armed, this width applied (latching rules below).
    Armed { expected_us: u16 },
    /// Any frame while not armed: nothing applied. `stopped`: a STOP, so not armed.
    Off { stopped: bool },
    /// ARM: nothing applied yet (its state is checked by `arm`).
    Arm,
    /// PING while armed (not sent by this host): not checked.
    Unchecked,
}

use crate::limits::MIN_PRODUCIBLE_PW_US;

/// Whether a board may report `applied` for an expected width `expected`.
pub fn applied_matches(expected: u16, applied: u16) -> bool {
    applied == expected || (expected < MIN_PRODUCIBLE_PW_US && applied == 0)
}

#[derive(Default)]
pub(super) struct LinkState {
    pub(super) pending: VecDeque<Pending>,
    pub(super) recently_lost: VecDeque<u8>,
    pub(super) applied_pw_us: u16,
    pub(super) state: Option<u8>,
    pub(super) faults: VecDeque<DeviceFault>,
    pub(super) lost_acks_reported: bool,
    pub(super) info: Option<(u8, DeviceInfo)>,
    pub(super) disconnected: Option<String>,
    pub(super) disconnect_reported: bool,
    pub(super) samples: VecDeque<AngleSample>,
    pub(super) angle_epoch: u64,
    pub(super) last_angle_ms: Option<u32>,
    pub(super) stats: LinkStats,
    /// The host's view: armed with this effective maximum (µs), or not armed.
    pub(super) armed_max: Option<u16>,
    /// When the last SET or ARM went out while armed (host stall detection).
    pub(super) last_alive_sent: Option<Instant>,
    /// The board reported a watchdog or stop-button fault since the last ARM.
    pub(super) board_fault_latched: bool,
    /// An ACK check failed: the reader sends STOP as soon as it releases the lock.
    pub(super) stop_requested: bool,
}

impl LinkState {
    /// Register a frame about to go out (under the writer lock, in wire order).
    pub(super) fn register(&mut self, seq: u8, msg: &Msg) {
        let expect = match msg {
            Msg::Set { pw_us } => match self.armed_max {
                Some(max) => Expect::Armed {
                    expected_us: pw_us.first().copied().unwrap_or(0).min(max),
                },
                None => Expect::Off { stopped: false },
            },
            Msg::Stop => {
                self.armed_max = None;
                Expect::Off { stopped: true }
            }
            Msg::Arm { .. } => Expect::Arm,
            _ if self.armed_max.is_some() => Expect::Unchecked,
            _ => Expect::Off { stopped: false },
        };
        if matches!(msg, Msg::Set { .. } | Msg::Arm { .. }) && self.armed_max.is_some() {
            self.last_alive_sent = Some(Instant::now());
        }
        self.stats.frames_sent += 1;
        self.pending.push_back(Pending {
            seq,
            sent: Instant::now(),
            expect,
        });
    }

    /// Check an ACK against what its frame expected; a failure stops stimulation.
    pub(super) fn check_ack(&mut self, expect: Expect, state: u8, applied: &[u16]) {
        let first = applied.first().copied().unwrap_or(0);
        let others_on = applied.iter().skip(1).any(|&p| p != 0);
        let fault = match expect {
            Expect::Armed { expected_us } => {
                if state != state_code::ARMED {
                    // After a board fault (already reported) the board is not armed.
                    (!self.board_fault_latched).then(|| DeviceFault::StateMismatch {
                        state,
                        expected: "armed".into(),
                    })
                } else if !applied_matches(expected_us, first) || others_on {
                    Some(DeviceFault::AppliedMismatch {
                        commanded_us: expected_us,
                        applied_us: if others_on {
                            applied.iter().copied().max().unwrap_or(0)
                        } else {
                            first
                        },
                    })
                } else {
                    None
                }
            }
            Expect::Off { .. } | Expect::Arm if first != 0 || others_on => {
                Some(DeviceFault::AppliedMismatch {
                    commanded_us: 0,
                    applied_us: applied.iter().copied().max().unwrap_or(0),
                })
            }
            Expect::Off { stopped: true } if state == state_code::ARMED => {
                Some(DeviceFault::StateMismatch {
                    state,
                    expected: "stopped".into(),
                })
            }
            _ => None,
        };
        if let Some(f) = fault {
            self.armed_max = None;
            self.stop_requested = true;
            push_fault(self, f);
        }
    }
}

pub(super) struct Shared {
    pub(super) link: Mutex<LinkState>,
    pub(super) cond: Condvar,
}

impl Shared {
    pub(super) fn lock(&self) -> MutexGuard<'_, LinkState> {
        self.link.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The write side, shared by the control loop and every stop handle.
pub(super) struct Writer {
    pub(super) port: Mutex<Box<dyn SerialPort>>,
    pub(super) seq: AtomicU8,
}

impl Writer {
    /// Assign the next seq and write the frame; returns the seq used.
    pub(super) fn send(&self, msg: Msg) -> io::Result<u8> {
        self.send_with(msg, |_| {})
    }

    /// As `send`, calling `before_write(seq)` (under the writer lock, so seqs reach the
    /// wire in order) before the bytes go out.
    pub(super) fn send_with(&self, msg: Msg, before_write: impl FnOnce(u8)) -> io::Result<u8> {
        let mut port = self.port.lock().unwrap_or_else(|p| p.into_inner());
        let seq = self.seq.fetch_add(1, Ordering::SeqCst);
        let bytes = Frame::new(seq, msg).encode();
        before_write(seq);
        port.write_all(&bytes)?;
        port.flush()?;
        Ok(seq)
    }
}

/// The reader thread's handler: decode, track ACKs and samples, note a hang-up, and
/// send STOP at once when an ACK check failed (without waiting for the control loop).
pub(super) fn reader(
    shared: Arc<Shared>,
    writer: Arc<Writer>,
    cfg: FspConfig,
) -> impl FnMut(ReadEvent<'_>) + Send + 'static {
    let mut dec = FrameDecoder::new(Accept::FromDevice);
    let mut frames = Vec::new();
    move |ev| {
        frames.clear();
        let mut hangup = None;
        match ev {
            ReadEvent::Bytes(b) => dec.push_with(b, |f| frames.push(f)),
            ReadEvent::Quiet => {}
            ReadEvent::Hangup(why) => hangup = Some(why),
        }
        let now = Instant::now();
        let mut l = shared.lock();
        l.stats.bad_frames = dec.stats().bad_frames;
        for f in frames.drain(..) {
            handle_frame(&mut l, f, &cfg);
        }
        sweep_lost(&mut l, now, &cfg);
        if let Some(why) = hangup {
            if l.disconnected.is_none() {
                l.disconnected = Some(why);
            }
            drop(l);
            shared.cond.notify_all();
            return;
        }
        let stop_now = std::mem::take(&mut l.stop_requested);
        drop(l);
        shared.cond.notify_all();
        if stop_now {
            let _ = writer.send_with(Msg::Stop, |seq| shared.lock().register(seq, &Msg::Stop));
        }
    }
}

pub(super) fn handle_frame(l: &mut LinkState, f: Frame, cfg: &FspConfig) {
    match f.msg {
        Msg::Info {
            proto,
            n_channels,
            hard_max_pw_us,
            pulse_hz,
            firmware,
        } => {
            l.info = Some((
                f.seq,
                DeviceInfo {
                    protocol: proto,
                    n_channels,
                    hard_max_pw_us,
                    pulse_hz,
                    firmware,
                    ..DeviceInfo::default()
                },
            ));
        }
        Msg::Ack {
            seq_acked,
            state,
            applied_pw_us,
        } => {
            l.stats.acks_received += 1;
            let applied = applied_pw_us.first().copied().unwrap_or(0);
            if let Some(pos) = l.pending.iter().position(|p| p.seq == seq_acked) {
                // Everything sent before it and still unanswered was lost.
                for _ in 0..pos {
                    if let Some(p) = l.pending.pop_front() {
                        note_lost(l, p.seq, cfg);
                    }
                }
                let p = l.pending.pop_front();
                l.stats.last_ack_seq = Some(seq_acked);
                l.state = Some(state);
                l.applied_pw_us = applied;
                l.stats.lost_in_a_row = 0;
                l.lost_acks_reported = false;
                if let Some(p) = p {
                    l.check_ack(p.expect, state, &applied_pw_us);
                }
            } else if let Some(pos) = l.recently_lost.iter().position(|s| *s == seq_acked) {
                l.recently_lost.remove(pos);
                l.stats.acks_late += 1;
                // Stale: the state it reports is older than what we know.
            } else {
                // Not ours to match (e.g. after a seq wrap); trust the device's state.
                l.stats.acks_unexpected += 1;
                l.stats.last_ack_seq = Some(seq_acked);
                l.state = Some(state);
                l.applied_pw_us = applied;
            }
        }
        Msg::Fault { code, detail } => {
            l.stats.faults_received += 1;
            let fault = match code {
                fault_code::WATCHDOG => {
                    l.applied_pw_us = 0;
                    l.state = Some(state_code::FAULTED);
                    l.board_fault_latched = true;
                    DeviceFault::Watchdog { detail }
                }
                fault_code::BAD_FRAMES => DeviceFault::BadFrames { count: detail },
                fault_code::STOP_BUTTON => {
                    l.applied_pw_us = 0;
                    l.state = Some(state_code::FAULTED);
                    l.board_fault_latched = true;
                    DeviceFault::StopButton
                }
                fault_code::OVER_LIMIT => DeviceFault::OverLimit {
                    requested_us: detail,
                },
                other => {
                    DeviceFault::Other(format!("unknown FAULT code {other} (detail {detail})"))
                }
            };
            push_fault(l, fault);
        }
        Msg::Angle { t_ms, angle_cdeg } => {
            if let Some(prev) = l.last_angle_ms
                && t_ms < prev
                && prev - t_ms > u32::MAX / 2
            {
                l.angle_epoch += 1;
            }
            l.last_angle_ms = Some(t_ms);
            let t = (l.angle_epoch << 32) + t_ms as u64;
            let sample = AngleSample {
                t_s: t as f64 / 1000.0,
                angle_rad: (angle_cdeg as f64 / 100.0).to_radians(),
            };
            l.stats.angle_samples += 1;
            if l.samples.len() >= cfg.max_buffered_samples.max(1) {
                l.samples.pop_front();
                l.stats.angle_samples_dropped += 1;
            }
            l.samples.push_back(sample);
        }
        // Host → device frames are filtered by the decoder.
        _ => {}
    }
}

pub(super) fn push_fault(l: &mut LinkState, f: DeviceFault) {
    if l.faults.len() >= 64 {
        l.faults.pop_front();
    }
    l.faults.push_back(f);
}

pub(super) fn note_lost(l: &mut LinkState, seq: u8, cfg: &FspConfig) {
    l.stats.acks_lost += 1;
    l.stats.lost_in_a_row += 1;
    if l.recently_lost.len() >= 32 {
        l.recently_lost.pop_front();
    }
    l.recently_lost.push_back(seq);
    if l.stats.lost_in_a_row >= cfg.max_lost_acks_in_a_row && !l.lost_acks_reported {
        l.lost_acks_reported = true;
        let n = l.stats.lost_in_a_row;
        push_fault(l, DeviceFault::LostAcks { in_a_row: n });
    }
}

pub(super) fn sweep_lost(l: &mut LinkState, now: Instant, cfg: &FspConfig) {
    while let Some(p) = l.pending.front().copied() {
        if now.duration_since(p.sent) < cfg.ack_timeout {
            break;
        }
        l.pending.pop_front();
        note_lost(l, p.seq, cfg);
    }
}
