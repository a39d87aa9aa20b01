//! Research: integration error of the simulated arm's RK4 step (compare RK4_STEP_S runs).
use fes_ilc::plant::{SimConfig, SimulatedArm, SubjectParams, simulate_trial};
use fes_ilc::signal::basis::basis_signals;
fn main() {
    for name in ["unimpaired-1", "unimpaired-2", "stroke-1", "stroke-2"] {
        let p = SubjectParams::resolve(name).unwrap();
        let sigs = basis_signals(30, 2400, 0.01, p.u_sat_us + 100.0, 3);
        let t0 = std::time::Instant::now();
        let mut out = Vec::new();
        for s in &sigs {
            let mut arm = SimulatedArm::new(p.clone(), SimConfig::ideal(), 1);
            out.extend(simulate_trial(&mut arm, &s.u_us, 0.01).true_rad);
        }
        let path = format!(
            "/work/scratch/rk4_{name}_{}.bin",
            std::env::var("TAG").unwrap_or_default()
        );
        let bytes: Vec<u8> = out.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&path, bytes).unwrap();
        println!("{name} {:.3}s", t0.elapsed().as_secs_f64());
    }
}
