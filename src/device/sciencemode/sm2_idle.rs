//! The RehaStim2 driver's idle keep-alive thread: Watchdogs while no channel list runs.

use super::link::PortWriter;
use super::sm2_codec::{Packet, cmd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::time::{Duration, Instant};

/// Watchdogs while no channel list is initialised (zeroing, rests, menus): the device
/// then stays linked, and there is nothing a stalled host could leave running. It never
/// sends while stimulating — then only the control loop's own updates keep the device
/// alive.
pub(super) struct IdleKeepAlive {
    quit: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl IdleKeepAlive {
    /// Watchdogs on `writer` every `every` while `stimulating` is false.
    pub(super) fn spawn(
        writer: PortWriter,
        seq: Arc<AtomicU8>,
        stimulating: Arc<AtomicBool>,
        every: Duration,
    ) -> Self {
        let quit = Arc::new(AtomicBool::new(false));
        let (s, q) = (stimulating.clone(), quit.clone());
        let thread = std::thread::Builder::new()
            .name("rehastim2-idle".into())
            .spawn(move || {
                let mut last = Instant::now();
                while !q.load(Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(20));
                    if s.load(Ordering::SeqCst) {
                        last = Instant::now();
                    } else if last.elapsed() >= every {
                        last = Instant::now();
                        let n = seq.fetch_add(1, Ordering::SeqCst);
                        let _ = super::link::write_frame(
                            &writer,
                            &Packet::new(n, cmd::WATCHDOG, vec![]).encode(),
                        );
                    }
                }
            })
            .ok();
        Self { quit, thread }
    }
}

impl Drop for IdleKeepAlive {
    fn drop(&mut self) {
        self.quit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
