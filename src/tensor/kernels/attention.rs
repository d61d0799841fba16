//! Attention kernels: fused softmax attention (forward + backward), the spatial-attention
//! aggregation `Z = V·A / colsum(A)` with `A = exp(−dist/(2σ))`, and the pairwise 3-D distance
//! matrix it is built from.
//!
//! Layout: every matrix is row-major. Products go through faer on blocks (sequential inside a
//! block; rayon runs the blocks), the row-wise `exp`/max/sum loops are compiled per instruction
//! set with [`multiversion!`](super::simd) and use the same polynomial as the `exp` and `softmax` ops ([`exp_rows_f32`], bit-identical
//! to [`exp_f32`](super::elementwise::exp_f32)).
//!
//! **Softmax attention** (`O = softmax(scale·Q Kᵀ, over keys) V`, per batch item `Q: nq×d`,
//! `K: nk×d`, `V: nk×dv`):
//! * forward runs blocks of about [`ATTN_ROW_BLOCK`] query rows against all keys: `S = scale·Q_b Kᵀ`
//!   (one `rows × nk` scratch block), row max `m`, `P = exp(S − m)`, `l = Σ P`,
//!   `O_b = (P V) / l`, and keeps the row log-sum-exp `lse = m + ln l` for backward. Rows never
//!   interact, so the result does not depend on the thread count.
//! * backward (FlashAttention-2 algebra) runs strips of about [`ATTN_KEY_BLOCK`] keys against all
//!   queries: `P = exp(scale·Q K_cᵀ − lse)` (recomputed, never stored), `dV_c += Pᵀ dO`,
//!   `dP = dO V_cᵀ`, `dS = P ⊙ (dP − D)` with `D = Σ_j P_j dP_j` (below), `dK_c += scale·dSᵀ Q`,
//!   and a per-strip partial `scale·dS K_c` of `dQ`. A strip owns its rows of `dK`/`dV`; the `dQ`
//!   partials are added in strip order afterwards, so the result does not depend on the thread
//!   count either. At most one `nq × strip` pair of blocks (`P`, `dP`) is live per
//!   worker thread, never the `nq × nk` matrix; the `dQ` partials of the batch item being processed
//!   take `strips · nq · d` floats (16 · 1920 · 64 · 4 B ≈ 7.9 MB at the model's shape, about half
//!   of one N×N matrix). Batch items are processed one after another, strips in parallel.
//! * `D` per row: FlashAttention's `rowsum(dO ⊙ O)` equals `Σ_j P_j dP_j` only up to rounding,
//!   and in a saturated (one-hot) row, where `dP_j − D` should vanish, that rounding (≈ ulp of
//!   `dO·V`) is all that is left and is multiplied by `|K|·scale` into `dQ` and `dK`. Since
//!   `Σ_j P_j V_j = O`, for **any** key `a`: `D = P_a dP_a + dO·(O − P_a V_a)`. Each strip uses
//!   its own largest `P_a` of the row (the first one on ties): in a one-hot row the strip holding
//!   the 1 gets `O − V_a = 0` exactly and `dP_a − D = 0` exactly, as in the composition
//!   (`softmax` backward), and strips whose `P` is all zero give `dS = 0` whatever their `D`. In
//!   other rows it is as accurate as `rowsum(dO ⊙ O)`, at `O(nq·(strip + dv))` extra work per
//!   strip (< 1 % of the strip's products).
//!
//! **Spatial aggregation** (per batch item `V: C×N`, `dist: N×N`): the kernel matrix is recomputed
//! block by block from `dist` (exp is ~1 % of the product's cost) instead of being stored;
//! forward runs column blocks `A[:, J]`, backward row blocks `A[I, :]`, each owned by one task.
//!
//! Thread-local scratch buffers (at most a few MB per worker) are kept between calls.

use std::cell::RefCell;

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::simd::{Isa, isa, multiversion};

/// Target query rows per forward block (see [`balanced_block`]: 240 at N = 1920, a
/// `240 × 1920 × 4 B ≈ 1.8 MB` score block). 128…512 measured within noise of each other at
/// 1 thread; fewer, larger blocks repack the `V` panel less often at dv = 512.
pub const ATTN_ROW_BLOCK: usize = 256;
/// Target keys per backward strip (120 at N = 1920: two `1920 × 120` blocks, `P` and `dP`/`dS`,
/// ≈ 1.8 MB). 96…160 measured within noise; 256 was ~15 % slower at dv = 64.
pub const ATTN_KEY_BLOCK: usize = 128;
/// Target columns (forward) / rows (backward) of the kernel matrix per spatial-aggregation block.
pub const SPATIAL_BLOCK: usize = 256;
/// Below this many multiply-adds a call runs on the calling thread.
const PAR_MIN_MACS: usize = 1 << 20;

/// The block width for splitting `n` rows into blocks of about `target`: the block count is
/// rounded up to an even number, so two workers (this machine) get equal shares — 1920 keys in 16
/// strips of 120 rather than 15 of 128, which leaves one core idle for a 15th of the time.
/// Depends on `n` only, never on the thread count, so results do not either.
pub fn balanced_block(n: usize, target: usize) -> usize {
    let mut count = n.div_ceil(target.max(1)).max(1);
    if count > 1 && count % 2 == 1 {
        count += 1;
    }
    n.div_ceil(count).max(1)
}

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Runs `f` with a thread-local scratch slice of `len` floats (contents unspecified).
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < len {
            s.resize(len, 0.0);
        }
        f(&mut s[..len])
    })
}

/// Runs `tasks` on rayon when `parallel`, else in order on this thread.
fn run<T: Send>(tasks: Vec<T>, parallel: bool, f: impl Fn(T) + Sync + Send) {
    if parallel && rayon::current_num_threads() > 1 {
        tasks.into_par_iter().for_each(f);
    } else {
        tasks.into_iter().for_each(f);
    }
}

