//! Command-line arguments of `tcdepth synth` and `tcdepth export-gt` (the binary only wires them).

use std::path::PathBuf;

use clap::Args;

use crate::data::synth::{SynthOptions, SynthSummary, generate};
use crate::data::velodyne::{DepthMapOptions, DuplicateIndex};
use crate::error::{Error, Result};

/// `tcdepth synth`: render a synthetic KITTI-format driving data set.
#[derive(Args, Debug, Clone)]
pub struct SynthArgs {
    /// Output root (KITTI raw layout + odometry + splits).
    #[arg(long, default_value = "synth_kitti")]
    pub out: PathBuf,
    /// Image width in pixels.
    #[arg(long, default_value_t = 1242)]
    pub width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 375)]
    pub height: usize,
    /// Frames per drive.
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Number of drives.
    #[arg(long, default_value_t = 1)]
    pub drives: usize,
    /// Random seed (the output is a pure function of the options).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Metres driven per frame.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Also render the right camera (image_03).
    #[arg(long)]
    pub stereo: bool,
    /// Per-frame exposure jitter j: gain ~ U(1−j, 1+j); 0 = off.
    #[arg(long, default_value_t = 0.0)]
    pub exposure_jitter: f64,
    /// Moving cars per drive.
    #[arg(long, default_value_t = 4)]
    pub moving_cars: usize,
    /// LiDAR azimuth steps per revolution.
    #[arg(long, default_value_t = 2000)]
    pub lidar_azimuths: usize,
    /// Write JPEG colour images instead of PNG.
    #[arg(long)]
    pub jpeg: bool,
    /// Colour rays per pixel along each axis (anti-aliasing; 1 = one ray per pixel).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=8))]
    pub supersample: u32,
    /// Factor on the road curvature: 1 = the default gentle bends (≤ 1/180 m⁻¹); e.g. 6 for
    /// drives that turn (≈ 1/30 m⁻¹), to check that a pose network learns yaw.
    #[arg(long, default_value_t = 1.0)]
    pub curvature: f64,
    /// Write into a non-empty --out folder, replacing an earlier synth output there
    /// (`2011_09_26/`, `odometry/`, `splits/synth/` are deleted first).
    #[arg(long)]
    pub force: bool,
}

impl SynthArgs {
    /// The library options.
    pub fn options(&self) -> SynthOptions {
        SynthOptions {
            out: self.out.clone(),
            width: self.width,
            height: self.height,
            frames: self.frames,
            drives: self.drives,
            seed: self.seed,
            speed: self.speed,
            stereo: self.stereo,
            exposure_jitter: self.exposure_jitter,
            moving_cars: self.moving_cars,
            lidar_azimuths: self.lidar_azimuths,
            jpeg: self.jpeg,
            supersample: self.supersample as usize,
            curvature: self.curvature,
            progress: true,
        }
    }

    /// Runs the command; returns the summary.
    pub fn run(&self) -> Result<SynthSummary> {
        let non_empty = std::fs::read_dir(&self.out).is_ok_and(|mut d| d.next().is_some());
        if non_empty && !self.force {
            return Err(Error::Config(format!(
                "--out {}: the folder is not empty; pass --force to replace an earlier synth \
                 output there (its 2011_09_26/, odometry/ and splits/synth/ are deleted), or \
                 choose another folder",
                self.out.display()
            )));
        }
        generate(&self.options())
    }
}

/// `tcdepth export-gt`: LiDAR ground truth of a split, or the depth maps of a folder data set, as
/// a Monodepth2-style `gt_depths.npz`.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Examples:
  tcdepth export-gt --data-path synth --split synth/splits/synth/test_files.txt --out gt.npz
  tcdepth export-gt --folder my_video --out my_video/gt_depths.npz   # depth/ + scale.txt

