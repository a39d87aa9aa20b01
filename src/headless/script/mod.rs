//! `fes-ilc script FILE.toml`: a headless workflow for one subject profile (docs/DESIGN.md, docs/FORMATS.md)
//! — zeroing, electrode check, model, sessions — on the same engine the TUI uses.
//!
//! ```toml
//! profile = "SIM-U1"            # id in the profiles directory (--profiles DIR)
//! subject = "unimpaired-1"      # optional: create the profile for this simulated
//!                               # subject if it does not exist yet (else: an error)
//! arm = "right"                 # optional, only used when creating (default left)
//! seed = 1                      # optional: seed of the simulated subject's noise
//!
//! [[step]]
//! kind = "zero"                 # docs/DESIGN.md, no stimulation; duration_s = 2.0
//!
//! [[step]]
//! kind = "electrode_check"      # docs/DESIGN.md; ramp_us_per_s = 20, cap_us = profile max,
//!                               # allow_no_response = false
//!
//! [[step]]
//! kind = "model"                # path = "model.json" (relative to this file), or
//! signals = 60                  # pretrain (cached under $FES_ILC_MODELS), with
//! subjects = ["unimpaired-1"]   # subjects (default: the profile's person — its
//!                               # built-in subject, else the population prior) and seed
//!
//! [[step]]
//! kind = "session"              # docs/DESIGN.md; every field defaults from the profile:
//! controller = "npoilc"         # controller, trajectory, iterations, trial_s, rest_s,
//!                               # max_rest_s (longest lengthened rest, rest_s…3600 s,
//!                               # docs/METHOD.md); the trajectory must fit the
//!                               # profile's range of motion;
//! iterations = 10               # also online_update = true, report = true (SVG),
//!                                # calibrate = "auto" | "always" | "never"
//! ```
//!
//! Rules:
//! * The whole script is checked before anything runs: an unknown field, an unknown step
//!   kind, a field that does not apply to its step, an unknown controller, a bad
//!   trajectory or a missing model/zero offset is one line `FILE:LINE: field 'F': …`,
//!   exit 2, and no file is touched.
//! * Steps run in order on one set of devices (the profile's `device`). Each result is
//!   written back to the profile at once, atomically (zero offset + timestamp,
//!   electrode-check entry appended, model reference, last session), so a later failure
//!   keeps what earlier steps measured.
//! * A session without a `model` step before it uses the profile's model (its sha256 is
//!   checked); a session needs a zero offset (a `zero` step or one in the profile).
//! * Every session writes a record under `--records DIR` and `report.svg` in it.
//! * A failed step (zeroing rejected, no response at the electrodes, a session stopped
//!   by a safety stop or a signal) ends the script with exit 2 after saving what it has.
//! * `--json`: one object per line (`step_started`, `step_done`, `iteration`, `stopped`,
//!   …); the last line is `{"event":"summary", …}`.

mod check;
mod format;
mod parse;
mod runner;

pub use format::{Script, ScriptStep, SessionStep};
pub use runner::{ScriptArgs, run};
