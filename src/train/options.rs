//! Training options: one struct, every field documented, reference defaults (spec §4.1), saved as
//! JSON next to every checkpoint.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::data::DatasetKind;
use crate::error::{Error, Result};
use crate::geometry::PoseRotation;
pub use crate::infer::ModelKind;
use crate::loss::{GeometricMask, LossOptions, Switch};
use crate::model::{Attention, DrnArch, TcDepthVariant};

/// Upper bound of `--epochs`: far beyond any real run, low enough that epochs × batches cannot
/// overflow a step counter.
pub const MAX_EPOCHS: usize = 1_000_000;

/// Upper bound of the input height and width: checked before networks are built, so that a
/// corrupt checkpoint claiming a 32768×32768 input fails at once instead of allocating tens of GB.
pub const MAX_INPUT_SIDE: usize = 2048;

/// Where the relative camera motion of the warps comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// The pose network (the reference), trained with the depth network.
    #[default]
    Network,
    /// The data set's camera poses: `T_{0→f} = P_f⁻¹·P_0` (mirrored for flipped samples) drive
    /// the photometric warps, the geometric loss and the cycle mask; the pose network is built
    /// (checkpoints keep their layout) but frozen and never run. Needs a data set with poses
    /// (`kitti-odom`, or a `folder` with `poses.txt`).
    GroundTruth,
}

impl PoseSource {
    /// The `--pose-source` name.
    pub fn name(self) -> &'static str {
        match self {
            PoseSource::Network => "network",
            PoseSource::GroundTruth => "ground-truth",
        }
    }
}

