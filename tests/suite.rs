//! The integration tests, as one test binary: each file beside this one is a module of it.
//!
//! One binary links the library once; one binary per file linked it two dozen times, and those
//! links were most of the build's disk and time. Run one file's tests with
//! `cargo test --release --test suite <file>::` (e.g. `pose::`).
//!
//! The modules run in one process, so none may change process-wide state (environment variables,
//! the global rayon pool): tests that need a thread count build a pool of their own, and the ISA
//! override is per thread. Fixtures that live as long as the process use distinct
//! `scratch::per_process` names.

mod common;
mod scratch;

#[path = "attention.rs"]
mod attention;
#[path = "bad_input.rs"]
mod bad_input;
#[path = "castle.rs"]
mod castle;
#[path = "cityscapes.rs"]
mod cityscapes;
#[path = "cli.rs"]
mod cli;
#[path = "data.rs"]
mod data;
#[path = "determinism.rs"]
mod determinism;
#[path = "eval_pose.rs"]
mod eval_pose;
#[path = "gradcheck.rs"]
mod gradcheck;
#[path = "gradcheck_losses.rs"]
mod gradcheck_losses;
#[path = "gradcheck_modules.rs"]
mod gradcheck_modules;
#[path = "gt_pose.rs"]
mod gt_pose;
#[path = "import.rs"]
mod import;
#[path = "kernels.rs"]
mod kernels;
#[path = "kernels_cnn.rs"]
mod kernels_cnn;
#[path = "layering.rs"]
mod layering;
#[path = "losses.rs"]
mod losses;
#[path = "metrics.rs"]
mod metrics;
#[path = "nn.rs"]
mod nn;
#[path = "parity.rs"]
mod parity;
#[path = "pose.rs"]
mod pose;
#[path = "ssim.rs"]
mod ssim;
#[path = "train.rs"]
mod train;
#[path = "vision.rs"]
mod vision;
