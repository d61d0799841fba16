//! Minimum reprojection over the sources, the identity reprojection with its tie-breaking noise,
//! Monodepth2's auto-mask and the masked-mean photometric loss (spec §5.4, §5.5).

use crate::autograd::Var;
use crate::tensor::kernels::reduce as rk;
use crate::tensor::{Rng, Tensor};

use super::photometric::photometric_error;

/// Standard deviation of the identity reprojection's tie-breaking noise (`torch.randn · 1e-5`).
pub const IDENTITY_NOISE_STD: f32 = 1e-5;

/// Added to the auto-mask's pixel count before dividing (§5.5).
pub const MASKED_MEAN_EPS: f32 = 1e-7;

/// Per-pixel minimum over the sources' error maps, each (B,1,H,W) → (B,1,H,W)
/// (`torch.min(torch.cat(errors, 1), dim=1, keepdim=True)`). The gradient goes to the arg-min
/// source only, the first one on a tie (the reference's order is f = −1, +1; its duplicated
/// entries under `use_geo` change nothing, §5.4 [QUIRK]).
///
/// # Panics
/// If `errors` is empty or the shapes differ off the channel axis.
#[track_caller]
pub fn min_over_sources<'t>(errors: &[Var<'t>]) -> Var<'t> {
    assert!(!errors.is_empty(), "min_over_sources: no error maps");
    if errors.len() == 1 {
        return errors[0];
    }
    Var::concat(errors, 1).min_axis(1, true).0
}

/// The same minimum on plain tensors (identity reprojection: images only, no gradient).
///
/// # Panics
/// If `errors` is empty or the shapes differ.
#[track_caller]
pub fn min_over_sources_tensor(errors: &[&Tensor]) -> Tensor {
    assert!(!errors.is_empty(), "min_over_sources_tensor: no error maps");
    let mut out = errors[0].clone();
    for e in &errors[1..] {
        assert_eq!(
            e.shape(),
            out.shape(),
            "min_over_sources_tensor: shapes {:?} and {:?} differ",
            e.shape(),
            out.shape()
        );
        for (o, &v) in out.data_mut().iter_mut().zip(e.data()) {
            // torch.min along a dim: strictly smaller wins, NaN propagates.
            if v < *o || v.is_nan() && !o.is_nan() {
                *o = v;
            }
        }
    }
    out
}

