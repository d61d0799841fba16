//! Winograd minimal filtering of wide 3×3 stride-1 convolutions, any dilation — forward, input
//! gradient and weight gradient — with two output tiles ([`Tile`]): F(2×2, 3×3), 16 products
//! per 2×2 outputs instead of 36 (2.25× fewer multiply–adds in the reduction), and F(4×4, 3×3),
//! 36 products per 4×4 outputs instead of 144 (4×, i.e. 1.78× fewer than F(2×2)).
//!
//! # Scheme (Lavin & Gray's minimal filtering, correlation form)
//! In one dimension, the `m` outputs `y_i = Σ_k g_k d_{i+k}` of a 3-tap filter on `A = m + 2`
//! inputs are `y = Aᵀ·[(G·g) ⊙ (Bᵀ·d)]`. F(2, 3): `Bᵀ·d = (d0 − d2, d1 + d2, d2 − d1, d1 − d3)`,
//! `G·g = (g0, (g0+g2+g1)/2, (g0+g2−g1)/2, g2)`, `y = (m0 + m1 + m2, m1 − m2 − m3)`.
//! F(4, 3) uses the interpolation points 0, ±1, ±2 and ∞ (the formulas are at `bt`, `g_col` and
//! `atr`). The 2-D transforms apply them along rows and columns. For every one of the `A²`
//! transformed positions `ξ`, `M[ξ] = V[ξ] · U[ξ]ᵀ` is one GEMM (`tiles × c` by `c × o`, through
//! faer), and the output transform turns the `A²` values of a tile into its `m × m` outputs.
//!
//! With dilation `d` a tile covers outputs `(r + d·i, c + d·j)`, `i, j < m`, and reads the
//! `A × A` inputs `d` apart; tile origins are the positions `p` with `p mod m·d < d` (per axis),
//! which cover every output once (the last tile of a phase may overhang the output: its extra
//! outputs are dropped, and its cotangents count as zero).
//!
//! # Layout
//! Transforms run 16 channels at a time, one per vector lane: each image's 16-channel block is
//! transposed (16 × 16 register transposes, `retile`) into a zero-padded
//! position-major image, the `A²` transformed values of a tile are lane-rows of `V[ξ]`
//! (`tiles × c`, row-major), and the output transform reads lane-rows of `M[ξ]` and transposes
//! its results back into the NCHW planes with the bias (`untile`). `V` and `M`
//! start on 64-byte boundaries so that no lane-row straddles two cache lines. The weight
//! transforms also take 16 channels per lane, so that each plane of `U` receives runs of 16.
//!
//! # Determinism and accuracy
//! The transforms are additions, subtractions and products by constants in a fixed order, never
//! fused (F(2×2)'s halving is exact; F(4×4)'s weight transform multiplies by the rounded
//! 1/6, 1/12 and 1/24), the GEMMs reduce over channels in faer's fixed order and run one per
//! task, so results do not depend on the thread count or the instruction set
//! (`tests/kernels_cnn.rs` checks every level the CPU has, bit for bit).
//!
//! Against the f64 reference (`examples/wino_accuracy.rs`; inputs, weights, cotangents uniform
//! in [−1, 1]; max |error| / max |reference|, and mean |error| / mean |reference|), 512→512 at
//! [3, 512, 24, 80]:
//!
//! | | forward max / mean | input grad max / mean | weight grad max / mean |
//! |---|---|---|---|
//! | direct, d1 | 3.0e-6 / 1.05e-6 | 2.9e-6 / 1.05e-6 | 3.1e-6 / 1.17e-6 |
//! | F(2×2), d1 | 9.8e-7 / 6.7e-7 | 8.9e-7 / 6.7e-7 | 9.4e-7 / 6.5e-7 |
//! | F(4×4), d1 | 2.9e-5 / 3.3e-6 | 2.0e-5 / 3.3e-6 | 1.5e-5 / 3.0e-6 |
//! | F(4×4), d2 | 2.0e-5 / 3.4e-6 | 1.9e-5 / 3.4e-6 | 1.4e-5 / 3.1e-6 |
//! | F(4×4), d4 | 1.7e-5 / 3.0e-6 | 1.6e-5 / 3.0e-6 | 9.1e-6 / 3.2e-6 |
//!
//! (256→256 d2 at [1, 256, 24, 80]: F(4×4) 1.6e-5 / 2.4e-6, 1.3e-5 / 2.4e-6, 6.0e-6 / 1.8e-6;
//! F(2×2) and direct as at 512.) F(2×2) is more accurate than the direct kernels (its GEMMs
//! sum in blocks); F(4×4) has 3× the direct kernels' mean error and 5–10× their worst, from
//! the ±8 and ±4 of `Aᵀ` and the 1/24 of `G`. `tests/kernels_cnn.rs` bounds F(2×2) by 1e-5 and
//! F(4×4) by 1e-4. With F(4×4) forwards the whole network's outputs miss the 1e-4 floor of
//! `tests/parity.rs` (`full_forward_eval`), so the defaults ([`forward_tile`],
//! [`gradient_tile`]) use it for the input and weight gradients only, whose ≈ 1e-3 floors it
//! meets.
//!
//! Speed on the AVX2 EPYC (one thread, on-CPU time, ms, medians of three rounds on a loaded
//! machine; BENCHMARKS.md "Convolution"), 512→512 at [3, 512, 24, 80], F(2×2) → F(4×4):
//!
//! | dilation | forward | input gradient | weight gradient |
//! |---|---|---|---|
//! | 4 | 213 → 171 | 196 → 163 | 313 → 218 |
//! | 2 | 175 → 125 | 182 → 127 | 259 → 150 |
//! | 1 | 212 → 121 | 189 → 126 | 250 → 141 |
//!
//! At d4 the 6×20 phase planes waste a quarter of the 4×4 tiles' rows (8 computed for 6) and
//! F(4×4) still does 1.33× fewer products than F(2×2); it loses only where the batch has few
//! tiles ([`MIN_TILES_F4`]).

use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;

use super::geom::Geom;
use super::shared::{Accum, Rows, Scratch, SyncPtr, retile, untile};
use crate::tensor::kernels::simd::{Isa, multiversion};

