//! Model tests: identification, pretraining, the population prior, the model file
//! checks and the between-iteration update, each reproducible from its seed.
//!
//! One test binary: `cargo test --release --test model`.

#[path = "../common/mod.rs"]
mod common;

mod between_update;
mod identify_data;
mod identify_determinism;
mod identify_model;
mod model_file_checks;
mod population_prior;
mod pretrain_progress;
