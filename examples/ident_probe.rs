//! Research: where the identification error of `identify --repeats` comes from.
//! Compares the identified model on the Gaussian test input with (a) the true static
//! curve fed through the identified LAD and (b) the quasi-static response.
use fes_ilc::model::identify::{IdentifyConfig, IrcKind, identify, split_by_signal};
use fes_ilc::model::pretrain::{PretrainConfig, simulate_subject};
use fes_ilc::model::{Trial, mse};
use fes_ilc::plant::{SimConfig, SimulatedArm, SubjectParams};

fn main() {
    let subject = std::env::args().nth(1).unwrap_or("unimpaired-1".into());
    let seed: u64 = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(1);
    let p = SubjectParams::resolve(&subject).unwrap();
    let cfg = PretrainConfig {
        signals: 200,
        subjects: vec![subject.clone()],
        seed,
        identify: {
            let mut c = IdentifyConfig {
                seed,
                ..IdentifyConfig::default()
            };
            let env = |k: &str| std::env::var(k).ok().map(|v| v.parse::<usize>().unwrap());
            if let Some(v) = env("LM") {
                c.lm.max_epochs = v;
            }
            if let Some(v) = env("OE") {
                c.oe_epochs = v;
            }
            if let Some(v) = env("REC") {
                c.max_recursions = v;
            }
            if let Some(v) = env("OET") {
                c.oe_trials = v;
            }
            if let Some(v) = env("SAMP") {
                c.max_train_samples = v;
            }
            c.epsilon_rad2 = 1e-9;
            c
        },
        signal_seconds: std::env::var("SECS")
            .map(|v| v.parse().unwrap())
            .unwrap_or(10.0),
        ..PretrainConfig::default()
    };
    let ts0 = std::time::Instant::now();
    let d = simulate_subject(&cfg, 0, &p);
    eprintln!("simulate {:.2}s", ts0.elapsed().as_secs_f64());
    let (a, va, _) = split_by_signal(d.trials.len(), seed);
    let train: Vec<&Trial> = a.iter().map(|&i| &d.trials[i]).collect();
    let val: Vec<&Trial> = va.iter().map(|&i| &d.trials[i]).collect();
    let self_fit = std::env::var("SELF").is_ok();
    let tt = [&d.test];
    let (train, val) = if self_fit {
        (tt.to_vec(), tt.to_vec())
    } else {
        (train, val)
    };
    let t0 = std::time::Instant::now();
    let nn = identify(
        &train,
        &val,
        &[&d.test],
        IrcKind::Nn,
        &cfg.identify,
        &mut |r| {
            eprintln!(
                "rec {} e_mse {:.3e} lm {} oe {} {:.1}s {:?}",
                r.recursion, r.e_mse_rad2, r.lm_epochs, r.oe_epochs, r.seconds, r.stage_seconds
            )
        },
    )
    .unwrap();
    eprintln!("identify {:.1}s", t0.elapsed().as_secs_f64());
    let arm = SimulatedArm::new(p.clone(), SimConfig::default(), 1);
    let rest = arm.relaxed_equilibrium();
    let stat: Vec<f64> = d
        .test
        .u_us
        .iter()
        .map(|&u| arm.static_angle_for_pw(u) - rest)
        .collect();
    let yh = nn.predict(&d.test.u_us);
    println!("model e_mse {:.3e}", mse(&yh, &d.test.y_rad));
    println!("quasi-static e_mse {:.3e}", mse(&stat, &d.test.y_rad));
    println!(
        "true static via LAD e_mse {:.3e}",
        mse(&nn.lad.simulate(&stat), &d.test.y_rad)
    );
    for u in (0..=550).step_by(50) {
        let w = nn.irc.run(&[u as f64; 8])[7];
        println!(
            "u {u:4} irc {:7.3} true {:7.3}",
            w,
            arm.static_angle_for_pw(u as f64) - rest
        );
    }
    let n = d.test.u_us.len();
    for k in (0..n).step_by(n / 24) {
        println!(
            "t {:5.2} u {:5.1} y {:7.3} yh {:7.3} stat {:7.3}",
            k as f64 * 0.01,
            d.test.u_us[k],
            d.test.y_rad[k],
            yh[k],
            stat[k]
        );
    }
}
