//! `tcdepth predict`: depth from a trained checkpoint for one image, an explicit triplet or a
//! whole video folder — colour-mapped disparity PNGs, raw depth `.npy`, optional 16-bit depth
//! PNGs, coloured point clouds per frame and fused over consecutive frames.
//!
//! The prediction itself is [`crate::infer`]'s ([`crate::infer::Predictor`], the
//! [`crate::infer::FrameWindow`] of a folder's triplets, the camera check); this module parses
//! the arguments, picks the inputs and writes the files.
//!
//! # Conventions
//!
//! * **Input size**: every image is resized to the checkpoint's training size (recorded in the
//!   checkpoint) with the loader's Lanczos resize; the outputs are resized back to each image's
//!   native size (the sigmoid disparity bilinearly, cv2-style, then converted to depth).
//! * **Triplets** (TC-Depth): frame i is predicted from the views `[i, i−1, i+1]`. A missing
//!   neighbour (a single image, the first and last frame of a folder) is replaced by the frame
//!   itself, as in evaluation (spec §7.1) and the folder loader. The Monodepth2 baseline uses the
//!   centre image only.
//! * **Depth** = `--scale · 1 / scaled_disp`, `scaled_disp = disp_to_depth(σ, min, max)` with the
//!   checkpoint's depth range (0.1, 100 by default): monocular depth is known up to scale only.
//! * **Intrinsics** (for the point clouds): `--intrinsics fx,fy,cx,cy` in pixels of the input
//!   images' native size, or `--calib FILE`, or a folder's `intrinsics.txt`, else the camera the
//!   checkpoint was trained with ([`crate::train::TrainOptions::intrinsics`]), else KITTI's normalised K (spec
//!   §6.4), each normalised one scaled to each image's size. Given intrinsics that differ from
//!   the checkpoint's camera are used, and the difference is reported.
//! * **Output names**: [`crate::data::folder::output_stem`] with the frame numbers of
//!   [`crate::data::folder::frame_numbers`], the rule `tcm` finds per-frame files by.

use std::path::{Path, PathBuf};

use clap::{ArgGroup, Args};
use nalgebra::Matrix4;

use crate::camera::{Intrinsics, KITTI_NORMALISED};
use crate::cli::write_text;
use crate::data::calib::read_calib_intrinsics;
use crate::data::folder::{frame_numbers, list_images, output_stem, parse_intrinsics};
use crate::data::poses::{read_kitti_poses, read_poses_auto, write_kitti_poses};
use crate::error::{Error, Result};
use crate::export::ply::{PlyFormat, PointCloud, backproject, fuse, write_ply};
use crate::export::{write_depth_npy, write_depth_png16, write_disparity_png};
use crate::infer::{CameraSource, FrameWindow, ModelKind, PostProcess, camera_check};
use crate::metrics::resize::resize_bilinear;
use crate::tensor::Tensor;
use crate::train::open_predictor;

/// KITTI's 16-bit depth PNG convention: `value = round(depth · 256)`, 0 = invalid.
pub const PNG16_SCALE: f64 = 256.0;

const EXAMPLES: &str = "\
Examples:
  # one image (TC-Depth uses the image as its own previous and next frame; a Monodepth2
  # baseline checkpoint uses only the current image in every mode)
  tcdepth predict --checkpoint runs/tc --image frame.png --out pred/

  # an explicit triplet: previous, current, next (outputs are for the current frame)
  tcdepth predict --checkpoint runs/tc --triplet f041.png f042.png f043.png --out pred/

  # a video folder (frames sorted by file name), 16-bit PNGs, clouds fused over 5 frames
  # with the checkpoint's pose network, camera intrinsics in pixels
  tcdepth predict --checkpoint runs/tc --folder my_video/ --out pred/ --png16 --fuse 5 \\
      --intrinsics 721.5,721.5,609.6,172.9

  # a folder data set with poses.txt: --fuse uses those poses; --stack for eval --ext-disp
  tcdepth predict --checkpoint runs/tc --folder my_video/ --out pred/ --fuse 5 --stack pred/disp.npy

  # the lines of a KITTI-raw split as one [N, h, w] stack (pairs with export-gt of that split)
  tcdepth predict --checkpoint runs/tc --split synth/splits/synth/test_files.txt \
      --data-path synth --stack preds.npy --out pred/

  # the same with known camera-to-world poses (KITTI odometry rows) and metric scale
  tcdepth predict --checkpoint runs/tc --folder seq00/image_2 --out pred/ --no-ply \\
      --fuse 10 --poses poses/00.txt --calib seq00/calib.txt --scale 5.4

