//! What the app shows an operator must be true: output 0 when
//! output is 0, no "zeroed" before zeroing, no "stimulation is on" at 0 µs, a session
//! clock per session, stopped sessions shown as stopped.

use crate::common::fixtures;
use fes_ilc::session::{SessionEvent, StopCause};
use fes_ilc::tui::app::{Overlay, Step, ZeroingResult};
use fes_ilc::tui::render::{buffer_to_string, render_to_buffer};
use fes_ilc::tui::{App, Theme};
use fes_ilc::tui::{Msg, update};
use fixtures::session_events;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

fn screen(app: &App) -> String {
    buffer_to_string(&render_to_buffer(app, 120, 40))
}

fn space() -> KeyEvent {
    KeyEvent::new(KeyCode::Char(' '), KeyModifiers::NONE)
}

#[test]
fn electrode_gauge_shows_zero_after_an_emergency_stop() {
    let mut a = fixtures::app(Theme::monochrome());
    fixtures::fill_electrodes(&mut a, false);
    a.goto(Step::Electrodes);
    let last = a.electrodes.pw_us.last().unwrap().1;
    assert!(last > 100.0);
    assert!(screen(&a).contains(&format!(" {last:.0} / ")));
    update(&mut a, Msg::Key(space()));
    let s = screen(&a);
    assert!(s.contains("STOPPED 0 µs"), "{s}");
    assert!(!s.contains(&format!(" {last:.0} / ")), "{s}");
    assert!(s.contains(" 0 / "), "{s}");
}

#[test]
fn the_live_angle_says_zeroed_only_after_zeroing() {
    let mut a = fixtures::app(Theme::monochrome());
    fixtures::fill_zeroing(&mut a, None);
    a.goto(Step::Zeroing);
    let s = screen(&a);
    assert!(s.contains("0.3° (not zeroed yet)"), "{s}");
    fixtures::fill_zeroing(
        &mut a,
        Some(ZeroingResult::Accepted {
            offset_deg: 3.2,
            at: "10:41".into(),
        }),
    );
    assert!(screen(&a).contains("0.3° (zeroed)"));
}

#[test]
fn quitting_while_paused_does_not_claim_stimulation_is_on() {
    let mut evs = session_events(10, 3, None, Some(8.0), false);
    evs.push(SessionEvent::Paused {
        iteration: 3,
        t_s: 80.0,
    });
    let mut a = fixtures::session_app(Theme::monochrome(), &evs);
    a.overlay = Some(Overlay::QuitConfirm);
    let s = screen(&a);
    assert!(!s.contains("Stimulati"), "{s}");
    assert!(s.contains("Output 0 µs, session open"), "{s}");
}

#[test]
fn the_session_clock_starts_at_each_session() {
    let mut a = fixtures::session_app(Theme::monochrome(), &session_events(3, 3, None, None, true));
    let t_end = a.session.t_s;
    assert!(t_end > 60.0);
    // A second session on the same device clock, stopped 3.4 s after its start.
    for ev in session_events(10, 0, Some(0.1), None, false) {
        let ev = match ev {
            SessionEvent::TrialStarted {
                iteration,
                iterations,
                t_s,
                samples,
                desired_rad,
            } => SessionEvent::TrialStarted {
                iteration,
                iterations,
                t_s: t_s + t_end,
                samples,
                desired_rad,
            },
            SessionEvent::Sample {
                iteration,
                k,
                t_s,
                desired_rad,
                angle_rad,
                pulse_width_us,
                control_signal,
            } => SessionEvent::Sample {
                iteration,
                k,
                t_s: t_s + t_end,
                desired_rad,
                angle_rad,
                pulse_width_us,
                control_signal,
            },
            other => other,
        };
        update(&mut a, Msg::Session((ev).clone()));
    }
    update(
        &mut a,
        Msg::Session(SessionEvent::Stopped {
            t_s: t_end + 3.4,
            cause: StopCause::Operator,
        }),
    );
    let t = a.stopped.as_ref().unwrap().t_s.unwrap();
    assert!((t - 3.4).abs() < 1e-9, "stop at session time {t}");
    assert!(screen(&a).contains("session 3.4 s") || screen(&a).contains("session time 3.4 s"));
}

