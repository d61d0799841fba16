//! 2-D convolution kernels (NCHW, weight `O×C×kh×kw`, zero padding, stride, dilation, groups 1).
//!
//! * [`Geom`] describes one convolution; [`Geom::new`] computes the output size like PyTorch:
//!   `OH = (H + 2·ph − dh·(kh−1) − 1) / sh + 1`.
//! * [`forward`], [`backward_input`], [`backward_weight`], [`backward_bias`] are the fast paths;
//!   the backward kernels **accumulate** into their destination.
//! * [`reference`] is the naive seven-loop definition (the oracle), generic over the float type.
//!
//! Four algorithms, Winograd with two tiles ([`Algo`], chosen per shape by [`Algo::choose_forward`],
//! [`Algo::choose_input_grad`] and [`Algo::choose_weight_grad`]):
//!
//! * **Winograd** (forward, input and weight gradient of 3×3 stride-1 layers with ≥ 256 input
//!   and output channels, any dilation: DRN layers 5–8 and the wide decoder convolutions):
//!   minimal filtering, faer GEMMs on transformed tiles. Forwards use F(2×2, 3×3) (16 GEMMs,
//!   2.25× fewer multiply–adds); the input and weight gradients F(4×4, 3×3) (36 GEMMs, 4×
//!   fewer) on maps with at least 64 4×4 tiles, which F(4×4)'s larger error allows there and
//!   not in the forward — see [`winograd`], [`winograd::forward_tile`] and
//!   [`winograd::gradient_tile`].
//! * **Direct** (default on AVX2 and AVX-512 CPUs): register-blocked implicit GEMM with
//!   hand-written AVX-512 and AVX2 + FMA micro-kernels (the AVX2 ones shaped for 16 ymm
//!   registers, bit-identical to the AVX-512 ones), any stride for forward and weight gradient (strided inputs are split
//!   into phase planes), stride 1 for the input gradient — see [`direct`] and, for
//!   layers with ≥ 16 output channels (input channels, for the input gradient), the
//!   output-channel-vector tiles of `ovec`. It reads
//!   the padded image in place, where a GEMM library needs packed copies (im2col) or short
//!   per-tap reductions (shifted views). Forwards with 8–31 output channels, and pointwise
//!   forwards with ≤ 128 outputs, use its position-vector tiles (`rows`), which store into
//!   the output planes directly.
//! * **Shifted** (implicit GEMM, stride 1): the input is zero-padded once into `Xp` (channel planes
//!   `Hp×Wp`, each followed by some slack). On the padded-width output grid `q = oy·Wp + ox`, tap
//!   `(ky, kx)` reads `Xp[c, q + ky·dh·Wp + kx·dw]` — a *constant shift* per tap, so the tap's
//!   contribution is one GEMM `Y (+)= W_tap · Xp_shifted` on strided views, without copying
//!   patches. Columns `ox ≥ OW` of the grid are garbage and dropped (their cotangent is zero in the
//!   backward pass). Backward-data is the same GEMMs transposed, accumulating into shifted views of
//!   a padded gradient; backward-weight is `dW_tap += G · Xp_shiftedᵀ` (long reduction over `q`).
//!   Kept as a checked alternative ([`forward_with`]); no longer a default.
//! * **Im2col** (any stride): `col[(c,ky,kx), (oy,ox)]` is copied out, then one faer GEMM per
//!   image; col2im for the input gradient. Used for strides > 1 and few input channels (the stem),
//!   where the shifted GEMMs would have a tiny inner dimension. 1×1 stride-1 unpadded
//!   convolutions take this path for the input gradient and for wide forwards, where it needs no
//!   copy at all: the image planes are the GEMM operand.
//!
//! The direct kernels run at every level, the scalar ones fusing each multiply–add like the
//! SIMD ones, so a step gives the same bytes at every level (`tests/determinism.rs`). All paths
//! are checked against [`reference`] in `tests/kernels_cnn.rs`, each at every level the CPU has
//! through [`simd::with_isa`](super::simd::with_isa). Every entry point reads the level once
//! ([`isa`]) and passes it down as a value, so the rayon tasks of a call all run at it.
//!
//! The `*_with(algo, …)` entry points stay beside the defaults: they pick an *algorithm*, not an
//! instruction set, so that tests and benchmarks can compare every algorithm on one shape.
//!
//! # Three micro-kernel families
//! [`direct`], `ovec` and `rows` each have their own `Tile` and `tile_scalar` / `tile_avx2` /
//! `tile_avx512`, because what a tile holds in registers differs and so do its operands: `direct`
//! broadcasts 4 weights against 6 input vectors over grid positions (padding columns included,
//! into a grid-shaped buffer); `ovec` loads weight vectors over 16 output channels and broadcasts
//! inputs (into a vector-major buffer that a transposing crop turns into NCHW); `rows` broadcasts
//! 8 weights against masked input vectors of one output row and stores into the NCHW planes
//! directly, starting from the bias. A common `Tile` would need the union of their fields and a
//! branch on the family in every kernel. What they share lives in `shared`: the (channel, tap)
//! offsets of a reduction block (`pair_offsets`), the output grid, `Accum`,
//! the pointer wrapper, the transposes between channel planes and 16-lane rows and the scratch
//! pool; and all three keep the same contract, one flat reduction over (channel, tap) pairs with
//! fused multiply–adds in the same order at every level.
//! Images are processed in order and each GEMM reduces in a fixed order, so results do not depend
//! on the thread count (every parallel faer product goes through [`super::gemm::matmul`], which
//! never lets faer split a reduction among threads).

