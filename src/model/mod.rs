//! The networks of TC-Depth (§2): DRN-C-26 / DRN-D-54 ([`drn`]), ResNet18 ([`resnet`]), the
//! decoders ([`decoders`]), spatial/temporal attention ([`attention`]), the pose decoder
//! ([`pose`]) and [`TcDepth`], the inference path on an image triplet (§1 steps 2–6).
//!
//! Every network registers its tensors in a [`ParamStore`](crate::nn::ParamStore) under
//! `<component>/<reference name>`, where the component is the reference checkpoint's file stem
//! (`encoder`, `depth`, `ref_depth`, `spa_temp`, `pose_encoder`, `pose`, `teacher_encoder`,
//! `teacher_depth`); [`crate::nn::weights::load_component`] loads one converted `.pth` into it.
//!
//! **Width multiplier** ([`ModelConfig::width`]): every channel count `c` of the published
//! networks becomes `max(1, round(c · width))` (same topology; the temporal key width stays
//! `C/8`, the reference decoder keeps its 256 bins). `width = 1.0` (the default) is the
//! published configuration and the only one the released weights fit.
//!
//! **Ablations** ([`TcDepthVariant`], spec §8.3): the encoder ([`DrnArch`]) and which attention
//! layers the depth network has ([`Attention`]; see [`attention`] for the reading of each). A
//! variant without spatial attention has no reference decoder (`ref_depth`), since only the
//! spatial kernel reads the reference depth; a variant without any attention has no `spa_temp`
//! tensors either and decodes the encoder features X directly.

pub mod attention;
pub mod decoders;
pub mod drn;
pub mod pose;
pub mod resnet;

use crate::autograd::Var;
use crate::error::{Error, Result};
use crate::nn::layers::{Builder, Ctx};
use crate::tensor::Tensor;

pub use attention::{
    Attention, SpaTempBlock, SpaTempModule, SpaTempOutputs, SpatialAttention, TemporalAttention,
    pairwise_distance,
};
pub use decoders::{DepthDecoder, RefDepthDecoder, TeacherDepthDecoder};
pub use drn::{DrnArch, DrnEncoder, DrnFeatures};
pub use pose::{PoseDecoder, PoseOutputs};
pub use resnet::{ResnetEncoder, ResnetFeatures};

/// Model size and initialisation.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelConfig {
    /// Channel multiplier (1.0 = published).
    pub width: f64,
    /// Seed of the initial weights (PyTorch default init, §2.13).
    pub seed: u64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            width: 1.0,
            seed: 0,
        }
    }
}

/// Frame ids in view order (§0): view 0 = frame 0, view 1 = frame −1, view 2 = frame +1.
pub const VIEW_FRAMES: [i32; 3] = [0, -1, 1];

/// Sigmoid disparities of every view and scale: `disp[view][scale]`, each (B, 1, H/2^s, W/2^s).
#[derive(Clone, Copy, Debug)]
pub struct DepthOutputs<'t> {
    /// `[view][scale]`, views in [`VIEW_FRAMES`] order.
    pub disp: [[Var<'t>; 4]; 3],
}

/// Everything the TC-Depth forward (§1 steps 2–6) produces.
#[derive(Clone, Debug)]
pub struct TcDepthOutputs<'t> {
    /// Encoder features over the B·3 images (sample-major views).
    pub features: DrnFeatures<'t>,
    /// Reference disparity r (B·3, 1, H/8, W/8), scaled-disparity space; computed from
    /// X.detach(). `None` without spatial attention (no reference decoder).
    pub ref_disp: Option<Var<'t>>,
    /// Pairwise latent distances (B·3, N, N), no gradient; `None` without spatial attention.
    pub distance: Option<Tensor>,
    /// Spatial-temporal module outputs (fused F and the attention maps).
    pub spa_temp: SpaTempOutputs<'t>,
    /// Main-decoder disparities.
    pub depth: DepthOutputs<'t>,
}

/// The per-image part of the TC-Depth forward ([`TcDepth::encode`]).
#[derive(Clone, Copy, Debug)]
pub struct TcDepthCode<'t> {
    /// Encoder features of the images.
    pub features: DrnFeatures<'t>,
    /// Reference disparity (n, 1, H/8, W/8) from `X.detach()`; `None` without spatial attention.
    pub ref_disp: Option<Var<'t>>,
}

