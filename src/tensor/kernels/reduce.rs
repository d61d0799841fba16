//! Reductions: total sum (blocked, deterministic), and sum / max / min along an axis of a tensor
//! viewed as `(outer, n, inner)`.
//!
//! The total sum adds [`CHUNK`]-sized blocks, each with 16 f32 lanes, and combines the block sums
//! in order in f64 — so the result is the same whatever the ISA or thread count.

use rayon::prelude::*;

use super::CHUNK;
use super::simd::{isa, multiversion};

#[inline(always)]
fn block_sum_body(x: &[f32], out: &mut [f32]) {
    let mut acc = [0.0f32; 16];
    let mut chunks = x.chunks_exact(16);
    for c in &mut chunks {
        for l in 0..16 {
            acc[l] += c[l];
        }
    }
    for (l, &v) in chunks.remainder().iter().enumerate() {
        acc[l] += v;
    }
    // Pairwise combine of the lanes in a fixed order.
    let mut w = 8;
    while w > 0 {
        for l in 0..w {
            acc[l] += acc[l + w];
        }
        w /= 2;
    }
    out[0] = acc[0];
}
multiversion!(fn block_sum_isa(x: &[f32], out: &mut [f32]) => block_sum_body);

/// Sum of all elements at the level in use ([`isa`]); identical bits for every level and thread
/// count.
pub fn sum(x: &[f32]) -> f32 {
    let isa = isa();
    let block = |c: &[f32]| {
        let mut o = [0.0f32];
        block_sum_isa(isa, c, &mut o);
        o[0] as f64
    };
    let parts: Vec<f64> = if x.len() >= 4 * CHUNK {
        x.par_chunks(CHUNK).map(block).collect()
    } else {
        x.chunks(CHUNK).map(block).collect()
    };
    parts.iter().sum::<f64>() as f32
}

/// Sums along the middle axis of `(outer, n, inner)`: output `(outer, inner)`.
pub fn sum_axis(x: &[f32], outer: usize, n: usize, inner: usize) -> Vec<f32> {
    assert_eq!(x.len(), outer * n * inner, "sum_axis: length mismatch");
    let mut out = vec![0.0f32; outer * inner];
    if inner == 1 {
        for o in 0..outer {
            out[o] = sum(&x[o * n..(o + 1) * n]);
        }
        return out;
    }
    let work = |(o, dst): (usize, &mut [f32])| {
        for k in 0..n {
            let row = &x[(o * n + k) * inner..(o * n + k + 1) * inner];
            super::elementwise::add_assign(dst, row);
        }
    };
    if x.len() >= super::PAR_MIN_ELEMS && outer > 1 {
        out.par_chunks_mut(inner).enumerate().for_each(work);
    } else {
        out.chunks_mut(inner).enumerate().for_each(work);
    }
    out
}

/// Arg-extremum along the middle axis of `(outer, n, inner)`: `(values, indices)` of shape
/// `(outer, inner)`. `max = true` picks the largest, else the smallest; ties go to the first index
/// (PyTorch's choice for `min`/`max` with `dim`). NaN wins (is propagated), as in PyTorch.
pub fn arg_extremum_axis(
    x: &[f32],
    outer: usize,
    n: usize,
    inner: usize,
    max: bool,
) -> (Vec<f32>, Vec<usize>) {
    assert_eq!(
        x.len(),
        outer * n * inner,
        "arg_extremum_axis: length mismatch"
    );
    assert!(n > 0, "arg_extremum_axis: empty axis");
    let mut vals = vec![0.0f32; outer * inner];
    let mut idx = vec![0usize; outer * inner];
    for o in 0..outer {
        for i in 0..inner {
            let mut best = x[o * n * inner + i];
            let mut bi = 0;
            for k in 1..n {
                let v = x[(o * n + k) * inner + i];
                if best.is_nan() {
                    break;
                }
                let better = if max { v > best } else { v < best };
                if better || v.is_nan() {
                    best = v;
                    bi = k;
                }
            }
            vals[o * inner + i] = best;
            idx[o * inner + i] = bi;
        }
    }
    (vals, idx)
}
