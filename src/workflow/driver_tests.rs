use super::*;
use crate::model::hammerstein::HammersteinModel;
use crate::plant::SubjectParams;
use crate::session::SessionEvent;
use crate::workflow::{ElectrodeEvent, ModelEvent, ZeroingEvent};

fn cfg() -> WorkflowConfig {
    let mut c = WorkflowConfig::new(SubjectParams::builtin("unimpaired-1").unwrap());
    c.speed = None;
    c
}

/// The next event that is not about the profile or the device.
fn next_step_event(w: &Workflow) -> WorkflowEvent {
    loop {
        let ev = w.events.recv_timeout(Duration::from_secs(30)).unwrap();
        if !matches!(
            ev,
            WorkflowEvent::Profile { .. }
                | WorkflowEvent::Device { .. }
                | WorkflowEvent::Profiles { .. }
        ) {
            return ev;
        }
    }
}

fn collect_until(w: &Workflow, stop: impl Fn(&WorkflowEvent) -> bool) -> Vec<WorkflowEvent> {
    let mut v = Vec::new();
    loop {
        let ev = w
            .events
            .recv_timeout(Duration::from_secs(120))
            .expect("workflow event");
        let s = stop(&ev);
        v.push(ev);
        if s {
            return v;
        }
    }
}

#[test]
fn zeroing_accepts_a_still_arm_and_stimulates_nothing() {
    let w = spawn(cfg(), EmergencyStop::new()).unwrap();
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
        .unwrap();
    let evs = collect_until(&w, |e| matches!(e, WorkflowEvent::StepFinished { .. }));
    assert!(
        evs.iter().any(|e| matches!(
            e,
            WorkflowEvent::Zeroing(ZeroingEvent::Accepted { rate_hz, .. }) if *rate_hz >= 95.0
        )),
        "{evs:?}"
    );
    assert!(matches!(
        evs.last(),
        Some(WorkflowEvent::StepFinished { ok: true, .. })
    ));
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

#[test]
fn electrode_check_finds_a_threshold_and_ends_at_zero() {
    let w = spawn(cfg(), EmergencyStop::new()).unwrap();
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
        .unwrap();
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Electrodes))
        .unwrap();
    let evs = collect_until(&w, |e| {
        matches!(
            e,
            WorkflowEvent::StepFinished {
                step: WorkflowStep::Electrodes,
                ..
            }
        )
    });
    let done = evs.iter().find_map(|e| match e {
        WorkflowEvent::Electrodes(ElectrodeEvent::Done {
            threshold_us,
            verdict,
            ..
        }) => Some((*threshold_us, *verdict)),
        _ => None,
    });
    let (th, verdict) = done.expect("electrode result");
    assert!(th.is_some_and(|t| t > 0.0), "{th:?}");
    assert_ne!(verdict, Verdict::NoResponse);
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

#[test]
fn nothing_starts_after_a_stop_until_acknowledged() {
    let estop = EmergencyStop::new();
    let w = spawn(cfg(), estop.clone()).unwrap();
    estop.trigger(StopCause::Operator);
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
        .unwrap();
    let ev = next_step_event(&w);
    assert!(matches!(ev, WorkflowEvent::Error(_)), "{ev:?}");
    w.commands.send(WorkflowCommand::AcknowledgeStop).unwrap();
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Zeroing))
        .unwrap();
    let ev = next_step_event(&w);
    assert_eq!(ev, WorkflowEvent::StepStarted(WorkflowStep::Zeroing));
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

