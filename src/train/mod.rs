//! Training: options ([`TrainOptions`], every field documented, reference defaults), the trainer
//! ([`train`]: TC-Depth or the Monodepth2 baseline/teacher; their objectives are in
//! [`crate::loss`]), checkpoints (atomic, exact resume), which options a resume may change
//! ([`resume`]), the networks rebuilt from a checkpoint ([`networks`]: the options as a
//! [`crate::infer::NetworkSpec`], [`open_networks`], [`open_predictor`]), logging (CSV + PNG
//! plot + progress bar), per-epoch validation, test-time refinement ([`refine`]), and data
//! parallelism over ranks ([`dist`]: the gradient hook; `mpi`: its MPI implementation, feature
//! `mpi`).

pub mod checkpoint;
pub mod cli;
pub mod dist;
pub mod import;
pub mod log;
#[cfg(feature = "mpi")]
pub mod mpi;
pub mod networks;
pub mod options;
pub mod refine;
pub mod resume;
pub mod trainer;

pub use networks::{open_networks, open_predictor};
pub use options::{ModelKind, PoseSource, TrainOptions};
pub use trainer::{TrainSummary, train};
