//! Direct convolution micro-kernels with **vectors over output positions** that write the NCHW
//! output in place: the forward of [`super::direct`] for layers with 8 to 31 output
//! channels (the 3-channel 7×7 stem, the full-resolution 16-channel layers) and for pointwise
//! layers read on their image planes.
//!
//! A micro-tile holds [`MR`] = 8 output channels × `NV ≤ 3` vectors of 16 consecutive positions
//! of one output row in up to 24 zmm accumulators; every (channel, tap) step loads `NV` input
//! vectors and broadcasts 8 weights. Against the output-channel-vector tiles of
//! [`super::ovec`] this needs no accumulator buffer and no transposing crop (the tiles
//! store straight into the output planes, bias included), and a 16-channel layer fills all
//! eight broadcast rows instead of running the load-bound 1 × 24 tile (stem forward 1.55 →
//! 1.25 ms with the banded layout fill of the caller).
//!
//! Loop order of a task (a run of tiles of 48 positions): tile → input-channel block → o-tile.
//! One block's input rows under the tile stay in L1 for all o-tiles, and the tile's
//! accumulators for all outputs round-trip through L1 between blocks. For pointwise layers
//! (one tap) the block's rows are first copied into a 64-byte-aligned panel: rows a plane apart
//! fall into few L1 sets and every load of an unaligned row splits across two lines (512→64 at
//! 24×80: 1.11 → 1.01 ms, with 128-channel blocks instead of 64).
//!
//! Reads never pass the end of a row (the last vector of a row whose length is no multiple of
//! 16 is loaded and stored under a mask), so the kernels can run on a caller's image planes in
//! place. Every output element is reduced by one task in a fixed order (input-channel blocks in
//! ascending order, each one flat loop over its (channel, tap) pairs), so results do not depend
//! on the thread count.

use rayon::prelude::*;

use super::shared::{Grid, Input, Rows, Scratch, Threads, Weights, pair_offsets};
use crate::tensor::kernels::simd::Isa;

/// Output channels per micro-tile (broadcast rows).
pub(super) const MR: usize = 8;
/// Position vectors per full micro-tile.
const NV: usize = 3;
/// Positions per full micro-tile.
const TW: usize = NV * 16;

/// Input channels per reduction block for `nt` taps: about 64 (channel, tap) steps per tile
/// call or more, so reloading the accumulators between blocks stays small, while one block's
/// input rows under a tile (`kc·nt` rows of 48 floats, reused by every output-channel tile)
/// stay in L1. Pointwise layers read a packed panel and take 128 (measured: 1.02 ms against
/// 1.05 for 64, 1.08 for 256, 1.15 for 32, medians of five).
fn kc_for(nt: usize) -> usize {
    if nt == 1 {
        return 128;
    }
    (64 / nt.max(1)).max(1)
}

/// Packed weights of an `no × nc × nt` product, block-major: `[c-block][o-tile][c][t][MR]`,
/// zero for the output channels `no ≤ o < MR·⌈no/MR⌉`. One reduction block's weights for all
/// o-tiles are one contiguous stretch (o-tile-major stretches put every o-tile's block a whole
/// number of L1 ways apart on a 512-channel layer, where they can evict each other and the
/// input rows).
pub(super) struct Packed {
    a: Vec<f32>,
    no: usize,
    nc: usize,
    nt: usize,
    kc: usize,
}

impl Packed {
    /// Packs the weights `w`.
    pub(super) fn new(w: Weights) -> Packed {
        let (no, nc, nt) = (w.no, w.nc, w.nt);
        let otiles = no.div_ceil(MR);
        let kcb = kc_for(nt);
        let mut p = Packed {
            a: vec![0.0f32; otiles * nc * nt * MR],
            no,
            nc,
            nt,
            kc: kcb,
        };
        for c0 in (0..nc).step_by(kcb) {
            let kc = kcb.min(nc - c0);
            for o in 0..no {
                let (ot, i) = (o / MR, o % MR);
                let at = p.offset(ot, c0);
                let d = &mut p.a[at..][..kc * nt * MR];
                for c in 0..kc {
                    for t in 0..nt {
                        d[(c * nt + t) * MR + i] = w.at(o, c0 + c, t);
                    }
                }
            }
        }
        p
    }

    /// Start of o-tile `ot`'s weights for the reduction block at `c0`.
    fn offset(&self, ot: usize, c0: usize) -> usize {
        let kc = self.kc.min(self.nc - c0);
        (c0 * self.no.div_ceil(MR) + ot * kc) * self.nt * MR
    }
}

