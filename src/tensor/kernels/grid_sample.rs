//! Bilinear `grid_sample` (PyTorch `F.grid_sample(mode="bilinear")` semantics), forward and
//! backward, on raw NCHW slices.
//!
//! Coordinate rules (those of PyTorch's vectorised CPU kernel, which produced the parity vectors):
//!
//! * unnormalise: `align_corners = true`: `x = (g + 1)·((W − 1)/2)`; `false`: `x = (g + 1)·(W/2) − 0.5`;
//! * `Padding::Border`: `x` is clamped to `[0, W − 1]` first, and a NaN coordinate becomes 0; the
//!   gradient multiplier is 0 where the clamp is active *including the bounds themselves*
//!   (`x ≤ 0` or `x ≥ W − 1`), as in PyTorch;
//! * `Padding::Zeros`: every tap outside the image reads 0. A NaN or infinite coordinate gives NaN
//!   (the weights are NaN and `0·NaN = NaN`), exactly like PyTorch on the CPU; a huge finite one
//!   gives 0.
//! * value `= v_nw·nw + v_ne·ne + v_sw·sw + v_se·se` with `nw = (1 − dy)(1 − dx)`, … in this order.
//!
//! Work is done in blocks of [`BLOCK`] output pixels: a vectorisable pass computes the four tap
//! offsets, weights and validity of every pixel of the block once, then every channel reuses
//! them (for the forward and the grid gradient: per pixel two vector-gathered 8-byte loads, the
//! top and bottom pair of adjacent values, then a select of the valid taps). All passes are compiled
//! per instruction set ([`multiversion!`](super::simd)); the results are bit-identical for every
//! ISA (no FMA contraction) and thread count.
//!
//! **Image gradient.** The scatter `gimg[tap] += w·gout` is the costly part of the backward
//! (taps of neighbouring pixels collide, so it cannot be a vector scatter). It accumulates into
//! a zeroed scratch buffer with the channels *interleaved* (groups of up to 4 lanes, one small
//! vector read-modify-write per tap for all channels of the group) and a 2-pixel margin on every
//! side, so that taps outside the image need no test: their contributions land in the margin
//! and are dropped. A merge pass then adds the interior to the planar gradient (`gimg +=
//! scratch`) and re-zeroes the rows it touched. Per gradient element the contributions are
//! summed in a fixed order — output pixel ascending (a pixel's four taps are distinct cells) — within each of a
//! fixed number of pixel ranges ([`SPLITS`], chosen from the problem size only, never from the
//! number of threads), and the ranges' sums are added to the gradient in range order. Scratch
//! buffers are kept zeroed in a small pool between calls, so a call only clears the rows it used.
//! The scatter keeps the cells shared with the previous pixel (its ne and se, this pixel's nw
//! and sw when the cell moved one column on) in registers instead of re-loading them: same
//! additions in the same order, two loads fewer per pixel. Block buffers are cache-line aligned
//! so the 16-lane loads never split a line.
//!
//! Backward to a NaN coordinate under `Border` (undefined behaviour in PyTorch's kernel) is
//! defined here as the forward treats it: the coordinate is clamped to 0 with multiplier 0.

use std::sync::Mutex;

use rayon::prelude::*;

use super::simd::{Isa, isa, multiversion};

/// How samples outside the input are treated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// `padding_mode="zeros"`: taps outside the image read 0.
    Zeros,
    /// `padding_mode="border"`: coordinates are clamped into the image.
    Border,
}

/// Output pixels per block of the tap computation (a multiple of 16, the AVX-512 step).
pub const BLOCK: usize = 64;
const _: () = assert!(BLOCK.is_multiple_of(16));

/// Output pixels per image above which the image gradient is accumulated in two independent
/// pixel ranges (second one into its own scratch buffer) so two threads can share the work.
pub const SPLIT_MIN: usize = 1 << 14;

/// Number of pixel ranges the image gradient is accumulated in (fixed by size, never by the
/// number of threads, so results do not depend on it).
pub const SPLITS: usize = 2;

/// Margin (in pixels) of the image-gradient scratch buffer on every side: tap coordinates are
/// clamped to `[−2, size]` (the cell's second tap to `size + 1`), so every tap lands inside.
const MARGIN: usize = 2;

/// Sizes of one `grid_sample` call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Batch.
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Input height.
    pub hi: usize,
    /// Input width.
    pub wi: usize,
    /// Output height (grid rows).
    pub ho: usize,
    /// Output width (grid columns).
    pub wo: usize,
}

/// Per-axis coordinate transform.
#[derive(Clone, Copy)]
struct Axis {
    scale: f32,
    shift: f32,
    max: f32,
    size: f32,
    border: bool,
}

impl Axis {
    fn new(size: usize, align_corners: bool, padding: Padding) -> Axis {
        let (scale, shift) = if align_corners {
            ((size as f32 - 1.0) / 2.0, 0.0)
        } else {
            (size as f32 / 2.0, 0.5)
        };
        Axis {
            scale,
            shift,
            max: size as f32 - 1.0,
            size: size as f32,
            border: padding == Padding::Border,
        }
    }

    /// Source coordinate and `d coordinate / d grid` (branch-free so the loop vectorises).
    #[inline(always)]
    fn apply<const BORDER: bool>(&self, g: f32) -> (f32, f32) {
        let x = (g + 1.0) * self.scale - self.shift;
        if BORDER {
            // `f32::max` returns the other operand for NaN: NaN is clamped to 0 (as PyTorch).
            let inside = (x > 0.0) & (x < self.max);
            (
                x.max(0.0).min(self.max),
                if inside { self.scale } else { 0.0 },
            )
        } else {
            (x, self.scale)
        }
    }
}

/// Tap data of one block of output pixels.
///
/// Cache-line aligned: every array is a multiple of 64 bytes long, so all of them start on a
/// cache line and the 16-lane vector loads of the AVX-512 paths never split one (measured: the
/// forward varied by ≈ 15 % with where the allocator happened to put the box).
#[repr(C, align(64))]
struct Taps {
    /// Offsets of nw, ne, sw, se within one input plane (0 where invalid; inputs of width 1
    /// only).
    off: [[i32; BLOCK]; 4],
    /// Offsets of the top and bottom pair of adjacent values holding the taps (inputs of
    /// width ≥ 2): row clamped into the image, column clamped to `[0, W − 2]`.
    pair: [[i32; BLOCK]; 2],
    /// 1.0 where the column clamp moved the pair (`x0 = −1`: `ne` is the pair's first value;
    /// `x0 = W − 1`: `nw` is its second), else 0.0.
    swap: [f32; BLOCK],
    /// Validity of each tap (1.0 / 0.0).
    ok: [[f32; BLOCK]; 4],
    /// Weights nw, ne, sw, se.
    w: [[f32; BLOCK]; 4],
    /// Distances n (= dy), s (= 1 − dy), w (= dx), e (= 1 − dx), for the grid gradient
    /// (backward only).
    d: [[f32; BLOCK]; 4],
    /// Gradient multipliers (x, y) (backward only).
    mult: [[f32; BLOCK]; 2],
    /// Index of the nw tap in the margin-padded scratch grid (backward only).
    cell: [u32; BLOCK],
}

