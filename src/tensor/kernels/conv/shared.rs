//! Helpers shared by the direct, output-channel-vector, row-tile and Winograd kernels: pooled
//! scratch buffers, the pointer wrapper for disjoint parallel writes ([`SyncPtr`], also used by
//! the other kernel families), [`Accum`], the grid a tile sweep runs over, the operands and
//! destinations of the tiles ([`Weights`], [`Input`], [`Rows`]), reduction-block offsets, and
//! the 16-lane transposes between channel planes and position-major lanes. Nothing here imports
//! another convolution module.

use crate::tensor::kernels::simd::Isa;

/// Bytes of working set a task may keep in L2 at instruction set `isa`: half of a typical
/// core's L2 for CPUs of that class (AVX-512 server cores have 1–2 MiB per core; AVX2 parts
/// 512 KiB–1 MiB, often 512 KiB, as on Zen 2 and 3). Only the split of the work into tasks
/// depends on it, never the order of any sum.
pub(super) fn l2_budget(isa: Isa) -> usize {
    match isa {
        Isa::Avx512 => 1 << 20,
        _ => 1 << 18,
    }
}

/// A zeroed scratch buffer borrowed from a per-thread pool (large fresh allocations cost a page
/// fault per 4 KiB on every call; reusing them costs one `memset`).
pub(super) struct Scratch(Vec<f32>);

thread_local! {
    static POOL: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl Scratch {
    pub(super) fn zeroed(n: usize) -> Scratch {
        let mut s = Scratch::stale(n);
        s.0.fill(0.0);
        s
    }

    /// A buffer of length `n` with arbitrary (finite, stale) contents, for outputs that are
    /// written in full before being read.
    pub(super) fn stale(n: usize) -> Scratch {
        let mut v = POOL
            .with(|p| {
                let mut p = p.borrow_mut();
                // The smallest pooled buffer that is large enough, else the largest one.
                let i = (0..p.len())
                    .filter(|&i| p[i].capacity() >= n)
                    .min_by_key(|&i| p[i].capacity())
                    .or_else(|| (0..p.len()).max_by_key(|&i| p[i].capacity()));
                i.map(|i| p.swap_remove(i))
            })
            .unwrap_or_default();
        v.resize(n, 0.0);
        Scratch(v)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let v = std::mem::take(&mut self.0);
        POOL.with(|p| {
            let mut p = p.borrow_mut();
            if p.len() < 4 {
                p.push(v);
            }
        });
    }
}

impl std::ops::Deref for Scratch {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl std::ops::DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut Vec<f32> {
        &mut self.0
    }
}

/// `c·cs + offs[t]` for the (channel, tap) pairs of `channels` channels, channel-major: the
/// per-step input offsets of a reduction block (one flat loop over its pairs).
pub(super) fn pair_offsets(channels: usize, offs: &[usize], cs: usize) -> Vec<usize> {
    (0..channels)
        .flat_map(|c| offs.iter().map(move |&o| c * cs + o))
        .collect()
}

pub(super) fn round_up(a: usize, b: usize) -> usize {
    a.div_ceil(b) * b
}

/// Whether a kernel overwrites its destination or adds to it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Accum {
    /// `dst = v` (the destination may be uninitialised: it is never read).
    Replace,
    /// `dst += v` (the destination must be initialised).
    Add,
}

impl Accum {
    /// `Replace` for step 0 of a reduction split into steps, `Add` for the later ones.
    #[inline]
    pub fn after_first(step: usize) -> Accum {
        if step == 0 {
            Accum::Replace
        } else {
            Accum::Add
        }
    }
}

/// Where a kernel may run its work.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Threads {
    /// On rayon's threads (the result does not depend on how many).
    Any,
    /// On the calling thread only (inside a parallel loop of the caller's).
    One,
}