/// A row-major `rows × cols` view.
fn view(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

/// `c (+)= alpha · a · b` on one thread (the callers parallelise over blocks).
fn mm(
    c: &mut [f32],
    rows: usize,
    cols: usize,
    a: MatRef<f32>,
    b: MatRef<f32>,
    alpha: f32,
    acc: bool,
) {
    debug_assert_eq!(c.len(), rows * cols);
    if rows == 0 || cols == 0 {
        return;
    }
    if a.ncols() == 0 {
        if !acc {
            c.fill(0.0);
        }
        return;
    }
    let dst = MatMut::from_row_major_slice_mut(c, rows, cols);
    let beta = if acc { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(dst, beta, a, b, alpha, Par::Seq);
}

/// Splits an optional buffer into `count` consecutive pieces of `size` (the last may be shorter).
fn pieces(x: Option<&mut [f32]>, size: usize, count: usize) -> Vec<Option<&mut [f32]>> {
    match x {
        Some(x) if size > 0 => x.chunks_mut(size).map(Some).collect(),
        Some(_) => (0..count).map(|_| Some(&mut [][..])).collect(),
        None => (0..count).map(|_| None).collect(),
    }
}

// ------------------------------------------------------------------ row kernels (multiversioned)

/// The row loops' exponential: [`exp_f32`](super::elementwise::exp_f32) itself (which takes its
/// exponent from the bits of the rounding sum, so it vectorises inside these loops).
#[inline(always)]
pub fn exp_rows_f32(x: f32) -> f32 {
    super::elementwise::exp_f32(x)
}

const LANES: usize = 16;

#[inline(always)]
fn row_max(row: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; LANES];
    let mut it = row.chunks_exact(LANES);
    for c in &mut it {
        for l in 0..LANES {
            acc[l] = if c[l] > acc[l] { c[l] } else { acc[l] };
        }
    }
    let mut m = f32::NEG_INFINITY;
    for &v in it.remainder().iter().chain(acc.iter()) {
        m = if v > m { v } else { m };
    }
    m
}

/// `row ← exp(row − sub)`, returning the sum (16 lanes, combined pairwise). Two passes: the
/// plain exp loop vectorises best, and the row is still in L1 for the sum.
#[inline(always)]
fn exp_sub_sum(row: &mut [f32], sub: f32) -> f32 {
    for v in row.iter_mut() {
        *v = exp_rows_f32(*v - sub);
    }
    lane_sum(row)
}

/// Sum with 16 independent lanes, combined pairwise (a fixed order).
#[inline(always)]
fn lane_sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut it = x.chunks_exact(LANES);
    for c in &mut it {
        for l in 0..LANES {
            acc[l] += c[l];
        }
    }
    for (l, &v) in it.remainder().iter().enumerate() {
        acc[l] += v;
    }
    let mut w = LANES / 2;
    while w > 0 {
        for l in 0..w {
            acc[l] += acc[l + w];
        }
        w /= 2;
    }
    acc[0]
}

/// Row softmax statistics: `s ← exp(s − max)` per row, `lse = max + ln Σ`, `inv = 1 / Σ`.
#[inline(always)]
fn softmax_stats_body(s: &mut [f32], cols: usize, lse: &mut [f32], inv: &mut [f32]) {
    for (r, row) in s.chunks_exact_mut(cols).enumerate() {
        let m = row_max(row);
        let l = exp_sub_sum(row, m);
        lse[r] = m + l.ln();
        inv[r] = 1.0 / l;
    }
}
multiversion!(fn softmax_stats_mv(s: &mut [f32], cols: usize, lse: &mut [f32], inv: &mut [f32]) => softmax_stats_body);

/// [`softmax_stats_body`] at `isa`; on AVX-512 and AVX2 the exp-and-sum pass is hand-written
/// ([`avx512::softmax_stats`], [`avx2::softmax_stats`]: bit-identical, fewer instructions than
/// what LLVM makes of the portable loops).
fn softmax_stats(isa: Isa, s: &mut [f32], cols: usize, lse: &mut [f32], inv: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    match super::simd::supported(isa) {
        // SAFETY: `supported` confirmed the CPU has AVX-512F.
        Isa::Avx512 => return unsafe { avx512::softmax_stats(s, cols, lse, inv) },
        // SAFETY: `supported` confirmed the CPU has AVX2 and FMA.
        Isa::Avx2 => return unsafe { avx2::softmax_stats(s, cols, lse, inv) },
        Isa::Scalar => {}
    }
    softmax_stats_mv(isa, s, cols, lse, inv)
}

/// `rows[r] *= inv[r]`.
#[inline(always)]
fn scale_rows_body(x: &mut [f32], cols: usize, inv: &[f32]) {
    for (row, &f) in x.chunks_exact_mut(cols).zip(inv) {
        for v in row.iter_mut() {
            *v *= f;
        }
    }
}
multiversion!(fn scale_rows(x: &mut [f32], cols: usize, inv: &[f32]) => scale_rows_body);

/// `s[r][j] ← exp(s[r][j] − lse[r])`.
#[inline(always)]
fn exp_sub_rows_body(s: &mut [f32], cols: usize, lse: &[f32]) {
    for (row, &m) in s.chunks_exact_mut(cols).zip(lse) {
        for v in row.iter_mut() {
            *v = exp_rows_f32(*v - m);
        }
    }
}
multiversion!(fn exp_sub_rows_mv(s: &mut [f32], cols: usize, lse: &[f32]) => exp_sub_rows_body);

/// [`exp_sub_rows_body`] at `isa` (hand-written on AVX-512 and AVX2, bit-identical).
fn exp_sub_rows(isa: Isa, s: &mut [f32], cols: usize, lse: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    match super::simd::supported(isa) {
        // SAFETY: `supported` confirmed the CPU has AVX-512F.
        Isa::Avx512 => return unsafe { avx512::exp_sub_rows(s, cols, lse) },
        // SAFETY: `supported` confirmed the CPU has AVX2 and FMA.
        Isa::Avx2 => return unsafe { avx2::exp_sub_rows(s, cols, lse) },
        Isa::Scalar => {}
    }
    exp_sub_rows_mv(isa, s, cols, lse)
}

