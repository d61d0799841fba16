//! Geometry-guided spatial attention (§2.5), temporal attention (§2.6) and their 3-block stack
//! (§2.7), composed from checked tape primitives (`bmm`, `div`, …) and the fused softmax
//! attention op ([`Var::attention`]) for the temporal layer.
//!
//! Names under a prefix (the reference uses `spa_temp/module`): `{b}.spatial_attn.{value_conv,
//! gamma, sigma_3d, context_conv.{0,1}, ca_conv.{0,1}, conv1.{0,1}}`, `{b}.temp_attn.{f_key.{0,1},
//! f_value, f_out, fuse_layer}` (`f_query` is the same module as `f_key` and is not duplicated).
//!
//! **Ablations** ([`Attention`], spec §8.3). Of the two layers only the *spatial* one reads the
//! reference depth: its kernel is exp(−‖P_i − P_j‖/(2σ)) over the pairwise 3-D distances of the
//! latent pixels back-projected with depth 1/r, r from the reference decoder (§2.5.1). The temporal
//! layer is a softmax over feature dot products between views (§2.6) and needs no depth. So:
//! `spatial-temporal` = the published three [spatial → temporal] blocks; `spatial` = the three
//! blocks with their spatial layers only (reference decoder kept); `temporal` = the three blocks
//! with their temporal layers only (no reference decoder, no distance matrix); `none` = no blocks
//! at all, F = X (the depth decoder reads the encoder features directly; no reference decoder).

use nalgebra::Matrix4;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::autograd::Var;
use crate::camera::{Intrinsics, KITTI_NORMALISED};
use crate::nn::Conv2dParams;
use crate::nn::ParamId;
use crate::nn::layers::{BatchNorm2d, Builder, Conv2d, Ctx, join, scaled};
use crate::tensor::Tensor;

/// Initial value of the spatial-attention residual weight γ (§2.13).
pub const GAMMA_INIT: f32 = 0.7;
/// The spatial kernel's σ (`0.3·30/36`), a fixed parameter (§2.5.2).
pub const SIGMA_3D: f32 = 0.3 * 30.0 / 36.0;
/// Temporal attention: key/value channels are `C / TEMPORAL_SCALE` (§2.6).
pub const TEMPORAL_SCALE: usize = 8;

/// Latent intrinsics of a `h × w` grid (§2.12): the normalised KITTI K scaled to `w × h`
/// (`[[0.58w, 0, 0.5w], [0, 1.92h, 0.5h], [0, 0, 1]]`, rounded as the reference's float32 K),
/// returned as the 4×4 matrix and its inverse (exact for this upper-triangular K, like the
/// reference's `pinv` up to ~1e-10).
pub fn latent_intrinsics(h: usize, w: usize) -> ([[f32; 4]; 4], [[f32; 4]; 4]) {
    let k = Intrinsics::from_normalised(&KITTI_NORMALISED, w, h);
    let rows = |m: Matrix4<f64>| std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)] as f32));
    (rows(k.matrix()), rows(k.inverse_matrix()))
}