/// A raw pointer into one output buffer that rayon tasks share, each writing its own region.
///
/// Wrapping and copying the pointer is safe; every access through [`SyncPtr::get`] is `unsafe`
/// and carries the contract below.
///
/// # Safety
/// While tasks run, a region written through the pointer by one task must not be read or
/// written by any other task (the kernels split their outputs into disjoint tiles, rows or
/// planes per task), and the buffer must outlive the tasks and stay unmoved (no reallocation of
/// the `Vec` it came from).
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr(pub(crate) *mut f32);
// SAFETY: the type's contract: tasks write disjoint regions of a buffer that outlives them, so
// sending or sharing the address cannot create a data race by itself.
unsafe impl Send for SyncPtr {}
// SAFETY: as for `Send`.
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer (a method, so closures capture the `Sync` wrapper, not the raw field).
    pub(crate) fn get(&self) -> *mut f32 {
        self.0
    }

    /// The pointer `n` elements further on.
    ///
    /// # Safety
    /// As [`pointer::add`]: the result must stay inside (or one past) the same buffer.
    pub(super) unsafe fn add(self, n: usize) -> SyncPtr {
        // SAFETY: the caller's contract.
        SyncPtr(unsafe { self.0.add(n) })
    }
}

/// `n` rows of a destination, row `l` at `ptr + l·ld`: channel planes of an NCHW output, or
/// rows of a weight gradient.
#[derive(Clone, Copy)]
pub(super) struct Rows {
    pub ptr: SyncPtr,
    pub ld: usize,
    pub n: usize,
}

/// Weights `w[o][c][t]` of an `no × nc × nt` product, element `(o, c, t)` at
/// `w[o·so + c·sc + t·st]`, read with the taps in [`Taps`] order: the operand every packer of a
/// micro-kernel family reads (the forward's `[o][c][t]` layout, or its transpose for the input
/// gradient).
#[derive(Clone, Copy)]
pub(super) struct Weights<'a> {
    pub w: &'a [f32],
    pub no: usize,
    pub nc: usize,
    pub nt: usize,
    /// Strides `(so, sc, st)`.
    pub strides: (usize, usize, usize),
    pub taps: Taps,
}

/// The order taps are packed in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Taps {
    /// Tap `t` as stored.
    Forward,
    /// Tap `nt − 1 − t` (the input gradient's mirrored kernel).
    Reversed,
}

impl Weights<'_> {
    /// The forward layout of a convolution weight `[no][nc][kh·kw]`.
    pub fn forward(w: &[f32], no: usize, nc: usize, nt: usize) -> Weights<'_> {
        Weights {
            w,
            no,
            nc,
            nt,
            strides: (nc * nt, nt, 1),
            taps: Taps::Forward,
        }
    }

    /// The input gradient's operand: `w[o][c][t]` read as `[c][o][nt − 1 − t]` (`c` outputs,
    /// `o` reduction channels, taps mirrored).
    pub fn transposed(w: &[f32], no: usize, nc: usize, nt: usize) -> Weights<'_> {
        Weights {
            w,
            no: nc,
            nc: no,
            nt,
            strides: (nt, nc * nt, 1),
            taps: Taps::Reversed,
        }
    }

    /// Element `(o, c, t)` in packing order.
    #[inline]
    pub fn at(&self, o: usize, c: usize, t: usize) -> f32 {
        let t = match self.taps {
            Taps::Forward => t,
            Taps::Reversed => self.nt - 1 - t,
        };
        let (so, sc, st) = self.strides;
        self.w[o * so + c * sc + t * st]
    }
}

/// The input operand of a tile sweep: `buf[c·cs + offs[t] + q]` is channel `c`, tap `t` at
/// grid position `q` (the padded, phased layout of [`super::direct`], a zero-extended
/// cotangent, or image planes read in place).
#[derive(Clone, Copy)]
pub(super) struct Input<'a> {
    pub buf: &'a [f32],
    /// Channel stride.
    pub cs: usize,
    /// Tap offsets within a channel.
    pub offs: &'a [usize],
}

