//! Training: options, the trainer, checkpoints and logging.
//!
//! * [`options`]: [`TrainOptions`], every option of a run with the reference defaults (JSON).

pub mod options;

pub use options::{ModelKind, TrainOptions};
