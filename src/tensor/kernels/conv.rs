//! 2-D convolution kernels (NCHW, weight `O×C×kh×kw`, zero padding, stride, dilation, groups 1).
//!
//! * [`Geom`] describes one convolution; [`Geom::new`] computes the output size like PyTorch:
//!   `OH = (H + 2·ph − dh·(kh−1) − 1) / sh + 1`.
//! * [`forward`], [`backward_input`], [`backward_weight`], [`backward_bias`] are the fast paths;
//!   the backward kernels **accumulate** into their destination.
//! * [`reference`] is the naive seven-loop definition (the oracle), generic over the float type.
//!
//! Four algorithms ([`Algo`], chosen per shape by [`Algo::choose_forward`],
//! [`Algo::choose_input_grad`] and [`Algo::choose_weight_grad`]):
//!
//! * **Winograd** (forward, input and weight gradient of 3×3 stride-1 layers with ≥ 256 input
//!   and output channels, any dilation: DRN layers 5–8 and the wide decoder convolutions):
//!   F(2×2, 3×3) minimal filtering, 16 faer GEMMs on transformed tiles, 2.25× fewer
//!   multiply–adds — see [`super::conv_winograd`].
//! * **Direct** (default on AVX-512 CPUs): register-blocked implicit GEMM with hand-written
//!   AVX-512 micro-kernels, any stride for forward and weight gradient (strided inputs are split
//!   into phase planes), stride 1 for the input gradient — see [`super::conv_direct`] and, for
//!   layers with ≥ 16 output channels (input channels, for the input gradient), the
//!   output-channel-vector tiles of `conv_ovec`. It reads
//!   the padded image in place, where a GEMM library needs packed copies (im2col) or short
//!   per-tap reductions (shifted views). Forwards with 8–31 output channels, and pointwise
//!   forwards with ≤ 128 outputs, use its position-vector tiles (`conv_rows`), which store into
//!   the output planes directly.
//! * **Shifted** (implicit GEMM, stride 1): the input is zero-padded once into `Xp` (channel planes
//!   `Hp×Wp`, each followed by some slack). On the padded-width output grid `q = oy·Wp + ox`, tap
//!   `(ky, kx)` reads `Xp[c, q + ky·dh·Wp + kx·dw]` — a *constant shift* per tap, so the tap's
//!   contribution is one GEMM `Y (+)= W_tap · Xp_shifted` on strided views, without copying
//!   patches. Columns `ox ≥ OW` of the grid are garbage and dropped (their cotangent is zero in the
//!   backward pass). Backward-data is the same GEMMs transposed, accumulating into shifted views of
//!   a padded gradient; backward-weight is `dW_tap += G · Xp_shiftedᵀ` (long reduction over `q`).
//!   The default for stride 1 on CPUs without AVX-512.
//! * **Im2col** (any stride): `col[(c,ky,kx), (oy,ox)]` is copied out, then one faer GEMM per
//!   image; col2im for the input gradient. Used for strides > 1 and few input channels (the stem),
//!   where the shifted GEMMs would have a tiny inner dimension. 1×1 stride-1 unpadded
//!   convolutions take this path for the input gradient and for wide forwards, where it needs no
//!   copy at all: the image planes are the GEMM operand.
//!
//! Without AVX-512, **Shifted** is used for stride 1 with ≥ 16 input channels and **Im2col**
//! otherwise. All paths are checked against [`reference`] in `tests/kernels_cnn.rs`.
//! Images are processed in order and each GEMM reduces in a fixed order, so results do not depend
//! on the thread count (every parallel faer product goes through [`super::gemm::matmul`], which
//! never lets faer split a reduction among threads).

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::gemm::{Operand, gemm, matmul};
use super::simd::{Isa, isa, supported};
use super::{conv_direct, conv_winograd};

