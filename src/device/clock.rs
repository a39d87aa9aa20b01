//! Real time for hardware: absolute deadlines from a monotonic start, so sleep jitter
//! never accumulates over a 24 s trial (docs/SAFETY.md).

use super::Clock;
use std::time::{Duration, Instant};

pub struct WallClock {
    start: Instant,
}

impl WallClock {
    pub fn new() -> Self {
        Self {
            start: Instant::now(),
        }
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now(&self) -> Duration {
        self.start.elapsed()
    }
    fn wait_until(&mut self, t: Duration) {
        let deadline = self.start + t;
        // Sleep most of the way, then spin the last ~200 µs for a sharp edge.
        loop {
            let now = Instant::now();
            if now >= deadline {
                return;
            }
            let left = deadline - now;
            if left > Duration::from_micros(300) {
                std::thread::sleep(left - Duration::from_micros(200));
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

/// Poll `status` every 200 µs until `pred` holds (that status) or `timeout` passes
/// (`None`): how tests and front ends wait on an emulator's state.
pub fn poll_until<S>(
    timeout: Duration,
    mut status: impl FnMut() -> S,
    pred: &mut impl FnMut(&S) -> bool,
) -> Option<S> {
    let t0 = Instant::now();
    loop {
        let st = status();
        if pred(&st) {
            return Some(st);
        }
        if t0.elapsed() > timeout {
            return None;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// The origin of a [`Rebased`] clock, shared with whoever restarts it.
#[derive(Debug, Clone, Default)]
pub struct ClockOrigin(std::sync::Arc<std::sync::Mutex<Duration>>);

impl ClockOrigin {
    /// From now on the rebased clock reads 0 at the moment it reads `now` (its own
    /// reading now): e.g. a session's time starts at 0 whatever ran before on the device.
    pub fn restart(&self, now: Duration) {
        let mut o = self.0.lock().unwrap_or_else(|p| p.into_inner());
        *o += now;
    }

    fn get(&self) -> Duration {
        *self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A clock that reads the time since its [`ClockOrigin`] (the device's clock minus the
/// origin); waits and lateness pass through to the device's clock unchanged in real time.
pub struct Rebased {
    pub inner: Box<dyn Clock>,
    pub origin: ClockOrigin,
}

impl Clock for Rebased {
    fn now(&self) -> Duration {
        self.inner.now().saturating_sub(self.origin.get())
    }
    fn wait_until(&mut self, t: Duration) {
        let o = self.origin.get();
        self.inner.wait_until(t + o);
    }
    fn late_by(&self, deadline: Duration) -> Duration {
        self.inner.late_by(deadline + self.origin.get())
    }
}
