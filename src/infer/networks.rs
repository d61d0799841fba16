//! The networks of a run ([`Networks`], one variant per [`ModelKind`]), what shapes them
//! ([`NetworkSpec`]), and their prediction functions without recording: disparities of triplets,
//! of all three views, of a whole data set, and the pose network's relative poses.

use serde::{Deserialize, Serialize};

use crate::autograd::Tape;
use crate::data::Dataset;
use crate::data::pipeline::{Batch, LoaderOptions, make_batch};
use crate::error::{Error, Result};
use crate::geometry::{PoseRotation, transformation_from_parameters};
use crate::model::{
    DrnFeatures, ModelConfig, PoseNet, TcDepth, TcDepthCode, TcDepthVariant, Teacher, Training,
};
use crate::nn::layers::Ctx;
use crate::nn::{BnMode, ParamStore};
use crate::tensor::Tensor;

/// Which depth network a run has (`train --model`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// TC-Depth: DRN-C-26 + reference decoder + spatial-temporal attention + depth decoder, with
    /// the pose network and (when given) the Monodepth2 teacher for the motion mask.
    #[value(name = "tcdepth")]
    TcDepth,
    /// The Monodepth2 baseline (ResNet18 + Monodepth2 decoder + pose network), which is also the
    /// teacher of TC-Depth (spec §4.4).
    Monodepth2,
}

/// What the networks of a run are: everything that changes the graph or which parameters train.
#[derive(Clone, Debug, PartialEq)]
pub struct NetworkSpec {
    /// The depth network.
    pub model: ModelKind,
    /// Width multiplier and seed of the initial weights.
    pub config: ModelConfig,
    /// The TC-Depth encoder and attention layers (unused by the Monodepth2 baseline).
    pub variant: TcDepthVariant,
    /// TC-Depth only: also build the frozen Monodepth2 teacher, read by the motion mask.
    pub teacher: bool,
    /// Whether the pose network trains; frozen when ground-truth poses drive the warps, so that
    /// the optimiser does not report its parameters as missing a gradient.
    pub pose: Training,
}

/// The networks of a run and the store holding their tensors, one variant per model kind.
pub enum Networks {
    /// A TC-Depth run.
    TcDepth {
        /// Every parameter and buffer.
        store: ParamStore,
        /// The TC-Depth depth network (boxed: it is several times the size of the other
        /// variant's).
        depth: Box<TcDepth>,
        /// The frozen Monodepth2 teacher of the motion mask, when the run has one.
        teacher: Option<Teacher>,
        /// The pose network.
        pose: PoseNet,
    },
    /// A Monodepth2 baseline run.
    Monodepth2 {
        /// Every parameter and buffer.
        store: ParamStore,
        /// The trained Monodepth2 depth network.
        depth: Teacher,
        /// The pose network.
        pose: PoseNet,
    },
}

impl Networks {
    /// Builds the networks `spec` describes, with seeded initial weights. Registration order
    /// (depth network, teacher, pose network) fixes the store's order and so the checkpoints'.
    pub fn build(spec: &NetworkSpec) -> Networks {
        let cfg = &spec.config;
        let mut store = ParamStore::new();
        let pose_net = |store: &mut ParamStore| {
            let first = store.len();
            let pose = PoseNet::new(store, cfg);
            if spec.pose == Training::Frozen {
                let ids: Vec<_> = store.ids().skip(first).collect();
                for id in ids {
                    store.set_trainable(id, false);
                }
            }
            pose
        };
        match spec.model {
            ModelKind::TcDepth => {
                let depth = Box::new(TcDepth::with_variant(&mut store, cfg, spec.variant));
                let teacher = spec
                    .teacher
                    .then(|| Teacher::new(&mut store, cfg, Training::Frozen));
                let pose = pose_net(&mut store);
                Networks::TcDepth {
                    store,
                    depth,
                    teacher,
                    pose,
                }
            }
            ModelKind::Monodepth2 => {
                let depth = Teacher::new(&mut store, cfg, Training::Trainable);
                let pose = pose_net(&mut store);
                Networks::Monodepth2 { store, depth, pose }
            }
        }
    }