#[test]
fn a_stopped_session_is_shown_stopped_on_the_summary() {
    let mut evs = session_events(10, 3, Some(0.5), None, false);
    evs.push(SessionEvent::Stopped {
        t_s: 130.0,
        cause: StopCause::Operator,
    });
    evs.push(SessionEvent::Finished {
        t_s: 130.1,
        completed: false,
        summary: None,
    });
    let mut a = fixtures::session_app(Theme::monochrome(), &evs);
    a.stopped = None; // acknowledged
    a.goto(Step::Summary);
    let s = screen(&a);
    assert!(!s.contains("Session 3/10 ✓"), "{s}");
    assert!(s.contains("■ stopped"), "{s}");
    assert!(s.contains("session STOPPED early"), "{s}");
    assert!(s.contains("cause: "), "{s}");
    assert!(s.contains("completed 3 of 10 trials"), "{s}");
    assert!(s.contains("peak "), "{s}");
    assert!(s.contains("stimulation "), "{s}");
}

#[test]
fn session_screen_shows_whole_session_progress_and_labels_the_live_trial() {
    let a = fixtures::session_app(
        Theme::monochrome(),
        &session_events(10, 3, Some(0.5), None, false),
    );
    let s = screen(&a);
    assert!(s.contains("session "), "{s}");
    assert!(s.contains(" left"), "{s}");
    assert!(s.contains(" 4 so far "), "{s}");
    assert!(!s.contains("RMSE now"), "{s}");
    assert!(!s.contains('…'), "{s}");
    assert!(s.contains("learning step β"), "{s}");
}

#[test]
fn new_session_from_the_summary_waits_on_the_start_screen() {
    let mut a = fixtures::session_app(Theme::monochrome(), &session_events(3, 3, None, None, true));
    a.goto(Step::Summary);
    let key = |c: KeyCode| KeyEvent::new(c, KeyModifiers::NONE);
    let cmds = update(&mut a, Msg::Key(key(KeyCode::Char('r'))));
    assert!(cmds.is_empty(), "r started something: {cmds:?}");
    assert_eq!(a.step(), Step::Session);
    assert!(screen(&a).contains("Session — Enter starts"));
    // A second r does not start either; Enter does.
    assert!(update(&mut a, Msg::Key(key(KeyCode::Char('r')))).is_empty());
    let cmds = update(&mut a, Msg::Key(key(KeyCode::Enter)));
    assert_eq!(
        cmds,
        vec![fes_ilc::tui::app::UiCommand::StartStep(Step::Session)]
    );
}

/// The start screen shows what will run — the profile's controller (a
/// typed `--controller` it does not run is refused with a message), trajectory, trials,
/// duration, max pulse width, and current/frequency on stimulators that have them.
#[test]
fn the_start_screen_shows_what_will_run() {
    use fes_ilc::profile::{ArmSide, Profile};
    use fes_ilc::workflow::WorkflowEvent;
    let mut a = fixtures::app(Theme::monochrome());
    a.session.typed_controller = Some("ppoilc".into());
    a.session.controller = "PPOILC".into();
    let mut p = Profile::new_sim("S-017", "stroke-1", ArmSide::Left).unwrap();
    p.controller.name = "npoilc".parse().unwrap();
    p.session.iterations = 6;
    p.session.trial_s = 20.0;
    p.session.rest_s = 10.0;
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Profile {
            profile: Box::new(p.clone()),
            saved: None,
        }),
    );
    a.goto(Step::Session);
    let s = screen(&a);
    assert!(s.contains("controller  NPOILC"), "{s}");
    assert!(
        !s.contains("PPOILC"),
        "the typed controller is not shown as running:\n{s}"
    );
    assert!(s.contains("--controller ppoilc not applied"), "{s}");
    // Rests lengthen up to three times the rest when the muscle tires.
    assert!(s.contains("6 × 20 s, rest 10–30 s"), "{s}");
    // 6 × 20 s + 5 × 10 s = 170 s (at the profile's rest).
    assert!(s.contains("about 2:50 min"), "{s}");
    assert!(
        s.contains(&format!("{} µs", p.stimulation.max_pw_us)),
        "{s}"
    );
    assert!(!s.contains(" mA"), "no current on a sim device:\n{s}");
    // A current-set stimulator: its current and frequency; the same controller typed:
    // nothing refused.
    p.device.stimulator = "rehastim2:/dev/ttyUSB0".parse().unwrap();
    p.stimulation.current_ma = Some(22.0);
    a.session.typed_controller = Some("npoilc".into());
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Profile {
            profile: Box::new(p),
            saved: None,
        }),
    );
    let s = screen(&a);
    assert!(s.contains("22 mA · 40 Hz"), "{s}");
    assert!(!s.contains("not applied"), "{s}");
    // At 80×24 the panel fits with its start key.
    let small = buffer_to_string(&render_to_buffer(&a, 80, 24));
    assert!(small.contains("Enter starts stimulating"), "{small}");
}