/// Every option of a training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Network to train.
    pub model: ModelKind,
    /// KITTI-raw root (the layout `tcdepth synth` writes).
    pub data: PathBuf,
    /// Folder with `train_files.txt` / `val_files.txt` (default `<data>/splits/synth`).
    pub split_dir: Option<PathBuf>,
    /// Output folder: checkpoints, per-epoch weights, `options.json`, `log.csv`, `loss.png`.
    pub out: PathBuf,
    /// Input height (multiple of 32; the reference uses 192).
    pub height: usize,
    /// Input width (multiple of 32; the reference uses 640).
    pub width: usize,
    /// Triplets per batch (reference 6).
    pub batch_size: usize,
    /// Epochs (reference 30).
    pub epochs: usize,
    /// Stop after this many optimiser steps in total (for quick runs); `None` = all epochs.
    pub max_steps: Option<u64>,
    /// Adam learning rate (reference 1e-4).
    pub learning_rate: f64,
    /// Epochs at which the learning rate is multiplied by `lr_gamma` (reference [15, 20]).
    pub lr_milestones: Vec<usize>,
    /// Learning-rate factor at each milestone (reference 0.25).
    pub lr_gamma: f64,
    /// Channel multiplier of every network (1.0 = the published configuration).
    pub width_multiplier: f64,
    /// Seed of initial weights, data order, augmentation and auto-mask noise.
    pub seed: u64,
    /// Minimum depth of `disp_to_depth` (0.1).
    pub min_depth: f64,
    /// Maximum depth of `disp_to_depth` (100).
    pub max_depth: f64,
    /// Smoothness weight (1e-3).
    pub disparity_smoothness: f32,
    /// λ_geo (0.1).
    pub geo_weight: f32,
    /// First epoch with motion masking (0).
    pub motion_masking_begin: usize,
    /// Last epoch with motion masking, inclusive (19).
    pub motion_masking_end: usize,
    /// Teacher weights for TC-Depth: the output folder of a Monodepth2 run. At epoch e the teacher
    /// is loaded from `<teacher>/weights_<min(e, last)>/model.safetensors` (the reference's
    /// per-epoch reload, without its cumulative-path bug). `None`: no motion masking.
    pub teacher: Option<PathBuf>,
    /// Start the pose network from `<dir>/pose_encoder.safetensors` and `<dir>/pose.safetensors`
    /// (e.g. a baseline run's `weights_<e>/`) instead of random weights: the stand-in for the
    /// reference's ImageNet-pretrained pose encoder when training briefly from scratch.
    #[serde(default)]
    pub init_pose: Option<PathBuf>,
    /// Factor on the pose decoder's randomly initialised output layer (`pose/net.3`; 1 = PyTorch's
    /// default initialisation, as the reference). 0 starts every motion at exactly the identity;
    /// the reference's axis-angle → rotation has a zero gradient at exactly zero rotation, so with
    /// [`PoseRotation::Reference`] the rotation then stays zero and the network predicts
    /// translation only; [`PoseRotation::Smooth`] (`pose_rotation`) learns to turn from there.
    #[serde(default = "one")]
    pub pose_init_scale: f64,
    /// Flip and colour-jitter augmentation (reference: on).
    pub augment: bool,
    /// Batches prepared ahead by the loader thread.
    pub prefetch: usize,
    /// Save the full checkpoint every this many steps (and at every epoch end).
    pub checkpoint_every: u64,
    /// Validate on `val_files.txt` (Eigen metrics when ground truth exists) at every epoch end.
    pub validate: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// How the pose decoder's axis-angle becomes a rotation. [`PoseRotation::Reference`] (the
    /// released code's) has no gradient at exactly zero rotation, so with `pose_init_scale = 0`
    /// the rotation stays exactly zero; [`PoseRotation::Smooth`] learns to turn from that start.
    #[serde(default)]
    pub pose_rotation: PoseRotation,
    /// TC-Depth's attention layers (spec §8.3 ablation; reference: spatial-temporal).
    #[serde(default)]
    pub attention: Attention,
    /// TC-Depth's DRN encoder (reference: DRN-C-26).
    #[serde(default)]
    pub encoder: DrnArch,
    /// TC-Depth's geometric consistency loss L_geo (§5.8; reference: on).
    #[serde(default)]
    pub geometric_loss: Switch,
    /// The mask of L_geo: the released code's cycle mask, or the paper text's M_min (§8.3).
    #[serde(default)]
    pub geometric_mask: GeometricMask,
    /// TC-Depth's motion mask and motion-consistency loss L_m (§5.6; reference: on). They need a
    /// teacher (`teacher`); off, the teacher is neither built nor loaded.
    #[serde(default)]
    pub motion_loss: Switch,
    /// Data set layout of `data`. `kitti-raw` reads `<split_dir>/{train,val}_files.txt`;
    /// `kitti-odom` (an odometry root: every sequence with a poses file) and `folder` have no
    /// split files: every 10th sample (the 10th, 20th, … in the data set's order) validates, the
    /// rest trains.
    #[serde(default)]
    pub dataset: DatasetKind,
    /// Where the poses of the warps come from.
    #[serde(default)]
    pub pose_source: PoseSource,
    /// Data-parallel processes (`mpirun -np N`, feature `mpi`; 1 otherwise). Every global batch
    /// holds `ranks · batch_size` samples, rank r taking the r-th run of `batch_size` of them;
    /// the gradients are averaged over the ranks before Adam. Set by the launcher, recorded so
    /// that a resumed run has the same global batch.
    #[serde(default = "one_rank")]
    pub ranks: usize,
    /// Batch statistics over the global batch instead of each rank's shard: BatchNorm's mean and
    /// variance (and its backward's sums, `SyncBatchNorm`) and the cycle mask's percentile. With
    /// it N ranks at batch b train as one process at batch N·b.
    #[serde(default)]
    pub sync_bn: bool,
    /// With several ranks, compare a hash of the parameters across them every this many steps
    /// (they must stay identical; a difference stops the run).
    #[serde(default = "param_check_default")]
    pub param_check_every: u64,
    /// The camera the loss saw: the normalised intrinsics (fx/W, fy/H, cx/W, cy/H) shared by every
    /// training sample (before flipping), which the loader scales to each pyramid level of the
    /// training size. Recorded by the trainer from the data set, never read from the command
    /// line; `predict` and `tcm` use it when the user gives no intrinsics. `None` in checkpoints
    /// written before it was recorded and when the training samples have different intrinsics.
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// Write the per-epoch weights `weights_<e>/` after every this many epochs (epochs
    /// `save_every − 1, 2·save_every − 1, …`); the run's last epoch is always written.
    #[serde(default = "one_usize")]
    pub save_every: usize,
    /// Keep only the newest this many `weights_<e>/` folders in `out` (0 = keep all). The full
    /// checkpoint is separate and always kept. A TC-Depth run whose teacher folder lacks an
    /// epoch takes the teacher's newest epoch below it, else its earliest.
    #[serde(default)]
    pub keep_epochs: usize,
}

