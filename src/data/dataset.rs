//! What every data set kind (KITTI raw, KITTI odometry, own-video folder) hands to the loading
//! pipeline: per sample, the three frame files in view order [0, −1, +1], the normalised
//! intrinsics, and optional ground truth (depth, poses).

use std::path::PathBuf;

use nalgebra::Matrix4;

use crate::data::calib::KittiRawCalib;
use crate::data::depth_png::read_depth_png;
use crate::data::intrinsics::Intrinsics;
use crate::data::velodyne::{DepthMapOptions, DuplicateIndex, generate_depth_map, read_velodyne};
use crate::error::Result;
use crate::tensor::Tensor;

/// The view order of a triplet (spec §0).
pub const FRAME_IDS: [i64; 3] = [0, -1, 1];

/// Where a sample's ground-truth depth comes from (loaded lazily by the pipeline).
#[derive(Clone, Debug, PartialEq)]
pub enum DepthSource {
    /// 16-bit PNG, `depth = value / scale`, 0 invalid.
    Png { path: PathBuf, scale: f64 },
    /// A velodyne scan projected with generate_depth_map (camera z, as the training monitor).
    Velodyne {
        calib_dir: PathBuf,
        bin: PathBuf,
        cam: usize,
    },
}

impl DepthSource {
    /// Loads the depth map `[H, W]` at the source's native resolution.
    pub fn load(&self) -> Result<Tensor> {
        match self {
            DepthSource::Png { path, scale } => read_depth_png(path, *scale),
            DepthSource::Velodyne {
                calib_dir,
                bin,
                cam,
            } => {
                let calib = KittiRawCalib::read(calib_dir)?;
                let pts = read_velodyne(bin)?;
                Ok(generate_depth_map(
                    &calib,
                    &pts,
                    &DepthMapOptions {
                        cam: *cam,
                        vel_depth: false,
                        duplicates: DuplicateIndex::Monodepth2,
                    },
                ))
            }
        }
    }
}

/// One training / evaluation sample before decoding.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameItem {
    /// Image files in view order [0, −1, +1] (a missing neighbour is replaced by the centre frame).
    pub frames: [PathBuf; 3],
    /// Normalised intrinsics (fx/W, fy/H, cx/W, cy/H) of the frames.
    pub intrinsics: Intrinsics,
    /// Ground-truth depth of the centre frame, if the data set has it.
    pub depth: Option<DepthSource>,
    /// Camera-to-world poses of the three frames (view order), if known.
    pub poses: Option<[Matrix4<f64>; 3]>,
    /// Human-readable origin for error messages, e.g. `split.txt:12` or the frame file.
    pub origin: String,
}

/// A data set the loading pipeline can draw from.
pub trait Dataset: Send + Sync {
    /// Number of samples.
    fn len(&self) -> usize;
    /// True if there are no samples.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Sample `index` (0 ≤ index < len).
    fn item(&self, index: usize) -> Result<FrameItem>;
}