impl Taps {
    fn new() -> Box<Taps> {
        Box::new(Taps {
            off: [[0; BLOCK]; 4],
            pair: [[0; BLOCK]; 2],
            swap: [0.0; BLOCK],
            ok: [[0.0; BLOCK]; 4],
            w: [[0.0; BLOCK]; 4],
            d: [[0.0; BLOCK]; 4],
            mult: [[0.0; BLOCK]; 2],
            cell: [0; BLOCK],
        })
    }
}

/// A cache-line-aligned block buffer (see [`Taps`]: 16-lane loads that never split a line).
#[repr(C, align(64))]
struct Aligned<T>(T);

impl<T> std::ops::Deref for Aligned<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.0
    }
}

impl<T> std::ops::DerefMut for Aligned<T> {
    fn deref_mut(&mut self) -> &mut T {
        &mut self.0
    }
}

#[derive(Clone, Copy)]
struct Geo {
    ax: Axis,
    ay: Axis,
    wi: usize,
}

impl Geo {
    /// Width of the margin-padded scratch grid.
    fn wp(&self) -> usize {
        self.wi + 2 * MARGIN
    }
}

/// The grid of one block (`2·BLOCK` values; a partial last block is padded with zeros, whose
/// taps are computed and ignored).
type GridBlock = [f32; 2 * BLOCK];

#[inline(always)]
fn taps_loop<const BORDER: bool, const BWD: bool, const PAIR: bool>(
    geo: &Geo,
    grid: &GridBlock,
    t: &mut Taps,
) {
    let (wf, hf) = (geo.ax.size, geo.ay.size);
    let (wi, hi) = (geo.wi as i32, geo.ay.size as i32);
    let wp = geo.wp() as i32;
    for p in 0..BLOCK {
        let (x, mx) = geo.ax.apply::<BORDER>(grid[2 * p]);
        let (y, my) = geo.ay.apply::<BORDER>(grid[2 * p + 1]);
        let xw = x.floor();
        let yn = y.floor();
        let w = x - xw;
        let e = 1.0 - w;
        let n = y - yn;
        let s = 1.0 - n;
        t.w[0][p] = s * e;
        t.w[1][p] = s * w;
        t.w[2][p] = n * e;
        t.w[3][p] = n * w;
        if BWD {
            t.d[0][p] = n;
            t.d[1][p] = s;
            t.d[2][p] = w;
            t.d[3][p] = e;
            t.mult[0][p] = mx;
            t.mult[1][p] = my;
        }
        // Clamp into [−2, size] before converting (NaN → −2): exact small integers whose
        // validity is then an integer range test (both taps stay outside when the cell is
        // entirely left of / right of the image); huge values never overflow.
        let (xc, yc) = (xw.max(-2.0).min(wf), yn.max(-2.0).min(hf));
        // SAFETY: `xc`, `yc` are finite integers in [−2, size] (`max` maps NaN to −2), so the
        // conversion is exact and in range; the unchecked form lets the loop vectorise.
        let (x0, y0) = unsafe { (xc.to_int_unchecked::<i32>(), yc.to_int_unchecked::<i32>()) };
        let (x1, y1) = (x0 + 1, y0 + 1);
        let vx0 = (x0 >= 0) & (x0 < wi);
        let vx1 = (x1 >= 0) & (x1 < wi);
        let vy0 = (y0 >= 0) & (y0 < hi);
        let vy1 = (y1 >= 0) & (y1 < hi);
        let oks = [vx0 & vy0, vx1 & vy0, vx0 & vy1, vx1 & vy1];
        let offs = [y0 * wi + x0, y0 * wi + x1, y1 * wi + x0, y1 * wi + x1];
        for k in 0..4 {
            t.ok[k][p] = if oks[k] { 1.0 } else { 0.0 };
            if !PAIR {
                t.off[k][p] = if oks[k] { offs[k] } else { 0 };
            }
        }
        if PAIR {
            let xb = x0.max(0).min(wi - 2);
            let (yt, yb) = (y0.max(0).min(hi - 1), y1.max(0).min(hi - 1));
            t.pair[0][p] = yt * wi + xb;
            t.pair[1][p] = yb * wi + xb;
            t.swap[p] = if x0 != xb { 1.0 } else { 0.0 };
        }
        if BWD {
            // In [0, (H + 2)·Wp + W + 2]: x0 + MARGIN ≥ 0, y0 + MARGIN ≥ 0.
            t.cell[p] = ((y0 + MARGIN as i32) * wp + x0 + MARGIN as i32) as u32;
        }
    }
}

#[inline(always)]
fn taps_body(geo: &Geo, grid: &GridBlock, t: &mut Taps, bwd: bool) {
    match (geo.ax.border, bwd, geo.wi >= 2) {
        (true, false, true) => taps_loop::<true, false, true>(geo, grid, t),
        (false, false, true) => taps_loop::<false, false, true>(geo, grid, t),
        (true, true, true) => taps_loop::<true, true, true>(geo, grid, t),
        (false, true, true) => taps_loop::<false, true, true>(geo, grid, t),
        (true, false, false) => taps_loop::<true, false, false>(geo, grid, t),
        (false, false, false) => taps_loop::<false, false, false>(geo, grid, t),
        (true, true, false) => taps_loop::<true, true, false>(geo, grid, t),
        (false, true, false) => taps_loop::<false, true, false>(geo, grid, t),
    }
}
multiversion!(fn taps_isa(geo: &Geo, grid: &GridBlock, t: &mut Taps, bwd: bool) => taps_body);

/// Computes the taps of output pixels `[q0, q0 + len)` of `grid_b` (one image's grid).
fn taps_at(isa: Isa, geo: &Geo, grid_b: &[f32], q0: usize, len: usize, t: &mut Taps, bwd: bool) {
    let g = &grid_b[q0 * 2..(q0 + len) * 2];
    if let Ok(full) = <&GridBlock>::try_from(g) {
        taps_isa(isa, geo, full, t, bwd);
    } else {
        let mut pad = [0.0f32; 2 * BLOCK];
        pad[..g.len()].copy_from_slice(g);
        taps_isa(isa, geo, &pad, t, bwd);
    }
}

