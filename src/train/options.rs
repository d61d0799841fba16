//! The training options: one struct, every field documented, defaults = the reference code's
//! (`options.py` of TC-Depth, spec §4.1). Saved as JSON next to every checkpoint.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::loss::LossOptions;
use crate::nn::optim::{AdamConfig, MultiStepLr};

/// Which model is trained.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// TC-Depth (DRN-C-26 encoder, spatial-temporal attention, reference decoder) with the
    /// Monodepth2 teacher.
    TcDepth,
    /// The Monodepth2 baseline (ResNet18 depth net), which is also the teacher.
    Monodepth2,
}

/// Every option of a training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainOptions {
    /// Model to train.
    pub model: ModelKind,
    /// Root of the KITTI raw data (Monodepth2's `--data_path`).
    pub data_path: PathBuf,
    /// Split name (`splits/<split>/{train,val}_files.txt`); reference `eigen_zhou`.
    pub split: String,
    /// Directory for logs and checkpoints (`<log_dir>/<model_name>/`).
    pub log_dir: PathBuf,
    /// Run name.
    pub model_name: String,
    /// Input height (multiple of 32; reference 192).
    pub height: usize,
    /// Input width (multiple of 32; reference 640).
    pub width: usize,
    /// Triplets per batch (reference 6; the last incomplete batch is dropped).
    pub batch_size: usize,
    /// Adam learning rate of epoch 0 (reference 1e-4).
    pub learning_rate: f64,
    /// Number of epochs (reference 30).
    pub num_epochs: usize,
    /// Epochs at which the learning rate is multiplied by `scheduler_gamma` (reference [15, 20]).
    pub scheduler_milestones: Vec<usize>,
    /// Learning-rate factor at each milestone (reference 0.25).
    pub scheduler_gamma: f64,
    /// Minimum depth (reference 0.1).
    pub min_depth: f64,
    /// Maximum depth (reference 100).
    pub max_depth: f64,
    /// Smoothness weight before its 1/2^s (reference 1e-3).
    pub disparity_smoothness: f32,
    /// Weight of the geometric consistency loss λ_geo (reference 0.1).
    pub geo_consistency: f32,
    /// First epoch with the teacher's motion mask and motion-consistency loss (reference 0).
    pub motion_masking_begin: usize,
    /// Last epoch (inclusive) with the motion mask and consistency loss (reference 19).
    pub motion_masking_end: usize,
    /// Folder with the teacher's per-epoch checkpoints `weights_<e>` (TC-Depth only); epoch e
    /// loads `weights_{min(e, 19)}` directly under this folder (the reference's cumulative path
    /// join is not reproduced, spec §4.4).
    pub reference_weights_folder: Option<PathBuf>,
    /// Fix the half-pixel mismatch of the depth interpolation (spec §9.7): `false` reproduces the
    /// reference (align_corners = False on a grid normalised for True).
    pub fix_depth_interp_half_pixel: bool,
    /// Add the reference's 1e-5·N(0,1) tie-breaking noise to the identity reprojection (on in the
    /// reference; off makes exact ties select the reprojection).
    pub identity_noise: bool,
    /// Seed of every random draw (shuffling, augmentation, tie noise, initialisation).
    pub seed: u64,
    /// Worker threads for computation (0 = all cores).
    pub num_threads: usize,
    /// Save a checkpoint every this many epochs (reference 1).
    pub save_frequency: usize,
    /// Log every this many steps (reference 250).
    pub log_frequency: usize,
    /// Initial weights (a checkpoint folder) to start from instead of the initialisation.
    pub load_weights_folder: Option<PathBuf>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            model: ModelKind::TcDepth,
            data_path: PathBuf::from("kitti_data"),
            split: "eigen_zhou".into(),
            log_dir: PathBuf::from("logs"),
            model_name: "tcdepth".into(),
            height: 192,
            width: 640,
            batch_size: 6,
            learning_rate: 1e-4,
            num_epochs: 30,
            scheduler_milestones: vec![15, 20],
            scheduler_gamma: 0.25,
            min_depth: 0.1,
            max_depth: 100.0,
            disparity_smoothness: 1e-3,
            geo_consistency: 0.1,
            motion_masking_begin: 0,
            motion_masking_end: 19,
            reference_weights_folder: None,
            fix_depth_interp_half_pixel: false,
            identity_noise: true,
            seed: 0,
            num_threads: 0,
            save_frequency: 1,
            log_frequency: 250,
            load_weights_folder: None,
        }
    }
}

