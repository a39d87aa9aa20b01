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
    handles: Arc<Mutex<Vec<StopHandle>>>,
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

    /// Register a device's stop path.
    pub fn add_handle(&self, h: StopHandle) {
        self.handles
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(h);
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
            for h in hs.iter() {
                h();
            }
        }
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

    /// SIGINT, SIGTERM and SIGHUP (an SSH session that drops) trigger this stop from a
    /// dedicated thread; `after` runs next (e.g. to restore the terminal and exit).
    pub fn install_signal_handlers(
        &self,
        after: impl Fn(i32) + Send + 'static,
    ) -> std::io::Result<()> {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])?;
        let me = self.clone();
        std::thread::Builder::new()
            .name("fes-ilc-signals".into())
            .spawn(move || {
                for sig in signals.forever() {
                    let name = match sig {
                        SIGINT => "SIGINT",
                        SIGTERM => "SIGTERM",
                        SIGHUP => "SIGHUP",
                        _ => "signal",
                    };
                    me.trigger(StopCause::Signal { name: name.into() });
                    after(sig);
                }
            })?;
        Ok(())
    }
}

static GLOBAL: OnceLock<EmergencyStop> = OnceLock::new();

/// The process-wide emergency stop the panic hook uses.
pub fn global() -> &'static EmergencyStop {
    GLOBAL.get_or_init(EmergencyStop::new)
}

/// Install a panic hook that stops stimulation first, then runs the previous hook.
pub fn install_panic_hook() {
    let prev = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        global().trigger(StopCause::Panic {
            message: info.to_string(),
        });
        // `fes-ilc … --json | head`: the reader went away. Stimulation is stopped
        // (above); end quietly like any Unix filter instead of printing a backtrace.
        if is_broken_stdout(&info.to_string()) {
            std::process::exit(141);
        }
        prev(info);
    }));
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
    fn trigger_calls_handles_and_keeps_first_cause() {
        let e = EmergencyStop::new();
        let n = Arc::new(AtomicUsize::new(0));
        let n2 = n.clone();
        e.add_handle(Arc::new(move || {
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
    }
}