/// AVX-512 versions of the softmax row loops, bit-identical to the portable ones.
///
/// The exponential is [`exp_f32`](super::elementwise::exp_f32) step by step (same operations in
/// the same order, no FMA) except for two exact shortcuts: `n = round(x·log2 e)` by
/// `vrndscaleps` instead of the `1.5·2^23` trick (both round half to even, exactly, for
/// `|x·log2 e| < 2^22`), and `e·2^n` by one `vscalefps` instead of `e·2^h·2^(n−h)` (the first
/// product is exact there, so both round the exact `e·2^n` once, subnormal results included).
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::LANES;

    /// 16 lanes of `exp_f32(x)`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn exp16(x: __m512) -> __m512 {
        let xc = _mm512_min_ps(
            _mm512_set1_ps(88.722_84),
            _mm512_max_ps(_mm512_set1_ps(-103.9), x),
        );
        // (`max(c, x)`/`min(c, x)` return `x` when it is NaN, like `f32::clamp`.)
        let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
            _mm512_mul_ps(xc, _mm512_set1_ps(std::f32::consts::LOG2_E)),
        );
        let r = _mm512_sub_ps(
            _mm512_sub_ps(xc, _mm512_mul_ps(n, _mm512_set1_ps(0.693_359_4))),
            _mm512_mul_ps(n, _mm512_set1_ps(-2.121_944_4e-4)),
        );
        let r2 = _mm512_mul_ps(r, r);
        let mut p = _mm512_set1_ps(1.987_569_1e-4);
        for c in [
            1.398_199_9e-3,
            8.333_452e-3,
            4.166_579_6e-2,
            1.666_666_5e-1,
            0.5,
        ] {
            p = _mm512_add_ps(_mm512_mul_ps(p, r), _mm512_set1_ps(c));
        }
        let e = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(p, r2), r), _mm512_set1_ps(1.0));
        let y = _mm512_scalef_ps(e, n);
        let hi = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(x, _mm512_set1_ps(88.722_84));
        let lo = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(x, _mm512_set1_ps(-103.97));
        let y = _mm512_mask_mov_ps(y, hi, _mm512_set1_ps(f32::INFINITY));
        _mm512_mask_mov_ps(y, lo, _mm512_setzero_ps())
    }

    /// `row ← exp(row − sub)`; returns the sum in [`super::lane_sum`]'s order when `SUM`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn exp_sub<const SUM: bool>(row: &mut [f32], sub: f32) -> f32 {
        let m = _mm512_set1_ps(sub);
        let mut acc = _mm512_setzero_ps();
        // Two vectors per iteration (independent exps in flight), then at most one more; the
        // sum still adds the 16-wide chunks in order.
        let mut pairs = row.chunks_exact_mut(2 * LANES);
        for c in &mut pairs {
            // SAFETY: `c` holds exactly 32 floats; unaligned loads/stores.
            unsafe {
                let y0 = exp16(_mm512_sub_ps(_mm512_loadu_ps(c.as_ptr()), m));
                let y1 = exp16(_mm512_sub_ps(_mm512_loadu_ps(c.as_ptr().add(LANES)), m));
                _mm512_storeu_ps(c.as_mut_ptr(), y0);
                _mm512_storeu_ps(c.as_mut_ptr().add(LANES), y1);
                if SUM {
                    acc = _mm512_add_ps(_mm512_add_ps(acc, y0), y1);
                }
            }
        }
        let mut chunks = pairs.into_remainder().chunks_exact_mut(LANES);
        for c in &mut chunks {
            // SAFETY: `c` holds exactly 16 floats; unaligned loads/stores.
            unsafe {
                let y = exp16(_mm512_sub_ps(_mm512_loadu_ps(c.as_ptr()), m));
                _mm512_storeu_ps(c.as_mut_ptr(), y);
                if SUM {
                    acc = _mm512_add_ps(acc, y);
                }
            }
        }
        let rem = chunks.into_remainder();
        if !rem.is_empty() {
            let k: __mmask16 = (1u32 << rem.len()).wrapping_sub(1) as __mmask16;
            // SAFETY: masked loads/stores touch only the `rem.len()` valid elements.
            unsafe {
                let v = _mm512_maskz_loadu_ps(k, rem.as_ptr());
                let y = exp16(_mm512_sub_ps(v, m));
                _mm512_mask_storeu_ps(rem.as_mut_ptr(), k, y);
                if SUM {
                    // Only the remainder's lanes are added, as `lane_sum` does.
                    acc = _mm512_mask_add_ps(acc, k, acc, y);
                }
            }
        }
        if !SUM {
            return 0.0;
        }
        let mut a = [0.0f32; LANES];
        // SAFETY: `a` holds 16 floats.
        unsafe { _mm512_storeu_ps(a.as_mut_ptr(), acc) };
        let mut w = LANES / 2;
        while w > 0 {
            for l in 0..w {
                a[l] += a[l + w];
            }
            w /= 2;
        }
        a[0]
    }

    /// [`super::softmax_stats_body`].
    #[target_feature(enable = "avx512f")]
    pub(super) fn softmax_stats(s: &mut [f32], cols: usize, lse: &mut [f32], inv: &mut [f32]) {
        for (r, row) in s.chunks_exact_mut(cols).enumerate() {
            let m = super::row_max(row);
            let l = exp_sub::<true>(row, m);
            lse[r] = m + l.ln();
            inv[r] = 1.0 / l;
        }
    }

    /// [`super::exp_sub_rows_body`].
    #[target_feature(enable = "avx512f")]
    pub(super) fn exp_sub_rows(s: &mut [f32], cols: usize, lse: &[f32]) {
        for (row, &m) in s.chunks_exact_mut(cols).zip(lse) {
            exp_sub::<false>(row, m);
        }
    }
}