    /// The model kind.
    pub fn kind(&self) -> ModelKind {
        match self {
            Networks::TcDepth { .. } => ModelKind::TcDepth,
            Networks::Monodepth2 { .. } => ModelKind::Monodepth2,
        }
    }

    /// Every parameter and buffer.
    pub fn store(&self) -> &ParamStore {
        match self {
            Networks::TcDepth { store, .. } | Networks::Monodepth2 { store, .. } => store,
        }
    }

    /// Every parameter and buffer, to load or update.
    pub fn store_mut(&mut self) -> &mut ParamStore {
        match self {
            Networks::TcDepth { store, .. } | Networks::Monodepth2 { store, .. } => store,
        }
    }

    /// The pose network.
    pub fn pose(&self) -> &PoseNet {
        match self {
            Networks::TcDepth { pose, .. } | Networks::Monodepth2 { pose, .. } => pose,
        }
    }

    /// The components (name prefixes before `/`) in store order.
    pub fn components(&self) -> Vec<String> {
        let store = self.store();
        let mut out: Vec<String> = Vec::new();
        for id in store.ids() {
            let c = store.name(id).split('/').next().unwrap_or("").to_string();
            if !out.contains(&c) {
                out.push(c);
            }
        }
        out
    }
}

/// View `v` of a `[B, 3, C, h, w]` stack as `[B, C, h, w]`.
pub fn view(t: &Tensor, v: usize) -> Tensor {
    let s = t.shape();
    t.slice(1, v, v + 1).into_reshape(&[s[0], s[2], s[3], s[4]])
}

/// The scale-0 disparity of the centre frame for each sample of `batch`, without recording
/// (BatchNorm in eval mode): `[B, 1, H, W]` sigmoid disparities.
///
/// # Errors
/// As the networks' forward.
pub fn predict_disp(nets: &Networks, batch: &Batch) -> Result<Tensor> {
    predict_disp_triplets(nets, &batch.color[0])
}

fn check_triplets(color: &Tensor) -> Result<()> {
    if color.shape().len() != 5 {
        return Err(Error::Config(format!(
            "depth network input has shape {:?}, expected (B, 3 views, 3 channels, H, W)",
            color.shape()
        )));
    }
    Ok(())
}

/// As [`predict_disp`] on image triplets `[B, 3 (views 0, −1, +1), 3, H, W]` in [0, 1] at the
/// training size. The Monodepth2 baseline uses view 0 only.
///
/// # Errors
/// As the networks' forward ([`Error::Config`] for a bad shape or size).
pub fn predict_disp_triplets(nets: &Networks, color: &Tensor) -> Result<Tensor> {
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Eval);
    check_triplets(color)?;
    match nets {
        Networks::TcDepth { depth, .. } => {
            let out = depth.forward(&ctx, tape.constant(color.clone()))?;
            Ok(out.depth.disp[0][0].to_tensor())
        }
        Networks::Monodepth2 { depth, .. } => {
            let d = depth.forward(&ctx, tape.constant(view(color, 0)))?;
            Ok(d[0].to_tensor())
        }
    }
}

/// The scale-0 sigmoid disparities of **all three views** of one forward pass on image triplets
/// `[B, 3 (views 0, −1, +1), 3, H, W]`: `[view 0, view −1, view +1]`, each `[B, 1, H, W]`.
/// TC-Depth's views come from one joint pass (the spatial-temporal attention sees all three;
/// the paper's k = 3 TCM protocol, spec §7.2); the single-image Monodepth2 baseline predicts each
/// view on its own, so its views equal per-frame predictions.
///
/// # Errors
/// As [`predict_disp_triplets`].
pub fn predict_disp_views(nets: &Networks, color: &Tensor) -> Result<[Tensor; 3]> {
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Eval);
    check_triplets(color)?;
    match nets {
        Networks::TcDepth { depth, .. } => {
            let out = depth.forward(&ctx, tape.constant(color.clone()))?;
            Ok([0, 1, 2].map(|v| out.depth.disp[v][0].to_tensor()))
        }
        Networks::Monodepth2 { depth, .. } => {
            let one = |v: usize| -> Result<Tensor> {
                Ok(depth.forward(&ctx, tape.constant(view(color, v)))?[0].to_tensor())
            };
            Ok([one(0)?, one(1)?, one(2)?])
        }
    }
}

