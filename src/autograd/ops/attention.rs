//! Attention ops: fused softmax attention (the temporal attention of spec §2.6) and the fused
//! spatial-attention aggregation (spec §2.5.2), plus the non-differentiable helpers that build the
//! spatial kernel (pairwise 3-D distances, spec §2.5.1).
//!
//! | op | forward | VJP (`+=`) | PyTorch |
//! |---|---|---|---|
//! | attention | `O = softmax(s·Q Kᵀ, keys) V`; q `[B,Nq,d]`, k `[B,Nk,d]`, v `[B,Nk,dv]` → `[B,Nq,dv]` | `dV = Pᵀ G`, `dS = P ⊙ (G Vᵀ − rowsum(G ⊙ O))`, `dQ = s·dS K`, `dK = s·dSᵀ Q` | `F.scaled_dot_product_attention(q, k, v, scale=s)` = `torch.softmax(q @ k.mT * s, dim=-1) @ v` |
//! | spatial_aggregate | `Z[b,c,j] = Σ_i V[b,c,i]·A[b,i,j] / Σ_i A[b,i,j]`, `A = exp(−dist/(2σ))`; v `[B,C,N]`, dist `[B,N,N]` (constant) → `[B,C,N]` | `dV[b,c,i] = Σ_j G[b,c,j]·A[b,i,j] / colsum_j`; nothing to `dist` or σ | `A = torch.exp(-dist / (2*sigma)); torch.bmm(v, A) / A.sum(dim=1, keepdim=True)` |
//!
//! No kinks: both are smooth everywhere. Conventions chosen (spec §2.5–2.6):
//! * attention normalises over the **last axis (keys)**: row `i` of `P` is query `i`'s
//!   distribution over key positions. The temporal layer's keys come out of the 1×1 conv as
//!   `[B,d,N]` (spec §2.6 step 2); pass them transposed (`k.transpose(1, 2)`), and reshape the
//!   `[B,N,dv]` result as the spec says. Key and query may be the same Var (the shared `f_key`):
//!   the engine adds both gradient contributions.
//! * spatial_aggregate normalises by the **column sum** (over source positions `i`, axis 1 of
//!   `A`), i.e. output position `j` is a weighted mean of `V[:, i]` with weights `A[i, j]`; the
//!   kernel is *not* assumed symmetric. `dist` and σ are detached / fixed (σ = 0.25 is a
//!   non-trainable parameter in the reference, spec §5.12): [`Var::spatial_aggregate`] panics if
//!   `dist` requires a gradient, and σ is a plain `f32`. The learnable γ of the layer is outside
//!   this op (`γ·Y + X`, an ordinary `mul`/`add`).
//!
//! Both are built first from checked primitives ([`attention_composite`],
//! [`spatial_aggregate_composite`]); `tests/attention.rs` checks the fused values and gradients
//! against those compositions, and `tests/gradcheck/attention.rs` checks them against the f64
//! references below.

use num_traits::Float;

use crate::autograd::{Op, Var};
use crate::tensor::Tensor;
use crate::tensor::kernels::attention as ka;
use crate::tensor::kernels::attention::{AttnDims, AttnGrads};
use crate::tensor::kernels::elementwise::exp_f32;

/// Checks attention shapes and returns the sizes.
#[track_caller]
fn attn_dims(q: &[usize], k: &[usize], v: &[usize]) -> AttnDims {
    assert!(
        q.len() == 3 && k.len() == 3 && v.len() == 3,
        "attention: expected 3-D q [B,Nq,d], k [B,Nk,d], v [B,Nk,dv], got q {q:?}, k {k:?}, v {v:?}"
    );
    assert!(
        q[0] == k[0] && k[0] == v[0],
        "attention: batch sizes differ: q {q:?}, k {k:?}, v {v:?}"
    );
    assert_eq!(
        q[2], k[2],
        "attention: query width {} differs from key width {}: q {q:?}, k {k:?}",
        q[2], k[2]
    );
    assert_eq!(
        k[1], v[1],
        "attention: {} keys but {} values: k {k:?}, v {v:?}",
        k[1], v[1]
    );
    assert!(
        k[1] > 0,
        "attention: no keys (softmax over an empty axis): k {k:?}"
    );
    AttnDims {
        batch: q[0],
        nq: q[1],
        nk: k[1],
        d: q[2],
        dv: v[2],
    }
}

