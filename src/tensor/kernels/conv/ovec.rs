//! Direct convolution micro-kernels with **vectors over output channels**: the default for the
//! forward, the stride-1 input gradient and the weight gradient of [`super::direct`] when
//! the product has at least 16 output channels.
//!
//! The input uses [`super::direct`]'s padded, phased layout (`buf[c·cs + off_t + q]`, one
//! constant offset per tap). A micro-tile holds `OV` vectors of 16 output channels × `P`
//! consecutive grid positions of one output row in `OV·P = 24` zmm accumulators; every
//! (channel, tap) step loads `OV` weight vectors and broadcasts `P` input values. Against the
//! 4-channel × 96-position tiles (which load six unaligned input vectors per step, most of them
//! split across cache lines) this runs at ≈ 188 vs 162 GFLOP/s in L1 on this CPU (3 × 8 tiles;
//! 2 × 12 and 1 × 24 cover the remaining 32 or 16 channels at ≈ 179 / 168), and its tiles follow
//! the output rows, so the padding columns of the grid are never computed.
//!
//! AVX2 has 16 ymm registers of 8 lanes, so its tiles have their own shape rather than the
//! AVX-512 tile cut into passes: 12 ymm accumulators over the 2·`OV` 8-channel halves of the
//! block's vectors × 6, 3 or 2 positions ([`tile_width`]), with the broadcasts held and the
//! weights streamed (or, for one vector, the weights held), and blocks of two vectors. In L1
//! (`examples/kprobe`, AMD EPYC) these run at 84–98 GFLOP/s of a ≈ 102 peak; 12-accumulator
//! passes that hold all of a step's weight vectors spill registers and run at ≈ 40. The weight
//! gradient's AVX2 tile is one vector × 6 pairs ([`PJ_AVX2`]).
//!
//! Output channels come in blocks of 3, 2 or 1 vectors ([`blocks_of`]: threes, then 2 + 2 or
//! a last 2 or 1; twos at AVX2). The
//! accumulator buffer `y` is vector-major, `y[((v·rows + r)·rlp + x)·16 + lane]` for output
//! channel `16·v + lane`, row `r` and column `x < rlp` (the row length rounded up to whole tiles
//! of every block); callers transpose it into NCHW while cropping.
//!
//! The weight gradient ([`WeightGrad`]) uses the same scheme with the roles of the reduction
//! swapped: 3 × 16 output channels × 8 (channel, tap) pairs, reduced over the positions of a
//! cotangent transposed to position-major (16 × 16 register transposes, [`retile`]); tasks own
//! ranges of pairs, so every gradient element is summed in one fixed order (images, rows,
//! columns) at any thread count. Against faer on shifted views (the previous path of wide
//! layers): 512→512 d4 237 → 195 ms, 64→64 at 96×320 63 → 48 ms (one thread).
//!
//! Loop order of a forward task (a group of output rows): output-channel block → input-channel
//! block of [`KC`] channels (3×3; [`kc_for`] in general) → row → tile. One block's packed
//! weights (`KC`·taps·48 floats) stay in L1 across the task's rows; the task's input rows (all
//! channels) stay in L2 across the blocks; the weights stream once per task, contiguously.
//! Every output element is reduced by one task in a fixed order, so results do not depend on
//! the thread count.

use rayon::prelude::*;

use super::shared::{
    Accum, Grid, Input, Rows, Scratch, SyncPtr, Weights, l2_budget, pair_offsets, retile, untile,
};
use crate::tensor::kernels::simd::Isa;

/// Products with at least this many output channels use these kernels (below, a 16-channel
/// vector would be mostly padding).
pub(super) const MIN_OUTPUTS: usize = 16;
/// Input channels per reduction block of a 3×3 convolution; other kernel sizes get about as
/// many (channel, tap) steps per block (see [`kc_for`]).
const KC: usize = 16;