Outputs per frame (named by the image's file stem, with _f<number> appended when the stem does not
end in a number of its own, so that `tcdepth tcm --pred` finds frame i by the number of frame i's
image; a single --image keeps its stem as it is; at the image's native size):
  <stem>_disp.png     magma colour map of the disparity (Monodepth2 normalisation)
  <stem>_depth.npy    float32 [H, W] depth (up to scale; multiplied by --scale)
  <stem>_depth16.png  with --png16: uint16 round(depth·256), 0 = invalid or beyond --max-depth
                      (KITTI convention: depth = value / 256 m, at most 256 m)
  <stem>.ply          coloured point cloud in the camera frame (x right, y down, z forward),
                      points beyond --max-depth dropped; off with --no-ply
  fused_<first>_<last>.ply  with --fuse N: N consecutive frames in the first frame's camera
  --stack FILE        float32 [N, h, w] scaled disparities at the network size (eval --ext-disp)
  poses_pred.txt      with --fuse, no --poses and no poses.txt in --folder: the pose network's poses
                      (KITTI rows, frame 0 = identity, translation × --scale)

Depth is 1/disp_to_depth(σ, min, max) with the checkpoint's depth range (0.1–100): monocular
depth is known up to an unknown scale, --scale multiplies depth (and predicted poses).";

/// `tcdepth predict`: depth, colour maps and point clouds from a trained checkpoint.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
#[command(group(ArgGroup::new("input").required(true).args(["image", "triplet", "folder", "split"])))]
pub struct PredictArgs {
    /// Training run folder (`tcdepth train --out`, holds checkpoint.safetensors) or a checkpoint file.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: PathBuf,
    /// One image. TC-Depth needs a triplet: the image is used as its own previous and next frame
    /// (a Monodepth2-baseline checkpoint needs only the one image).
    #[arg(long, value_name = "FILE")]
    pub image: Option<PathBuf>,
    /// Three images in temporal order: previous, current, next; the outputs are for the current one.
    #[arg(long, num_args = 3, value_names = ["PREV", "CUR", "NEXT"])]
    pub triplet: Option<Vec<PathBuf>>,
    /// A video folder: every image (png/jpg/pgm/ppm) in it, or in its images/ subfolder, sorted by
    /// file name; frame i uses frames i−1 and i+1 (the first and last frame: themselves).
    #[arg(long, value_name = "DIR")]
    pub folder: Option<PathBuf>,
    /// The samples of a KITTI-raw split file (`folder frame side` lines, under --data-path):
    /// only the --stack is written, map i = line i (what `eval --ext-disp` pairs with the
    /// `export-gt` of the same split).
    #[arg(long, value_name = "FILE", requires_all = ["data_path", "stack"])]
    pub split: Option<PathBuf>,
    /// KITTI-raw root of --split.
    #[arg(long, value_name = "DIR", requires = "split")]
    pub data_path: Option<PathBuf>,
    /// Also write every predicted frame's scaled disparity (disp_to_depth with the checkpoint's
    /// depth range) as one float32 [N, h, w] .npy at the network's input size: map i = frame i
    /// (of --folder, in file-name order) or line i (of --split), the layout `eval --ext-disp`
    /// reads.
    #[arg(long, value_name = "FILE.npy")]
    pub stack: Option<PathBuf>,
    /// Output folder.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Write a coloured point cloud per frame (the default).
    #[arg(long, overrides_with = "no_ply")]
    pub ply: bool,
    /// Do not write per-frame point clouds.
    #[arg(long, overrides_with = "ply")]
    pub no_ply: bool,
    /// Fuse the point clouds of every N consecutive frames (folder input) into one, using the
    /// pose network or --poses.
    #[arg(long, value_name = "N")]
    pub fuse: Option<usize>,
    /// Camera-to-world poses for --fuse: KITTI odometry text, one row-major 3×4 per line, one line
    /// per frame in file-name order [default: the --folder's poses.txt (KITTI or TUM lines) when
    /// it has one, else the checkpoint's pose network].
    #[arg(long, value_name = "FILE", requires = "fuse")]
    pub poses: Option<PathBuf>,
    /// Also write 16-bit depth PNGs: round(depth · 256), 0 = invalid (KITTI convention).
    #[arg(long)]
    pub png16: bool,
    /// Farthest depth kept in point clouds and 16-bit PNGs (farther pixels: no point / 0).
    #[arg(long, default_value_t = 80.0, allow_negative_numbers = true)]
    pub max_depth: f64,
    /// Multiply depth (and predicted pose translations) by this, e.g. a known metric scale.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub scale: f64,
    /// Camera intrinsics `fx,fy,cx,cy` in pixels of the input images' native size [default: a
    /// folder's intrinsics.txt, else the camera the checkpoint was trained with, else KITTI's
    /// normalised K 0.58,1.92,0.5,0.5 × size]. A difference from the checkpoint's camera is
    /// reported (predict.json `checkpoint_camera`).
    #[arg(
        long,
        value_name = "FX,FY,CX,CY",
        conflicts_with = "calib",
        allow_hyphen_values = true
    )]
    pub intrinsics: Option<String>,
    /// Intrinsics from a file: KITTI calib_cam_to_cam.txt (P_rect_02), odometry calib.txt (P2),
    /// or `fx fy cx cy` / a 3×3 K in pixels (a folder data set's intrinsics.txt).
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Write ASCII PLY instead of binary little-endian.
    #[arg(long)]
    pub ascii_ply: bool,
}