/// Convolution algorithm (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Algo {
    /// Copy patches, then GEMM.
    Im2col,
    /// Implicit GEMM through faer on shifted views of the padded input (stride 1 only).
    Shifted,
    /// Register-blocked direct convolution ([`super::conv_direct`]) at the given instruction set
    /// (backward-data for strides > 1 falls back to `Im2col`).
    Direct(Isa),
    /// Winograd F(2×2, 3×3) ([`super::conv_winograd`]): forward, input and weight gradient of
    /// 3×3 stride-1 layers (the default for ≥ 256 input and output channels); other shapes use
    /// [`Algo::choose`]'s algorithm.
    Winograd,
}

impl Algo {
    /// The algorithm used for `g` by [`forward`] and [`backward_input`]: a plain GEMM for 1×1
    /// stride-1 unpadded convolutions, else the AVX-512 direct kernels when the CPU has them,
    /// otherwise faer on shifted views (stride 1, ≥ 16 channels) or im2col.
    pub fn choose(g: &Geom) -> Algo {
        if is_pointwise(g) {
            // A plain GEMM on the image planes: no copies at all. (The output-channel-vector
            // tiles in place were slower here: 512→64 at 24×80 forward 1.37 vs 1.12 ms, input
            // gradient 1.38 vs 1.06 ms; 512→512 at 24×80 b3 28.2 vs 22.1 / 30.3 vs 26.5 ms.
            // Narrow pointwise forwards take the row tiles instead, see `choose_forward`.)
            Algo::Im2col
        } else if isa() == Isa::Avx512 {
            Algo::Direct(Isa::Avx512)
        } else if g.stride == (1, 1) && g.c >= 16 {
            Algo::Shifted
        } else {
            Algo::Im2col
        }
    }
    /// The algorithm [`forward`] uses: as [`Algo::choose`], except that pointwise layers with at
    /// most 128 outputs run the position-vector tiles of the direct path on their image planes
    /// (a 64-float-aligned panel per reduction block): 512→64 at 24×80 1.01 vs 1.17 ms on one
    /// thread, 0.58 vs 0.65 on two (medians of five runs each). Wider ones stay on faer
    /// (512→512 b3 22.5 vs 22.8 ms, no clear gain; 1024→512 17.1 vs 15.1 ms).
    pub fn choose_forward(g: &Geom) -> Algo {
        if conv_winograd::applicable(g) {
            return Algo::Winograd;
        }
        if is_pointwise(g) && g.o <= 128 && isa() == Isa::Avx512 {
            return Algo::Direct(Isa::Avx512);
        }
        Algo::choose(g)
    }

    /// The algorithm [`backward_input`] uses: Winograd where [`Algo::choose_forward`] picks it
    /// and the transposed convolution exists (padding ≤ 2·dilation), else [`Algo::choose`].
    pub fn choose_input_grad(g: &Geom) -> Algo {
        if conv_winograd::applicable(g) && conv_winograd::supports_input_grad(g) {
            return Algo::Winograd;
        }
        Algo::choose(g)
    }

    /// The algorithm [`backward_weight`] uses: Winograd where [`Algo::choose_forward`] picks it
    /// (3×3 stride 1, ≥ 256 channels), else as [`Algo::choose`], except for pointwise layers
    /// (below). (Wide stride-1
    /// layers used to go through faer on shifted views, whose long-reduction GEMMs beat the
    /// 4-channel dot-product tiles; the output-channel-vector tiles of the direct path now beat
    /// both: 512→512 d4 237 → 195 ms, 64→64 at 96×320 63 → 48 ms, one thread.)
    ///
    /// Narrow pointwise layers (< 128 outputs) that the direct tiles can read in place
    /// ([`conv_direct::pointwise_in_place`]) use them for the weight gradient: 512→64 at 24×80
    /// 0.95 vs 1.11–1.20 ms over three runs each. Wider ones stay on faer (1024→512 13–15 vs
    /// 14.6 ms, 512→512 b3 23–24 vs 21 ms: no clear gain), as do all pointwise input
    /// gradients.
    pub fn choose_weight_grad(g: &Geom) -> Algo {
        if conv_winograd::applicable(g) {
            return Algo::Winograd;
        }
        if is_pointwise(g)
            && g.o < 128
            && isa() == Isa::Avx512
            && conv_direct::pointwise_in_place(g)
        {
            return Algo::Direct(Isa::Avx512);
        }
        Algo::choose(g)
    }

