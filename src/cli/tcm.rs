//! `tcdepth tcm`: the Temporal Consistency Metric (spec §7.2) of per-frame predictions, with
//! ground truth made by our documented generator ([`crate::metrics::generate_tcm_gt`], §7.2.1).
//!
//! # Ground truth, per data set
//!
//! For a target frame t and its sources f ∈ {±1, …, ±(k−1)/2}:
//!
//! | `--dataset` | target depth `depth[0]` | source depth `depth[f]` | poses | K (pixels) |
//! |---|---|---|---|---|
//! | `synth` (a `tcdepth synth` root, drive = sequence + 1) | LiDAR scan of frame t projected with `generate_depth_map` (camera 2, camera z, Monodepth2 duplicate rule); `--target-depth dense`: the rendered depth PNG | the rendered dense depth PNG (`proj_depth/groundtruth/image_02`) | `odometry/poses/XX.txt` moved to camera 2 | `P2[:, :3]` of `odometry/sequences/XX/calib.txt`, its 1-based principal point made 0-based ([`crate::data::calib::intrinsics_from_projection`]) |
//! | `kitti-odom` | LiDAR of `sequences/XX/velodyne/%06d.bin` projected with `P2 · Tr` (camera z) | the same projection of frame f, hole-filled by inverse-distance weighting (`--densify-radius`, default 8 px; [`crate::metrics::densify_depth`]) | `poses/XX.txt` (camera 0) moved to camera 2 by `P2[0,3]/fx` | `P2[:, :3]`, principal point made 0-based as for synth (the LiDAR projection's −1 is the same convention) |
//! | `folder` | `depth/<stem>.png` as given | the same file of frame f (optionally hole-filled) | `poses.txt` (camera → world) | `intrinsics.txt` |
//!
//! Flow `flow[f]` is the rigid flow induced by the target's GT depth and `T_{0→f} = P_f⁻¹·P_0`.
//!
//! # Predictions
//!
//! Per-frame maps of the whole sequence: a directory of `.npy` files named by frame number
//! (`000042.npy`, `Image_0042_depth.npy`, …: frame i's file ends in the number of frame i's image,
//! [`crate::data::folder::frame_numbers`], the rule `tcdepth predict` names its outputs by) or one
//! `.npy`/`.npz` stack whose map i is frame i (see [`crate::data::maps`]).
//! `--pred-kind` says whether they are depth (default) or disparity. Files hold one map per frame,
//! so they are evaluated under the **per-frame** protocol.
//!
//! Or `--checkpoint DIR`: a trained model is run on the sequence's own frames (resized to the
//! checkpoint's training size; depth = `1 / disp_to_depth(σ)` with its depth range), under
//! `--protocol` ([`TcmProtocol`]):
//!
//! * `joint` (default) — the paper's k = 3 protocol (spec §7.2, the reference's
//!   `export_snippet_pred`): the depths of frames t, t−1, t+1 are the three views of **one**
//!   forward pass on `[t, t−1, t+1]`, which is where the spatial-temporal attention makes the views
//!   agree. For k = 5, 7 the reference has no protocol; ours keeps target and source in one pass:
//!   the target is view 0 of the pass on `[t, t−1, t+1]`, and sources t ∓ d are views 1 and 2 of the
//!   dilated pass on `[t, t−d, t+d]` (so k = 7 costs three passes per snippet).
//! * `per-frame` — frame j from view 0 of its own triplet `[j, j−1, j+1]` (a missing neighbour
//!   replaced by frame j), what per-frame files hold; the spec's recommendation for k = 5, 7.
//!
//! The single-image Monodepth2 baseline predicts every view on its own, so both protocols give it
//! the same numbers. Every output (terminal, JSON `protocol`, reports) names the protocol.
//!
//! Snippets: every frame with (k_max−1)/2 neighbours on both sides (k_max = the largest requested
//! k), every `--stride`-th, or the `--frames` list; all k are evaluated on the same targets.
//! Evaluation streams snippet by snippet, so memory does not grow with the sequence length.

use std::collections::BTreeMap;
use std::collections::btree_map::Entry;
use std::path::PathBuf;

use clap::{Args, ValueEnum};