#[test]
fn zeroing_and_electrode_check_are_written_into_the_stored_profile() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = cfg();
    c.profiles = Some(ProfileStore::new(dir.path()));
    let w = spawn(c, EmergencyStop::new()).unwrap();
    w.commands
        .send(WorkflowCommand::CreateProfile {
            id: "T-001".into(),
            device: "sim:unimpaired-1".into(),
        })
        .unwrap();
    w.commands
        .send(WorkflowCommand::SelectProfile("T-001".into()))
        .unwrap();
    for step in [WorkflowStep::Zeroing, WorkflowStep::Electrodes] {
        w.commands.send(WorkflowCommand::Start(step)).unwrap();
    }
    let evs = collect_until(&w, |e| {
        matches!(
            e,
            WorkflowEvent::StepFinished {
                step: WorkflowStep::Electrodes,
                ..
            }
        )
    });
    assert!(
        evs.iter()
            .any(|e| matches!(e, WorkflowEvent::Profiles { profiles, .. }
            if profiles.iter().any(|p| p.id == "T-001"))),
        "{evs:?}"
    );
    // Saved before the step finished.
    assert!(
        evs.iter().any(
            |e| matches!(e, WorkflowEvent::Profile { saved: Some(_), profile }
                if profile.electrode_checks.len() == 1)
        ),
        "{evs:?}"
    );
    // … and before it was announced: whoever reads "accepted" or "done" (the TUI, a
    // script) finds the result in the profile file already.
    let pos = |f: &dyn Fn(&WorkflowEvent) -> bool| evs.iter().position(f).expect("event");
    let zero_saved = pos(
        &|e| matches!(e, WorkflowEvent::Profile { saved: Some(_), profile } if profile.zero.is_some()),
    );
    let accepted = pos(&|e| matches!(e, WorkflowEvent::Zeroing(ZeroingEvent::Accepted { .. })));
    assert!(zero_saved < accepted, "{evs:?}");
    let check_saved = pos(&|e| {
        matches!(e, WorkflowEvent::Profile { saved: Some(_), profile }
            if profile.electrode_checks.len() == 1)
    });
    let done = pos(&|e| matches!(e, WorkflowEvent::Electrodes(ElectrodeEvent::Done { .. })));
    assert!(check_saved < done, "{evs:?}");
    let p = ProfileStore::new(dir.path()).load("T-001").unwrap();
    assert!(p.zero.is_some(), "{p:?}");
    assert_eq!(p.electrode_checks.len(), 1, "{p:?}");
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

/// A model small enough to pretrain in a test (a few seconds).
fn tiny_pretrain() -> PretrainConfig {
    let mut pc = PretrainConfig {
        signals: 8,
        signal_seconds: 6.0,
        test_seconds: 6.0,
        // The CLI's `--subject`: must not be what a profile's model is trained on.
        subjects: vec!["stroke-2".into()],
        ..PretrainConfig::default()
    };
    pc.identify.max_recursions = 1;
    pc.identify.max_train_samples = 2000;
    pc.identify.oe_trials = 0;
    pc.identify.max_fit_trials = 8;
    pc.identify.lm.max_epochs = 5;
    pc
}

/// Run the model step on profile `id` and return its events up to the step's end.
fn model_step(w: &Workflow, id: &str) -> Vec<WorkflowEvent> {
    w.commands
        .send(WorkflowCommand::SelectProfile(id.into()))
        .unwrap();
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Model))
        .unwrap();
    collect_until(w, |e| {
        matches!(
            e,
            WorkflowEvent::StepFinished {
                step: WorkflowStep::Model,
                ..
            }
        )
    })
}

fn pretrained(evs: &[WorkflowEvent]) -> bool {
    evs.iter().any(|e| {
        matches!(e, WorkflowEvent::Model(ModelEvent::Started { source })
            if source.starts_with("pretraining"))
    })
}

/// The model step's first warning other than the poor-fit one (an 8-signal pretraining
/// fits poorly on purpose: it keeps the tests fast).
fn warning(evs: &[WorkflowEvent]) -> Option<String> {
    evs.iter().find_map(|e| match e {
        WorkflowEvent::Model(ModelEvent::Warning { message })
            if !message.contains("fits this arm poorly") =>
        {
            Some(message.clone())
        }
        _ => None,
    })
}

