//! Controller cost: the between-iteration update (model update + next input) at
//! N = 2400 (target < 50 ms, well inside the 15 s rest), and a whole simulated
//! 10-iteration session. The model is a small pretraining (20 signals × 1 subject) or
//! `$FES_ILC_BENCH_MODEL`.

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use fes_ilc::control::ControllerKind;
use fes_ilc::control::factory::{self, ControllerGains, DEFAULT_CONTROLLER};
use fes_ilc::control::{Limiter, TrialData};
use fes_ilc::device::SimRig;
use fes_ilc::model::hammerstein::HammersteinModel;
use fes_ilc::model::pretrain::{PretrainConfig, pretrain, run_trial};
use fes_ilc::plant::{SimConfig, SubjectParams};
use fes_ilc::session::{Devices, EmergencyStop, NullSink, SessionConfig, SessionEngine};
use fes_ilc::signal::{TS_S, Trajectory};

fn model() -> HammersteinModel {
    if let Some(p) = std::env::var_os("FES_ILC_BENCH_MODEL") {
        return HammersteinModel::load(p).unwrap();
    }
    let cfg = PretrainConfig {
        signals: 20,
        signal_seconds: 5.0,
        subjects: vec!["unimpaired-1".into()],
        ..PretrainConfig::default()
    };
    pretrain(&cfg, &mut |_| {}).unwrap().model
}

fn bench(c: &mut Criterion) {
    let model = model();
    let gains = ControllerGains::default();
    let p = SubjectParams::builtin("stroke-1").unwrap();
    let n = 2400;
    let desired = Trajectory::default().sample(n, TS_S).unwrap();
    let limiter = Limiter::new((p.u_sat_us + 100.0).min(1000.0), 20.0);
    let mut names = vec![ControllerKind::Npoilc];
    if DEFAULT_CONTROLLER != ControllerKind::Npoilc {
        names.push(DEFAULT_CONTROLLER);
    }
    let mut g = c.benchmark_group("control");
    g.sample_size(20);
    for name in &names {
        // A realistic trial: the controller's first input through the simulated arm.
        let mut ctl = factory::build(*name, &model, &gains, TS_S);
        let applied = limiter.limit_trial(&ctl.first(&desired).u_us);
        let trial = run_trial(&p, &SimConfig::default(), &applied, TS_S, 1);
        g.bench_function(format!("update_n2400_{name}"), |b| {
            b.iter_batched(
                || {
                    let mut c = factory::build(*name, &model, &gains, TS_S);
                    c.first(&desired);
                    c
                },
                |mut c| {
                    c.next(&TrialData {
                        desired_rad: &desired,
                        applied_us: &applied,
                        measured_rad: &trial.y_rad,
                        guarded: &[],
                    })
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.sample_size(10);
    g.bench_function(format!("session_10_iterations_{DEFAULT_CONTROLLER}"), |b| {
        b.iter(|| {
            let mut ctl = factory::build(DEFAULT_CONTROLLER, &model, &gains, TS_S);
            let rig = SimRig::new(p.clone(), SimConfig::default(), 1);
            let mut dev = Devices {
                stimulator: Box::new(rig.stimulator()),
                sensor: Box::new(rig.sensor()),
                clock: Box::new(rig.clock()),
            };
            let cfg = SessionConfig {
                zero_offset_rad: rig.with_arm(|a| a.true_angle() + a.goniometer_offset_rad()),
                limiter,
                rom_max_deg: 140.0,
                ..SessionConfig::default()
            };
            SessionEngine::new(cfg, EmergencyStop::new(), &mut NullSink)
                .run(&mut dev, ctl.as_mut())
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
