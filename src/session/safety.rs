//! The emergency stop and the process-wide stop paths (docs/SAFETY.md).
//!
//! An [`EmergencyStop`] is a shared flag plus the devices' [`StopHandle`]s. Triggering
//! it calls every handle at once — from the key handler, a signal thread or the panic
//! hook — so STOP reaches the stimulator without waiting for the control loop, which
//! also sees the flag on its next tick and ends the trial.

use super::StopCause;
use crate::device::StopHandle;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

#[derive(Clone, Default)]
pub struct EmergencyStop {
    flag: Arc<AtomicBool>,
    cause: Arc<Mutex<Option<StopCause>>>,
    /// The stop paths of the devices in use, each under the id of its registration.
    handles: Arc<Mutex<Vec<(u64, StopHandle)>>>,
    next_id: Arc<std::sync::atomic::AtomicU64>,
    /// Set while a step that may stimulate runs (see [`EmergencyStop::stimulating`]).
    stimulating: Arc<AtomicBool>,
}

/// A device's stop path in an [`EmergencyStop`]; removed when dropped.
pub struct StopRegistration {
    id: u64,
    handles: std::sync::Weak<Mutex<Vec<(u64, StopHandle)>>>,
}

impl Drop for StopRegistration {
    fn drop(&mut self) {
        if let Some(hs) = self.handles.upgrade() {
            hs.lock()
                .unwrap_or_else(|p| p.into_inner())
                .retain(|(id, _)| *id != self.id);
        }
    }
}

impl std::fmt::Debug for StopRegistration {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StopRegistration")
            .field("id", &self.id)
            .finish()
    }
}

/// Marks a stimulating step for as long as it lives (see [`EmergencyStop::stimulating`]).
pub struct Stimulating(Arc<AtomicBool>);
impl Drop for Stimulating {
    fn drop(&mut self) {
        self.0.store(false, Ordering::SeqCst);
    }
}

impl std::fmt::Debug for EmergencyStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmergencyStop")
            .field("triggered", &self.is_triggered())
            .finish()
    }
}

impl EmergencyStop {
    pub fn new() -> Self {
        Self::default()
    }

    /// Register a device's stop path for as long as the returned registration lives:
    /// held with the devices, dropped with them, so a stop reaches only the devices in
    /// use and an old port's writer is not kept open by the stop.
    #[must_use = "the stop path is removed when the registration is dropped"]
    pub fn register(&self, h: StopHandle) -> StopRegistration {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        self.handles
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((id, h));
        StopRegistration {
            id,
            handles: Arc::downgrade(&self.handles),
        }
    }