/// Tap `k` of pixel `p` (0 outside the image).
///
/// Branch-free so the pixel loops vectorise into masked gathers: the load always happens (at
/// offset 0 for an invalid tap) and is then selected away.
#[inline(always)]
fn tap(plane: &[f32], t: &Taps, k: usize, p: usize) -> f32 {
    // A sign-extended i32 index (not `usize`) lets LLVM use 32-bit-index gathers (16 lanes).
    let off = t.off[k][p] as isize;
    debug_assert!((off as usize) < plane.len());
    // SAFETY: `taps_loop` stores offsets `y·W + x` with 0 ≤ x < W, 0 ≤ y < H for valid taps and 0
    // for invalid ones; every caller passes a whole, non-empty `H × W` plane (`check`).
    let v = unsafe { *plane.as_ptr().offset(off) };
    if t.ok[k][p] != 0.0 { v } else { 0.0 }
}

/// The four taps nw, ne, sw, se of pixel `p` (0 outside the image), from two 8-byte loads
/// (pair layout, `W ≥ 2`: half the gathered elements of four separate loads) or four loads.
#[inline(always)]
fn taps4<const PAIR: bool>(plane: &[f32], t: &Taps, p: usize) -> [f32; 4] {
    let [nw, ne, sw, se] = if PAIR {
        let load = |r: usize| {
            let off = t.pair[r][p] as isize;
            debug_assert!(off >= 0 && off as usize + 1 < plane.len());
            // SAFETY: `taps_loop` clamps the pair's row into [0, H) and its first column into
            // [0, W − 2], so both values are inside the `H × W` plane every caller passes.
            let v = unsafe { (plane.as_ptr().offset(off) as *const u64).read_unaligned() };
            (f32::from_bits(v as u32), f32::from_bits((v >> 32) as u32))
        };
        let ((a, b), (c, e)) = (load(0), load(1));
        if t.swap[p] != 0.0 {
            [b, a, e, c]
        } else {
            [a, b, c, e]
        }
    } else {
        // `tap` applies the validity itself.
        return [
            tap(plane, t, 0, p),
            tap(plane, t, 1, p),
            tap(plane, t, 2, p),
            tap(plane, t, 3, p),
        ];
    };
    let ok = |k: usize, v: f32| if t.ok[k][p] != 0.0 { v } else { 0.0 };
    [ok(0, nw), ok(1, ne), ok(2, sw), ok(3, se)]
}

#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn gather_loop<const PAIR: bool>(plane: &[f32], t: &Taps, out: &mut [f32; BLOCK]) {
    for p in 0..BLOCK {
        let [v0, v1, v2, v3] = taps4::<PAIR>(plane, t, p);
        out[p] = v0 * t.w[0][p] + v1 * t.w[1][p] + v2 * t.w[2][p] + v3 * t.w[3][p];
    }
}
#[inline(always)]
fn gather_body(plane: &[f32], t: &Taps, out: &mut [f32; BLOCK], pair: bool) {
    if pair {
        gather_loop::<true>(plane, t, out)
    } else {
        gather_loop::<false>(plane, t, out)
    }
}
multiversion!(fn gather_isa(plane: &[f32], t: &Taps, out: &mut [f32; BLOCK], pair: bool) => gather_body);

/// [`gather_isa`], with the hand-written pair loads on AVX-512 and AVX2.
fn gather(isa: Isa, plane: &[f32], t: &Taps, out: &mut [f32; BLOCK], pair: bool) {
    #[cfg(target_arch = "x86_64")]
    if pair {
        match super::simd::supported(isa) {
            // SAFETY: `supported` confirmed AVX-512F.
            Isa::Avx512 => return unsafe { avx512::gather(plane, t, out) },
            // SAFETY: `supported` confirmed AVX2 and FMA.
            Isa::Avx2 => return unsafe { avx2::gather(plane, t, out) },
            Isa::Scalar => {}
        }
    }
    gather_isa(isa, plane, t, out, pair)
}

