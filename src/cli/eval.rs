//! `tcdepth eval`: Eigen depth metrics (spec §7.1) of external predictions, or of a trained
//! checkpoint run on the split's images, against ground truth.

use std::path::{Path, PathBuf};

use clap::Args;

use crate::cli::{PredKind, write_text};
use crate::data::gt::read_gt_depths;
use crate::data::maps::read_maps;
use crate::data::{Dataset, KittiRaw};
use crate::error::{Error, Result};
use crate::infer::PostProcess;
use crate::metrics::{EigenOptions, EigenReport, evaluate_eigen, post_process_disparity};
use crate::tensor::Tensor;
use crate::train::open_predictor;

const EXAMPLES: &str = "\
Examples:
  # a synthetic drive, its LiDAR ground truth, then predictions saved by any model
  tcdepth synth --out synth --width 320 --height 96 --frames 40
  tcdepth export-gt --data-path synth --split synth/splits/synth/test_files.txt --out synth/gt_depths.npz
  tcdepth eval --ext-disp preds.npy --gt synth/gt_depths.npz --json eval.json

  # Monodepth2's files: gt_depths.npz from export_gt_depth.py, disps from --save_pred_disps
  tcdepth eval --ext-disp disps_eigen_split.npy --gt splits/eigen/gt_depths.npz

  # stereo-trained model without median scaling (Monodepth2's 5.4 factor)
  tcdepth eval --ext-disp disps.npy --gt gt_depths.npz --no-median-scaling --pred-depth-scale-factor 5.4

  # flip post-processing: the file holds 2N maps, N for the images then N for the mirrored images
  tcdepth eval --ext-disp disps_pp.npy --gt gt_depths.npz --post-process

  # an own-video folder with depth/: a checkpoint on its frames, or predict's --stack of it
  tcdepth eval --checkpoint runs/my_video --folder my_video
  tcdepth eval --ext-disp pred/disp.npy --folder my_video

  # a tcdepth checkpoint run on the split the GT was exported from (same file order)
  tcdepth eval --checkpoint runs/tc --data-path synth --split synth/splits/synth/test_files.txt \
      --gt synth/gt_depths.npz