/// How a micro-tile's accumulators start.
#[derive(Clone, Copy)]
enum Init {
    /// From zero, or from the per-row bias `bias[i]` of its output channels.
    Bias(Option<*const f32>),
    /// From the values already in the output (a later reduction block).
    Load,
}

/// One micro-tile: for rows `i < rows` and positions `j < n` (`n = 16·(NV−1) + lanes of mask`),
/// `y[i·ldy + j] = init + Σ_p a[p·MR + i] · b[boffs[p] + j]`.
struct Tile<'a> {
    a: *const f32,
    b: *const f32,
    boffs: &'a [usize],
    y: *mut f32,
    ldy: usize,
    /// Valid output rows (the last o-tile of a layer may be partial; its zero weight rows are
    /// computed but not stored).
    rows: usize,
    /// Lanes of the last vector that are inside the row.
    mask: u16,
    init: Init,
}

impl Tile<'_> {
    /// Positions covered by a tile of `nv` vectors.
    fn width(&self, nv: usize) -> usize {
        16 * (nv - 1) + self.mask.count_ones() as usize
    }
}

/// # Safety
/// Every address described by `t` must be valid: reads of `a` (`boffs.len()·MR`), of `b` at
/// `boffs[p] + j` and of the bias, writes (and reads for [`Init::Load`]) of `y` at
/// `i·ldy + j`, for `i < rows`, `j < t.width(NV)`.
unsafe fn tile_scalar<const NVT: usize>(t: &Tile) {
    let n = t.width(NVT);
    let mut acc = [[0.0f32; TW]; MR];
    unsafe {
        for (i, r) in acc.iter_mut().enumerate().take(t.rows) {
            match t.init {
                Init::Bias(b) => r[..n].fill(b.map_or(0.0, |b| *b.add(i))),
                Init::Load => {
                    for (j, v) in r[..n].iter_mut().enumerate() {
                        *v = *t.y.add(i * t.ldy + j);
                    }
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * MR);
            for (i, r) in acc.iter_mut().enumerate() {
                let w = *ap.add(i);
                for (j, v) in r[..n].iter_mut().enumerate() {
                    *v = w.mul_add(*bp.add(j), *v);
                }
            }
        }
        for (i, r) in acc.iter().enumerate().take(t.rows) {
            for (j, v) in r[..n].iter().enumerate() {
                *t.y.add(i * t.ldy + j) = *v;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX-512F. `MASKED` must be true unless
/// `t.mask` is full.
unsafe fn tile_avx512<const NVT: usize, const MASKED: bool>(t: &Tile) {
    use std::arch::x86_64::*;
    let last = NVT - 1;
    unsafe {
        // Loads and stores of vector j; the last one of a masked tile touches only its lanes.
        let load = |p: *const f32, j: usize| {
            if MASKED && j == last {
                _mm512_maskz_loadu_ps(t.mask, p.add(16 * j))
            } else {
                _mm512_loadu_ps(p.add(16 * j))
            }
        };
        let mut acc = [[_mm512_setzero_ps(); NVT]; MR];
        for i in 0..t.rows {
            for j in 0..NVT {
                acc[i][j] = match t.init {
                    Init::Bias(None) => _mm512_setzero_ps(),
                    Init::Bias(Some(b)) => _mm512_set1_ps(*b.add(i)),
                    Init::Load => load(t.y.add(i * t.ldy), j),
                };
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * MR);
            let mut xv = [_mm512_setzero_ps(); NVT];
            for j in 0..NVT {
                xv[j] = load(bp, j);
            }
            for i in 0..MR {
                let w = _mm512_set1_ps(*ap.add(i));
                for j in 0..NVT {
                    acc[i][j] = _mm512_fmadd_ps(w, xv[j], acc[i][j]);
                }
            }
        }
        for i in 0..t.rows {
            let yp = t.y.add(i * t.ldy);
            for j in 0..NVT {
                if MASKED && j == last {
                    _mm512_mask_storeu_ps(yp.add(16 * j), t.mask, acc[i][j]);
                } else {
                    _mm512_storeu_ps(yp.add(16 * j), acc[i][j]);
                }
            }
        }
    }
}

/// Output channels per AVX2 pass.
#[cfg(target_arch = "x86_64")]
const R2: usize = 4;
/// 8-position vectors per AVX2 pass.
#[cfg(target_arch = "x86_64")]
const V2: usize = 2;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// One pass of [`tile_avx2`]: channels `r0 .. r0 + R2` × `V ≤ 2` vectors of 8 positions from
/// `x0` (8 accumulators, the input vectors held and the weights broadcast one at a time); the
/// last vector holds `tail` positions when `MASKED`. Four channels × three vectors (12
/// accumulators) spill with LLVM's allocation: 43 against 95 GFLOP/s in L1 (`examples/kprobe`).
///
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX2 and FMA.
unsafe fn pass_avx2<const V: usize, const MASKED: bool>(
    t: &Tile,
    r0: usize,
    x0: usize,
    tail: usize,
) {
    use std::arch::x86_64::*;
    unsafe {
        let mask = _mm256_cmpgt_epi32(
            _mm256_set1_epi32(tail as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        );
        let last = V - 1;
        let load = |p: *const f32, j: usize| {
            if MASKED && j == last {
                _mm256_maskload_ps(p.add(x0 + 8 * j), mask)
            } else {
                _mm256_loadu_ps(p.add(x0 + 8 * j))
            }
        };
        let valid = R2.min(t.rows - r0);
        let mut acc = [[_mm256_setzero_ps(); V]; R2];
        for i in 0..valid {
            for j in 0..V {
                acc[i][j] = match t.init {
                    Init::Bias(None) => _mm256_setzero_ps(),
                    Init::Bias(Some(b)) => _mm256_set1_ps(*b.add(r0 + i)),
                    Init::Load => load(t.y.add((r0 + i) * t.ldy), j),
                };
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * MR + r0);
            let xv: [__m256; V] = std::array::from_fn(|j| load(bp, j));
            for i in 0..R2 {
                let w = _mm256_broadcast_ss(&*ap.add(i));
                for j in 0..V {
                    acc[i][j] = _mm256_fmadd_ps(w, xv[j], acc[i][j]);
                }
            }
        }
        for i in 0..valid {
            let yp = t.y.add((r0 + i) * t.ldy + x0);
            for j in 0..V {
                if MASKED && j == last {
                    _mm256_maskstore_ps(yp.add(8 * j), mask, acc[i][j]);
                } else {
                    _mm256_storeu_ps(yp.add(8 * j), acc[i][j]);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
/// The tile as passes of 4 channels × up to 16 positions ([`pass_avx2`]), each over the whole
/// reduction block (its input rows and weights stay in L1 between passes); channel passes past
/// the tile's valid rows are skipped. Every stored element sees the same fused multiply–adds in
/// the same order as in [`tile_avx512`], so the two agree bit for bit.
///
/// # Safety
/// As [`tile_scalar`] for `nv` vectors, and the CPU must support AVX2 and FMA.
unsafe fn tile_avx2(t: &Tile, nv: usize) {
    let n = t.width(nv);
    let nvec = n.div_ceil(8);
    let tail = n - 8 * (nvec - 1);
    unsafe {
        for r0 in (0..t.rows).step_by(R2) {
            for v0 in (0..nvec).step_by(V2) {
                let cnt = V2.min(nvec - v0);
                let masked = v0 + cnt == nvec && tail < 8;
                match (cnt, masked) {
                    (2, false) => pass_avx2::<2, false>(t, r0, 8 * v0, tail),
                    (2, true) => pass_avx2::<2, true>(t, r0, 8 * v0, tail),
                    (_, false) => pass_avx2::<1, false>(t, r0, 8 * v0, tail),
                    (_, true) => pass_avx2::<1, true>(t, r0, 8 * v0, tail),
                }
            }
        }
    }
}

/// # Safety
/// As [`tile_scalar`] for `nv` vectors; `isa` must be supported (it is lowered by the caller).
#[inline]
unsafe fn tile(isa: Isa, nv: usize, t: &Tile) {
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx2 {
            return tile_avx2(t, nv);
        }
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx512 {
            let full = t.mask == u16::MAX;
            return match (nv, full) {
                (3, true) => tile_avx512::<3, false>(t),
                (3, false) => tile_avx512::<3, true>(t),
                (2, true) => tile_avx512::<2, false>(t),
                (2, false) => tile_avx512::<2, true>(t),
                (_, true) => tile_avx512::<1, false>(t),
                (_, false) => tile_avx512::<1, true>(t),
            };
        }
        let _ = isa;
        match nv {
            3 => tile_scalar::<3>(t),
            2 => tile_scalar::<2>(t),
            _ => tile_scalar::<1>(t),
        }
    }
}

/// `out[o·ldy + r·len + x] = bias[o] + Σ_{c,t} W[o,c,t] · b[c·cs + offs[t] + start + r·stride + x]`
/// for every output channel `o < p.no`, row `r` and column `x < len` of `grid`, with `b`, `cs`,
/// `offs` from `input` and the planes `out.ptr + o·ldy` (`ldy = out.ld`): every such element
/// is written, in parallel tasks of tiles for [`Threads::Any`].
///
/// # Safety
/// `out` must be valid for writes at every such index, not accessed by anyone else during the
/// call.
///
/// # Panics
/// If `input` is too short for `p` and `grid`, the planes overlap (`ldy < rows·len`), or `out`
/// holds other than `p.no` planes.
pub(super) unsafe fn forward(
    isa: Isa,
    p: &Packed,
    input: Input,
    grid: Grid,
    bias: Option<&[f32]>,
    out: Rows,
    threads: Threads,
) {
    let (no, nc, nt) = (p.no, p.nc, p.nt);
    let Input { buf: b, cs, offs } = input;
    let ldy = out.ld;
    assert_eq!(out.n, no, "conv::rows: {} planes for {no} outputs", out.n);
    let out = out.ptr;
    let op = grid.rows * grid.len;
    assert_eq!(
        offs.len(),
        nt,
        "conv::rows: {} offsets for {nt} taps",
        offs.len()
    );
    assert!(ldy >= op, "conv::rows: plane stride {ldy} < {op}");
    assert!(
        bias.is_none_or(|b| b.len() == no),
        "conv::rows: bias length"
    );
    if op == 0 || no == 0 {
        return;
    }
    if nc > 0 {
        let last = input.reach(nc, grid.start + (grid.rows - 1) * grid.stride + grid.len);
        assert!(
            b.len() >= last,
            "conv::rows: input buffer {} < {last} (cs {cs}, grid {grid:?})",
            b.len()
        );
    }
    let kcb = p.kc;
    let boffs = pair_offsets(kcb.min(nc), offs, cs);
    let otiles = no.div_ceil(MR);
    let tiles_per_row = grid.len.div_ceil(TW);
    let items = grid.rows * tiles_per_row;
    let nthreads = rayon::current_num_threads();
    let per = items.div_ceil(4 * nthreads).max(1);
    let tasks = items.div_ceil(per);
    let pack_panel = nt == 1;
    let poffs: Vec<usize> = (0..kcb).map(|c| c * TW).collect();
    let run = |task: usize| {
        // The panel, 64-byte aligned inside a pooled buffer.
        let mut pbuf = Scratch::stale(if pack_panel { kcb * TW + 16 } else { 0 });
        let pal = pbuf.as_ptr().align_offset(64).min(pbuf.len());
        let panel = &mut pbuf[pal..];
        let (i0, i1) = (task * per, ((task + 1) * per).min(items));
        for item in i0..i1 {
            let (r, x0) = (item / tiles_per_row, (item % tiles_per_row) * TW);
            let n = TW.min(grid.len - x0);
            let mask = match n % 16 {
                0 => u16::MAX,
                k => (1u16 << k) - 1,
            };
            let q = grid.start + r * grid.stride + x0;
            let mut c0 = 0;
            loop {
                let kc = kcb.min(nc - c0);
                // Pointwise: this item's block rows copied to an aligned contiguous panel
                // (aligned loads, and no L1 set conflicts between rows a plane apart).
                if pack_panel {
                    for c in 0..kc {
                        let src = &b[(c0 + c) * cs + q..][..n];
                        panel[c * TW..][..n].copy_from_slice(src);
                    }
                }
                for ot in 0..otiles {
                    let t = Tile {
                        a: p.a[p.offset(ot, c0)..].as_ptr(),
                        b: if pack_panel {
                            panel.as_ptr()
                        } else {
                            b[(c0 * cs + q).min(b.len())..].as_ptr()
                        },
                        boffs: if pack_panel {
                            &poffs[..kc]
                        } else {
                            &boffs[..kc * nt]
                        },
                        // SAFETY: rows ot·MR.. < no, columns x0..x0+n of row r are inside
                        // `out` (the caller's contract) and this task's alone.
                        y: unsafe { out.get().add(ot * MR * ldy + r * grid.len + x0) },
                        ldy,
                        rows: MR.min(no - ot * MR),
                        mask,
                        init: if c0 == 0 {
                            Init::Bias(bias.map(|bb| bb[ot * MR..].as_ptr()))
                        } else {
                            Init::Load
                        },
                    };
                    // SAFETY: reads a[offset .. + kc·nt·MR] inside o-tile ot's stretch, b
                    // up to (nc−1)·cs + max(offs) + q + n ≤ `last` ≤ b.len() (nothing when
                    // nc = 0), bias rows < no; writes this task's output region.
                    unsafe { tile(isa, n.div_ceil(16), &t) };
                }
                c0 += kc;
                if c0 >= nc {
                    break;
                }
            }
        }
    };
    let work = otiles * MR * op * nc * nt;
    if threads == Threads::Any && tasks > 1 && work >= 1 << 18 && nthreads > 1 {
        (0..tasks).into_par_iter().for_each(run);
    } else {
        (0..tasks).for_each(run);
    }
}
