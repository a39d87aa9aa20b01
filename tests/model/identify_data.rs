//! `identify --data`: synthetic Hammerstein data in a long-format CSV.

use fes_ilc::headless::identify::{load_csv, run_data};
use fes_ilc::model::Lad;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::io::Write;

const NOISE: f64 = 0.005;

fn sigmoid_irc(u: f64) -> f64 {
    let s = |x: f64| 1.0 / (1.0 + (-x).exp());
    1.2 * (s((u - 300.0) / 40.0) - s(-300.0 / 40.0))
}

fn write_synthetic(path: &std::path::Path, signals: usize, with_split: bool) {
    let lad = Lad::critically_damped(0.97);
    let inputs = fes_ilc::signal::basis::basis_signals(signals, 1000, 0.01, 600.0, 21);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let noise = Normal::new(0.0, NOISE).unwrap();
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    if with_split {
        writeln!(f, "signal,u_us,y_rad,split").unwrap();
    } else {
        writeln!(f, "signal,u_us,y_rad").unwrap();
    }
    for (i, s) in inputs.iter().enumerate() {
        let w: Vec<f64> = s.u_us.iter().map(|&u| sigmoid_irc(u)).collect();
        let y = lad.simulate(&w);
        let split = if i % 7 == 6 { "test" } else { "train" };
        for (u, y) in s.u_us.iter().zip(y) {
            let y = y + noise.sample(&mut rng);
            if with_split {
                writeln!(f, "s{i},{u:.4},{y:.6},{split}").unwrap();
            } else {
                writeln!(f, "s{i},{u:.4},{y:.6}").unwrap();
            }
        }
    }
}

#[test]
fn synthetic_hammerstein_csv_reaches_noise_floor() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("synthetic.csv");
    write_synthetic(&path, 240, false);
    // ε at the noise variance: recurse until the model explains all but the noise.
    let s = run_data(&path, None, 3, NOISE * NOISE, false).unwrap();
    let e = s["e_mse_rad2"].as_f64().unwrap();
    eprintln!("synthetic identify --data summary: {s}");
    assert_eq!(s["signals"].as_u64().unwrap(), 240);
    assert_eq!(s["samples"].as_u64().unwrap(), 240_000);
    assert!(
        e <= 2.0 * NOISE * NOISE,
        "free-run test MSE {e:.3e} > 2σ² = {:.3e}; {s}",
        2.0 * NOISE * NOISE
    );
}

#[test]
fn explicit_split_column_is_honoured() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("split.csv");
    write_synthetic(&path, 70, true);
    let d = load_csv(&path).unwrap();
    assert_eq!(d.trials.len(), 70);
    let tags = d.split.unwrap();
    assert_eq!(
        tags.iter()
            .filter(|t| **t == fes_ilc::headless::identify::SplitTag::Test)
            .count(),
        10
    );
}

#[test]
fn malformed_row_names_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.csv");
    std::fs::write(
        &path,
        "signal,u_us,y_rad\na,0,0\na,100,0.01\nb,abc,0.02\nb,1,1\nc,1,1\n",
    )
    .unwrap();
    let e = load_csv(&path).unwrap_err().to_string();
    assert!(e.contains("line 4"), "{e}");
    assert!(e.contains("bad.csv"), "{e}");
    let path2 = dir.path().join("cols.csv");
    std::fs::write(&path2, "sig,u,y\n1,2,3\n").unwrap();
    let e = load_csv(&path2).unwrap_err().to_string();
    assert!(e.contains("signal,u_us,y_rad"), "{e}");
}

/// The full-sized reference set (300 × 1000 at 100 Hz, 240/60 by signal, sigmoid IRC,
/// double pole 0.9704, σ = 5 mrad): the default `identify --data` (no ε: recurse while
/// it gains, joint output-error refinement) reaches 1.4 σ² on the test signals and
/// unbiased poles, and reports the fitted LAD and recruitment curve.
#[test]
fn default_identify_reaches_noise_floor_with_unbiased_poles() {
    use fes_ilc::research::synthetic::{SyntheticSet, sigmoid_irc};
    let set = SyntheticSet::default();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reference.csv");
    set.write_csv(&path).unwrap();
    let s = run_data(&path, None, 1, 0.0, false).unwrap();
    eprintln!("reference identify --data summary: {s}");
    assert_eq!(s["train_signals"].as_u64().unwrap(), 240);
    assert_eq!(s["test_signals"].as_u64().unwrap(), 60);
    let floor = set.noise_rad * set.noise_rad;
    let e = s["e_mse_rad2"].as_f64().unwrap();
    assert!(
        e <= 1.4 * floor,
        "test MSE {e:.3e} > 1.4 σ² = {:.3e}",
        1.4 * floor
    );
    let lad = &s["lad"];
    let poles = lad["poles"].as_array().unwrap();
    assert_eq!(poles.len(), 2);
    for p in poles {
        let (re, im) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        let d = ((re - set.pole).powi(2) + im * im).sqrt();
        assert!(d <= 0.002, "pole {re}+{im}i is {d:.4} from {}", set.pole);
    }
    assert!((lad["dc_gain"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    let (a1, a2) = (lad["a1"].as_f64().unwrap(), lad["a2"].as_f64().unwrap());
    assert!((a1 + 2.0 * set.pole).abs() < 0.004 && (a2 - set.pole.powi(2)).abs() < 0.004);
    // The recruitment curve: on a grid from 0 to the largest pulse width, within 0.02 rad
    // of the true sigmoid where the data cover it.
    let c = &s["recruitment_curve"];
    let u = c["u_us"].as_array().unwrap();
    let w = c["w_rad"].as_array().unwrap();
    assert_eq!(u.len(), w.len());
    assert!(u.len() >= 20);
    for (u, w) in u.iter().zip(w) {
        let (u, w) = (u.as_f64().unwrap(), w.as_f64().unwrap());
        if u <= 0.95 * set.max_us {
            assert!(
                (w - sigmoid_irc(u)).abs() < 0.02,
                "IRC({u}) = {w} vs {}",
                sigmoid_irc(u)
            );
        }
    }
    assert!(s["stage_seconds"]["output_error"].as_f64().unwrap() > 0.0);
}