/// What `tcdepth predict` wrote.
#[derive(Clone, Debug)]
pub struct PredictSummary {
    /// Frames predicted.
    pub frames: usize,
    /// Per-frame files written.
    pub files: Vec<PathBuf>,
    /// Fused clouds written.
    pub fused: Vec<PathBuf>,
    /// The model kind of the checkpoint.
    pub model: ModelKind,
    /// The network input size (H, W).
    pub size: (usize, usize),
}

/// Writes `maps` (`[h, w]` each, `size` = (h, w)) as one float32 `[N, h, w]` `.npy`.
///
/// # Errors
/// [`Error::Config`] without maps; I/O errors naming the file.
fn write_stack(path: &Path, maps: &[Tensor], (h, w): (usize, usize)) -> Result<()> {
    if maps.is_empty() {
        return Err(Error::Config(format!(
            "--stack {}: no frames were predicted",
            path.display()
        )));
    }
    let mut data = Vec::with_capacity(maps.len() * h * w);
    for m in maps {
        data.extend_from_slice(m.data());
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    crate::data::npy::write_npy(
        path,
        &crate::data::npy::NpyArray::f32(&[maps.len(), h, w], data),
    )
}

/// Parses `--intrinsics fx,fy,cx,cy` (pixels).
///
/// # Errors
/// [`Error::Config`] quoting the value.
pub fn parse_intrinsics_arg(s: &str) -> Result<Intrinsics> {
    let bad = |why: &str| {
        Error::Config(format!(
            "--intrinsics {s:?}: {why}; expected four comma-separated numbers fx,fy,cx,cy in pixels \
             of the input images (e.g. 721.5,721.5,609.6,172.9)"
        ))
    };
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad("not a list of numbers"))?;
    if v.len() != 4 {
        return Err(bad(&format!("{} values", v.len())));
    }
    if !(v[0] > 0.0 && v[1] > 0.0 && v.iter().all(|x| x.is_finite())) {
        return Err(bad("focal lengths must be positive and all values finite"));
    }
    Ok(Intrinsics {
        fx: v[0],
        fy: v[1],
        cx: v[2],
        cy: v[3],
    })
}

impl PredictArgs {
    fn check(&self) -> Result<()> {
        if !(self.max_depth > 0.0 && self.max_depth.is_finite()) {
            return Err(Error::Config(format!(
                "--max-depth {} must be positive",
                self.max_depth
            )));
        }
        if !(self.scale > 0.0 && self.scale.is_finite()) {
            return Err(Error::Config(format!(
                "--scale {} must be positive",
                self.scale
            )));
        }
        if let Some(n) = self.fuse {
            if n < 2 {
                return Err(Error::Config(format!(
                    "--fuse {n}: fusing needs at least 2 frames"
                )));
            }
            if self.folder.is_none() {
                return Err(Error::Config(
                    "--fuse needs a video folder (--folder DIR)".into(),
                ));
            }
        }
        Ok(())
    }