    /// How many device stop paths are registered now.
    pub fn registered(&self) -> usize {
        self.handles.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// Stop now: set the flag, remember the first cause, call every device stop handle.
    pub fn trigger(&self, cause: StopCause) {
        {
            let mut c = self.cause.lock().unwrap_or_else(|p| p.into_inner());
            if c.is_none() {
                *c = Some(cause);
            }
        }
        self.flag.store(true, Ordering::SeqCst);
        self.call_handles();
    }

    /// Call the device stop handles without changing the flag (drop guards, exit paths).
    pub fn call_handles(&self) {
        // try_lock: a panic while the list is being edited must not deadlock the hook.
        if let Ok(hs) = self.handles.try_lock() {
            for (_, h) in hs.iter() {
                h();
            }
        }
    }

    /// Mark a step that may stimulate (electrode check, session) until the guard drops.
    /// A signal outside such a step may end the process at once; inside it the step
    /// ends first, so its record says why (see [`install_stop_paths`]).
    pub fn stimulating(&self) -> Stimulating {
        self.stimulating.store(true, Ordering::SeqCst);
        Stimulating(self.stimulating.clone())
    }

    pub fn is_stimulating(&self) -> bool {
        self.stimulating.load(Ordering::SeqCst)
    }

    /// The shared stop flag itself (for steps that take an `&AtomicBool`, e.g. the
    /// electrode check).
    pub fn flag(&self) -> &AtomicBool {
        &self.flag
    }

    pub fn is_triggered(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }

    pub fn cause(&self) -> Option<StopCause> {
        self.cause.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// The operator acknowledged the stop: allow a new start.
    pub fn acknowledge(&self) {
        *self.cause.lock().unwrap_or_else(|p| p.into_inner()) = None;
        self.flag.store(false, Ordering::SeqCst);
    }
}

/// The signals that stop stimulation: Ctrl-C, `kill`, and an SSH session that drops.
pub const STOP_SIGNALS: [i32; 3] = [
    signal_hook::consts::SIGINT,
    signal_hook::consts::SIGTERM,
    signal_hook::consts::SIGHUP,
];

fn signal_name(sig: i32) -> &'static str {
    match sig {
        signal_hook::consts::SIGINT => "SIGINT",
        signal_hook::consts::SIGTERM => "SIGTERM",
        signal_hook::consts::SIGHUP => "SIGHUP",
        _ => "signal",
    }
}

/// Closes the signal thread when dropped (the TUI on exit); headless front ends keep
/// theirs for the life of the process.
pub struct SignalGuard(signal_hook::iterator::Handle);
impl Drop for SignalGuard {
    fn drop(&mut self) {
        self.0.close();
    }
}

/// The one place signal handlers are installed: SIGINT, SIGTERM and SIGHUP call `stop`
/// with the signal's cause from a dedicated thread — STOP reaches the stimulator from
/// there, never through a UI or the control loop's queue — and then `after(name)` (the
/// TUI leaves its loop, a headless front end may exit).
pub fn install_stop_paths(
    stop: impl Fn(StopCause) + Send + 'static,
    after: impl Fn(&str) + Send + 'static,
) -> std::io::Result<SignalGuard> {
    let mut signals = signal_hook::iterator::Signals::new(STOP_SIGNALS)?;
    let handle = signals.handle();
    std::thread::Builder::new()
        .name("fes-ilc-signals".into())
        .spawn(move || {
            for sig in signals.forever() {
                let name = signal_name(sig);
                stop(StopCause::Signal { name: name.into() });
                after(name);
            }
        })?;
    Ok(SignalGuard(handle))
}

/// [`install_stop_paths`] for `run` and `script`: a signal always stops stimulation; one
/// outside a stimulating step (see [`EmergencyStop::stimulating`]) also ends the process
/// with status 130 at once — files are only ever replaced atomically — while inside one
/// the step ends by itself and its record names the signal.
pub fn install_headless_stop_paths(estop: &EmergencyStop) -> std::io::Result<()> {
    let (e, f) = (estop.clone(), estop.clone());
    let guard = install_stop_paths(
        move |c| e.trigger(c),
        move |name| {
            if !f.is_stimulating() {
                // Said, not only an exit status: e.g. Ctrl-C during pretraining.
                eprintln!(
                    "fes-ilc: {name}: stopped before stimulation (nothing was stimulating; pretraining, if it ran, is not cached)"
                );
                std::process::exit(130);
            }
        },
    )?;
    // For the life of the process.
    std::mem::forget(guard);
    Ok(())
}

static GLOBAL: OnceLock<EmergencyStop> = OnceLock::new();

/// The process-wide emergency stop the panic hook uses.
pub fn global() -> &'static EmergencyStop {
    GLOBAL.get_or_init(EmergencyStop::new)
}