/// TC-Depth's code of one frame ([`TcDepth::encode`]): what the forward computes from that
/// image alone, kept so that a sequence encodes each frame once instead of once per triplet.
#[derive(Clone, Debug)]
pub struct EncodedFrame {
    /// The DRN features `[s1, s2, s3, x]`, each `(1, C, h, w)`.
    features: [Tensor; 4],
    /// The reference disparity `(1, 1, H/8, W/8)`; `None` without spatial attention.
    ref_disp: Option<Tensor>,
}

/// The [`EncodedFrame`] of `image` (`[3, H, W]` in [0, 1] at the training size), without
/// recording (BatchNorm in eval mode); `None` for the Monodepth2 baseline, which has no
/// per-frame stage to share.
///
/// # Errors
/// As [`TcDepth::encode`] ([`Error::Config`] for a bad shape or size).
pub fn encode_frame(nets: &Networks, image: &Tensor) -> Result<Option<EncodedFrame>> {
    let Networks::TcDepth { depth, .. } = nets else {
        return Ok(None);
    };
    let s = image.shape();
    if s.len() != 3 {
        return Err(Error::Config(format!(
            "frame has shape {s:?}, expected [3, H, W]"
        )));
    }
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Eval);
    let x = tape.constant(image.reshape(&[1, s[0], s[1], s[2]]));
    let code = depth.encode(&ctx, x)?;
    let f = code.features;
    Ok(Some(EncodedFrame {
        features: [f.s1, f.s2, f.s3, f.x].map(|v| v.to_tensor()),
        ref_disp: code.ref_disp.map(|r| r.to_tensor()),
    }))
}

/// [`predict_disp_views`] of the triplet whose frames have the codes `views`
/// (`[view 0, view −1, view +1]`, from [`encode_frame`] of the same networks): the same bytes,
/// without running the encoder again.
///
/// # Errors
/// [`Error::Config`] for the Monodepth2 baseline (it has no codes) or codes of other sizes.
pub fn predict_disp_views_encoded(
    nets: &Networks,
    views: [&EncodedFrame; 3],
) -> Result<[Tensor; 3]> {
    let Networks::TcDepth { depth, .. } = nets else {
        return Err(Error::Config(
            "encoded frames are TC-Depth's; the Monodepth2 baseline predicts from images".into(),
        ));
    };
    let shapes = |v: &EncodedFrame| v.features.each_ref().map(|t| t.shape().to_vec());
    if views.iter().any(|v| shapes(v) != shapes(views[0])) {
        return Err(Error::Config(
            "the three frames of a triplet were encoded at different sizes".into(),
        ));
    }
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Eval);
    let cat = |ts: [&Tensor; 3]| tape.constant(Tensor::concat(&ts, 0));
    let feat = |k: usize| cat(views.map(|v| &v.features[k]));
    let features = DrnFeatures {
        s1: feat(0),
        s2: feat(1),
        s3: feat(2),
        x: feat(3),
    };
    let ref_disp = match views.map(|v| v.ref_disp.as_ref()) {
        [Some(a), Some(b), Some(c)] => Some(cat([a, b, c])),
        _ => None,
    };
    let out = depth.forward_encoded(&ctx, TcDepthCode { features, ref_disp }, None)?;
    Ok([0, 1, 2].map(|v| out.depth.disp[v][0].to_tensor()))
}