/// True when [`forward`] can compute `g`: a 3×3 kernel, stride 1 (any padding and dilation).
pub fn supports(g: &Geom) -> bool {
    g.kh == 3 && g.kw == 3 && g.stride == (1, 1)
}

/// The tile the forward of `g` uses by default, if any ([`super::Algo::choose_forward`]):
/// F(2×2) for 3×3 stride-1 layers with at least [`MIN_CHANNELS`] input and output channels.
/// F(4×4) is not used for forwards: its error (module docs) takes the whole network's
/// forward outputs past the 1e-4 relative tolerance of `tests/parity.rs` (`full_forward_eval`:
/// `ref_disp` 1.4e-4, `temp_attn` 7.6e-3 against 5.7e-3).
pub fn forward_tile(g: &Geom) -> Option<Tile> {
    (supports(g) && g.c.min(g.o) >= MIN_CHANNELS).then_some(Tile::F2)
}

/// The tile the input and weight gradients of `g` use by default, if any
/// ([`super::Algo::choose_input_grad`], [`super::Algo::choose_weight_grad`]): as
/// [`forward_tile`], but F(4×4) where the batch has at least [`MIN_TILES_F4`] 4×4 tiles. The
/// gradients are held to about 1e-3 (`tests/parity.rs`), which F(4×4) meets at these widths.
/// Depends on the shape only, never on the instruction set or the thread count.
pub fn gradient_tile(g: &Geom) -> Option<Tile> {
    forward_tile(g)?;
    let m = Tile::F4.m();
    let tiles4 = origins(g.oh, g.dil.0, m).len() * origins(g.ow, g.dil.1, m).len();
    Some(if g.n.saturating_mul(tiles4) >= MIN_TILES_F4 {
        Tile::F4
    } else {
        Tile::F2
    })
}

/// Channel threshold of [`forward_tile`] and [`gradient_tile`]. Narrower layers have GEMMs with
/// a short reduction and relatively more transform traffic (`V` and `M` are `A²` × tiles ×
/// channels each). With AVX-512, against the direct kernels, one thread, 128→128 at 48×160 b3
/// F(2×2) 73 vs 46 ms and 256→128 123 vs 90 ms (though 128→128 at 24×80 b3 10.7 vs 11.9), while
/// 256→256 d2 at 48×160 b1 is level (58–62 vs 62–63) and every 512-channel case gains (48×160
/// b1 178 vs 250 ms, 12×40 b1 12–14 vs 18).
///
/// On the AVX2 EPYC Winograd wins far below 256 channels (one thread, on-CPU time,
/// forward + backward, BENCHMARKS.md "Convolution"; F(2×2) / F(4×4) / direct): 64→64 at 96×320
/// b3 252 / 250 / 494 ms, 128→128 at 48×160 b3 194 / 158 / 531, 256→128 at 48×160 b3
/// 458 / 276 / 1051. The threshold stays: F(2×2) is known to lose there with AVX-512 (above),
/// and F(4×4) on the 64- and 128-channel layers takes the ResNet encoders' training gradients
/// past their parity floors (`teacher_encoder_train`, `pose_encoder_train`: up to 1.45× the
/// tolerance).
const MIN_CHANNELS: usize = 256;

/// Fewest 4×4 tiles (over the batch) for which [`gradient_tile`] picks F(4×4). Each of its 36
/// GEMMs streams a `c × o` transformed weight plane (2.25× F(2×2)'s weight traffic) for only
/// `tiles` rows. On the AVX2 EPYC (one thread, on-CPU time, forward + backward), 512→512 at
/// 6×20 b1 (10 tiles) takes 56 ms against F(2×2)'s 34, at 12×40 b1 (30 tiles) 90 against 74,
/// while 256→256 d2 at 24×80 b1 (120 tiles) gains, 40 against 55.
const MIN_TILES_F4: usize = 64;

/// The output tile of the minimal filtering.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tile {
    /// F(2×2, 3×3): 4×4 transformed values per 2×2 outputs.
    F2,
    /// F(4×4, 3×3): 6×6 transformed values per 4×4 outputs.
    F4,
}

impl Tile {
    /// Outputs per tile along one axis.
    fn m(self) -> usize {
        match self {
            Tile::F2 => 2,
            Tile::F4 => 4,
        }
    }

    /// Transformed values per tile along one axis (`m + 2`).
    fn alpha(self) -> usize {
        self.m() + 2
    }

    /// Transformed values per tile: the number of GEMMs.
    fn planes(self) -> usize {
        self.alpha() * self.alpha()
    }

    /// [`weight_transform_body`] at `isa`.
    ///
    /// # Safety
    /// As [`weight_transform_body`].
    unsafe fn weight_transform(self, isa: Isa, w: &[f32], nc: usize, u: SyncPtr, ld: usize) {
        // SAFETY: the contract.
        unsafe {
            match self {
                Tile::F2 => weight_transform2(isa, w, nc, u, ld),
                Tile::F4 => weight_transform4(isa, w, nc, u, ld),
            }
        }
    }

    /// [`input_body`] at `isa`.
    ///
    /// # Safety
    /// As [`input_body`].
    #[allow(clippy::too_many_arguments)] // input_body's arguments, the tile and the level
    unsafe fn input(
        self,
        isa: Isa,
        xb: &[f32],
        wb: usize,
        dil: (usize, usize),
        tiles: &[(usize, usize)],
        v: SyncPtr,
        vs: TileStrides,
    ) {
        // SAFETY: the contract.
        unsafe {
            match self {
                Tile::F2 => input2(isa, xb, wb, dil, tiles, v, vs),
                Tile::F4 => input4(isa, xb, wb, dil, tiles, v, vs),
            }
        }
    }

    /// [`output_body`] at `isa`.
    #[allow(clippy::too_many_arguments)] // output_body's arguments, the tile and the level
    fn output(
        self,
        isa: Isa,
        m: &[f32],
        ms: TileStrides,
        tiles: &[(usize, usize)],
        dil: (usize, usize),
        oh_ow: (usize, usize),
        y: &mut [f32],
    ) {
        match self {
            Tile::F2 => output2(isa, m, ms, tiles, dil, oh_ow, y),
            Tile::F4 => output4(isa, m, ms, tiles, dil, oh_ow, y),
        }
    }

