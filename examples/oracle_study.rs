//! Research: robustified POILC / NOILC with a perfect recruitment curve on all subjects.
use fes_ilc::control::noilc::Noilc;
use fes_ilc::control::poilc::{Poilc, PoilcOptions};
use fes_ilc::control::{IterativeController, Limiter};
use fes_ilc::device::SimRig;
use fes_ilc::plant::{BUILTIN_SUBJECTS, SimConfig, SubjectParams};
use fes_ilc::research::oracle::OracleMap;
use fes_ilc::session::{Devices, EmergencyStop, NullSink, SessionConfig, SessionEngine};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let q: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1.0);
    let nw: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1e-4);
    let wb: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    for traj in ["bell:50", "bell:35", "sine:50"] {
        for name in BUILTIN_SUBJECTS {
            let p = SubjectParams::builtin(name).unwrap();
            for ctl in ["poilc-paper", "poilc-q", "noilc-q"] {
                let map = OracleMap::new(&p, 0.01);
                let mut c: Box<dyn IterativeController> = match ctl {
                    "poilc-paper" => Box::new(Poilc::new(ctl, map, PoilcOptions::paper(0.01))),
                    "poilc-q" => Box::new(Poilc::new(
                        ctl,
                        map,
                        PoilcOptions {
                            w_beta: wb,
                            q_cutoff_hz: Some(q),
                            ts: 0.01,
                            invert_first: true,
                            direction: fes_ilc::control::poilc::ROBUST_DIRECTION,
                            step_share: fes_ilc::control::poilc::ROBUST_STEP_SHARE,
                        },
                    )),
                    _ => Box::new(Noilc::new(ctl, map, nw, Some(q), 0.01)),
                };
                let rig = SimRig::new(
                    p.clone(),
                    SimConfig {
                        offset_deg: 0.0,
                        ..SimConfig::default()
                    },
                    1,
                );
                let mut dev = Devices {
                    stimulator: Box::new(rig.stimulator()),
                    sensor: Box::new(rig.sensor()),
                    clock: Box::new(rig.clock()),
                };
                let zero = rig.with_arm(|a| a.true_angle());
                let cfg = SessionConfig {
                    zero_offset_rad: zero,
                    trajectory: traj.parse().unwrap(),
                    limiter: Limiter::new((p.u_sat_us + 100.0).min(1000.0), 20.0),
                    rom_max_deg: 140.0,
                    ..SessionConfig::default()
                };
                let out = SessionEngine::new(cfg, EmergencyStop::new(), &mut NullSink)
                    .run(&mut dev, c.as_mut())
                    .unwrap();
                let r: Vec<String> = out
                    .iterations
                    .iter()
                    .map(|m| format!("{:.2}", m.rmse_deg))
                    .collect();
                println!(
                    "{traj:8} {name:13} {ctl:12} conv={:?} {}",
                    out.summary.as_ref().and_then(|s| s.convergence_iteration),
                    r.join(" ")
                );
            }
        }
    }
}