    fn usable(self, g: &Geom) -> Algo {
        match self {
            Algo::Shifted if g.stride != (1, 1) => Algo::Im2col,
            Algo::Winograd if !conv_winograd::supports(g) => Algo::choose(g),
            a => a,
        }
    }
}

/// A strided read-only matrix view into a slice.
#[derive(Clone, Copy)]
struct View<'a> {
    data: &'a [f32],
    off: usize,
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    #[track_caller]
    fn mat(&self) -> MatRef<'a, f32> {
        if self.rows > 0 && self.cols > 0 {
            let last = self.off + (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            assert!(last < self.data.len(), "conv view out of bounds");
        }
        // SAFETY: every addressed element is inside `data` (checked above), which outlives 'a.
        unsafe {
            MatRef::from_raw_parts(
                self.data.as_ptr().add(self.off),
                self.rows,
                self.cols,
                self.rs as isize,
                self.cs as isize,
            )
        }
    }
    fn t(self) -> View<'a> {
        View {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }
}

/// `dst[off + i·rs + j] (+)= (a·b)[i, j]`, with rows of `dst` not overlapping (`rs ≥ n`):
/// [`Threads::Any`] through [`super::gemm::matmul`] (the same result at any thread count),
/// [`Threads::One`] on the calling thread (inside a parallel loop of the caller's).
#[track_caller]
fn gemm_view(
    dst: &mut [f32],
    off: usize,
    rs: usize,
    a: View,
    b: View,
    accumulate: bool,
    threads: Threads,
) {
    let (m, n) = (a.rows, b.cols);
    assert!(
        a.cols == b.rows && rs >= n && (m == 0 || n == 0 || off + (m - 1) * rs + n <= dst.len()),
        "conv gemm_view: bad shapes"
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the m×n view with row stride rs ≥ n has distinct elements, all inside `dst`
    // (checked above), and `dst` is borrowed mutably for the call.
    let c = unsafe { MatMut::from_raw_parts_mut(dst.as_mut_ptr().add(off), m, n, rs as isize, 1) };
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    match threads {
        Threads::Any => matmul(c, beta, a.mat(), b.mat(), 1.0),
        Threads::One => faer::linalg::matmul::matmul(c, beta, a.mat(), b.mat(), 1.0, Par::Seq),
    }
}

/// Where [`gemm_view`] may run.
#[derive(Clone, Copy)]
enum Threads {
    /// On rayon's threads (the result does not depend on how many).
    Any,
    /// On the calling thread only.
    One,
}

/// Layout of the padded input of the shifted algorithm.
struct Padded {
    wp: usize,
    /// Channel stride: `hp·wp` plus slack for the largest shift.
    cs: usize,
    /// Output-grid length `OH·wp`.
    q: usize,
}

impl Padded {
    fn new(g: &Geom) -> Padded {
        let (hp, wp) = (g.h + 2 * g.pad.0, g.w + 2 * g.pad.1);
        Padded {
            wp,
            cs: hp * wp + (g.kw - 1) * g.dil.1,
            q: g.oh * wp,
        }
    }
    fn shift(&self, g: &Geom, ky: usize, kx: usize) -> usize {
        ky * g.dil.0 * self.wp + kx * g.dil.1
    }
    /// Copies one image `[c, h, w]` into the zeroed padded buffer (padding stays zero).
    fn fill(&self, g: &Geom, x: &[f32], xp: &mut [f32]) {
        let f = |(c, dst): (usize, &mut [f32])| {
            for y in 0..g.h {
                let d = (y + g.pad.0) * self.wp + g.pad.1;
                dst[d..d + g.w].copy_from_slice(&x[(c * g.h + y) * g.w..][..g.w]);
            }
        };
        if xp.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            xp.par_chunks_mut(self.cs).enumerate().for_each(f);
        } else {
            xp.chunks_mut(self.cs).enumerate().for_each(f);
        }
    }
}

