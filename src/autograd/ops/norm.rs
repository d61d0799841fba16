//! Batch normalisation over `(N, H, W)` per channel of an NCHW tensor (`BatchNorm2d`).
//!
//! | | |
//! |---|---|
//! | forward | `y = γ_c · (x − μ_c) / √(σ²_c + ε) + β_c` |
//! | train mode | `μ_c`, `σ²_c` = batch mean and **biased** variance over the `M = N·H·W` values of channel c; gradients flow through them |
//! | eval mode | `μ_c`, `σ²_c` = the running statistics (constants) |
//! | VJP train | `x̂ = (x−μ)·s`, `s = 1/√(σ²+ε)`: `dx += γ s (g − mean(g) − x̂ · mean(g·x̂))`, `dγ += Σ g x̂`, `dβ += Σ g` |
//! | VJP eval | `dx += γ s g`, `dγ += Σ g x̂`, `dβ += Σ g` |
//! | running stats | updated **outside the tape** by the caller: `r ← (1−m)·r + m·batch` with momentum m = 0.1 and the **unbiased** variance (`σ²·M/(M−1)`), see [`update_running_stats`] |
//! | PyTorch | `F.batch_norm(x, running_mean, running_var, γ, β, training, momentum=0.1, eps=1e-5)` |
//!
//! Channel sums are accumulated blockwise and combined in f64 in a fixed order (deterministic
//! whatever the thread count).
//!
//! **Synchronised (`SyncBatchNorm`)**: with a [`Collective`] over R ranks, each holding a shard
//! of the batch, `M = R·N·H·W` and every channel sum above is a sum over all shards: the forward
//! reduces `Σx` (then `Σ(x−μ)²` about the global μ) and the backward reduces `Σg·(x−μ)` and `Σg`
//! before forming `dx`, so the statistics and `dx` are those of the concatenated batch. `dγ` and
//! `dβ` stay the shard's own sums: they are parameter gradients, which data-parallel training
//! sums over the ranks afterwards anyway (each rank's cotangent is its own loss's, R × its share
//! of the mean loss, the same factor the gradient average divides out). PyTorch:
//! `nn.SyncBatchNorm`.

use rayon::prelude::*;

use std::rc::Rc;

use crate::autograd::Op;
use crate::autograd::collective::Collective;
use crate::tensor::Tensor;
use crate::tensor::kernels::norm as k;
use crate::tensor::kernels::reduce;

/// Whether batch norm uses batch statistics (training) or the running statistics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BnMode {
    /// Batch statistics (biased variance), gradients through them.
    Train,
    /// Running statistics.
    Eval,
}

/// The statistics of one training-mode batch, for updating the running statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct BnBatchStats {
    /// Per-channel batch mean.
    pub mean: Vec<f32>,
    /// Per-channel **unbiased** batch variance (`Σ(x−μ)² / (M−1)`).
    pub var_unbiased: Vec<f32>,
}

/// `running ← (1 − momentum)·running + momentum·batch` for mean and (unbiased) variance, as
/// PyTorch's `BatchNorm2d` does in training mode (momentum 0.1 there).
///
/// # Panics
/// If the lengths differ.
#[track_caller]
pub fn update_running_stats(
    running_mean: &mut Tensor,
    running_var: &mut Tensor,
    stats: &BnBatchStats,
    momentum: f32,
) {
    assert!(
        running_mean.numel() == stats.mean.len() && running_var.numel() == stats.var_unbiased.len(),
        "update_running_stats: running stats {:?}/{:?} do not match {} channels",
        running_mean.shape(),
        running_var.shape(),
        stats.mean.len()
    );
    for (r, &b) in running_mean.data_mut().iter_mut().zip(&stats.mean) {
        *r = (1.0 - momentum) * *r + momentum * b;
    }
    for (r, &b) in running_var.data_mut().iter_mut().zip(&stats.var_unbiased) {
        *r = (1.0 - momentum) * *r + momentum * b;
    }
}

/// (N, C, H·W) of an NCHW shape.
///
/// # Panics
/// If the shape is not 4-D.
#[track_caller]
fn dims(s: &[usize], what: &str) -> (usize, usize, usize) {
    assert!(
        s.len() == 4,
        "{what}: expected an [N,C,H,W] input, got {s:?}"
    );
    (s[0], s[1], s[2] * s[3])
}