use crate::cli::{PredKind, write_text};
use crate::data::maps::{list_frame_files, read_maps, read_single_map};
pub use crate::data::tcm_sequence::{TargetDepth, TcmDataset, TcmSequence};
use crate::error::{Error, Result};
use crate::infer::{FrameWindow, Predictor, joint_snippet};
use crate::metrics::{
    Densify, SnippetDepths, TcmFrame, TcmOptions, TcmPairError, TcmReport, generate_tcm_gt,
    tcm_frame_ids, tcm_snippet,
};
use crate::tensor::Tensor;

const EXAMPLES: &str = "\
Examples:
  # a synthetic drive; predictions = one depth .npy per frame (000000.npy, 000001.npy, ...)
  tcdepth synth --out synth --width 320 --height 96 --frames 40
  tcdepth tcm --dataset synth --data-path synth --pred preds/ --json tcm.json

  # KITTI odometry sequence 00 (images, velodyne, poses), predictions stacked [N,H,W] disparities
  tcdepth tcm --dataset kitti-odom --data-path /data/kitti_odometry --sequence 00 \\
      --pred seq00_disp.npy --pred-kind scaled-disp --stride 20 --k 3,5,7

  # own video folder with depth/ and poses.txt, no KITTI crop (auto for folders)
  tcdepth tcm --dataset folder --data-path my_video --pred my_video_pred/ --k 3

  # a tcdepth checkpoint run on the sequence's frames instead of prediction files
  tcdepth tcm --dataset synth --data-path synth --checkpoint runs/tc --k 3

Ground truth: the target's sparse LiDAR (or given) depth, dense source depths, poses, and the
rigid flow of the target's GT depth (see the tcdepth::cli::tcm docs for every data set).";

/// Garg/Eigen crop of the observation mask.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum CropMode {
    /// On for synth and kitti-odom (KITTI-shaped), off for folder.
    Auto,
    On,
    Off,
}

/// `tcdepth tcm`: the Temporal Consistency Metric of per-frame predictions.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
#[command(group(clap::ArgGroup::new("predictions").required(true).args(["pred", "checkpoint"])))]
pub struct TcmArgs {
    /// Kind of sequence.
    #[arg(long, value_enum)]
    pub dataset: TcmDataset,
    /// Root of the data set (synth root, odometry root, or the folder).
    #[arg(long, value_name = "DIR")]
    pub data_path: PathBuf,
    /// Sequence (synth / kitti-odom), e.g. 00.
    #[arg(long, default_value = "00")]
    pub sequence: String,
    /// Predictions: a directory of per-frame .npy files (named by frame index) or one .npy/.npz stack (map i = frame i).
    #[arg(long, value_name = "PATH")]
    pub pred: Option<PathBuf>,
    /// Or run a tcdepth checkpoint (`tcdepth train --out` folder or file) on the sequence's frames.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// What the prediction values are.
    #[arg(long, value_enum, default_value_t = PredKind::Depth)]
    pub pred_kind: PredKind,
    /// Snippet lengths to evaluate (3, 5, 7).
    #[arg(long, value_delimiter = ',', default_values_t = vec![3usize, 5, 7])]
    pub k: Vec<usize>,
    /// Target frames (comma-separated); default: every --stride-th frame with enough neighbours.
    #[arg(long, value_delimiter = ',')]
    pub frames: Option<Vec<usize>>,
    /// Step between default target frames.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Target GT depth (synth only; kitti-odom is LiDAR, folder uses its depth maps).
    #[arg(long, value_enum, default_value_t = TargetDepth::Lidar)]
    pub target_depth: TargetDepth,
    /// Hole-filling radius in pixels for source depths (0 = none); default 8 for kitti-odom, 0 otherwise.
    #[arg(long)]
    pub densify_radius: Option<usize>,
    /// Garg/Eigen crop of the observation mask.
    #[arg(long, value_enum, default_value_t = CropMode::Auto)]
    pub garg_crop: CropMode,
    /// Upper depth cap in metres (the reference uses 50).
    #[arg(long, default_value_t = 50.0, allow_negative_numbers = true)]
    pub max_depth: f64,
    /// How a checkpoint's depths of a snippet are made: `joint` (default with --checkpoint; the
    /// paper's: the depths of one pass on [t, t−d, t+d]) or `per-frame` (frame j from the triplet
    /// centred at j). Prediction files (--pred) are per-frame.
    #[arg(long, value_enum)]
    pub protocol: Option<TcmProtocol>,
    /// GT track threshold in metres: pixels whose ground-truth track is not below it leave the
    /// observation mask (the paper's 0.3 m; smaller for indoor scenes).
    #[arg(long, default_value_t = 0.3, allow_negative_numbers = true)]
    pub track_threshold: f64,
    /// Write the reports (every pair) as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// How the predicted depths of one snippet (target t, sources t ± d) are obtained from a model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, serde::Serialize)]
pub enum TcmProtocol {
    /// The paper's k = 3 protocol (spec §7.2): the depths of frames t, t−1, t+1 are the three views
    /// of one forward pass on the triplet [t, t−1, t+1]. For k = 5, 7 (no protocol in the
    /// reference) our extension keeps "target and source in one pass": the target's depth is
    /// view 0 of the pass on [t, t−1, t+1]; the sources t ∓ d are views 1 and 2 of the dilated
    /// pass on [t, t−d, t+d].
    Joint,
    /// Frame j's depth is view 0 of the pass on its own triplet [j, j−1, j+1] (a missing neighbour
    /// replaced by frame j) — what per-frame prediction files hold.
    PerFrame,
}

impl TcmProtocol {
    /// One line for reports.
    pub fn describe(self) -> &'static str {
        match self {
            TcmProtocol::Joint => {
                "joint (paper): one pass on [t, t−1, t+1] gives frames t, t±1; sources t±d (d > 1) from the pass on [t, t−d, t+d]"
            }
            TcmProtocol::PerFrame => {
                "per-frame: frame j from view 0 of its own triplet [j, j−1, j+1]"
            }
        }
    }
}