/// The geometry of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geom {
    /// Batch.
    pub n: usize,
    /// Input channels.
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub o: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride (rows, cols).
    pub stride: (usize, usize),
    /// Zero padding (rows, cols).
    pub pad: (usize, usize),
    /// Dilation (rows, cols).
    pub dil: (usize, usize),
    /// Output height.
    pub oh: usize,
    /// Output width.
    pub ow: usize,
}

impl Geom {
    /// The geometry for input `[n, c, h, w]` and weight `[o, c, kh, kw]`, or `None` when the
    /// (dilated) kernel does not fit in the padded input or a stride/dilation is zero.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        x: [usize; 4],
        wt: [usize; 4],
        stride: (usize, usize),
        pad: (usize, usize),
        dil: (usize, usize),
    ) -> Option<Geom> {
        let [n, c, h, w] = x;
        let [o, _, kh, kw] = wt;
        if stride.0 == 0 || stride.1 == 0 || dil.0 == 0 || dil.1 == 0 || kh == 0 || kw == 0 {
            return None;
        }
        let eh = dil.0 * (kh - 1) + 1;
        let ew = dil.1 * (kw - 1) + 1;
        if h + 2 * pad.0 < eh || w + 2 * pad.1 < ew {
            return None;
        }
        Some(Geom {
            n,
            c,
            h,
            w,
            o,
            kh,
            kw,
            stride,
            pad,
            dil,
            oh: (h + 2 * pad.0 - eh) / stride.0 + 1,
            ow: (w + 2 * pad.1 - ew) / stride.1 + 1,
        })
    }
    /// Multiply-adds of the forward pass.
    pub fn macs(&self) -> usize {
        self.n * self.o * self.oh * self.ow * self.c * self.kh * self.kw
    }
    fn in_plane(&self) -> usize {
        self.h * self.w
    }
    fn out_plane(&self) -> usize {
        self.oh * self.ow
    }
    fn k(&self) -> usize {
        self.c * self.kh * self.kw
    }
    /// Input row for output row `oy` and kernel row `ky` (may be out of range: padding).
    #[inline]
    fn iy(&self, oy: usize, ky: usize) -> isize {
        (oy * self.stride.0 + ky * self.dil.0) as isize - self.pad.0 as isize
    }
    #[inline]
    fn ix(&self, ox: usize, kx: usize) -> isize {
        (ox * self.stride.1 + kx * self.dil.1) as isize - self.pad.1 as isize
    }
    /// The range of `ox` whose input column for `kx` is inside `0..w`.
    fn valid_ox(&self, kx: usize) -> (usize, usize) {
        let lo = (0..self.ow)
            .find(|&ox| self.ix(ox, kx) >= 0)
            .unwrap_or(self.ow);
        let hi = (lo..self.ow)
            .find(|&ox| self.ix(ox, kx) >= self.w as isize)
            .unwrap_or(self.ow);
        (lo, hi)
    }
}

/// `col[(c·kh + ky)·kw + kx][oy·ow + ox] = x[c, iy, ix]` (0 in the padding) for one image.
fn im2col(g: &Geom, x: &[f32], col: &mut [f32]) {
    let p = g.out_plane();
    let fill = |(row, dst): (usize, &mut [f32])| {
        let c = row / (g.kh * g.kw);
        let ky = (row / g.kw) % g.kh;
        let kx = row % g.kw;
        let xc = &x[c * g.in_plane()..(c + 1) * g.in_plane()];
        let (lo, hi) = g.valid_ox(kx);
        for oy in 0..g.oh {
            let d = &mut dst[oy * g.ow..(oy + 1) * g.ow];
            let iy = g.iy(oy, ky);
            if iy < 0 || iy >= g.h as isize {
                d.fill(0.0);
                continue;
            }
            let src = &xc[iy as usize * g.w..(iy as usize + 1) * g.w];
            d[..lo].fill(0.0);
            d[hi..].fill(0.0);
            let x0 = g.ix(lo, kx) as usize;
            if g.stride.1 == 1 {
                d[lo..hi].copy_from_slice(&src[x0..x0 + (hi - lo)]);
            } else {
                for (i, v) in d[lo..hi].iter_mut().enumerate() {
                    *v = src[x0 + i * g.stride.1];
                }
            }
        }
    };
    if col.len() >= 1 << 15 && rayon::current_num_threads() > 1 {
        col.par_chunks_mut(p).enumerate().for_each(fill);
    } else {
        col.chunks_mut(p).enumerate().for_each(fill);
    }
}

