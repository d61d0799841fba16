//! Direct (implicit-GEMM) convolution with register-blocked micro-kernels: an AVX-512 one chosen
//! at run time and a portable scalar one with the same blocking (the oracle for the SIMD one).
//!
//! # Layout
//! The input image is zero-padded and, for strides > 1, split into `sh·sw` *phase* planes
//! (`Xph[a][b][i][j] = Xp[i·sh + a][j·sw + b]`), each `Hq×Wq`. On the output grid
//! `q = oy·Wq + ox` (width `Wq ≥ OW`; columns `ox ≥ OW` are garbage and dropped), tap `(ky, kx)`
//! of channel `c` reads `buf[c·cs + off(ky,kx) + q]` — one constant offset per tap. So
//! `Y[o, q] = Σ_{c,t} W[o,c,t] · buf[c·cs + off_t + q]` is a GEMM whose B operand is never copied.
//!
//! * Forward, ≥ 32 output channels: the output-channel-vector tiles of [`super::ovec`]
//!   (3 × 16 channels × 8 positions of one output row; ≈ 15 % faster and no work on the grid's
//!   padding columns).
//! * Forward, 8 to 31 output channels (the stem, the full-resolution 16-channel layers) and
//!   pointwise layers: the position-vector tiles of [`super::rows`] (8 channels × 48
//!   positions of one output row), which store into the output planes directly. Here the layout
//!   is filled one band of output rows at a time, inside the task that computes the band, so it
//!   stays in L2; pointwise layers read their image planes through a small aligned panel.
//! * Forward, fewer output channels: tiles of `MR = 4` output channels × `NR·16 = 96` grid
//!   positions held in 24 zmm accumulators; the reduction runs over input-channel blocks of
//!   [`KC`] channels × all taps.
//! * Backward-data (stride 1): the same kernels on the zero-extended cotangent grid with
//!   transposed weights and mirrored offsets (a "full" correlation), taps in reverse order so
//!   the addresses ascend.
//! * Backward-weight: `dW[o,c,t] = Σ_q G[o,q] · buf[c·cs + off_t + q]`. With ≥ 16 output
//!   channels, tiles of 3 × 16 output channels × 8 (channel, tap) pairs of `ovec` on a
//!   transposed (position-major) copy of the cotangent; below, a tile of 4 output channels × 6
//!   pairs accumulated over chunks of `q` and reduced horizontally.
//!
//! Every output element is reduced by one task in a fixed order, so results do not depend on the
//! thread count. Buffers are zero-initialised and sized so that every (garbage-lane) read stays
//! in bounds; no masks are needed.

use rayon::prelude::*;

use super::geom::{Geom, is_pointwise};
use super::shared::{
    Accum, Grid, Input, Rows, Scratch, SyncPtr, Threads, Weights, l2_budget, pair_offsets,
    round_up, untile,
};
use super::{ovec, rows};
use crate::tensor::kernels::simd::Isa;

/// Output channels per micro-tile.
const MR: usize = 4;
/// 16-float vectors per micro-tile row.
const NR: usize = 6;
/// Grid positions per micro-tile.
const QT: usize = NR * 16;
/// Input channels per reduction block (keeps a tile's input rows in L1).
const KC: usize = 16;
/// Micro-tiles of output channels per task.
const OM: usize = 8;
/// Grid tiles per task.
const QM: usize = 4;
/// (channel, tap) pairs per backward-weight micro-tile.
const NJ: usize = 6;
/// Grid positions per backward-weight chunk.
const QC: usize = 256;

/// The phased, padded input layout.
struct Layout {
    hq: usize,
    wq: usize,
    /// Channel stride (all phase planes of one channel).
    cs: usize,
    /// Tap offsets within a channel, `ky`-major.
    offs: Vec<usize>,
    /// Grid length `OH·Wq`, and rounded up to a whole number of tiles.
    q: usize,
    qpad: usize,
    /// Buffer length (with tail slack for garbage-lane reads).
    len: usize,
}

impl Layout {
    fn new(g: &Geom, c: usize) -> Layout {
        Layout::band(g, c, g.oh)
    }