/// Hand-written AVX-512 versions of the pair-load loops (LLVM vectorises the portable ones only
/// 8 wide, because of the 8-byte loads): 16 pixels per step, two 8-lane 8-byte gathers per
/// pair row, de-interleaved with `vpermt2ps`. Same operations in the same order as
/// [`taps4`] + [`gather_loop`] / [`grid_grad_loop`], so bit-identical to them.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{BLOCK, Taps};

    /// Swap and validity masks of pixels `p..p + 16` (shared by every channel).
    #[derive(Clone, Copy)]
    struct Masks {
        swap: __mmask16,
        ok: [__mmask16; 4],
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn masks16(t: &Taps, p: usize) -> Masks {
        debug_assert!(p + 16 <= BLOCK);
        // SAFETY: `p + 16 ≤ BLOCK` for the 16-float loads below.
        unsafe {
            let nz = |a: &[f32; BLOCK]| {
                _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(
                    _mm512_loadu_ps(a.as_ptr().add(p)),
                    _mm512_setzero_ps(),
                )
            };
            Masks {
                swap: nz(&t.swap),
                ok: [nz(&t.ok[0]), nz(&t.ok[1]), nz(&t.ok[2]), nz(&t.ok[3])],
            }
        }
    }

    /// nw, ne, sw, se of pixels `p..p + 16` (0 outside the image).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn taps16(plane: &[f32], t: &Taps, p: usize, m: Masks) -> [__m512; 4] {
        debug_assert!(p + 16 <= BLOCK);
        let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
        // SAFETY: `p + 16 ≤ BLOCK` (callers step by 16 over a BLOCK multiple of 16); the pair
        // offsets are clamped so both values of every pair lie inside the plane (`taps_loop`).
        let pairs = |r: usize| unsafe {
            let idx = _mm512_loadu_si512(t.pair[r].as_ptr().add(p) as *const _);
            let base = plane.as_ptr() as *const i64;
            let lo = _mm512_i32gather_epi64::<4>(_mm512_castsi512_si256(idx), base);
            let hi = _mm512_i32gather_epi64::<4>(_mm512_extracti64x4_epi64::<1>(idx), base);
            let (lo, hi) = (_mm512_castsi512_ps(lo), _mm512_castsi512_ps(hi));
            (
                _mm512_permutex2var_ps(lo, even, hi),
                _mm512_permutex2var_ps(lo, odd, hi),
            )
        };
        let ((a, b), (c, e)) = (pairs(0), pairs(1));
        let swap = m.swap;
        let v = [
            _mm512_mask_blend_ps(swap, a, b),
            _mm512_mask_blend_ps(swap, b, a),
            _mm512_mask_blend_ps(swap, c, e),
            _mm512_mask_blend_ps(swap, e, c),
        ];
        [
            _mm512_maskz_mov_ps(m.ok[0], v[0]),
            _mm512_maskz_mov_ps(m.ok[1], v[1]),
            _mm512_maskz_mov_ps(m.ok[2], v[2]),
            _mm512_maskz_mov_ps(m.ok[3], v[3]),
        ]
    }

    /// [`super::gather_loop::<true>`].
    #[target_feature(enable = "avx512f")]
    pub(super) fn gather(plane: &[f32], t: &Taps, out: &mut [f32; BLOCK]) {
        for p in (0..BLOCK).step_by(16) {
            let [v0, v1, v2, v3] = taps16(plane, t, p, masks16(t, p));
            // SAFETY: `p + 16 ≤ BLOCK`.
            unsafe {
                let w = |k: usize| _mm512_loadu_ps(t.w[k].as_ptr().add(p));
                let o = _mm512_add_ps(
                    _mm512_add_ps(
                        _mm512_add_ps(_mm512_mul_ps(v0, w(0)), _mm512_mul_ps(v1, w(1))),
                        _mm512_mul_ps(v2, w(2)),
                    ),
                    _mm512_mul_ps(v3, w(3)),
                );
                _mm512_storeu_ps(out.as_mut_ptr().add(p), o);
            }
        }
    }

    /// [`super::grid_grad_loop::<true>`] for the channels `planes` (channel `c`'s gout is
    /// `gout[c]`), in channel order: the masks, distances and the running `gx`, `gy` stay in
    /// registers across channels (the same additions in the same order as one call per
    /// channel).
    #[target_feature(enable = "avx512f")]
    pub(super) fn grid_grad(
        planes: &[&[f32]],
        t: &Taps,
        gout: &[[f32; BLOCK]; 4],
        gx: &mut [f32; BLOCK],
        gy: &mut [f32; BLOCK],
    ) {
        assert!(planes.len() <= gout.len());
        for p in (0..BLOCK).step_by(16) {
            let m = masks16(t, p);
            // SAFETY: `p + 16 ≤ BLOCK`.
            unsafe {
                let ld = |a: &[f32; BLOCK]| _mm512_loadu_ps(a.as_ptr().add(p));
                let (n, s, w, e) = (ld(&t.d[0]), ld(&t.d[1]), ld(&t.d[2]), ld(&t.d[3]));
                let gxp = gx.as_mut_ptr().add(p);
                let gyp = gy.as_mut_ptr().add(p);
                let (mut ax, mut ay) = (_mm512_loadu_ps(gxp), _mm512_loadu_ps(gyp));
                for (plane, g) in planes.iter().zip(gout) {
                    let [nw, ne, sw, se] = taps16(plane, t, p, m);
                    let g = ld(g);
                    let dx = _mm512_add_ps(
                        _mm512_mul_ps(_mm512_sub_ps(ne, nw), s),
                        _mm512_mul_ps(_mm512_sub_ps(se, sw), n),
                    );
                    let dy = _mm512_add_ps(
                        _mm512_mul_ps(_mm512_sub_ps(sw, nw), e),
                        _mm512_mul_ps(_mm512_sub_ps(se, ne), w),
                    );
                    ax = _mm512_add_ps(ax, _mm512_mul_ps(dx, g));
                    ay = _mm512_add_ps(ay, _mm512_mul_ps(dy, g));
                }
                _mm512_storeu_ps(gxp, ax);
                _mm512_storeu_ps(gyp, ay);
            }
        }
    }
}

/// Hand-written AVX2 versions of the pair-load loops: 8 pixels per step, eight 8-byte loads per
/// pair row inserted into two vectors, de-interleaved with in-lane `vshufps` (the pixels are
/// placed so that no cross-lane shuffle is needed). Same operations in the same order as
/// [`taps4`] + [`gather_loop`] / [`grid_grad_loop`], so bit-identical to them.
/// Plain loads rather than `vpgatherdq`, which was slower than the loads (and, for the forward,
/// than the portable loop) on Zen 3 (BENCHMARKS.md, Vision ops).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{BLOCK, Taps};

    /// Swap and validity masks of pixels `p..p + 8` (all-ones lanes where set).
    #[derive(Clone, Copy)]
    struct Masks {
        swap: __m256,
        ok: [__m256; 4],
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn masks8(t: &Taps, p: usize) -> Masks {
        debug_assert!(p + 8 <= BLOCK);
        // SAFETY: `p + 8 ≤ BLOCK` for the 8-float loads below.
        unsafe {
            let nz = |a: &[f32; BLOCK]| {
                _mm256_cmp_ps::<_CMP_NEQ_UQ>(
                    _mm256_loadu_ps(a.as_ptr().add(p)),
                    _mm256_setzero_ps(),
                )
            };
            Masks {
                swap: nz(&t.swap),
                ok: [nz(&t.ok[0]), nz(&t.ok[1]), nz(&t.ok[2]), nz(&t.ok[3])],
            }
        }
    }

    /// nw, ne, sw, se of pixels `p..p + 8` (0 outside the image).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn taps8(plane: &[f32], t: &Taps, p: usize, m: Masks) -> [__m256; 4] {
        debug_assert!(p + 8 <= BLOCK);
        // SAFETY: `p + 8 ≤ BLOCK` (callers step by 8 over a BLOCK multiple of 16); the pair
        // offsets are clamped so both values of every pair lie inside the plane (`taps_loop`).
        let pairs = |r: usize| unsafe {
            let off = t.pair[r].as_ptr().add(p);
            let base = plane.as_ptr();
            let ld = |k: usize| (base.offset(*off.add(k) as isize) as *const i64).read_unaligned();
            // Pixels 0, 1, 4, 5 in the first vector and 2, 3, 6, 7 in the second: each 128-bit
            // half then holds the pairs that `vshufps` puts in order.
            let lo = _mm256_castsi256_ps(_mm256_setr_epi64x(ld(0), ld(1), ld(4), ld(5)));
            let hi = _mm256_castsi256_ps(_mm256_setr_epi64x(ld(2), ld(3), ld(6), ld(7)));
            (
                _mm256_shuffle_ps::<0b10_00_10_00>(lo, hi),
                _mm256_shuffle_ps::<0b11_01_11_01>(lo, hi),
            )
        };
        let ((a, b), (c, e)) = (pairs(0), pairs(1));
        let swap = m.swap;
        let v = [
            _mm256_blendv_ps(a, b, swap),
            _mm256_blendv_ps(b, a, swap),
            _mm256_blendv_ps(c, e, swap),
            _mm256_blendv_ps(e, c, swap),
        ];
        [
            _mm256_and_ps(m.ok[0], v[0]),
            _mm256_and_ps(m.ok[1], v[1]),
            _mm256_and_ps(m.ok[2], v[2]),
            _mm256_and_ps(m.ok[3], v[3]),
        ]
    }

    /// [`super::gather_loop::<true>`].
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn gather(plane: &[f32], t: &Taps, out: &mut [f32; BLOCK]) {
        for p in (0..BLOCK).step_by(8) {
            let [v0, v1, v2, v3] = taps8(plane, t, p, masks8(t, p));
            // SAFETY: `p + 8 ≤ BLOCK`.
            unsafe {
                let w = |k: usize| _mm256_loadu_ps(t.w[k].as_ptr().add(p));
                let o = _mm256_add_ps(
                    _mm256_add_ps(
                        _mm256_add_ps(_mm256_mul_ps(v0, w(0)), _mm256_mul_ps(v1, w(1))),
                        _mm256_mul_ps(v2, w(2)),
                    ),
                    _mm256_mul_ps(v3, w(3)),
                );
                _mm256_storeu_ps(out.as_mut_ptr().add(p), o);
            }
        }
    }

    /// [`super::grid_grad_loop::<true>`] for the channels `planes` (channel `c`'s gout is
    /// `gout[c]`), in channel order: the masks, distances and the running `gx`, `gy` stay in
    /// registers across channels (the same additions in the same order as one call per
    /// channel).
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn grid_grad(
        planes: &[&[f32]],
        t: &Taps,
        gout: &[[f32; BLOCK]; 4],
        gx: &mut [f32; BLOCK],
        gy: &mut [f32; BLOCK],
    ) {
        assert!(planes.len() <= gout.len());
        for p in (0..BLOCK).step_by(8) {
            let m = masks8(t, p);
            // SAFETY: `p + 8 ≤ BLOCK`.
            unsafe {
                let ld = |a: &[f32; BLOCK]| _mm256_loadu_ps(a.as_ptr().add(p));
                let (n, s, w, e) = (ld(&t.d[0]), ld(&t.d[1]), ld(&t.d[2]), ld(&t.d[3]));
                let gxp = gx.as_mut_ptr().add(p);
                let gyp = gy.as_mut_ptr().add(p);
                let (mut ax, mut ay) = (_mm256_loadu_ps(gxp), _mm256_loadu_ps(gyp));
                for (plane, g) in planes.iter().zip(gout) {
                    let [nw, ne, sw, se] = taps8(plane, t, p, m);
                    let g = ld(g);
                    let dx = _mm256_add_ps(
                        _mm256_mul_ps(_mm256_sub_ps(ne, nw), s),
                        _mm256_mul_ps(_mm256_sub_ps(se, sw), n),
                    );
                    let dy = _mm256_add_ps(
                        _mm256_mul_ps(_mm256_sub_ps(sw, nw), e),
                        _mm256_mul_ps(_mm256_sub_ps(se, ne), w),
                    );
                    ax = _mm256_add_ps(ax, _mm256_mul_ps(dx, g));
                    ay = _mm256_add_ps(ay, _mm256_mul_ps(dy, g));
                }
                _mm256_storeu_ps(gxp, ax);
                _mm256_storeu_ps(gyp, ay);
            }
        }
    }
}

