//! A pty proxy between a host (`fes-ilc run --device serial:…`) and a board (`fes-ilc
//! emulate`): forwards both directions, logs every host frame with its arrival time and
//! lets a test rewrite the board's frames (ACK, ANGLE) on their way to the host.

use fes_ilc::device::emulator::EmulatorPty;
use fes_ilc::device::fsp::{Accept, Frame, FrameDecoder, Msg};
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the proxy has seen so far (shared with the rewrite hook and the test).
#[derive(Default)]
pub struct ProxyLog {
    /// Host → board frames, with the time they reached the proxy.
    pub host_frames: Vec<(Instant, Frame)>,
    /// When the rewrite hook first altered a frame (the injected fault).
    pub fault_at: Option<Instant>,
    /// The widest SET the host has sent since its last ARM.
    pub widest_set_us: u16,
}

impl ProxyLog {
    /// The first STOP the host sent at or after `t`.
    pub fn first_stop_after(&self, t: Instant) -> Option<Instant> {
        self.host_frames
            .iter()
            .find(|(at, f)| *at >= t && f.msg == Msg::Stop)
            .map(|(at, _)| *at)
    }

    /// Pulse widths of the SETs the host sent at or after `t`.
    pub fn sets_after(&self, t: Instant) -> Vec<u16> {
        self.host_frames
            .iter()
            .filter(|(at, _)| *at >= t)
            .filter_map(|(_, f)| match &f.msg {
                Msg::Set { pw_us } => pw_us.first().copied(),
                _ => None,
            })
            .collect()
    }
}

/// Rewrites one board frame; returns true when it injected a fault (altered the frame).
pub type Rewrite = Box<dyn FnMut(&mut Frame, &ProxyLog) -> bool + Send>;

pub struct Proxy {
    /// The path the host opens.
    pub path: String,
    pub log: Arc<Mutex<ProxyLog>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Proxy {
    /// Proxy the board on `board_path`; `rewrite` sees every board → host frame.
    pub fn spawn(board_path: &str, mut rewrite: Rewrite) -> Proxy {
        let mut pty = EmulatorPty::open().unwrap();
        let path = pty.path.clone();
        let mut board = serialport::new(board_path, 115_200)
            .timeout(Duration::from_millis(1))
            .open_native()
            .unwrap();
        let log = Arc::new(Mutex::new(ProxyLog::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (log2, stop2) = (log.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut from_host = FrameDecoder::new(Accept::FromHost);
            let mut from_board = FrameDecoder::new(Accept::FromDevice);
            let mut buf = [0u8; 512];
            while !stop2.load(Ordering::SeqCst) {
                if let Ok(n) = pty.master.read(&mut buf)
                    && n > 0
                {
                    drop(pty.slave.take()); // the host is connected
                    let now = Instant::now();
                    let _ = board.write_all(&buf[..n]);
                    let mut l = log2.lock().unwrap();
                    for f in from_host.push(&buf[..n]) {
                        match &f.msg {
                            Msg::Arm { .. } => l.widest_set_us = 0,
                            Msg::Set { pw_us } => {
                                l.widest_set_us = l.widest_set_us.max(pw_us[0]);
                            }
                            _ => {}
                        }
                        l.host_frames.push((now, f));
                    }
                }
                if let Ok(n) = board.read(&mut buf)
                    && n > 0
                {
                    let frames = from_board.push(&buf[..n]);
                    let mut out = Vec::new();
                    let mut injected = false;
                    {
                        let l = log2.lock().unwrap();
                        for mut f in frames {
                            injected |= rewrite(&mut f, &l);
                            out.extend(f.encode());
                        }
                    }
                    let _ = pty.master.write_all(&out);
                    if injected {
                        let mut l = log2.lock().unwrap();
                        l.fault_at.get_or_insert_with(Instant::now);
                    }
                }
            }
        });
        Proxy {
            path,
            log,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