    /// [`grad_body`] at `isa`.
    ///
    /// # Safety
    /// As [`grad_body`].
    #[allow(clippy::too_many_arguments)] // grad_body's arguments, the tile and the level
    unsafe fn grad(
        self,
        isa: Isa,
        yb: &[f32],
        oh_ow: (usize, usize),
        dil: (usize, usize),
        tiles: &[(usize, usize)],
        v: SyncPtr,
        vs: TileStrides,
    ) {
        // SAFETY: the contract.
        unsafe {
            match self {
                Tile::F2 => grad2(isa, yb, oh_ow, dil, tiles, v, vs),
                Tile::F4 => grad4(isa, yb, oh_ow, dil, tiles, v, vs),
            }
        }
    }

    /// [`weight_grad_body`].
    fn weight_grad<'a>(self, du: impl Fn(usize) -> &'a [f32], k: &mut [f32]) {
        match self {
            Tile::F2 => weight_grad_body::<4>(du, k),
            Tile::F4 => weight_grad_body::<6>(du, k),
        }
    }
}

/// `k[l·9 + ky·3 + kx] += (Gᵀ·dU_l·G)[ky][kx]` for the kernels `l < k.len() / 9` (at most 16, one
/// per lane) of the `A × A` transformed gradients `dU_l[ξ] = du(ξ)[l]`.
#[inline(always)]
fn weight_grad_body<'a, const A: usize>(du: impl Fn(usize) -> &'a [f32], k: &mut [f32]) {
    let nl = k.len() / 9;
    let mut m = [[[0.0f32; 16]; A]; A];
    for (xi, v) in m.as_flattened_mut().iter_mut().enumerate() {
        v[..nl].copy_from_slice(&du(xi)[..nl]);
    }
    let mut out = [[0.0f32; 16]; 9];
    for l in 0..16 {
        let cols: [[f32; 3]; A] =
            std::array::from_fn(|i| gt_col::<A>(std::array::from_fn(|j| m[i][j][l])));
        for kx in 0..3 {
            let r = gt_col::<A>(std::array::from_fn(|i| cols[i][kx]));
            for (ky, &e) in r.iter().enumerate() {
                out[ky * 3 + kx][l] = e;
            }
        }
    }
    for (l, kl) in k.chunks_exact_mut(9).enumerate() {
        for (t, e) in kl.iter_mut().enumerate() {
            *e += out[t][l];
        }
    }
}

/// Tile origins along one axis of `n` outputs with dilation `d` and `m` outputs per tile:
/// positions `a + m·d·k` for every phase `a < d` (each tile covers the origin and the next
/// `m − 1` positions `d` apart).
fn origins(n: usize, d: usize, m: usize) -> Vec<usize> {
    (0..n).filter(|&p| p % (m * d) < d).collect()
}

/// Sizes shared by the passes.
struct Dims {
    /// Tile origins of one image ([`tiles_of`]), `tpi` of them; `tall` for the batch.
    tiles: Vec<(usize, usize)>,
    tpi: usize,
    tall: usize,
    /// 16-channel output blocks.
    nob: usize,
    /// Lane-padded channel counts: the GEMM operands' row lengths.
    ncp: usize,
    nop: usize,
}

impl Dims {
    fn of(g: &Geom, t: Tile) -> Dims {
        let tiles = tiles_of(g, t);
        let tpi = tiles.len();
        let nob = g.o.div_ceil(16);
        Dims {
            tall: g.n * tpi,
            tpi,
            tiles,
            nob,
            ncp: 16 * g.c.div_ceil(16),
            nop: 16 * nob,
        }
    }
}

/// The tile origins `(row, column)` of one image's output, row-major.
fn tiles_of(g: &Geom, t: Tile) -> Vec<(usize, usize)> {
    let m = t.m();
    let (rs, cs) = (origins(g.oh, g.dil.0, m), origins(g.ow, g.dil.1, m));
    rs.iter()
        .flat_map(|&r| cs.iter().map(move |&c| (r, c)))
        .collect()
}

/// `u[ξ·ld + r·nc + c]` (the transformed 3×3 kernels `G·g·Gᵀ`, `A × A` values, of output rows
/// `r < w.len() / (9·nc)`) from `w[r][c][3][3]`.
///
/// # Safety
/// Those elements of `u` must be valid for writes and written by no one else meanwhile.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // cols[·][i] picks row i of every column
unsafe fn weight_transform_body<const A: usize>(w: &[f32], nc: usize, u: SyncPtr, ld: usize) {
    // 16 channels at a time, one per lane, so that the products vectorise and each plane
    // receives whole runs of 16 values instead of one value per kernel.
    for (r, wr) in w.chunks_exact(9 * nc).enumerate() {
        for c0 in (0..nc).step_by(16) {
            let nl = 16.min(nc - c0);
            let mut taps = [[0.0f32; 16]; 9];
            for (l, k) in wr[c0 * 9..][..nl * 9].chunks_exact(9).enumerate() {
                for t in 0..9 {
                    taps[t][l] = k[t];
                }
            }
            let mut out = [[[0.0f32; 16]; A]; A];
            for l in 0..16 {
                // G·g (A × 3), then (G·g)·Gᵀ (A × A).
                let cols: [[f32; A]; 3] =
                    std::array::from_fn(|j| g_col(taps[j][l], taps[3 + j][l], taps[6 + j][l]));
                for i in 0..A {
                    let row: [f32; A] = g_col(cols[0][i], cols[1][i], cols[2][i]);
                    for j in 0..A {
                        out[i][j][l] = row[j];
                    }
                }
            }
            for i in 0..A {
                for j in 0..A {
                    // SAFETY: the contract.
                    unsafe {
                        let at = u.get().add((i * A + j) * ld + r * nc + c0);
                        std::ptr::copy_nonoverlapping(out[i][j].as_ptr(), at, nl)
                    };
                }
            }
        }
    }
}
multiversion!(unsafe fn weight_transform2(w: &[f32], nc: usize, u: SyncPtr, ld: usize) => weight_transform_body::<4>);
multiversion!(unsafe fn weight_transform4(w: &[f32], nc: usize, u: SyncPtr, ld: usize) => weight_transform_body::<6>);

type Lanes = [f32; 16];