/// `gx, gy += ∂out/∂(x, y) · gout` for one channel (before the multipliers).
#[inline(always)]
fn grid_grad_body(
    plane: &[f32],
    t: &Taps,
    gout: &[f32; BLOCK],
    gx: &mut [f32; BLOCK],
    gy: &mut [f32; BLOCK],
    pair: bool,
) {
    if pair {
        grid_grad_loop::<true>(plane, t, gout, gx, gy)
    } else {
        grid_grad_loop::<false>(plane, t, gout, gx, gy)
    }
}

#[inline(always)]
fn grid_grad_loop<const PAIR: bool>(
    plane: &[f32],
    t: &Taps,
    gout: &[f32; BLOCK],
    gx: &mut [f32; BLOCK],
    gy: &mut [f32; BLOCK],
) {
    for p in 0..BLOCK {
        let [nw, ne, sw, se] = taps4::<PAIR>(plane, t, p);
        let (n, s, w, e) = (t.d[0][p], t.d[1][p], t.d[2][p], t.d[3][p]);
        let g = gout[p];
        gx[p] += ((ne - nw) * s + (se - sw) * n) * g;
        gy[p] += ((sw - nw) * e + (se - ne) * w) * g;
    }
}

/// `acc[tap] += w · g` for the first `len` pixels of the block, `L` interleaved channels per
/// scratch cell, taps in the order nw, ne, sw, se (sequential: taps may collide).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn scatter_body<const L: usize>(
    acc: &mut [f32],
    t: &Taps,
    g: &[[f32; L]; BLOCK],
    len: usize,
    wp: usize,
) {
    // Each cell is updated by a load, `+= w·g` and a 16-byte store, taps in the order nw, sw,
    // ne, se (the four cells of a pixel are distinct, so the order is free; this one keeps LLVM
    // from fusing the adjacent nw and ne updates into one 2-cell access, which the next pixel's
    // 1-cell-shifted access would overlap partially, defeating store-to-load forwarding:
    // measured 0.95 → 1.5 ms backward).
    //
    // Carry: when a pixel's nw cell is the previous pixel's ne cell (the common case of a
    // smooth warp, one column to the right), the nw and sw cells' current values are the ne
    // and se values just stored, kept in registers instead of re-loaded. The arithmetic (and so
    // the result) is exactly that of re-loading them; it only saves two loads per pixel.
    let len = len.min(BLOCK);
    // One bounds check per block: the largest tap cell is the largest nw cell + wp + 1.
    let top = t.cell[..len].iter().fold(0, |m, &c| m.max(c)) as usize;
    assert!(
        len == 0 || (top + wp + 1) * L + L <= acc.len(),
        "grid_sample: scratch too small"
    );
    let ptr = acc.as_mut_ptr();
    // SAFETY (for every `cell` below): `cell ≤ top + wp + 1` and `(top + wp + 1)·L + L ≤
    // acc.len()` (checked above), so `cell·L .. cell·L + L` is inside `acc`; `[f32; L]` has
    // the alignment of `f32`.
    let at = |cell: usize| unsafe { ptr.add(cell * L) as *mut [f32; L] };
    let upd = |old: [f32; L], wk: f32, gp: &[f32; L]| {
        let mut v = old;
        for c in 0..L {
            v[c] += wk * gp[c];
        }
        v
    };
    // `have`: a previous pixel of this block exists (`ne_v`, `se_v` hold its ne, se cells).
    let (mut prev, mut have) = (0usize, false);
    let (mut ne_v, mut se_v) = ([0.0f32; L], [0.0f32; L]);
    for p in 0..len {
        let base = t.cell[p] as usize;
        let gp = &g[p];
        let carried = have && base == prev + 1;
        // SAFETY: see `at`.
        unsafe {
            let nw_old = if carried { ne_v } else { *at(base) };
            let nw = upd(nw_old, t.w[0][p], gp);
            *at(base) = nw;
            let sw_old = if carried { se_v } else { *at(base + wp) };
            let sw = upd(sw_old, t.w[2][p], gp);
            *at(base + wp) = sw;
            ne_v = upd(*at(base + 1), t.w[1][p], gp);
            *at(base + 1) = ne_v;
            se_v = upd(*at(base + wp + 1), t.w[3][p], gp);
            *at(base + wp + 1) = se_v;
        }
        prev = base;
        have = true;
    }
}
/// `rows[c][x] += inner[x·L + c]` for the `CG` channels of one image row.
#[inline(always)]
fn merge_row<const L: usize, const CG: usize>(inner: &[f32], rows: [&mut &mut [f32]; CG]) {
    let wi = inner.len() / L;
    let rows = rows.map(|r| &mut r[..wi]);
    for (x, a) in inner.chunks_exact(L).enumerate() {
        for c in 0..CG {
            rows[c][x] += a[c];
        }
    }
}

