//! Error of the f32 convolution algorithms against the f64 reference (`conv::reference`) at the
//! wide 3×3 layers' real shapes: forward, input gradient and weight gradient of the direct
//! kernels, Winograd F(2×2, 3×3) and F(4×4, 3×3).
//!
//! `cargo run --release --example wino_accuracy [filter]`
//!
//! Inputs, weights and output cotangents are uniform in [−1, 1]. To keep the f64 reference to
//! seconds, each pass is compared on 64 of the 512 (or 256) channels it produces — the forward's
//! and the weight gradient's first 64 output channels, the input gradient's first 64 input
//! channels — each still reducing over every channel and tap. Printed per pass: the max
//! |error| over the max |reference| ("max") and the mean |error| over the mean |reference|
//! ("mean").

use tcdepth::Tensor;
use tcdepth::tensor::kernels::conv::{self, Algo, Geom};

/// (name, input, weight, padding = dilation).
type Shape = (&'static str, [usize; 4], [usize; 4], usize);

/// Channels of each pass compared with the reference.
const SUB: usize = 64;

fn errors(a: &[f32], b: &[f64]) -> (f64, f64) {
    assert_eq!(a.len(), b.len());
    let (mut emax, mut rmax, mut esum, mut rsum) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (&x, &y) in a.iter().zip(b) {
        let e = (x as f64 - y).abs();
        emax = emax.max(e);
        rmax = rmax.max(y.abs());
        esum += e;
        rsum += y.abs();
    }
    (emax / rmax, esum / rsum)
}

fn to64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// The first `k` of `c` channel planes (`p` values each) of each of `n` images.
fn first_channels<T: Copy>(v: &[T], n: usize, c: usize, p: usize, k: usize) -> Vec<T> {
    (0..n)
        .flat_map(|b| v[b * c * p..][..k * p].iter().copied())
        .collect()
}

fn main() {
    let filter = std::env::args().nth(1).unwrap_or_default();
    #[rustfmt::skip]
    let shapes: &[Shape] = &[
        ("512-512_d1_24x80_b3", [3, 512, 24, 80], [512, 512, 3, 3], 1),
        ("512-512_d2_24x80_b3", [3, 512, 24, 80], [512, 512, 3, 3], 2),
        ("512-512_d4_24x80_b3", [3, 512, 24, 80], [512, 512, 3, 3], 4),
        ("256-256_d2_24x80_b1", [1, 256, 24, 80], [256, 256, 3, 3], 2),
    ];
    println!("| shape | algorithm | fwd max | fwd mean | dx max | dx mean | dw max | dw mean |");
    println!("|---|---|---|---|---|---|---|---|");
    for &(name, xs, ws, d) in shapes {
        if !name.contains(&filter) {
            continue;
        }
        let g = Geom::new(xs, ws, (1, 1), (d, d), (d, d)).unwrap();
        let (n, c, o) = (g.n, g.c, g.o);
        let (ip, op) = (g.h * g.w, g.oh * g.ow);
        let x = Tensor::rand_uniform(&xs, -1.0, 1.0, 1).into_vec();
        let w = Tensor::rand_uniform(&ws, -1.0, 1.0, 2).into_vec();
        let gy = Tensor::rand_uniform(&[n, o, g.oh, g.ow], -1.0, 1.0, 4).into_vec();
        let (x64, w64, gy64) = (to64(&x), to64(&w), to64(&gy));

        // Forward, output channels < SUB.
        let gf = Geom::new(xs, [SUB, c, 3, 3], (1, 1), (d, d), (d, d)).unwrap();
        let y_ref = conv::reference(&gf, &x64, &w64[..SUB * c * 9], None);
        // Input gradient, input channels < SUB: the transposed convolution of gy with
        // wᵀ[c][o][t] = w[o][c][8 − t] (padding 2d − p).
        let gx = Geom::new(
            [n, o, g.oh, g.ow],
            [SUB, o, 3, 3],
            (1, 1),
            (2 * d - d, 2 * d - d),
            (d, d),
        )
        .unwrap();
        let mut wt = vec![0.0f64; SUB * o * 9];
        for ci in 0..SUB {
            for oi in 0..o {
                for t in 0..9 {
                    wt[(ci * o + oi) * 9 + t] = w64[(oi * c + ci) * 9 + 8 - t];
                }
            }
        }
        let dx_ref = conv::reference(&gx, &gy64, &wt, None);
        // Weight gradient, output channels < SUB: dw[o][c][ky][kx] = Σ gy[·, o] x[·, c] shifted
        // is the stride-d convolution of x (images as channels) with gy (as a kernel).
        let gw = Geom::new(
            [c, n, g.h, g.w],
            [SUB, n, g.oh, g.ow],
            (d, d),
            (d, d),
            (1, 1),
        )
        .unwrap();
        assert_eq!((gw.oh, gw.ow), (3, 3));
        let mut xt = vec![0.0f64; x64.len()];
        for b in 0..n {
            for ci in 0..c {
                xt[(ci * n + b) * ip..][..ip].copy_from_slice(&x64[(b * c + ci) * ip..][..ip]);
            }
        }
        let mut gyt = vec![0.0f64; SUB * n * op];
        for oi in 0..SUB {
            for b in 0..n {
                gyt[(oi * n + b) * op..][..op].copy_from_slice(&gy64[(b * o + oi) * op..][..op]);
            }
        }
        let dwt = conv::reference(&gw, &xt, &gyt, None); // [c][SUB][3][3]
        let mut dw_ref = vec![0.0f64; SUB * c * 9];
        for ci in 0..c {
            for oi in 0..SUB {
                dw_ref[(oi * c + ci) * 9..][..9].copy_from_slice(&dwt[(ci * SUB + oi) * 9..][..9]);
            }
        }

        for (label, algo) in [
            ("direct", Algo::Direct),
            ("F(2×2, 3×3)", Algo::Winograd),
            ("F(4×4, 3×3)", Algo::Winograd4),
        ] {
            let y = conv::forward_with(algo, &g, &x, &w, None);
            let mut dx = vec![0.0f32; x.len()];
            conv::backward_input_with(algo, &g, &gy, &w, &mut dx);
            let mut dw = vec![0.0f32; w.len()];
            conv::backward_weight_with(algo, &g, &gy, &x, &mut dw);
            let ef = errors(&first_channels(&y, n, o, op, SUB), &y_ref);
            let ex = errors(&first_channels(&dx, n, c, ip, SUB), &dx_ref);
            let ew = errors(&dw[..SUB * c * 9], &dw_ref);
            println!(
                "| {name} | {label} | {:.2e} | {:.2e} | {:.2e} | {:.2e} | {:.2e} | {:.2e} |",
                ef.0, ef.1, ex.0, ex.1, ew.0, ew.1
            );
        }
    }
}