#[test]
fn the_model_step_writes_the_model_into_the_profile_and_prefers_it_next_time() {
    let dir = tempfile::tempdir().unwrap();
    let models = dir.path().join("models");
    let mut c = cfg();
    c.profiles = Some(ProfileStore::new(dir.path().join("profiles")));
    c.models_dir = Some(models.clone());
    c.pretrain = tiny_pretrain();
    let store = c.profiles.clone().unwrap();
    let w = spawn(c, EmergencyStop::new()).unwrap();
    w.commands
        .send(WorkflowCommand::CreateProfile {
            id: "M-001".into(),
            device: "sim:unimpaired-2".into(),
        })
        .unwrap();

    // 1. No model yet: pretrained on the profile's simulated subject, not --subject.
    let evs = model_step(&w, "M-001");
    assert!(pretrained(&evs), "{evs:?}");
    assert!(
        evs.iter().any(
            |e| matches!(e, WorkflowEvent::Model(ModelEvent::Started { source })
            if source.contains("unimpaired-2") && !source.contains("stroke-2"))
        ),
        "{evs:?}"
    );
    assert!(
        matches!(
            evs.last(),
            Some(WorkflowEvent::StepFinished { ok: true, .. })
        ),
        "{evs:?}"
    );
    let p = store.load("M-001").unwrap();
    let r = p
        .model
        .clone()
        .expect("model reference written into the profile");
    assert!(r.path.contains("unimpaired-2"), "{r:?}");
    assert!(!r.path.contains("stroke-2"), "{r:?}");
    let m = HammersteinModel::load(&r.path).unwrap();
    assert_eq!(m.content_hash(), r.sha256);

    // 2. Next time: the profile's model, loaded, not pretrained.
    let evs = model_step(&w, "M-001");
    assert!(!pretrained(&evs), "{evs:?}");
    assert_eq!(warning(&evs), None);
    assert!(
        evs.iter().any(
            |e| matches!(e, WorkflowEvent::Model(ModelEvent::Ready { source, .. })
            if source.starts_with("profile model"))
        ),
        "{evs:?}"
    );
    // A loaded model brings its fit quality and origin from its provenance.
    assert!(
        evs.iter()
            .any(|e| matches!(e, WorkflowEvent::Model(ModelEvent::Ready {
            nn_e_mse_rad2: Some(nn), poly_e_mse_rad2: Some(_), provenance, ..
        }) if *nn == m.provenance.e_mse_rad2 && provenance.contains("pretrained on unimpaired-2"))),
        "{evs:?}"
    );

    // 3. The file changed: said so, pretrained again, the reference follows.
    let mut changed = m.clone();
    changed.online_updates += 1;
    changed.save(&r.path).unwrap();
    let evs = model_step(&w, "M-001");
    let msg = warning(&evs).expect("warning about the changed model");
    assert!(
        msg.contains("changed") && msg.contains("pretraining again"),
        "{msg}"
    );
    assert!(pretrained(&evs), "{evs:?}");
    let r2 = store.load("M-001").unwrap().model.unwrap();
    assert_eq!(
        HammersteinModel::load(&r2.path).unwrap().content_hash(),
        r2.sha256
    );

    // 4. The file is gone: said so, pretrained again.
    std::fs::remove_file(&r2.path).unwrap();
    let evs = model_step(&w, "M-001");
    let msg = warning(&evs).expect("warning about the missing model");
    assert!(msg.contains("missing"), "{msg}");
    assert!(pretrained(&evs), "{evs:?}");
    assert!(std::path::Path::new(&r2.path).exists());
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

#[test]
fn a_session_leaves_its_adapted_model_in_the_profile_and_the_record() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = cfg();
    c.profiles = Some(ProfileStore::new(dir.path().join("profiles")));
    c.models_dir = Some(dir.path().join("models"));
    c.records = Some(dir.path().join("records"));
    c.pretrain = tiny_pretrain();
    let store = c.profiles.clone().unwrap();
    let w = spawn(c, EmergencyStop::new()).unwrap();
    w.commands
        .send(WorkflowCommand::CreateProfile {
            id: "A-001".into(),
            device: "sim:stroke-1".into(),
        })
        .unwrap();
    for (key, value) in [
        ("session.iterations", "2"),
        ("session.trial_s", "4"),
        ("session.rest_s", "0"),
        ("controller.name", "noilc"),
    ] {
        w.commands
            .send(WorkflowCommand::EditProfile {
                id: "A-001".into(),
                key: key.into(),
                value: value.into(),
            })
            .unwrap();
    }
    model_step(&w, "A-001");
    let pretrained = store.load("A-001").unwrap().model.unwrap();
    for step in [WorkflowStep::Zeroing, WorkflowStep::Session] {
        w.commands.send(WorkflowCommand::Start(step)).unwrap();
        let evs = collect_until(
            &w,
            |e| matches!(e, WorkflowEvent::StepFinished { step: s, .. } if *s == step),
        );
        assert!(
            matches!(
                evs.last(),
                Some(WorkflowEvent::StepFinished { ok: true, .. })
            ),
            "{step:?}: {evs:?}"
        );
    }
    let p = store.load("A-001").unwrap();
    let r = p.model.clone().unwrap();
    assert_ne!(r, pretrained, "the profile now names the adapted model");
    assert!(r.path.contains("profile-A-001-"), "{r:?}");
    let adapted = HammersteinModel::load(&r.path).unwrap();
    assert_eq!(adapted.content_hash(), r.sha256);
    let before = HammersteinModel::load(&pretrained.path).unwrap();
    assert!(adapted.online_updates > before.online_updates);
    let rec = std::path::PathBuf::from(p.last_session.unwrap().path);
    let kept = HammersteinModel::load(rec.join("model.json")).unwrap();
    assert_eq!(kept.content_hash(), r.sha256);
}