/// What [`TcmArgs::run_with`] evaluates.
pub enum TcmModel<'a> {
    /// `--pred` files or `--checkpoint`, as the arguments say.
    FromArgs,
    /// A model already in memory (e.g. an untrained network), with the arguments' protocol.
    Predictor(&'a Predictor),
    /// The constant-depth reference: every frame predicts the same depth everywhere (after the
    /// per-snippet median scaling, the target's median GT depth).
    ConstantDepth,
}

/// Where the predicted depths come from.
enum Predictions<'a> {
    /// Per-frame files by number, their folder, each frame's number and image
    /// ([`crate::data::folder::frame_numbers`]).
    Files(BTreeMap<usize, PathBuf>, PathBuf, Vec<usize>, Vec<PathBuf>),
    Stack(Vec<Tensor>),
    /// A checkpoint run on the sequence's frames; yields depth.
    Model(&'a Predictor, FrameWindow),
    Constant,
}

impl<'a> Predictions<'a> {
    fn open(
        args: &TcmArgs,
        seq: &TcmSequence,
        model: Option<&'a Predictor>,
    ) -> Result<Predictions<'a>> {
        let n_frames = seq.n_frames;
        if let Some(p) = model {
            return Ok(Predictions::Model(p, FrameWindow::new(seq.images.clone())));
        }
        let Some(path) = &args.pred else {
            return Err(Error::Config(
                "give the predictions with --pred PATH or a model with --checkpoint DIR".into(),
            ));
        };
        if path.is_dir() {
            return Ok(Predictions::Files(
                list_frame_files(path)?,
                path.clone(),
                crate::data::folder::frame_numbers(&seq.images),
                seq.images.clone(),
            ));
        }
        let maps = read_maps(path, None)?;
        if maps.len() != n_frames {
            return Err(Error::Data(format!(
                "{}: {} maps but the sequence has {n_frames} frames (map i must be frame i)",
                path.display(),
                maps.len()
            )));
        }
        Ok(Predictions::Stack(maps))
    }

    /// The per-frame depth of frame `i`.
    fn depth(&mut self, i: usize, kind: PredKind) -> Result<Tensor> {
        match self {
            Predictions::Stack(m) => Ok(kind.to_depth(&m[i])),
            Predictions::Files(f, dir, numbers, images) => match f.get(&numbers[i]) {
                Some(p) => Ok(kind.to_depth(&read_single_map(p)?)),
                None => Err(Error::Data(format!(
                    "{}: no prediction for frame {i} ({}, frame number {}; expected a .npy \
                     whose name ends in that number, e.g. {}, as `tcdepth predict` writes)",
                    dir.display(),
                    images[i].display(),
                    numbers[i],
                    dir.join(format!(
                        "{}_depth.npy",
                        crate::data::folder::output_stem(&images[i], numbers[i])
                    ))
                    .display()
                ))),
            },
            Predictions::Model(p, window) => {
                let sigmoid = window.predict(p, i)?;
                Ok(p.to_depth(&sigmoid).1)
            }
            Predictions::Constant => Ok(Tensor::full(&[8, 8], 1.0)),
        }
    }

    /// The depths of the snippet around `t` (offsets −half..=half) under `protocol`; per-frame
    /// maps are shared between neighbouring snippets through `cache`.
    fn snippet(
        &mut self,
        t: usize,
        half: usize,
        protocol: TcmProtocol,
        kind: PredKind,
        cache: &mut BTreeMap<usize, Tensor>,
    ) -> Result<SnippetDepths> {
        let lo = t - half;
        if let (TcmProtocol::Joint, Predictions::Model(p, window)) = (protocol, &mut *self) {
            return joint_snippet(t, half, |idx| {
                let v = window.predict_views(p, idx, lo)?;
                Ok(v.map(|s| p.to_depth(&s).1))
            });
        }
        cache.retain(|&f, _| f >= lo);
        let mut snippet = SnippetDepths::new();
        for f in lo..=t + half {
            let pred = match cache.entry(f) {
                Entry::Occupied(o) => o.into_mut(),
                Entry::Vacant(v) => v.insert(self.depth(f, kind)?),
            };
            snippet.insert(f as i32 - t as i32, pred.clone());
        }
        Ok(snippet)
    }
}

