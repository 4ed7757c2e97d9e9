//! The training loop of the paper's method.
//!
//! - [`data`]: training clips (rendered synthetic scenes or a dataset directory) in a
//!   seeded order that depends on the step counter only, and held-out validation clips;
//! - [`step`]: one step (forward, backward, NaN/inf guard, gradient clipping, Adam);
//! - [`checkpoint`]: exact, atomic checkpoints (network, Adam, step counter);
//! - [`validate`]: pose errors on held-out clips beside the identity pose;
//! - [`log`]: JSON-lines metrics; [`plot`]: the PNG loss curves;
//! - [`run`]: a whole run in a run directory (progress reports, validation and
//!   checkpoints every K steps, the stop file).

pub mod checkpoint;
pub mod data;
pub mod log;
pub mod plot;
pub mod run;
pub mod step;
pub mod validate;

pub use checkpoint::TrainState;
pub use data::{ClipSource, validation_clips};
pub use log::{StepRecord, StepSeconds};
pub use run::{RunSummary, STOP_FILE, TrainRunOptions, run, run_with_progress};
pub use step::{Amendable, Trainer};
pub use validate::{ErrorStats, ValidationRecord, validate};