/// Pairwise 3-D distances of the back-projected latent pixels (§2.5.1): `ref_disp` (M, 1, h, w)
/// (scaled disparity) → depth = 1/r, P_n = depth(n)·K⁻¹(u, v, 1)ᵀ, Dist[m, i, j] = ‖P_i − P_j‖₂
/// (explicit difference), (M, N, N). A plain tensor: no gradient flows through it.
///
/// # Panics
/// If `ref_disp` is not (M, 1, h, w).
pub fn pairwise_distance(ref_disp: &Tensor) -> Tensor {
    let s = ref_disp.shape();
    assert!(
        s.len() == 4 && s[1] == 1,
        "pairwise_distance: ref_disp {s:?} is not (M,1,h,w)"
    );
    let (m, h, w) = (s[0], s[2], s[3]);
    let n = h * w;
    let (_, ik) = latent_intrinsics(h, w);
    let mut out = Tensor::zeros(&[m, n, n]);
    let rd = ref_disp.data();
    out.data_mut()
        .par_chunks_mut(n * n)
        .enumerate()
        .for_each(|(b, dst)| {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|p| {
                    let (u, v) = ((p % w) as f32, (p / w) as f32);
                    let d = 1.0 / rd[b * n + p];
                    let cam = [
                        ik[0][0] * u + ik[0][1] * v + ik[0][2],
                        ik[1][0] * u + ik[1][1] * v + ik[1][2],
                        ik[2][0] * u + ik[2][1] * v + ik[2][2],
                    ];
                    [d * cam[0], d * cam[1], d * cam[2]]
                })
                .collect();
            dst.par_chunks_mut(n).enumerate().for_each(|(i, row)| {
                let a = pts[i];
                for (j, o) in row.iter_mut().enumerate() {
                    let q = pts[j];
                    let (dx, dy, dz) = (a[0] - q[0], a[1] - q[1], a[2] - q[2]);
                    *o = (dx * dx + dy * dy + dz * dz).sqrt();
                }
            });
        });
    out
}

/// The spatial kernel A = exp(−Dist / (2σ)) and its column sums Σ_i A[i, j] (M, 1, N).
///
/// The column sums are accumulated in f64: Z = V·A / colsum is nearly constant per channel (the
/// kernel is broad), and the BatchNorm after it divides by Z's small spread, so a column-dependent
/// f32 summation error (~√N·ε relative) would be amplified into a visible difference.
pub fn spatial_kernel(dist: &Tensor, sigma: f32) -> (Tensor, Tensor) {
    let s = dist.shape();
    let (m, n) = (s[0], s[1]);
    let two_sigma = 2.0 * sigma;
    let a = dist.map(|d| (-d / two_sigma).exp());
    let mut colsum = Tensor::zeros(&[m, 1, n]);
    for b in 0..m {
        let mut acc = vec![0.0f64; n];
        for i in 0..n {
            for (c, &v) in acc
                .iter_mut()
                .zip(&a.data()[(b * n + i) * n..(b * n + i + 1) * n])
            {
                *c += v as f64;
            }
        }
        for (d, &v) in colsum.data_mut()[b * n..(b + 1) * n].iter_mut().zip(&acc) {
            *d = v as f32;
        }
    }
    (a, colsum)
}

fn conv1x1(b: &mut Builder, name: &str, cin: usize, cout: usize) -> Conv2d {
    Conv2d::new(b, name, cin, cout, 1, Conv2dParams::new(1, 0, 1), true)
}

/// `Sequential(conv1×1 (bias), BatchNorm2d)`, names `<name>.0`, `<name>.1`.
#[derive(Clone, Debug)]
struct ConvBn {
    conv: Conv2d,
    bn: BatchNorm2d,
}

impl ConvBn {
    fn new(b: &mut Builder, name: &str, cin: usize, cout: usize) -> Self {
        ConvBn {
            conv: conv1x1(b, &join(name, "0"), cin, cout),
            bn: BatchNorm2d::new(b, &join(name, "1"), cout),
        }
    }
    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        self.bn.forward(c, self.conv.forward(c, x))
    }
}

/// Spatial attention layer (§2.5.2).
#[derive(Clone, Debug)]
pub struct SpatialAttention {
    value_conv: Conv2d,
    context_conv: ConvBn,
    ca_conv: ConvBn,
    conv1: ConvBn,
    /// γ, learnable, init 0.7.
    pub gamma: ParamId,
    /// σ, fixed 0.25.
    pub sigma: ParamId,
}

impl SpatialAttention {
    /// Registers a layer for `ch` channels under `name` (`…spatial_attn`).
    pub fn new(b: &mut Builder, name: &str, ch: usize) -> Self {
        SpatialAttention {
            value_conv: conv1x1(b, &join(name, "value_conv"), ch, ch),
            gamma: b.param(&join(name, "gamma"), Tensor::full(&[1], GAMMA_INIT), true),
            sigma: b.param(&join(name, "sigma_3d"), Tensor::full(&[1], SIGMA_3D), false),
            context_conv: ConvBn::new(b, &join(name, "context_conv"), ch, ch),
            ca_conv: ConvBn::new(b, &join(name, "ca_conv"), ch, ch),
            conv1: ConvBn::new(b, &join(name, "conv1"), 2 * ch, ch),
        }
    }