A folder's map i is frame i (file-name order), as in `predict --folder --stack`; every frame needs
its depth/<stem>.png. Folder frames are not KITTI-shaped: evaluate them with --no-garg-crop.")]
#[command(group(clap::ArgGroup::new("source").required(true).args(["split", "folder"])))]
pub struct ExportGtArgs {
    /// KITTI raw root (`--data_path` of Monodepth2).
    #[arg(long, requires = "split")]
    pub data_path: Option<PathBuf>,
    /// Split file (`folder frame side` lines), e.g. splits/eigen/test_files.txt.
    #[arg(long, requires = "data_path")]
    pub split: Option<PathBuf>,
    /// A folder data set: its depth/<stem>.png maps (depth = value / scale, depth/scale.txt or
    /// 256) of every frame.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["z_depth", "fix_sub2ind"])]
    pub folder: Option<PathBuf>,
    /// Output `.npz`.
    #[arg(long, default_value = "gt_depths.npz")]
    pub out: PathBuf,
    /// Store camera z instead of velodyne x (Monodepth2's file uses velodyne x).
    #[arg(long)]
    pub z_depth: bool,
    /// Use the correct row-major duplicate index instead of Monodepth2's sub2ind quirk.
    #[arg(long)]
    pub fix_sub2ind: bool,
}

impl ExportGtArgs {
    /// Runs the export; returns the number of maps.
    pub fn run(&self) -> Result<usize> {
        if let Some(dir) = &self.folder {
            return crate::data::gt::export_folder_gt(dir, &self.out);
        }
        let (Some(root), Some(split)) = (&self.data_path, &self.split) else {
            return Err(Error::Config(
                "export-gt: give --data-path DIR --split FILE, or --folder DIR".into(),
            ));
        };
        let opts = DepthMapOptions {
            cam: 2,
            vel_depth: !self.z_depth,
            duplicates: if self.fix_sub2ind {
                DuplicateIndex::RowMajor
            } else {
                DuplicateIndex::Monodepth2
            },
        };
        crate::data::gt::export_gt(root, split, &self.out, &opts)
    }
}

/// `tcdepth visp-to-folder`: a ViSP Castle-simu folder (rendered frames with true depth and camera
/// poses) as an own-video folder data set with `depth/` and `poses.txt`.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Example:
  tcdepth visp-to-folder --src /usr/share/visp-images-data/ViSP-images/mbt-depth/Castle-simu --out castle

Writes images/frame_NNNN.pgm, intrinsics.txt (from Config/chateau.xml), poses.txt (camera → world,
KITTI rows) and depth/frame_NNNN.png with depth/scale.txt (the depth camera re-projected into the
colour camera).")]
pub struct VispArgs {
    /// The Castle-simu folder (Images/, Depth/, CameraPose/, Config/).
    #[arg(long, value_name = "DIR")]
    pub src: PathBuf,
    /// Output folder data set.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// First frame (1-based, as in the file names).
    #[arg(long, default_value_t = 1)]
    pub first: usize,
    /// Last frame [default: the last Images/Image_NNNN.pgm].
    #[arg(long)]
    pub last: Option<usize>,
}

impl VispArgs {
    /// Runs the conversion; returns the number of frames written.
    pub fn run(&self) -> Result<usize> {
        let last = match self.last {
            Some(l) => l,
            None => {
                let dir = self.src.join("Images");
                let frames = crate::data::folder::list_images(&dir)?;
                frames
                    .iter()
                    .filter_map(|p| crate::data::folder::frame_number(p))
                    .max()
                    .ok_or_else(|| {
                        Error::Data(format!("{}: no Image_NNNN.pgm frames", dir.display()))
                    })?
            }
        };
        if self.first == 0 || last < self.first {
            return Err(Error::Config(format!(
                "--first {} / --last {last}: need 1 ≤ first ≤ last",
                self.first
            )));
        }
        crate::data::visp::visp_castle_to_folder(&self.src, &self.out, self.first, last)
    }
}