/// AVX2 + FMA versions of the softmax row loops, bit-identical to the portable ones.
///
/// The exponential is [`exp_f32`](super::elementwise::exp_f32) operation for operation (the
/// `1.5·2^23` rounding, the exponent read from the float bits, `e·2^h·2^(n−h)`; no FMA), eight
/// lanes at a time. One 16-float chunk is two ymm vectors (two independent exps in flight), and
/// [`lane_sum`]'s 16 lanes are two ymm accumulators, so the sum adds in its order.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::LANES;

    /// 8 lanes of `exp_f32(x)`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn exp8(x: __m256) -> __m256 {
        const MAGIC: f32 = 12_582_912.0;
        // (`max(c, x)`/`min(c, x)` return `x` when it is NaN, like `f32::clamp`.)
        let xc = _mm256_min_ps(
            _mm256_set1_ps(88.722_84),
            _mm256_max_ps(_mm256_set1_ps(-103.9), x),
        );
        let t = _mm256_add_ps(
            _mm256_mul_ps(xc, _mm256_set1_ps(std::f32::consts::LOG2_E)),
            _mm256_set1_ps(MAGIC),
        );
        let n = _mm256_sub_ps(t, _mm256_set1_ps(MAGIC));
        let r = _mm256_sub_ps(
            _mm256_sub_ps(xc, _mm256_mul_ps(n, _mm256_set1_ps(0.693_359_4))),
            _mm256_mul_ps(n, _mm256_set1_ps(-2.121_944_4e-4)),
        );
        let r2 = _mm256_mul_ps(r, r);
        let mut p = _mm256_set1_ps(1.987_569_1e-4);
        for c in [
            1.398_199_9e-3,
            8.333_452e-3,
            4.166_579_6e-2,
            1.666_666_5e-1,
            0.5,
        ] {
            p = _mm256_add_ps(_mm256_mul_ps(p, r), _mm256_set1_ps(c));
        }
        let e = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(p, r2), r), _mm256_set1_ps(1.0));
        let ni = _mm256_sub_epi32(
            _mm256_castps_si256(t),
            _mm256_set1_epi32(MAGIC.to_bits() as i32),
        );
        let h = _mm256_srai_epi32::<1>(ni);
        let bias = _mm256_set1_epi32(127);
        let s1 = _mm256_slli_epi32::<23>(_mm256_add_epi32(h, bias));
        let s2 = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_sub_epi32(ni, h), bias));
        let y = _mm256_mul_ps(
            _mm256_mul_ps(e, _mm256_castsi256_ps(s1)),
            _mm256_castsi256_ps(s2),
        );
        let hi = _mm256_cmp_ps::<_CMP_GT_OQ>(x, _mm256_set1_ps(88.722_84));
        let lo = _mm256_cmp_ps::<_CMP_LT_OQ>(x, _mm256_set1_ps(-103.97));
        let y = _mm256_blendv_ps(y, _mm256_set1_ps(f32::INFINITY), hi);
        _mm256_blendv_ps(y, _mm256_setzero_ps(), lo)
    }

    /// `row ← exp(row − sub)`; returns the sum in [`super::lane_sum`]'s order when `SUM`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp_sub<const SUM: bool>(row: &mut [f32], sub: f32) -> f32 {
        let m = _mm256_set1_ps(sub);
        // Lanes 0–7 and 8–15 of `lane_sum`'s accumulator.
        let (mut acc0, mut acc1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        let mut chunks = row.chunks_exact_mut(LANES);
        for c in &mut chunks {
            // SAFETY: `c` holds exactly 16 floats; unaligned loads/stores.
            unsafe {
                let y0 = exp8(_mm256_sub_ps(_mm256_loadu_ps(c.as_ptr()), m));
                let y1 = exp8(_mm256_sub_ps(_mm256_loadu_ps(c.as_ptr().add(8)), m));
                _mm256_storeu_ps(c.as_mut_ptr(), y0);
                _mm256_storeu_ps(c.as_mut_ptr().add(8), y1);
                if SUM {
                    acc0 = _mm256_add_ps(acc0, y0);
                    acc1 = _mm256_add_ps(acc1, y1);
                }
            }
        }
        // The remainder's element `l` goes to lane `l` (as in `lane_sum`): a full 8-float
        // piece to lanes 0–7, the tail after it to the next lanes.
        let mut rem = chunks.into_remainder();
        let mut tail_acc = &mut acc0;
        if rem.len() >= 8 {
            let (c, rest) = rem.split_at_mut(8);
            // SAFETY: `c` holds exactly 8 floats; unaligned loads/stores.
            unsafe {
                let y = exp8(_mm256_sub_ps(_mm256_loadu_ps(c.as_ptr()), m));
                _mm256_storeu_ps(c.as_mut_ptr(), y);
                if SUM {
                    acc0 = _mm256_add_ps(acc0, y);
                }
            }
            rem = rest;
            tail_acc = &mut acc1;
        }
        if !rem.is_empty() {
            // Through an 8-float buffer (AVX2 has no masked float load that leaves the
            // accumulator's lanes alone); the lanes past the row are computed and dropped.
            let mut buf = [0.0f32; 8];
            buf[..rem.len()].copy_from_slice(rem);
            // SAFETY: `buf` holds 8 floats.
            unsafe {
                let y = exp8(_mm256_sub_ps(_mm256_loadu_ps(buf.as_ptr()), m));
                _mm256_storeu_ps(buf.as_mut_ptr(), y);
                if SUM {
                    // Only the remainder's lanes are added, as `lane_sum` does.
                    let len = _mm256_set1_epi32(rem.len() as i32);
                    let k = _mm256_cmpgt_epi32(len, _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
                    let a = *tail_acc;
                    *tail_acc = _mm256_blendv_ps(a, _mm256_add_ps(a, y), _mm256_castsi256_ps(k));
                }
            }
            rem.copy_from_slice(&buf[..rem.len()]);
        }
        if !SUM {
            return 0.0;
        }
        let mut a = [0.0f32; LANES];
        // SAFETY: `a` holds 16 floats.
        unsafe {
            _mm256_storeu_ps(a.as_mut_ptr(), acc0);
            _mm256_storeu_ps(a.as_mut_ptr().add(8), acc1);
        }
        let mut w = LANES / 2;
        while w > 0 {
            for l in 0..w {
                a[l] += a[l + w];
            }
            w /= 2;
        }
        a[0]
    }

    /// [`super::softmax_stats_body`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn softmax_stats(s: &mut [f32], cols: usize, lse: &mut [f32], inv: &mut [f32]) {
        for (r, row) in s.chunks_exact_mut(cols).enumerate() {
            let m = super::row_max(row);
            let l = exp_sub::<true>(row, m);
            lse[r] = m + l.ln();
            inv[r] = 1.0 / l;
        }
    }

    /// [`super::exp_sub_rows_body`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp_sub_rows(s: &mut [f32], cols: usize, lse: &[f32]) {
        for (row, &m) in s.chunks_exact_mut(cols).zip(lse) {
            exp_sub::<false>(row, m);
        }
    }
}

/// `dp[r][j] ← p[r][j] · (dp[r][j] − d[r])`.
#[inline(always)]
fn ds_rows_body(p: &[f32], dp: &mut [f32], cols: usize, d: &[f32]) {
    for ((dp, p), &dr) in dp.chunks_exact_mut(cols).zip(p.chunks_exact(cols)).zip(d) {
        for (x, &pv) in dp.iter_mut().zip(p) {
            *x = pv * (*x - dr);
        }
    }
}
multiversion!(fn ds_rows(p: &[f32], dp: &mut [f32], cols: usize, d: &[f32]) => ds_rows_body);

/// The first index of the largest element (0 for an empty or all-NaN row).
#[inline(always)]
fn first_argmax(row: &[f32]) -> usize {
    let mut a = 0;
    for (j, &x) in row.iter().enumerate() {
        if x > row[a] {
            a = j;
        }
    }
    a
}

/// `Σ_c g[c]·(o[c] − pa·va[c])` (16 lanes, combined pairwise).
#[inline(always)]
fn dot_minus_scaled(g: &[f32], o: &[f32], pa: f32, va: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let (gc, oc, vc) = (
        g.chunks_exact(LANES),
        o.chunks_exact(LANES),
        va.chunks_exact(LANES),
    );
    let (gr, or, vr) = (gc.remainder(), oc.remainder(), vc.remainder());
    for ((x, y), z) in gc.zip(oc).zip(vc) {
        for l in 0..LANES {
            acc[l] += x[l] * (y[l] - pa * z[l]);
        }
    }
    for l in 0..gr.len() {
        acc[l] += gr[l] * (or[l] - pa * vr[l]);
    }
    let mut w = LANES / 2;
    while w > 0 {
        for l in 0..w {
            acc[l] += acc[l + w];
        }
        w /= 2;
    }
    acc[0]
}

