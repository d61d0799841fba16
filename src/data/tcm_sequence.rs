//! The sequences the Temporal Consistency Metric is measured on (`tcdepth tcm`, spec §7.2): a
//! `tcdepth synth` drive, a KITTI odometry sequence or a folder data set with poses and depth,
//! with each frame's image, the camera, the poses and the ground-truth depth of target and source
//! frames (the table in [`crate::cli::tcm`]'s docs).

use std::path::{Path, PathBuf};

use clap::ValueEnum;
use nalgebra::{Matrix3, Matrix4};

use crate::data::calib::{CalibFile, KittiRawCalib};
use crate::data::depth_png::{KITTI_DEPTH_SCALE, read_depth_png};
use crate::data::folder::FolderDataset;
use crate::data::kitti_odom::OdomSequence;
use crate::data::split::Side;
use crate::data::synth::{SYNTH_DATE, drive_folder};
use crate::data::velodyne::{DepthMapOptions, DuplicateIndex, generate_depth_map, read_velodyne};
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Where the sequence comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum TcmDataset {
    /// A `tcdepth synth` root (drive = --sequence + 1).
    Synth,
    /// A KITTI odometry root (`sequences/`, `poses/`; or its `dataset/` folder).
    KittiOdom,
    /// A folder data set with `poses.txt` (and `depth/` for TCM).
    Folder,
}

/// The target frame's GT depth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum TargetDepth {
    /// Sparse LiDAR projection (the reference's choice).
    Lidar,
    /// The dense depth map (synth's rendered depth; folder data sets always use their depth).
    Dense,
}

/// How one frame's depth is obtained.
#[derive(Clone, Debug)]
enum DepthFiles {
    Velodyne {
        calib: Box<KittiRawCalib>,
        files: Vec<PathBuf>,
    },
    Png {
        files: Vec<Option<PathBuf>>,
        scale: f64,
    },
}

impl DepthFiles {
    fn load(&self, i: usize) -> Result<Tensor> {
        match self {
            DepthFiles::Velodyne { calib, files } => {
                let f = &files[i];
                if !f.is_file() {
                    return Err(Error::Data(format!(
                        "{}: LiDAR scan of frame {i} missing",
                        f.display()
                    )));
                }
                let opts = DepthMapOptions {
                    cam: 2,
                    vel_depth: false,
                    duplicates: DuplicateIndex::Monodepth2,
                };
                Ok(generate_depth_map(calib, &read_velodyne(f)?, &opts))
            }
            DepthFiles::Png { files, scale } => match &files[i] {
                Some(p) => read_depth_png(p, *scale),
                None => Err(Error::Data(format!("no depth map for frame {i}"))),
            },
        }
    }
}

/// A sequence with what the GT generator needs.
#[derive(Clone, Debug)]
pub struct TcmSequence {
    /// Human-readable name.
    pub name: String,
    /// Number of frames.
    pub n_frames: usize,
    /// Image file of each frame (the model's input with `--checkpoint`).
    pub images: Vec<PathBuf>,
    /// Pixel intrinsics of the GT depth maps.
    pub intrinsics: Matrix3<f64>,
    /// Camera-to-world pose of the evaluated camera per frame.
    pub cam_to_world: Vec<Matrix4<f64>>,
    /// The target frames' ground-truth depth.
    target: DepthFiles,
    /// The source frames' ground-truth depth.
    source: DepthFiles,
    /// Crop used with `--garg-crop auto`.
    pub default_crop: bool,
    /// Default hole-filling radius for sources.
    pub default_densify: usize,
}

fn k_matrix(fx: f64, fy: f64, cx: f64, cy: f64) -> Matrix3<f64> {
    Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
}

pub fn odom_root(root: &Path) -> Result<PathBuf> {
    if root.join("sequences").is_dir() {
        Ok(root.to_path_buf())
    } else if root.join("dataset/sequences").is_dir() {
        Ok(root.join("dataset"))
    } else {
        Err(Error::Data(format!(
            "{}: no `sequences/` folder (KITTI odometry layout)",
            root.display()
        )))
    }
}

pub fn odom_poses(seq: &OdomSequence, root: &Path) -> Result<Vec<Matrix4<f64>>> {
    (0..seq.images.len())
        .map(|i| {
            seq.colour_camera_pose(i).ok_or_else(|| {
                Error::Data(format!(
                    "{}: no poses for sequence {} (poses/{}.txt)",
                    root.display(),
                    seq.name,
                    seq.name
                ))
            })
        })
        .collect()
}

/// The LiDAR calibration of a synth root, whose `S_rect_02` sizes the projected ground truth: it
/// must be the size of the drive's images, or every GT map would be of another size than the
/// predictions (a drive re-rendered at another size over an old root, say).
fn synth_lidar_calib(calib_dir: &Path, seq: &OdomSequence) -> Result<KittiRawCalib> {
    let calib = KittiRawCalib::read(calib_dir)?;
    if calib.size_02 != seq.size {
        return Err(Error::Data(format!(
            "{}: S_rect_02 says {}×{} but the images of {} are {}×{}",
            calib_dir.join("calib_cam_to_cam.txt").display(),
            calib.size_02.0,
            calib.size_02.1,
            seq.image_dir.display(),
            seq.size.0,
            seq.size.1
        )));
    }
    Ok(calib)
}

impl TcmSequence {
    /// The ground-truth depth of frame `i` as a snippet's target.
    ///
    /// # Errors
    /// [`Error::Data`] naming a missing or unreadable depth file.
    pub fn target_depth(&self, i: usize) -> Result<Tensor> {
        self.target.load(i)
    }