/// E_id before its tie noise: the per-pixel minimum over the sources of `E_pe(I_f, I_0)`, with
/// `color` the frames [0, −1, +1] as tape constants (B,3,H,W). It depends on the images only, so
/// the objectives compute it once for all scales; no gradient.
///
/// # Panics
/// If `color` has fewer than two frames or their shapes differ.
#[track_caller]
pub fn identity_reprojection(color: &[Var<'_>]) -> Tensor {
    assert!(
        color.len() >= 2,
        "identity_reprojection: {} frames, need the target and at least one source",
        color.len()
    );
    let identity: Vec<Tensor> = color[1..]
        .iter()
        .map(|&c| photometric_error(c, color[0]).to_tensor())
        .collect();
    min_over_sources_tensor(&identity.iter().collect::<Vec<_>>())
}

/// How the identity reprojection's ties are broken.
#[derive(Debug)]
pub enum TieNoise<'a> {
    /// No noise: an exact tie E_rep == E_id selects the reprojection (mask 1). Used by the parity
    /// vectors, whose generator replaced `torch.randn` by zeros, and by tests.
    Off,
    /// `1e-5 · n`, n ~ N(0, 1) i.i.d. per pixel drawn from this generator (the reference).
    Seeded(&'a mut Rng),
    /// Rank `rank`'s slice of the [`TieNoise::Seeded`] draw for a global batch of `ranks` equal
    /// shards (data-parallel training): every call draws the whole batch's noise and keeps the
    /// shard's, so the ranks together add exactly the noise one process would at the global batch.
    SeededShard {
        /// The generator of the global batch's noise (the same on every rank).
        rng: &'a mut Rng,
        /// This rank.
        rank: usize,
        /// Number of ranks (shards).
        ranks: usize,
    },
}

/// `identity + 1e-5 · N(0, 1)` per pixel (or `identity` unchanged with [`TieNoise::Off`]).
/// The noise is rounded to f32 before the addition, as `torch.randn(...) * 0.00001` is. A seeded
/// generator advances by one draw per pixel, so calls for successive scales get fresh noise.
pub fn add_tie_noise(identity: &Tensor, noise: &mut TieNoise<'_>) -> Tensor {
    match noise {
        TieNoise::Off => identity.clone(),
        TieNoise::Seeded(rng) => {
            let mut out = identity.clone();
            for v in out.data_mut() {
                let n = rng.normal() as f32 * IDENTITY_NOISE_STD;
                *v += n;
            }
            out
        }
        TieNoise::SeededShard { rng, rank, ranks } => {
            let mut out = identity.clone();
            let n = out.numel() as u64;
            rng.skip_normals(*rank as u64 * n);
            for v in out.data_mut() {
                *v += rng.normal() as f32 * IDENTITY_NOISE_STD;
            }
            rng.skip_normals((*ranks - *rank - 1) as u64 * n);
            out
        }
    }
}

/// Monodepth2's auto-mask (`compute_auto_masks`): 1 where the reprojection error is the arg-min of
/// {E_rep, E_id} — i.e. E_rep ≤ E_id, ties → 1 — else 0. NaNs follow `torch.argmin`, which treats
/// NaN as the minimum: a NaN E_rep gives 1, a NaN E_id (with a finite E_rep) gives 0. Detached.
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn auto_mask(reprojection: &Tensor, identity: &Tensor) -> Tensor {
    assert_eq!(
        reprojection.shape(),
        identity.shape(),
        "auto_mask: reprojection {:?} and identity {:?} differ",
        reprojection.shape(),
        identity.shape()
    );
    let data = reprojection
        .data()
        .iter()
        .zip(identity.data())
        .map(|(&r, &i)| {
            let one = r.is_nan() || (!i.is_nan() && r <= i);
            if one { 1.0 } else { 0.0 }
        })
        .collect();
    Tensor::from_vec(reprojection.shape(), data)
}

/// Logical and of two 0/1 masks, 1.0 where both are nonzero (`a & b`; e.g. M_auto · M_m).
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn mask_and(a: &Tensor, b: &Tensor) -> Tensor {
    assert_eq!(
        a.shape(),
        b.shape(),
        "mask_and: shapes {:?} and {:?} differ",
        a.shape(),
        b.shape()
    );
    let d = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| if x != 0.0 && y != 0.0 { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(a.shape(), d)
}

/// Monodepth2's photometric term (§5.5 [CODE≠MONODEPTH2]): the mean over **all** pixels of
/// `min(E_id, E_rep)` as the auto-mask decided it — `reprojection` where `mask` is nonzero, the
/// constant `identity` elsewhere (no gradient there). TC-Depth takes the [`masked_mean`] instead.
///
/// # Panics
/// If the three shapes differ.
#[track_caller]
pub fn identity_masked_mean<'t>(
    reprojection: Var<'t>,
    identity: &Tensor,
    mask: &Tensor,
) -> Var<'t> {
    let id = reprojection.tape().constant(identity.clone());
    Var::where_(mask, reprojection, id).mean()
}