impl Default for TrainOptions {
    fn default() -> Self {
        // The objective's reference weights and depth range are the loss floor's, which cannot
        // see these options: taken from there so that each value is written once.
        let loss = LossOptions::default();
        TrainOptions {
            model: ModelKind::TcDepth,
            data: PathBuf::from("data/synth"),
            split_dir: None,
            out: PathBuf::from("runs/tcdepth"),
            height: 192,
            width: 640,
            batch_size: 6,
            epochs: 30,
            max_steps: None,
            learning_rate: 1e-4,
            lr_milestones: vec![15, 20],
            lr_gamma: 0.25,
            width_multiplier: 1.0,
            seed: 0,
            min_depth: loss.min_depth,
            max_depth: loss.max_depth,
            disparity_smoothness: loss.smoothness_weight,
            geo_weight: loss.geo_weight,
            motion_masking_begin: 0,
            motion_masking_end: 19,
            teacher: None,
            init_pose: None,
            pose_init_scale: 1.0,
            augment: true,
            prefetch: 2,
            checkpoint_every: 500,
            validate: true,
            progress: true,
            pose_rotation: PoseRotation::Reference,
            attention: Attention::SpatialTemporal,
            encoder: DrnArch::C26,
            geometric_loss: loss.geometric_loss,
            geometric_mask: loss.geometric_mask,
            motion_loss: Switch::On,
            dataset: DatasetKind::KittiRaw,
            pose_source: PoseSource::Network,
            ranks: 1,
            sync_bn: false,
            param_check_every: param_check_default(),
            intrinsics: None,
            save_every: 1,
            keep_epochs: 3,
        }
    }
}

impl TrainOptions {
    /// The folder with the split files.
    pub fn split_dir(&self) -> PathBuf {
        self.split_dir
            .clone()
            .unwrap_or_else(|| self.data.join("splits").join("synth"))
    }

