//! The cycle mask of the geometric loss (spec §5.7, §9.5): keep the pixels whose t→s→t cycle
//! reconstruction error is below the batch's 70th percentile.

use crate::tensor::Tensor;

/// A cycle mask and how it was decided.
#[derive(Clone, Debug, PartialEq)]
pub struct CycleMask {
    /// (B,1,H,W): 1 where 1 − E_cyc > q, 0 where 1 − E_cyc < q, and the soft value 1 − E_cyc where
    /// it equals q exactly (the reference's quirk).
    pub mask: Tensor,
    /// q = `torch.quantile(1 − E_cyc, ratio)` over every element of the batch tensor.
    pub threshold: f32,
    /// How many elements equal q and so kept their soft value.
    pub n_at_threshold: usize,
}

/// `torch.quantile(values, q)` with linear interpolation, exactly as PyTorch evaluates it in f32:
/// rank r = q·(n − 1) in f32, below = sorted[⌊r⌋], above = sorted[⌈r⌉], result =
/// `below.lerp(above, r − ⌊r⌋)` with PyTorch's two-sided lerp formula ([`lerp`]). NaN if any
/// value is NaN or `values` is empty. O(n): a selection, not a full sort (the tests compare it
/// with sorting).
///
/// # Panics
/// If `q` is outside [0, 1].
pub fn quantile_linear(values: &[f32], q: f32) -> f32 {
    assert!(
        (0.0..=1.0).contains(&q),
        "quantile_linear: q = {q} outside [0, 1]"
    );
    if values.is_empty() || values.iter().any(|v| v.is_nan()) {
        return f32::NAN;
    }
    let n = values.len();
    let rank = q * (n - 1) as f32;
    let lo = (rank.floor() as usize).min(n - 1);
    let hi = (rank.ceil() as usize).min(n - 1);
    let mut v = values.to_vec();
    let cmp = |a: &f32, b: &f32| a.partial_cmp(b).expect("no NaN");
    let (_, &mut below, right) = v.select_nth_unstable_by(lo, cmp);
    let above = if hi == lo {
        below
    } else {
        right.iter().copied().fold(f32::INFINITY, f32::min)
    };
    lerp(below, above, rank - lo as f32)
}

/// `torch.lerp(start, end, weight)` for scalars, in PyTorch's two-sided form (the two branches
/// round differently; the quantile must match PyTorch's bits).
#[inline]
pub fn lerp(start: f32, end: f32, weight: f32) -> f32 {
    if weight.abs() < 0.5 {
        start + weight * (end - start)
    } else {
        end - (end - start) * (1.0 - weight)
    }
}

/// `Trainer.compute_cycle_masks(cycle_weight, ratio)`: m = 1 − E_cyc (f32), q = quantile of m at
/// `ratio` over all B·1·H·W elements at once (not per image, §9.5); m > q → 1, m < q → 0, m == q
/// keeps 1 − E_cyc. With a NaN anywhere q is NaN and every element keeps its soft value (as in
/// PyTorch); the trainer's finiteness check then stops the step.
pub fn cycle_mask(cycle_weight: &Tensor, ratio: f32) -> CycleMask {
    let m: Vec<f32> = cycle_weight.data().iter().map(|&e| 1.0 - e).collect();
    mask_at_threshold(cycle_weight, quantile_linear(&m, ratio))
}

/// The mask of [`cycle_mask`] for a given threshold `q` on `m = 1 − E_cyc`.
pub(crate) fn mask_at_threshold(cycle_weight: &Tensor, q: f32) -> CycleMask {
    let mut n_at = 0;
    let data = cycle_weight
        .data()
        .iter()
        .map(|&e| 1.0 - e)
        .map(|v| {
            if v > q {
                1.0
            } else if v < q {
                0.0
            } else {
                n_at += usize::from(v == q);
                v
            }
        })
        .collect();
    CycleMask {
        mask: Tensor::from_vec(cycle_weight.shape(), data),
        threshold: q,
        n_at_threshold: n_at,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quantile by a full sort, written out independently of [`lerp`].
    fn quantile_by_sort(v: &[f32], q: f32) -> f32 {
        let mut s = v.to_vec();
        s.sort_by(|a, b| a.total_cmp(b));
        let r = q * (s.len() - 1) as f32;
        let (lo, hi) = (r.floor() as usize, r.ceil() as usize);
        let w = r - lo as f32;
        if w < 0.5 {
            s[lo] + w * (s[hi] - s[lo])
        } else {
            s[hi] - (s[hi] - s[lo]) * (1.0 - w)
        }
    }

    #[test]
    fn quantile_matches_sorting_and_numpy_examples() {
        // numpy.quantile([1, 2, 3, 4], 0.3) = 1.9
        assert!((quantile_linear(&[4.0, 1.0, 3.0, 2.0], 0.3) - 1.9).abs() < 1e-6);
        assert_eq!(quantile_linear(&[5.0], 0.3), 5.0);
        assert_eq!(quantile_linear(&[1.0, 2.0, 3.0], 0.5), 2.0);
        assert!(quantile_linear(&[1.0, f32::NAN], 0.5).is_nan());
        let v: Vec<f32> = (0..1001)
            .map(|i| ((i * 7919) % 1001) as f32 * 0.37)
            .collect();
        for q in [0.0, 0.1, 0.3, 0.77, 1.0] {
            assert_eq!(quantile_linear(&v, q), quantile_by_sort(&v, q));
        }
    }

    #[test]
    fn selection_equals_the_sorting_quantile() {
        let v: Vec<f32> = (0..4099)
            .map(|i| ((i * 2654435761u64 as usize) % 10007) as f32 / 10007.0)
            .collect();
        for q in [0.0, 0.3, 0.5, 0.9, 1.0] {
            assert_eq!(quantile_linear(&v, q), quantile_by_sort(&v, q));
        }
        // torch.quantile([3, 1, 4, 1.5, 9], q): sorted 1, 1.5, 3, 4, 9.
        let x = [3.0, 1.0, 4.0, 1.5, 9.0];
        assert!((quantile_linear(&x, 0.3) - 1.8).abs() < 1e-6);
        assert_eq!(quantile_linear(&x, 0.0), 1.0);
        assert_eq!(quantile_linear(&x, 1.0), 9.0);
        assert_eq!(quantile_linear(&x, 0.5), 3.0);
    }

    #[test]
    fn mask_keeps_soft_value_at_ties() {
        // m = 1 − e = [0.9, 0.8, 0.8, 0.8, 0.5]; rank 0.3·4 = 1.2 → q = 0.8 exactly.
        let e = Tensor::from_vec(&[1, 1, 1, 5], vec![0.1, 0.2, 0.2, 0.2, 0.5]);
        let c = cycle_mask(&e, 0.3);
        let m08 = 1.0f32 - 0.2;
        assert_eq!(c.threshold, m08);
        assert_eq!(c.n_at_threshold, 3);
        assert_eq!(c.mask.data(), &[1.0, m08, m08, m08, 0.0]);
    }
}