/// Checks spatial-aggregation shapes and returns `(B, C, N)`.
#[track_caller]
fn spatial_dims(v: &[usize], dist: &[usize]) -> (usize, usize, usize) {
    assert!(
        v.len() == 3 && dist.len() == 3,
        "spatial_aggregate: expected v [B,C,N] and dist [B,N,N], got v {v:?}, dist {dist:?}"
    );
    assert!(
        dist[0] == v[0] && dist[1] == v[2] && dist[2] == v[2],
        "spatial_aggregate: dist {dist:?} is not [B,N,N] for v {v:?}"
    );
    (v[0], v[1], v[2])
}

/// Fused `softmax(scale·Q Kᵀ) V` (see the module table). Keeps the row log-sum-exp for backward.
pub struct Attention {
    /// Score scale (`1/√d` for standard attention; 1/8 in the temporal layer).
    pub scale: f32,
    lse: Vec<f32>,
}

impl Attention {
    /// The op with score scale `scale`.
    pub fn new(scale: f32) -> Self {
        Attention {
            scale,
            lse: Vec::new(),
        }
    }
}

impl Op for Attention {
    fn name(&self) -> &'static str {
        "attention"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let dims = attn_dims(x[0].shape(), x[1].shape(), x[2].shape());
        let (out, lse) =
            ka::attention_forward(x[0].data(), x[1].data(), x[2].data(), dims, self.scale);
        self.lse = lse;
        Tensor::from_vec(&[dims.batch, dims.nq, dims.dv], out)
    }
    fn backward(&self, x: &[&Tensor], y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let dims = attn_dims(x[0].shape(), x[1].shape(), x[2].shape());
        let (dq, rest) = dx.split_at_mut(1);
        let (dk, dv) = rest.split_at_mut(1);
        let grads = AttnGrads {
            dq: dq[0].as_deref_mut().map(|t| t.data_mut()),
            dk: dk[0].as_deref_mut().map(|t| t.data_mut()),
            dv: dv[0].as_deref_mut().map(|t| t.data_mut()),
        };
        ka::attention_backward(
            x[0].data(),
            x[1].data(),
            x[2].data(),
            y.data(),
            &self.lse,
            g.data(),
            dims,
            self.scale,
            grads,
        );
    }
}

/// Fused spatial aggregation `V·A / colsum(A)`, `A = exp(−dist/(2σ))` (see the module table).
/// Keeps the column sums for backward; gradient to `V` only.
pub struct SpatialAggregate {
    /// Kernel width σ (0.25 in the reference ⇒ `A = exp(−2·dist)`).
    pub sigma: f32,
    colsum: Vec<f32>,
}

impl SpatialAggregate {
    /// The op with kernel width `sigma`.
    pub fn new(sigma: f32) -> Self {
        SpatialAggregate {
            sigma,
            colsum: Vec::new(),
        }
    }
}

impl Op for SpatialAggregate {
    fn name(&self) -> &'static str {
        "spatial_aggregate"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (b, c, n) = spatial_dims(x[0].shape(), x[1].shape());
        let (z, colsum) =
            ka::spatial_aggregate_forward(x[0].data(), x[1].data(), b, c, n, self.sigma);
        self.colsum = colsum;
        Tensor::from_vec(&[b, c, n], z)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        // dx[1] (dist) is never Some: `Var::spatial_aggregate` refuses a dist that needs a gradient.
        let Some(dv) = dx[0].as_deref_mut() else {
            return;
        };
        let (b, c, n) = spatial_dims(x[0].shape(), x[1].shape());
        ka::spatial_aggregate_backward(
            x[1].data(),
            &self.colsum,
            g.data(),
            dv.data_mut(),
            b,
            c,
            n,
            self.sigma,
        );
    }
}