/// Input channels per reduction block for `nt` taps: ≈ 144 (channel, tap) steps per tile call
/// as for a 3×3 kernel, so that reloading and storing the 24 accumulators between blocks stays
/// a small part of each call (with 16-channel blocks a 1×1 tile would do it every 16 steps).
/// Multiples of 16, at most 128. (On the 512→64 1×1 layer read in place, 16 and 128 measured
/// the same, 1.33 ms; other kernel sizes than 3×3 and 7×7 are rare in the model.)
fn kc_for(nt: usize) -> usize {
    ((KC * 9 / nt.max(1)) / 16 * 16).clamp(KC, 128)
}
/// Accumulators per micro-tile (`OV·P`).
const ACC: usize = 24;
/// Row lengths are rounded up to a multiple of this (every block's tile width divides it).
const ROW_ROUND: usize = 24;

/// Accumulators per AVX2 micro-tile (ymm registers: 16 in all, the rest hold operands).
const AVX2_ACC: usize = 12;

/// Tile width (positions) of a block of `ov` vectors at `isa`: `OV·P = 24` zmm accumulators
/// for AVX-512 and the scalar oracle, `2·OV·P = 12` ymm ones for AVX2 (2, 3 or 6 positions;
/// every width divides [`ROW_ROUND`]).
const fn tile_width(isa: Isa, ov: usize) -> usize {
    match isa {
        Isa::Avx2 => AVX2_ACC / (2 * ov),
        _ => ACC / ov,
    }
}

/// Packed weights of an `no × nc × nt` product (see [`pack`]).
pub(super) struct Packed {
    a: Vec<f32>,
    /// 16-channel output vectors (`⌈no/16⌉`).
    nvec: usize,
    /// (first vector, vectors) of each output-channel block.
    blocks: Vec<(usize, usize)>,
    nc: usize,
    nt: usize,
    /// Input channels per reduction block ([`kc_for`]).
    kc: usize,
}

impl Packed {
    /// Start of block `(v0, nv)`'s weights for the channel block at `c0`: layout
    /// `[block][c-block][c][t][nv·16]` (block-major, so a task's sweep over one block's channel
    /// blocks reads one contiguous stretch).
    fn offset(&self, v0: usize, nv: usize, c0: usize) -> usize {
        (v0 * self.nc + c0 * nv) * 16 * self.nt
    }
}

/// Output-channel blocks (first vector, vectors) covering `nvec` vectors: threes, with a
/// remainder of 4 as 2 + 2 (measured faster than 3 + 1 on 64 channels); at AVX2, twos and a
/// last one (a 3-vector block's 6 × 2 tile loads 6 weight vectors per step, and its 27 KiB of
/// packed weights per reduction block crowd the 32 KiB L1: 128→128 at 48×160 forward 97 against
/// 90 ms with twos).
fn blocks_of(isa: Isa, nvec: usize) -> Vec<(usize, usize)> {
    let mut blocks = Vec::new();
    let mut v = 0;
    while v < nvec {
        let nv = match (isa, nvec - v) {
            (_, 1) => 1,
            (Isa::Avx2, _) | (_, 2 | 4) => 2,
            _ => 3,
        };
        blocks.push((v, nv));
        v += nv;
    }
    blocks
}

/// Packs the weights `w` for the micro-kernels at `isa`, zero for the output channels
/// `no ≤ o < 16·⌈no/16⌉`.
pub(super) fn pack(isa: Isa, w: Weights) -> Packed {
    let (no, nc, nt) = (w.no, w.nc, w.nt);
    let nvec = no.div_ceil(16);
    let blocks = blocks_of(isa, nvec);
    let mut p = Packed {
        a: Vec::new(),
        nvec,
        blocks,
        nc,
        nt,
        kc: kc_for(nt),
    };
    let kcb = p.kc;
    let mut a = vec![0.0f32; nvec * 16 * nc * nt];
    // Each block's weights are one contiguous stretch; within it, one reduction channel at a time
    // reads a run of `nt` floats for each of the block's outputs: 48 rows of `w` in the forward
    // layout (`sc = nt`, `st = 1`, the lines reused across the block's channels) or one
    // contiguous run in the transposed layout of the input gradient (`so = nt`), never a
    // stride-`nc·nt` gather per element.
    let mut parts = Vec::with_capacity(p.blocks.len());
    let mut rest = a.as_mut_slice();
    for &(v0, nv) in &p.blocks {
        let (head, tail) = rest.split_at_mut(nv * 16 * nc * nt);
        parts.push((v0, nv, head));
        rest = tail;
    }
    let pack_block = |(v0, nv, dst): &mut (usize, usize, &mut [f32])| {
        let (v0, nv) = (*v0, *nv);
        for c0 in (0..nc).step_by(kcb) {
            let kc = kcb.min(nc - c0);
            let d = &mut dst[c0 * nv * 16 * nt..][..kc * nt * nv * 16];
            for c in 0..kc {
                for i in 0..nv {
                    for lane in 0..16.min(no.saturating_sub((v0 + i) * 16)) {
                        let o = (v0 + i) * 16 + lane;
                        for t in 0..nt {
                            d[((c * nt + t) * nv + i) * 16 + lane] = w.at(o, c0 + c, t);
                        }
                    }
                }
            }
        }
    };
    if a_len_parallel(nvec * 16 * nc * nt) {
        parts.par_iter_mut().for_each(pack_block);
    } else {
        parts.iter_mut().for_each(pack_block);
    }
    p.a = a;
    p
}