/// The pose network's `T_{a→b}` (maps points in camera `a`'s frame to camera `b`'s frame) for two
/// frames `a`, `b` (`[3, H, W]` in [0, 1] at the training size) in temporal order `a` before `b`
/// — the non-inverted case of §2.10, without recording (BatchNorm in eval mode). `rotation` is
/// the run's pose rotation.
///
/// # Errors
/// [`Error::Config`] if the frames' shapes differ or are not `[3, H, W]`.
pub fn predict_pose(
    nets: &Networks,
    a: &Tensor,
    b: &Tensor,
    rotation: PoseRotation,
) -> Result<nalgebra::Matrix4<f64>> {
    if a.shape() != b.shape() || a.shape().len() != 3 || a.shape()[0] != 3 {
        return Err(Error::Config(format!(
            "pose network: frames of shapes {:?} and {:?}, expected two equal [3, H, W]",
            a.shape(),
            b.shape()
        )));
    }
    let (h, w) = (a.shape()[1], a.shape()[2]);
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Eval);
    let pair = Tensor::concat(&[a, b], 0).into_reshape(&[1, 6, h, w]);
    let out = nets.pose().forward(&ctx, tape.constant(pair));
    let aa = out.axisangle.slice(1, 0, 1).reshape(&[1, 1, 3]);
    let tr = out.translation.slice(1, 0, 1).reshape(&[1, 1, 3]);
    let t = transformation_from_parameters(aa, tr, false, rotation).to_tensor();
    Ok(crate::geometry::tensor_to_matrix(&t, 0))
}

/// Runs the depth network on every sample of `ds` with the evaluation loader (no augmentation,
/// batch 1; ground truth loaded into `batch.depth_gt` when `load_depth`) at `height × width` and
/// calls `each(index, batch, disp)` with the scale-0 sigmoid disparity `[H, W]` of the sample's
/// centre frame. With `progress`, shows a progress bar with that message.
///
/// # Errors
/// Data errors naming the frame file, the networks' errors, and those of `each`.
pub fn predict_dataset(
    nets: &Networks,
    ds: &dyn Dataset,
    (height, width): (usize, usize),
    load_depth: bool,
    progress: Option<&str>,
    mut each: impl FnMut(usize, &Batch, Tensor) -> Result<()>,
) -> Result<()> {
    let lopts = LoaderOptions {
        height,
        width,
        load_depth,
        ..LoaderOptions::eval()
    };
    let order: Vec<usize> = (0..ds.len()).collect();
    let bar = progress.map(|m| crate::progress::bar(m, ds.len() as u64, 0, true));
    for i in 0..ds.len() {
        let batch = make_batch(ds, &order, i, &lopts, 0)?;
        let d = predict_disp(nets, &batch)?;
        let s = d.shape().to_vec();
        each(i, &batch, d.into_reshape(&[s[2], s[3]]))?;
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Attention;
    use crate::nn::Kind;

    fn spec(model: ModelKind, teacher: bool, pose: Training) -> NetworkSpec {
        NetworkSpec {
            model,
            config: ModelConfig {
                width: 0.125,
                seed: 3,
            },
            variant: TcDepthVariant {
                attention: Attention::None,
                ..TcDepthVariant::default()
            },
            teacher,
            pose,
        }
    }

    fn trainable(nets: &Networks, component: &str) -> (usize, usize) {
        let s = nets.store();
        let ids: Vec<_> = s
            .ids()
            .filter(|&id| s.kind(id) == Kind::Param && s.name(id).starts_with(component))
            .collect();
        let on = ids.iter().filter(|&&id| s.is_trainable(id)).count();
        (on, ids.len())
    }

    #[test]
    fn the_baseline_trains_its_depth_network_and_the_teacher_is_frozen() {
        let md2 = Networks::build(&spec(ModelKind::Monodepth2, false, Training::Trainable));
        assert_eq!(md2.kind(), ModelKind::Monodepth2);
        let (on, all) = trainable(&md2, "teacher_");
        assert!(all > 0 && on == all, "{on} of {all}");
        let tc = Networks::build(&spec(ModelKind::TcDepth, true, Training::Frozen));
        assert_eq!(tc.kind(), ModelKind::TcDepth);
        assert_eq!(trainable(&tc, "teacher_").0, 0);
        assert!(trainable(&tc, "teacher_").1 > 0);
        assert_eq!(trainable(&tc, "pose").0, 0);
        let (on, all) = trainable(&tc, "encoder/");
        assert!(all > 0 && on == all, "{on} of {all}");
        assert_eq!(tc.components().first().map(String::as_str), Some("encoder"));
        assert!(tc.components().contains(&"teacher_depth".to_string()));
    }
}