impl<'t> Var<'t> {
    /// Fused softmax attention, `self` being the queries: `softmax(scale·Q Kᵀ, over keys) · V`,
    /// with q `[B,Nq,d]`, `k` `[B,Nk,d]`, `v` `[B,Nk,dv]` → `[B,Nq,dv]`. PyTorch:
    /// `F.scaled_dot_product_attention(q, k, v, scale=scale)`, i.e.
    /// `torch.softmax(q @ k.transpose(-2, -1) * scale, dim=-1) @ v`. Backward recomputes the
    /// probabilities strip by strip from the stored row log-sum-exp (never the whole `Nq×Nk`).
    ///
    /// # Panics
    /// If the operands are not 3-D, batch sizes differ, q and k widths differ, k and v have
    /// different numbers of rows, or there are no keys.
    #[track_caller]
    pub fn attention(&self, k: Var<'t>, v: Var<'t>, scale: f32) -> Var<'t> {
        attn_dims(&self.shape(), &k.shape(), &v.shape());
        self.apply(Box::new(Attention::new(scale)), &[k, v])
    }

    /// Fused spatial-attention aggregation, `self` being the values `V [B,C,N]`:
    /// `Z[b,c,j] = Σ_i V[b,c,i]·A[b,i,j] / Σ_i A[b,i,j]` with `A = exp(−dist/(2σ))` and the
    /// constant distance matrix `dist [B,N,N]` (spec §2.5). PyTorch:
    /// `A = torch.exp(-dist / (2 * sigma)); torch.bmm(v, A) / A.sum(dim=1, keepdim=True)`.
    /// The gradient flows to `V` only; the kernel matrix is recomputed in blocks, never stored.
    ///
    /// # Panics
    /// If `self` is not `[B,C,N]`, `dist` is not `[B,N,N]`, or `dist` requires a gradient (the
    /// spec detaches it: pass `dist.detach()` or a constant).
    #[track_caller]
    pub fn spatial_aggregate(&self, dist: Var<'t>, sigma: f32) -> Var<'t> {
        spatial_dims(&self.shape(), &dist.shape());
        assert!(
            !dist.requires_grad(),
            "spatial_aggregate: dist {:?} requires a gradient, but the distance matrix is detached (spec §2.5.1, §5.12); pass dist.detach()",
            dist.shape()
        );
        self.apply(Box::new(SpatialAggregate::new(sigma)), &[dist])
    }
}

/// Softmax attention composed from checked primitives (`bmm_t`, `affine`, `softmax`, `bmm`):
/// the definition [`Var::attention`] is tested against. Materialises the `[B,Nq,Nk]` scores.
///
/// # Panics
/// As [`Var::attention`].
#[track_caller]
pub fn attention_composite<'t>(q: Var<'t>, k: Var<'t>, v: Var<'t>, scale: f32) -> Var<'t> {
    attn_dims(&q.shape(), &k.shape(), &v.shape());
    q.bmm_t(k, false, true).scale(scale).softmax(2).bmm(v)
}

/// Spatial aggregation composed from checked primitives (`affine`, `exp`, `sum_axes`, `bmm`,
/// `div`): the definition [`Var::spatial_aggregate`] is tested against. Materialises `A`.
///
/// # Panics
/// As [`Var::spatial_aggregate`].
#[track_caller]
pub fn spatial_aggregate_composite<'t>(v: Var<'t>, dist: Var<'t>, sigma: f32) -> Var<'t> {
    spatial_dims(&v.shape(), &dist.shape());
    let a = dist.scale(ka::spatial_factor(sigma)).exp();
    let colsum = a.sum_axes(&[1], true);
    v.bmm(a).div(colsum)
}

/// Pairwise Euclidean distances (non-differentiable): `points [B, D, N]` with `D ≥ 3` (the
/// `[B,4,N]` homogeneous output of back-projection works as is; only the first three rows are
/// read) → `[B, N, N]`, `out[b,i,j] = ‖P_i − P_j‖₂`. Computed, like the reference (spec §2.5.1),
/// as the explicit norm of the difference — not `‖a‖² + ‖b‖² − 2a·b`, which loses the small
/// distances to cancellation — so the result is exactly symmetric with an exact zero diagonal;
/// no clamp or epsilon is involved. At N = 1920 this is ~1 ms per view.
///
/// # Panics
/// If `points` is not 3-D with at least 3 rows.
#[track_caller]
pub fn pairwise_distance(points: &Tensor) -> Tensor {
    let s = points.shape();
    assert!(
        s.len() == 3 && s[1] >= 3,
        "pairwise_distance: expected points [B, D ≥ 3, N], got {s:?}"
    );
    let out = ka::pairwise_distance(points.data(), s[0], s[1], s[2]);
    Tensor::from_vec(&[s[0], s[2], s[2]], out)
}