    /// The layout of a band of `rows` output rows: the phase rows it reads (`rows` plus the
    /// kernel's reach), at most all of them. [`Layout::fill`] with `i0 = r0` fills it for the
    /// band starting at output row `r0`.
    fn band(g: &Geom, c: usize, rows: usize) -> Layout {
        let (sh, sw) = g.stride;
        let (hp, wp) = (g.h + 2 * g.pad.0, g.w + 2 * g.pad.1);
        let wq = wp.div_ceil(sw);
        let hq = if rows >= g.oh {
            hp.div_ceil(sh)
        } else {
            (rows + (g.kh - 1) * g.dil.0 / sh).min(hp.div_ceil(sh))
        };
        let q = rows.min(g.oh) * wq;
        let plane = hq * wq;
        let mut offs = Vec::with_capacity(g.kh * g.kw);
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let (ry, rx) = (ky * g.dil.0, kx * g.dil.1);
                let phase = (ry % sh) * sw + rx % sw;
                offs.push(phase * plane + (ry / sh) * wq + rx / sw);
            }
        }
        let qpad = round_up(q, QT);
        let cs = sh * sw * plane;
        let maxoff = *offs.iter().max().unwrap();
        Layout {
            hq,
            wq,
            cs,
            q,
            qpad,
            len: c * cs + maxoff + qpad + 32,
            offs,
        }
    }

    /// `buf`, filled by [`Layout::fill`], as the input operand of a tile sweep.
    fn input<'a>(&'a self, buf: &'a [f32]) -> Input<'a> {
        Input {
            buf,
            cs: self.cs,
            offs: &self.offs,
        }
    }

    /// Writes image `x` (`[c, h, w]`) and its zero padding into `buf`, overwriting every element
    /// (`buf` may hold stale values: a separate `memset` would double the memory traffic).
    fn fill(&self, isa: Isa, g: &Geom, x: &[f32], buf: &mut [f32]) {
        self.fill_rows(isa, g, x, buf, 0, Threads::Any)
    }

    /// [`Layout::fill`] of the phase rows `i0 .. i0 + hq` (a band layout; rows past the padded
    /// image are zero), in parallel tasks for [`Threads::Any`].
    fn fill_rows(
        &self,
        isa: Isa,
        g: &Geom,
        x: &[f32],
        buf: &mut [f32],
        i0: usize,
        threads: Threads,
    ) {
        let (sh, sw) = g.stride;
        let plane = self.hq * self.wq;
        // One task per (channel, phase row a): the sw phase planes (a, 0..sw) of a channel are
        // contiguous, and a stem with 3 channels still gets 3·sh tasks.
        let f = |(k, dst): (usize, &mut [f32])| {
            let (c, a) = (k / sh, k % sh);
            if (sh, sw) == (1, 1) {
                for (py, drow) in dst.chunks_mut(self.wq).enumerate() {
                    match (i0 + py).checked_sub(g.pad.0).filter(|&y| y < g.h) {
                        Some(y) => {
                            let (l, rest) = drow.split_at_mut(g.pad.1);
                            l.fill(0.0);
                            rest[..g.w].copy_from_slice(&x[(c * g.h + y) * g.w..][..g.w]);
                            rest[g.w..].fill(0.0);
                        }
                        None => drow.fill(0.0),
                    }
                }
                return;
            }
            // Phase plane (a, b) row i is padded row i·sh + a, columns j·sw + b: each element
            // written once, zero borders included (a zero-fill first would double the traffic;
            // per-element div/mod scatter was 35 % of the stem's forward).
            for i in 0..self.hq {
                let y = ((i0 + i) * sh + a)
                    .checked_sub(g.pad.0)
                    .filter(|&y| y < g.h);
                for b in 0..sw {
                    let drow = &mut dst[b * plane + i * self.wq..][..self.wq];
                    let Some(y) = y else {
                        drow.fill(0.0);
                        continue;
                    };
                    let row = &x[(c * g.h + y) * g.w..][..g.w];
                    // Input column of output column j: j·sw + b − pad, inside [0, w) for
                    // j in lo..hi.
                    let lo = g.pad.1.saturating_sub(b).div_ceil(sw).min(self.wq);
                    let hi = (g.w + g.pad.1)
                        .saturating_sub(b)
                        .div_ceil(sw)
                        .clamp(lo, self.wq);
                    drow[..lo].fill(0.0);
                    let first = lo * sw + b - g.pad.1;
                    if sw == 2 {
                        copy_stride2(isa, &row[first..], &mut drow[lo..hi]);
                    } else {
                        let src = row[first..].iter().step_by(sw);
                        for (d, s) in drow[lo..hi].iter_mut().zip(src) {
                            *d = *s;
                        }
                    }
                    drow[hi..].fill(0.0);
                }
            }
        };
        let (chans, tail) = buf.split_at_mut(g.c * self.cs);
        tail.fill(0.0);
        let piece = sw * plane;
        if threads == Threads::Any && chans.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            chans.par_chunks_mut(piece).enumerate().for_each(f);
        } else {
            chans.chunks_mut(piece).enumerate().for_each(f);
        }
    }
}