/// The adjoint of [`im2col`]: `dx[c, iy, ix] += col[(c,ky,kx), (oy,ox)]` for one image.
fn col2im(g: &Geom, col: &[f32], dx: &mut [f32]) {
    let p = g.out_plane();
    let kk = g.kh * g.kw;
    let add = |(c, dxc): (usize, &mut [f32])| {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let src = &col[(c * kk + ky * g.kw + kx) * p..][..p];
                let (lo, hi) = g.valid_ox(kx);
                if lo >= hi {
                    continue;
                }
                let x0 = g.ix(lo, kx) as usize;
                for oy in 0..g.oh {
                    let iy = g.iy(oy, ky);
                    if iy < 0 || iy >= g.h as isize {
                        continue;
                    }
                    let d = &mut dxc[iy as usize * g.w..(iy as usize + 1) * g.w];
                    let s = &src[oy * g.ow + lo..oy * g.ow + hi];
                    if g.stride.1 == 1 {
                        for (a, b) in d[x0..x0 + (hi - lo)].iter_mut().zip(s) {
                            *a += b;
                        }
                    } else {
                        for (i, b) in s.iter().enumerate() {
                            d[x0 + i * g.stride.1] += b;
                        }
                    }
                }
            }
        }
    };
    if dx.len() >= 1 << 14 && rayon::current_num_threads() > 1 {
        dx.par_chunks_mut(g.in_plane()).enumerate().for_each(add);
    } else {
        dx.chunks_mut(g.in_plane()).enumerate().for_each(add);
    }
}

/// True when the convolution is a plain per-pixel matrix product (1×1, stride 1, no padding):
/// the input plane is its own im2col matrix.
/// 1×1, stride 1, no padding: a plain GEMM on the image planes.
pub(super) fn is_pointwise(g: &Geom) -> bool {
    g.kh == 1 && g.kw == 1 && g.stride == (1, 1) && g.pad == (0, 0)
}

/// Output `[n, o, oh, ow]` of the convolution of `x` `[n, c, h, w]` with `wt` `[o, c, kh, kw]`
/// plus the optional per-channel `bias`.
pub fn forward(g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    forward_with(Algo::choose_forward(g), g, x, wt, bias)
}

/// [`forward`] with an explicit algorithm (`Shifted` falls back to `Im2col` for strides > 1).
pub fn forward_with(algo: Algo, g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    match algo.usable(g) {
        Algo::Im2col => forward_im2col(g, x, wt, bias),
        Algo::Shifted => forward_shifted(g, x, wt, bias),
        Algo::Direct(i) => conv_direct::forward(supported(i), g, x, wt, bias),
        Algo::Winograd => conv_winograd::forward(isa(), g, x, wt, bias),
    }
}

fn forward_shifted(g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let pd = Padded::new(g);
    let (p, kk) = (g.out_plane(), g.kh * g.kw);
    let mut out = vec![0.0f32; g.n * g.o * p];
    let mut xp = vec![0.0f32; g.c * pd.cs];
    let mut ybig = vec![0.0f32; g.o * pd.q];
    for b in 0..g.n {
        pd.fill(
            g,
            &x[b * g.c * g.in_plane()..][..g.c * g.in_plane()],
            &mut xp,
        );
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let tap = ky * g.kw + kx;
                let a = View {
                    data: wt,
                    off: tap,
                    rows: g.o,
                    cols: g.c,
                    rs: g.c * kk,
                    cs: kk,
                };
                let bm = View {
                    data: &xp,
                    off: pd.shift(g, ky, kx),
                    rows: g.c,
                    cols: pd.q,
                    rs: pd.cs,
                    cs: 1,
                };
                gemm_view(&mut ybig, 0, pd.q, a, bm, tap > 0, Threads::Any);
            }
        }
        let ob = &mut out[b * g.o * p..(b + 1) * g.o * p];
        let crop = |(o, dst): (usize, &mut [f32])| {
            let bv = bias.map_or(0.0, |bb| bb[o]);
            for y in 0..g.oh {
                let src = &ybig[o * pd.q + y * pd.wp..][..g.ow];
                for (d, &s) in dst[y * g.ow..(y + 1) * g.ow].iter_mut().zip(src) {
                    *d = s + bv;
                }
            }
        };
        if ob.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            ob.par_chunks_mut(p).enumerate().for_each(crop);
        } else {
            ob.chunks_mut(p).enumerate().for_each(crop);
        }
    }
    out
}