    /// Checks the options before any work is done (sizes bounded so that step counts cannot
    /// overflow).
    ///
    /// # Errors
    /// [`Error::Config`] naming the first bad value.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if !(self.pose_init_scale.is_finite() && self.pose_init_scale >= 0.0) {
            return bad(format!(
                "--pose-init-scale {}: must be a number ≥ 0 (1 = the reference's initialisation)",
                self.pose_init_scale
            ));
        }
        if !self.height.is_multiple_of(32)
            || !self.width.is_multiple_of(32)
            || self.height == 0
            || self.width == 0
        {
            return bad(format!(
                "--height {} / --width {}: both must be positive multiples of 32 (e.g. 192×640, 96×320)",
                self.height, self.width
            ));
        }
        if self.height > MAX_INPUT_SIDE || self.width > MAX_INPUT_SIDE {
            return bad(format!(
                "--height {} / --width {}: at most {MAX_INPUT_SIDE} each (the networks' \
                 activations at a larger input would need far more memory than a machine has; \
                 the reference trains at 192×640)",
                self.height, self.width
            ));
        }
        if self.model == ModelKind::Monodepth2 {
            let reference = TrainOptions::default();
            let tc_only = [
                (
                    "--attention",
                    self.attention != reference.attention,
                    cli_name(self.attention),
                ),
                (
                    "--encoder",
                    self.encoder != reference.encoder,
                    cli_name(self.encoder),
                ),
                (
                    "--geometric-loss",
                    self.geometric_loss != reference.geometric_loss,
                    cli_name(self.geometric_loss),
                ),
                (
                    "--geometric-mask",
                    self.geometric_mask != reference.geometric_mask,
                    cli_name(self.geometric_mask),
                ),
                (
                    "--motion-loss",
                    self.motion_loss != reference.motion_loss,
                    cli_name(self.motion_loss),
                ),
            ];
            if let Some((flag, _, v)) = tc_only.iter().find(|t| t.1) {
                return bad(format!(
                    "{flag} {v}: a TC-Depth ablation switch, but --model is monodepth2 \
                     (the baseline has no attention, DRN encoder, geometric or motion loss)"
                ));
            }
        }
        if self.model == ModelKind::Monodepth2 || self.uses_teacher() {
            crate::model::check_teacher_size(self.height, self.width).map_err(|e| {
                Error::Config(format!(
                    "--height {} / --width {}: {}",
                    self.height,
                    self.width,
                    e.to_string().trim_start_matches("config: ")
                ))
            })?;
        }
        if self.batch_size == 0 {
            return bad("--batch-size must be at least 1".into());
        }
        if self.epochs == 0 || self.epochs > MAX_EPOCHS {
            return bad(format!(
                "--epochs {}: must be in 1..={MAX_EPOCHS} (the reference trains 20 to 30)",
                self.epochs
            ));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(format!(
                "--learning-rate {} must be positive",
                self.learning_rate
            ));
        }
        if !(self.width_multiplier > 0.0 && self.width_multiplier <= 1.0) {
            return bad(format!(
                "--width-multiplier {} must be in (0, 1]",
                self.width_multiplier
            ));
        }
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth) {
            return bad(format!(
                "depth range {}..{} is empty",
                self.min_depth, self.max_depth
            ));
        }
        if self.save_every == 0 {
            return bad(
                "--save-every must be at least 1 (epochs between weights_<e>/ folders)".into(),
            );
        }
        if self.checkpoint_every == 0 {
            return bad("--checkpoint-every must be at least 1".into());
        }
        if self.param_check_every == 0 {
            return bad("--param-check-every must be at least 1".into());
        }
        if self.ranks == 0 || self.batch_size.checked_mul(self.ranks).is_none() {
            return bad(format!(
                "{} ranks × --batch-size {}: the global batch must be a positive size",
                self.ranks, self.batch_size
            ));
        }
        if let (Some(dir), false) = (&self.split_dir, self.dataset == DatasetKind::KittiRaw) {
            return bad(format!(
                "--split-dir {}: split files apply to --dataset kitti-raw only (--dataset {} \
                 sends every {}th sample to validation)",
                dir.display(),
                self.dataset.name(),
                Self::VAL_EVERY
            ));
        }
        Ok(())
    }

    /// The learning rate of `epoch` (MultiStepLR).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let k = self.lr_milestones.iter().filter(|&&m| epoch >= m).count();
        self.learning_rate * self.lr_gamma.powi(k as i32)
    }

    /// Number of samples per validation sample of the split of a data set without split files.
    pub const VAL_EVERY: usize = 10;

    /// Whether epoch `e` uses the motion mask (needs a teacher and the motion loss on).
    pub fn motion_masking(&self, epoch: usize) -> bool {
        self.uses_teacher()
            && (self.motion_masking_begin..=self.motion_masking_end).contains(&epoch)
    }

    /// Whether a TC-Depth run builds and loads the Monodepth2 teacher: a teacher folder is given
    /// and the motion loss, the only term that reads it, is on.
    pub fn uses_teacher(&self) -> bool {
        self.model == ModelKind::TcDepth && self.teacher.is_some() && self.motion_loss == Switch::On
    }

    /// The TC-Depth network these options describe.
    pub fn tcdepth_variant(&self) -> TcDepthVariant {
        TcDepthVariant {
            encoder: self.encoder,
            attention: self.attention,
        }
    }
}