/// One strip's `D` (module docs): `d[r] = P[r][a]·dP[r][a] + g[r]·(o[r] − P[r][a]·v[a])` with
/// `a` the first largest `P[r][·]` of the strip; `p`, `dp` are `rows × w`, `g`, `o` are
/// `rows × dv`, `v` is the strip's `w × dv` values.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn strip_d_body(
    p: &[f32],
    dp: &[f32],
    w: usize,
    g: &[f32],
    o: &[f32],
    v: &[f32],
    dv: usize,
    d: &mut [f32],
) {
    for (r, dr) in d.iter_mut().enumerate() {
        let pr = &p[r * w..(r + 1) * w];
        let a = first_argmax(pr);
        let pa = pr[a];
        let rest = dot_minus_scaled(
            &g[r * dv..(r + 1) * dv],
            &o[r * dv..(r + 1) * dv],
            pa,
            &v[a * dv..(a + 1) * dv],
        );
        *dr = pa * dp[r * w + a] + rest;
    }
}
multiversion!(#[allow(clippy::too_many_arguments)] fn strip_d(p: &[f32], dp: &[f32], w: usize, g: &[f32], o: &[f32], v: &[f32], dv: usize, d: &mut [f32]) => strip_d_body);

/// `dst += src`.
#[inline(always)]
fn add_body(dst: &mut [f32], src: &[f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}
multiversion!(fn add_into(dst: &mut [f32], src: &[f32]) => add_body);

// ------------------------------------------------------------------ softmax attention

/// Sizes of one attention call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttnDims {
    /// Batch items.
    pub batch: usize,
    /// Queries per item.
    pub nq: usize,
    /// Keys (= values) per item.
    pub nk: usize,
    /// Query/key width.
    pub d: usize,
    /// Value width.
    pub dv: usize,
}

impl AttnDims {
    fn macs(&self) -> usize {
        self.batch * self.nq * self.nk * (self.d + self.dv)
    }
}

/// Fused attention forward: `out [B,nq,dv] = softmax(scale·q kᵀ) v` and the row log-sum-exp
/// `lse [B,nq]` (of the scaled scores) that [`attention_backward`] needs.
///
/// # Panics
/// If a buffer length disagrees with `dims`, or `dims.nk == 0` (a softmax over no keys).
#[track_caller]
pub fn attention_forward(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    dims: AttnDims,
    scale: f32,
) -> (Vec<f32>, Vec<f32>) {
    attention_forward_with(isa(), q, k, v, dims, scale)
}

/// [`attention_forward`] at instruction set `isa` (the scalar path is the test oracle).
///
/// # Panics
/// As [`attention_forward`].
#[track_caller]
fn attention_forward_with(
    isa: Isa,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    dims: AttnDims,
    scale: f32,
) -> (Vec<f32>, Vec<f32>) {
    let AttnDims {
        batch,
        nq,
        nk,
        d,
        dv,
    } = dims;
    assert!(
        nk > 0,
        "attention: no keys (softmax over an empty axis), dims {dims:?}"
    );
    assert!(
        q.len() == batch * nq * d && k.len() == batch * nk * d && v.len() == batch * nk * dv,
        "attention: buffer lengths q {} k {} v {} disagree with {dims:?}",
        q.len(),
        k.len(),
        v.len()
    );
    let mut out = vec![0.0f32; batch * nq * dv];
    let mut lse = vec![0.0f32; batch * nq];
    let rb = balanced_block(nq, ATTN_ROW_BLOCK);
    let mut tasks = Vec::new();
    if nq > 0 && dv > 0 {
        for (b, (ob, lb)) in out.chunks_mut(nq * dv).zip(lse.chunks_mut(nq)).enumerate() {
            for (i, (o, l)) in ob.chunks_mut(rb * dv).zip(lb.chunks_mut(rb)).enumerate() {
                tasks.push((b, i * rb, o, l));
            }
        }
    } else if nq > 0 {
        // dv = 0: no output, but lse is still defined.
        for (b, lb) in lse.chunks_mut(nq).enumerate() {
            for (i, l) in lb.chunks_mut(rb).enumerate() {
                tasks.push((b, i * rb, &mut [][..], l));
            }
        }
    }
    run(tasks, dims.macs() >= PAR_MIN_MACS, |(b, i0, o, l)| {
        let rows = l.len();
        let qb = &q[(b * nq + i0) * d..(b * nq + i0 + rows) * d];
        let kb = &k[b * nk * d..(b + 1) * nk * d];
        let vb = &v[b * nk * dv..(b + 1) * nk * dv];
        with_scratch(rows * nk + rows, |buf| {
            let (s, inv) = buf.split_at_mut(rows * nk);
            mm(
                s,
                rows,
                nk,
                view(qb, rows, d),
                view(kb, nk, d).transpose(),
                scale,
                false,
            );
            softmax_stats(isa, s, nk, l, inv);
            if dv > 0 {
                mm(o, rows, dv, view(s, rows, nk), view(vb, nk, dv), 1.0, false);
                scale_rows(isa, o, dv, inv);
            }
        });
    });
    (out, lse)
}

/// Gradient buffers for [`attention_backward`]; `None` skips that input's work.
pub struct AttnGrads<'a> {
    /// `dq [B,nq,d]` (accumulated into).
    pub dq: Option<&'a mut [f32]>,
    /// `dk [B,nk,d]` (accumulated into).
    pub dk: Option<&'a mut [f32]>,
    /// `dv [B,nk,dv]` (accumulated into).
    pub dv: Option<&'a mut [f32]>,
}

/// Fused attention backward: **adds** the VJP of [`attention_forward`] with cotangent `g`
/// (`[B,nq,dv]`) into the buffers of `grads`. `out` and `lse` are the forward's results.
///
/// # Panics
/// If a buffer length disagrees with `dims`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn attention_backward(
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    g: &[f32],
    dims: AttnDims,
    scale: f32,
    grads: AttnGrads,
) {
    attention_backward_with(isa(), q, k, v, out, lse, g, dims, scale, grads)
}