/// The cotangent of one image on the padded-width grid (`o × q`, zero in the garbage columns).
fn grad_grid(g: &Geom, pd: &Padded, gb: &[f32], gbig: &mut [f32]) {
    let p = g.out_plane();
    let f = |(o, dst): (usize, &mut [f32])| {
        for y in 0..g.oh {
            dst[y * pd.wp..y * pd.wp + g.ow].copy_from_slice(&gb[o * p + y * g.ow..][..g.ow]);
        }
    };
    if gbig.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
        gbig.par_chunks_mut(pd.q).enumerate().for_each(f);
    } else {
        gbig.chunks_mut(pd.q).enumerate().for_each(f);
    }
}

fn backward_input_shifted(g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    let pd = Padded::new(g);
    let (p, kk) = (g.out_plane(), g.kh * g.kw);
    let mut gbig = vec![0.0f32; g.o * pd.q];
    let mut dxp = vec![0.0f32; g.c * pd.cs];
    for b in 0..g.n {
        grad_grid(g, &pd, &gy[b * g.o * p..][..g.o * p], &mut gbig);
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let tap = ky * g.kw + kx;
                // W_tapᵀ: c × o.
                let a = View {
                    data: wt,
                    off: tap,
                    rows: g.c,
                    cols: g.o,
                    rs: kk,
                    cs: g.c * kk,
                };
                let bm = View {
                    data: &gbig,
                    off: 0,
                    rows: g.o,
                    cols: pd.q,
                    rs: pd.q,
                    cs: 1,
                };
                gemm_view(
                    &mut dxp,
                    pd.shift(g, ky, kx),
                    pd.cs,
                    a,
                    bm,
                    true,
                    Threads::Any,
                );
            }
        }
        let db = &mut dx[b * g.c * g.in_plane()..][..g.c * g.in_plane()];
        let crop = |(c, dst): (usize, &mut [f32])| {
            for y in 0..g.h {
                let src = &dxp[c * pd.cs + (y + g.pad.0) * pd.wp + g.pad.1..][..g.w];
                for (d, &s) in dst[y * g.w..(y + 1) * g.w].iter_mut().zip(src) {
                    *d += s;
                }
            }
        };
        if db.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            db.par_chunks_mut(g.in_plane()).enumerate().for_each(crop);
        } else {
            db.chunks_mut(g.in_plane()).enumerate().for_each(crop);
        }
        if b + 1 < g.n {
            dxp.fill(0.0);
        }
    }
}

