//! The evaluation commands of the `tcdepth` binary: clap arguments and `run` functions (the binary
//! only wires them, STYLE.md). Prediction is [`crate::infer`]'s, prediction files are read by
//! [`crate::data::maps`]; the commands are documented in README.md.
//!
//! | item | command |
//! |---|---|
//! | [`eval::EvalArgs`] | `tcdepth eval`: Eigen depth metrics of external predictions (`--ext-disp`) or of a checkpoint (`--checkpoint`) against `gt_depths.npz` |
//! | [`eval_pose::EvalPoseArgs`] | `tcdepth eval-pose`: absolute trajectory error over 5-frame snippets (Monodepth2's odometry protocol) of a checkpoint's pose network or external poses, JSON and a top-view trajectory plot |
//! | [`tcm::TcmArgs`] | `tcdepth tcm`: the Temporal Consistency Metric (k = 3, 5, 7) of per-frame predictions or a checkpoint on a synthetic drive, a KITTI odometry sequence or a folder data set |
//! | [`import::ImportArgs`] | `tcdepth import`: the official TC-Depth / Monodepth2 `.pth` files as a checkpoint folder |
//! | [`predict::PredictArgs`] | `tcdepth predict`: depth PNG / `.npy` / 16-bit PNG / point clouds from a checkpoint for an image, a triplet or a video folder |
//! | [`refine::RefineArgs`] | `tcdepth refine`: test-time refinement of a checkpoint on each sample, then its prediction (`disp.npy` for `eval --ext-disp` / `tcm --pred`) |
//! | [`reproduce::ReproduceArgs`] | `tcdepth reproduce`: Monodepth2 against TC-Depth over seeds on held-out synthetic drives, the paper's tables as Markdown, `results.json` and plots |

pub mod demo;
pub mod eval;
pub mod eval_pose;
pub mod import;
pub mod predict;
pub mod refine;
pub mod reproduce;
pub mod tcm;

pub use eval::EvalArgs;
pub use eval_pose::EvalPoseArgs;
pub use predict::PredictArgs;
pub use refine::RefineArgs;
pub use tcm::TcmArgs;

use clap::ValueEnum;

use crate::tensor::Tensor;

/// What the values of a prediction file are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum PredKind {
    /// Scaled disparity `1/depth` up to scale (Monodepth2's `--save_pred_disps` output, i.e.
    /// `disp_to_depth(sigmoid)[0]`).
    ScaledDisp,
    /// The network's raw sigmoid output σ ∈ [0, 1]; converted with `disp_to_depth(σ, 0.1, 100)`.
    Sigmoid,
    /// Depth (any scale).
    Depth,
}

impl PredKind {
    /// Converts a map of this kind to a scaled disparity (`depth → 1/depth`; 0 or negative depth
    /// becomes an invalid disparity, reported if it falls inside the evaluation mask).
    pub fn to_disparity(self, t: &Tensor) -> Tensor {
        match self {
            PredKind::ScaledDisp => t.clone(),
            PredKind::Sigmoid => {
                crate::metrics::disp_to_depth(
                    t,
                    crate::metrics::eigen::MODEL_MIN_DEPTH,
                    crate::metrics::eigen::MODEL_MAX_DEPTH,
                )
                .0
            }
            PredKind::Depth => t.map(|d| if d > 0.0 { 1.0 / d } else { f32::NAN }),
        }
    }

    /// Converts a map of this kind to depth (`disparity → 1/disparity`).
    pub fn to_depth(self, t: &Tensor) -> Tensor {
        match self {
            PredKind::Depth => t.clone(),
            _ => self
                .to_disparity(t)
                .map(|d| if d > 0.0 { 1.0 / d } else { f32::NAN }),
        }
    }
}

/// Writes `text` to `path`, creating the parent folder.
pub(crate) fn write_text(path: &std::path::Path, text: &str) -> crate::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    }
    std::fs::write(path, text).map_err(|e| crate::Error::io(path, e))
}

/// The message of an error without the `data: ` kind prefixes that nesting would repeat
/// (`image 0: data: pred_disp: …` → `image 0: pred_disp: …`).
pub(crate) fn plain_message(e: &crate::Error) -> String {
    let s = e.to_string().replace(": data: ", ": ");
    s.strip_prefix("data: ").map(str::to_string).unwrap_or(s)
}