#[test]
fn serial_profiles_pretrain_the_population_prior() {
    let mut c = cfg();
    c.pretrain = tiny_pretrain();
    let (tx, _rx) = mpsc::channel();
    let mut ctl = Control::new(c, EmergencyStop::new(), tx, Arc::default());
    ctl.bench.profile.device.stimulator = "serial:/dev/null-port".parse().unwrap();
    let pc = ctl.profile_pretrain_config();
    assert!(pc.population.is_some() && pc.subjects.is_empty(), "{pc:?}");
    assert_eq!(pc.signals, 4 * tiny_pretrain().signals);
    ctl.bench.profile.device.stimulator = "sim:stroke-1".parse().unwrap();
    assert_eq!(ctl.profile_pretrain_config().subjects, vec!["stroke-1"]);
    ctl.bench.profile.device.stimulator = crate::device::DeviceSpec::Sim(None);
    assert_eq!(ctl.profile_pretrain_config().subjects, vec!["stroke-2"]);
}

/// Two TUIs on one profiles folder: the second cannot take the profile the first has
/// in use (nor edit it) and is told by whom; once the first lets it go it can.
#[test]
fn a_profile_in_use_is_locked_against_a_second_workflow() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = cfg();
    c.profiles = Some(ProfileStore::new(dir.path()));
    let store = c.profiles.clone().unwrap();
    let first = spawn(c.clone(), EmergencyStop::new()).unwrap();
    first
        .commands
        .send(WorkflowCommand::CreateProfile {
            id: "L-001".into(),
            device: "sim:unimpaired-1".into(),
        })
        .unwrap();
    collect_until(&first, |e| matches!(e, WorkflowEvent::Device { .. }));
    collect_until(&first, |e| matches!(e, WorkflowEvent::Device { .. }));
    let pid = format!("pid {}", std::process::id());
    let in_use = store.lock("L-001").unwrap_err().to_string();
    assert!(
        in_use.contains("in use by another process") && in_use.contains(&pid),
        "{in_use}"
    );

    let second = spawn(c, EmergencyStop::new()).unwrap();
    for cmd in [
        WorkflowCommand::SelectProfile("L-001".into()),
        WorkflowCommand::EditProfile {
            id: "L-001".into(),
            key: "session.iterations".into(),
            value: "3".into(),
        },
    ] {
        second.commands.send(cmd).unwrap();
        let evs = collect_until(&second, |e| matches!(e, WorkflowEvent::Error(_)));
        let Some(WorkflowEvent::Error(m)) = evs.last() else {
            unreachable!()
        };
        assert!(m.contains("'L-001' is in use") && m.contains(&pid), "{m}");
    }
    assert_eq!(
        store.load("L-001").unwrap().session.iterations,
        10,
        "not edited"
    );

    // The first edits its own profile (it holds the lock) …
    first
        .commands
        .send(WorkflowCommand::EditProfile {
            id: "L-001".into(),
            key: "session.iterations".into(),
            value: "4".into(),
        })
        .unwrap();
    collect_until(&first, |e| matches!(e, WorkflowEvent::Profile { .. }));
    assert_eq!(store.load("L-001").unwrap().session.iterations, 4);
    // … and once it is gone, the profile is free.
    first.commands.send(WorkflowCommand::Quit).unwrap();
    let _ = first.done.recv_timeout(Duration::from_secs(30));
    second
        .commands
        .send(WorkflowCommand::SelectProfile("L-001".into()))
        .unwrap();
    let evs = collect_until(&second, |e| {
        matches!(e, WorkflowEvent::Profile { profile, .. } if profile.id == "L-001")
            || matches!(e, WorkflowEvent::Error(_))
    });
    assert!(
        matches!(evs.last(), Some(WorkflowEvent::Profile { .. })),
        "{evs:?}"
    );
    assert!(store.lock("L-001").is_err(), "now the second holds it");
    second.commands.send(WorkflowCommand::Quit).unwrap();
}

