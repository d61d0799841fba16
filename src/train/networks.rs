//! A run's networks from its options: what [`TrainOptions`] say about the graph
//! ([`TrainOptions::network_spec`]) and about inference ([`TrainOptions::inference`]), and the
//! networks of a checkpoint rebuilt from its recorded options and weights ([`open_networks`],
//! [`open_predictor`]). The checkpoint format and the options are the training floor's; the
//! networks and the predictor are [`crate::infer`]'s.

use std::path::Path;

use crate::error::{Error, Result};
use crate::infer::{InferenceOptions, NetworkSpec, Networks, Predictor};
use crate::model::{ModelConfig, Training};

use super::checkpoint;
use super::options::{PoseSource, TrainOptions};

impl TrainOptions {
    /// The networks these options build: the model, its width and seed, the TC-Depth variant,
    /// the teacher ([`TrainOptions::uses_teacher`]), and a pose network frozen under ground-truth
    /// poses (never run, so the optimiser must not ask it for gradients).
    pub fn network_spec(&self) -> NetworkSpec {
        NetworkSpec {
            model: self.model,
            config: ModelConfig {
                width: self.width_multiplier,
                seed: self.seed,
            },
            variant: self.tcdepth_variant(),
            teacher: self.uses_teacher(),
            pose: match self.pose_source {
                PoseSource::Network => Training::Trainable,
                PoseSource::GroundTruth => Training::Frozen,
            },
        }
    }

    /// What inference with the networks of these options needs: input size, depth range, pose
    /// rotation and the recorded camera.
    pub fn inference(&self) -> InferenceOptions {
        InferenceOptions {
            height: self.height,
            width: self.width,
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            pose_rotation: self.pose_rotation,
            intrinsics: self.intrinsics,
        }
    }
}

/// Loads a trained model: `path` is a `tcdepth train --out` folder or a checkpoint file.
/// The networks are built from the options recorded in the checkpoint's metadata (model kind,
/// input size, width multiplier, teacher, the ablation switches), then every tensor is loaded.
/// When an `options.json` sits next to the checkpoint it must agree on those fields.
///
/// # Errors
/// [`Error::Data`] / [`Error::Weights`] / [`Error::Config`] naming the file and the
/// missing, mis-shaped or inconsistent value.
pub fn open_networks(path: &Path) -> Result<(Networks, TrainOptions)> {
    let file = checkpoint::resolve(path)?;
    let opts = checkpoint::read_options(&file)?;
    let json = file.with_file_name(checkpoint::OPTIONS_FILE);
    if json.is_file() {
        let text = std::fs::read_to_string(&json).map_err(|e| Error::io(&json, e))?;
        let side: TrainOptions = serde_json::from_str(&text)
            .map_err(|e| Error::Config(format!("{}: {e}", json.display())))?;
        crate::train::resume::check_options_file(&opts, &side, &json, &file)?;
    }
    opts.validate()
        .map_err(|e| Error::Config(format!("{}: recorded options: {e}", file.display())))?;
    let mut nets = Networks::build(&opts.network_spec());
    checkpoint::load(&file, nets.store_mut())?;
    Ok((nets, opts))
}

/// The [`Predictor`] of a trained model ([`open_networks`]).
///
/// # Errors
/// As [`open_networks`].
pub fn open_predictor(path: &Path) -> Result<Predictor> {
    let (nets, options) = open_networks(path)?;
    Ok(Predictor::new(nets, options.inference()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::infer::ModelKind;
    use crate::loss::Switch;

    #[test]
    fn the_options_say_which_networks_train() {
        let base = TrainOptions::default();
        let spec = base.network_spec();
        assert_eq!(spec.pose, Training::Trainable);
        assert!(!spec.teacher, "no teacher folder, no teacher");
        let gt = TrainOptions {
            pose_source: PoseSource::GroundTruth,
            ..base.clone()
        };
        assert_eq!(gt.network_spec().pose, Training::Frozen);
        let with_teacher = TrainOptions {
            teacher: Some("runs/md2".into()),
            ..base.clone()
        };
        assert_eq!(
            with_teacher.network_spec().teacher,
            with_teacher.model == ModelKind::TcDepth && with_teacher.motion_loss == Switch::On
        );
        let no_motion = TrainOptions {
            motion_loss: Switch::Off,
            ..with_teacher
        };
        assert!(!no_motion.network_spec().teacher);
        let inf = base.inference();
        assert_eq!((inf.height, inf.width), (base.height, base.width));
        assert_eq!(
            (inf.min_depth, inf.max_depth),
            (base.min_depth, base.max_depth)
        );
    }
}
