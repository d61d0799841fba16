//! What every data set kind (KITTI raw, KITTI odometry, own-video folder) hands to the loading
//! pipeline: per sample, the three frame files in view order [0, −1, +1], the normalised
//! intrinsics, and optional ground truth (depth, poses).

use std::path::PathBuf;

use nalgebra::Matrix4;

use crate::camera::Intrinsics;
use crate::data::calib::KittiRawCalib;
use crate::data::depth_png::read_depth_png;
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
    /// Fraction of each frame's rows the network sees, counted from the top (the rest is cut off
    /// before resizing; Cityscapes: 0.75 removes the ego-car hood); `None` = the whole frame.
    /// `intrinsics` refer to the cropped frame.
    pub keep_rows: Option<f64>,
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

/// The `--dataset` kinds.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetKind {
    /// Monodepth2's KITTI-raw layout read through a split file. `synth` names the same layout:
    /// a `tcdepth synth` root is a KITTI-raw tree whose split files are in `splits/synth/`.
    #[default]
    #[value(aliases = ["kitti", "synth"])]
    KittiRaw,
    /// KITTI odometry sequences with poses (colour camera `image_2`, K from `calib.txt` P2).
    #[value(alias = "odom")]
    KittiOdom,
    /// An own-video folder (`images/`, `intrinsics.txt`, optional `poses.txt`, `depth/`).
    Folder,
    /// Cityscapes sequences (`leftImg8bit_sequence/`, `camera/`), bottom 25 % cropped.
    Cityscapes,
}

impl DatasetKind {
    /// The `--dataset` name.
    pub fn name(self) -> &'static str {
        match self {
            DatasetKind::KittiRaw => "kitti-raw",
            DatasetKind::KittiOdom => "kitti-odom",
            DatasetKind::Folder => "folder",
            DatasetKind::Cityscapes => "cityscapes",
        }
    }
}

impl std::str::FromStr for DatasetKind {
    type Err = crate::error::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "kitti-raw" | "kitti" | "synth" => Ok(DatasetKind::KittiRaw),
            "kitti-odom" | "odom" => Ok(DatasetKind::KittiOdom),
            "folder" => Ok(DatasetKind::Folder),
            "cityscapes" => Ok(DatasetKind::Cityscapes),
            _ => Err(crate::error::Error::Config(format!(
                "--dataset {s:?}: expected kitti-raw (or synth), kitti-odom, folder or cityscapes"
            ))),
        }
    }
}

/// The samples `indices` of `inner`, in that order: a training or validation part of a data set
/// that has no split file.
pub struct Subset {
    inner: std::sync::Arc<dyn Dataset>,
    indices: Vec<usize>,
}

impl Subset {
    /// The every-`k`-th split of a data set without split files: samples `k−1, 2k−1, …` (every
    /// `k`-th, counted from 1) are the validation part, the others the training part. A data set
    /// with fewer than `k` samples has an empty validation part.
    ///
    /// # Panics
    /// If `k` is 0.
    pub fn every_kth(inner: std::sync::Arc<dyn Dataset>, k: usize) -> (Subset, Subset) {
        assert!(k > 0, "Subset::every_kth: k must be at least 1");
        let (val, train): (Vec<usize>, Vec<usize>) =
            (0..inner.len()).partition(|i| (i + 1) % k == 0);
        (
            Subset {
                inner: inner.clone(),
                indices: train,
            },
            Subset {
                inner,
                indices: val,
            },
        )
    }
}

impl Dataset for Subset {
    fn len(&self) -> usize {
        self.indices.len()
    }

    fn item(&self, index: usize) -> Result<FrameItem> {
        self.inner.item(self.indices[index])
    }
}

/// Opens a data set for the CLI / trainer.
///
/// * `KittiRaw`: `path` = data root, `split` = split file (required).
/// * `KittiOdom`: `path` = odometry root, `split` = optional file listing sequence names (one per
///   line, e.g. `00`); without it, every folder in `sequences/` that has a `poses/<XX>.txt`.
/// * `Folder`: `path` = the folder; `split` unused.
/// * `Cityscapes`: `path` = the root holding `leftImg8bit_sequence/` and `camera/`; `split` = a
///   split name (`val`, …) or a file of `<split>/<city>` lines, default `train`
///   ([`crate::data::cityscapes`]).
pub fn open_dataset(
    kind: DatasetKind,
    path: &std::path::Path,
    split: Option<&std::path::Path>,
) -> Result<std::sync::Arc<dyn Dataset>> {
    use crate::error::Error;
    Ok(match kind {
        DatasetKind::KittiRaw => {
            let split = split
                .ok_or_else(|| Error::Config("--dataset kitti-raw needs a split file".into()))?;
            std::sync::Arc::new(crate::data::KittiRaw::open(path, split)?)
        }
        DatasetKind::KittiOdom => {
            let names: Vec<String> = match split {
                Some(f) => std::fs::read_to_string(f)
                    .map_err(|e| Error::io(f, e))?
                    .split_whitespace()
                    .map(str::to_string)
                    .collect(),
                None => {
                    let base = if path.join("sequences").is_dir() {
                        path.to_path_buf()
                    } else {
                        path.join("dataset")
                    };
                    let dir = base.join("sequences");
                    let mut v: Vec<String> = std::fs::read_dir(&dir)
                        .map_err(|e| Error::io(&dir, e))?
                        .filter_map(|e| e.ok())
                        .filter_map(|e| e.file_name().into_string().ok())
                        .filter(|n| base.join("poses").join(format!("{n}.txt")).is_file())
                        .collect();
                    v.sort();
                    v
                }
            };
            if names.is_empty() {
                return Err(Error::Data(format!(
                    "{}: no odometry sequences with poses",
                    path.display()
                )));
            }
            let refs: Vec<&str> = names.iter().map(String::as_str).collect();
            std::sync::Arc::new(crate::data::KittiOdom::open(
                path,
                &refs,
                crate::data::Side::Left,
                false,
            )?)
        }
        DatasetKind::Folder => std::sync::Arc::new(crate::data::FolderDataset::open(path, false)?),
        DatasetKind::Cityscapes => {
            std::sync::Arc::new(crate::data::cityscapes::Cityscapes::open(path, split)?)
        }
    })
}