/// The electrode check says what to watch for and when the ramp stops,
/// and its cap is the profile's maximum before the start and after it.
#[test]
fn the_electrode_check_says_what_to_watch_and_keeps_its_cap() {
    use fes_ilc::profile::{ArmSide, Profile};
    use fes_ilc::workflow::{ElectrodeEvent, WorkflowEvent, WorkflowStep};
    let mut a = App::new(Theme::monochrome(), false);
    let mut p = Profile::new_sim("S-017", "unimpaired-1", ArmSide::Left).unwrap();
    p.stimulation.max_pw_us = 550;
    p.range_of_motion.max_deg = 25.0;
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Profile {
            profile: Box::new(p),
            saved: None,
        }),
    );
    a.goto(Step::Electrodes);
    let before = screen(&a);
    assert!(before.contains("cap 550 µs"), "{before}");
    assert!(before.contains("watch for"), "{before}");
    assert!(before.contains("twitch"), "{before}");
    // 25° from the ROM (below the check's own 30°).
    assert!(before.contains("at 25°, or at the cap"), "{before}");
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::StepStarted(WorkflowStep::Electrodes)),
    );
    update(
        &mut a,
        Msg::Workflow(WorkflowEvent::Electrodes(ElectrodeEvent::Started {
            ramp_us_per_s: 20.0,
            cap_us: 550.0,
            warning: None,
        })),
    );
    let during = screen(&a);
    assert!(during.contains("cap 550 µs"), "{during}");
    assert!(during.contains("Space stops at once"), "{during}");
}

/// A loaded model shows its fit quality and where it came from.
#[test]
fn a_loaded_model_shows_its_fit_and_origin() {
    use fes_ilc::workflow::{ModelEvent, WorkflowEvent, WorkflowStep};
    let mut a = fixtures::app(Theme::monochrome());
    a.goto(Step::Model);
    for ev in [
        WorkflowEvent::StepStarted(WorkflowStep::Model),
        WorkflowEvent::Model(ModelEvent::Started {
            source: "loading the profile's model /m/S-017.json".into(),
        }),
        WorkflowEvent::Model(ModelEvent::Ready {
            source: "profile model /m/S-017.json (sha256 ok)".into(),
            nn_e_mse_rad2: Some(1.2e-4),
            poly_e_mse_rad2: Some(3.4e-4),
            provenance:
                "pretrained on stroke-1 · 300 signals · seed 1 · fes-ilc 0.4.0 · 2 online updates"
                    .into(),
            calibration: None,
            calibrates: false,
        }),
    ] {
        update(&mut a, Msg::Workflow(ev));
    }
    let s = screen(&a);
    assert!(s.contains("pretrained on stroke-1 · 300 signals"), "{s}");
    assert!(s.contains("fit: test e_MSE 1.20e-4 rad²"), "{s}");
    assert!(
        s.contains("1.200e-4") && s.contains("3.400e-4"),
        "NN and polynomial rows:\n{s}"
    );
    assert!(
        s.contains("a loaded model keeps its final test e_MSE"),
        "{s}"
    );
}

/// A tmux server of its own (its own socket) running the app at 80×24.
struct Tmux {
    socket: String,
}

impl Tmux {
    /// The app in a tmux session; fails where tmux is missing (the test is
    /// `#[ignore = "needs tmux"]`, run with `--include-ignored`).
    fn start(args: &str) -> Tmux {
        let ok = std::process::Command::new("tmux")
            .arg("-V")
            .output()
            .is_ok_and(|o| o.status.success());
        assert!(ok, "tmux is not installed (.ci/run installs it)");
        // One server per test: tests of this binary run in parallel.
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let socket = format!("fes-ilc-ux-{}-{n}", std::process::id());
        let shell = format!(
            "env TERM=xterm-256color '{}' {args}; sleep 600",
            env!("CARGO_BIN_EXE_fes-ilc")
        );
        let st = std::process::Command::new("tmux")
            .args(["-L", &socket, "-f", "/dev/null", "new-session", "-d"])
            .args(["-x", "80", "-y", "24", "-s", "ux", "sh", "-c", &shell])
            .status()
            .unwrap();
        assert!(st.success());
        Tmux { socket }
    }

