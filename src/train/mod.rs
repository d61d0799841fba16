//! Training: options ([`TrainOptions`], every field documented, reference defaults), the trainer
//! ([`train`]: TC-Depth or the Monodepth2 baseline/teacher), checkpoints (atomic, exact resume),
//! logging (CSV + PNG plot + progress bar), per-epoch validation, and test-time refinement
//! ([`refine`]).

pub mod baseline;
pub mod checkpoint;
pub mod cli;
pub mod import;
pub mod log;
pub mod options;
pub mod refine;
pub mod trainer;

pub use options::{ModelKind, PoseSource, TrainOptions};
pub use trainer::{Networks, TrainSummary, predict_disp, train};