/// Per-channel batch mean and biased variance (f64).
///
/// # Panics
/// If the tensor is not 4-D.
pub fn batch_stats(x: &Tensor) -> (Vec<f64>, Vec<f64>) {
    let (n, c, p) = dims(x.shape(), "batch_norm");
    let d = x.data();
    let m = (n * p) as f64;
    let one = |ch: usize| {
        let mean = (0..n)
            .map(|b| reduce::sum(&d[(b * c + ch) * p..][..p]) as f64)
            .sum::<f64>()
            / m;
        let var = (0..n)
            .map(|b| k::sq_dev(&d[(b * c + ch) * p..][..p], mean as f32))
            .sum::<f64>()
            / m;
        (mean, var)
    };
    let st: Vec<(f64, f64)> = if x.numel() >= 1 << 15 {
        (0..c).into_par_iter().map(one).collect()
    } else {
        (0..c).map(one).collect()
    };
    st.into_iter().unzip()
}

/// As [`batch_stats`] over the batch made of every rank's shard `x` (all shards the same shape).
///
/// # Panics
/// If the tensor is not 4-D.
pub fn batch_stats_synced(x: &Tensor, sync: &dyn Collective) -> (Vec<f64>, Vec<f64>) {
    let (n, c, p) = dims(x.shape(), "batch_norm");
    let d = x.data();
    let m = (n * p * sync.size()) as f64;
    let sums = |f: &(dyn Fn(usize) -> f64 + Sync)| -> Vec<f64> {
        if x.numel() >= 1 << 15 {
            (0..c).into_par_iter().map(f).collect()
        } else {
            (0..c).map(f).collect()
        }
    };
    let mut mean = sums(&|ch| {
        (0..n)
            .map(|b| reduce::sum(&d[(b * c + ch) * p..][..p]) as f64)
            .sum::<f64>()
    });
    sync.sum_f64(&mut mean);
    mean.iter_mut().for_each(|v| *v /= m);
    let mut var = sums(&|ch| {
        (0..n)
            .map(|b| k::sq_dev(&d[(b * c + ch) * p..][..p], mean[ch] as f32))
            .sum::<f64>()
    });
    sync.sum_f64(&mut var);
    var.iter_mut().for_each(|v| *v /= m);
    (mean, var)
}

/// The batch-norm op; inputs `[x, γ, β]`. Holds the statistics it normalises with.
pub struct BatchNorm {
    /// Train (statistics are the batch's, gradients flow through them) or eval.
    pub mode: BnMode,
    /// Train mode over a batch sharded across ranks: the backward's channel sums are reduced
    /// over them (the statistics already were, by [`batch_stats_synced`]).
    pub sync: Option<Rc<dyn Collective>>,
    /// Per-channel mean used.
    pub mean: Vec<f32>,
    /// Per-channel `1/√(σ² + ε)` used.
    pub inv_std: Vec<f32>,
}

impl BatchNorm {
    #[track_caller]
    fn check(&self, x: &[&Tensor]) -> (usize, usize, usize) {
        let (n, c, p) = dims(x[0].shape(), self.name());
        assert!(
            x[1].numel() == c && x[2].numel() == c,
            "{}: input {:?} has {c} channels but γ is {:?} and β is {:?}",
            self.name(),
            x[0].shape(),
            x[1].shape(),
            x[2].shape()
        );
        (n, c, p)
    }
}