fn a_len_parallel(n: usize) -> bool {
    n >= 1 << 16 && rayon::current_num_threads() > 1
}

impl Grid {
    /// Row length of the accumulator buffer.
    pub fn rlp(&self) -> usize {
        self.len.div_ceil(ROW_ROUND) * ROW_ROUND
    }

    /// Elements of the accumulator buffer for `nvec` output vectors.
    pub fn y_len(&self, p: &Packed) -> usize {
        p.nvec * self.rows * self.rlp() * 16
    }

    /// Index of output channel `o`, row `r`, column `x` in the accumulator buffer.
    #[inline]
    pub fn y_index(&self, o: usize, r: usize, x: usize) -> usize {
        (((o / 16) * self.rows + r) * self.rlp() + x) * 16 + o % 16
    }
}

/// One micro-tile: `y[i·ldv + j·16 + lane] (+)= Σ_p a[(p·OV + i)·16 + lane] · b[boffs[p] + j]`.
struct Tile<'a> {
    a: *const f32,
    b: *const f32,
    boffs: &'a [usize],
    y: *mut f32,
    ldv: usize,
    accum: Accum,
}

/// # Safety
/// Every address described by `t` must be valid.
unsafe fn tile_scalar<const OV: usize, const P: usize>(t: &Tile) {
    let mut acc = [[[0.0f32; 16]; P]; OV];
    unsafe {
        if t.accum == Accum::Add {
            for (i, r) in acc.iter_mut().enumerate() {
                for (j, v) in r.iter_mut().enumerate() {
                    for (l, e) in v.iter_mut().enumerate() {
                        *e = *t.y.add(i * t.ldv + j * 16 + l);
                    }
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * OV * 16);
            for j in 0..P {
                let x = *bp.add(j);
                for (i, r) in acc.iter_mut().enumerate() {
                    for (l, e) in r[j].iter_mut().enumerate() {
                        *e = (*ap.add(i * 16 + l)).mul_add(x, *e);
                    }
                }
            }
        }
        for (i, r) in acc.iter().enumerate() {
            for (j, v) in r.iter().enumerate() {
                for (l, e) in v.iter().enumerate() {
                    *t.y.add(i * t.ldv + j * 16 + l) = *e;
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX-512F.
unsafe fn tile_avx512<const OV: usize, const P: usize>(t: &Tile) {
    use std::arch::x86_64::*;
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); P]; OV];
        if t.accum == Accum::Add {
            for i in 0..OV {
                for j in 0..P {
                    acc[i][j] = _mm512_loadu_ps(t.y.add(i * t.ldv + j * 16));
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * OV * 16);
            let mut wv = [_mm512_setzero_ps(); OV];
            for i in 0..OV {
                wv[i] = _mm512_loadu_ps(ap.add(16 * i));
            }
            for j in 0..P {
                let x = _mm512_set1_ps(*bp.add(j));
                for i in 0..OV {
                    acc[i][j] = _mm512_fmadd_ps(wv[i], x, acc[i][j]);
                }
            }
        }
        for i in 0..OV {
            for j in 0..P {
                _mm512_storeu_ps(t.y.add(i * t.ldv + j * 16), acc[i][j]);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // acc[k][q] with both indices reads clearer in a micro-kernel
/// The AVX2 tile of a block of 2 or 3 vectors: its `K = 2·OV` 8-channel vectors × `Q`
/// positions (`K·Q = 12` accumulators), the `Q` broadcast inputs of a step held in registers and
/// the weight vectors loaded one at a time (12 + `Q` + 1 ymm registers; holding the `K` weight
/// vectors instead spills: 40 against 90–96 GFLOP/s in L1, `examples/kprobe`). Every element
/// sees the same fused multiply–adds in the same order as in [`tile_scalar`].
///
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX2 and FMA.
unsafe fn tile_avx2_inputs<const OV: usize, const K: usize, const Q: usize>(t: &Tile) {
    use std::arch::x86_64::*;
    unsafe {
        // Vector k of the tile: channels 8k.. of output vector k / 2, lanes 8·(k % 2)...
        let yat = |k: usize, q: usize| t.y.add((k / 2) * t.ldv + q * 16 + (k % 2) * 8);
        let mut acc = [[_mm256_setzero_ps(); Q]; K];
        if t.accum == Accum::Add {
            for k in 0..K {
                for q in 0..Q {
                    acc[k][q] = _mm256_loadu_ps(yat(k, q));
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * OV * 16);
            let x: [__m256; Q] = std::array::from_fn(|q| _mm256_broadcast_ss(&*bp.add(q)));
            for k in 0..K {
                let wv = _mm256_loadu_ps(ap.add(8 * k));
                for q in 0..Q {
                    acc[k][q] = _mm256_fmadd_ps(wv, x[q], acc[k][q]);
                }
            }
        }
        for k in 0..K {
            for q in 0..Q {
                _mm256_storeu_ps(yat(k, q), acc[k][q]);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // acc[k][q] with both indices reads clearer in a micro-kernel
/// The AVX2 tile of a one-vector block: its 2 weight vectors held in registers against `Q` = 6
/// broadcasts (84 GFLOP/s in L1; holding the broadcasts instead, 39). Same order as
/// [`tile_scalar`].
///
/// # Safety
/// As [`tile_scalar`], and the CPU must support AVX2 and FMA.
unsafe fn tile_avx2_weights<const Q: usize>(t: &Tile) {
    use std::arch::x86_64::*;
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); Q]; 2];
        if t.accum == Accum::Add {
            for k in 0..2 {
                for q in 0..Q {
                    acc[k][q] = _mm256_loadu_ps(t.y.add(q * 16 + k * 8));
                }
            }
        }
        for (p, &off) in t.boffs.iter().enumerate() {
            let bp = t.b.add(off);
            let ap = t.a.add(p * 16);
            let wv = [_mm256_loadu_ps(ap), _mm256_loadu_ps(ap.add(8))];
            for q in 0..Q {
                let x = _mm256_broadcast_ss(&*bp.add(q));
                for k in 0..2 {
                    acc[k][q] = _mm256_fmadd_ps(wv[k], x, acc[k][q]);
                }
            }
        }
        for k in 0..2 {
            for q in 0..Q {
                _mm256_storeu_ps(t.y.add(q * 16 + k * 8), acc[k][q]);
            }
        }
    }
}

/// # Safety
/// As [`tile_scalar`]; `isa` must be supported (it is lowered by the caller).
#[inline]
unsafe fn tile(isa: Isa, ov: usize, t: &Tile) {
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx512 {
            return match ov {
                3 => tile_avx512::<3, { ACC / 3 }>(t),
                2 => tile_avx512::<2, { ACC / 2 }>(t),
                _ => tile_avx512::<1, { ACC }>(t),
            };
        }
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx2 {
            return match ov {
                3 => tile_avx2_inputs::<3, 6, { AVX2_ACC / 6 }>(t),
                2 => tile_avx2_inputs::<2, 4, { AVX2_ACC / 4 }>(t),
                _ => tile_avx2_weights::<{ AVX2_ACC / 2 }>(t),
            };
        }
        let _ = isa;
        match ov {
            3 => tile_scalar::<3, { ACC / 3 }>(t),
            2 => tile_scalar::<2, { ACC / 2 }>(t),
            _ => tile_scalar::<1, { ACC }>(t),
        }
    }
}

/// `y[o, r, x] = Σ_{c,t} W[o,c,t] · b[c·cs + offs[t] + start + r·stride + x]` for every output
/// channel, row and column of `grid` (and the garbage columns up to `grid.rlp()`), into the
/// vector-major accumulator buffer `y` (every element written); `b`, `cs`, `offs` from `input`.
///
/// # Panics
/// If `input` or `y` is too short for `p` and `grid`.
pub(super) fn gemm_rows(isa: Isa, p: &Packed, input: Input, grid: Grid, y: &mut [f32]) {
    let (nc, nt) = (p.nc, p.nt);
    let Input { buf: b, cs, offs } = input;
    assert_eq!(
        offs.len(),
        nt,
        "conv::ovec: {} offsets for {nt} taps",
        offs.len()
    );
    let rlp = grid.rlp();
    let ldv = grid.rows * rlp * 16;
    assert!(
        y.len() >= p.nvec * ldv,
        "conv::ovec: accumulator buffer {} < {}",
        y.len(),
        p.nvec * ldv
    );
    if grid.rows == 0 || rlp == 0 {
        return;
    }
    if nc == 0 {
        y[..p.nvec * ldv].fill(0.0);
        return;
    }
    let last = input.reach(nc, grid.start + (grid.rows - 1) * grid.stride + rlp);
    assert!(
        b.len() >= last,
        "conv::ovec: input buffer {} < {last} (cs {cs}, grid {grid:?})",
        b.len()
    );
    let kcb = p.kc;
    let boffs = pair_offsets(kcb.min(nc), offs, cs);
    let ytr = SyncPtr(y.as_mut_ptr());
    let threads = rayon::current_num_threads();
    // Several rows per task reuse each block's weights (loaded into L1 once per task) across
    // more tiles: 512→512 d4 186–193 ms with 4–8 rows against 192–204 with 2 and 212 with 1;
    // at least three tasks per thread are kept for balance. The sums do not depend on it.
    let mut rpt = (grid.rows / (3 * threads)).clamp(1, 8);
    if isa == Isa::Avx2 {
        // AVX2 blocks are two vectors, so a task sweeps its input rows (all channels) once per
        // 32 output channels: keep them within the L2 budget of the smaller AVX2 L2s (64→64 at
        // 96×320 95 ms with 2–4 rows against 106 with 8, 128→128 at 48×160 89 against 110).
        let row_bytes = nc * grid.stride * 4;
        rpt = rpt.min((l2_budget(isa) / row_bytes.max(1)).clamp(1, 8));
    }
    let tasks = grid.rows.div_ceil(rpt);
    let run = |task: usize| {
        let (r0, r1) = (task * rpt, ((task + 1) * rpt).min(grid.rows));
        for &(v0, nv) in &p.blocks {
            let pw = tile_width(isa, nv);
            for c0 in (0..nc).step_by(kcb) {
                let kc = kcb.min(nc - c0);
                let a = p.a[p.offset(v0, nv, c0)..].as_ptr();
                for r in r0..r1 {
                    let qrow = grid.start + r * grid.stride;
                    for x0 in (0..grid.len).step_by(pw) {
                        let t = Tile {
                            a,
                            b: b[c0 * cs + qrow + x0..].as_ptr(),
                            boffs: &boffs[..kc * nt],
                            // SAFETY: vectors v0..v0+nv, row r, columns x0..x0+pw ≤ rlp of y
                            // are inside y (asserted) and belong to this task's rows.
                            y: unsafe { ytr.get().add((v0 * grid.rows + r) * rlp * 16 + x0 * 16) },
                            ldv,
                            accum: Accum::after_first(c0),
                        };
                        // SAFETY: reads a[offset .. + kc·nt·nv·16] (inside the packed block), b
                        // up to (nc−1)·cs + max(offs) + qrow + x0 + pw ≤ `last` ≤ b.len().
                        unsafe { tile(isa, nv, &t) };
                    }
                }
            }
        }
    };
    let work = p.nvec * 16 * grid.rows * grid.len * nc * nt;
    if tasks > 1 && work >= 1 << 18 && threads > 1 {
        (0..tasks).into_par_iter().for_each(run);
    } else {
        (0..tasks).for_each(run);
    }
}

// ------------------------------------------------------------------------------- weight gradient

/// (channel, tap) pairs per weight-gradient micro-tile (AVX-512 and the scalar oracle).
const PJ: usize = 8;
/// (channel, tap) pairs per AVX2 weight-gradient micro-tile: 2 ymm of cotangent × 6 pairs, 12
/// accumulators (see [`wtile_avx2`]).
const PJ_AVX2: usize = 6;

/// Pairs per weight-gradient micro-tile at `isa`.
fn pairs_per_tile(isa: Isa) -> usize {
    match isa {
        Isa::Avx2 => PJ_AVX2,
        _ => PJ,
    }
}

/// Weight-gradient micro-tile: `acc[i·lda + j·16 + lane] += Σ_{r,x} gt[i·ldv + (r·len + x)·16 +
/// lane] · xb[poff[j] + r·xs + x]` over `rows` rows of `len` positions, for the first
/// [`pairs_per_tile`] pairs `j` of `poff`.
struct WTile {
    gt: *const f32,
    ldv: usize,
    xb: *const f32,
    xs: usize,
    poff: [usize; PJ],
    rows: usize,
    len: usize,
    acc: *mut f32,
    lda: usize,
}

/// # Safety
/// Every address described by `t` must be valid.
unsafe fn wtile_scalar<const OV: usize>(t: &WTile) {
    unsafe {
        let mut acc = [[[0.0f32; 16]; PJ]; OV];
        for (i, a) in acc.iter_mut().enumerate() {
            for (j, v) in a.iter_mut().enumerate() {
                for (l, e) in v.iter_mut().enumerate() {
                    *e = *t.acc.add(i * t.lda + j * 16 + l);
                }
            }
        }
        for r in 0..t.rows {
            for x in 0..t.len {
                let g = t.gt.add((r * t.len + x) * 16);
                let xp = t.xb.add(r * t.xs + x);
                for j in 0..PJ {
                    let b = *xp.add(t.poff[j]);
                    for (i, a) in acc.iter_mut().enumerate() {
                        for (l, e) in a[j].iter_mut().enumerate() {
                            *e = (*g.add(i * t.ldv + l)).mul_add(b, *e);
                        }
                    }
                }
            }
        }
        for (i, a) in acc.iter().enumerate() {
            for (j, v) in a.iter().enumerate() {
                for (l, e) in v.iter().enumerate() {
                    *t.acc.add(i * t.lda + j * 16 + l) = *e;
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
/// # Safety
/// As [`wtile_scalar`], and the CPU must support AVX-512F.
unsafe fn wtile_avx512<const OV: usize>(t: &WTile) {
    use std::arch::x86_64::*;
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); PJ]; OV];
        for i in 0..OV {
            for j in 0..PJ {
                acc[i][j] = _mm512_loadu_ps(t.acc.add(i * t.lda + j * 16));
            }
        }
        let poff = t.poff;
        for r in 0..t.rows {
            let g = t.gt.add(r * t.len * 16);
            let xp = t.xb.add(r * t.xs);
            for x in 0..t.len {
                let mut gv = [_mm512_setzero_ps(); OV];
                for i in 0..OV {
                    gv[i] = _mm512_loadu_ps(g.add(i * t.ldv + x * 16));
                }
                for j in 0..PJ {
                    let b = _mm512_set1_ps(*xp.add(poff[j] + x));
                    for i in 0..OV {
                        acc[i][j] = _mm512_fmadd_ps(gv[i], b, acc[i][j]);
                    }
                }
            }
        }
        for i in 0..OV {
            for j in 0..PJ {
                _mm512_storeu_ps(t.acc.add(i * t.lda + j * 16), acc[i][j]);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::needless_range_loop)] // acc[k][j] with both indices reads clearer in a micro-kernel
/// The AVX2 weight-gradient tile of a one-vector block: the 2 cotangent ymm of a position held
/// in registers against [`PJ_AVX2`] broadcast inputs, 12 accumulators. The cotangent streams
/// from L2 (a chunk of rows shared by all pair tiles), so few cotangent loads per multiply–add
/// matter more here than in the forward: 2 per 12 (blocks of 2 or 3 vectors at 12
/// accumulators would need 4 or 6). Per element the same fused multiply–adds in the same order
/// as [`wtile_scalar`].
///
/// # Safety
/// As [`wtile_scalar`], and the CPU must support AVX2 and FMA.
unsafe fn wtile_avx2(t: &WTile) {
    use std::arch::x86_64::*;
    const J: usize = PJ_AVX2;
    unsafe {
        let mut acc = [[_mm256_setzero_ps(); J]; 2];
        for k in 0..2 {
            for j in 0..J {
                acc[k][j] = _mm256_loadu_ps(t.acc.add(j * 16 + k * 8));
            }
        }
        let poff: [usize; J] = std::array::from_fn(|j| t.poff[j]);
        for r in 0..t.rows {
            let g = t.gt.add(r * t.len * 16);
            let xp = t.xb.add(r * t.xs);
            for x in 0..t.len {
                let gv = [
                    _mm256_loadu_ps(g.add(x * 16)),
                    _mm256_loadu_ps(g.add(x * 16 + 8)),
                ];
                for j in 0..J {
                    let b = _mm256_broadcast_ss(&*xp.add(poff[j] + x));
                    for k in 0..2 {
                        acc[k][j] = _mm256_fmadd_ps(gv[k], b, acc[k][j]);
                    }
                }
            }
        }
        for k in 0..2 {
            for j in 0..J {
                _mm256_storeu_ps(t.acc.add(j * 16 + k * 8), acc[k][j]);
            }
        }
    }
}

/// # Safety
/// As [`wtile_scalar`]; `isa` must be supported.
#[inline]
unsafe fn wtile(isa: Isa, ov: usize, t: &WTile) {
    unsafe {
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx512 {
            return match ov {
                3 => wtile_avx512::<3>(t),
                2 => wtile_avx512::<2>(t),
                _ => wtile_avx512::<1>(t),
            };
        }
        #[cfg(target_arch = "x86_64")]
        if isa == Isa::Avx2 {
            // Blocks of one vector at AVX2 (`WeightGrad::new`).
            debug_assert_eq!(ov, 1);
            return wtile_avx2(t);
        }
        let _ = isa;
        match ov {
            3 => wtile_scalar::<3>(t),
            2 => wtile_scalar::<2>(t),
            _ => wtile_scalar::<1>(t),
        }
    }
}

/// Weight-gradient accumulator over images: `dW[o, p]` for output channel `o` and (channel,
/// tap) pair `p`, vector-major like the forward's `y`.
pub(super) struct WeightGrad {
    /// The level every call runs at (its tile shape decides the blocks and pair tiles).
    isa: Isa,
    no: usize,
    npairs: usize,
    /// Pairs per tile ([`pairs_per_tile`]).
    pj: usize,
    /// Pairs rounded up to whole tiles.
    npp: usize,
    nvec: usize,
    blocks: Vec<(usize, usize)>,
    acc: Scratch,
}

impl WeightGrad {
    /// A zero accumulator for `no` output channels and `npairs` (channel, tap) pairs, for
    /// tiles at `isa`.
    pub fn new(isa: Isa, no: usize, npairs: usize) -> WeightGrad {
        let nvec = no.div_ceil(16);
        let pj = pairs_per_tile(isa);
        let npp = npairs.div_ceil(pj) * pj;
        let blocks = if isa == Isa::Avx2 {
            (0..nvec).map(|v| (v, 1)).collect()
        } else {
            blocks_of(isa, nvec)
        };
        WeightGrad {
            isa,
            no,
            npairs,
            pj,
            npp,
            nvec,
            blocks,
            acc: Scratch::zeroed(nvec * npp * 16),
        }
    }

    /// Adds one image: `dW[o, p] += Σ_{r,x} G[o, r, x] · xb[poff[p] + start + r·stride + x]`
    /// over the rows `r` and columns `x` of `grid`, with the cotangent `gy` as
    /// `[no][rows][len]` and `poff[p] = c·cs + off_t` into the input layout `xb`.
    ///
    /// # Panics
    /// If the buffers are too short for the described reads.
    pub fn add_image(&mut self, gy: &[f32], grid: Grid, xb: &[f32], poff: &[usize]) {
        let (isa, pj) = (self.isa, self.pj);
        let (rows, len, xs) = (grid.rows, grid.len, grid.stride);
        let xb = &xb[grid.start.min(xb.len())..];
        let op = rows * len;
        assert_eq!(
            gy.len(),
            self.no * op,
            "conv::ovec::add_image: cotangent length"
        );
        assert_eq!(
            poff.len(),
            self.npairs,
            "conv::ovec::add_image: pair offsets"
        );
        if op == 0 || self.npairs == 0 {
            return;
        }
        let need = poff.iter().max().unwrap() + (rows - 1) * xs + len;
        assert!(
            xb.len() >= need,
            "conv::ovec::add_image: input {} < {need}",
            xb.len()
        );
        // Cotangent vector-major: gt[v][r·len + x][16], every element written below (a pooled
        // buffer, so images after the first reuse it).
        let ldv = op * 16;
        let mut gt = Scratch::stale(self.nvec * ldv);
        let no = self.no;
        let fill = |(v, dst): (usize, &mut [f32])| {
            let nl = 16.min(no - 16 * v);
            // SAFETY: rows 16v..16v+nl of gy hold op values each; dst holds op·16.
            unsafe {
                retile(
                    isa,
                    gy[16 * v * op..].as_ptr(),
                    op,
                    nl,
                    op,
                    dst.as_mut_ptr(),
                )
            };
        };
        if gt.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            gt.par_chunks_mut(ldv).enumerate().for_each(fill);
        } else {
            gt.chunks_mut(ldv).enumerate().for_each(fill);
        }
        // Pair offsets padded to whole tiles (padding pairs read pair 0; results dropped).
        let mut pofs = poff.to_vec();
        pofs.resize(self.npp, poff[0]);
        // Row chunks whose cotangent (all output vectors) fits in about half the L2: each
        // chunk is reused by every pair tile of the task while its input rows stay in L1.
        let rows_per_chunk = (l2_budget(isa) / (self.nvec * len * 64).max(1)).clamp(1, rows);
        let ptiles = self.npp / pj;
        let threads = rayon::current_num_threads();
        let per_task = ptiles.div_ceil(4 * threads).max(1);
        let tasks = ptiles.div_ceil(per_task);
        let (gt, blocks, npp) = (&*gt, &self.blocks, self.npp);
        let accp = SyncPtr(self.acc.as_mut_ptr());
        let run = |task: usize| {
            let (p0, p1) = (task * per_task, ((task + 1) * per_task).min(ptiles));
            for r0 in (0..rows).step_by(rows_per_chunk) {
                let nr = rows_per_chunk.min(rows - r0);
                for pt in p0..p1 {
                    let mut po = [0usize; PJ];
                    po[..pj].copy_from_slice(&pofs[pt * pj..][..pj]);
                    for &(v0, nv) in blocks {
                        let t = WTile {
                            gt: gt[v0 * ldv + r0 * len * 16..].as_ptr(),
                            ldv,
                            xb: xb[r0 * xs..].as_ptr(),
                            xs,
                            poff: po,
                            rows: nr,
                            len,
                            // SAFETY: vectors v0..v0+nv, pairs pt·pj..+pj of acc: inside acc
                            // and owned by this task (its pair tiles).
                            acc: unsafe { accp.get().add((v0 * npp + pt * pj) * 16) },
                            lda: npp * 16,
                        };
                        // SAFETY: gt reads stay below nvec·ldv; xb reads below
                        // max(poff) + (rows−1)·xs + len ≤ xb.len() (asserted).
                        unsafe { wtile(isa, nv, &t) };
                    }
                }
            }
        };
        let work = self.nvec * 16 * self.npp * op;
        if tasks > 1 && work >= 1 << 18 && threads > 1 {
            (0..tasks).into_par_iter().for_each(run);
        } else {
            (0..tasks).for_each(run);
        }
    }

    /// Adds the accumulated gradient into `dw` (`[no][npairs]`).
    pub fn finish(&self, dw: &mut [f32]) {
        let isa = self.isa;
        assert_eq!(
            dw.len(),
            self.no * self.npairs,
            "conv::ovec::finish: dw length"
        );
        for v in 0..self.nvec {
            let nl = 16.min(self.no - 16 * v);
            // SAFETY: acc holds npp·16 ≥ npairs·16 values for vector v; dw rows 16v..16v+nl
            // hold npairs each.
            unsafe {
                let rows = Rows {
                    ptr: SyncPtr(dw[16 * v * self.npairs..].as_mut_ptr()),
                    ld: self.npairs,
                    n: nl,
                };
                let src = self.acc[v * self.npp * 16..].as_ptr();
                untile(isa, src, self.npairs, rows, &[0.0; 16], Accum::Add)
            };
        }
    }
}
