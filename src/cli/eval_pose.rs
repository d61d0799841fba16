//! `tcdepth eval-pose`: the absolute trajectory error of a checkpoint's pose network or of
//! external poses over 5-frame snippets with per-snippet scale alignment (Monodepth2's odometry
//! evaluation, [`crate::metrics::ate`]), a JSON report and a top-view trajectory plot.
//!
//! | ground truth | where the poses come from |
//! |---|---|
//! | `--dataset synth` | `odometry/poses/XX.txt` of a `tcdepth synth` root, moved to the colour camera 2 |
//! | `--dataset kitti-odom` | `poses/XX.txt` of a KITTI odometry root (camera 0), moved to camera 2 by `P2[0,3]/fx`: the camera whose images `image_2/` the pose network sees |
//! | `--dataset folder` | the folder's `poses.txt` (KITTI or TUM rows, camera → world) |
//! | `--gt-poses FILE` | a trajectory file (KITTI or TUM rows, line i = frame i); only with `--poses` |
//!
//! Predictions: `--checkpoint DIR` runs the pose network on each consecutive pair `(I_i, I_{i+1})`
//! of the sequence's frames (resized to the training size, evaluation-mode BatchNorm), giving
//! `T_{i→i+1}` exactly as Monodepth2's `evaluate_pose.py` feeds frames `[0, 1]`; or `--poses FILE`,
//! camera-to-world poses in KITTI (12 numbers) or TUM (`t x y z qx qy qz qw`) rows, line i = frame
//! i, turned into `T_{i→i+1} = P_{i+1}⁻¹·P_i`.
//!
//! The plot shows whole trajectories from above (x right, z forward of the first camera): the
//! ground truth, and the predicted local poses chained into a trajectory and scaled by one
//! least-squares factor for the whole sequence (a monocular trajectory has no scale of its own).
//! The drift of the chained trajectory is not what the ATE measures; it is there to see.

use std::path::{Path, PathBuf};

use clap::Args;
use nalgebra::{Matrix4, Vector3};
use serde::Serialize;

use crate::cli::write_text;
use crate::data::folder::FolderDataset;
use crate::data::kitti_odom::OdomSequence;
use crate::data::poses::{read_poses_auto, write_kitti_poses};
use crate::data::split::Side;
use crate::data::tcm_sequence::{TcmDataset, odom_poses, odom_root};
use crate::error::{Error, Result};
use crate::export::plot::LinePlot;
use crate::metrics::ate::{
    AteReport, MONODEPTH2_SNIPPET, SnippetChain, chain_trajectory, evaluate_ate, local_poses,
    trajectory_scale,
};
use crate::train::open_predictor;

const EXAMPLES: &str = "\
Examples:
  # a checkpoint's pose network on KITTI odometry sequences 09 and 10 (Monodepth2's protocol)
  tcdepth eval-pose --dataset kitti-odom --data-path /data/kitti_odometry --sequence 09 \\
      --checkpoint runs/tc --json pose09.json --plot pose09.png
  tcdepth eval-pose --dataset kitti-odom --data-path /data/kitti_odometry --sequence 10 \\
      --checkpoint runs/tc --json pose10.json

  # external poses (KITTI 12-number rows or TUM `t x y z qx qy qz qw`), line i = frame i
  tcdepth eval-pose --dataset kitti-odom --data-path /data/kitti_odometry --sequence 09 \\
      --poses orbslam_09.txt

  # a synthetic drive (has ground-truth poses); also save the predicted trajectory
  tcdepth synth --out synth --width 320 --height 96 --frames 40
  tcdepth eval-pose --dataset synth --data-path synth --checkpoint runs/tc \\
      --write-poses pred_poses.txt --plot traj.png

  # a folder data set with poses.txt, or two trajectory files without images
  tcdepth eval-pose --dataset folder --data-path my_video --checkpoint runs/tc
  tcdepth eval-pose --gt-poses gt.txt --poses pred.txt