/// The spelling of `v` on the command line.
fn cli_name<T: clap::ValueEnum>(v: T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

fn one() -> f64 {
    1.0
}

fn one_rank() -> usize {
    1
}

fn param_check_default() -> u64 {
    100
}

fn one_usize() -> usize {
    1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_and_validation() {
        let o = TrainOptions::default();
        assert_eq!(o.lr_at(0), 1e-4);
        assert!((o.lr_at(15) - 2.5e-5).abs() < 1e-18);
        assert!((o.lr_at(29) - 6.25e-6).abs() < 1e-18);
        assert!(o.validate().is_ok());
        let e = TrainOptions {
            height: 100,
            ..o.clone()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("100"), "{e}");
        let e = TrainOptions {
            pose_init_scale: -0.5,
            ..o.clone()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("--pose-init-scale -0.5"), "{e}");
        // Options files written before the field existed still load, with the reference's value.
        let mut v = serde_json::to_value(&o).unwrap();
        v.as_object_mut().unwrap().remove("pose_init_scale");
        v.as_object_mut().unwrap().remove("init_pose");
        v.as_object_mut().unwrap().remove("dataset");
        v.as_object_mut().unwrap().remove("pose_source");
        v.as_object_mut().unwrap().remove("intrinsics");
        let back: TrainOptions = serde_json::from_value(v).unwrap();
        assert_eq!(back.intrinsics, None);
        assert_eq!(back.pose_init_scale, 1.0);
        assert_eq!(back.init_pose, None);
        assert_eq!(back.dataset, DatasetKind::KittiRaw);
        assert_eq!(back.pose_source, PoseSource::Network);
        let v = serde_json::to_value(TrainOptions {
            dataset: DatasetKind::KittiOdom,
            pose_source: PoseSource::GroundTruth,
            ..o.clone()
        })
        .unwrap();
        assert_eq!(
            (&v["dataset"], &v["pose_source"]),
            (&"kitti-odom".into(), &"ground-truth".into())
        );
        let e = TrainOptions {
            model: ModelKind::Monodepth2,
            height: 32,
            width: 160,
            ..o.clone()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("--height 32") && e.contains("at least 64"),
            "{e}"
        );
        let json = serde_json::to_string(&o).unwrap();
        assert_eq!(serde_json::from_str::<TrainOptions>(&json).unwrap(), o);
        // Options files without the ablation fields load with the reference's choices.
        let mut v = serde_json::to_value(&o).unwrap();
        for k in [
            "pose_rotation",
            "attention",
            "encoder",
            "geometric_loss",
            "geometric_mask",
            "motion_loss",
        ] {
            assert!(v.as_object_mut().unwrap().remove(k).is_some(), "{k}");
        }
        let back: TrainOptions = serde_json::from_value(v).unwrap();
        assert_eq!(back, o);
        let switched = TrainOptions {
            pose_rotation: PoseRotation::Smooth,
            attention: Attention::Temporal,
            encoder: DrnArch::D54,
            geometric_loss: Switch::Off,
            geometric_mask: GeometricMask::Min,
            motion_loss: Switch::Off,
            ..o.clone()
        };
        let v = serde_json::to_value(&switched).unwrap();
        assert_eq!(v["attention"], "temporal");
        assert_eq!(v["encoder"], "drn-d-54");
        assert_eq!(v["pose_rotation"], "smooth");
        assert_eq!(v["geometric_mask"], "min");
        assert_eq!(v["motion_loss"], "off");
        assert_eq!(serde_json::from_value::<TrainOptions>(v).unwrap(), switched);
        let e = TrainOptions {
            model: ModelKind::Monodepth2,
            attention: Attention::None,
            ..o.clone()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("--attention none"), "{e}");
    }
}