/// Checks the input size rule of §2.12 for the student (H and W multiples of 8, at least 16).
///
/// # Errors
/// [`Error::Config`] naming the size.
pub fn check_student_size(h: usize, w: usize) -> Result<()> {
    if !h.is_multiple_of(8) || !w.is_multiple_of(8) || h < 16 || w < 16 {
        return Err(Error::Config(format!(
            "input {h}×{w}: TC-Depth needs height and width that are multiples of 8 (and ≥ 16); \
             the teacher/training path needs multiples of 32 (e.g. 192×640, 96×320)"
        )));
    }
    Ok(())
}

/// Checks the size rule for the ResNet teacher + Monodepth2 decoder (multiples of 32, §2.12, and
/// at least 64: the decoder reflection-pads the 1/32 feature map by 1, which needs 2 × 2).
///
/// # Errors
/// [`Error::Config`] naming the size.
pub fn check_teacher_size(h: usize, w: usize) -> Result<()> {
    if !h.is_multiple_of(32) || !w.is_multiple_of(32) || h < 64 || w < 64 {
        return Err(Error::Config(format!(
            "input {h}×{w}: the ResNet18 teacher and Monodepth2 decoder need multiples of 32 of at \
             least 64 (the 1/32 feature map is reflection-padded)"
        )));
    }
    Ok(())
}

/// Which TC-Depth network is built: the encoder and the attention layers (spec §8.3 ablations).
/// The default is the published network (DRN-C-26, spatial-temporal attention).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TcDepthVariant {
    /// The DRN encoder.
    pub encoder: DrnArch,
    /// The attention layers.
    pub attention: Attention,
}

/// The TC-Depth depth network: DRN-C-26 encoder, reference decoder, spatial-temporal module and
/// depth decoder (components `encoder`, `ref_depth`, `spa_temp`, `depth`).
#[derive(Clone, Debug)]
pub struct TcDepth {
    /// DRN encoder (`encoder/encoder.*`).
    pub encoder: DrnEncoder,
    /// Reference decoder (`ref_depth/*`); only with spatial attention, whose kernel reads its depth.
    pub ref_depth: Option<RefDepthDecoder>,
    /// Attention module (`spa_temp/module.*`; no blocks with [`Attention::None`]).
    pub spa_temp: SpaTempModule,
    /// Main depth decoder (`depth/decoder.*`).
    pub depth: DepthDecoder,
    /// The configuration it was built with.
    pub config: ModelConfig,
}

impl TcDepth {
    /// Registers every tensor in `store` (DRN-C-26 encoder).
    pub fn new(store: &mut crate::nn::ParamStore, config: &ModelConfig) -> Self {
        Self::with_arch(store, config, DrnArch::C26)
    }

    /// As [`TcDepth::new`] with a chosen DRN; for D-54 the decoder takes its skip widths
    /// (32, 256, 512) from the encoder (§2.2 [UNSPECIFIED]).
    pub fn with_arch(
        store: &mut crate::nn::ParamStore,
        config: &ModelConfig,
        arch: DrnArch,
    ) -> Self {
        Self::with_variant(
            store,
            config,
            TcDepthVariant {
                encoder: arch,
                attention: Attention::SpatialTemporal,
            },
        )
    }

    /// As [`TcDepth::new`] for an ablation variant (components in the same order; the ones the
    /// variant leaves out are not registered).
    pub fn with_variant(
        store: &mut crate::nn::ParamStore,
        config: &ModelConfig,
        variant: TcDepthVariant,
    ) -> Self {
        let w = config.width;
        let mut b = Builder::new(store, config.seed);
        let encoder = DrnEncoder::new(&mut b, "encoder/encoder", variant.encoder, w);
        let [c1, c2, c3, cx] = encoder.out_channels();
        let ref_depth = variant
            .attention
            .spatial()
            .then(|| RefDepthDecoder::new(&mut b, "ref_depth/", cx, w));
        let spa_temp =
            SpaTempModule::with_attention(&mut b, "spa_temp/module", cx, variant.attention);
        let depth = DepthDecoder::new(&mut b, "depth/decoder", [c1, c2, c3], cx, w);
        TcDepth {
            encoder,
            ref_depth,
            spa_temp,
            depth,
            config: config.clone(),
        }
    }