/// `Σ(x · mask) / (Σ mask + 1e-7)` over all elements (§5.5's masked mean; the mask is constant).
///
/// # Panics
/// If `mask` does not broadcast to `x`.
#[track_caller]
pub fn masked_mean<'t>(x: Var<'t>, mask: &Tensor) -> Var<'t> {
    let denom = rk::sum(mask.data()) + MASKED_MEAN_EPS;
    let d = x.tape().constant(Tensor::scalar(denom));
    x.mask_mul(mask).sum().div(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autograd::Tape;

    #[test]
    fn auto_mask_ties_and_nans() {
        let r = Tensor::from_vec(&[5], vec![0.1, 0.2, 0.3, f32::NAN, 0.4]);
        let i = Tensor::from_vec(&[5], vec![0.2, 0.2, 0.1, 0.5, f32::NAN]);
        assert_eq!(auto_mask(&r, &i).data(), &[1.0, 1.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn seeded_noise_is_tiny_and_repeatable() {
        let id = Tensor::full(&[1, 1, 4, 4], 0.5);
        let a = add_tie_noise(&id, &mut TieNoise::Seeded(&mut Rng::new(3)));
        let b = add_tie_noise(&id, &mut TieNoise::Seeded(&mut Rng::new(3)));
        assert_eq!(a, b);
        assert!(a.max_abs_diff(&id) < 1e-4 && a != id);
        assert_eq!(add_tie_noise(&id, &mut TieNoise::Off), id);
    }

    #[test]
    fn sharded_tie_noise_is_the_whole_batch_draw_split_by_rank() {
        let (whole, part) = (Tensor::zeros(&[4, 1, 2, 3]), Tensor::zeros(&[2, 1, 2, 3]));
        let mut r = Rng::new(5);
        // Two calls: successive scales draw successive noise, sharded or not.
        let a = [0, 1].map(|_| add_tie_noise(&whole, &mut TieNoise::Seeded(&mut r)));
        let shards: Vec<[Tensor; 2]> = (0..2)
            .map(|rank| {
                let mut r = Rng::new(5);
                [0, 1].map(|_| {
                    let mut n = TieNoise::SeededShard {
                        rng: &mut r,
                        rank,
                        ranks: 2,
                    };
                    add_tie_noise(&part, &mut n)
                })
            })
            .collect();
        for s in 0..2 {
            assert_eq!(Tensor::concat(&[&shards[0][s], &shards[1][s]], 0), a[s]);
        }
    }

    #[test]
    fn min_over_sources_routes_gradient_to_first_minimum() {
        let tape = Tape::new();
        let a = tape.leaf(Tensor::from_vec(&[1, 1, 1, 3], vec![1.0, 2.0, 3.0]));
        let b = tape.leaf(Tensor::from_vec(&[1, 1, 1, 3], vec![1.0, 1.0, 4.0]));
        let m = min_over_sources(&[a, b]);
        assert_eq!(m.to_tensor().data(), &[1.0, 1.0, 3.0]);
        let g = tape.backward(m.sum());
        assert_eq!(g.get(a).unwrap().data(), &[1.0, 0.0, 1.0]);
        assert_eq!(g.get(b).unwrap().data(), &[0.0, 1.0, 0.0]);
        let t = min_over_sources_tensor(&[&a.to_tensor(), &b.to_tensor()]);
        assert_eq!(t.data(), &[1.0, 1.0, 3.0]);
    }

    #[test]
    fn mask_and_is_the_product_of_zero_one_masks() {
        let a = Tensor::from_vec(&[4], vec![1.0, 1.0, 0.0, 0.0]);
        let b = Tensor::from_vec(&[4], vec![1.0, 0.0, 1.0, 0.0]);
        assert_eq!(mask_and(&a, &b).data(), &[1.0, 0.0, 0.0, 0.0]);
        let prod: Vec<f32> = a.data().iter().zip(b.data()).map(|(x, y)| x * y).collect();
        assert_eq!(mask_and(&a, &b).data(), prod.as_slice());
    }

    #[test]
    fn masked_mean_of_empty_mask_is_zero() {
        let tape = Tape::new();
        let x = tape.leaf(Tensor::full(&[2, 2], 3.0));
        let m = masked_mean(x, &Tensor::zeros(&[2, 2]));
        assert_eq!(m.item(), 0.0);
        let m = masked_mean(x, &Tensor::from_vec(&[2, 2], vec![1.0, 0.0, 1.0, 0.0]));
        assert!((m.item() - 3.0).abs() < 1e-6);
    }
}