impl Op for BatchNorm {
    fn name(&self) -> &'static str {
        match self.mode {
            BnMode::Train => "batch_norm_train",
            BnMode::Eval => "batch_norm_eval",
        }
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (_, c, p) = self.check(x);
        let (gam, bet) = (x[1].data(), x[2].data());
        let mut y = vec![0.0f32; x[0].numel()];
        let xd = x[0].data();
        let f = |(i, yp): (usize, &mut [f32])| {
            let ch = i % c;
            let a = gam[ch] * self.inv_std[ch];
            k::norm(&xd[i * p..(i + 1) * p], yp, self.mean[ch], a, bet[ch]);
        };
        if y.len() >= 1 << 15 {
            y.par_chunks_mut(p.max(1)).enumerate().for_each(f);
        } else {
            y.chunks_mut(p.max(1)).enumerate().for_each(f);
        }
        Tensor::from_vec(x[0].shape(), y)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let (n, c, p) = self.check(x);
        let (xd, gd, gam) = (x[0].data(), g.data(), x[1].data());
        // Per channel: (Σ g·(x−μ), Σ g).
        let mean = &self.mean;
        let one = |ch: usize| {
            (0..n).fold((0.0f64, 0.0f64), |(s, t), b| {
                let r = (b * c + ch) * p..(b * c + ch + 1) * p;
                let (u, v) = k::dot_dev(&gd[r.clone()], &xd[r], mean[ch]);
                (s + u, t + v)
            })
        };
        let sums: Vec<(f64, f64)> = if xd.len() >= 1 << 15 {
            (0..c).into_par_iter().map(one).collect()
        } else {
            (0..c).map(one).collect()
        };
        // dx needs the global batch's sums; dγ and dβ keep the shard's (see the module doc).
        let (global, ranks) = match self.sync.as_deref() {
            Some(sync) => {
                let mut flat: Vec<f64> = sums.iter().flat_map(|&(u, v)| [u, v]).collect();
                sync.sum_f64(&mut flat);
                let g: Vec<(f64, f64)> = flat.chunks_exact(2).map(|p| (p[0], p[1])).collect();
                (Some(g), sync.size())
            }
            None => (None, 1),
        };
        let global = global.as_deref().unwrap_or(&sums);
        let (dxs, rest) = dx.split_at_mut(1);
        let (dgs, dbs) = rest.split_at_mut(1);
        if let Some(dg) = dgs[0].as_deref_mut() {
            for (ch, d) in dg.data_mut().iter_mut().enumerate() {
                *d += (sums[ch].0 * self.inv_std[ch] as f64) as f32;
            }
        }
        if let Some(db) = dbs[0].as_deref_mut() {
            for (ch, d) in db.data_mut().iter_mut().enumerate() {
                *d += sums[ch].1 as f32;
            }
        }
        if let Some(dxt) = dxs[0].as_deref_mut() {
            let m = (n * p * ranks) as f64;
            let coef: Vec<[f32; 4]> = (0..c)
                .map(|ch| {
                    let s = self.inv_std[ch] as f64;
                    let a = (gam[ch] as f64 * s) as f32;
                    match self.mode {
                        BnMode::Train => [
                            self.mean[ch],
                            a,
                            (global[ch].1 / m) as f32,
                            (global[ch].0 * s * s / m) as f32,
                        ],
                        BnMode::Eval => [self.mean[ch], a, 0.0, 0.0],
                    }
                })
                .collect();
            let f = |(i, d): (usize, &mut [f32])| {
                let r = i * p..(i + 1) * p;
                k::norm_back(d, &gd[r.clone()], &xd[r], coef[i % c]);
            };
            if xd.len() >= 1 << 15 {
                dxt.data_mut()
                    .par_chunks_mut(p.max(1))
                    .enumerate()
                    .for_each(f);
            } else {
                dxt.data_mut().chunks_mut(p.max(1)).enumerate().for_each(f);
            }
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
}

/// Reference batch norm on flat NCHW data `[n, c, p]` (p = H·W), generic over the float type.
/// `running = Some((mean, var))` is eval mode; `None` is train mode (biased batch variance).
pub fn reference<F: num_traits::Float>(
    x: &[F],
    (n, c, p): (usize, usize, usize),
    gamma: &[F],
    beta: &[F],
    running: Option<(&[F], &[F])>,
    eps: F,
) -> Vec<F> {
    let mut y = vec![F::zero(); x.len()];
    let m = F::from(n * p).unwrap();
    for ch in 0..c {
        let idx = |b: usize, i: usize| (b * c + ch) * p + i;
        let (mean, var) = match running {
            Some((rm, rv)) => (rm[ch], rv[ch]),
            None => {
                let mut s = F::zero();
                for b in 0..n {
                    for i in 0..p {
                        s = s + x[idx(b, i)];
                    }
                }
                let mean = s / m;
                let mut v = F::zero();
                for b in 0..n {
                    for i in 0..p {
                        let d = x[idx(b, i)] - mean;
                        v = v + d * d;
                    }
                }
                (mean, v / m)
            }
        };
        for b in 0..n {
            for i in 0..p {
                y[idx(b, i)] = gamma[ch] * (x[idx(b, i)] - mean) / (var + eps).sqrt() + beta[ch];
            }
        }
    }
    y
}