impl Input<'_> {
    /// Elements of `buf` read by `nc` channels at grid positions below `q_end`.
    pub fn reach(&self, nc: usize, q_end: usize) -> usize {
        (nc.max(1) - 1) * self.cs + self.offs.iter().max().copied().unwrap_or(0) + q_end
    }
}

/// The output grid: row `r < rows`, column `x < len` is position `start + r·stride + x` of the
/// input layout.
#[derive(Clone, Copy, Debug)]
pub(super) struct Grid {
    pub start: usize,
    pub rows: usize,
    pub stride: usize,
    pub len: usize,
}

/// Copies one row of the accumulator buffer (`len` positions × 16 lanes, position-major, from
/// `src`) into the `dst.n ≤ 16` channel rows of `dst`: `dst[l·ld + x] = src[x·16 + l] + bias[l]`,
/// or `+=` for [`Accum::Add`]. AVX-512 transposes 16 × 16 blocks in registers; the scalar path
/// (and the tail) reads with stride 16. Both give identical results (one addition per element).
///
/// # Safety
/// `src` must be valid for `len·16` reads, `dst.ptr + l·dst.ld + x` for writes (and reads for
/// [`Accum::Add`]) for `l < dst.n`, `x < len`; `isa` must be supported.
pub(super) unsafe fn untile(
    isa: Isa,
    src: *const f32,
    len: usize,
    dst: Rows,
    bias: &[f32; 16],
    accum: Accum,
) {
    debug_assert!(dst.n <= 16);
    let mut x0 = 0;
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: as this function's contract; whole 16-position blocks only.
        unsafe { untile_avx512(src, len / 16, dst, bias, accum) };
        x0 = len / 16 * 16;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 {
        // SAFETY: as this function's contract; whole 8-position blocks only.
        unsafe { untile_avx2(src, len / 8, dst, bias, accum) };
        x0 = len / 8 * 8;
    }
    let _ = isa;
    let (ptr, ld) = (dst.ptr.get(), dst.ld);
    for (l, &bl) in bias.iter().enumerate().take(dst.n) {
        for x in x0..len {
            // SAFETY: x < len, l < dst.n (the contract).
            unsafe {
                let d = ptr.add(l * ld + x);
                let v = *src.add(x * 16 + l) + bl;
                *d = match accum {
                    Accum::Add => *d + v,
                    Accum::Replace => v,
                };
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::needless_range_loop)]
/// [`untile`] for the first `blocks·16` positions.
///
/// # Safety
/// As [`untile`], and the CPU must support AVX-512F.
unsafe fn untile_avx512(src: *const f32, blocks: usize, dst: Rows, bias: &[f32; 16], accum: Accum) {
    use std::arch::x86_64::*;
    let (nl, ld, dst) = (dst.n, dst.ld, dst.ptr.get());
    unsafe {
        let bv: [__m512; 16] = std::array::from_fn(|l| _mm512_set1_ps(bias[l]));
        for b in 0..blocks {
            let s = src.add(b * 256);
            // r[k]: position k, lanes = channels.
            let r: [__m512; 16] = std::array::from_fn(|k| _mm512_loadu_ps(s.add(16 * k)));
            let out = transpose16(&r);
            for l in 0..nl {
                let d = dst.add(l * ld + b * 16);
                let v = _mm512_add_ps(out[l], bv[l]);
                if accum == Accum::Add {
                    _mm512_storeu_ps(d, _mm512_add_ps(_mm512_loadu_ps(d), v));
                } else {
                    _mm512_storeu_ps(d, v);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
/// 16 × 16 transpose in registers: `out[l]` lane `k` = `r[k]` lane `l`.
fn transpose16(r: &[std::arch::x86_64::__m512; 16]) -> [std::arch::x86_64::__m512; 16] {
    use std::arch::x86_64::*;
    // Stage 1–2: within 128-bit lanes, u[c][g] holds element 4j + c (lane j) of the rows
    // 4g..4g+4.
    let mut u = [[_mm512_setzero_ps(); 4]; 4];
    for g in 0..4 {
        let t0 = _mm512_castps_pd(_mm512_unpacklo_ps(r[4 * g], r[4 * g + 1]));
        let t1 = _mm512_castps_pd(_mm512_unpackhi_ps(r[4 * g], r[4 * g + 1]));
        let t2 = _mm512_castps_pd(_mm512_unpacklo_ps(r[4 * g + 2], r[4 * g + 3]));
        let t3 = _mm512_castps_pd(_mm512_unpackhi_ps(r[4 * g + 2], r[4 * g + 3]));
        u[0][g] = _mm512_castpd_ps(_mm512_unpacklo_pd(t0, t2));
        u[1][g] = _mm512_castpd_ps(_mm512_unpackhi_pd(t0, t2));
        u[2][g] = _mm512_castpd_ps(_mm512_unpacklo_pd(t1, t3));
        u[3][g] = _mm512_castpd_ps(_mm512_unpackhi_pd(t1, t3));
    }
    // Stage 3–4: gather the four 128-bit pieces of each output row.
    let mut out = [_mm512_setzero_ps(); 16];
    for (c, uc) in u.iter().enumerate() {
        let v0 = _mm512_shuffle_f32x4::<0x88>(uc[0], uc[1]);
        let v1 = _mm512_shuffle_f32x4::<0xdd>(uc[0], uc[1]);
        let v2 = _mm512_shuffle_f32x4::<0x88>(uc[2], uc[3]);
        let v3 = _mm512_shuffle_f32x4::<0xdd>(uc[2], uc[3]);
        out[c] = _mm512_shuffle_f32x4::<0x88>(v0, v2);
        out[c + 8] = _mm512_shuffle_f32x4::<0xdd>(v0, v2);
        out[c + 4] = _mm512_shuffle_f32x4::<0x88>(v1, v3);
        out[c + 12] = _mm512_shuffle_f32x4::<0xdd>(v1, v3);
    }
    out
}

/// The inverse of [`untile`] without bias: `dst[x·16 + l] = src[l·ld + x]` for `l < nl`,
/// `x < len`, and zero for the lanes `nl ≤ l < 16`.
///
/// # Safety
/// `src + l·ld + x` must be valid for reads (`l < nl`, `x < len`), `dst` for `len·16` writes;
/// `isa` must be supported.
pub(super) unsafe fn retile(
    isa: Isa,
    src: *const f32,
    ld: usize,
    nl: usize,
    len: usize,
    dst: *mut f32,
) {
    let mut x0 = 0;
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: as this function's contract; whole 16-position blocks only.
        unsafe { retile_avx512(src, ld, nl, len / 16, dst) };
        x0 = len / 16 * 16;
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx2 {
        // SAFETY: as this function's contract; whole 8-position blocks only.
        unsafe { retile_avx2(src, ld, nl, len / 8, dst) };
        x0 = len / 8 * 8;
    }
    let _ = isa;
    for x in x0..len {
        for l in 0..16 {
            // SAFETY: x < len; lanes l < nl read row l.
            unsafe { *dst.add(x * 16 + l) = if l < nl { *src.add(l * ld + x) } else { 0.0 } };
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
/// [`retile`] for the first `blocks·16` positions.
///
/// # Safety
/// As [`retile`], and the CPU must support AVX-512F.
unsafe fn retile_avx512(src: *const f32, ld: usize, nl: usize, blocks: usize, dst: *mut f32) {
    use std::arch::x86_64::*;
    unsafe {
        for b in 0..blocks {
            let r: [__m512; 16] = std::array::from_fn(|l| {
                if l < nl {
                    _mm512_loadu_ps(src.add(l * ld + b * 16))
                } else {
                    _mm512_setzero_ps()
                }
            });
            let out = transpose16(&r);
            for (k, v) in out.iter().enumerate() {
                _mm512_storeu_ps(dst.add((b * 16 + k) * 16), *v);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
/// 8 × 8 transpose in registers: `out[l]` lane `k` = `r[k]` lane `l`.
fn transpose8(r: &[std::arch::x86_64::__m256; 8]) -> [std::arch::x86_64::__m256; 8] {
    use std::arch::x86_64::*;
    // Pairs of rows interleaved, then pairs of pairs, then the 128-bit halves exchanged.
    let t: [__m256; 8] = std::array::from_fn(|k| {
        let (a, b) = (r[2 * (k / 2)], r[2 * (k / 2) + 1]);
        if k % 2 == 0 {
            _mm256_unpacklo_ps(a, b)
        } else {
            _mm256_unpackhi_ps(a, b)
        }
    });
    // u[4h + c]: element c of each 128-bit lane from rows 4h..4h + 4.
    let mut u = [_mm256_setzero_ps(); 8];
    for h in 0..2 {
        let (lo01, hi01, lo23, hi23) = (t[4 * h], t[4 * h + 1], t[4 * h + 2], t[4 * h + 3]);
        u[4 * h] = _mm256_shuffle_ps::<0x44>(lo01, lo23);
        u[4 * h + 1] = _mm256_shuffle_ps::<0xee>(lo01, lo23);
        u[4 * h + 2] = _mm256_shuffle_ps::<0x44>(hi01, hi23);
        u[4 * h + 3] = _mm256_shuffle_ps::<0xee>(hi01, hi23);
    }
    let mut out = [_mm256_setzero_ps(); 8];
    for c in 0..4 {
        out[c] = _mm256_permute2f128_ps::<0x20>(u[c], u[4 + c]);
        out[c + 4] = _mm256_permute2f128_ps::<0x31>(u[c], u[4 + c]);
    }
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
/// [`untile`] for the first `blocks·8` positions: per block and 8-lane half of the 16 lanes,
/// one 8 × 8 register transpose.
///
/// # Safety
/// As [`untile`], and the CPU must support AVX2.
unsafe fn untile_avx2(src: *const f32, blocks: usize, dst: Rows, bias: &[f32; 16], accum: Accum) {
    use std::arch::x86_64::*;
    let (nl, ld, dst) = (dst.n, dst.ld, dst.ptr.get());
    unsafe {
        let bv: [__m256; 16] = std::array::from_fn(|l| _mm256_set1_ps(bias[l]));
        for b in 0..blocks {
            for h in 0..nl.div_ceil(8) {
                let s = src.add(b * 128 + 8 * h);
                // r[k]: position 8b + k, lanes = channels 8h..8h + 8.
                let r: [__m256; 8] = std::array::from_fn(|k| _mm256_loadu_ps(s.add(16 * k)));
                let out = transpose8(&r);
                for (i, o) in out.iter().enumerate().take(nl - 8 * h) {
                    let l = 8 * h + i;
                    let d = dst.add(l * ld + b * 8);
                    let v = _mm256_add_ps(*o, bv[l]);
                    if accum == Accum::Add {
                        _mm256_storeu_ps(d, _mm256_add_ps(_mm256_loadu_ps(d), v));
                    } else {
                        _mm256_storeu_ps(d, v);
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
/// [`retile`] for the first `blocks·8` positions.
///
/// # Safety
/// As [`retile`], and the CPU must support AVX2.
unsafe fn retile_avx2(src: *const f32, ld: usize, nl: usize, blocks: usize, dst: *mut f32) {
    use std::arch::x86_64::*;
    unsafe {
        for b in 0..blocks {
            for h in 0..2 {
                let r: [__m256; 8] = std::array::from_fn(|i| {
                    let l = 8 * h + i;
                    if l < nl {
                        _mm256_loadu_ps(src.add(l * ld + b * 8))
                    } else {
                        _mm256_setzero_ps()
                    }
                });
                let out = transpose8(&r);
                for (k, v) in out.iter().enumerate() {
                    _mm256_storeu_ps(dst.add((b * 8 + k) * 16 + 8 * h), *v);
                }
            }
        }
    }
}