/// [`attention_backward`] at instruction set `isa`.
///
/// # Panics
/// As [`attention_backward`].
#[allow(clippy::too_many_arguments)]
#[track_caller]
fn attention_backward_with(
    isa: Isa,
    q: &[f32],
    k: &[f32],
    v: &[f32],
    out: &[f32],
    lse: &[f32],
    g: &[f32],
    dims: AttnDims,
    scale: f32,
    grads: AttnGrads,
) {
    let AttnDims {
        batch,
        nq,
        nk,
        d,
        dv,
    } = dims;
    assert!(
        q.len() == batch * nq * d
            && k.len() == batch * nk * d
            && v.len() == batch * nk * dv
            && out.len() == batch * nq * dv
            && g.len() == batch * nq * dv
            && lse.len() == batch * nq,
        "attention backward: buffer lengths q {} k {} v {} out {} lse {} grad {} disagree with {dims:?}",
        q.len(),
        k.len(),
        v.len(),
        out.len(),
        lse.len(),
        g.len()
    );
    let AttnGrads { dq, dk, dv: dvv } = grads;
    for (name, buf, want) in [
        ("dq", dq.as_deref(), batch * nq * d),
        ("dk", dk.as_deref(), batch * nk * d),
        ("dv", dvv.as_deref(), batch * nk * dv),
    ] {
        if let Some(buf) = buf {
            assert_eq!(
                buf.len(),
                want,
                "attention backward: {name} has {} elements, expected {want} for {dims:?}",
                buf.len()
            );
        }
    }
    let need_ds = dq.is_some() || dk.is_some();
    if batch == 0 || nq == 0 || nk == 0 || (!need_ds && dvv.is_none()) {
        return;
    }
    let kb_ = balanced_block(nk, ATTN_KEY_BLOCK);
    let strips = nk.div_ceil(kb_);
    let parallel = dims.macs() >= PAR_MIN_MACS / 2;
    let mut dq_b = pieces(dq, nq * d, batch);
    let mut dk_b = pieces(dk, nk * d, batch);
    let mut dv_b = pieces(dvv, nk * dv, batch);
    // dQ partials of one batch item, one per key strip, summed in strip order.
    let mut partial = if dq_b[0].is_some() {
        vec![0.0f32; strips * nq * d]
    } else {
        Vec::new()
    };
    for b in 0..batch {
        let qb = &q[b * nq * d..(b + 1) * nq * d];
        let kb = &k[b * nk * d..(b + 1) * nk * d];
        let vb = &v[b * nk * dv..(b + 1) * nk * dv];
        let gb = &g[b * nq * dv..(b + 1) * nq * dv];
        let lb = &lse[b * nq..(b + 1) * nq];
        let ob = &out[b * nq * dv..(b + 1) * nq * dv];
        let tasks: Vec<_> = pieces(dk_b[b].take(), kb_ * d, strips)
            .into_iter()
            .zip(pieces(dv_b[b].take(), kb_ * dv, strips))
            .zip(pieces(
                if partial.is_empty() {
                    None
                } else {
                    Some(&mut partial[..])
                },
                nq * d,
                strips,
            ))
            .enumerate()
            .map(|(c, ((dk, dv), p))| (c, dk, dv, p))
            .collect();
        run(tasks, parallel, |(c, dk, dvs, part)| {
            let j0 = c * kb_;
            let w = kb_.min(nk - j0);
            let kc = &kb[j0 * d..(j0 + w) * d];
            let vc = &vb[j0 * dv..(j0 + w) * dv];
            with_scratch(2 * nq * w + nq, |buf| {
                let (p, rest) = buf.split_at_mut(nq * w);
                let (dp, dvec) = rest.split_at_mut(nq * w);
                mm(
                    p,
                    nq,
                    w,
                    view(qb, nq, d),
                    view(kc, w, d).transpose(),
                    scale,
                    false,
                );
                exp_sub_rows(isa, p, w, lb);
                if let Some(dvs) = dvs {
                    mm(
                        dvs,
                        w,
                        dv,
                        view(p, nq, w).transpose(),
                        view(gb, nq, dv),
                        1.0,
                        true,
                    );
                }
                if !need_ds {
                    return;
                }
                mm(
                    dp,
                    nq,
                    w,
                    view(gb, nq, dv),
                    view(vc, w, dv).transpose(),
                    1.0,
                    false,
                );
                strip_d(isa, p, dp, w, gb, ob, vc, dv, dvec);
                ds_rows(isa, p, dp, w, dvec);
                if let Some(dk) = dk {
                    mm(
                        dk,
                        w,
                        d,
                        view(dp, nq, w).transpose(),
                        view(qb, nq, d),
                        scale,
                        true,
                    );
                }
                if let Some(part) = part {
                    mm(part, nq, d, view(dp, nq, w), view(kc, w, d), scale, false);
                }
            });
        });
        if let Some(dqb) = dq_b[b].as_deref_mut() {
            for part in partial.chunks(nq * d) {
                add_into(isa, dqb, part);
            }
        }
    }
}

// ------------------------------------------------------------------ spatial aggregation

/// The exponent factor of the spatial kernel `A = exp(a·dist)`, `a = −1/(2σ)`.
#[inline]
pub fn spatial_factor(sigma: f32) -> f32 {
    -1.0 / (2.0 * sigma)
}

/// `dst[r][..] = exp(a · src[r][..])` for a `rows × w` block read with row stride `stride`.
#[inline(always)]
fn kernel_block_body(src: &[f32], stride: usize, dst: &mut [f32], w: usize, a: f32) {
    for (r, drow) in dst.chunks_exact_mut(w).enumerate() {
        let srow = &src[r * stride..r * stride + w];
        for (o, &x) in drow.iter_mut().zip(srow) {
            *o = exp_rows_f32(x * a);
        }
    }
}
multiversion!(fn kernel_block(src: &[f32], stride: usize, dst: &mut [f32], w: usize, a: f32) => kernel_block_body);

/// `colsum[j] = Σ_r x[r][j]`, rows added in order (the order `sum_axes` uses).
#[inline(always)]
fn col_sums_body(x: &[f32], w: usize, colsum: &mut [f32]) {
    colsum.fill(0.0);
    for row in x.chunks_exact(w) {
        for (s, &v) in colsum.iter_mut().zip(row) {
            *s += v;
        }
    }
}
multiversion!(fn col_sums(x: &[f32], w: usize, colsum: &mut [f32]) => col_sums_body);

/// `x[r][j] /= den[j]`.
#[inline(always)]
fn div_cols_body(x: &mut [f32], w: usize, den: &[f32]) {
    for row in x.chunks_exact_mut(w) {
        for (v, &s) in row.iter_mut().zip(den) {
            *v /= s;
        }
    }
}
multiversion!(fn div_cols(x: &mut [f32], w: usize, den: &[f32]) => div_cols_body);

/// Spatial aggregation forward: `z[b,c,j] = Σ_i v[b,c,i]·A[b,i,j] / Σ_i A[b,i,j]` with
/// `A = exp(−dist/(2σ))`; returns `(z [B,C,N], colsum [B,N])`.
///
/// # Panics
/// If a buffer length disagrees with `(batch, c, n)`.
#[track_caller]
pub fn spatial_aggregate_forward(
    v: &[f32],
    dist: &[f32],
    batch: usize,
    c: usize,
    n: usize,
    sigma: f32,
) -> (Vec<f32>, Vec<f32>) {
    spatial_aggregate_forward_with(isa(), v, dist, batch, c, n, sigma)
}