    /// `x` (M, C, h, w), kernel A (M, N, N) and its column sums (M, 1, N) → γ·Y + x.
    pub fn forward<'t>(
        &self,
        c: &Ctx<'t, '_>,
        x: Var<'t>,
        kernel: &Tensor,
        colsum: &Tensor,
    ) -> Var<'t> {
        let s = x.shape();
        let (m, ch, n) = (s[0], s[1], s[2] * s[3]);
        let v = self.value_conv.forward(c, x).reshape(&[m, ch, n]);
        let a = c.tape.constant(kernel.clone());
        let z = v.bmm(a).div(c.tape.constant(colsum.clone())).reshape(&s);
        let a_br = self.ca_conv.forward(c, z);
        let c_br = self.context_conv.forward(c, x);
        let y = self.conv1.forward(c, Var::concat(&[a_br, c_br], 1));
        y * c.p(self.gamma) + x
    }
}

/// Temporal attention layer (§2.6).
#[derive(Clone, Debug)]
pub struct TemporalAttention {
    f_key: ConvBn,
    f_value: Conv2d,
    f_out: Conv2d,
    fuse: Conv2d,
    dk: usize,
}

impl TemporalAttention {
    /// Registers a layer for `ch` channels (key channels `ch / 8`) under `name` (`…temp_attn`).
    pub fn new(b: &mut Builder, name: &str, ch: usize) -> Self {
        let dk = (ch / TEMPORAL_SCALE).max(1);
        TemporalAttention {
            f_key: ConvBn::new(b, &join(name, "f_key"), ch, dk),
            f_value: conv1x1(b, &join(name, "f_value"), ch, dk),
            f_out: conv1x1(b, &join(name, "f_out"), dk, ch),
            fuse: conv1x1(b, &join(name, "fuse_layer"), 2 * ch, ch),
            dk,
        }
    }

    /// `x` (B·3, C, h, w), views sample-major [0, −1, +1] → (out (B·3, C, h, w), the query of
    /// view 0 and the keys of views 1 and 2, from which [`TemporalQk::maps`] derives the attention
    /// maps on request).
    ///
    /// # Panics
    /// If the batch is not a multiple of 3.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> (Var<'t>, TemporalQk) {
        let s = x.shape();
        assert!(
            s[0].is_multiple_of(3),
            "temporal attention: batch {} is not a multiple of 3 views",
            s[0]
        );
        let (b, ch, h, w) = (s[0] / 3, s[1], s[2], s[3]);
        let n = h * w;
        let x5 = x.reshape(&[b, 3, ch, h, w]);
        let views: Vec<Var<'t>> = (0..3)
            .map(|i| x5.slice(1, i, i + 1).reshape(&[b, ch, h, w]))
            .collect();
        let scale = 1.0 / (self.dk as f32).sqrt();
        let mut outs = Vec::with_capacity(3);
        let mut view0 = TemporalQk {
            q: Tensor::zeros(&[0]),
            k: Vec::with_capacity(2),
            scale,
        };
        for i in 0..3 {
            // f_query is f_key: one conv + BN, invoked separately on the query and on each key
            // (in train mode each call normalises with its own statistics, §2.6 [QUIRK]).
            let q = self.f_key.forward(c, views[i]).reshape(&[b, self.dk, n]);
            if i == 0 {
                view0.q = q.to_tensor();
            }
            let mut m: Option<Var<'t>> = None;
            for j in (0..3).filter(|&j| j != i) {
                let k = self.f_key.forward(c, views[j]).reshape(&[b, self.dk, n]);
                let v = self.f_value.forward(c, views[j]).reshape(&[b, self.dk, n]);
                // context[c, n] = Σ_m V[c, m] A[n, m] with A = softmax_m(Σ_c Q[c, n] K[c, m] / √d_k):
                // the fused op (checked against the bmm → softmax → bmm composite) never stores
                // the N×N probabilities for the backward pass.
                let ctx = q
                    .transpose(1, 2)
                    .attention(k.transpose(1, 2), v.transpose(1, 2), scale)
                    .transpose(1, 2)
                    .reshape(&[b, self.dk, h, w]);
                let cj = self.f_out.forward(c, ctx);
                m = Some(match m {
                    Some(acc) => acc + cj,
                    None => cj,
                });
                if i == 0 {
                    view0.k.push(k.to_tensor());
                }
            }
            let mi = m.expect("two adjacent views");
            let out = views[i] + self.fuse.forward(c, Var::concat(&[views[i], mi], 1));
            outs.push(out.reshape(&[b, 1, ch, h, w]));
        }
        let out = Var::concat(&outs, 1).reshape(&s);
        (out, view0)
    }
}