    fn capture(&self) -> String {
        let o = std::process::Command::new("tmux")
            .args(["-L", &self.socket, "capture-pane", "-p", "-t", "ux"])
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    fn send(&self, keys: &[&str]) {
        for k in keys {
            let st = std::process::Command::new("tmux")
                .args(["-L", &self.socket, "send-keys", "-t", "ux", k])
                .status()
                .unwrap();
            assert!(st.success());
        }
    }

    /// Poll until `pred` holds on the screen (a generous bound, not a speed check).
    fn wait_for(&self, what: &str, pred: impl Fn(&str) -> bool) -> String {
        let t0 = std::time::Instant::now();
        loop {
            let s = self.capture();
            if pred(&s) {
                return s;
            }
            assert!(
                t0.elapsed() < std::time::Duration::from_secs(60),
                "waiting for {what}; screen:\n{s}"
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = std::process::Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .status();
    }
}

fn profile_toml(dir: &std::path::Path, id: &str) -> fes_ilc::profile::Profile {
    fes_ilc::profile::Profile::load(&dir.join(format!("{id}.toml"))).unwrap()
}

/// In the real binary: a new profile chooses its subject and arm, its
/// limits follow the subject, the header shows it at once, and switching its device to
/// stroke-1 does not keep unimpaired-1's 550 µs and range of motion.
#[test]
#[ignore = "needs tmux"]
fn a_new_profile_chooses_subject_and_arm_and_its_limits_follow_the_device() {
    let profiles = tempfile::tempdir().unwrap();
    let records = tempfile::tempdir().unwrap();
    let t = Tmux::start(&format!(
        "--profiles '{}' --records '{}'",
        profiles.path().display(),
        records.path().display()
    ));
    t.wait_for("the Subject screen", |s| s.contains("Subject"));
    t.send(&["n"]);
    t.wait_for("the id prompt", |s| s.contains("New profile"));
    t.send(&["S-019", "Enter"]);
    let s = t.wait_for("the subject list with limits", |s| {
        s.contains("subject or device") && s.contains("max 550 µs")
    });
    assert!(s.contains("sim:stroke-1 · max 600 µs"), "{s}");
    assert!(s.contains("subject file"), "{s}");
    // unimpaired-1 (the first), right arm.
    t.send(&["Enter"]);
    t.wait_for("the arm list", |s| s.contains("right arm"));
    t.send(&["Down", "Enter"]);
    let s = t.wait_for("the header naming the new profile", |s| {
        s.lines()
            .next()
            .is_some_and(|h| h.contains("S-019 (right arm)"))
    });
    assert!(
        s.lines().next().unwrap().contains("sim:unimpaired-1"),
        "{s}"
    );
    let p = t_wait_profile(profiles.path(), "S-019", |p| {
        p.arm == fes_ilc::profile::ArmSide::Right
    });
    let u1 = fes_ilc::profile::Profile::new_sim("x", "unimpaired-1", p.arm).unwrap();
    assert_eq!(p.stimulation.max_pw_us, 550);
    assert_eq!(p.range_of_motion, u1.range_of_motion);
    // Now its device: stroke-1. Its limits come along.
    t.send(&["d"]);
    t.wait_for("the device list", |s| s.contains("Device of S-019"));
    t.send(&["Down", "Down", "Enter"]);
    let p = t_wait_profile(profiles.path(), "S-019", |p| {
        p.device.stimulator == "sim:stroke-1"
    });
    let s1 = fes_ilc::profile::Profile::new_sim("x", "stroke-1", p.arm).unwrap();
    assert_eq!(p.stimulation.max_pw_us, s1.stimulation.max_pw_us);
    assert_ne!(p.stimulation.max_pw_us, 550);
    assert_eq!(p.range_of_motion, s1.range_of_motion);
    t.wait_for("the header with stroke-1", |s| {
        s.lines().next().is_some_and(|h| h.contains("sim:stroke-1"))
    });
}

/// The profile file once `pred` holds (the control thread writes it).
fn t_wait_profile(
    dir: &std::path::Path,
    id: &str,
    pred: impl Fn(&fes_ilc::profile::Profile) -> bool,
) -> fes_ilc::profile::Profile {
    let t0 = std::time::Instant::now();
    loop {
        if dir.join(format!("{id}.toml")).exists() {
            let p = profile_toml(dir, id);
            if pred(&p) {
                return p;
            }
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(60),
            "profile {id} never matched"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// In the real binary at 80×24: a RehaStim2 profile without a current says NOT READY
/// with the setting to make (no lost link, no tick on Subject); the `e` editor reaches
/// the current, refuses one above the device's limit, and with a good one the header
/// says connected.
#[test]
#[ignore = "needs tmux"]
fn a_rehastim2_profile_is_not_ready_until_the_editor_sets_its_current() {
    use fes_ilc::device::sciencemode::emu::{EmulatedRig, ThreadedEmulator};
    use fes_ilc::device::sciencemode::sm2_emulator::Sm2Device;
    let profiles = tempfile::tempdir().unwrap();
    let records = tempfile::tempdir().unwrap();
    let emu = ThreadedEmulator::spawn(
        EmulatedRig::new(Box::new(Sm2Device::new()), "stroke-1", 3).unwrap(),
    )
    .unwrap();
    let mut p =
        fes_ilc::profile::Profile::new_sim("RS-1", "stroke-1", fes_ilc::profile::ArmSide::Left)
            .unwrap();
    p.device.stimulator = format!("rehastim2:{}", emu.stim_path).parse().unwrap();
    p.device.angle = Some(format!("serial:{}", emu.angle_path).parse().unwrap());
    p.stimulation.max_pw_us = 300;
    fes_ilc::profile::ProfileStore::new(profiles.path().to_path_buf())
        .save(&p)
        .unwrap();
    let t = Tmux::start(&format!(
        "--profiles '{}' --records '{}'",
        profiles.path().display(),
        records.path().display()
    ));
    t.wait_for("the Subject screen", |s| s.contains("RS-1"));
    t.send(&["Enter"]);
    let s = t.wait_for("NOT READY in the header", |s| {
        s.lines().next().is_some_and(|h| h.contains("NOT READY"))
    });
    assert!(
        !s.contains("LINK LOST") && !s.contains("--current-ma"),
        "{s}"
    );
    assert!(s.contains("current_ma"), "the setting to make:\n{s}");
    assert!(!s.contains("Subject ✓"), "{s}");
    // The editor: move to the current, open it, type a value, save.
    let edit = |value: &str| {
        t.send(&["e"]);
        t.wait_for("the editor", |s| s.contains("Edit RS-1"));
        for _ in 0..fes_ilc::profile::EDITABLE_FIELDS.len() {
            if t.capture().contains("> stimulation.current_ma") {
                break;
            }
            let before = t.capture();
            t.send(&["Down"]);
            t.wait_for("the cursor to move", |s| s != before);
        }
        t.send(&["Enter"]);
        t.wait_for("the value prompt", |s| {
            s.contains("RS-1: stimulation.current_ma") && s.contains("Enter saves")
        });
        // The field is empty (no current yet, and the refused one was not kept).
        t.send(&[value, "Enter"]);
        t.wait_for("the prompt closed", |s| !s.contains("Enter saves"))
    };
    edit("140");
    let s = t.wait_for("a current above the RehaStim2's 130 mA refused", |s| {
        s.contains("140")
    });
    assert!(
        s.lines().next().unwrap().contains("NOT READY"),
        "still not ready:\n{s}"
    );
    assert_eq!(
        profile_toml(profiles.path(), "RS-1").stimulation.current_ma,
        None
    );
    edit("20");
    let s = t.wait_for("the header connected", |s| {
        s.lines()
            .next()
            .is_some_and(|h| h.contains("connected") && !h.contains("NOT READY"))
    });
    assert!(s.contains("20 mA"), "{s}");
    let saved = profile_toml(profiles.path(), "RS-1");
    assert_eq!(saved.stimulation.current_ma, Some(20.0));
}