fn backward_weight_shifted(g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    let pd = Padded::new(g);
    let (p, kk) = (g.out_plane(), g.kh * g.kw);
    let mut gbig = vec![0.0f32; g.o * pd.q];
    let mut xp = vec![0.0f32; g.c * pd.cs];
    // Tap-major accumulator [tap][o][c], added into dw once at the end.
    let mut acc = vec![0.0f32; kk * g.o * g.c];
    for b in 0..g.n {
        grad_grid(g, &pd, &gy[b * g.o * p..][..g.o * p], &mut gbig);
        pd.fill(
            g,
            &x[b * g.c * g.in_plane()..][..g.c * g.in_plane()],
            &mut xp,
        );
        // One sequential GEMM per tap, the taps in parallel: faer's own parallelism splits only
        // the small O×C output of these long reductions, which made 2 threads slower than one
        // (64→64 at 96×320: 140 vs 62 ms). Each tap's sum is the same at any thread count.
        let (gbig, xp) = (&gbig, &xp);
        let tap_gemm = |(tap, dst): (usize, &mut [f32])| {
            let a = View {
                data: gbig,
                off: 0,
                rows: g.o,
                cols: pd.q,
                rs: pd.q,
                cs: 1,
            };
            let xs = View {
                data: xp,
                off: pd.shift(g, tap / g.kw, tap % g.kw),
                rows: g.c,
                cols: pd.q,
                rs: pd.cs,
                cs: 1,
            };
            gemm_view(dst, 0, g.c, a, xs.t(), b > 0, Threads::One);
        };
        let per_tap = (g.o * g.c).max(1);
        if kk > 1 && rayon::current_num_threads() > 1 {
            acc.par_chunks_mut(per_tap).enumerate().for_each(tap_gemm);
        } else {
            acc.chunks_mut(per_tap).enumerate().for_each(tap_gemm);
        }
    }
    for o in 0..g.o {
        for c in 0..g.c {
            for tap in 0..kk {
                dw[(o * g.c + c) * kk + tap] += acc[(tap * g.o + o) * g.c + c];
            }
        }
    }
}

/// The im2col buffer for `g` (empty for pointwise convolutions, which use the image itself).
fn col_buffer(g: &Geom) -> Vec<f32> {
    if is_pointwise(g) {
        Vec::new()
    } else {
        vec![0.0f32; g.k() * g.out_plane()]
    }
}

/// The `[k, p]` patch matrix of image `xb`: the image itself for pointwise convolutions, else
/// its im2col copy in `col`.
fn patches<'a>(g: &Geom, xb: &'a [f32], col: &'a mut [f32]) -> &'a [f32] {
    if is_pointwise(g) {
        xb
    } else {
        im2col(g, xb, col);
        col
    }
}

fn forward_im2col(g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (p, k) = (g.out_plane(), g.k());
    let mut out = vec![0.0f32; g.n * g.o * p];
    let mut col = col_buffer(g);
    for b in 0..g.n {
        let xb = &x[b * g.c * g.in_plane()..(b + 1) * g.c * g.in_plane()];
        let ob = &mut out[b * g.o * p..(b + 1) * g.o * p];
        let cm = patches(g, xb, &mut col);
        gemm(
            ob,
            g.o,
            p,
            Operand::n(wt, g.o, k),
            Operand::n(cm, k, p),
            1.0,
            false,
        );
        if let Some(bias) = bias {
            for (row, &bv) in ob.chunks_mut(p.max(1)).zip(bias) {
                row.iter_mut().for_each(|v| *v += bv);
            }
        }
    }
    out
}

/// `dx += ∂⟨gy, conv(x)⟩/∂x`: the transposed convolution of `gy` with `wt`.
pub fn backward_input(g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    backward_input_with(Algo::choose_input_grad(g), g, gy, wt, dx)
}

/// [`backward_input`] with an explicit algorithm.
pub fn backward_input_with(algo: Algo, g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    match algo.usable(g) {
        Algo::Im2col => backward_input_im2col(g, gy, wt, dx),
        Algo::Shifted => backward_input_shifted(g, gy, wt, dx),
        Algo::Direct(_) if g.stride != (1, 1) => backward_input_im2col(g, gy, wt, dx),
        Algo::Direct(i) => conv_direct::backward_input(supported(i), g, gy, wt, dx),
        Algo::Winograd if conv_winograd::supports_input_grad(g) => {
            conv_winograd::backward_input(isa(), g, gy, wt, dx)
        }
        Algo::Winograd => backward_input_with(Algo::choose(g), g, gy, wt, dx),
    }
}

