//! Pretraining progress that moves with the work (docs/METHOD.md, "Pretraining"): the
//! simulation counts arms, the identification counts LM epochs within each NN
//! recursion's budget, NN2 counts its epochs. The work runs on worker threads and only
//! bumps [`Counters`]; a reporter turns them into a fraction 0…1 that never goes back
//! and ends at 1.

use std::sync::atomic::{AtomicUsize, Ordering};

/// Share of the bar for simulating the signals, and where NN2's training starts.
const SIMULATE_SHARE: f64 = 0.1;
const NN2_FROM: f64 = 0.9;
/// Report only steps of at least this much (about one line per 1 % of the work).
const MIN_STEP: f64 = 0.01;
const NOT_YET: usize = usize::MAX;

/// What the pretraining has done so far (bumped from any thread).
#[derive(Debug)]
pub struct Counters {
    arms_done: AtomicUsize,
    epochs: AtomicUsize,
    nn_recursions: AtomicUsize,
    /// `epochs` when the last NN recursion ended, and when NN2 started.
    recursion_base: AtomicUsize,
    nn2_base: AtomicUsize,
    finished: AtomicUsize,
}

impl Default for Counters {
    fn default() -> Self {
        Self {
            arms_done: AtomicUsize::new(0),
            epochs: AtomicUsize::new(0),
            nn_recursions: AtomicUsize::new(0),
            recursion_base: AtomicUsize::new(0),
            nn2_base: AtomicUsize::new(NOT_YET),
            finished: AtomicUsize::new(0),
        }
    }
}

impl Counters {
    pub fn arm_simulated(&self) {
        self.arms_done.fetch_add(1, Ordering::SeqCst);
    }
    /// One LM epoch anywhere (NN1, output error, NN2).
    pub fn epoch(&self) {
        self.epochs.fetch_add(1, Ordering::SeqCst);
    }
    /// The NN identification finished a recursion.
    pub fn nn_recursion_done(&self) {
        self.recursion_base
            .store(self.epochs.load(Ordering::SeqCst), Ordering::SeqCst);
        self.nn_recursions.fetch_add(1, Ordering::SeqCst);
    }
    pub fn nn2_started(&self) {
        self.nn2_base
            .store(self.epochs.load(Ordering::SeqCst), Ordering::SeqCst);
    }
    pub fn finish(&self) {
        self.finished.store(1, Ordering::SeqCst);
    }
}

/// The size of the work: arms, NN recursions and their epoch budget, NN2 epochs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    pub arms: usize,
    pub recursions: usize,
    pub epochs_per_recursion: usize,
    pub nn2_epochs: usize,
}

impl Plan {
    /// The fraction done and what is being done.
    pub fn fraction(&self, c: &Counters) -> (f64, String) {
        let ld = |a: &AtomicUsize| a.load(Ordering::SeqCst);
        let within = |n: usize, budget: usize| (n as f64 / budget.max(1) as f64).min(0.95);
        let epochs = ld(&c.epochs);
        if ld(&c.finished) > 0 {
            return (1.0, "done".into());
        }
        let nn2 = ld(&c.nn2_base);
        if nn2 != NOT_YET {
            return (
                NN2_FROM + (1.0 - NN2_FROM) * within(epochs - nn2, self.nn2_epochs),
                "training NN2 (the inverse)".into(),
            );
        }
        let arms = ld(&c.arms_done);
        if arms < self.arms {
            return (
                SIMULATE_SHARE * arms as f64 / self.arms.max(1) as f64,
                format!("simulating the signals, arm {} of {}", arms + 1, self.arms),
            );
        }
        let done = ld(&c.nn_recursions);
        let r = done as f64
            + within(
                epochs.saturating_sub(ld(&c.recursion_base)),
                self.epochs_per_recursion,
            );
        (
            SIMULATE_SHARE
                + (NN2_FROM - SIMULATE_SHARE) * (r / self.recursions.max(1) as f64).min(1.0),
            format!("identification, recursion {}", done + 1),
        )
    }
}

/// Where a [`Reporter`] sends the fraction done and what is being done (pretraining turns
/// it into `PretrainEvent::Progress`).
pub type ReportFn<'a> = &'a (dyn Fn(f64, String) + Sync);

/// Turns [`Counters`] into progress through `report`: forward only, in steps of at least
/// 1 %, and 1 at the end.
pub struct Reporter<'a> {
    plan: Plan,
    report: ReportFn<'a>,
    last: std::sync::Mutex<f64>,
}

impl<'a> Reporter<'a> {
    pub fn new(plan: Plan, report: ReportFn<'a>) -> Self {
        Self {
            plan,
            report,
            last: std::sync::Mutex::new(-1.0),
        }
    }

    /// Report the progress if it moved.
    pub fn poll(&self, c: &Counters) {
        let (f, work) = self.plan.fraction(c);
        let mut last = self.last.lock().unwrap_or_else(|p| p.into_inner());
        if f >= *last + MIN_STEP || (f == 1.0 && *last < 1.0) {
            *last = f;
            (self.report)(f, work);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn the_fraction_only_moves_forward_with_the_epochs_and_ends_at_one() {
        let seen = Mutex::new(Vec::new());
        let report = |fraction: f64, _work: String| seen.lock().unwrap().push(fraction);
        let plan = Plan {
            arms: 2,
            recursions: 4,
            epochs_per_recursion: 100,
            nn2_epochs: 40,
        };
        let r = Reporter::new(plan, &report);
        let c = Counters::default();
        r.poll(&c);
        for _ in 0..2 {
            c.arm_simulated();
            r.poll(&c);
        }
        for _ in 0..3 {
            for _ in 0..70 {
                c.epoch();
                r.poll(&c);
            }
            c.nn_recursion_done();
            r.poll(&c);
        }
        c.nn2_started();
        for _ in 0..40 {
            c.epoch();
            r.poll(&c);
        }
        c.finish();
        r.poll(&c);
        r.poll(&c);
        let v = seen.into_inner().unwrap();
        assert!(v.len() > 40, "{v:?}");
        assert!(v.windows(2).all(|w| w[1] > w[0]), "{v:?}");
        assert_eq!(*v.last().unwrap(), 1.0);
        // Epochs move the bar: no step larger than a recursion's share.
        assert!(v.windows(2).all(|w| w[1] - w[0] <= 0.21), "{v:?}");
    }
}