/// A contracture profile asked for 70°: the calibration finds the target out of reach
/// and the session asks before trial 1, holding with no output until the operator
/// answers (or stops).
fn contracture_session(c: &mut WorkflowConfig, id: &str) -> (Workflow, EmergencyStop) {
    let estop = EmergencyStop::new();
    let w = spawn(c.clone(), estop.clone()).unwrap();
    w.commands
        .send(WorkflowCommand::CreateProfile {
            id: id.into(),
            device: "sim:tests/fixtures/contracture.toml".into(),
        })
        .unwrap();
    for (key, value) in [
        ("session.iterations", "2"),
        ("session.rest_s", "0"),
        ("session.trajectory", "\"bell:70\""),
        ("controller.name", "noilc"),
    ] {
        w.commands
            .send(WorkflowCommand::EditProfile {
                id: id.into(),
                key: key.into(),
                value: value.into(),
            })
            .unwrap();
    }
    model_step(&w, id);
    for step in [WorkflowStep::Zeroing, WorkflowStep::Session] {
        w.commands.send(WorkflowCommand::Start(step)).unwrap();
    }
    (w, estop)
}

/// Events until the out-of-reach question comes.
fn until_question(w: &Workflow) -> Vec<WorkflowEvent> {
    collect_until(w, |e| {
        matches!(
            e,
            WorkflowEvent::Session(SessionEvent::TargetQuestion { .. })
        )
    })
}

fn question(evs: &[WorkflowEvent]) -> Option<crate::session::events::TargetCheck> {
    evs.iter().find_map(|e| match e {
        WorkflowEvent::Session(SessionEvent::TargetQuestion { target, .. }) => Some(target.clone()),
        _ => None,
    })
}

fn stores(dir: &std::path::Path) -> WorkflowConfig {
    let mut c = cfg();
    c.profiles = Some(ProfileStore::new(dir.join("profiles")));
    c.models_dir = Some(dir.join("models"));
    c.records = Some(dir.join("records"));
    c.pretrain = tiny_pretrain();
    c
}