/// The query of view 0 and the keys of views 1 and 2 (each (B, d, N)) of one temporal layer,
/// kept so that its attention maps can be derived when asked for: the maps are reported for
/// inspection and parity only, no loss reads them, so training never computes them.
#[derive(Clone, Debug)]
pub struct TemporalQk {
    q: Tensor,
    k: Vec<Tensor>,
    scale: f32,
}

impl TemporalQk {
    /// `[A(0→−1), A(0→+1)]` with `A = softmax_m(Q[:, n]·K[:, m]·scale)`, (B, 2, N, N).
    pub fn maps(&self) -> Tensor {
        let s = self.q.shape();
        let t = crate::autograd::Tape::no_grad();
        let maps: Vec<Var> = self
            .k
            .iter()
            .map(|k| {
                t.constant(self.q.clone())
                    .bmm_t(t.constant(k.clone()), true, false)
                    .scale(self.scale)
                    .softmax(2)
                    .reshape(&[s[0], 1, s[2], s[2]])
            })
            .collect();
        Var::concat(&maps, 1).to_tensor()
    }
}

/// Outputs of the spatial-temporal module.
#[derive(Clone, Debug)]
pub struct SpaTempOutputs<'t> {
    /// Fused features F (B·3, C, h, w).
    pub fused: Var<'t>,
    /// The spatial kernel A of view 0 of every sample (B, N, N) (identical for all blocks);
    /// `None` without spatial layers.
    pub spatial_attn: Option<Tensor>,
    /// Block 1's temporal query and keys, from which [`SpaTempOutputs::temporal_attn`] derives
    /// its maps; `None` without temporal layers.
    pub temporal_qk: Option<TemporalQk>,
}

impl SpaTempOutputs<'_> {
    /// Temporal attention of block 1: [A(0→−1), A(0→+1)] (B, 2, N, N), no gradient; `None`
    /// without temporal layers.
    pub fn temporal_attn(&self) -> Option<Tensor> {
        self.temporal_qk.as_ref().map(TemporalQk::maps)
    }
}

/// Which attention layers the depth network has (`train --attention`, spec §8.3; the module docs
/// give the reading of each).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Attention {
    /// No attention: the depth decoder reads the encoder features X; no reference decoder.
    None,
    /// Spatial attention only (geometry-guided by the reference depth), three blocks.
    Spatial,
    /// Temporal attention only (between the three views), three blocks; no reference decoder.
    Temporal,
    /// The published spatial-temporal module: three [spatial → temporal] blocks.
    #[default]
    SpatialTemporal,
}

impl Attention {
    /// Whether the blocks have a spatial layer (and the network therefore the reference decoder
    /// whose depth builds the spatial kernel).
    pub fn spatial(self) -> bool {
        matches!(self, Attention::Spatial | Attention::SpatialTemporal)
    }

    /// Whether the blocks have a temporal layer.
    pub fn temporal(self) -> bool {
        matches!(self, Attention::Temporal | Attention::SpatialTemporal)
    }
}