/// Where the `A²` transformed values of each tile live: value `ξ` of tile `k` is the 16-lane
/// row at `ξ·plane + k·tile` (the GEMM operand planes `V[ξ]`, `Ĝ[ξ]`, `M[ξ]`, row-major).
#[derive(Clone, Copy)]
struct TileStrides {
    plane: usize,
    tile: usize,
}

impl TileStrides {
    #[inline(always)]
    fn at(self, xi: usize, k: usize) -> usize {
        xi * self.plane + k * self.tile
    }
}

/// `Bᵀ·d` along one axis, lane-wise: `A` inputs `d` apart to `A` transformed values. F(2, 3):
/// `(d0 − d2, d1 + d2, d2 − d1, d1 − d3)`; F(4, 3) (points 0, ±1, ±2, ∞):
/// `(4d0 − 5d2 + d4, −4d1 − 4d2 + d3 + d4, 4d1 − 4d2 − d3 + d4, −2d1 − d2 + 2d3 + d4,
/// 2d1 − d2 − 2d3 + d4, 4d1 − 5d3 + d5)`, grouped so that each product is by 2 or 4 (exact).
#[inline(always)]
fn bt<'a, const A: usize>(d: impl Fn(usize) -> &'a Lanes, r: &mut [Lanes; A]) {
    let d: [&Lanes; A] = std::array::from_fn(d);
    for l in 0..16 {
        if A == 4 {
            let (d0, d1, d2, d3) = (d[0][l], d[1][l], d[2][l], d[3][l]);
            r[0][l] = d0 - d2;
            r[1][l] = d1 + d2;
            r[2][l] = d2 - d1;
            r[3][l] = d1 - d3;
        } else {
            let (d0, d1, d2, d3, d4, d5) = (d[0][l], d[1][l], d[2][l], d[3][l], d[4][l], d[5][l]);
            let (e, f) = (d4 - d2, d3 - d1);
            r[0][l] = e + 4.0 * (d0 - d2);
            r[1][l] = (d3 + d4) - 4.0 * (d1 + d2);
            r[2][l] = (d4 - d3) + 4.0 * (d1 - d2);
            r[3][l] = e + 2.0 * f;
            r[4][l] = e - 2.0 * f;
            r[5][l] = (d5 - d3) + 4.0 * (d1 - d3);
        }
    }
}

/// `Aᵀ·m` along one axis, lane-wise: `A` products to `M` outputs. F(2, 3):
/// `(m0 + m1 + m2, m1 − m2 − m3)`; F(4, 3): with `p, q = m1 ± m2`, `r, s = m3 ± m4`,
/// `(m0 + p + r, q + 2s, p + 4r, q + 8s + m5)`.
#[inline(always)]
fn atr<'a, const M: usize, const A: usize>(m: impl Fn(usize) -> &'a Lanes, y: &mut [Lanes; M]) {
    let m: [&Lanes; A] = std::array::from_fn(m);
    for l in 0..16 {
        if A == 4 {
            let (m0, m1, m2, m3) = (m[0][l], m[1][l], m[2][l], m[3][l]);
            y[0][l] = (m0 + m1) + m2;
            y[1][l] = (m1 - m2) - m3;
        } else {
            let (p, q) = (m[1][l] + m[2][l], m[1][l] - m[2][l]);
            let (r, s) = (m[3][l] + m[4][l], m[3][l] - m[4][l]);
            y[0][l] = (m[0][l] + p) + r;
            y[1][l] = q + 2.0 * s;
            y[2][l] = p + 4.0 * r;
            y[3][l] = (q + 8.0 * s) + m[5][l];
        }
    }
}

/// `A·g` along one axis, lane-wise (the adjoint of [`atr`]): `M` cotangents to `A` values.
/// F(2, 3): `(g0, g0 + g1, g0 − g1, −g1)`; F(4, 3): with `p = g0 + g2`, `q = g1 + g3`,
/// `p′ = g0 + 4g2`, `q′ = 2g1 + 8g3`, `(g0, p + q, p − q, p′ + q′, p′ − q′, g3)`.
#[inline(always)]
fn a_col<'a, const M: usize, const A: usize>(g: impl Fn(usize) -> &'a Lanes, r: &mut [Lanes; A]) {
    let g: [&Lanes; M] = std::array::from_fn(g);
    for l in 0..16 {
        if A == 4 {
            let (g0, g1) = (g[0][l], g[1][l]);
            r[0][l] = g0;
            r[1][l] = g0 + g1;
            r[2][l] = g0 - g1;
            r[3][l] = -g1;
        } else {
            let (g0, g1, g2, g3) = (g[0][l], g[1][l], g[2][l], g[3][l]);
            let (p, q) = (g0 + g2, g1 + g3);
            let (p4, q4) = (g0 + 4.0 * g2, 2.0 * g1 + 8.0 * g3);
            r[0][l] = g0;
            r[1][l] = p + q;
            r[2][l] = p - q;
            r[3][l] = p4 + q4;
            r[4][l] = p4 - q4;
            r[5][l] = g3;
        }
    }
}

// F(4, 3)'s weight-transform factors, rounded once (a division per element would cost more than
// the rest of the weight transform).
const SIXTH: f32 = 1.0 / 6.0;
const TWELFTH: f32 = 1.0 / 12.0;
const TWENTY_FOURTH: f32 = 1.0 / 24.0;

/// `G·g` of one 3-tap filter: F(2, 3) `(g0, (g0 + g2 + g1)/2, (g0 + g2 − g1)/2, g2)` (exact
/// halving); F(4, 3) `(g0/4, −(g0 + g1 + g2)/6, −(g0 − g1 + g2)/6, (g0 + 2g1 + 4g2)/24,
/// (g0 − 2g1 + 4g2)/24, g2)`, the divisions as products with the rounded reciprocals.
#[inline(always)]
fn g_col<const A: usize>(g0: f32, g1: f32, g2: f32) -> [f32; A] {
    let mut r = [0.0f32; A];
    let s = g0 + g2;
    if A == 4 {
        r[0] = g0;
        r[1] = 0.5 * (s + g1);
        r[2] = 0.5 * (s - g1);
        r[3] = g2;
    } else {
        let t = g0 + 4.0 * g2;
        r[0] = 0.25 * g0;
        r[1] = -(s + g1) * SIXTH;
        r[2] = -(s - g1) * SIXTH;
        r[3] = (t + 2.0 * g1) * TWENTY_FOURTH;
        r[4] = (t - 2.0 * g1) * TWENTY_FOURTH;
        r[5] = g2;
    }
    r
}