Prediction files: .npy [N,H,W] / [N,1,H,W] / object array of 2-d maps, or .npz (key --key, else
disp / pred_disps / depth / data / the only array); map i belongs to GT map i; any resolution
(resized to the GT size with cv2-style bilinear interpolation before inverting).
With --checkpoint, sample i of --split (triplet [i, i-1, i+1], a missing neighbour replaced by the
frame itself, resized to the checkpoint's training size) is evaluated against GT map i; the
disparity is disp_to_depth(sigmoid) with the checkpoint's depth range; --post-process also runs
the model on the mirrored triplet.";

/// `tcdepth eval`: Eigen depth metrics of external predictions.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
pub struct EvalArgs {
    /// Predictions to evaluate (`.npy` / `.npz`, N maps; like Monodepth2's --ext_disp_to_eval).
    #[arg(long, value_name = "FILE")]
    pub ext_disp: Option<PathBuf>,
    /// Evaluate a tcdepth checkpoint instead: a `tcdepth train --out` folder or checkpoint file,
    /// run on the images of --split under --data-path.
    #[arg(long, value_name = "DIR", conflicts_with = "ext_disp")]
    pub checkpoint: Option<PathBuf>,
    /// KITTI-raw root holding the split's images (with --checkpoint).
    #[arg(long, value_name = "DIR", requires = "checkpoint")]
    pub data_path: Option<PathBuf>,
    /// Split file the ground truth was exported from, e.g. splits/eigen/test_files.txt (with
    /// --checkpoint; line i must belong to GT map i).
    #[arg(long, value_name = "FILE", requires = "checkpoint")]
    pub split: Option<PathBuf>,
    /// A folder data set (`images/`, `depth/` + `scale.txt`; see the README): ground truth from
    /// its depth/ maps (map i = frame i, unless --gt is given), and with --checkpoint the model
    /// runs on its frames (triplet [i, i-1, i+1], the ends using themselves). No Garg crop.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["data_path", "split"])]
    pub folder: Option<PathBuf>,
    /// Ground truth: `gt_depths.npz` from `tcdepth export-gt` or Monodepth2's export_gt_depth.py
    /// [default with --folder: the folder's depth/].
    #[arg(long, value_name = "FILE", required_unless_present = "folder")]
    pub gt: Option<PathBuf>,
    /// `.npz` member holding the predictions.
    #[arg(long)]
    pub key: Option<String>,
    /// What the prediction values are.
    #[arg(long, value_enum, default_value_t = PredKind::ScaledDisp)]
    pub pred_kind: PredKind,
    /// Turn per-image median scaling off (Monodepth2's --disable_median_scaling).
    #[arg(long)]
    pub no_median_scaling: bool,
    /// Multiply predicted depth by this before scaling (Monodepth2's --pred_depth_scale_factor).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub pred_depth_scale_factor: f64,
    /// Lower depth cap in metres.
    #[arg(long, default_value_t = 1e-3, allow_negative_numbers = true)]
    pub min_depth: f64,
    /// Upper depth cap in metres.
    #[arg(long, default_value_t = 80.0, allow_negative_numbers = true)]
    pub max_depth: f64,
    /// Evaluate every pixel instead of the Garg/Eigen crop.
    #[arg(long)]
    pub no_garg_crop: bool,
    /// Flip post-processing (Monodepth2's --post_process): the file holds 2N maps — first the N
    /// predictions, then the N predictions for the horizontally mirrored images, as predicted
    /// (mirrored); with an .npz, these may instead be a separate member `disp_flipped`.
    #[arg(long)]
    pub post_process: bool,
    /// Write the full report (options, mean, ratio statistics, per image) as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

impl EvalArgs {
    /// The evaluation options.
    pub fn options(&self) -> Result<EigenOptions> {
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth && self.max_depth.is_finite())
        {
            return Err(Error::Config(format!(
                "--min-depth {} / --max-depth {}: need 0 < min < max",
                self.min_depth, self.max_depth
            )));
        }
        if !(self.pred_depth_scale_factor > 0.0 && self.pred_depth_scale_factor.is_finite()) {
            return Err(Error::Config(format!(
                "--pred-depth-scale-factor {} must be positive",
                self.pred_depth_scale_factor
            )));
        }
        Ok(EigenOptions {
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            garg_crop: !self.no_garg_crop && self.folder.is_none(),
            median_scaling: !self.no_median_scaling,
            pred_depth_scale_factor: self.pred_depth_scale_factor,
        })
    }

    /// Loads the scaled disparities to evaluate (after post-processing), one per GT map.
    pub fn load_predictions(&self, n_gt: usize) -> Result<Vec<Tensor>> {
        let Some(path) = &self.ext_disp else {
            return match &self.checkpoint {
                Some(c) => self.checkpoint_predictions(c, n_gt),
                None => Err(Error::Config(
                    "give the predictions with --ext-disp FILE (.npy / .npz) or a model with --checkpoint DIR"
                        .into(),
                )),
            };
        };
        let maps = read_maps(path, self.key.as_deref())?;
        let maps: Vec<Tensor> = maps
            .iter()
            .map(|m| self.pred_kind.to_disparity(m))
            .collect();
        if !self.post_process {
            if maps.len() != n_gt {
                return Err(Error::Data(format!(
                    "{}: {} predictions but {} holds {n_gt} ground-truth maps",
                    path.display(),
                    maps.len(),
                    self.gt_name()
                )));
            }
            return Ok(maps);
        }
        let is_npz = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("npz"));
        let flipped = if is_npz && maps.len() == n_gt {
            let f = read_maps(path, Some("disp_flipped")).map_err(|e| {
                Error::Data(format!(
                    "--post-process: {} holds {n_gt} maps and no usable `disp_flipped` member ({e})",
                    path.display()
                ))
            })?;
            f.iter().map(|m| self.pred_kind.to_disparity(m)).collect()
        } else if maps.len() == 2 * n_gt {
            maps[n_gt..].to_vec()
        } else {
            return Err(Error::Data(format!(
                "--post-process: {} holds {} maps; expected {} (N = {n_gt} ground-truth maps in {}, then their {n_gt} mirrored predictions)",
                path.display(),
                maps.len(),
                2 * n_gt,
                self.gt_name()
            )));
        };
        maps[..n_gt]
            .iter()
            .zip(&flipped)
            .enumerate()
            .map(|(i, (l, r))| {
                post_process_disparity(l, &r.flip_last_axis())
                    .map_err(|e| Error::Data(format!("{}: map {i}: {e}", path.display())))
            })
            .collect()
    }

    /// What the ground truth is, for messages.
    fn gt_name(&self) -> String {
        match (&self.gt, &self.folder) {
            (Some(g), _) => g.display().to_string(),
            (None, Some(f)) => f.join("depth").display().to_string(),
            (None, None) => "--gt".into(),
        }
    }

    /// Scaled disparities of the checkpoint on the images of `--split` or `--folder` (one per GT
    /// map).
    fn checkpoint_predictions(&self, checkpoint: &Path, n_gt: usize) -> Result<Vec<Tensor>> {
        let (ds, split): (Box<dyn Dataset>, PathBuf) =
            match (&self.folder, &self.data_path, &self.split) {
                (Some(dir), _, _) => (
                    Box::new(crate::data::FolderDataset::open(dir, true)?),
                    dir.clone(),
                ),
                (None, Some(root), Some(split)) => {
                    (Box::new(KittiRaw::open(root, split)?), split.clone())
                }
                _ => {
                    return Err(Error::Config(
                        "--checkpoint needs --data-path DIR and --split FILE, or --folder DIR (the \
                         images to run the model on)"
                            .into(),
                    ));
                }
            };
        let ds = ds.as_ref();
        let split = split.as_path();
        if ds.len() != n_gt {
            return Err(Error::Data(format!(
                "{}: {} samples but {} holds {n_gt} ground-truth maps (export the GT from the same split or folder)",
                split.display(),
                ds.len(),
                self.gt_name()
            )));
        }
        let post = if self.post_process {
            PostProcess::FlipAverage
        } else {
            PostProcess::Off
        };
        open_predictor(checkpoint)?.dataset_disparities(
            ds,
            post,
            &split.display().to_string(),
            Some("eval"),
        )
    }

    /// Runs the evaluation, writes the JSON if asked; returns the report (the binary prints
    /// [`EigenReport::table`]).
    pub fn run(&self) -> Result<EigenReport> {
        let opts = self.options()?;
        let gts = match (&self.gt, &self.folder) {
            (Some(gt), _) => {
                if !gt.is_file() {
                    return Err(Error::Data(format!(
                        "{}: no such ground-truth file",
                        gt.display()
                    )));
                }
                read_gt_depths(gt)?
            }
            (None, Some(dir)) => crate::data::gt::folder_gt_depths(dir)?,
            (None, None) => {
                return Err(Error::Config(
                    "give the ground truth with --gt FILE (or --folder DIR with depth/)".into(),
                ));
            }
        };
        if gts.is_empty() {
            return Err(Error::Data(format!(
                "{}: no ground-truth maps",
                self.gt_name()
            )));
        }
        let preds = self.load_predictions(gts.len())?;
        let pred_name = self
            .ext_disp
            .as_ref()
            .or(self.checkpoint.as_ref())
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        let report = evaluate_eigen(&gts, &preds, &opts).map_err(|e| {
            Error::Data(format!(
                "evaluating {pred_name} against {}: {}",
                self.gt_name(),
                crate::cli::plain_message(&e)
            ))
        })?;
        if let Some(j) = &self.json {
            write_text(j, &report.to_json()?)?;
        }
        Ok(report)
    }
}