ATE per snippet = √(Σ‖s·p_j − g_j‖²) / n (Monodepth2's normalisation) after aligning the first
frame and the least-squares scale s; the JSON also holds the textbook RMSE √(Σ‖e‖²/n).
Report: mean ± std over every full snippet.";

/// `tcdepth eval-pose`: ATE over 5-frame snippets of a pose network or external poses.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
#[command(group(clap::ArgGroup::new("prediction").required(true).args(["checkpoint", "poses"])))]
#[command(group(clap::ArgGroup::new("truth").required(true).args(["dataset", "gt_poses"])))]
pub struct EvalPoseArgs {
    /// Kind of sequence holding the ground-truth poses (and the frames for --checkpoint).
    #[arg(long, value_enum, requires = "data_path")]
    pub dataset: Option<TcmDataset>,
    /// Root of the data set (synth root, odometry root, or the folder).
    #[arg(long, value_name = "DIR")]
    pub data_path: Option<PathBuf>,
    /// Sequence (synth / kitti-odom), e.g. 09.
    #[arg(long, default_value = "00")]
    pub sequence: String,
    /// Or the ground truth as a trajectory file (KITTI or TUM rows, camera → world); needs --poses.
    #[arg(long, value_name = "FILE", conflicts_with = "checkpoint")]
    pub gt_poses: Option<PathBuf>,
    /// Run this checkpoint's pose network (`tcdepth train --out` folder or file) on the frames.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// Or external camera-to-world poses: KITTI (12 numbers) or TUM (t x y z qx qy qz qw) rows,
    /// line i = frame i.
    #[arg(long, value_name = "FILE")]
    pub poses: Option<PathBuf>,
    /// Frames per snippet (Monodepth2: 5).
    #[arg(long, default_value_t = MONODEPTH2_SNIPPET)]
    pub snippet_len: usize,
    /// How a snippet's frame-to-frame poses become positions.
    #[arg(long, value_enum, default_value_t = SnippetChain::Monodepth2)]
    pub chain: SnippetChain,
    /// Write the report (every snippet) as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Plot the trajectories from above (PNG).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
    /// With --checkpoint: write the predicted camera-to-world poses as KITTI rows (frame 0 =
    /// identity, network scale), readable back with --poses.
    #[arg(long, value_name = "FILE", requires = "checkpoint")]
    pub write_poses: Option<PathBuf>,
}

/// What `tcdepth eval-pose` measured.
#[derive(Clone, Debug, Serialize)]
pub struct PoseEvaluation {
    /// The ground truth evaluated against.
    pub sequence: String,
    /// Where the predictions came from.
    pub prediction: String,
    /// Frames in the sequence.
    pub frames: usize,
    /// The scale of the whole predicted trajectory in the plot.
    pub plot_scale: f64,
    /// The snippet ATE.
    pub report: AteReport,
}

/// A ground-truth trajectory and, for a checkpoint, its frames.
struct PoseSequence {
    name: String,
    cam_to_world: Vec<Matrix4<f64>>,
    images: Option<Vec<PathBuf>>,
}

fn open_odometry(root: &Path, name: &str, what: &str) -> Result<PoseSequence> {
    let seq = OdomSequence::open(root, name, Side::Left)?;
    Ok(PoseSequence {
        name: format!("{what} {name} ({})", root.display()),
        cam_to_world: odom_poses(&seq, root)?,
        images: Some(seq.images),
    })
}

impl EvalPoseArgs {
    fn open_sequence(&self) -> Result<PoseSequence> {
        if let Some(f) = &self.gt_poses {
            return Ok(PoseSequence {
                name: format!("poses {}", f.display()),
                cam_to_world: read_poses_auto(f)?.into_iter().map(|p| p.pose).collect(),
                images: None,
            });
        }
        let (Some(kind), Some(root)) = (self.dataset, &self.data_path) else {
            return Err(Error::Config(
                "give the ground truth with --dataset KIND --data-path DIR or --gt-poses FILE"
                    .into(),
            ));
        };
        if !root.is_dir() {
            return Err(Error::Data(format!(
                "--data-path {}: no such directory",
                root.display()
            )));
        }
        match kind {
            TcmDataset::Synth => {
                open_odometry(&root.join("odometry"), &self.sequence, "synth sequence")
            }
            TcmDataset::KittiOdom => {
                open_odometry(&odom_root(root)?, &self.sequence, "KITTI odometry")
            }
            TcmDataset::Folder => {
                let f = FolderDataset::open(root, true)?;
                let poses = f.poses.clone().ok_or_else(|| {
                    Error::Data(format!(
                        "{}: no poses.txt (eval-pose needs ground-truth camera poses)",
                        root.display()
                    ))
                })?;
                Ok(PoseSequence {
                    name: format!("folder {}", root.display()),
                    cam_to_world: poses,
                    images: Some(f.frames),
                })
            }
        }
    }

    /// Runs the evaluation, writes `--json`, `--plot` and `--write-poses`.
    ///
    /// # Errors
    /// Bad pose rows (file and line), a prediction whose frame count differs from the ground
    /// truth's, image and checkpoint errors, I/O errors naming the file.
    pub fn run(&self) -> Result<PoseEvaluation> {
        let seq = self.open_sequence()?;
        let n = seq.cam_to_world.len();
        let gt_local = local_poses(&seq.cam_to_world);
        let (pred_local, prediction) = match (&self.checkpoint, &self.poses) {
            (Some(ck), _) => {
                let images = seq.images.as_ref().ok_or_else(|| {
                    Error::Config(
                        "--checkpoint needs frames: give --dataset and --data-path".into(),
                    )
                })?;
                (
                    self.network_poses(ck, images)?,
                    format!("pose network of {}", ck.display()),
                )
            }
            (None, Some(f)) => {
                let p: Vec<Matrix4<f64>> =
                    read_poses_auto(f)?.into_iter().map(|p| p.pose).collect();
                if p.len() != n {
                    return Err(Error::Data(format!(
                        "--poses {}: {} poses but the ground truth ({}) has {n} frames (line i = \
                         frame i)",
                        f.display(),
                        p.len(),
                        seq.name
                    )));
                }
                (local_poses(&p), format!("poses {}", f.display()))
            }
            (None, None) => {
                return Err(Error::Config(
                    "give the predictions with --checkpoint DIR or --poses FILE".into(),
                ));
            }
        };
        let report = evaluate_ate(&gt_local, &pred_local, self.snippet_len, self.chain)
            .map_err(|e| Error::Data(format!("{}: {}", seq.name, super::plain_message(&e))))?;
        let pred_traj = chain_trajectory(&pred_local);
        if let Some(out) = &self.write_poses {
            write_kitti_poses(out, &pred_traj)?;
        }
        let p0inv = seq.cam_to_world[0]
            .try_inverse()
            .unwrap_or_else(|| crate::data::poses::rigid_inverse(&seq.cam_to_world[0]));
        let gt_xyz: Vec<Vector3<f64>> = seq
            .cam_to_world
            .iter()
            .map(|p| translation(&(p0inv * p)))
            .collect();
        let pred_xyz: Vec<Vector3<f64>> = pred_traj.iter().map(translation).collect();
        let plot_scale = trajectory_scale(&gt_xyz, &pred_xyz);
        let eval = PoseEvaluation {
            sequence: seq.name.clone(),
            prediction,
            frames: n,
            plot_scale,
            report,
        };
        if let Some(path) = &self.plot {
            let xs = |v: &[Vector3<f64>], s: f64| -> (Vec<f64>, Vec<f64>) {
                v.iter().map(|p| (s * p.x, s * p.z)).unzip()
            };
            let (gx, gz) = xs(&gt_xyz, 1.0);
            let (px, pz) = xs(&pred_xyz, plot_scale);
            LinePlot::new(&format!(
                "Trajectory from above: {} (ATE {:.4} ± {:.4})",
                seq.name, eval.report.ate_mean, eval.report.ate_std
            ))
            .x_label("x (first camera, right)")
            .y_label("z (first camera, forward)")
            .series("ground truth", &gx, &gz)
            .series(&format!("predicted × {plot_scale:.3}"), &px, &pz)
            .save(path)?;
        }
        if let Some(path) = &self.json {
            let text = serde_json::to_string_pretty(&eval)
                .map_err(|e| Error::Data(format!("JSON: {e}")))?;
            write_text(path, &text)?;
        }
        Ok(eval)
    }

    /// `T_{i→i+1}` from the pose network for every consecutive pair of `images`.
    fn network_poses(&self, ck: &Path, images: &[PathBuf]) -> Result<Vec<Matrix4<f64>>> {
        let p = open_predictor(ck)?;
        let pb = crate::progress::bar(
            "pose network",
            images.len().saturating_sub(1) as u64,
            0,
            true,
        );
        let mut prev = p.load_frame(&images[0])?;
        let mut out = Vec::with_capacity(images.len().saturating_sub(1));
        for f in &images[1..] {
            let next = p.load_frame(f)?;
            if next.native.shape() != prev.native.shape() {
                return Err(Error::Data(format!(
                    "{} has size {:?} but the frame before it {:?}: one camera per sequence",
                    f.display(),
                    &next.native.shape()[1..],
                    &prev.native.shape()[1..]
                )));
            }
            out.push(p.relative_pose(&prev.input, &next.input)?);
            prev = next;
            pb.inc(1);
        }
        pb.finish_and_clear();
        Ok(out)
    }
}

fn translation(m: &Matrix4<f64>) -> Vector3<f64> {
    Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])
}