/// `Gᵀ·m` of one axis of a transformed kernel gradient (the adjoint of [`g_col`]). F(2, 3):
/// `(m0 + (m1 + m2)/2, (m1 − m2)/2, (m1 + m2)/2 + m3)`; F(4, 3): with `p = m1 + m2`,
/// `r = m3 + m4`, `(m0/4 − p/6 + r/24, (m2 − m1)/6 + (m3 − m4)/12, (r − p)/6 + m5)`.
#[inline(always)]
fn gt_col<const A: usize>(m: [f32; A]) -> [f32; 3] {
    if A == 4 {
        let (p, q) = (0.5 * (m[1] + m[2]), 0.5 * (m[1] - m[2]));
        [m[0] + p, q, p + m[3]]
    } else {
        let (p, r) = (m[1] + m[2], m[3] + m[4]);
        [
            (0.25 * m[0] - p * SIXTH) + r * TWENTY_FOURTH,
            (m[2] - m[1]) * SIXTH + (m[3] - m[4]) * TWELFTH,
            (r - p) * SIXTH + m[5],
        ]
    }
}

/// The input transform `Bᵀ·d·B` of the tiles `tiles` (origins `(row, col)` in the padded,
/// channel-blocked image `xb`: position `(r, c)` holds 16 channel lanes at `xb[(r·wb + c)·16..]`),
/// tile `k`'s value `ξ` into `v[vs.at(ξ, k)..][..16]`.
///
/// # Safety
/// Those elements of `v` must be valid for writes and written by no one else meanwhile.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // rows[·][j] picks column j of every row
unsafe fn input_body<const A: usize>(
    xb: &[f32],
    wb: usize,
    dil: (usize, usize),
    tiles: &[(usize, usize)],
    v: SyncPtr,
    vs: TileStrides,
) {
    let (dh, dw) = dil;
    for (k, &(r0, c0)) in tiles.iter().enumerate() {
        let at = |i: usize, j: usize| -> &Lanes {
            let p = ((r0 + dh * i) * wb + c0 + dw * j) * 16;
            xb[p..p + 16].try_into().unwrap()
        };
        // Column transform of each of the rows, then the same combination of the rows.
        let mut rows = [[[0.0f32; 16]; A]; A];
        for (i, ri) in rows.iter_mut().enumerate() {
            bt(|j| at(i, j), ri);
        }
        let mut t = [[0.0f32; 16]; A];
        for j in 0..A {
            bt(|i| &rows[i][j], &mut t);
            for (i, ti) in t.iter().enumerate() {
                // SAFETY: the contract.
                unsafe {
                    std::ptr::copy_nonoverlapping(ti.as_ptr(), v.get().add(vs.at(i * A + j, k)), 16)
                };
            }
        }
    }
}
multiversion!(unsafe fn input2(xb: &[f32], wb: usize, dil: (usize, usize), tiles: &[(usize, usize)], v: SyncPtr, vs: TileStrides) => input_body::<4>);
multiversion!(unsafe fn input4(xb: &[f32], wb: usize, dil: (usize, usize), tiles: &[(usize, usize)], v: SyncPtr, vs: TileStrides) => input_body::<6>);

/// The output transform `Aᵀ·m·A` of the tiles `tiles` (origins in output coordinates): tile
/// `k`'s `A²` values are `m[ms.at(ξ, k)..][..16]` (16 output-channel lanes); its `M × M`
/// outputs go to `y[(oy·ow + ox)·16..]` when inside the `oh × ow` output.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // s[·][j] picks column j of every row
fn output_body<const M: usize, const A: usize>(
    m: &[f32],
    ms: TileStrides,
    tiles: &[(usize, usize)],
    dil: (usize, usize),
    (oh, ow): (usize, usize),
    y: &mut [f32],
) {
    let (dh, dw) = dil;
    for (k, &(r0, c0)) in tiles.iter().enumerate() {
        let at = |xi: usize| -> &Lanes { m[ms.at(xi, k)..][..16].try_into().unwrap() };
        // Along each row, then along the columns.
        let mut s = [[[0.0f32; 16]; M]; A];
        for (i, si) in s.iter_mut().enumerate() {
            atr::<M, A>(|j| at(A * i + j), si);
        }
        let mut col = [[0.0f32; 16]; M];
        for j in 0..M {
            let ox = c0 + dw * j;
            if ox >= ow {
                continue;
            }
            atr::<M, A>(|i| &s[i][j], &mut col);
            for (r, cr) in col.iter().enumerate() {
                let oy = r0 + dh * r;
                if oy < oh {
                    y[(oy * ow + ox) * 16..][..16].copy_from_slice(cr);
                }
            }
        }
    }
}
multiversion!(fn output2(m: &[f32], ms: TileStrides, tiles: &[(usize, usize)], dil: (usize, usize), oh_ow: (usize, usize), y: &mut [f32]) => output_body::<2, 4>);
multiversion!(fn output4(m: &[f32], ms: TileStrides, tiles: &[(usize, usize)], dil: (usize, usize), oh_ow: (usize, usize), y: &mut [f32]) => output_body::<4, 6>);

/// Runs `f(0..n)`, in parallel when there are several threads.
fn each(n: usize, f: &(dyn Fn(usize) + Sync)) {
    if rayon::current_num_threads() > 1 {
        (0..n).into_par_iter().for_each(f);
    } else {
        (0..n).for_each(f);
    }
}