#[test]
fn an_out_of_reach_target_is_asked_and_scaled_on_the_operators_answer() {
    use crate::session::events::UnreachableAction;
    let dir = tempfile::tempdir().unwrap();
    let (w, _estop) = contracture_session(&mut stores(dir.path()), "C-001");
    let asked = until_question(&w);
    let q = question(&asked).unwrap();
    assert!(!q.reachable && q.reachable_deg < 40.0, "{q:?}");
    // Nothing is sent while the question is open.
    std::thread::sleep(Duration::from_millis(300));
    *w.target_answer.lock().unwrap() = Some(UnreachableAction::Scale);
    let evs = collect_until(&w, |e| {
        matches!(
            e,
            WorkflowEvent::StepFinished {
                step: WorkflowStep::Session,
                ..
            }
        )
    });
    let first_trial = evs
        .iter()
        .position(|e| matches!(e, WorkflowEvent::Session(SessionEvent::TrialStarted { .. })))
        .unwrap_or_else(|| panic!("{evs:?}"));
    assert!(
        evs[..first_trial].iter().all(|e| !matches!(
            e,
            WorkflowEvent::Session(SessionEvent::Sample { pulse_width_us, .. }) if *pulse_width_us > 0.0
        )),
        "output while the question was open"
    );
    let checked = evs
        .iter()
        .find_map(|e| match e {
            WorkflowEvent::Session(SessionEvent::TargetChecked { target, .. }) => Some(target),
            _ => None,
        })
        .unwrap();
    assert_eq!(checked.action, "scale");
    let peak = evs
        .iter()
        .find_map(|e| match e {
            WorkflowEvent::Session(SessionEvent::TrialStarted { desired_rad, .. }) => Some(
                desired_rad
                    .iter()
                    .cloned()
                    .fold(0.0f64, f64::max)
                    .to_degrees(),
            ),
            _ => None,
        })
        .unwrap();
    assert!(peak <= q.reachable_deg, "scaled peak {peak}° vs {q:?}");
    assert!(
        matches!(
            evs.last(),
            Some(WorkflowEvent::StepFinished { ok: true, .. })
        ),
        "{:?}",
        evs.last()
    );
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

/// Until the operator answers, then until the Session step ends.
fn answer_and_finish(
    w: &Workflow,
    answer: crate::session::events::UnreachableAction,
) -> Vec<WorkflowEvent> {
    *w.target_answer.lock().unwrap() = Some(answer);
    collect_until(w, |e| {
        matches!(
            e,
            WorkflowEvent::StepFinished {
                step: WorkflowStep::Session,
                ..
            } | WorkflowEvent::Session(SessionEvent::TargetQuestion { .. })
        )
    })
}

#[test]
fn at_a_saved_reach_the_operator_can_calibrate_again_before_trial_1() {
    use crate::session::events::UnreachableAction;
    let dir = tempfile::tempdir().unwrap();
    let (w, _estop) = contracture_session(&mut stores(dir.path()), "C-003");
    let asked = until_question(&w);
    assert!(!question(&asked).unwrap().from_saved_model);
    // Stopped before trial 1: the calibration, and the reach it found, are kept.
    let first = answer_and_finish(&w, UnreachableAction::Stop);
    assert!(matches!(
        first.last(),
        Some(WorkflowEvent::StepFinished { .. })
    ));
    // The next session asks again from the saved reach, with nothing stimulated.
    w.commands
        .send(WorkflowCommand::Start(WorkflowStep::Session))
        .unwrap();
    let asked = until_question(&w);
    let saved = question(&asked).unwrap();
    assert!(saved.from_saved_model, "{saved:?}");
    assert!(
        !asked
            .iter()
            .any(|e| matches!(e, WorkflowEvent::Session(SessionEvent::Calibrated { .. }))),
        "calibrated before the saved reach was asked"
    );
    // "Calibrate again": a fresh calibration, then its own question.
    let again = answer_and_finish(&w, UnreachableAction::Recalibrate);
    assert!(
        again
            .iter()
            .any(|e| matches!(e, WorkflowEvent::Session(SessionEvent::Calibrated { .. }))),
        "no calibration after the answer: {:?}",
        again.last()
    );
    let fresh = question(&again).unwrap_or_else(|| panic!("{:?}", again.last()));
    assert!(!fresh.from_saved_model && !fresh.reachable, "{fresh:?}");
    // At a fresh calibration's question there is nothing to measure again: it stops.
    let end = answer_and_finish(&w, UnreachableAction::Recalibrate);
    assert!(
        !end.iter()
            .any(|e| matches!(e, WorkflowEvent::Session(SessionEvent::TrialStarted { .. }))),
        "a trial ran"
    );
    assert!(matches!(
        end.last(),
        Some(WorkflowEvent::StepFinished { .. })
    ));
    w.commands.send(WorkflowCommand::Quit).unwrap();
}

#[test]
fn a_stop_while_the_target_question_is_open_ends_the_session_before_trial_1() {
    let dir = tempfile::tempdir().unwrap();
    let (w, estop) = contracture_session(&mut stores(dir.path()), "C-002");
    until_question(&w);
    estop.trigger(StopCause::Operator);
    let evs = collect_until(&w, |e| {
        matches!(
            e,
            WorkflowEvent::StepFinished {
                step: WorkflowStep::Session,
                ..
            }
        )
    });
    assert!(evs.iter().any(|e| matches!(
        e,
        WorkflowEvent::Session(SessionEvent::Stopped {
            cause: StopCause::Operator,
            ..
        })
    )));
    assert!(
        !evs.iter()
            .any(|e| matches!(e, WorkflowEvent::Session(SessionEvent::TrialStarted { .. }))),
        "no trial after a stop"
    );
    w.commands.send(WorkflowCommand::Quit).unwrap();
}
