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

mod attention;
mod bad_input;
mod castle;
mod cityscapes;
mod cli;
mod data;
mod determinism;
mod eval_pose;
mod gradcheck;
mod gradcheck_losses;
mod gradcheck_modules;
mod gt_pose;
mod import;
mod kernels;
mod kernels_cnn;
mod layering;
mod losses;
mod metrics;
mod nn;
mod parity;
mod pose;
mod ssim;
mod train;
mod vision;