/// [`spatial_aggregate_forward`] at instruction set `isa`.
///
/// # Panics
/// As [`spatial_aggregate_forward`].
#[track_caller]
fn spatial_aggregate_forward_with(
    isa: Isa,
    v: &[f32],
    dist: &[f32],
    batch: usize,
    c: usize,
    n: usize,
    sigma: f32,
) -> (Vec<f32>, Vec<f32>) {
    assert!(
        v.len() == batch * c * n && dist.len() == batch * n * n,
        "spatial_aggregate: buffer lengths v {} dist {} disagree with B={batch} C={c} N={n}",
        v.len(),
        dist.len()
    );
    let a = spatial_factor(sigma);
    let bw = balanced_block(n, SPATIAL_BLOCK);
    let blocks = n.div_ceil(bw);
    let mut colsum = vec![0.0f32; batch * n];
    let mut tasks = Vec::new();
    if n > 0 {
        for (b, cs) in colsum.chunks_mut(n).enumerate() {
            for (j, cs) in cs.chunks_mut(bw).enumerate() {
                tasks.push((b, j, cs));
            }
        }
    }
    // Each task returns its `C × w` column block of z; blocks are scattered afterwards.
    let mut zblocks: Vec<Vec<f32>> = (0..batch * blocks).map(|_| Vec::new()).collect();
    let work = |(b, j, cs): (usize, usize, &mut [f32])| -> Vec<f32> {
        let w = cs.len();
        let j0 = j * bw;
        let db = &dist[b * n * n..(b + 1) * n * n];
        let vb = &v[b * c * n..(b + 1) * c * n];
        let mut z = vec![0.0f32; c * w];
        with_scratch(n * w, |ab| {
            kernel_block(isa, &db[j0..], n, ab, w, a);
            col_sums(isa, ab, w, cs);
            mm(&mut z, c, w, view(vb, c, n), view(ab, n, w), 1.0, false);
        });
        div_cols(isa, &mut z, w, cs);
        z
    };
    let parallel = batch * c * n * n >= PAR_MIN_MACS && rayon::current_num_threads() > 1;
    let results: Vec<(usize, Vec<f32>)> = if parallel {
        tasks
            .into_par_iter()
            .map(|t| (t.0 * blocks + t.1, work(t)))
            .collect()
    } else {
        tasks
            .into_iter()
            .map(|t| (t.0 * blocks + t.1, work(t)))
            .collect()
    };
    for (i, zb) in results {
        zblocks[i] = zb;
    }
    let mut z = vec![0.0f32; batch * c * n];
    for b in 0..batch {
        for j in 0..blocks {
            let j0 = j * bw;
            let w = bw.min(n - j0);
            let zb = &zblocks[b * blocks + j];
            for ch in 0..c {
                z[(b * c + ch) * n + j0..(b * c + ch) * n + j0 + w]
                    .copy_from_slice(&zb[ch * w..(ch + 1) * w]);
            }
        }
    }
    (z, colsum)
}

/// Spatial aggregation backward: **adds** `dv[b,c,i] += Σ_j g[b,c,j]·A[b,i,j] / colsum[b,j]`
/// into `dv` (`colsum` from the forward). No gradient flows to `dist` or σ (spec §2.5, §5.12).
///
/// # Panics
/// If a buffer length disagrees with `(batch, c, n)`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn spatial_aggregate_backward(
    dist: &[f32],
    colsum: &[f32],
    g: &[f32],
    dv: &mut [f32],
    batch: usize,
    c: usize,
    n: usize,
    sigma: f32,
) {
    spatial_aggregate_backward_with(isa(), dist, colsum, g, dv, batch, c, n, sigma)
}

/// [`spatial_aggregate_backward`] at instruction set `isa`.
///
/// # Panics
/// As [`spatial_aggregate_backward`].
#[allow(clippy::too_many_arguments)]
#[track_caller]
fn spatial_aggregate_backward_with(
    isa: Isa,
    dist: &[f32],
    colsum: &[f32],
    g: &[f32],
    dv: &mut [f32],
    batch: usize,
    c: usize,
    n: usize,
    sigma: f32,
) {
    assert!(
        dist.len() == batch * n * n
            && colsum.len() == batch * n
            && g.len() == batch * c * n
            && dv.len() == batch * c * n,
        "spatial_aggregate backward: buffer lengths dist {} colsum {} grad {} dv {} disagree with B={batch} C={c} N={n}",
        dist.len(),
        colsum.len(),
        g.len(),
        dv.len()
    );
    if batch == 0 || c == 0 || n == 0 {
        return;
    }
    let a = spatial_factor(sigma);
    let bw = balanced_block(n, SPATIAL_BLOCK);
    let blocks = n.div_ceil(bw);
    // G' = g / colsum (per column), the only place the normalisation enters.
    let mut gs = g.to_vec();
    for (gb, cs) in gs.chunks_mut(c * n).zip(colsum.chunks(n)) {
        div_cols(isa, gb, n, cs);
    }
    let gs = &gs;
    let work = |(b, i): (usize, usize)| -> Vec<f32> {
        let i0 = i * bw;
        let h = bw.min(n - i0);
        let db = &dist[(b * n + i0) * n..(b * n + i0 + h) * n];
        let mut out = vec![0.0f32; c * h];
        with_scratch(h * n, |ab| {
            kernel_block(isa, db, n, ab, n, a);
            mm(
                &mut out,
                c,
                h,
                view(&gs[b * c * n..(b + 1) * c * n], c, n),
                view(ab, h, n).transpose(),
                1.0,
                false,
            );
        });
        out
    };
    let tasks: Vec<(usize, usize)> = (0..batch)
        .flat_map(|b| (0..blocks).map(move |i| (b, i)))
        .collect();
    let parallel = batch * c * n * n >= PAR_MIN_MACS && rayon::current_num_threads() > 1;
    let results: Vec<Vec<f32>> = if parallel {
        tasks.par_iter().map(|&t| work(t)).collect()
    } else {
        tasks.iter().map(|&t| work(t)).collect()
    };
    for (&(b, i), blk) in tasks.iter().zip(&results) {
        let i0 = i * bw;
        let h = bw.min(n - i0);
        for ch in 0..c {
            add_into(
                isa,
                &mut dv[(b * c + ch) * n + i0..(b * c + ch) * n + i0 + h],
                &blk[ch * h..(ch + 1) * h],
            );
        }
    }
}

// ------------------------------------------------------------------ pairwise distances