/// `gi[c0 + c] += acc[.., c]` over the interior of padded rows `r0..r1` for the `cg` channels of
/// one group, then zeroes those rows of `acc` (margins included).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn merge_body<const L: usize>(
    acc: &mut [f32],
    gi: &mut [f32],
    c0: usize,
    cg: usize,
    hi: usize,
    wi: usize,
    r0: usize,
    r1: usize,
) {
    let wp = wi + 2 * MARGIN;
    let plane = hi * wi;
    for r in r0..r1 {
        let row = &mut acc[r * wp * L..(r + 1) * wp * L];
        if (MARGIN..hi + MARGIN).contains(&r) {
            let y = r - MARGIN;
            let inner = &row[MARGIN * L..(MARGIN + wi) * L];
            let mut planes = gi.chunks_exact_mut(plane).skip(c0);
            let mut rows = [(); L].map(|_| planes.next().map(|p| &mut p[y * wi..(y + 1) * wi]));
            // Constant channel counts: contiguous (interleaved-group) loads, no gathers.
            match (cg.min(L), &mut rows[..]) {
                (1, [Some(a), ..]) => merge_row::<L, 1>(inner, [a]),
                (2, [Some(a), Some(b), ..]) => merge_row::<L, 2>(inner, [a, b]),
                (3, [Some(a), Some(b), Some(c), ..]) => merge_row::<L, 3>(inner, [a, b, c]),
                (4, [Some(a), Some(b), Some(c), Some(e), ..]) => {
                    merge_row::<L, 4>(inner, [a, b, c, e])
                }
                _ => unreachable!("grid_sample: channel group of {cg}"),
            }
        }
        row.fill(0.0);
    }
}
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn merge4_body(
    acc: &mut [f32],
    gi: &mut [f32],
    c0: usize,
    cg: usize,
    hi: usize,
    wi: usize,
    r0: usize,
    r1: usize,
) {
    merge_body::<4>(acc, gi, c0, cg, hi, wi, r0, r1)
}
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn merge1_body(
    acc: &mut [f32],
    gi: &mut [f32],
    c0: usize,
    cg: usize,
    hi: usize,
    wi: usize,
    r0: usize,
    r1: usize,
) {
    merge_body::<1>(acc, gi, c0, cg, hi, wi, r0, r1)
}
multiversion!(#[allow(clippy::too_many_arguments)] fn merge4_isa(acc: &mut [f32], gi: &mut [f32], c0: usize, cg: usize, hi: usize, wi: usize, r0: usize, r1: usize) => merge4_body);
multiversion!(#[allow(clippy::too_many_arguments)] fn merge1_isa(acc: &mut [f32], gi: &mut [f32], c0: usize, cg: usize, hi: usize, wi: usize, r0: usize, r1: usize) => merge1_body);

/// Zeroed scratch buffers kept between calls (every buffer in the pool is all zeros: users
/// re-zero what they wrote before returning one). A buffer lost to a panic is simply dropped.
static SCRATCH: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());

/// Buffers the pool keeps at most (the largest ones).
const SCRATCH_KEEP: usize = 4;

/// An all-zero buffer of at least `len` elements.
fn take_zeroed(len: usize) -> Vec<f32> {
    let mut pool = SCRATCH.lock().unwrap_or_else(|e| e.into_inner());
    let best = (0..pool.len())
        .filter(|&i| pool[i].len() >= len)
        .min_by_key(|&i| pool[i].len());
    match best {
        Some(i) => pool.swap_remove(i),
        None => {
            drop(pool);
            vec![0.0; len]
        }
    }
}

/// Returns an all-zero buffer to the pool.
fn give_zeroed(buf: Vec<f32>) {
    debug_assert!(buf.iter().all(|&v| v == 0.0));
    let mut pool = SCRATCH.lock().unwrap_or_else(|e| e.into_inner());
    pool.push(buf);
    if pool.len() > SCRATCH_KEEP {
        let smallest = (0..pool.len()).min_by_key(|&i| pool[i].len()).unwrap();
        pool.swap_remove(smallest);
    }
}

#[track_caller]
fn check(d: &Dims, input: usize, grid: usize) {
    assert!(
        input == d.n * d.c * d.hi * d.wi && grid == d.n * d.ho * d.wo * 2,
        "grid_sample: slice lengths {input}/{grid} do not match {d:?}"
    );
    assert!(
        d.hi > 0 && d.wi > 0 && (d.hi + 2 * MARGIN) * (d.wi + 2 * MARGIN) <= i32::MAX as usize,
        "grid_sample: input plane {}×{} is empty or too large",
        d.hi,
        d.wi
    );
}

/// The optional image- and grid-gradient slices of one batch item.
type GradSlots<'a> = (Option<&'a mut [f32]>, Option<&'a mut [f32]>);

/// Forward at instruction set `isa`: `out` is `[n, c, ho, wo]`.
///
/// # Panics
/// If a slice length does not match `d`.
#[track_caller]
fn forward_with(
    isa: Isa,
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    padding: Padding,
    align_corners: bool,
) -> Vec<f32> {
    check(d, input.len(), grid.len());
    let geo = Geo {
        ax: Axis::new(d.wi, align_corners, padding),
        ay: Axis::new(d.hi, align_corners, padding),
        wi: d.wi,
    };
    let hw = d.ho * d.wo;
    let plane_in = d.hi * d.wi;
    let total = d.n * d.c * hw;
    // Every element is written exactly once below: no zero fill.
    let mut out: Vec<f32> = Vec::with_capacity(total);
    let blocks_per_img = hw.div_ceil(BLOCK);
    let ptr = super::conv::SyncPtr(out.as_mut_ptr());
    let run = |t: &mut Taps, job: usize| {
        let (b, blk) = (job / blocks_per_img, job % blocks_per_img);
        let p0 = blk * BLOCK;
        let len = (p0 + BLOCK).min(hw) - p0;
        taps_at(
            isa,
            &geo,
            &grid[b * hw * 2..(b + 1) * hw * 2],
            p0,
            len,
            t,
            false,
        );
        let mut o = Aligned([0.0f32; BLOCK]);
        for c in 0..d.c {
            let plane = &input[(b * d.c + c) * plane_in..(b * d.c + c + 1) * plane_in];
            gather(isa, plane, t, &mut o, d.wi >= 2);
            let start = (b * d.c + c) * hw + p0;
            // SAFETY: each job writes out[start .. start + len] for its own (b, block) and
            // channel; these ranges are disjoint across jobs, inside the allocation, and
            // together cover all `total` elements.
            // (A constant length for full blocks: inline vector moves, not a `memcpy` call.)
            unsafe {
                if len == BLOCK {
                    std::ptr::copy_nonoverlapping(o.as_ptr(), ptr.get().add(start), BLOCK)
                } else {
                    std::ptr::copy_nonoverlapping(o.as_ptr(), ptr.get().add(start), len)
                }
            };
        }
    };
    let jobs = d.n * blocks_per_img;
    if total >= super::PAR_MIN_ELEMS {
        (0..jobs)
            .into_par_iter()
            .with_min_len(16)
            .for_each_init(Taps::new, |t, j| run(t, j));
    } else {
        let mut t = Taps::new();
        (0..jobs).for_each(|j| run(&mut t, j));
    }
    // SAFETY: all `total` elements were initialised by the jobs above (which have finished).
    unsafe { out.set_len(total) };
    out
}

/// Forward at the default instruction set.
#[track_caller]
pub fn forward(
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    padding: Padding,
    align_corners: bool,
) -> Vec<f32> {
    forward_with(isa(), d, input, grid, padding, align_corners)
}

/// Channels per interleaved group of the image-gradient scratch buffer.
fn lanes(c: usize) -> usize {
    if c == 1 { 1 } else { 4 }
}

/// Image-gradient scratch of one pixel range: the buffer and the padded rows it wrote.
struct Scratch {
    buf: Vec<f32>,
    rows: (usize, usize),
}

impl Scratch {
    /// Adds the scratch to `gi` (one image's planes) and returns the re-zeroed buffer to the pool.
    fn merge_into(self, isa: Isa, d: &Dims, gi: &mut [f32]) {
        let lanes = lanes(d.c);
        let group = (d.hi + 2 * MARGIN) * (d.wi + 2 * MARGIN) * lanes;
        let (r0, r1) = self.rows;
        let mut buf = self.buf;
        if r0 < r1 {
            for (gidx, acc) in buf
                .chunks_exact_mut(group)
                .take(d.c.div_ceil(lanes))
                .enumerate()
            {
                let c0 = gidx * lanes;
                let cg = (d.c - c0).min(lanes);
                if lanes == 4 {
                    merge4_isa(isa, acc, gi, c0, cg, d.hi, d.wi, r0, r1);
                } else {
                    merge1_isa(isa, acc, gi, c0, cg, d.hi, d.wi, r0, r1);
                }
            }
        }
        give_zeroed(buf);
    }
}

/// One pixel range of one image's backward.
struct RangeJob<'a> {
    /// The level of the hand-written pair loads (already lowered to what the CPU has).
    simd: Isa,
    d: &'a Dims,
    geo: &'a Geo,
    input_b: &'a [f32],
    grid_b: &'a [f32],
    gout_b: &'a [f32],
    p0: usize,
    p1: usize,
}

