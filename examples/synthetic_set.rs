//! Write the reference synthetic Hammerstein set (docs/METHOD.md) as a CSV:
//! `cargo run --release --example synthetic_set -- OUT.csv`.
fn main() -> std::io::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "synthetic.csv".into());
    fes_ilc::research::synthetic::SyntheticSet::default().write_csv(std::path::Path::new(&out))
}