/// One block: a spatial layer, then a temporal layer; an ablation leaves one out.
#[derive(Clone, Debug)]
pub struct SpaTempBlock {
    /// `{b}.spatial_attn` (absent with [`Attention::Temporal`]).
    pub spatial: Option<SpatialAttention>,
    /// `{b}.temp_attn` (absent with [`Attention::Spatial`]).
    pub temporal: Option<TemporalAttention>,
}

/// Three [spatial → temporal] blocks (§2.7), or the layers an [`Attention`] ablation keeps.
#[derive(Clone, Debug)]
pub struct SpaTempModule {
    /// The blocks (none with [`Attention::None`]).
    pub blocks: Vec<SpaTempBlock>,
    /// Which layers the blocks have.
    pub attention: Attention,
}

/// Number of stacked blocks (a code fact, §2.7).
pub const SPA_TEMP_BLOCKS: usize = 3;

impl SpaTempModule {
    /// Registers the published module for `ch` channels (reference prefix `spa_temp/module`).
    pub fn new(b: &mut Builder, prefix: &str, ch: usize) -> Self {
        Self::with_attention(b, prefix, ch, Attention::SpatialTemporal)
    }

    /// Registers the layers `attention` keeps, under the published names (a block without its
    /// spatial layer still calls its temporal layer `{b}.temp_attn`).
    pub fn with_attention(b: &mut Builder, prefix: &str, ch: usize, attention: Attention) -> Self {
        let n_blocks = if attention == Attention::None {
            0
        } else {
            SPA_TEMP_BLOCKS
        };
        let blocks = (0..n_blocks)
            .map(|k| {
                let name = join(prefix, &k.to_string());
                SpaTempBlock {
                    spatial: attention
                        .spatial()
                        .then(|| SpatialAttention::new(b, &join(&name, "spatial_attn"), ch)),
                    temporal: attention
                        .temporal()
                        .then(|| TemporalAttention::new(b, &join(&name, "temp_attn"), ch)),
                }
            })
            .collect();
        SpaTempModule { blocks, attention }
    }

    /// `x` (B·3, C, h, w) and, when the blocks have spatial layers, the distance matrix
    /// (B·3, N, N) → fused features and maps. With [`Attention::None`], F = x.
    ///
    /// # Panics
    /// If the blocks have spatial layers and `dist` is `None`.
    #[track_caller]
    pub fn forward<'t>(
        &self,
        c: &Ctx<'t, '_>,
        x: Var<'t>,
        dist: Option<&Tensor>,
    ) -> SpaTempOutputs<'t> {
        let m = x.shape()[0];
        let b = m / 3;
        let kernel = self
            .blocks
            .iter()
            .find_map(|blk| blk.spatial.as_ref())
            .map(|sa| {
                let dist = dist.unwrap_or_else(|| {
                    panic!(
                        "spa_temp: attention {:?} has spatial layers but no distance matrix was given",
                        self.attention
                    )
                });
                spatial_kernel(dist, c.store.get(sa.sigma).data()[0])
            });
        let mut y = x;
        let mut temporal = None;
        for blk in &self.blocks {
            if let (Some(sa), Some((kernel, colsum))) = (blk.spatial.as_ref(), kernel.as_ref()) {
                y = sa.forward(c, y, kernel, colsum);
            }
            if let Some(ta) = blk.temporal.as_ref() {
                let (out, qk) = ta.forward(c, y);
                y = out;
                temporal.get_or_insert(qk);
            }
        }
        let spatial_attn = kernel.map(|(kernel, _)| {
            let n = kernel.shape()[1];
            let view0: Vec<usize> = (0..b).map(|i| 3 * i).collect();
            kernel.index_select(0, &view0).reshape(&[b, n, n])
        });
        SpaTempOutputs {
            fused: y,
            spatial_attn,
            temporal_qk: temporal,
        }
    }
}

/// Channel count helper for the published configuration scaled by `width`.
pub fn attention_channels(width: f64) -> usize {
    scaled(512, width)
}