    /// §1 steps 2–6 on `images` (B, 3, 3, H, W) (views [0, −1, +1], RGB in [0, 1]).
    ///
    /// # Errors
    /// [`Error::Config`] if the shape is not (B, 3, 3, H, W) with H, W multiples of 8.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, images: Var<'t>) -> Result<TcDepthOutputs<'t>> {
        self.forward_with_distance(c, images, None)
    }

    /// As [`TcDepth::forward`], but with the (detached) distance matrix given instead of computed
    /// from the reference disparity when `distance` is `Some` — for checks that must hold the
    /// non-differentiable path fixed (finite differences).
    ///
    /// # Errors
    /// As [`TcDepth::forward`], and [`Error::Config`] if `distance` is not (B·3, N, N) or is
    /// given to a variant without spatial attention.
    pub fn forward_with_distance<'t>(
        &self,
        c: &Ctx<'t, '_>,
        images: Var<'t>,
        distance: Option<Tensor>,
    ) -> Result<TcDepthOutputs<'t>> {
        let s = images.shape();
        if s.len() != 5 || s[1] != 3 || s[2] != 3 {
            return Err(Error::Config(format!(
                "TC-Depth input has shape {s:?}, expected (B, 3 views, 3 channels, H, W)"
            )));
        }
        let (b, h, w) = (s[0], s[3], s[4]);
        let code = self.encode(c, images.reshape(&[3 * b, 3, h, w]))?;
        self.forward_encoded(c, code, distance)
    }

    /// §1 steps 2–3, the part of the forward that sees one image at a time: the DRN features
    /// and the reference disparity of each of `images` (n, 3, H, W). Neither depends on the
    /// other views, so a sequence can encode each frame once and use the codes in each of the
    /// three triplets it belongs to ([`TcDepth::forward_encoded`]).
    ///
    /// # Errors
    /// [`Error::Config`] if the shape is not (n, 3, H, W) with H, W multiples of 8.
    pub fn encode<'t>(&self, c: &Ctx<'t, '_>, images: Var<'t>) -> Result<TcDepthCode<'t>> {
        let s = images.shape();
        if s.len() != 4 || s[1] != 3 {
            return Err(Error::Config(format!(
                "TC-Depth encoder input has shape {s:?}, expected (n, 3 channels, H, W)"
            )));
        }
        check_student_size(s[2], s[3])?;
        let first = c.tape.len();
        let features = self.encoder.forward(c, images);
        // Each stage's values stay only where backward reads them: the peak memory of a
        // training step is the end of the forward (BENCHMARKS.md, "Memory").
        let mut keep = vec![features.s1, features.s2, features.s3, features.x];
        c.tape.release_unneeded_since(first, &keep);
        let ref_disp = self
            .ref_depth
            .as_ref()
            .map(|r| r.forward(c, features.x.detach()));
        keep.extend(ref_disp);
        c.tape.release_unneeded_since(first, &keep);
        Ok(TcDepthCode { features, ref_disp })
    }

    /// §1 steps 4–6 on the codes of B·3 images ([`TcDepth::encode`], sample-major views
    /// [0, −1, +1]); `distance` as in [`TcDepth::forward_with_distance`]. The result is the
    /// same, bit for bit, as the forward on the images.
    ///
    /// # Errors
    /// [`Error::Config`] if the number of images is not a multiple of 3, or as
    /// [`TcDepth::forward_with_distance`] for `distance`.
    pub fn forward_encoded<'t>(
        &self,
        c: &Ctx<'t, '_>,
        code: TcDepthCode<'t>,
        distance: Option<Tensor>,
    ) -> Result<TcDepthOutputs<'t>> {
        let TcDepthCode { features, ref_disp } = code;
        let s = features.x.shape();
        if !s[0].is_multiple_of(3) || s[0] == 0 {
            return Err(Error::Config(format!(
                "TC-Depth decodes triplets: {} encoded images are not a positive multiple of 3",
                s[0]
            )));
        }
        let (b, n) = (s[0] / 3, s[2] * s[3]);
        let first = c.tape.len();
        let distance = match (distance, ref_disp) {
            (Some(_), None) => {
                return Err(Error::Config(format!(
                    "a distance matrix was given, but attention {:?} has no spatial layer",
                    self.spa_temp.attention
                )));
            }
            (Some(d), Some(_)) if d.shape() == [3 * b, n, n] => Some(d),
            (Some(d), Some(_)) => {
                return Err(Error::Config(format!(
                    "distance has shape {:?}, expected [{}, {n}, {n}]",
                    d.shape(),
                    3 * b
                )));
            }
            (None, Some(r)) => Some(pairwise_distance(&r.value())),
            (None, None) => None,
        };
        let feats = [features.s1, features.s2, features.s3, features.x];
        let spa_temp = self.spa_temp.forward(c, features.x, distance.as_ref());
        let mut keep = feats.to_vec();
        keep.extend(ref_disp);
        keep.push(spa_temp.fused);
        c.tape.release_unneeded_since(first, &keep);
        let d = self
            .depth
            .forward(c, features.s1, features.s2, features.s3, spa_temp.fused);
        let disp = [0, 1, 2].map(|v| {
            [0, 1, 2, 3].map(|k| {
                let t = d[k];
                let ts = t.shape();
                t.reshape(&[b, 3, 1, ts[2], ts[3]])
                    .slice(1, v, v + 1)
                    .reshape(&[b, 1, ts[2], ts[3]])
            })
        });
        Ok(TcDepthOutputs {
            features,
            ref_disp,
            distance,
            spa_temp,
            depth: DepthOutputs { disp },
        })
    }
}