    /// Refuses an `--out` inside the `--folder` it reads: the written `_disp.png` files would be
    /// read as frames by the next run.
    fn check_out_outside_input(&self) -> Result<()> {
        let Some(dir) = &self.folder else {
            return Ok(());
        };
        // `--out` may not exist yet: canonicalise its deepest existing ancestor.
        let abs = |p: &Path| -> Option<PathBuf> {
            let mut base = p.to_path_buf();
            let mut rest = Vec::new();
            while !base.exists() {
                rest.push(base.file_name()?.to_owned());
                base = base
                    .parent()
                    .filter(|b| !b.as_os_str().is_empty())?
                    .to_path_buf();
            }
            let mut c = base.canonicalize().ok()?;
            c.extend(rest.iter().rev());
            Some(c)
        };
        let out = abs(&self.out).or_else(|| std::path::absolute(&self.out).ok());
        let input = dir.canonicalize().ok();
        if let (Some(out), Some(input)) = (out, input)
            && out.starts_with(&input)
        {
            return Err(Error::Config(format!(
                "--out {} is inside --folder {}: its outputs would be read as frames by the next \
                 run; choose an output folder outside the input",
                self.out.display(),
                dir.display()
            )));
        }
        Ok(())
    }

    /// The image files and the frames to predict (indices into them).
    fn inputs(&self) -> Result<(Vec<PathBuf>, Vec<usize>)> {
        let exists = |p: &Path| {
            if p.is_file() {
                Ok(())
            } else {
                Err(Error::Data(format!("{}: no such image file", p.display())))
            }
        };
        if let Some(img) = &self.image {
            exists(img)?;
            return Ok((vec![img.clone()], vec![0]));
        }
        if let Some(t) = &self.triplet {
            for p in t {
                exists(p)?;
            }
            // stored in temporal order; frame 1 (the current one) is predicted
            return Ok((t.clone(), vec![1]));
        }
        let Some(dir) = self.folder.as_ref() else {
            return Err(Error::Config(
                "give the input with --image FILE, --triplet PREV CUR NEXT or --folder DIR".into(),
            ));
        };
        if !dir.is_dir() {
            return Err(Error::Data(format!(
                "--folder {}: no such directory",
                dir.display()
            )));
        }
        let img_dir = if dir.join("images").is_dir() {
            dir.join("images")
        } else {
            dir.clone()
        };
        let frames = list_images(&img_dir)?;
        if frames.is_empty() {
            return Err(Error::Data(format!(
                "{}: no images (.png/.jpg/.jpeg/.pgm/.ppm)",
                img_dir.display()
            )));
        }
        let n = frames.len();
        Ok((frames, (0..n).collect()))
    }

    /// The intrinsics of the point clouds and where they come from: `--intrinsics`, `--calib`, a
    /// folder's `intrinsics.txt`, the camera the checkpoint was trained with (`recorded`), else
    /// KITTI's normalised K.
    fn intrinsics(&self, recorded: Option<Intrinsics>) -> Result<(CameraSource, String)> {
        if let Some(s) = &self.intrinsics {
            return Ok((
                CameraSource::Pixels(parse_intrinsics_arg(s)?),
                "--intrinsics".into(),
            ));
        }
        if let Some(c) = &self.calib {
            return Ok((
                CameraSource::Pixels(read_calib_intrinsics(c)?),
                format!("--calib {}", c.display()),
            ));
        }
        if let Some(dir) = &self.folder {
            let f = dir.join("intrinsics.txt");
            if f.is_file() {
                let text = std::fs::read_to_string(&f).map_err(|e| Error::io(&f, e))?;
                return Ok((
                    CameraSource::Pixels(parse_intrinsics(&text, &f)?),
                    f.display().to_string(),
                ));
            }
        }
        Ok(match recorded {
            Some(k) => (
                CameraSource::Normalised(k),
                "the checkpoint (the camera it was trained with)".into(),
            ),
            None => (
                CameraSource::Normalised(KITTI_NORMALISED),
                "KITTI's normalised default (the checkpoint records no camera)".into(),
            ),
        })
    }