/// Backward over output pixels `p0..p1` of one image: image-gradient contributions into the
/// scratch `acc` (all channel groups) when given, grid gradient into `ggrid` (that range's
/// `2·(p1 − p0)` values) when given; `cells` receives the smallest and largest nw cell index
/// written (unchanged when nothing was).
#[inline(always)]
fn backward_range_body(
    job: &RangeJob<'_>,
    mut acc: Option<&mut [f32]>,
    mut ggrid: Option<&mut [f32]>,
    cells: &mut (u32, u32),
) {
    let (d, geo) = (job.d, job.geo);
    let hw = d.ho * d.wo;
    let plane_in = d.hi * d.wi;
    let lanes = lanes(d.c);
    let wp = geo.wp();
    let group = (d.hi + 2 * MARGIN) * wp * lanes;
    let groups = d.c.div_ceil(lanes);
    let (mut cmin, mut cmax) = *cells;
    let mut t = Taps::new();
    let mut gx = Aligned([0.0f32; BLOCK]);
    let mut gy = Aligned([0.0f32; BLOCK]);
    let mut gch = Aligned([[0.0f32; BLOCK]; 4]);
    let mut g4 = Aligned([[0.0f32; 4]; BLOCK]);
    let mut g1 = Aligned([[0.0f32; 1]; BLOCK]);
    let mut pad = Aligned([0.0f32; 2 * BLOCK]);
    let mut q0 = job.p0;
    while q0 < job.p1 {
        let len = (q0 + BLOCK).min(job.p1) - q0;
        let g = &job.grid_b[q0 * 2..(q0 + len) * 2];
        match <&GridBlock>::try_from(g) {
            Ok(full) => taps_body(geo, full, &mut t, true),
            Err(_) => {
                pad[..g.len()].copy_from_slice(g);
                pad[g.len()..].fill(0.0);
                taps_body(geo, &pad, &mut t, true);
            }
        }
        if ggrid.is_some() {
            gx.fill(0.0);
            gy.fill(0.0);
        }
        if acc.is_some() {
            for &cell in &t.cell[..len] {
                cmin = cmin.min(cell);
                cmax = cmax.max(cell);
            }
        }
        for gidx in 0..groups {
            let c0 = gidx * lanes;
            let cg = (d.c - c0).min(lanes);
            for (c, ch) in gch.iter_mut().enumerate().take(lanes) {
                if c < cg {
                    let src = &job.gout_b[(c0 + c) * hw + q0..(c0 + c) * hw + q0 + len];
                    match <&[f32; BLOCK]>::try_from(src) {
                        Ok(full) => *ch = *full,
                        Err(_) => ch[..len].copy_from_slice(src),
                    }
                } else {
                    ch.fill(0.0);
                }
            }
            if ggrid.is_some() {
                let plane = |c: usize| &job.input_b[(c0 + c) * plane_in..(c0 + c + 1) * plane_in];
                let planes: [&[f32]; 4] = std::array::from_fn(|c| plane(c.min(cg - 1)));
                match job.simd {
                    // SAFETY: `simd` is lowered to what the CPU has (`supported`).
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx512 if d.wi >= 2 => unsafe {
                        avx512::grid_grad(&planes[..cg], &t, &gch, &mut gx, &mut gy)
                    },
                    // SAFETY: as above.
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx2 if d.wi >= 2 => unsafe {
                        avx2::grid_grad(&planes[..cg], &t, &gch, &mut gx, &mut gy)
                    },
                    _ => {
                        for (plane, ch) in planes.iter().zip(gch.iter()).take(cg) {
                            grid_grad_body(plane, &t, ch, &mut gx, &mut gy, d.wi >= 2);
                        }
                    }
                }
            }
            if let Some(acc) = acc.as_deref_mut() {
                let acc = &mut acc[gidx * group..(gidx + 1) * group];
                if lanes == 4 {
                    for (p, gp) in g4.iter_mut().enumerate() {
                        *gp = [gch[0][p], gch[1][p], gch[2][p], gch[3][p]];
                    }
                    scatter_body::<4>(acc, &t, &g4, len, wp);
                } else {
                    for (gp, &v) in g1.iter_mut().zip(&gch[0]) {
                        gp[0] = v;
                    }
                    scatter_body::<1>(acc, &t, &g1, len, wp);
                }
            }
        }
        if let Some(gg) = ggrid.as_deref_mut() {
            let gg = &mut gg[(q0 - job.p0) * 2..(q0 - job.p0 + len) * 2];
            for (p, o) in gg.chunks_exact_mut(2).enumerate() {
                o[0] += gx[p] * t.mult[0][p];
                o[1] += gy[p] * t.mult[1][p];
            }
        }
        q0 += len;
    }
    *cells = (cmin, cmax);
}
multiversion!(fn backward_range_isa(job: &RangeJob<'_>, acc: Option<&mut [f32]>, ggrid: Option<&mut [f32]>, cells: &mut (u32, u32)) => backward_range_body);

/// [`backward_range_body`] at `isa`, with its scratch buffer taken from the pool when `want_gi`.
fn backward_range(
    isa: Isa,
    job: &RangeJob<'_>,
    want_gi: bool,
    ggrid: Option<&mut [f32]>,
) -> Option<Scratch> {
    let lanes = lanes(job.d.c);
    let wp = job.geo.wp();
    let len = job.d.c.div_ceil(lanes) * (job.d.hi + 2 * MARGIN) * wp * lanes;
    let mut scratch = want_gi.then(|| take_zeroed(len));
    let mut cells = (u32::MAX, 0u32);
    backward_range_isa(
        isa,
        job,
        scratch.as_mut().map(|b| &mut b[..len]),
        ggrid,
        &mut cells,
    );
    scratch.map(|buf| {
        // Rows written: those of the nw taps' cells and the row below (sw, se).
        let (cmin, cmax) = cells;
        let rows = if cmin <= cmax {
            (cmin as usize / wp, cmax as usize / wp + 2)
        } else {
            (0, 0)
        };
        Scratch { buf, rows }
    })
}

/// Backward at instruction set `isa`: accumulates into `ginput` (`[n, c, hi, wi]`) and `ggrid`
/// (`[n, ho, wo, 2]`) where given.
///
/// # Panics
/// If a slice length does not match `d`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
fn backward_with(
    isa: Isa,
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    gout: &[f32],
    padding: Padding,
    align_corners: bool,
    ginput: Option<&mut [f32]>,
    ggrid: Option<&mut [f32]>,
) {
    check(d, input.len(), grid.len());
    let hw = d.ho * d.wo;
    let plane_in = d.hi * d.wi;
    assert_eq!(
        gout.len(),
        d.n * d.c * hw,
        "grid_sample backward: gout length"
    );
    let geo = Geo {
        ax: Axis::new(d.wi, align_corners, padding),
        ay: Axis::new(d.hi, align_corners, padding),
        wi: d.wi,
    };
    let img = d.c * plane_in;
    let split = hw * d.c >= SPLIT_MIN;
    let parallel = d.n * d.c * hw >= super::PAR_MIN_ELEMS;
    // One image: pixel ranges [0, mid) and [mid, hw), merged into `gi` in that order.
    let per_image = |b: usize, gi: Option<&mut [f32]>, gg: Option<&mut [f32]>| {
        let input_b = &input[b * img..(b + 1) * img];
        let grid_b = &grid[b * hw * 2..(b + 1) * hw * 2];
        let gout_b = &gout[b * d.c * hw..(b + 1) * d.c * hw];
        let want_gi = gi.is_some();
        let range = |p0: usize, p1: usize, gg: Option<&mut [f32]>| {
            let job = RangeJob {
                simd: super::simd::supported(isa),
                d,
                geo: &geo,
                input_b,
                grid_b,
                gout_b,
                p0,
                p1,
            };
            backward_range(isa, &job, want_gi, gg)
        };
        let merge = |s: Option<Scratch>, gi: Option<&mut [f32]>| {
            if let (Some(s), Some(gi)) = (s, gi) {
                s.merge_into(isa, d, gi);
            }
        };
        let mut gi = gi;
        if !split {
            let s = range(0, hw, gg);
            merge(s, gi);
            return;
        }
        let mid = (hw / 2).div_ceil(BLOCK) * BLOCK;
        let (gg0, gg1) = match gg {
            Some(g) => {
                let (a, b) = g.split_at_mut(mid * 2);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        if parallel {
            let ((), s1) = rayon::join(
                || {
                    let s0 = range(0, mid, gg0);
                    merge(s0, gi.as_deref_mut());
                },
                || range(mid, hw, gg1),
            );
            merge(s1, gi);
        } else {
            let s0 = range(0, mid, gg0);
            merge(s0, gi.as_deref_mut());
            let s1 = range(mid, hw, gg1);
            merge(s1, gi);
        }
    };
    let gi_chunks: Vec<Option<&mut [f32]>> = match ginput {
        Some(g) => g.chunks_mut(img).map(Some).collect(),
        None => (0..d.n).map(|_| None).collect(),
    };
    let gg_chunks: Vec<Option<&mut [f32]>> = match ggrid {
        Some(g) => g.chunks_mut(hw * 2).map(Some).collect(),
        None => (0..d.n).map(|_| None).collect(),
    };
    let jobs: Vec<(usize, GradSlots<'_>)> =
        gi_chunks.into_iter().zip(gg_chunks).enumerate().collect();
    if parallel {
        jobs.into_par_iter()
            .for_each(|(b, (gi, gg))| per_image(b, gi, gg));
    } else {
        jobs.into_iter()
            .for_each(|(b, (gi, gg))| per_image(b, gi, gg));
    }
}

/// Backward at the default instruction set.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn backward(
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    gout: &[f32],
    padding: Padding,
    align_corners: bool,
    ginput: Option<&mut [f32]>,
    ggrid: Option<&mut [f32]>,
) {
    backward_with(
        isa(),
        d,
        input,
        grid,
        gout,
        padding,
        align_corners,
        ginput,
        ggrid,
    );
}