/// Whether a network's parameters are updated by the optimiser.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Training {
    /// Trained: the optimiser requires a gradient for every parameter.
    Trainable,
    /// Never updated (`trainable = false`): the optimiser skips the parameters.
    Frozen,
}

/// The Monodepth2 network: ResNet18 encoder + depth decoder (components `teacher_encoder`,
/// `teacher_depth`). The student of a baseline run; frozen as TC-Depth's teacher, where its
/// BatchNorms run in train mode (§2.3 [QUIRK]).
#[derive(Clone, Debug)]
pub struct Teacher {
    /// `teacher_encoder/encoder.*`.
    pub encoder: ResnetEncoder,
    /// `teacher_depth/decoder.*`.
    pub decoder: TeacherDepthDecoder,
}

impl Teacher {
    /// Registers the network; `training` says whether its parameters are trained (the
    /// baseline) or frozen (TC-Depth's teacher).
    pub fn new(
        store: &mut crate::nn::ParamStore,
        config: &ModelConfig,
        training: Training,
    ) -> Self {
        let first = store.len();
        let mut b = Builder::new(store, config.seed);
        let encoder = ResnetEncoder::new(&mut b, "teacher_encoder/encoder", 1, config.width);
        let decoder = TeacherDepthDecoder::new(
            &mut b,
            "teacher_depth/decoder",
            encoder.num_ch_enc(),
            config.width,
        );
        if training == Training::Frozen {
            let ids: Vec<_> = store.ids().skip(first).collect();
            for id in ids {
                if store.kind(id) == crate::nn::Kind::Param {
                    store.set_trainable(id, false);
                }
            }
        }
        Teacher { encoder, decoder }
    }

    /// `image` (B, 3, H, W) → sigmoid disparities `[s0, …, s3]`.
    ///
    /// # Errors
    /// [`Error::Config`] unless H and W are multiples of 32.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, image: Var<'t>) -> Result<[Var<'t>; 4]> {
        let s = image.shape();
        check_teacher_size(s[2], s[3])?;
        let f = self.encoder.forward(c, image);
        Ok(self.decoder.forward(c, &f.f))
    }
}

/// The pose network: ResNet18 on two stacked frames + pose decoder (components `pose_encoder`,
/// `pose`).
#[derive(Clone, Debug)]
pub struct PoseNet {
    /// `pose_encoder/encoder.*`, 6 input channels.
    pub encoder: ResnetEncoder,
    /// `pose/net.*`.
    pub decoder: PoseDecoder,
}

impl PoseNet {
    /// Registers the pose network.
    pub fn new(store: &mut crate::nn::ParamStore, config: &ModelConfig) -> Self {
        let mut b = Builder::new(store, config.seed);
        let encoder = ResnetEncoder::new(&mut b, "pose_encoder/encoder", 2, config.width);
        let decoder = PoseDecoder::new(&mut b, "pose/net", encoder.num_ch_enc()[4], config.width);
        PoseNet { encoder, decoder }
    }

    /// `pair` (B, 6, H, W) = two frames in temporal order on channels → axis-angle, translation.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, pair: Var<'t>) -> PoseOutputs<'t> {
        let f = self.encoder.forward(c, pair);
        self.decoder.forward(c, f.f[4])
    }
}
