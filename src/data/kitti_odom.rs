//! KITTI odometry sequences (spec §6.5):
//!
//! ```text
//! <odom>/sequences/<XX>/image_2/<%06d>.png   (image_3 = right), calib.txt (P0..P3, Tr), times.txt
//! <odom>/poses/<XX>.txt                       12 numbers per line: 3×4 camera-0 → world (frame 0)
//! ```
//! `<odom>` may also be the `dataset/` folder of the official archive. Samples are every frame of
//! the chosen sequences that has both neighbours (or all frames, with missing neighbours replaced
//! by the centre, when `include_ends`). Intrinsics come from `P2` (or `P3`) normalised by the size
//! of the first image, the principal point made 0-based ([`crate::data::calib::intrinsics_from_projection`]).

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use crate::camera::Intrinsics;
use crate::data::calib::CalibFile;
use crate::data::dataset::{Dataset, FrameItem};
use crate::data::poses::read_kitti_poses;
use crate::data::split::Side;
use crate::error::{Error, Result};

/// One odometry sequence.
#[derive(Clone, Debug)]
pub struct OdomSequence {
    pub name: String,
    pub image_dir: PathBuf,
    /// Image files in frame order (frame i = `images[i]`).
    pub images: Vec<PathBuf>,
    /// Pixel intrinsics from `P2`/`P3` (valid at `size`).
    pub k: Intrinsics,
    pub size: (usize, usize),
    /// Camera-0 poses (camera → world), if `poses/<XX>.txt` exists.
    pub poses: Option<Vec<Matrix4<f64>>>,
    /// `x` offset of the colour camera from camera 0 in metres (from `P2[0,3]/fx`: camera 2 sits
    /// at `−P2[0,3]/fx` along x).
    pub cam_offset_x: f64,
}

impl OdomSequence {
    /// Opens sequence `name` (e.g. `"00"`) of `root` for the given camera side.
    pub fn open(root: &Path, name: &str, side: Side) -> Result<OdomSequence> {
        let seq_dir = root.join("sequences").join(name);
        let image_dir = seq_dir.join(match side {
            Side::Left => "image_2",
            Side::Right => "image_3",
        });
        let rd = std::fs::read_dir(&image_dir).map_err(|e| Error::io(&image_dir, e))?;
        let mut frames: Vec<(usize, PathBuf)> = Vec::new();
        for ent in rd {
            let ent = ent.map_err(|e| Error::io(&image_dir, e))?;
            let p = ent.path();
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            if !matches!(ext, "png" | "jpg" | "jpeg") {
                continue;
            }
            if let Some(i) = p
                .file_stem()
                .and_then(|s| s.to_str())
                .and_then(|s| s.parse::<usize>().ok())
            {
                frames.push((i, p));
            }
        }
        frames.sort();
        if frames.is_empty() {
            return Err(Error::Data(format!(
                "{}: no numbered .png/.jpg frames",
                image_dir.display()
            )));
        }
        for (k, (i, p)) in frames.iter().enumerate() {
            if *i != k {
                return Err(Error::Data(format!(
                    "{}: frames must be numbered 0..N−1 without gaps; expected frame {k}, found {}",
                    image_dir.display(),
                    p.display()
                )));
            }
        }
        let images: Vec<PathBuf> = frames.into_iter().map(|(_, p)| p).collect();
        let calib = CalibFile::read(&seq_dir.join("calib.txt"))?;
        let p = calib.mat3x4(match side {
            Side::Left => "P2",
            Side::Right => "P3",
        })?;
        let (w, h) = image::image_dimensions(&images[0]).map_err(|e| Error::Image {
            path: images[0].clone(),
            reason: e.to_string(),
        })?;
        let k = crate::data::calib::intrinsics_from_projection(&p);
        let poses_path = root.join("poses").join(format!("{name}.txt"));
        let poses = if poses_path.is_file() {
            let p = read_kitti_poses(&poses_path)?;
            if p.len() != images.len() {
                return Err(Error::Data(format!(
                    "{}: {} poses for {} frames in {}",
                    poses_path.display(),
                    p.len(),
                    images.len(),
                    image_dir.display()
                )));
            }
            Some(p)
        } else {
            None
        };
        Ok(OdomSequence {
            name: name.to_string(),
            image_dir,
            images,
            k,
            size: (w as usize, h as usize),
            poses,
            cam_offset_x: -p[(0, 3)] / p[(0, 0)],
        })
    }

    /// Camera-0 relative pose target → source, `T = P_s⁻¹ · P_t` (spec §6.5).
    pub fn relative_pose(&self, target: usize, source: usize) -> Option<Matrix4<f64>> {
        let p = self.poses.as_ref()?;
        Some(crate::data::poses::relative_pose(
            p.get(target)?,
            p.get(source)?,
        ))
    }

    /// The pose of the colour camera (camera 0 pose · translation(cam_offset_x)) at `frame`.
    pub fn colour_camera_pose(&self, frame: usize) -> Option<Matrix4<f64>> {
        let p = self.poses.as_ref()?.get(frame)?;
        let mut t = Matrix4::identity();
        t[(0, 3)] = self.cam_offset_x;
        Some(p * t)
    }
}

/// A set of odometry sequences as one data set.
#[derive(Clone, Debug)]
pub struct KittiOdom {
    pub root: PathBuf,
    pub sequences: Vec<OdomSequence>,
    /// (sequence index, frame) of every sample.
    pub samples: Vec<(usize, usize)>,
}

impl KittiOdom {
    /// Opens `sequences` of `root` (or `root/dataset`). With `include_ends` the first and last
    /// frame are samples too (their missing neighbour replaced by the centre frame).
    pub fn open(
        root: &Path,
        sequences: &[&str],
        side: Side,
        include_ends: bool,
    ) -> Result<KittiOdom> {
        let root = if root.join("sequences").is_dir() {
            root.to_path_buf()
        } else if root.join("dataset/sequences").is_dir() {
            root.join("dataset")
        } else {
            return Err(Error::Data(format!(
                "{}: no `sequences/` folder (KITTI odometry layout)",
                root.display()
            )));
        };
        let mut seqs = Vec::new();
        let mut samples = Vec::new();
        for (si, name) in sequences.iter().enumerate() {
            let s = OdomSequence::open(&root, name, side)?;
            let n = s.images.len();
            let range = if include_ends {
                0..n
            } else {
                1..n.saturating_sub(1)
            };
            samples.extend(range.map(|f| (si, f)));
            seqs.push(s);
        }
        Ok(KittiOdom {
            root,
            sequences: seqs,
            samples,
        })
    }
}

impl Dataset for KittiOdom {
    fn len(&self) -> usize {
        self.samples.len()
    }

    fn item(&self, i: usize) -> Result<FrameItem> {
        let (si, f) = self.samples[i];
        let s = &self.sequences[si];
        let n = s.images.len();
        let idx = [
            f,
            f.checked_sub(1).unwrap_or(f),
            if f + 1 < n { f + 1 } else { f },
        ];
        let poses = s
            .poses
            .as_ref()
            .map(|_| idx.map(|j| s.colour_camera_pose(j).expect("pose of an existing frame")));
        Ok(FrameItem {
            frames: idx.map(|j| s.images[j].clone()),
            intrinsics: s.k.normalised(s.size.0, s.size.1),
            depth: None,
            poses,
            origin: format!("sequence {} frame {f}", s.name),
            keep_rows: None,
        })
    }
}