    /// Runs the prediction and writes the files.
    ///
    /// # Errors
    /// Bad options, a missing / inconsistent checkpoint, unreadable images (naming the file),
    /// I/O errors.
    pub fn run(&self) -> Result<PredictSummary> {
        self.check()?;
        if let (Some(split), Some(root)) = (&self.split, &self.data_path) {
            return self.run_split(split, root);
        }
        // fail on a missing checkpoint before touching the images
        let recorded = crate::train::checkpoint::read_options(&crate::train::checkpoint::resolve(
            &self.checkpoint,
        )?)?
        .intrinsics;
        let (ksrc, k_origin) = self.intrinsics(recorded)?;
        let (paths, targets) = self.inputs()?;
        let folder_poses = self
            .folder
            .as_ref()
            .map(|d| d.join("poses.txt"))
            .filter(|p| self.fuse.is_some() && self.poses.is_none() && p.is_file());
        let given_poses = match (&self.poses, &folder_poses) {
            (Some(p), _) => Some((read_kitti_poses(p)?, format!("--poses {}", p.display()))),
            (None, Some(p)) => Some((
                read_poses_auto(p)?.into_iter().map(|s| s.pose).collect(),
                p.display().to_string(),
            )),
            (None, None) => None,
        };
        if let Some((v, what)) = &given_poses
            && v.len() != paths.len()
        {
            return Err(Error::Data(format!(
                "{what}: {} poses for {} frames (one line per image, file-name order)",
                v.len(),
                paths.len()
            )));
        }
        let given_poses = given_poses.map(|(v, _)| v);
        self.check_out_outside_input()?;
        let pred = open_predictor(&self.checkpoint)?;
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let format = if self.ascii_ply {
            PlyFormat::Ascii
        } else {
            PlyFormat::BinaryLe
        };
        let write_frame_ply = !self.no_ply;
        let numbers = frame_numbers(&paths);
        let mut window = FrameWindow::new(paths);
        // Triplet input: views are stored [prev, cur, next]; the window's triplet_of(1, 3) is
        // [1, 0, 2], i.e. exactly (cur, prev, next).
        let bar = crate::progress::bar("predicting", targets.len() as u64, 0, true);
        let mut files = Vec::new();
        let mut fused = Vec::new();
        let mut chunk: Vec<(usize, PointCloud)> = Vec::new();
        let mut pred_poses: Vec<Matrix4<f64>> = Vec::new();
        let mut prev_input: Option<Tensor> = None;
        let mut k_check = serde_json::Value::Null;
        let mut stack = Vec::new();
        for (n_done, &i) in targets.iter().enumerate() {
            let sigmoid = window.predict(&pred, i)?;
            let frame = window.frame(i).expect("loaded by predict").clone();
            // One image has no sequence to number: its outputs keep its own stem.
            let stem = match numbers.len() {
                1 => window
                    .path(i)
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "000000".into()),
                _ => output_stem(window.path(i), numbers[i]),
            };
            let (h0, w0) = (frame.native.shape()[1], frame.native.shape()[2]);
            if n_done == 0 {
                k_check = camera_check(&ksrc, &k_origin, recorded, w0, h0);
                if let Some(note) = k_check.get("note").and_then(|n| n.as_str()) {
                    bar.suspend(|| eprintln!("note: {note}"));
                }
            }
            if self.stack.is_some() {
                stack.push(pred.to_depth(&sigmoid).0);
            }
            let native_sigmoid = resize_bilinear(&sigmoid, h0, w0)?;
            let (disp, depth) = pred.to_depth(&native_sigmoid);
            let depth = depth.map(|d| d * self.scale as f32);
            let out = |suffix: &str| self.out.join(format!("{stem}{suffix}"));
            write_disparity_png(&out("_disp.png"), &disp)?;
            write_depth_npy(&out("_depth.npy"), &depth)?;
            files.push(out("_disp.png"));
            files.push(out("_depth.npy"));
            if self.png16 {
                let max = self.max_depth as f32;
                let capped = depth.map(|d| if d <= max { d } else { 0.0 });
                write_depth_png16(&out("_depth16.png"), &capped, PNG16_SCALE)?;
                files.push(out("_depth16.png"));
            }
            if write_frame_ply || self.fuse.is_some() {
                let k = ksrc.at(w0, h0);
                let cloud = backproject(&depth, &k, Some(&frame.native), self.max_depth)?;
                if write_frame_ply {
                    write_ply(&out(".ply"), &cloud, format)?;
                    files.push(out(".ply"));
                }
                if let Some(n) = self.fuse {
                    if given_poses.is_none() {
                        // camera-to-world pose of frame i: P_i = P_{i−1} · T_{i−1→i}⁻¹
                        let p = match (&prev_input, pred_poses.last()) {
                            (Some(a), Some(last)) => {
                                let mut t = pred.relative_pose(a, &frame.input)?;
                                for r in 0..3 {
                                    t[(r, 3)] *= self.scale;
                                }
                                let inv = t.try_inverse().ok_or_else(|| {
                                    Error::Numeric(format!(
                                        "pose network: singular transform between frames {} and {i}",
                                        i - 1
                                    ))
                                })?;
                                last * inv
                            }
                            _ => Matrix4::identity(),
                        };
                        pred_poses.push(p);
                        prev_input = Some(frame.input.clone());
                    }
                    chunk.push((i, cloud));
                    if chunk.len() == n || n_done + 1 == targets.len() {
                        fused.push(self.write_fused(
                            &window,
                            &numbers,
                            &chunk,
                            given_poses.as_deref().unwrap_or(&pred_poses),
                            format,
                        )?);
                        chunk.clear();
                    }
                }
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        if let Some(p) = &self.stack {
            write_stack(p, &stack, pred.size())?;
            files.push(p.clone());
        }
        if self.fuse.is_some() && given_poses.is_none() {
            let p = self.out.join("poses_pred.txt");
            write_kitti_poses(&p, &pred_poses)?;
            files.push(p);
        }
        let summary = PredictSummary {
            frames: targets.len(),
            files,
            fused,
            model: pred.nets.kind(),
            size: pred.size(),
        };
        write_text(
            &self.out.join("predict.json"),
            &serde_json::to_string_pretty(&serde_json::json!({
                "checkpoint": self.checkpoint,
                "model": format!("{:?}", summary.model),
                "input_size": [summary.size.0, summary.size.1],
                "frames": summary.frames,
                "scale": self.scale,
                "max_depth": self.max_depth,
                "png16_scale": PNG16_SCALE,
                "intrinsics": ksrc.describe(),
                "intrinsics_from": k_origin,
                "checkpoint_camera": k_check,
            }))
            .map_err(|e| Error::Data(e.to_string()))?,
        )?;
        Ok(summary)
    }

    /// `--split`: the scaled disparities of every line of a KITTI-raw split as the `--stack`.
    fn run_split(&self, split: &Path, root: &Path) -> Result<PredictSummary> {
        let stack_path = self.stack.as_ref().ok_or_else(|| {
            Error::Config("--split writes only the --stack FILE.npy: give --stack".into())
        })?;
        let ds = crate::data::KittiRaw::open(root, split)?;
        let pred = open_predictor(&self.checkpoint)?;
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let stack = pred.dataset_disparities(
            &ds,
            PostProcess::Off,
            &split.display().to_string(),
            Some("predicting"),
        )?;
        write_stack(stack_path, &stack, pred.size())?;
        let summary = PredictSummary {
            frames: stack.len(),
            files: vec![stack_path.clone()],
            fused: Vec::new(),
            model: pred.nets.kind(),
            size: pred.size(),
        };
        write_text(
            &self.out.join("predict.json"),
            &serde_json::to_string_pretty(&serde_json::json!({
                "checkpoint": self.checkpoint,
                "model": format!("{:?}", summary.model),
                "input_size": [summary.size.0, summary.size.1],
                "split": split,
                "frames": summary.frames,
                "stack": stack_path,
                "stack_values": "scaled disparity (disp_to_depth), [N, h, w] float32",
            }))
            .map_err(|e| Error::Data(e.to_string()))?,
        )?;
        Ok(summary)
    }

    fn write_fused(
        &self,
        window: &FrameWindow,
        numbers: &[usize],
        chunk: &[(usize, PointCloud)],
        poses: &[Matrix4<f64>],
        format: PlyFormat,
    ) -> Result<PathBuf> {
        let clouds: Vec<PointCloud> = chunk.iter().map(|(_, c)| c.clone()).collect();
        let ps: Vec<Matrix4<f64>> = chunk.iter().map(|(i, _)| poses[*i]).collect();
        let cloud = fuse(&clouds, &ps, 0)?;
        let (first, last) = (chunk[0].0, chunk[chunk.len() - 1].0);
        let path = self.out.join(format!(
            "fused_{}_{}.ply",
            output_stem(window.path(first), numbers[first]),
            output_stem(window.path(last), numbers[last])
        ));
        write_ply(&path, &cloud, format)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_argument() {
        let k = parse_intrinsics_arg("721.5, 721.5,609.6,172.9").unwrap();
        assert_eq!((k.fx, k.cy), (721.5, 172.9));
        for bad in ["1,2,3", "1,2,x,4", "0,1,2,3", "1,2,3,4,5", ""] {
            let e = parse_intrinsics_arg(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("--intrinsics {bad:?}")), "{e}");
        }
    }
}