fn backward_input_im2col(g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    let (p, k) = (g.out_plane(), g.k());
    let mut col = col_buffer(g);
    for b in 0..g.n {
        let gb = &gy[b * g.o * p..(b + 1) * g.o * p];
        let db = &mut dx[b * g.c * g.in_plane()..(b + 1) * g.c * g.in_plane()];
        if is_pointwise(g) {
            gemm(
                db,
                k,
                p,
                Operand::t(wt, g.o, k),
                Operand::n(gb, g.o, p),
                1.0,
                true,
            );
        } else {
            gemm(
                &mut col,
                k,
                p,
                Operand::t(wt, g.o, k),
                Operand::n(gb, g.o, p),
                1.0,
                false,
            );
            col2im(g, &col, db);
        }
    }
}

/// `dw += ∂⟨gy, conv(x)⟩/∂w = Σ_b gy_b · im2col(x_b)ᵀ` (images added in order).
pub fn backward_weight(g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    backward_weight_with(Algo::choose_weight_grad(g), g, gy, x, dw)
}

/// [`backward_weight`] with an explicit algorithm.
pub fn backward_weight_with(algo: Algo, g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    match algo.usable(g) {
        Algo::Im2col => backward_weight_im2col(g, gy, x, dw),
        Algo::Shifted => backward_weight_shifted(g, gy, x, dw),
        Algo::Direct(i) => conv_direct::backward_weight(supported(i), g, gy, x, dw),
        Algo::Winograd if conv_winograd::supports(g) => {
            conv_winograd::backward_weight(isa(), g, gy, x, dw)
        }
        Algo::Winograd => backward_weight_with(Algo::choose_weight_grad(g), g, gy, x, dw),
    }
}

fn backward_weight_im2col(g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    let (p, k) = (g.out_plane(), g.k());
    let mut col = col_buffer(g);
    for b in 0..g.n {
        let xb = &x[b * g.c * g.in_plane()..(b + 1) * g.c * g.in_plane()];
        let gb = &gy[b * g.o * p..(b + 1) * g.o * p];
        let cm = patches(g, xb, &mut col);
        gemm(
            dw,
            g.o,
            k,
            Operand::n(gb, g.o, p),
            Operand::t(cm, k, p),
            1.0,
            true,
        );
    }
}

/// `db[o] += Σ_{b,oy,ox} gy[b, o, oy, ox]` (summed in f64 per channel, images in order).
pub fn backward_bias(g: &Geom, gy: &[f32], db: &mut [f32]) {
    let p = g.out_plane();
    for (o, d) in db.iter_mut().enumerate() {
        let mut s = 0.0f64;
        for b in 0..g.n {
            s += super::reduce::sum(&gy[(b * g.o + o) * p..(b * g.o + o + 1) * p]) as f64;
        }
        *d += s as f32;
    }
}

/// The naive definition: `y[b,o,oy,ox] = bias[o] + Σ_{c,ky,kx} w[o,c,ky,kx] ·
/// x[b, c, oy·sh + ky·dh − ph, ox·sw + kx·dw − pw]` (zero outside the input).
pub fn reference<F: num_traits::Float>(g: &Geom, x: &[F], wt: &[F], bias: Option<&[F]>) -> Vec<F> {
    let mut out = vec![F::zero(); g.n * g.o * g.oh * g.ow];
    for b in 0..g.n {
        for o in 0..g.o {
            for oy in 0..g.oh {
                for ox in 0..g.ow {
                    let mut s = bias.map_or(F::zero(), |bb| bb[o]);
                    for c in 0..g.c {
                        for ky in 0..g.kh {
                            for kx in 0..g.kw {
                                let (iy, ix) = (g.iy(oy, ky), g.ix(ox, kx));
                                if iy < 0 || ix < 0 || iy >= g.h as isize || ix >= g.w as isize {
                                    continue;
                                }
                                let xi = ((b * g.c + c) * g.h + iy as usize) * g.w + ix as usize;
                                let wi = ((o * g.c + c) * g.kh + ky) * g.kw + kx;
                                s = s + wt[wi] * x[xi];
                            }
                        }
                    }
                    out[((b * g.o + o) * g.oh + oy) * g.ow + ox] = s;
                }
            }
        }
    }
    out
}
