//! Session records (docs/FORMATS.md): one folder per session, written as the session runs.
//!
//! ```text
//! 2026-12-13T01-23-45Z_SIM-U1/
//!   config.toml      profile snapshot, software version, seed, controller, trajectory, device
//!   samples.csv      iteration,k,t_s,desired_deg,angle_deg,pulse_width_us,control_signal
//!   calibration.csv  the calibration trial (iteration 0), same columns (only if one ran)
//!   iterations.csv   per-iteration metrics (docs/METHOD.md)
//!   events.jsonl     one JSON object per line: trials, stops, faults, model updates
//!   summary.json     status running → completed | stopped | interrupted, and the session summary (docs/METHOD.md, metrics)
//!   .writer.lock     held (flock) while a writer is alive
//! ```
//!
//! Crash safety: data files only ever receive whole lines in one `write` call, samples are
//! flushed at least every 10 samples (100 ms of session time), and `summary.json` is
//! replaced atomically. A record whose summary still says `running` while no writer holds
//! the lock was interrupted (crash, `kill -9`, power loss) and reads as such.

pub mod dose;
mod format;
pub mod history;
pub mod lock;
mod reader;
mod writer;

pub use format::{
    CALIBRATION_FILE, CALIBRATION_ITERATION, DAY_CHECK_FILE, FLUSH_EVERY_SAMPLES,
    ITERATIONS_HEADER, IterationRow, MODEL_FILE, ModelSource, RECORDS_ENV, RecordConfig,
    RecordStatus, RecordSummary, RecordedStop, SAMPLES_HEADER, SIMULATED_DAY_CHANGE_KEY, SampleRow,
    records_dir,
};
pub use reader::{RecordError, SessionRecord, list_records, writer_alive};
pub use writer::RecordWriter;