mod direct;
mod geom;
mod im2col;
mod ovec;
mod rows;
mod shared;
mod shifted;
mod winograd;

pub use geom::Geom;

use super::simd::isa;
use geom::is_pointwise;
pub(crate) use shared::SyncPtr;
use winograd::Tile;

/// Convolution algorithm (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Algo {
    /// Copy patches, then GEMM.
    Im2col,
    /// Implicit GEMM through faer on shifted views of the padded input (stride 1 only).
    Shifted,
    /// Register-blocked direct convolution ([`direct`]) at the level in use ([`isa`])
    /// (backward-data for strides > 1 falls back to `Im2col`).
    Direct,
    /// Winograd F(2×2, 3×3) ([`winograd`]): forward, input and weight gradient of
    /// 3×3 stride-1 layers (the default for the forwards of layers with ≥ 256 input and output
    /// channels, and for their gradients on small maps); other shapes use [`Algo::choose`]'s
    /// algorithm.
    Winograd,
    /// Winograd F(4×4, 3×3) ([`winograd`]): as [`Algo::Winograd`] with 4×4 output tiles (36
    /// products per 16 outputs instead of 16 per 4; the default for the gradients of layers
    /// with ≥ 256 channels and ≥ 64 tiles).
    Winograd4,
}

impl Algo {
    /// The algorithm used for `g` by [`forward`] and [`backward_input`]: a plain GEMM for 1×1
    /// stride-1 unpadded convolutions, else the direct kernels.
    pub fn choose(g: &Geom) -> Algo {
        if is_pointwise(g) {
            // A plain GEMM on the image planes: no copies at all. (The output-channel-vector
            // tiles in place were slower here: 512→64 at 24×80 forward 1.37 vs 1.12 ms, input
            // gradient 1.38 vs 1.06 ms; 512→512 at 24×80 b3 28.2 vs 22.1 / 30.3 vs 26.5 ms.
            // Narrow pointwise forwards take the row tiles instead, see `choose_forward`.)
            Algo::Im2col
        } else {
            // At every level, so that every level gives the same bytes (the scalar tiles fuse
            // their multiply–adds like the SIMD ones).
            Algo::Direct
        }
    }
    /// The algorithm [`forward`] uses: as [`Algo::choose`], except that pointwise layers with at
    /// most 128 outputs run the position-vector tiles of the direct path on their image planes
    /// (a 64-float-aligned panel per reduction block): 512→64 at 24×80 1.01 vs 1.17 ms on one
    /// thread, 0.58 vs 0.65 on two (medians of five runs each). Wider ones stay on faer
    /// (512→512 b3 22.5 vs 22.8 ms, no clear gain; 1024→512 17.1 vs 15.1 ms).
    ///
    /// 3×3 stride-1 layers with at least 256 input and output channels take Winograd F(2×2)
    /// ([`winograd::forward_tile`], which says why not F(4×4)).
    pub fn choose_forward(g: &Geom) -> Algo {
        if let Some(a) = Algo::winograd(winograd::forward_tile(g)) {
            return a;
        }
        if is_pointwise(g) && g.o <= 128 {
            return Algo::Direct;
        }
        Algo::choose(g)
    }

    /// The algorithm [`backward_input`] uses: Winograd where [`Algo::choose_forward`] picks it
    /// and the transposed convolution exists (padding ≤ 2·dilation), F(4×4) on maps with
    /// enough tiles ([`winograd::gradient_tile`]); else [`Algo::choose`].
    pub fn choose_input_grad(g: &Geom) -> Algo {
        match Algo::winograd(winograd::gradient_tile(g)) {
            Some(a) if winograd::supports_input_grad(g) => a,
            _ => Algo::choose(g),
        }
    }

    /// The Winograd algorithm of `tile`, if any.
    fn winograd(tile: Option<Tile>) -> Option<Algo> {
        tile.map(|t| match t {
            Tile::F2 => Algo::Winograd,
            Tile::F4 => Algo::Winograd4,
        })
    }