/// The input transform of image batch `x` into `v`: `A²` planes of `n·tiles × 16⌈c/16⌉` (lanes
/// of channels past `c` zero), one task per (image, 16-channel block). The block is first
/// transposed into a zero-padded position-major image (16 lanes per position), extended by
/// `m − 1` dilations beyond the padding for the last tiles' reads.
fn input_transform(
    isa: Isa,
    t: Tile,
    g: &Geom,
    x: &[f32],
    tiles: &[(usize, usize)],
    v: &mut [f32],
) {
    let (dh, dw) = g.dil;
    let nc = g.c;
    let ip = g.h * g.w;
    let ncb = nc.div_ceil(16);
    let ncp = 16 * ncb;
    let tpi = tiles.len();
    let tall = g.n * tpi;
    assert_eq!(
        v.len(),
        t.planes() * tall * ncp,
        "conv::winograd: transform buffer"
    );
    let ext = t.m() - 1;
    let (hb, wb) = (g.h + 2 * g.pad.0 + ext * dh, g.w + 2 * g.pad.1 + ext * dw);
    let vptr = SyncPtr(v.as_mut_ptr());
    let vs = TileStrides {
        plane: tall * ncp,
        tile: ncp,
    };
    let f = |k: usize| {
        let (n, cb) = (k / ncb, k % ncb);
        let nl = 16.min(nc - 16 * cb);
        // Only the border is zeroed: retile writes every interior position.
        let mut xb = Scratch::stale(hb * wb * 16);
        let (top, bottom) = (g.pad.0 * wb * 16, (g.pad.0 + g.h) * wb * 16);
        xb[..top].fill(0.0);
        xb[bottom..].fill(0.0);
        for yy in 0..g.h {
            let row = &mut xb[(yy + g.pad.0) * wb * 16..][..wb * 16];
            row[..g.pad.1 * 16].fill(0.0);
            row[(g.pad.1 + g.w) * 16..].fill(0.0);
        }
        let planes = &x[(n * nc + 16 * cb) * ip..][..(nl - 1) * ip + ip];
        retile_planes(isa, planes, nl, (g.h, g.w), &mut xb, wb, g.pad);
        // SAFETY: the task writes rows n·tpi .. (n+1)·tpi, lanes 16cb.. of every plane (inside
        // v, as asserted above), which are its alone.
        unsafe {
            let at = vptr.add(n * tpi * ncp + 16 * cb);
            t.input(isa, &xb, wb, g.dil, tiles, at, vs)
        };
    };
    each(g.n * ncb, &f);
}

/// Transposes `nl ≤ 16` image planes (`h × w` each, consecutive in `planes`) into the
/// position-major 16-lane image `dst` of row length `ld`: pixel `(y, x)` goes to position
/// `(y + top, x + left)`, lanes `nl..16` zero. Other positions are left as they are.
///
/// # Panics
/// If `planes` or `dst` is too short.
fn retile_planes(
    isa: Isa,
    planes: &[f32],
    nl: usize,
    (h, w): (usize, usize),
    dst: &mut [f32],
    ld: usize,
    (top, left): (usize, usize),
) {
    assert!(
        (1..=16).contains(&nl)
            && planes.len() >= nl * h * w
            && left + w <= ld
            && dst.len() >= (top + h) * ld * 16,
        "conv::winograd::retile_planes: sizes"
    );
    for y in 0..h {
        // SAFETY: row y of the nl planes is inside `planes` (asserted); the destination row
        // holds w positions of 16 lanes inside `dst`.
        unsafe {
            retile(
                isa,
                planes[y * w..].as_ptr(),
                h * w,
                nl,
                w,
                dst.as_mut_ptr().add(((y + top) * ld + left) * 16),
            )
        };
    }
}

/// Plane `xi` of the row-major `rows × cols` planes in `s`.
fn plane(s: &[f32], xi: usize, rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(&s[xi * rows * cols..][..rows * cols], rows, cols)
}

/// `dst[ξ] = a(ξ) · b(ξ)` for the `planes` row-major `m × n` planes of `dst`, one faer GEMM per
/// task (each reduces in faer's fixed order, so the sums do not depend on the thread count).
fn plane_gemms<'a>(
    dst: &mut [f32],
    planes: usize,
    (m, n): (usize, usize),
    a: impl Fn(usize) -> MatRef<'a, f32> + Sync,
    b: impl Fn(usize) -> MatRef<'a, f32> + Sync,
) {
    assert_eq!(dst.len(), planes * m * n, "conv::winograd: GEMM planes");
    if m * n == 0 {
        return;
    }
    let f = |(xi, d): (usize, &mut [f32])| {
        let c = MatMut::from_row_major_slice_mut(d, m, n);
        faer::linalg::matmul::matmul(c, faer::Accum::Replace, a(xi), b(xi), 1.0, Par::Seq);
    };
    if rayon::current_num_threads() > 1 {
        dst.par_chunks_mut(m * n).enumerate().for_each(f);
    } else {
        dst.chunks_mut(m * n).enumerate().for_each(f);
    }
}

/// The first `n` elements of `buf` from a 64-byte boundary (`buf` holds `n + 16`): the
/// transforms store and load whole 16-lane rows, which then never straddle two cache lines.
fn aligned(buf: &mut [f32], n: usize) -> &mut [f32] {
    let off = buf.as_ptr().align_offset(64).min(16);
    &mut buf[off..][..n]
}

/// Forward convolution, `g` [`supports`]; see the module docs.
///
/// # Panics
/// If `g` is not a 3×3 stride-1 convolution or the slices do not match it.
pub fn forward(
    isa: Isa,
    t: Tile,
    g: &Geom,
    x: &[f32],
    wt: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    check(g, x.len(), wt.len(), bias.map(|b| b.len()));
    let len = g.n * g.o * g.oh * g.ow;
    let mut out: Vec<f32> = Vec::with_capacity(len);
    // SAFETY: `out` has capacity for all g.n·g.o·oh·ow outputs, which `run` writes (not reads,
    // with `Accum::Replace`) — every output position is covered by a tile.
    unsafe {
        run(
            isa,
            t,
            g,
            x,
            wt,
            bias,
            SyncPtr(out.as_mut_ptr()),
            Accum::Replace,
        );
        out.set_len(len);
    }
    out
}

/// True when [`backward_input`] can compute `g`'s input gradient: [`supports`], with padding
/// at most twice the dilation (the transposed convolution's padding `2·d − p` is then ≥ 0).
pub fn supports_input_grad(g: &Geom) -> bool {
    supports(g) && g.pad.0 <= 2 * g.dil.0 && g.pad.1 <= 2 * g.dil.1
}