type PanicHook = Box<dyn Fn(&std::panic::PanicHookInfo<'_>) + Sync + Send + 'static>;

static PANICKED: AtomicBool = AtomicBool::new(false);

/// Whether any thread of this process has panicked: a front end whose worker thread
/// died must not report success (the binary exits non-zero).
pub fn panicked() -> bool {
    PANICKED.load(Ordering::SeqCst)
}

/// The process-wide panic hook (the binary's `main` installs it first):
/// stops stimulation through [`global`], then runs the previous hook.
pub fn install_panic_hook() {
    // Kept for the life of the process.
    std::mem::forget(install_panic_hook_with(|c| global().trigger(c), || {}));
}

/// Puts the previous panic hook back when dropped.
pub struct PanicHookGuard(Arc<Mutex<Option<PanicHook>>>);
impl Drop for PanicHookGuard {
    fn drop(&mut self) {
        if let Ok(mut g) = self.0.lock()
            && let Some(h) = g.take()
        {
            std::panic::set_hook(h);
        }
    }
}

/// The one panic hook: a panic anywhere calls `stop` FIRST, then `restore` (the TUI
/// passes its terminal restore, so the message prints on a usable screen), then the
/// previous hook. A panic from a closed stdout pipe (`fes-ilc … --json | head`) ends the
/// process quietly with status 141, like any Unix filter, after the stop.
pub fn install_panic_hook_with(
    stop: impl Fn(StopCause) + Send + Sync + 'static,
    restore: impl Fn() + Send + Sync + 'static,
) -> PanicHookGuard {
    let prev: Arc<Mutex<Option<PanicHook>>> = Arc::new(Mutex::new(Some(std::panic::take_hook())));
    let p = prev.clone();
    std::panic::set_hook(Box::new(move |info| {
        PANICKED.store(true, Ordering::SeqCst);
        stop(StopCause::Panic {
            message: info.to_string(),
        });
        restore();
        if is_broken_stdout(&info.to_string()) {
            std::process::exit(141);
        }
        if let Ok(g) = p.try_lock()
            && let Some(h) = g.as_ref()
        {
            h(info);
        }
    }));
    PanicHookGuard(prev)
}

/// Whether a panic message is Rust's "failed printing to stdout: Broken pipe".
fn is_broken_stdout(message: &str) -> bool {
    message.contains("failed printing to stdout") && message.contains("Broken pipe")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    #[test]
    fn only_a_broken_stdout_pipe_counts_as_a_closed_reader() {
        assert!(is_broken_stdout(
            "panicked at library/std/src/io/stdio.rs:1165:9:\nfailed printing to stdout: Broken pipe (os error 32)"
        ));
        assert!(!is_broken_stdout("index out of bounds"));
        assert!(!is_broken_stdout(
            "failed printing to stdout: No space left on device"
        ));
    }

    #[test]
    fn a_panic_stops_first_then_restores_the_terminal_then_reports() {
        let order = Arc::new(Mutex::new(Vec::new()));
        let me = std::thread::current().id();
        let (o1, o2) = (order.clone(), order.clone());
        let guard = install_panic_hook_with(
            move |c| {
                if std::thread::current().id() == me {
                    o1.lock().unwrap().push(format!("stop {c}"));
                }
            },
            move || {
                if std::thread::current().id() == me {
                    o2.lock().unwrap().push("restore".to_string());
                }
            },
        );
        let r = std::panic::catch_unwind(|| panic!("boom"));
        drop(guard);
        assert!(r.is_err());
        let order = order.lock().unwrap().clone();
        assert_eq!(order.len(), 2, "{order:?}");
        assert!(
            order[0].starts_with("stop") && order[0].contains("boom"),
            "{order:?}"
        );
        assert_eq!(order[1], "restore");
        assert!(panicked());
    }

    #[test]
    fn trigger_calls_handles_and_keeps_first_cause() {
        let e = EmergencyStop::new();
        let n = Arc::new(AtomicUsize::new(0));
        let n2 = n.clone();
        let reg = e.register(Arc::new(move || {
            n2.fetch_add(1, Ordering::SeqCst);
        }));
        e.trigger(StopCause::Operator);
        e.trigger(StopCause::Signal {
            name: "SIGTERM".into(),
        });
        assert!(e.is_triggered());
        assert_eq!(e.cause(), Some(StopCause::Operator));
        assert_eq!(n.load(Ordering::SeqCst), 2);
        e.acknowledge();
        assert!(!e.is_triggered());
        drop(reg);
    }

    #[test]
    fn a_dropped_registration_no_longer_receives_the_stop() {
        let e = EmergencyStop::new();
        let calls = |n: &Arc<AtomicUsize>| {
            let n = n.clone();
            Arc::new(move || {
                n.fetch_add(1, Ordering::SeqCst);
            }) as StopHandle
        };
        let (old, new) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
        let old_reg = e.register(calls(&old));
        let _new_reg = e.register(calls(&new));
        assert_eq!(e.registered(), 2);
        drop(old_reg);
        assert_eq!(e.registered(), 1);
        e.trigger(StopCause::Operator);
        assert_eq!(
            old.load(Ordering::SeqCst),
            0,
            "the old device is not in use"
        );
        assert_eq!(new.load(Ordering::SeqCst), 1);
    }
}
