//! The terminal front end: raw mode + alternate screen, an input thread that calls the
//! stop callback directly on Space/Esc/Ctrl-C (never queued behind rendering), signal
//! handling (SIGINT/SIGTERM/SIGHUP stop, then exit), a panic hook that stops first and
//! restores the terminal second, and a redraw at most every [`FRAME_MIN`] and only when
//! the state changed.

pub use super::app::wall_clock_now;
use super::app::{App, UiCommand};
use super::keys;
use super::render;
use super::update::{Msg, update};
use crate::session::StopCause;
use anyhow::Context;
use ratatui::crossterm::event::{self, Event};
use ratatui::crossterm::{execute, terminal};
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// The stop callback: stops stimulation from any thread, never blocks long, never panics.
/// It gets the cause (operator key, signal, panic) so the record names the real one.
pub type EStop = Arc<dyn Fn(StopCause) + Send + Sync>;

/// Minimum time between two frames (≤ 30 fps).
pub const FRAME_MIN: Duration = Duration::from_millis(34);
/// How often the input thread wakes to check for shutdown.
pub const INPUT_POLL: Duration = Duration::from_millis(20);

fn restore_terminal() {
    let _ = terminal::disable_raw_mode();
    let mut out = std::io::stdout();
    let _ = execute!(
        out,
        terminal::LeaveAlternateScreen,
        ratatui::crossterm::cursor::Show
    );
    let _ = out.flush();
}

/// Restores the terminal when dropped (normal exit, error, unwinding).
struct TerminalGuard;
impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

fn stamp_stop(app: &mut App) {
    if let Some(s) = &mut app.stopped
        && s.wall_clock.is_none()
    {
        s.wall_clock = Some(wall_clock_now());
    }
}

/// How often time passes for the screen when nothing else happens.
pub const TICK: Duration = Duration::from_millis(250);

/// Run the TUI until the operator quits, a signal arrives, or every sender of `rx` is gone.
///
/// * `rx`/`tx`: the loop's one channel. The integration sends workflow events and its
///   command thread's answers on clones of `tx`; the loop adds keys (from its input
///   thread, which calls `estop` first for Space/Esc/Ctrl-C), ticks and signals. Every
///   message goes through [`update`], in order.
/// * `commands`: [`UiCommand`]s to the core; `EmergencyStop` is sent after `estop` has
///   already been called directly.
/// * `estop`: stops stimulation now (shared stop flag + STOP to the stimulator).
/// * `app`: the initial state (theme, demo flag, view models filled so far).
pub fn run_tui(
    rx: Receiver<Msg>,
    tx: Sender<Msg>,
    commands: Sender<UiCommand>,
    estop: EStop,
    mut app: App,
) -> anyhow::Result<()> {
    // A panic stops stimulation first, then restores the terminal (docs/SAFETY.md).
    let panic_hook = {
        let estop = estop.clone();
        crate::session::safety::install_panic_hook_with(move |c| estop(c), restore_terminal)
    };
    terminal::enable_raw_mode().context("cannot put the terminal in raw mode")?;
    let _guard = TerminalGuard;
    execute!(std::io::stdout(), terminal::EnterAlternateScreen)
        .context("cannot enter the alternate screen")?;
    let backend = ratatui::backend::CrosstermBackend::new(std::io::stdout());
    let mut term = ratatui::Terminal::new(backend).context("terminal")?;
    term.clear()?;

    let shutdown = Arc::new(AtomicBool::new(false));

    // Input thread: the emergency stop is acted on here, before anything is queued.
    let input = {
        let tx = tx.clone();
        let estop = estop.clone();
        let shutdown = shutdown.clone();
        std::thread::Builder::new()
            .name("tui-input".into())
            .spawn(move || {
                while !shutdown.load(Ordering::Relaxed) {
                    match event::poll(INPUT_POLL) {
                        Ok(true) => match event::read() {
                            Ok(Event::Key(k)) => {
                                if keys::is_emergency_stop(&k) {
                                    estop(StopCause::Operator);
                                }
                                if tx.send(Msg::Key(k)).is_err() {
                                    break;
                                }
                            }
                            Ok(Event::Resize(..)) => {
                                let _ = tx.send(Msg::Resize);
                            }
                            Ok(_) => {}
                            Err(_) => break,
                        },
                        Ok(false) => {}
                        Err(_) => break,
                    }
                }
            })?
    };
    // Ticks: the clocks move while nothing else happens.
    {
        let tx = tx.clone();
        let shutdown = shutdown.clone();
        std::thread::Builder::new()
            .name("tui-tick".into())
            .spawn(move || {
                while !shutdown.load(Ordering::Relaxed) && tx.send(Msg::Tick).is_ok() {
                    std::thread::sleep(TICK);
                }
            })?;
    }
    // Signals: stop stimulation directly from the signal thread, then leave the loop.
    let signals = {
        let tx = std::sync::Mutex::new(tx.clone());
        let estop = estop.clone();
        crate::session::safety::install_stop_paths(
            move |c| estop(c),
            move |name| {
                if let Ok(tx) = tx.lock() {
                    let _ = tx.send(Msg::Signal(name.into()));
                }
            },
        )
        .context("cannot install signal handlers")?
    };
    drop(tx);

    let result = (|| -> anyhow::Result<()> {
        let mut dirty = true;
        let mut last_draw = Instant::now()
            .checked_sub(FRAME_MIN)
            .unwrap_or_else(Instant::now);
        loop {
            let wait = FRAME_MIN.saturating_sub(last_draw.elapsed());
            let first = match rx.recv_timeout(if dirty { wait } else { FRAME_MIN }) {
                Ok(m) => Some(m),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let mut batch: Vec<Msg> = first.into_iter().collect();
            batch.extend(rx.try_iter().take(4096));
            for m in batch {
                dirty = true;
                for c in update(&mut app, m) {
                    let quit = matches!(c, UiCommand::Quit | UiCommand::StopBySignal(_));
                    if c == UiCommand::Quit {
                        // Belt and braces: never leave with output on.
                        estop(StopCause::Operator);
                    }
                    let _ = commands.send(c);
                    if quit {
                        return Ok(());
                    }
                }
                stamp_stop(&mut app);
            }
            // A panic in a worker thread (the hook has stopped stimulation and printed
            // it): leave instead of showing a screen nothing drives any more.
            if crate::session::safety::panicked() {
                anyhow::bail!("an internal error (panic) stopped stimulation");
            }
            if dirty && last_draw.elapsed() >= FRAME_MIN {
                term.draw(|f| render::render(f, &app))?;
                last_draw = Instant::now();
                dirty = false;
            }
        }
    })();

    shutdown.store(true, Ordering::Relaxed);
    drop(signals);
    // After a hang-up the terminal is gone: ratatui's drop would report the failed
    // cursor restore with `eprintln!`, which panics on a dead terminal (EIO) and would
    // take the process down before the record is closed. Restore it here, quietly.
    if term.show_cursor().is_err() {
        std::mem::forget(term);
    } else {
        drop(term);
    }
    // Don't join the input thread: once the terminal hangs up (SSH drop, tmux killed)
    // crossterm's read can spin inside without returning, and joining it kept the process
    // alive at 100 % CPU. The thread ends with the process.
    drop(input);
    drop(_guard);
    drop(panic_hook);
    result
}

#[cfg(test)]
mod tests {
    #[test]
    fn wall_clock_is_hh_mm_ss() {
        let s = super::wall_clock_now();
        let b = s.as_bytes();
        assert!(s.len() >= 8, "{s}");
        assert_eq!((b[2], b[5]), (b':', b':'), "{s}");
    }
}