/// Input gradient `dx += convᵀ(gy)` of a [`supports_input_grad`] convolution: the forward of
/// the transposed convolution (`o → c` channels, taps mirrored, padding `2·d − p`), accumulated
/// into `dx` by the output transform.
///
/// # Panics
/// If `g` is not supported or the slices do not match it.
pub fn backward_input(isa: Isa, t: Tile, g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    assert!(
        supports_input_grad(g),
        "conv::winograd::backward_input: needs 3×3, stride 1, pad ≤ 2·dil, got {g:?}"
    );
    let gt = Geom::new(
        [g.n, g.o, g.oh, g.ow],
        [g.c, g.o, 3, 3],
        (1, 1),
        (2 * g.dil.0 - g.pad.0, 2 * g.dil.1 - g.pad.1),
        g.dil,
    )
    .expect("transposed geometry");
    assert!(
        (gt.oh, gt.ow) == (g.h, g.w) && gy.len() == g.n * g.o * g.oh * g.ow,
        "conv::winograd::backward_input: shapes do not match {g:?}"
    );
    assert_eq!(dx.len(), g.n * g.c * g.h * g.w, "conv::winograd: dx length");
    // wᵀ[c][o][t] = w[o][c][8 − t].
    let mut wtt = Scratch::stale(wt.len());
    let (nc, no) = (g.c, g.o);
    let f = |(c, dst): (usize, &mut [f32])| {
        for o in 0..no {
            let k = &wt[(o * nc + c) * 9..][..9];
            for t in 0..9 {
                dst[o * 9 + t] = k[8 - t];
            }
        }
    };
    if rayon::current_num_threads() > 1 {
        wtt.par_chunks_mut(no * 9).enumerate().for_each(f);
    } else {
        wtt.chunks_mut(no * 9).enumerate().for_each(f);
    }
    check(&gt, gy.len(), wtt.len(), None);
    // SAFETY: dx holds the gt.n·gt.o·oh·ow = n·c·h·w initialised elements `run` adds to.
    unsafe {
        run(
            isa,
            t,
            &gt,
            gy,
            &wtt,
            None,
            SyncPtr(dx.as_mut_ptr()),
            Accum::Add,
        )
    };
}

fn check(g: &Geom, x: usize, wt: usize, bias: Option<usize>) {
    assert!(
        supports(g),
        "conv::winograd: 3×3 stride 1 only, got {}×{} stride {:?}",
        g.kh,
        g.kw,
        g.stride
    );
    assert!(
        x == g.n * g.c * g.h * g.w && wt == g.o * g.c * 9 && bias.is_none_or(|b| b == g.o),
        "conv::winograd: slice lengths do not match {g:?}"
    );
}

/// Writes ([`Accum::Replace`]) or adds ([`Accum::Add`]) the convolution of `x` into the NCHW
/// output at `optr`.
///
/// # Safety
/// `optr` must be valid for `g.n·g.o·oh·ow` writes (and reads for `Add`, initialised), accessed
/// by no one else during the call; the slices must match `g` ([`check`]).
#[allow(clippy::too_many_arguments)] // the convolution, its operands and where the output goes
unsafe fn run(
    isa: Isa,
    t: Tile,
    g: &Geom,
    x: &[f32],
    wt: &[f32],
    bias: Option<&[f32]>,
    optr: SyncPtr,
    accum: Accum,
) {
    let (nc, no) = (g.c, g.o);
    let op = g.oh * g.ow;
    let Dims {
        tiles,
        tpi,
        tall,
        nob,
        ncp,
        nop,
    } = Dims::of(g, t);
    let planes = t.planes();
    // Weight transform: A² planes of nop × ncp (padding rows and columns zero).
    // Zeroed only when there are padding rows or columns (every other element is written).
    let mut u = if (nop, ncp) == (no, nc) {
        Scratch::stale(planes * nop * ncp)
    } else {
        Scratch::zeroed(planes * nop * ncp)
    };
    {
        let uptr = SyncPtr(u.as_mut_ptr());
        let ld = nop * ncp;
        let f = |ob: usize| {
            let (o0, rows) = (16 * ob, 16.min(no - 16 * ob));
            if ncp == nc {
                // SAFETY: the task writes rows o0..o0+rows of every plane of u (A²·nop·ncp),
                // which are its alone.
                unsafe {
                    let at = uptr.add(o0 * ncp);
                    t.weight_transform(isa, &wt[o0 * nc * 9..][..rows * nc * 9], nc, at, ld)
                };
            } else {
                for r in 0..rows {
                    // SAFETY: as above, one row at a time (the padded row length differs).
                    unsafe {
                        let at = uptr.add((o0 + r) * ncp);
                        t.weight_transform(isa, &wt[(o0 + r) * nc * 9..][..nc * 9], nc, at, ld)
                    };
                }
            }
        };
        each(nob, &f);
    }

    let mut vbuf = Scratch::stale(planes * tall * ncp + 16);
    let v = aligned(&mut vbuf, planes * tall * ncp);
    input_transform(isa, t, g, x, &tiles, v);

    // The A² GEMMs M[ξ] (tall × nop) = V[ξ] (tall × ncp) · U[ξ]ᵀ.
    let mut mbuf = Scratch::stale(planes * tall * nop + 16);
    let m = aligned(&mut mbuf, planes * tall * nop);
    plane_gemms(
        m,
        planes,
        (tall, nop),
        |xi| plane(v, xi, tall, ncp),
        |xi| plane(&u, xi, nop, ncp).transpose(),
    );

    // Output transform, one task per (image, 16-channel output block): the block's outputs are
    // assembled position-major, then transposed into the NCHW planes with the bias.
    {
        let ms = TileStrides {
            plane: tall * nop,
            tile: nop,
        };
        let m: &[f32] = m;
        let f = |k: usize| {
            let (n, ob) = (k / nob, k % nob);
            let nl = 16.min(no - 16 * ob);
            let mut bv = [0.0f32; 16];
            if let Some(b) = bias {
                bv[..nl].copy_from_slice(&b[16 * ob..][..nl]);
            }
            let mut yb = Scratch::stale(op * 16);
            t.output(
                isa,
                &m[n * tpi * nop + 16 * ob..],
                ms,
                &tiles,
                g.dil,
                (g.oh, g.ow),
                &mut yb,
            );
            for oy in 0..g.oh {
                // SAFETY: planes 16ob .. 16ob + nl of image n, row oy, are inside out's
                // capacity and this task's alone; yb holds the row's ow positions.
                unsafe {
                    let rows = Rows {
                        ptr: optr.add((n * no + 16 * ob) * op + oy * g.ow),
                        ld: op,
                        n: nl,
                    };
                    untile(isa, yb[oy * g.ow * 16..].as_ptr(), g.ow, rows, &bv, accum)
                };
            }
        };
        each(g.n * nob, &f);
    }
}