impl TrainOptions {
    /// Checks the values a run cannot start with.
    ///
    /// # Errors
    /// [`Error::Config`] naming the option and its value.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.height == 0
            || !self.height.is_multiple_of(32)
            || self.width == 0
            || !self.width.is_multiple_of(32)
        {
            return bad(format!(
                "height {} and width {} must be positive multiples of 32 (spec §2.12)",
                self.height, self.width
            ));
        }
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1".into());
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad(format!(
                "learning_rate {} must be positive",
                self.learning_rate
            ));
        }
        if !(self.min_depth > 0.0 && self.min_depth < self.max_depth) {
            return bad(format!(
                "min_depth {} must be positive and below max_depth {}",
                self.min_depth, self.max_depth
            ));
        }
        if self.motion_masking_begin > self.motion_masking_end {
            return bad(format!(
                "motion_masking_begin {} is after motion_masking_end {}",
                self.motion_masking_begin, self.motion_masking_end
            ));
        }
        if self.save_frequency == 0 || self.log_frequency == 0 {
            return bad("save_frequency and log_frequency must be at least 1".into());
        }
        Ok(())
    }

    /// Whether epoch `epoch` uses the motion mask and consistency loss.
    pub fn motion_masking(&self, epoch: usize) -> bool {
        self.model == ModelKind::TcDepth
            && (self.motion_masking_begin..=self.motion_masking_end).contains(&epoch)
    }

    /// The loss options of epoch `epoch`.
    pub fn loss_options(&self, epoch: usize) -> LossOptions {
        LossOptions {
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            smoothness_weight: self.disparity_smoothness,
            geo_weight: self.geo_consistency,
            motion_masking: self.motion_masking(epoch),
            depth_interp_align_corners: self.fix_depth_interp_half_pixel,
            ..LossOptions::default()
        }
    }

    /// The learning-rate schedule.
    pub fn lr_schedule(&self) -> MultiStepLr {
        MultiStepLr::new(
            self.learning_rate,
            self.scheduler_milestones.clone(),
            self.scheduler_gamma,
        )
    }

    /// Adam's hyper-parameters (β and ε are fixed at the reference's values).
    pub fn adam(&self) -> AdamConfig {
        AdamConfig {
            lr: self.learning_rate,
            ..AdamConfig::default()
        }
    }

    /// The teacher checkpoint folder of epoch `epoch` (`weights_{min(epoch, 19)}`), if any.
    pub fn teacher_weights(&self, epoch: usize) -> Option<PathBuf> {
        self.reference_weights_folder
            .as_ref()
            .map(|f| f.join(format!("weights_{}", epoch.min(19))))
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("options serialise")
    }

    /// Parses JSON (missing fields take their defaults; unknown fields are an error).
    ///
    /// # Errors
    /// [`Error::Config`] with serde's message (line and column).
    pub fn from_json(text: &str) -> Result<Self> {
        serde_json::from_str(text).map_err(|e| Error::Config(format!("options JSON: {e}")))
    }

    /// Reads and validates an options file.
    ///
    /// # Errors
    /// I/O, parse ([`Error::Parse`] with the file and line) or validation errors.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let o: TrainOptions =
            serde_json::from_str(&text).map_err(|e| Error::parse(path, e.line(), e.to_string()))?;
        o.validate()?;
        Ok(o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_reference_and_round_trip() {
        let o = TrainOptions::default();
        o.validate().unwrap();
        assert_eq!(o.lr_schedule().lr(16), 2.5e-5);
        assert!(o.motion_masking(19) && !o.motion_masking(20));
        assert!(!o.loss_options(0).depth_interp_align_corners);
        assert_eq!(TrainOptions::from_json(&o.to_json()).unwrap(), o);
        // Missing fields default, unknown ones are refused.
        let p = TrainOptions::from_json(r#"{"batch_size": 2}"#).unwrap();
        assert_eq!(p.batch_size, 2);
        assert_eq!(p.height, 192);
        assert!(TrainOptions::from_json(r#"{"batch_sise": 2}"#).is_err());
        let t = TrainOptions {
            reference_weights_folder: Some("md2".into()),
            ..o
        };
        assert_eq!(t.teacher_weights(25).unwrap(), Path::new("md2/weights_19"));
    }

    #[test]
    fn invalid_values_are_named() {
        let o = TrainOptions {
            width: 208,
            ..TrainOptions::default()
        };
        assert!(o.validate().unwrap_err().to_string().contains("208"));
    }
}