/// The raw spatial kernel `A = exp(−dist/(2σ))` (non-differentiable; the map the spatial layer
/// returns, spec §2.5.2 "returned map"), with the same `exp` and rounding as the ops.
pub fn spatial_kernel(dist: &Tensor, sigma: f32) -> Tensor {
    let a = ka::spatial_factor(sigma);
    dist.map(|d| exp_f32(d * a))
}

/// Reference attention, generic over the float type: plain loops over one
/// `softmax(scale·q kᵀ) v` per batch item (max-subtracted softmax over keys).
#[allow(clippy::too_many_arguments)]
pub fn attention_reference<F: Float>(
    q: &[F],
    k: &[F],
    v: &[F],
    batch: usize,
    nq: usize,
    nk: usize,
    d: usize,
    dv: usize,
    scale: f64,
) -> Vec<F> {
    let s = F::from(scale).unwrap();
    let mut out = vec![F::zero(); batch * nq * dv];
    let mut p = vec![F::zero(); nk];
    for b in 0..batch {
        for i in 0..nq {
            for (j, pj) in p.iter_mut().enumerate() {
                let mut acc = F::zero();
                for t in 0..d {
                    acc = acc + q[(b * nq + i) * d + t] * k[(b * nk + j) * d + t];
                }
                *pj = acc * s;
            }
            let m = p.iter().fold(F::neg_infinity(), |m, &x| m.max(x));
            let mut sum = F::zero();
            for pj in p.iter_mut() {
                *pj = (*pj - m).exp();
                sum = sum + *pj;
            }
            for c in 0..dv {
                let mut acc = F::zero();
                for (j, &pj) in p.iter().enumerate() {
                    acc = acc + pj * v[(b * nk + j) * dv + c];
                }
                out[(b * nq + i) * dv + c] = acc / sum;
            }
        }
    }
    out
}

/// Reference spatial aggregation, generic over the float type:
/// `z[b,c,j] = Σ_i v[b,c,i]·exp(−dist[b,i,j]/(2σ)) / Σ_i exp(−dist[b,i,j]/(2σ))`.
pub fn spatial_aggregate_reference<F: Float>(
    v: &[F],
    dist: &[F],
    batch: usize,
    c: usize,
    n: usize,
    sigma: f64,
) -> Vec<F> {
    let two_sigma = F::from(2.0 * sigma).unwrap();
    let mut z = vec![F::zero(); batch * c * n];
    for b in 0..batch {
        for j in 0..n {
            let a: Vec<F> = (0..n)
                .map(|i| (-dist[(b * n + i) * n + j] / two_sigma).exp())
                .collect();
            let col = a.iter().fold(F::zero(), |s, &x| s + x);
            for ch in 0..c {
                let mut acc = F::zero();
                for (i, &ai) in a.iter().enumerate() {
                    acc = acc + v[(b * c + ch) * n + i] * ai;
                }
                z[(b * c + ch) * n + j] = acc / col;
            }
        }
    }
    z
}

/// Reference pairwise distances of `points [B, D, N]` (first three rows), generic over the float type.
pub fn pairwise_distance_reference<F: Float>(
    points: &[F],
    batch: usize,
    dims: usize,
    n: usize,
) -> Vec<F> {
    let mut out = vec![F::zero(); batch * n * n];
    for b in 0..batch {
        let at = |r: usize, i: usize| points[(b * dims + r) * n + i];
        for i in 0..n {
            for j in 0..n {
                let mut s = F::zero();
                for r in 0..3 {
                    let dlt = at(r, i) - at(r, j);
                    s = s + dlt * dlt;
                }
                out[(b * n + i) * n + j] = s.sqrt();
            }
        }
    }
    out
}