/// The cotangent transform `A·gy·Aᵀ` of the tiles `tiles` (origins in output coordinates) of a
/// position-major 16-lane cotangent block `yb` (`oh × ow` positions; outside positions count as
/// zero): tile `k`'s value `ξ` into `v[vs.at(ξ, k)..][..16]`.
///
/// # Safety
/// Those elements of `v` must be valid for writes and written by no one else meanwhile.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // rows[·][j] picks column j of every row
unsafe fn grad_body<const M: usize, const A: usize>(
    yb: &[f32],
    (oh, ow): (usize, usize),
    dil: (usize, usize),
    tiles: &[(usize, usize)],
    v: SyncPtr,
    vs: TileStrides,
) {
    let (dh, dw) = dil;
    let zero = [0.0f32; 16];
    for (k, &(r0, c0)) in tiles.iter().enumerate() {
        let gy = |r: usize, s: usize| -> &Lanes {
            let (oy, ox) = (r0 + dh * r, c0 + dw * s);
            if oy < oh && ox < ow {
                yb[(oy * ow + ox) * 16..][..16].try_into().unwrap()
            } else {
                &zero
            }
        };
        let mut rows = [[[0.0f32; 16]; A]; M];
        for (r, rr) in rows.iter_mut().enumerate() {
            a_col::<M, A>(|s| gy(r, s), rr);
        }
        let mut t = [[0.0f32; 16]; A];
        for j in 0..A {
            a_col::<M, A>(|r| &rows[r][j], &mut t);
            for (i, ti) in t.iter().enumerate() {
                // SAFETY: the contract.
                unsafe {
                    std::ptr::copy_nonoverlapping(ti.as_ptr(), v.get().add(vs.at(i * A + j, k)), 16)
                };
            }
        }
    }
}
multiversion!(unsafe fn grad2(yb: &[f32], oh_ow: (usize, usize), dil: (usize, usize), tiles: &[(usize, usize)], v: SyncPtr, vs: TileStrides) => grad_body::<2, 4>);
multiversion!(unsafe fn grad4(yb: &[f32], oh_ow: (usize, usize), dil: (usize, usize), tiles: &[(usize, usize)], v: SyncPtr, vs: TileStrides) => grad_body::<4, 6>);

/// Weight gradient `dw += Σ_n gy ⋆ x` of a [`supports`]ed convolution: with `Y = Aᵀ[(G·g·Gᵀ) ⊙
/// V]A` per tile, `∂⟨gy, Y⟩/∂g = Gᵀ[(A·gy·Aᵀ) ⊙ V]G`, so `dU[ξ] = Σ_tiles Ĝ[ξ]ᵀ·V[ξ]` (`A²` GEMMs
/// reducing over all tiles of all images, `o × tiles` by `tiles × c`) with the forward's input
/// transform `V` and the transformed cotangent `Ĝ`, then `dw += Gᵀ·dU·G` per kernel.
///
/// # Panics
/// If `g` is not supported or the slices do not match it.
pub fn backward_weight(isa: Isa, t: Tile, g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    check(g, x.len(), dw.len(), None);
    let (nc, no) = (g.c, g.o);
    let op = g.oh * g.ow;
    assert_eq!(
        gy.len(),
        g.n * no * op,
        "conv::winograd::backward_weight: gy length"
    );
    let Dims {
        tiles,
        tpi,
        tall,
        nob,
        ncp,
        nop,
    } = Dims::of(g, t);
    let planes = t.planes();
    let mut vbuf = Scratch::stale(planes * tall * ncp + 16);
    let v = aligned(&mut vbuf, planes * tall * ncp);
    input_transform(isa, t, g, x, &tiles, v);

    // Cotangent transform: A² planes of tall × nop, one task per (image, 16-channel block).
    let mut gbuf = Scratch::stale(planes * tall * nop + 16);
    let gt = aligned(&mut gbuf, planes * tall * nop);
    {
        let gptr = SyncPtr(gt.as_mut_ptr());
        let vs = TileStrides {
            plane: tall * nop,
            tile: nop,
        };
        let f = |k: usize| {
            let (n, ob) = (k / nob, k % nob);
            let nl = 16.min(no - 16 * ob);
            let mut yb = Scratch::stale(op * 16);
            let planes = &gy[(n * no + 16 * ob) * op..][..nl * op];
            retile_planes(isa, planes, nl, (g.oh, g.ow), &mut yb, g.ow, (0, 0));
            // SAFETY: the task writes rows n·tpi .. (n+1)·tpi, lanes 16ob.. of every plane (inside
            // gt), which are its alone.
            unsafe {
                let at = gptr.add(n * tpi * nop + 16 * ob);
                t.grad(isa, &yb, (g.oh, g.ow), g.dil, &tiles, at, vs)
            };
        };
        each(g.n * nob, &f);
    }

    // dU[ξ] (nop × ncp) = Ĝ[ξ]ᵀ · V[ξ].
    let mut du = Scratch::stale(planes * nop * ncp);
    plane_gemms(
        &mut du,
        planes,
        (nop, ncp),
        |xi| plane(gt, xi, tall, nop).transpose(),
        |xi| plane(v, xi, tall, ncp),
    );

    // dw[o][c] += Gᵀ·dU·G, one task per output channel.
    let ld = nop * ncp;
    let f = |(o, dwo): (usize, &mut [f32])| {
        for (cb, k) in dwo.chunks_mut(16 * 9).enumerate() {
            t.weight_grad(|xi| &du[xi * ld + o * ncp + 16 * cb..], k);
        }
    };
    if rayon::current_num_threads() > 1 {
        dw.par_chunks_mut(nc * 9).enumerate().for_each(f);
    } else {
        dw.chunks_mut(nc * 9).enumerate().for_each(f);
    }
}