    /// The ground-truth depth of frame `i` as a snippet's source.
    ///
    /// # Errors
    /// [`Error::Data`] naming a missing or unreadable depth file.
    pub fn source_depth(&self, i: usize) -> Result<Tensor> {
        self.source.load(i)
    }

    /// Opens `sequence` (synth / kitti-odom; unused for a folder) of the data set of kind
    /// `dataset` at `root`, the target frames' depth from `target_depth`. Errors name the
    /// `tcdepth tcm` options they come from (`--sequence`, `--target-depth`).
    ///
    /// # Errors
    /// [`Error::Data`] naming the missing folder or file; [`Error::Config`] for a sequence name or
    /// target depth the data set cannot have.
    pub fn open(
        dataset: TcmDataset,
        root: &Path,
        sequence: &str,
        target_depth: TargetDepth,
    ) -> Result<TcmSequence> {
        if !root.is_dir() {
            return Err(Error::Data(format!(
                "{}: no such directory",
                root.display()
            )));
        }
        match dataset {
            TcmDataset::Synth => {
                let d: usize = sequence.parse().map_err(|_| {
                    Error::Config(format!(
                        "--sequence {:?}: synth sequences are numbers (00 = drive 1)",
                        sequence
                    ))
                })?;
                let odo = root.join("odometry");
                let seq = OdomSequence::open(&odo, sequence, Side::Left)?;
                let n = seq.images.len();
                let drive = root.join(drive_folder(d + 1));
                let dense = DepthFiles::Png {
                    files: (0..n)
                        .map(|i| {
                            Some(drive.join(format!("proj_depth/groundtruth/image_02/{i:010}.png")))
                        })
                        .collect(),
                    scale: KITTI_DEPTH_SCALE,
                };
                let target = match target_depth {
                    TargetDepth::Dense => dense.clone(),
                    TargetDepth::Lidar => DepthFiles::Velodyne {
                        calib: Box::new(synth_lidar_calib(&root.join(SYNTH_DATE), &seq)?),
                        files: (0..n)
                            .map(|i| drive.join(format!("velodyne_points/data/{i:010}.bin")))
                            .collect(),
                    },
                };
                let k = seq.k;
                Ok(TcmSequence {
                    name: format!("synth drive {} ({})", d + 1, root.display()),
                    n_frames: n,
                    images: seq.images.clone(),
                    // 0-based: the odometry reader converts KITTI's 1-based principal point
                    intrinsics: k_matrix(k.fx, k.fy, k.cx, k.cy),
                    cam_to_world: odom_poses(&seq, &odo)?,
                    target,
                    source: dense,
                    default_crop: true,
                    default_densify: 0,
                })
            }
            TcmDataset::KittiOdom => {
                if target_depth == TargetDepth::Dense {
                    return Err(Error::Config(
                        "--target-depth dense: kitti-odom has LiDAR only".into(),
                    ));
                }
                let root = odom_root(root)?;
                let seq = OdomSequence::open(&root, sequence, Side::Left)?;
                let n = seq.images.len();
                let seq_dir = root.join("sequences").join(sequence);
                let cf = CalibFile::read(&seq_dir.join("calib.txt"))?;
                let tr = cf.mat3x4("Tr")?;
                let mut velo_to_cam = Matrix4::identity();
                velo_to_cam.fixed_view_mut::<3, 4>(0, 0).copy_from(&tr);
                let calib = KittiRawCalib {
                    p_rect: [
                        cf.mat3x4("P0")?,
                        cf.mat3x4("P1")?,
                        cf.mat3x4("P2")?,
                        cf.mat3x4("P3")?,
                    ],
                    r_rect_00: Matrix3::identity(),
                    size_02: seq.size,
                    velo_to_cam,
                };
                let lidar = DepthFiles::Velodyne {
                    calib: Box::new(calib),
                    files: (0..n)
                        .map(|i| seq_dir.join(format!("velodyne/{i:06}.bin")))
                        .collect(),
                };
                let k = seq.k;
                Ok(TcmSequence {
                    name: format!("KITTI odometry {sequence} ({})", root.display()),
                    n_frames: n,
                    images: seq.images.clone(),
                    intrinsics: k_matrix(k.fx, k.fy, k.cx, k.cy),
                    cam_to_world: odom_poses(&seq, &root)?,
                    target: lidar.clone(),
                    source: lidar,
                    default_crop: true,
                    default_densify: 8,
                })
            }
            TcmDataset::Folder => {
                let f = FolderDataset::open(root, true)?;
                let poses = f.poses.clone().ok_or_else(|| {
                    Error::Data(format!(
                        "{}: no poses.txt (TCM needs camera poses)",
                        root.display()
                    ))
                })?;
                let (files, scale) = f.depth.clone().ok_or_else(|| {
                    Error::Data(format!(
                        "{}: no depth/ folder (TCM needs ground-truth depth)",
                        root.display()
                    ))
                })?;
                let png = DepthFiles::Png { files, scale };
                Ok(TcmSequence {
                    name: format!("folder {}", root.display()),
                    n_frames: f.frames.len(),
                    images: f.frames.clone(),
                    intrinsics: k_matrix(f.k.fx, f.k.fy, f.k.cx, f.k.cy),
                    cam_to_world: poses,
                    target: png.clone(),
                    source: png,
                    default_crop: false,
                    default_densify: 0,
                })
            }
        }
    }
}