/// One row of the distance matrix: `out[j] = √((x_j−xi)² + (y_j−yi)² + (z_j−zi)²)`.
#[inline(always)]
fn dist_row_body(x: &[f32], y: &[f32], z: &[f32], p: &[f32], out: &mut [f32]) {
    let (xi, yi, zi) = (p[0], p[1], p[2]);
    for j in 0..out.len() {
        let dx = x[j] - xi;
        let dy = y[j] - yi;
        let dz = z[j] - zi;
        out[j] = (dx * dx + dy * dy + dz * dz).sqrt();
    }
}
multiversion!(fn dist_row(x: &[f32], y: &[f32], z: &[f32], p: &[f32], out: &mut [f32]) => dist_row_body);

/// Pairwise Euclidean distances of 3-D points: `points [B, D, N]` (D ≥ 3 coordinate rows, e.g. the
/// homogeneous `[B, 4, N]` of back-projection; rows beyond the third are ignored) →
/// `[B, N, N]` with `out[b,i,j] = ‖P_i − P_j‖₂`, computed as the explicit norm of the difference
/// (exactly symmetric, exactly zero diagonal), as the reference does (spec §2.5.1).
///
/// # Panics
/// If `points.len() != batch·dims·n` or `dims < 3`.
#[track_caller]
pub fn pairwise_distance(points: &[f32], batch: usize, dims: usize, n: usize) -> Vec<f32> {
    pairwise_distance_with(isa(), points, batch, dims, n)
}

/// [`pairwise_distance`] at instruction set `isa`.
///
/// # Panics
/// As [`pairwise_distance`].
#[track_caller]
fn pairwise_distance_with(
    isa: Isa,
    points: &[f32],
    batch: usize,
    dims: usize,
    n: usize,
) -> Vec<f32> {
    assert!(
        dims >= 3 && points.len() == batch * dims * n,
        "pairwise_distance: points have {} elements, expected [B={batch}, D={dims} ≥ 3, N={n}]",
        points.len()
    );
    let mut out = vec![0.0f32; batch * n * n];
    if n == 0 {
        return out;
    }
    let row = |(r, o): (usize, &mut [f32])| {
        let (b, i) = (r / n, r % n);
        let pb = &points[b * dims * n..(b * dims + 3) * n];
        let (x, rest) = pb.split_at(n);
        let (y, z) = rest.split_at(n);
        dist_row(isa, x, y, z, &[x[i], y[i], z[i]], o);
    };
    if out.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(n).enumerate().for_each(row);
    } else {
        out.chunks_mut(n).enumerate().for_each(row);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::kernels::elementwise::exp_f32;

    #[test]
    fn balanced_blocks_split_evenly() {
        assert_eq!(balanced_block(1920, 128), 120);
        assert_eq!(balanced_block(1920, 256), 240);
        assert_eq!(balanced_block(128, 128), 128);
        assert_eq!(balanced_block(129, 128), 65);
        assert_eq!(balanced_block(7, 128), 7);
        assert_eq!(balanced_block(0, 128), 1);
    }

    /// Checks a hand-written `row ← exp(row − sub)` (returning the sum) against [`exp_f32`]
    /// and [`lane_sum`] bit for bit: every regime (normal, subnormal and zero results, both
    /// clamps, overflow, ±inf, NaN, ties of the rounding) plus a dense sweep, at lengths
    /// around the lane widths.
    #[cfg(target_arch = "x86_64")]
    fn check_exp_sub(exp_sub: impl Fn(&mut [f32], f32) -> f32) {
        let mut xs = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            88.722_84,
            88.73,
            100.0,
            -87.0,
            -87.4,
            -100.0,
            -103.9,
            -103.95,
            -103.97,
            -104.0,
            -200.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            0.5 * std::f32::consts::LN_2,
            -1.5 * std::f32::consts::LN_2,
        ];
        let mut x = -110.0f32;
        while x < 95.0 {
            xs.push(x);
            x += 0.013_7;
        }
        for len in [1, 7, 8, 9, 15, 16, 17, 31, 32, 33, 47, xs.len()] {
            for sub in [0.0f32, 1.5, -3.25] {
                let src = &xs[..len];
                let mut row = src.to_vec();
                let sum = exp_sub(&mut row, sub);
                let want: Vec<f32> = src.iter().map(|&v| exp_f32(v - sub)).collect();
                for (i, (&a, &b)) in row.iter().zip(&want).enumerate() {
                    assert!(
                        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                        "x = {} − {sub}: {a:e} vs exp_f32 {b:e}",
                        src[i]
                    );
                }
                let ws = lane_sum(&want);
                assert!(
                    sum.to_bits() == ws.to_bits() || (sum.is_nan() && ws.is_nan()),
                    "len {len}, sub {sub}: sum {sum:e} vs lane_sum {ws:e}"
                );
                // Finite rows (the softmax's case: the max is subtracted) must sum exactly too.
                let finite: Vec<f32> = src.iter().copied().filter(|v| v.is_finite()).collect();
                let mut row = finite.clone();
                let sum = exp_sub(&mut row, sub);
                let ws = lane_sum(&finite.iter().map(|&v| exp_f32(v - sub)).collect::<Vec<_>>());
                assert_eq!(
                    sum.to_bits(),
                    ws.to_bits(),
                    "finite row of {}",
                    finite.len()
                );
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_exp_rows_equal_exp_f32_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        // SAFETY: AVX-512F was detected above.
        check_exp_sub(|row, sub| unsafe { avx512::exp_sub::<true>(row, sub) });
        check_exp_sub(|row, sub| {
            let copy = row.to_vec();
            // SAFETY: as above.
            unsafe { avx512::exp_sub::<false>(row, sub) };
            lane_sum(&copy.iter().map(|&v| exp_f32(v - sub)).collect::<Vec<_>>())
        });
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_exp_rows_equal_exp_f32_bit_for_bit() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return;
        }
        // SAFETY: AVX2 and FMA were detected above.
        check_exp_sub(|row, sub| unsafe { avx2::exp_sub::<true>(row, sub) });
        check_exp_sub(|row, sub| {
            let copy = row.to_vec();
            // SAFETY: as above.
            unsafe { avx2::exp_sub::<false>(row, sub) };
            lane_sum(&copy.iter().map(|&v| exp_f32(v - sub)).collect::<Vec<_>>())
        });
    }

    #[test]
    fn exp_rows_is_bit_identical_to_exp_f32() {
        let mut x = -110.0f32;
        while x < 95.0 {
            assert_eq!(exp_rows_f32(x).to_bits(), exp_f32(x).to_bits(), "x = {x}");
            x += 0.000_731;
        }
        for x in [
            0.0,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            88.722_84,
            -103.9,
            -103.97,
            1e-30,
        ] {
            assert_eq!(exp_rows_f32(x).to_bits(), exp_f32(x).to_bits(), "x = {x}");
        }
        assert!(exp_rows_f32(f32::NAN).is_nan());
    }
}