    /// The algorithm [`backward_weight`] uses: Winograd where [`Algo::choose_forward`] picks it
    /// (3×3 stride 1, ≥ 256 channels), F(4×4) on maps with enough tiles
    /// ([`winograd::gradient_tile`]), else as [`Algo::choose`], except for pointwise layers
    /// (below). (Wide stride-1
    /// layers used to go through faer on shifted views, whose long-reduction GEMMs beat the
    /// 4-channel dot-product tiles; the output-channel-vector tiles of the direct path now beat
    /// both: 512→512 d4 237 → 195 ms, 64→64 at 96×320 63 → 48 ms, one thread.)
    ///
    /// Narrow pointwise layers (< 128 outputs) that the direct tiles can read in place
    /// ([`direct::pointwise_in_place`]) use them for the weight gradient: 512→64 at 24×80
    /// 0.95 vs 1.11–1.20 ms over three runs each. Wider ones stay on faer (1024→512 13–15 vs
    /// 14.6 ms, 512→512 b3 23–24 vs 21 ms: no clear gain), as do all pointwise input
    /// gradients.
    pub fn choose_weight_grad(g: &Geom) -> Algo {
        if let Some(a) = Algo::winograd(winograd::gradient_tile(g)) {
            return a;
        }
        if is_pointwise(g) && g.o < 128 && direct::pointwise_in_place(g) {
            return Algo::Direct;
        }
        Algo::choose(g)
    }

    fn usable(self, g: &Geom) -> Algo {
        match self {
            Algo::Shifted if g.stride != (1, 1) => Algo::Im2col,
            Algo::Winograd | Algo::Winograd4 if !winograd::supports(g) => Algo::choose(g),
            a => a,
        }
    }
}

/// Output `[n, o, oh, ow]` of the convolution of `x` `[n, c, h, w]` with `wt` `[o, c, kh, kw]`
/// plus the optional per-channel `bias`.
pub fn forward(g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    forward_with(Algo::choose_forward(g), g, x, wt, bias)
}

/// [`forward`] with an explicit algorithm (`Shifted` falls back to `Im2col` for strides > 1).
pub fn forward_with(algo: Algo, g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let isa = isa();
    match algo.usable(g) {
        Algo::Im2col => im2col::forward(g, x, wt, bias),
        Algo::Shifted => shifted::forward(g, x, wt, bias),
        Algo::Direct => direct::forward(isa, g, x, wt, bias),
        Algo::Winograd => winograd::forward(isa, Tile::F2, g, x, wt, bias),
        Algo::Winograd4 => winograd::forward(isa, Tile::F4, g, x, wt, bias),
    }
}

/// `dx += ∂⟨gy, conv(x)⟩/∂x`: the transposed convolution of `gy` with `wt`.
pub fn backward_input(g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    backward_input_with(Algo::choose_input_grad(g), g, gy, wt, dx)
}

/// [`backward_input`] with an explicit algorithm.
pub fn backward_input_with(algo: Algo, g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    let isa = isa();
    match algo.usable(g) {
        Algo::Im2col => im2col::backward_input(g, gy, wt, dx),
        Algo::Shifted => shifted::backward_input(g, gy, wt, dx),
        Algo::Direct if g.stride != (1, 1) => im2col::backward_input(g, gy, wt, dx),
        Algo::Direct => direct::backward_input(isa, g, gy, wt, dx),
        Algo::Winograd if winograd::supports_input_grad(g) => {
            winograd::backward_input(isa, Tile::F2, g, gy, wt, dx)
        }
        Algo::Winograd4 if winograd::supports_input_grad(g) => {
            winograd::backward_input(isa, Tile::F4, g, gy, wt, dx)
        }
        Algo::Winograd | Algo::Winograd4 => backward_input_with(Algo::choose(g), g, gy, wt, dx),
    }
}

/// `dw += ∂⟨gy, conv(x)⟩/∂w = Σ_b gy_b · im2col(x_b)ᵀ` (images added in order).
pub fn backward_weight(g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    backward_weight_with(Algo::choose_weight_grad(g), g, gy, x, dw)
}

/// [`backward_weight`] with an explicit algorithm.
pub fn backward_weight_with(algo: Algo, g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    let isa = isa();
    match algo.usable(g) {
        Algo::Im2col => im2col::backward_weight(g, gy, x, dw),
        Algo::Shifted => shifted::backward_weight(g, gy, x, dw),
        Algo::Direct => direct::backward_weight(isa, g, gy, x, dw),
        Algo::Winograd => winograd::backward_weight(isa, Tile::F2, g, gy, x, dw),
        Algo::Winograd4 => winograd::backward_weight(isa, Tile::F4, g, gy, x, dw),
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