/// Reports (on stderr) when the camera a checkpoint was trained with differs from the
/// sequence's ([`crate::infer::sequence_camera_note`]).
fn report_camera(p: &Predictor, seq: &TcmSequence) {
    let (Some(_), Some(first)) = (p.options.intrinsics, seq.images.first()) else {
        return;
    };
    let Ok((w, h)) = image::image_dimensions(first) else {
        return;
    };
    if let Some(note) = crate::infer::sequence_camera_note(
        &seq.name,
        &seq.intrinsics,
        p.options.intrinsics,
        (w as usize, h as usize),
    ) {
        eprintln!("note: {note}");
    }
}

/// What `tcdepth tcm` computed.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TcmRun {
    /// The sequence evaluated.
    pub sequence: String,
    /// Target frames of the snippets.
    pub targets: Vec<usize>,
    /// Hole-filling radius used for the sources.
    pub densify_radius: usize,
    /// How the predicted depths were made ([`TcmProtocol::describe`]).
    pub protocol: String,
    /// One report per requested k.
    pub reports: Vec<TcmReport>,
}

impl TcmArgs {
    /// Target frames for half-width `half` on `n` frames.
    fn targets(&self, n: usize, half: usize) -> Result<Vec<usize>> {
        if let Some(f) = &self.frames {
            for &t in f {
                if t < half || t.checked_add(half).is_none_or(|end| end >= n) {
                    return Err(Error::Config(format!(
                        "--frames: frame {t} needs {half} neighbours on each side; the sequence has frames 0..{}",
                        n.saturating_sub(1)
                    )));
                }
            }
            return Ok(f.clone());
        }
        if self.stride == 0 {
            return Err(Error::Config("--stride must be at least 1".into()));
        }
        let t: Vec<usize> = (half..n.saturating_sub(half))
            .step_by(self.stride)
            .collect();
        if t.is_empty() {
            return Err(Error::Data(format!(
                "{}: {n} frames; {}-frame snippets need at least {}",
                self.data_path.display(),
                2 * half + 1,
                2 * half + 1
            )));
        }
        Ok(t)
    }

    /// Runs the metric on what the arguments name; writes the JSON if asked.
    ///
    /// # Errors
    /// Bad options, data and prediction errors naming the file, frame or value.
    pub fn run(&self) -> Result<TcmRun> {
        self.run_with(TcmModel::FromArgs)
    }

