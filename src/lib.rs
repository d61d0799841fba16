//! # tcdepth — temporally consistent self-supervised monocular depth (TC-Depth) in pure Rust
//!
//! Module map:
//!
//! | module | what lives there |
//! |---|---|
//! | [`tensor`] | `Tensor` (owned, contiguous f32, NCHW), seeded RNG, image conversion, safetensors I/O; `kernels/` (SIMD elementwise, reductions, faer GEMM, …) |
//! | [`autograd`] | the tape, `Var`, the `Op` trait, backward, `Grads`; `ops/` (one file per op family, `OPS`); `gradcheck` helpers |
//! | [`nn`] | `ParamStore` with PyTorch `state_dict` names; layers, optimisers, parameter files |
//! | [`camera`] | the one `Intrinsics` (normalised KITTI K, scaling with the reference's f32 rounding, K / K⁻¹ tensors), 4×4 matrix ↔ tensor |
//! | [`geometry`] | back-projection, projection, axis-angle → SE(3), depth warping |
//! | [`model`] | DRN-C-26 / DRN-D-54, ResNet18, decoders, spatial/temporal attention, pose, TC-Depth |
//! | [`loss`] | photometric + SSIM, auto-mask, smoothness, cycle mask, geometric, motion, reference |
//! | [`metrics`] | Eigen depth metrics, the Temporal Consistency Metric, snippet ATE of poses (plain tensors / matrices in, f64 out) |
//! | [`data`] | KITTI raw / odometry, Cityscapes sequences, own-video folders, split files, velodyne, prediction files, synthetic world |
//! | [`infer`] | `Networks` (one variant per model kind), prediction without recording, the trained-model `Predictor`, triplets and frame windows, disparity → depth |
//! | [`train`] | options, trainer, checkpoints (and the networks rebuilt from one), logging, validation, test-time refinement |
//! | [`cli`] | `tcdepth eval` / `eval-pose` / `tcm` / `predict` / `refine` / `demo` / `reproduce`: arguments, run functions, output files |
//! | [`export`] | magma disparity PNGs, 16-bit depth PNG, `.npy`, coloured `.ply` point clouds and their fusion, report plots |
//! | [`error`] | the `Error` type for everything touching the outside world |

pub mod autograd;
pub mod camera;
pub mod cli;
pub mod data;
pub mod error;
pub mod export;
pub mod geometry;
pub mod infer;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod nn;
pub mod parity;
pub mod progress;
pub mod tensor;
pub mod train;

pub use autograd::{Grads, Op, Tape, Var};
pub use error::{Error, Result};
pub use tensor::Tensor;
