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