    /// The protocol used for `model`: `--protocol`, else joint for a model and per-frame for
    /// prediction files.
    ///
    /// # Errors
    /// [`Error::Config`] for `--protocol joint` with prediction files.
    pub fn protocol_for(&self, model: &TcmModel<'_>) -> Result<TcmProtocol> {
        let has_model = match model {
            TcmModel::FromArgs => self.checkpoint.is_some(),
            TcmModel::Predictor(_) => true,
            TcmModel::ConstantDepth => false,
        };
        match (self.protocol, has_model) {
            (Some(TcmProtocol::Joint), false) if matches!(model, TcmModel::FromArgs) => {
                Err(Error::Config(
                    "--protocol joint needs a model (--checkpoint DIR): prediction files hold one map per frame, i.e. the per-frame protocol".into(),
                ))
            }
            (Some(p), _) => Ok(p),
            (None, true) => Ok(TcmProtocol::Joint),
            (None, false) => Ok(TcmProtocol::PerFrame),
        }
    }

    /// As [`TcmArgs::run`] on `model` (see [`TcmModel`]).
    ///
    /// # Errors
    /// As [`TcmArgs::run`].
    pub fn run_with(&self, model: TcmModel<'_>) -> Result<TcmRun> {
        let protocol = self.protocol_for(&model)?;
        let mut ks = self.k.clone();
        ks.sort_unstable();
        ks.dedup();
        if ks.is_empty() {
            return Err(Error::Config("--k: give at least one of 3, 5, 7".into()));
        }
        let ids: Vec<Vec<i32>> = ks
            .iter()
            .map(|&k| tcm_frame_ids(k))
            .collect::<Result<_>>()?;
        if !(self.max_depth > 1e-3 && self.max_depth.is_finite()) {
            return Err(Error::Config(format!(
                "--max-depth {} must exceed 0.001",
                self.max_depth
            )));
        }
        if !(self.track_threshold > 0.0 && self.track_threshold.is_finite()) {
            return Err(Error::Config(format!(
                "--track-threshold {} must be a positive number of metres",
                self.track_threshold
            )));
        }
        let seq = TcmSequence::open(
            self.dataset,
            &self.data_path,
            &self.sequence,
            self.target_depth,
        )?;
        let opts = TcmOptions {
            max_depth: self.max_depth,
            track_threshold: self.track_threshold,
            garg_crop: match self.garg_crop {
                CropMode::Auto => seq.default_crop,
                CropMode::On => true,
                CropMode::Off => false,
            },
            ..TcmOptions::default()
        };
        let radius = self.densify_radius.unwrap_or(seq.default_densify);
        let densify = if radius > 0 {
            Densify::Idw { max_radius: radius }
        } else {
            Densify::None
        };
        let half = (*ks.last().expect("non-empty") - 1) / 2;
        let targets = self.targets(seq.n_frames, half)?;
        let owned;
        let predictor = match model {
            TcmModel::FromArgs => match &self.checkpoint {
                Some(c) => {
                    owned = crate::train::open_predictor(c)?;
                    Some(&owned)
                }
                None => None,
            },
            TcmModel::Predictor(p) => Some(p),
            TcmModel::ConstantDepth => None,
        };
        if let Some(p) = predictor {
            report_camera(p, &seq);
        }
        let mut preds = match model {
            TcmModel::ConstantDepth => Predictions::Constant,
            _ => Predictions::open(self, &seq, predictor)?,
        };
        let mut pairs: Vec<Vec<TcmPairError>> = vec![Vec::new(); ks.len()];
        // Source depths (densified) are shared by neighbouring snippets: keep a window of them.
        let mut src_cache: BTreeMap<usize, Tensor> = BTreeMap::new();
        let mut pred_cache: BTreeMap<usize, Tensor> = BTreeMap::new();
        let pb = crate::progress::bar("TCM snippets", targets.len() as u64, 0, true);
        for (si, &t) in targets.iter().enumerate() {
            let lo = t - half;
            src_cache.retain(|&f, _| f >= lo);
            let frame_err = |f: usize, e: Error| {
                Error::Data(format!(
                    "{}: frame {f}: {}",
                    seq.name,
                    crate::cli::plain_message(&e)
                ))
            };
            let target = TcmFrame {
                depth: seq.target_depth(t).map_err(|e| frame_err(t, e))?,
                cam_to_world: seq.cam_to_world[t],
            };
            let mut sources = Vec::new();
            let snippet = preds.snippet(t, half, protocol, self.pred_kind, &mut pred_cache)?;
            for f in lo..=t + half {
                if f == t {
                    continue;
                }
                let depth = match src_cache.entry(f) {
                    Entry::Occupied(o) => o.into_mut(),
                    Entry::Vacant(v) => {
                        let d = seq.source_depth(f).map_err(|e| frame_err(f, e))?;
                        v.insert(match densify {
                            Densify::Idw { max_radius } => {
                                crate::metrics::densify_depth(&d, max_radius)?
                            }
                            Densify::None => d,
                        })
                    }
                };
                sources.push((
                    f as i32 - t as i32,
                    TcmFrame {
                        depth: depth.clone(),
                        cam_to_world: seq.cam_to_world[f],
                    },
                ));
            }
            let refs: Vec<(i32, &TcmFrame)> = sources.iter().map(|(o, fr)| (*o, fr)).collect();
            // sources are already densified above
            let gt = generate_tcm_gt(&target, &refs, &seq.intrinsics, Densify::None)
                .map_err(|e| frame_err(t, e))?;
            for (j, fid) in ids.iter().enumerate() {
                let mut p = tcm_snippet(si, &gt, &snippet, fid, &opts).map_err(|e| {
                    Error::Data(format!(
                        "{}: target frame {t}: {}",
                        seq.name,
                        crate::cli::plain_message(&e)
                    ))
                })?;
                pairs[j].append(&mut p);
            }
            pb.inc(1);
        }
        pb.finish_and_clear();
        let reports: Vec<TcmReport> = ks
            .iter()
            .zip(ids)
            .zip(pairs)
            .map(|((&k, frame_ids), pairs)| {
                let n = pairs.len() as f64;
                let mean = |f: fn(&TcmPairError) -> f64| pairs.iter().map(f).sum::<f64>() / n;
                TcmReport {
                    k,
                    frame_ids,
                    options: opts.clone(),
                    n_snippets: targets.len(),
                    abs: mean(|p| p.abs),
                    sq: mean(|p| p.sq),
                    rmse: mean(|p| p.rmse),
                    rel_abs: mean(|p| p.rel_abs),
                    pairs,
                }
            })
            .collect();
        let run = TcmRun {
            sequence: seq.name.clone(),
            targets,
            densify_radius: radius,
            protocol: protocol.describe().to_string(),
            reports,
        };
        if let Some(j) = &self.json {
            let text = serde_json::to_string_pretty(&run)
                .map_err(|e| Error::Data(format!("cannot serialise the TCM report: {e}")))?;
            write_text(j, &text)?;
        }
        Ok(run)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn protocol_defaults_and_refusal() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            tcm: TcmArgs,
        }
        let parse = |extra: &[&str]| {
            let mut a = vec!["tcm", "--dataset", "synth", "--data-path", "x"];
            a.extend_from_slice(extra);
            Cli::try_parse_from(a).unwrap().tcm
        };
        let files = parse(&["--pred", "p"]);
        assert_eq!(
            files.protocol_for(&TcmModel::FromArgs).unwrap(),
            TcmProtocol::PerFrame
        );
        let ckpt = parse(&["--checkpoint", "c"]);
        assert_eq!(
            ckpt.protocol_for(&TcmModel::FromArgs).unwrap(),
            TcmProtocol::Joint
        );
        let forced = parse(&["--checkpoint", "c", "--protocol", "per-frame"]);
        assert_eq!(
            forced.protocol_for(&TcmModel::FromArgs).unwrap(),
            TcmProtocol::PerFrame
        );
        let bad = parse(&["--pred", "p", "--protocol", "joint"]);
        let e = bad
            .protocol_for(&TcmModel::FromArgs)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--protocol joint"), "{e}");
        assert_eq!(files.track_threshold, 0.3);
    }
}