/// `dst[k] = src[2k]` for every `k < dst.len()` (the column split of a stride-2 layout fill; the
/// scalar element loop was 17 % of the stem's forward).
///
/// # Panics
/// If `src` is shorter than `2·dst.len() − 1`.
fn copy_stride2(isa: Isa, src: &[f32], dst: &mut [f32]) {
    let n = dst.len();
    if n == 0 {
        return;
    }
    assert!(
        src.len() >= 2 * n - 1,
        "copy_stride2: {} < 2·{n} − 1",
        src.len()
    );
    let mut k0 = 0;
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // Whole vectors whose 32-float source window is inside `src`.
        let full = (src.len() / 32).min(n / 16);
        // SAFETY: AVX-512F is supported (isa); vector v reads src[32v .. 32v + 32] and writes
        // dst[16v .. 16v + 16], both in bounds for v < full.
        unsafe { copy_stride2_avx512(src.as_ptr(), dst.as_mut_ptr(), full) };
        k0 = 16 * full;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 {
        let full = (src.len() / 16).min(n / 8);
        // SAFETY: AVX2 is supported (isa); vector v reads src[16v .. 16v + 16] and writes
        // dst[8v .. 8v + 8], both in bounds for v < full.
        unsafe { copy_stride2_avx2(src.as_ptr(), dst.as_mut_ptr(), full) };
        k0 = 8 * full;
    }
    let _ = isa;
    for (d, s) in dst[k0..].iter_mut().zip(src[2 * k0..].iter().step_by(2)) {
        *d = *s;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
/// # Safety
/// `src` must be valid for `32·vectors` reads, `dst` for `16·vectors` writes; AVX-512F.
unsafe fn copy_stride2_avx512(src: *const f32, dst: *mut f32, vectors: usize) {
    use std::arch::x86_64::*;
    unsafe {
        let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        for v in 0..vectors {
            let lo = _mm512_loadu_ps(src.add(32 * v));
            let hi = _mm512_loadu_ps(src.add(32 * v + 16));
            _mm512_storeu_ps(dst.add(16 * v), _mm512_permutex2var_ps(lo, even, hi));
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
/// # Safety
/// `src` must be valid for `16·vectors` reads, `dst` for `8·vectors` writes; AVX2.
unsafe fn copy_stride2_avx2(src: *const f32, dst: *mut f32, vectors: usize) {
    use std::arch::x86_64::*;
    unsafe {
        for v in 0..vectors {
            let lo = _mm256_loadu_ps(src.add(16 * v));
            let hi = _mm256_loadu_ps(src.add(16 * v + 8));
            // Even elements per 128-bit half (lo0 lo2 hi0 hi2 | lo4 lo6 hi4 hi6), then the
            // middle 64-bit pieces swapped.
            let e = _mm256_shuffle_ps::<0x88>(lo, hi);
            let p = _mm256_permute4x64_pd::<0xd8>(_mm256_castps_pd(e));
            _mm256_storeu_ps(dst.add(8 * v), _mm256_castpd_ps(p));
        }
    }
}

/// Weights packed by [`pack_a`] for an `no × nc × nt` product.
struct Packed {
    a: Vec<f32>,
    no: usize,
    nc: usize,
}

/// Packs the weights `w` as `[c-block][o-tile][c][t][MR]` with channel blocks of [`KC`]
/// (the last one shorter) and zero rows for `o ≥ no`: the micro-tile of (o-tile `ot`, block
/// starting at `c0` of `kc` channels) starts at [`a_offset`]`(ot, c0, kc)`. Block-major, so a
/// sweep over all output channels for one channel block (the input-stationary loop of
/// [`gemm_grid`]) reads one contiguous stretch.
fn pack_a(w: Weights) -> Packed {
    let (no, nc, nt) = (w.no, w.nc, w.nt);
    let otiles = no.div_ceil(MR);
    let mut a = vec![0.0f32; otiles * nc * nt * MR];
    if a.is_empty() {
        return Packed { a, no, nc };
    }
    // One channel block per chunk; within it one output row at a time, so the forward layout
    // (`st = 1`, `sc = nt`) reads `w` in runs of `kc·nt`.
    let pack = |(cb, dst): (usize, &mut [f32])| {
        let c0 = cb * KC;
        let kc = KC.min(nc - c0);
        for o in 0..no {
            let (ot, i) = (o / MR, o % MR);
            let tile = &mut dst[ot * kc * nt * MR..][..kc * nt * MR];
            for c in 0..kc {
                for t in 0..nt {
                    tile[(c * nt + t) * MR + i] = w.at(o, c0 + c, t);
                }
            }
        }
    };
    let block = otiles * KC * nt * MR;
    if a.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
        a.par_chunks_mut(block).enumerate().for_each(pack);
    } else {
        a.chunks_mut(block).enumerate().for_each(pack);
    }
    Packed { a, no, nc }
}

/// Start of the packed micro-tile of o-tile `ot` and the channel block at `c0` (`kc` channels)
/// in [`pack_a`]'s layout for `otiles` o-tiles and `nt` taps.
fn a_offset(ot: usize, c0: usize, kc: usize, otiles: usize, nt: usize) -> usize {
    (c0 * otiles + ot * kc) * nt * MR
}

// ------------------------------------------------------------------------------- micro-kernels

/// Forward micro-kernel arguments: `y[i·ldy + q] (+)= Σ_p a[p·MR + i] · b[boffs[p] + q]` for
/// `i < MR`, `q < QT`, over the (channel, tap) pairs `p`.
struct Tile<'a> {
    a: *const f32,
    b: *const f32,
    /// `c·cs + offs[t]` for every (channel, tap) pair of the block, channel-major: one flat
    /// reduction loop (a nested channel × tap loop costs a loop exit per channel).
    boffs: &'a [usize],
    y: *mut f32,
    ldy: usize,
    accum: Accum,
}

/// # Safety
/// Every address described by `t` must be valid (reads of `a`, `b`; reads/writes of `y`).
unsafe fn tile_scalar(t: &Tile) {
    let mut acc = [[0.0f32; QT]; MR];
    unsafe {
        if t.accum == Accum::Add {
            for (i, r) in acc.iter_mut().enumerate() {
                for (q, v) in r.iter_mut().enumerate() {
                    *v = *t.y.add(i * t.ldy + q);
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * MR);
            for (i, r) in acc.iter_mut().enumerate() {
                let w = *ap.add(i);
                for (q, v) in r.iter_mut().enumerate() {
                    *v = w.mul_add(*bp.add(q), *v);
                }
            }
        }
        for (i, r) in acc.iter().enumerate() {
            for (q, v) in r.iter().enumerate() {
                *t.y.add(i * t.ldy + q) = *v;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX-512F.
unsafe fn tile_avx512(t: &Tile) {
    use std::arch::x86_64::*;
    let mut acc = [[_mm512_setzero_ps(); NR]; MR];
    unsafe {
        if t.accum == Accum::Add {
            for (i, r) in acc.iter_mut().enumerate() {
                for (j, v) in r.iter_mut().enumerate() {
                    *v = _mm512_loadu_ps(t.y.add(i * t.ldy + 16 * j));
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * MR);
            let mut xv = [_mm512_setzero_ps(); NR];
            for (j, v) in xv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(bp.add(16 * j));
            }
            for (i, r) in acc.iter_mut().enumerate() {
                let w = _mm512_set1_ps(*ap.add(i));
                for (j, v) in r.iter_mut().enumerate() {
                    *v = _mm512_fmadd_ps(w, xv[j], *v);
                }
            }
        }
        for (i, r) in acc.iter().enumerate() {
            for (j, v) in r.iter().enumerate() {
                _mm512_storeu_ps(t.y.add(i * t.ldy + 16 * j), *v);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// The tile in six passes of `MR` channels × 16 positions (8 ymm accumulators, two input vectors
/// and a broadcast), each over the whole reduction: the block's weights and input rows stay in L1
/// between passes. (Passes of 24 positions, 12 accumulators, use all 16 registers and spill: 43
/// against 95 GFLOP/s in L1, `examples/kprobe`.) Every element sees the same fused multiply–adds
/// in the same order as in [`tile_avx512`], so the two agree bit for bit.
///
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX2 and FMA.
unsafe fn tile_avx2(t: &Tile) {
    use std::arch::x86_64::*;
    const V: usize = 2;
    unsafe {
        for q0 in (0..QT).step_by(8 * V) {
            let mut acc = [[_mm256_setzero_ps(); V]; MR];
            if t.accum == Accum::Add {
                for i in 0..MR {
                    for j in 0..V {
                        acc[i][j] = _mm256_loadu_ps(t.y.add(i * t.ldy + q0 + 8 * j));
                    }
                }
            }
            for (p, &off) in t.boffs.iter().enumerate() {
                let bp = t.b.add(off + q0);
                let ap = t.a.add(p * MR);
                let xv: [__m256; V] = std::array::from_fn(|j| _mm256_loadu_ps(bp.add(8 * j)));
                for i in 0..MR {
                    let w = _mm256_broadcast_ss(&*ap.add(i));
                    for j in 0..V {
                        acc[i][j] = _mm256_fmadd_ps(w, xv[j], acc[i][j]);
                    }
                }
            }
            for i in 0..MR {
                for j in 0..V {
                    _mm256_storeu_ps(t.y.add(i * t.ldy + q0 + 8 * j), acc[i][j]);
                }
            }
        }
    }
}

/// # Safety
/// As [`tile_scalar`]; `isa` must be supported (it is lowered by the caller).
#[inline]
unsafe fn tile(isa: Isa, t: &Tile) {
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx512 {
            return tile_avx512(t);
        }
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx2 {
            return tile_avx2(t);
        }
        let _ = isa;
        tile_scalar(t)
    }
}

/// Backward-weight micro-kernel: `acc[(i·NJ + j)·16 + l] += Σ_{q0} g[i·ldg + q0 + l] ·
/// b[boffs[j] + q0 + l]` over `q0 = 0, 16, …, nq − 16` (lane-wise partial sums, reduced later).
struct DotTile {
    g: *const f32,
    ldg: usize,
    b: *const f32,
    boffs: [usize; NJ],
    nq: usize,
}

/// # Safety
/// Every address described by `t` must be valid for reads.
unsafe fn dot_scalar(t: &DotTile, acc: &mut [f32; MR * NJ * 16]) {
    unsafe {
        for q0 in (0..t.nq).step_by(16) {
            for i in 0..MR {
                for j in 0..NJ {
                    for l in 0..16 {
                        let e = &mut acc[(i * NJ + j) * 16 + l];
                        *e = (*t.g.add(i * t.ldg + q0 + l))
                            .mul_add(*t.b.add(t.boffs[j] + q0 + l), *e);
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// # Safety
/// As [`dot_scalar`], and the CPU must support AVX-512F.
unsafe fn dot_avx512(t: &DotTile, accm: &mut [f32; MR * NJ * 16]) {
    use std::arch::x86_64::*;
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); NJ]; MR];
        for (i, r) in acc.iter_mut().enumerate() {
            for (j, v) in r.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(accm.as_ptr().add((i * NJ + j) * 16));
            }
        }
        for q0 in (0..t.nq).step_by(16) {
            let mut gv = [_mm512_setzero_ps(); MR];
            for (i, v) in gv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(t.g.add(i * t.ldg + q0));
            }
            for j in 0..NJ {
                let xv = _mm512_loadu_ps(t.b.add(t.boffs[j] + q0));
                for i in 0..MR {
                    acc[i][j] = _mm512_fmadd_ps(gv[i], xv, acc[i][j]);
                }
            }
        }
        for (i, r) in acc.iter().enumerate() {
            for (j, v) in r.iter().enumerate() {
                _mm512_storeu_ps(accm.as_mut_ptr().add((i * NJ + j) * 16), *v);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// The dot tile in four passes (lanes 0–7 or 8–15 of each 16-lane partial sum × three pairs:
/// 12 ymm accumulators and four cotangent vectors), each over all of `q`. Per lane the same
/// fused multiply–adds in the same order as [`dot_avx512`].
///
/// # Safety
/// As [`dot_scalar`], and the CPU must support AVX2 and FMA.
unsafe fn dot_avx2(t: &DotTile, accm: &mut [f32; MR * NJ * 16]) {
    use std::arch::x86_64::*;
    const J: usize = 3;
    unsafe {
        for half in 0..2 {
            let h = 8 * half;
            for j0 in (0..NJ).step_by(J) {
                let at = |i: usize, j: usize| (i * NJ + j0 + j) * 16 + h;
                let mut acc = [[_mm256_setzero_ps(); J]; MR];
                for i in 0..MR {
                    for j in 0..J {
                        acc[i][j] = _mm256_loadu_ps(accm.as_ptr().add(at(i, j)));
                    }
                }
                for q0 in (0..t.nq).step_by(16) {
                    let gv: [__m256; MR] =
                        std::array::from_fn(|i| _mm256_loadu_ps(t.g.add(i * t.ldg + q0 + h)));
                    for j in 0..J {
                        let xv = _mm256_loadu_ps(t.b.add(t.boffs[j0 + j] + q0 + h));
                        for i in 0..MR {
                            acc[i][j] = _mm256_fmadd_ps(gv[i], xv, acc[i][j]);
                        }
                    }
                }
                for i in 0..MR {
                    for j in 0..J {
                        _mm256_storeu_ps(accm.as_mut_ptr().add(at(i, j)), acc[i][j]);
                    }
                }
            }
        }
    }
}

/// # Safety
/// As [`dot_scalar`]; `isa` must be supported.
#[inline]
unsafe fn dot(isa: Isa, t: &DotTile, acc: &mut [f32; MR * NJ * 16]) {
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx512 {
            return dot_avx512(t, acc);
        }
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx2 {
            return dot_avx2(t, acc);
        }
        let _ = isa;
        dot_scalar(t, acc)
    }
}

// ------------------------------------------------------------------------------- drivers

/// `y[o][q] = Σ_{c,t} a · b` over the whole grid: `y` is `round_up(no, MR) × qpad`, `a`
/// packed by [`pack_a`], `input` holds its `nc` channels.
fn gemm_grid(isa: Isa, a: &Packed, input: Input, qpad: usize, y: &mut [f32]) {
    let (no, nc) = (a.no, a.nc);
    let Input { buf: b, cs, offs } = input;
    let a = &a.a[..];
    if nc == 0 {
        y.fill(0.0);
        return;
    }
    let nt = offs.len();
    let otiles = no.div_ceil(MR);
    assert!(
        a.len() >= otiles * nc * nt * MR
            && y.len() >= otiles * MR * qpad
            && qpad.is_multiple_of(QT)
            && b.len() >= input.reach(nc, qpad),
        "conv::direct: buffer sizes"
    );
    let boffs = pair_offsets(KC.min(nc), offs, cs);
    let ytr = SyncPtr(y.as_mut_ptr());
    let tasks_o = otiles.div_ceil(OM);
    let qtiles = qpad / QT;
    // Grid tiles per task: the input rows a task reads (all channels) should stay in L2 while
    // the consecutive tasks of the other output-channel blocks reuse them, so wide layers get
    // fewer tiles (rows per tile estimated as ⌈√taps⌉).
    let rows = (nt as f64).sqrt().ceil() as usize;
    let qm = (l2_budget(isa) / (nc * rows * QT * 4)).clamp(1, QM);
    let tasks_q = qtiles.div_ceil(qm);
    let run = |task: usize| {
        // Output-channel blocks vary fastest: neighbouring tasks share their input rows.
        let (tq, tm) = (task / tasks_o, task % tasks_o);
        let (ot0, ot1) = (tm * OM, ((tm + 1) * OM).min(otiles));
        for c0 in (0..nc).step_by(KC) {
            let kc = KC.min(nc - c0);
            for qt in tq * qm..((tq + 1) * qm).min(qtiles) {
                let q0 = qt * QT;
                for ot in ot0..ot1 {
                    let t = Tile {
                        a: a[a_offset(ot, c0, kc, otiles, nt)..].as_ptr(),
                        b: b[c0 * cs + q0..].as_ptr(),
                        boffs: &boffs[..kc * nt],
                        // SAFETY: rows ot·MR..+MR, columns q0..q0+QT of y are inside y
                        // (asserted above) and owned by this task alone.
                        y: unsafe { ytr.get().add(ot * MR * qpad + q0) },
                        ldy: qpad,
                        accum: Accum::after_first(c0),
                    };
                    // SAFETY: a tile reads a[.. + kc·nt·MR], b up to c0·cs + (kc−1)·cs +
                    // max(offs) + q0 + QT ≤ b.len(), and writes its own y region.
                    unsafe { tile(isa, &t) };
                }
            }
        }
    };
    let tasks = tasks_o * tasks_q;
    let work = otiles * MR * qpad * nc * nt;
    if tasks > 1 && work >= 1 << 18 && rayon::current_num_threads() > 1 {
        (0..tasks).into_par_iter().for_each(run);
    } else {
        (0..tasks).for_each(run);
    }
}

/// Non-pointwise forwards with `MR ≤ o <` this many outputs use [`rows`]'s tiles, which
/// store into the output planes directly; from 32 on, the output-channel-vector tiles are faster
/// (32→32 at 96×320 b3 13.2 vs 14.2 ms), below it slower (16→24 7.2 vs 5.3 ms, 32→16 8.3 vs
/// 6.9, the stem 1.55 vs 1.25).
const ROWS_BELOW: usize = 32;

/// Forward convolution (any stride), see the module docs.
pub fn forward(isa: Isa, g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    if is_pointwise(g) {
        return forward_pointwise(isa, g, x, wt, bias);
    }
    if (rows::MR..ROWS_BELOW).contains(&g.o) {
        return forward_rows(isa, g, x, wt, bias);
    }
    if g.o >= ovec::MIN_OUTPUTS {
        return forward_ovec(isa, g, x, wt, bias);
    }
    let lay = Layout::new(g, g.c);
    let kk = g.kh * g.kw;
    let a = pack_a(Weights::forward(wt, g.o, g.c, kk));
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    // Every element is written by the crop below, so the output is not zero-filled first.
    let mut out: Vec<f32> = Vec::with_capacity(g.n * g.o * op);
    let mut buf = Scratch::stale(lay.len);
    // gemm_grid writes every element of y (its first channel block does not accumulate).
    let mut y = Scratch::stale(round_up(g.o, MR) * lay.qpad);
    let spare = &mut out.spare_capacity_mut()[..g.n * g.o * op];
    for b in 0..g.n {
        lay.fill(isa, g, &x[b * g.c * ip..][..g.c * ip], &mut buf);
        gemm_grid(isa, &a, lay.input(&buf), lay.qpad, &mut y);
        let ob = &mut spare[b * g.o * op..][..g.o * op];
        let crop = |(o, dst): (usize, &mut [std::mem::MaybeUninit<f32>])| {
            let bv = bias.map_or(0.0, |bb| bb[o]);
            for oy in 0..g.oh {
                let src = &y[o * lay.qpad + oy * lay.wq..][..g.ow];
                for (d, &s) in dst[oy * g.ow..][..g.ow].iter_mut().zip(src) {
                    d.write(s + bv);
                }
            }
        };
        if ob.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            ob.par_chunks_mut(op.max(1)).enumerate().for_each(crop);
        } else {
            ob.chunks_mut(op.max(1)).enumerate().for_each(crop);
        }
    }
    // SAFETY: the crops wrote all g.n·g.o·op elements (every image, channel, row and column).
    unsafe { out.set_len(g.n * g.o * op) };
    out
}

/// [`forward`] through the position-vector kernels of [`rows`], which store into the output
/// planes directly.
fn forward_rows(isa: Isa, g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let kk = g.kh * g.kw;
    let p = rows::Packed::new(Weights::forward(wt, g.o, g.c, kk));
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    // Bands of output rows whose input layout stays in L2 (a quarter of it) while their tiles
    // run: each task fills its band and computes it, so the layout never goes out to memory
    // (the whole-image layout made the stem's forward memory-bound). At least three bands per
    // thread for balance; the halo rows are filled once per band.
    // One phase row of every phase plane of every channel.
    let wq = (g.w + 2 * g.pad.1).div_ceil(g.stride.1);
    let row_bytes = g.stride.0 * g.stride.1 * wq * g.c * 4;
    let halo = (g.kh - 1) * g.dil.0 / g.stride.0;
    let threads = rayon::current_num_threads();
    let rows = ((l2_budget(isa) / 4 / row_bytes.max(1)).saturating_sub(halo))
        .clamp(1, g.oh.div_ceil(3 * threads).max(1));
    let lay = Layout::band(g, g.c, rows);
    let bands = g.oh.div_ceil(rows);
    let mut out: Vec<f32> = Vec::with_capacity(g.n * g.o * op);
    let optr = SyncPtr(out.as_mut_ptr());
    let run = |k: usize| {
        let (b, band) = (k / bands, k % bands);
        let r0 = band * rows;
        let nr = rows.min(g.oh - r0);
        let mut buf = Scratch::stale(lay.len);
        lay.fill_rows(
            isa,
            g,
            &x[b * g.c * ip..][..g.c * ip],
            &mut buf,
            r0,
            Threads::One,
        );
        let grid = Grid {
            start: 0,
            rows: nr,
            stride: lay.wq,
            len: g.ow,
        };
        // SAFETY: rows r0..r0+nr of image b's g.o planes (plane stride op) are inside `out`'s
        // capacity and written by this task alone.
        unsafe {
            let planes = Rows {
                ptr: optr.add(b * g.o * op + r0 * g.ow),
                ld: op,
                n: g.o,
            };
            rows::forward(isa, &p, lay.input(&buf), grid, bias, planes, Threads::One)
        };
    };
    let tasks = g.n * bands;
    if tasks > 1 && g.macs() >= 1 << 18 && threads > 1 {
        (0..tasks).into_par_iter().for_each(run);
    } else {
        (0..tasks).for_each(run);
    }
    // SAFETY: the bands wrote every row of every output plane of every image.
    unsafe { out.set_len(g.n * g.o * op) };
    out
}

/// Forward of a [pointwise](is_pointwise) convolution by the [`rows`] tiles on the
/// image planes in place: each image is one grid row of `h·w` positions.
fn forward_pointwise(isa: Isa, g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let p = rows::Packed::new(Weights::forward(wt, g.o, g.c, 1));
    let ip = g.h * g.w;
    let grid = Grid {
        start: 0,
        rows: 1,
        stride: ip,
        len: ip,
    };
    let mut out: Vec<f32> = Vec::with_capacity(g.n * g.o * ip);
    let optr = SyncPtr(out.as_mut_ptr());
    for b in 0..g.n {
        // SAFETY: image b's g.o planes of ip elements are inside `out`'s capacity; the call
        // is the only writer.
        unsafe {
            let input = Input {
                buf: &x[b * g.c * ip..][..g.c * ip],
                cs: ip,
                offs: &[0],
            };
            let planes = Rows {
                ptr: optr.add(b * g.o * ip),
                ld: ip,
                n: g.o,
            };
            rows::forward(isa, &p, input, grid, bias, planes, Threads::Any)
        };
    }
    // SAFETY: every plane of every image was written.
    unsafe { out.set_len(g.n * g.o * ip) };
    out
}

/// [`forward`] through the output-channel-vector kernels of [`ovec`].
fn forward_ovec(isa: Isa, g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let lay = Layout::new(g, g.c);
    let kk = g.kh * g.kw;
    let p = ovec::pack(isa, Weights::forward(wt, g.o, g.c, kk));
    let grid = Grid {
        start: 0,
        rows: g.oh,
        stride: lay.wq,
        len: g.ow,
    };
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    let mut out: Vec<f32> = Vec::with_capacity(g.n * g.o * op);
    let mut buf = Scratch::stale(lay.len);
    // gemm_rows writes every element of y.
    let mut y = Scratch::stale(grid.y_len(&p));
    let spare = &mut out.spare_capacity_mut()[..g.n * g.o * op];
    for b in 0..g.n {
        lay.fill(isa, g, &x[b * g.c * ip..][..g.c * ip], &mut buf);
        ovec::gemm_rows(isa, &p, lay.input(&buf), grid, &mut y);
        crop_out(
            isa,
            &y,
            grid,
            op,
            bias,
            &mut spare[b * g.o * op..][..g.o * op],
        );
    }
    // SAFETY: the crops wrote all g.n·g.o·op elements (every image, channel, row and column).
    unsafe { out.set_len(g.n * g.o * op) };
    out
}

/// Writes the accumulators `y` of [`ovec::gemm_rows`] (plus `bias`) into the NCHW output
/// planes `ob` (`planes × op`, `op = grid.rows·grid.len`), 16 channels (one accumulator vector) per
/// task, row by row: each row of `y` is read once, while it is in L1 (a channel-at-a-time crop
/// re-reads every line 16 times).
fn crop_out(
    isa: Isa,
    y: &[f32],
    grid: Grid,
    op: usize,
    bias: Option<&[f32]>,
    ob: &mut [std::mem::MaybeUninit<f32>],
) {
    let planes = Rows {
        ptr: SyncPtr(ob.as_mut_ptr().cast()),
        ld: op,
        n: ob.len() / op.max(1),
    };
    // SAFETY: `Accum::Replace`, so the uninitialised planes are written, never read.
    unsafe { crop(isa, y, grid, planes, bias, Accum::Replace) };
}

/// Adds the accumulators `y` into the planes `db` (`planes × ip`, `ip = grid.rows·grid.len`), as
/// [`crop_out`].
fn crop_add(isa: Isa, y: &[f32], grid: Grid, ip: usize, db: &mut [f32]) {
    let planes = Rows {
        ptr: SyncPtr(db.as_mut_ptr()),
        ld: ip,
        n: db.len() / ip.max(1),
    };
    // SAFETY: db holds `planes.n` initialised planes of ip elements.
    unsafe { crop(isa, y, grid, planes, None, Accum::Add) };
}

/// [`crop_out`] ([`Accum::Replace`]) and [`crop_add`] ([`Accum::Add`]) on the `dst.n` planes
/// of `dst.ld` elements at `dst.ptr`.
///
/// # Safety
/// `dst` must be valid for `dst.n·dst.ld` writes (and reads for [`Accum::Add`]), with
/// `dst.ld = grid.rows·grid.len`.
unsafe fn crop(isa: Isa, y: &[f32], grid: Grid, dst: Rows, bias: Option<&[f32]>, accum: Accum) {
    let (planes, op) = (dst.n, dst.ld);
    crop_tasks(grid, planes, |v, r0, r1| {
        let nl = 16.min(planes - 16 * v);
        let mut bv = [0.0f32; 16];
        if let Some(bb) = bias {
            bv[..nl].copy_from_slice(&bb[16 * v..][..nl]);
        }
        for r in r0..r1 {
            let src = &y[grid.y_index(16 * v, r, 0)..][..grid.len * 16];
            // SAFETY: src holds len·16 values; planes 16v..16v+nl at dst hold op ≥ r·len + len
            // elements (the caller's contract), and rows r0..r1 of them belong to this task.
            unsafe {
                let rows = Rows {
                    ptr: dst.ptr.add(16 * v * op + r * grid.len),
                    ld: op,
                    n: nl,
                };
                untile(isa, src.as_ptr(), grid.len, rows, &bv, accum)
            };
        }
    });
}

/// Runs `f(vector, first row, end row)` over every 16-channel vector of `planes` channels and
/// the rows of `grid`, in parallel tasks of whole rows (at least four per thread when there are
/// few vectors, as for the 16-channel stem and decoder layers).
fn crop_tasks(grid: Grid, planes: usize, f: impl Fn(usize, usize, usize) + Sync) {
    let nvec = planes.div_ceil(16);
    let threads = rayon::current_num_threads();
    let groups = (4 * threads)
        .div_ceil(nvec.max(1))
        .clamp(1, grid.rows.max(1));
    let per = grid.rows.div_ceil(groups).max(1);
    let groups = grid.rows.div_ceil(per);
    let tasks = nvec * groups;
    let run = |t: usize| {
        let (v, gi) = (t / groups, t % groups);
        let (r0, r1) = (gi * per, ((gi + 1) * per).min(grid.rows));
        f(v, r0, r1);
    };
    if planes * grid.rows * grid.len >= 1 << 16 && threads > 1 && tasks > 1 {
        (0..tasks).into_par_iter().for_each(run);
    } else {
        (0..tasks).for_each(run);
    }
}

/// Positions per row of the grid a pointwise convolution is read on in place: a multiple of every
/// tile width, so no tile reads past the last channel's plane.
const PW_ROW: usize = 96;

/// The grid on which a 1×1 stride-1 unpadded convolution with ≥ 16 output channels is computed
/// in place (no padded copy): its image plane as rows of [`PW_ROW`] positions. `None` when the
/// plane is no multiple of that, or the convolution is not such a pointwise one.
fn pointwise_grid(g: &Geom) -> Option<Grid> {
    let plane = g.h * g.w;
    (g.kh == 1
        && g.kw == 1
        && g.stride == (1, 1)
        && g.pad == (0, 0)
        && plane > 0
        && plane.is_multiple_of(PW_ROW))
    .then_some(Grid {
        start: 0,
        rows: plane / PW_ROW,
        stride: PW_ROW,
        len: PW_ROW,
    })
}

/// True when the output-channel-vector kernels compute this 1×1 convolution's weight gradient in
/// place on its image planes: stride 1, no padding, ≥ 16 input and output channels and a plane
/// that is a multiple of 96 positions. (Their forward and input gradient in place were slower
/// than faer's GEMM — BENCHMARKS.md, "Convolution"; the direct forward of pointwise layers is
/// [`rows`]'s, the input gradient goes through the padded layout when `Direct` is asked for
/// explicitly.)
pub fn pointwise_in_place(g: &Geom) -> bool {
    pointwise_grid(g).is_some() && g.o >= ovec::MIN_OUTPUTS && g.c >= ovec::MIN_OUTPUTS
}

/// Weight gradient of a pointwise convolution on its [`pointwise_grid`]: `dw += Σ_b gy_b·x_bᵀ`.
fn pointwise_backward_weight(
    isa: Isa,
    g: &Geom,
    grid: Grid,
    gy: &[f32],
    x: &[f32],
    dw: &mut [f32],
) {
    let ip = g.h * g.w;
    let poff: Vec<usize> = (0..g.c).map(|c| c * ip).collect();
    let mut wg = ovec::WeightGrad::new(isa, g.o, g.c);
    for b in 0..g.n {
        wg.add_image(
            &gy[b * g.o * ip..][..g.o * ip],
            grid,
            &x[b * g.c * ip..][..g.c * ip],
            &poff,
        );
    }
    wg.finish(dw);
}

/// Input gradient for stride 1: `dx += convᵀ(gy)`.
///
/// # Panics
/// If the stride is not 1.
pub fn backward_input(isa: Isa, g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    assert_eq!(
        g.stride,
        (1, 1),
        "conv::direct::backward_input: stride 1 only"
    );
    let wp = g.w + 2 * g.pad.1;
    let kk = g.kh * g.kw;
    // Forward shifts and the largest one.
    let shift: Vec<usize> = (0..kk)
        .map(|t| (t / g.kw) * g.dil.0 * wp + (t % g.kw) * g.dil.1)
        .collect();
    let s_max = *shift.iter().max().unwrap();
    let base = g.pad.0 * wp;
    // Mirrored offsets into the zero-extended cotangent rows, last tap first: ascending
    // addresses within each channel, as in the forward (descending ones measured 15 % slower on
    // 512→512 d4, 71 vs 62 ms per image — the prefetchers follow ascending runs better).
    let offs: Vec<usize> = shift.iter().rev().map(|&s| base + s_max - s).collect();
    let jlen = g.h * wp;
    let jpad = round_up(jlen, QT);
    let lg = base + s_max + jpad + 32;
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    let mut gbuf = Scratch::zeroed(g.o * lg + 32);
    let fill_rows = |gbuf: &mut [f32], b: usize| {
        let gb = &gy[b * g.o * op..][..g.o * op];
        let fill = |(o, dst): (usize, &mut [f32])| {
            for oy in 0..g.oh {
                dst[s_max + oy * wp..][..g.ow].copy_from_slice(&gb[o * op + oy * g.ow..][..g.ow]);
            }
        };
        let rows = &mut gbuf[..g.o * lg];
        if rows.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            rows.par_chunks_mut(lg).enumerate().for_each(fill);
        } else {
            rows.chunks_mut(lg).enumerate().for_each(fill);
        }
    };
    if g.c >= ovec::MIN_OUTPUTS {
        // Weights as [c][o][t]: w[o][c][t] at o·(C·kk) + c·kk + t, taps reversed to match `offs`.
        let p = ovec::pack(isa, Weights::transposed(wt, g.o, g.c, kk));
        let grid = Grid {
            start: g.pad.1,
            rows: g.h,
            stride: wp,
            len: g.w,
        };
        let mut y = Scratch::stale(grid.y_len(&p));
        for b in 0..g.n {
            fill_rows(&mut gbuf, b);
            let input = Input {
                buf: &gbuf,
                cs: lg,
                offs: &offs,
            };
            ovec::gemm_rows(isa, &p, input, grid, &mut y);
            crop_add(isa, &y, grid, ip, &mut dx[b * g.c * ip..][..g.c * ip]);
        }
        return;
    }
    // Weights as [c][o][t]: w[o][c][t] at o·(C·kk) + c·kk + t, taps reversed to match `offs`.
    let a = pack_a(Weights::transposed(wt, g.o, g.c, kk));
    let mut y = Scratch::stale(round_up(g.c, MR) * jpad);
    for b in 0..g.n {
        fill_rows(&mut gbuf, b);
        let input = Input {
            buf: &gbuf,
            cs: lg,
            offs: &offs,
        };
        gemm_grid(isa, &a, input, jpad, &mut y);
        let db = &mut dx[b * g.c * ip..][..g.c * ip];
        let crop = |(c, dst): (usize, &mut [f32])| {
            for iy in 0..g.h {
                let src = &y[c * jpad + iy * wp + g.pad.1..][..g.w];
                for (d, &s) in dst[iy * g.w..][..g.w].iter_mut().zip(src) {
                    *d += s;
                }
            }
        };
        if db.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            db.par_chunks_mut(ip).enumerate().for_each(crop);
        } else {
            db.chunks_mut(ip).enumerate().for_each(crop);
        }
    }
}

/// Weight gradient (any stride): `dw += Σ_b Σ_q G_b[o,q] · buf_b[c·cs + off_t + q]`.
pub fn backward_weight(isa: Isa, g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    if let Some(grid) = pointwise_grid(g).filter(|_| g.o >= ovec::MIN_OUTPUTS) {
        return pointwise_backward_weight(isa, g, grid, gy, x, dw);
    }
    let lay = Layout::new(g, g.c);
    let kk = g.kh * g.kw;
    let npairs = g.c * kk;
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    if g.o >= ovec::MIN_OUTPUTS {
        let poff = pair_offsets(g.c, &lay.offs, lay.cs);
        let mut wg = ovec::WeightGrad::new(isa, g.o, npairs);
        let mut buf = Scratch::stale(lay.len);
        for b in 0..g.n {
            lay.fill(isa, g, &x[b * g.c * ip..][..g.c * ip], &mut buf);
            let grid = Grid {
                start: 0,
                rows: g.oh,
                stride: lay.wq,
                len: g.ow,
            };
            wg.add_image(&gy[b * g.o * op..][..g.o * op], grid, &buf, &poff);
        }
        wg.finish(dw);
        return;
    }
    let jtiles = npairs.div_ceil(NJ);
    let otiles = g.o.div_ceil(MR);
    let qlen = round_up(lay.q, 16);
    // Cotangent on the grid, rows padded to whole tiles of output channels.
    let ldg = qlen + 16;
    let mut gbuf = Scratch::zeroed(otiles * MR * ldg);
    let mut buf = Scratch::stale(lay.len);
    // Pair offsets (c·cs + off_t); padding pairs read channel 0 tap 0 (results dropped).
    let mut poff = pair_offsets(g.c, &lay.offs, lay.cs);
    poff.resize(jtiles * NJ, 0);
    // Tasks: (o-tile block, j-tile block); each owns its part of the tap-major accumulator.
    const OB: usize = 8;
    const JB: usize = 8;
    let (to, tj) = (otiles.div_ceil(OB), jtiles.div_ceil(JB));
    let mut acc = vec![0.0f32; otiles * MR * jtiles * NJ];
    let ldacc = jtiles * NJ;
    for b in 0..g.n {
        let gb = &gy[b * g.o * op..][..g.o * op];
        for o in 0..g.o {
            for oy in 0..g.oh {
                gbuf[o * ldg + oy * lay.wq..][..g.ow]
                    .copy_from_slice(&gb[o * op + oy * g.ow..][..g.ow]);
            }
        }
        lay.fill(isa, g, &x[b * g.c * ip..][..g.c * ip], &mut buf);
        let accp = SyncPtr(acc.as_mut_ptr());
        let (gbuf, buf, poff) = (&gbuf, &buf, &poff);
        let run = |task: usize| {
            let (bo, bj) = (task / tj, task % tj);
            let (ot0, ot1) = (bo * OB, ((bo + 1) * OB).min(otiles));
            let (jt0, jt1) = (bj * JB, ((bj + 1) * JB).min(jtiles));
            // Lane-wise partial sums of this task's tiles, reduced once per image.
            let mut vacc = vec![[0.0f32; MR * NJ * 16]; (ot1 - ot0) * (jt1 - jt0)];
            for q0 in (0..qlen).step_by(QC) {
                let nq = QC.min(qlen - q0);
                for ot in ot0..ot1 {
                    for jt in jt0..jt1 {
                        let mut boffs = [0usize; NJ];
                        boffs.copy_from_slice(&poff[jt * NJ..(jt + 1) * NJ]);
                        let t = DotTile {
                            g: gbuf[ot * MR * ldg + q0..].as_ptr(),
                            ldg,
                            b: buf[q0..].as_ptr(),
                            boffs,
                            nq,
                        };
                        // SAFETY: reads rows ot·MR..+MR of gbuf up to q0 + nq ≤ ldg, and buf up
                        // to max(poff) + qlen ≤ lay.len.
                        unsafe { dot(isa, &t, &mut vacc[(ot - ot0) * (jt1 - jt0) + jt - jt0]) };
                    }
                }
            }
            for ot in ot0..ot1 {
                for jt in jt0..jt1 {
                    let v = &vacc[(ot - ot0) * (jt1 - jt0) + jt - jt0];
                    for i in 0..MR {
                        for j in 0..NJ {
                            // Fixed pairwise order over the 16 lanes.
                            let mut l = [0.0f32; 16];
                            l.copy_from_slice(&v[(i * NJ + j) * 16..][..16]);
                            let mut w = 8;
                            while w > 0 {
                                for k in 0..w {
                                    l[k] += l[k + w];
                                }
                                w /= 2;
                            }
                            // SAFETY: this (o-tile, j-tile) block belongs to this task only.
                            unsafe {
                                *accp.get().add((ot * MR + i) * ldacc + jt * NJ + j) += l[0];
                            }
                        }
                    }
                }
            }
        };
        let tasks = to * tj;
        if tasks > 1 && g.o * npairs * qlen >= 1 << 18 && rayon::current_num_threads() > 1 {
            (0..tasks).into_par_iter().for_each(run);
        } else {
            (0..tasks).for_each(run);
        }
    }
    for o in 0..g.o {
        for p in 0..npairs {
            dw[o * npairs + p] += acc[o * ldacc + p];
        }
    }
}
