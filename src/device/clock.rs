//! Real time for hardware: absolute deadlines from a monotonic start, so sleep jitter
//! never accumulates over a 24 s trial (docs/SAFETY.md, issue: real-time loop).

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
