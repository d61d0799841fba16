//! Non-differentiable helpers for the masks (spec §5.4, §5.6, §5.7): comparisons producing 0/1
//! tensors, `where` on plain tensors, and `torch.quantile` (linear interpolation).
//!
//! None of these touch the tape: a mask is data, like PyTorch's boolean tensors, and enters the
//! graph through [`Var::mask_mul`](crate::Var::mask_mul) / [`Var::where_`](crate::Var::where_)
//! (which pass no gradient to it). Comparisons follow IEEE rules: anything compared with NaN is
//! false (so `ne` is the only one that is true for NaN).

use crate::tensor::Tensor;

/// A comparison.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cmp {
    /// `a > b`
    Gt,
    /// `a >= b`
    Ge,
    /// `a < b`
    Lt,
    /// `a <= b`
    Le,
    /// `a == b`
    Eq,
    /// `a != b`
    Ne,
}

impl Cmp {
    /// Applies the comparison.
    #[inline]
    pub fn eval(self, a: f32, b: f32) -> bool {
        match self {
            Cmp::Gt => a > b,
            Cmp::Ge => a >= b,
            Cmp::Lt => a < b,
            Cmp::Le => a <= b,
            Cmp::Eq => a == b,
            Cmp::Ne => a != b,
        }
    }
}

/// `(a ∘ b) as float` elementwise: 1.0 where true, 0.0 where false (`(a > b).float()`).
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn compare(a: &Tensor, op: Cmp, b: &Tensor) -> Tensor {
    assert_eq!(
        a.shape(),
        b.shape(),
        "compare {op:?}: shapes {:?} and {:?} differ",
        a.shape(),
        b.shape()
    );
    let d = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| if op.eval(x, y) { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(a.shape(), d)
}

/// `(a ∘ s) as float` against a scalar.
pub fn compare_scalar(a: &Tensor, op: Cmp, s: f32) -> Tensor {
    a.map(|x| if op.eval(x, s) { 1.0 } else { 0.0 })
}

/// `torch.where(cond, a, b)` on plain tensors (`cond` nonzero = true).
///
/// # Panics
/// If the three shapes differ.
#[track_caller]
pub fn select(cond: &Tensor, a: &Tensor, b: &Tensor) -> Tensor {
    assert!(
        cond.shape() == a.shape() && a.shape() == b.shape(),
        "select: cond {:?}, a {:?}, b {:?} must have one shape",
        cond.shape(),
        a.shape(),
        b.shape()
    );
    let d = cond
        .data()
        .iter()
        .zip(a.data().iter().zip(b.data()))
        .map(|(&c, (&x, &y))| if c != 0.0 { x } else { y })
        .collect();
    Tensor::from_vec(a.shape(), d)
}

/// Logical and of two 0/1 masks (`a & b`, nonzero = true).
///
/// # Panics
/// If the shapes differ.
#[track_caller]
pub fn and(a: &Tensor, b: &Tensor) -> Tensor {
    assert_eq!(a.shape(), b.shape(), "and: shapes differ");
    let d = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| if x != 0.0 && y != 0.0 { 1.0 } else { 0.0 })
        .collect();
    Tensor::from_vec(a.shape(), d)
}

/// `torch.lerp(start, end, weight)` for scalars, in PyTorch's two-sided form.
#[inline]
pub fn lerp(start: f32, end: f32, weight: f32) -> f32 {
    if weight.abs() < 0.5 {
        start + weight * (end - start)
    } else {
        end - (end - start) * (1.0 - weight)
    }
}

/// `torch.quantile(x, q)` over all elements (`dim=None`, `interpolation="linear"`): sort, rank
/// `r = q·(n − 1)` **in f32** (as PyTorch computes it for an f32 input), `lerp(v[⌊r⌋], v[⌈r⌉],
/// r − ⌊r⌋)`. Any NaN in `x` gives NaN.
///
/// # Panics
/// If `x` is empty or `q` is outside `[0, 1]` (PyTorch raises for both).
#[track_caller]
pub fn quantile(x: &Tensor, q: f32) -> f32 {
    assert!(x.numel() > 0, "quantile: empty input");
    assert!(
        (0.0..=1.0).contains(&q),
        "quantile: q = {q} is outside [0, 1]"
    );
    if x.data().iter().any(|v| v.is_nan()) {
        return f32::NAN;
    }
    let mut v = x.data().to_vec();
    v.sort_unstable_by(|a, b| a.total_cmp(b));
    let rank = q * (v.len() - 1) as f32;
    let below = rank.floor();
    let above = rank.ceil();
    let w = rank - below;
    lerp(v[below as usize], v[above as usize], w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_matches_torch_semantics() {
        let x = Tensor::from_vec(&[5], vec![3.0, 1.0, 4.0, 1.5, 9.0]);
        // sorted 1, 1.5, 3, 4, 9; q = 0.3 → rank 1.2 → 1.5 + 0.2·1.5
        assert!((quantile(&x, 0.3) - 1.8).abs() < 1e-6);
        assert_eq!(quantile(&x, 0.0), 1.0);
        assert_eq!(quantile(&x, 1.0), 9.0);
        assert_eq!(quantile(&x, 0.5), 3.0);
        let n = Tensor::from_vec(&[2], vec![1.0, f32::NAN]);
        assert!(quantile(&n, 0.5).is_nan());
    }

    #[test]
    fn comparisons_and_select() {
        let a = Tensor::from_vec(&[4], vec![1.0, 2.0, 3.0, f32::NAN]);
        let b = Tensor::from_vec(&[4], vec![2.0, 2.0, 2.0, 2.0]);
        assert_eq!(compare(&a, Cmp::Gt, &b).data(), &[0.0, 0.0, 1.0, 0.0]);
        assert_eq!(compare(&a, Cmp::Le, &b).data(), &[1.0, 1.0, 0.0, 0.0]);
        assert_eq!(
            compare_scalar(&a, Cmp::Ne, 2.0).data(),
            &[1.0, 0.0, 1.0, 1.0]
        );
        let m = compare_scalar(&a, Cmp::Lt, 2.5);
        assert_eq!(select(&m, &a, &b).data(), &[1.0, 2.0, 2.0, 2.0]);
        assert_eq!(
            and(&m, &compare_scalar(&a, Cmp::Gt, 1.5)).data(),
            &[0.0, 1.0, 0.0, 0.0]
        );
    }
}
