//! Gradient checks of the losses at tiny sizes (`tcdepth::autograd::gradcheck`): each loss built
//! on the tape in f32 against a plain-loop f64 reference of the same formula. Masks are computed
//! once from the inputs and enter as constants (as in the trainer, where they are detached), so
//! the finite differences never cross a mask decision.

// The f64 references index several parallel input buffers by pixel; index loops read clearest.
#![allow(clippy::needless_range_loop)]

use tcdepth::Tensor;
use tcdepth::autograd::gradcheck::{Case, Gen, Input, check};
use tcdepth::autograd::ops::resize::resize_bilinear_reference;
use tcdepth::autograd::ops::ssim::reference as ssim_reference;
use tcdepth::loss;

const SEEDS: [u64; 4] = [1, 2, 3, 4];

fn run(make: fn(&mut Gen) -> Case) {
    for s in SEEDS {
        let case = make(&mut Gen::new(s * 7919));
        if let Err(e) = check(&case, s) {
            panic!("{e}");
        }
    }
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

// ------------------------------------------------------------------ f64 references

/// The two sums of get_smooth_loss on one (1,H,W) disparity and (C,H,W) image: Σ|∂x d|·exp(−mean_c|∂x I|)
/// over h·(w−1) terms and the same along y over (h−1)·w terms.
fn smooth_sums(d: &[f64], img: &[f64], c: usize, h: usize, w: usize) -> (f64, f64) {
    let gi = |a: usize, b: usize| -> f64 {
        (0..c)
            .map(|k| (img[k * h * w + a] - img[k * h * w + b]).abs())
            .sum::<f64>()
            / c as f64
    };
    let (mut sx, mut sy) = (0.0, 0.0);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                sx += (d[i] - d[i + 1]).abs() * (-gi(i, i + 1)).exp();
            }
            if y + 1 < h {
                sy += (d[i] - d[i + w]).abs() * (-gi(i, i + w)).exp();
            }
        }
    }
    (sx, sy)
}

/// get_smooth_loss on (B,1,H,W) disp and (B,C,H,W) img (means over the whole batch).
fn smooth_ref(d: &[f64], img: &[f64], b: usize, c: usize, h: usize, w: usize) -> f64 {
    let n = h * w;
    let (mut sx, mut sy) = (0.0, 0.0);
    for bi in 0..b {
        let (x, y) = smooth_sums(
            &d[bi * n..(bi + 1) * n],
            &img[bi * c * n..(bi + 1) * c * n],
            c,
            h,
            w,
        );
        sx += x;
        sy += y;
    }
    sx / (b * h * (w - 1)) as f64 + sy / (b * (h - 1) * w) as f64
}

fn geo_ref(a: f64, b: f64) -> f64 {
    1.0 - a.min(b) / a.max(b)
}

// ------------------------------------------------------------------ cases

fn smoothness_case(g: &mut Gen) -> Case {
    let (b, c, h, w) = (2, 3, g.size(2, 6), g.size(2, 9));
    let n = h * w;
    let disp = g.distinct(b * n, 0.02, 0.3, 1e-4);
    let img = g.distinct(b * c * n, 0.0, 1.0, 1e-5);
    Case::new(
        "abs",
        format!("edge_aware_smoothness disp [{b},1,{h},{w}] img [{b},{c},{h},{w}]"),
        vec![
            Input::var(&[b, 1, h, w], disp),
            Input::var(&[b, c, h, w], img),
        ],
        Box::new(|v| loss::edge_aware_smoothness(v[0], v[1])),
        Box::new(move |x| {
            let mut d = Vec::with_capacity(b * n);
            for img_d in x[0].chunks(n) {
                let mean = img_d.iter().sum::<f64>() / n as f64;
                d.extend(img_d.iter().map(|v| v / (mean + 1e-7)));
            }
            vec![smooth_ref(&d, &x[1], b, c, h, w)]
        }),
    )
}

fn raw_smoothness_case(g: &mut Gen) -> Case {
    let (b, c, h, w) = (2, 2, g.size(2, 5), g.size(2, 8));
    let n = h * w;
    let disp = g.distinct(b * n, 0.02, 0.3, 1e-4);
    let img = g.distinct(b * c * n, 0.0, 1.0, 1e-5);
    Case::new(
        "abs",
        format!("smooth_loss disp [{b},1,{h},{w}] img [{b},{c},{h},{w}]"),
        vec![
            Input::var(&[b, 1, h, w], disp),
            Input::var(&[b, c, h, w], img),
        ],
        Box::new(|v| loss::smooth_loss(v[0], v[1])),
        Box::new(move |x| vec![smooth_ref(&x[0], &x[1], b, c, h, w)]),
    )
}

fn geometric_error_case(g: &mut Gen) -> Case {
    let (b, h, w) = (g.size(1, 2), g.size(1, 4), g.inner());
    let n = b * h * w;
    let dw = g.uniform(n, 0.5, 5.0);
    // Ratios away from 1 (no ties between the two depths).
    let di: Vec<f64> = dw
        .iter()
        .zip(g.away_from(n, -0.5, 0.5, &[0.0], 0.02))
        .map(|(d, r)| d * r.exp())
        .collect();
    let s = [b, 1, h, w];
    Case::new(
        "min_axis",
        format!("geometric_error {s:?}"),
        vec![Input::var(&s, dw), Input::var(&s, di)],
        Box::new(|v| loss::geometric_error(v[0], v[1])),
        Box::new(|x| {
            x[0].iter()
                .zip(&x[1])
                .map(|(&a, &b)| geo_ref(a, b))
                .collect()
        }),
    )
}

fn geometric_loss_case(g: &mut Gen) -> Case {
    let (b, h, w) = (2, g.size(1, 4), g.size(2, 9));
    let n = b * h * w;
    let s = [b, 1, h, w];
    let mut inputs = Vec::new();
    for _ in 0..2 {
        let dw = g.uniform(n, 0.5, 5.0);
        let di: Vec<f64> = dw
            .iter()
            .zip(g.away_from(n, -0.5, 0.5, &[0.0], 0.02))
            .map(|(d, r)| d * r.exp())
            .collect();
        inputs.push(Input::var(&s, dw));
        inputs.push(Input::var(&s, di));
    }
    // Cycle masks with some soft values, an auto mask of 0/1.
    for _ in 0..2 {
        let m: Vec<f64> = (0..n)
            .map(|_| match g.rng().below(3) {
                0 => 0.0,
                1 => 1.0,
                _ => 0.8125,
            })
            .collect();
        inputs.push(Input::constant(&s, m));
    }
    let am: Vec<f64> = (0..n).map(|_| g.rng().below(2) as f64).collect();
    inputs.push(Input::constant(&s, am));
    Case::new(
        "mask_mul",
        format!("geometric_loss 2 sources {s:?}"),
        inputs,
        Box::new(move |v| {
            let e = [
                loss::geometric_error(v[0], v[1]),
                loss::geometric_error(v[2], v[3]),
            ];
            let (c0, c1, am) = (v[4].to_tensor(), v[5].to_tensor(), v[6].to_tensor());
            loss::geometric_loss(&e, &[&c0, &c1], &am, 0.1)
        }),
        Box::new(move |x| {
            let mut s = 0.0;
            for i in 0..n {
                let g0 = geo_ref(x[0][i], x[1][i]) * x[4][i];
                let g1 = geo_ref(x[2][i], x[3][i]) * x[5][i];
                s += (g0 + g1) / 2.0 * x[6][i];
            }
            vec![0.1 * s / n as f64]
        }),
    )
}

/// The paper text's M_min variant: per-pixel minimum of the two sources' errors (kept apart by
/// drawing the second source's depth ratio from a range that never meets the first's).
fn geometric_min_case(g: &mut Gen) -> Case {
    let (b, h, w) = (2, g.size(1, 4), g.size(2, 9));
    let n = b * h * w;
    let s = [b, 1, h, w];
    let mut inputs = Vec::new();
    let flip: Vec<bool> = (0..n).map(|_| g.rng().below(2) == 1).collect();
    for src in 0..2 {
        let dw = g.uniform(n, 0.5, 5.0);
        let di: Vec<f64> = dw
            .iter()
            .zip(&flip)
            .map(|(d, &f)| {
                let small = (src == 0) != f;
                let r = if small {
                    0.05 + 0.1 * g.rng().uniform(0.0, 1.0)
                } else {
                    0.3 + 0.2 * g.rng().uniform(0.0, 1.0)
                };
                d * r.exp()
            })
            .collect();
        inputs.push(Input::var(&s, dw));
        inputs.push(Input::var(&s, di));
    }
    let am: Vec<f64> = (0..n).map(|_| g.rng().below(2) as f64).collect();
    inputs.push(Input::constant(&s, am));
    Case::new(
        "min_axis",
        format!("geometric_loss_min 2 sources {s:?}"),
        inputs,
        Box::new(move |v| {
            let e = [
                loss::geometric_error(v[0], v[1]),
                loss::geometric_error(v[2], v[3]),
            ];
            loss::geometric_loss_min(&e, &v[4].to_tensor(), 0.1)
        }),
        Box::new(move |x| {
            let mut s = 0.0;
            for i in 0..n {
                let g0 = geo_ref(x[0][i], x[1][i]);
                let g1 = geo_ref(x[2][i], x[3][i]);
                s += g0.min(g1) * x[4][i];
            }
            vec![0.1 * s / n as f64]
        }),
    )
}

fn motion_case(g: &mut Gen) -> Case {
    let (b, h, w) = (g.size(1, 2), g.size(1, 5), g.inner());
    let n = b * h * w;
    let s = [b, 1, h, w];
    let student = g.uniform(n, 0.5, 5.0);
    // Teacher ratios spread around the 0.6 threshold, never within 1e-3 of it or of equality.
    let teacher: Vec<f64> = student
        .iter()
        .zip(g.away_from(
            n,
            -1.2,
            1.2,
            &[0.0, 0.6f64.ln_1p(), -(0.6f64.ln_1p())],
            0.01,
        ))
        .map(|(s, r)| s * r.exp())
        .collect();
    let mask = loss::motion_mask(
        &Tensor::from_vec(&s, f32s(&student)),
        &Tensor::from_vec(&s, f32s(&teacher)),
    );
    let mask64: Vec<f64> = mask.data().iter().map(|&m| m as f64).collect();
    Case::new(
        "div",
        format!("motion_consistency_loss {s:?}"),
        vec![
            Input::var(&s, student),
            Input::constant(&s, teacher),
            Input::constant(&s, mask64),
        ],
        Box::new(|v| {
            let (t, m) = (v[1].to_tensor(), v[2].to_tensor());
            loss::motion_consistency_loss(v[0], &t, &m)
        }),
        Box::new(move |x| {
            let s: f64 = (0..n)
                .map(|i| (1.0 / x[0][i] - 1.0 / x[1][i]).abs() * (1.0 - x[2][i]))
                .sum();
            vec![s / n as f64]
        }),
    )
}

fn photometric_case(g: &mut Gen) -> Case {
    let (b, h, w) = (g.size(1, 2), g.size(1, 4), g.inner());
    let n = b * h * w;
    let s = [b, 1, h, w];
    // Two sources' error maps with distinct values per pixel (no min ties), and a 0/1 auto mask.
    let e0 = g.uniform(n, 0.05, 0.5);
    let e1: Vec<f64> = e0
        .iter()
        .zip(g.away_from(n, -0.2, 0.2, &[0.0], 0.005))
        .map(|(a, d)| a + d)
        .collect();
    let am: Vec<f64> = (0..n).map(|_| g.rng().below(2) as f64).collect();
    Case::new(
        "min_axis",
        format!("masked_mean(min_over_sources) {s:?}"),
        vec![
            Input::var(&s, e0),
            Input::var(&s, e1),
            Input::constant(&s, am),
        ],
        Box::new(|v| {
            let m = v[2].to_tensor();
            loss::masked_mean(loss::min_over_sources(&[v[0], v[1]]), &m)
        }),
        Box::new(move |x| {
            let (mut s, mut c) = (0.0, 0.0);
            for i in 0..n {
                s += x[0][i].min(x[1][i]) * x[2][i];
                c += x[2][i];
            }
            vec![s / (c + 1e-7)]
        }),
    )
}

fn identity_masked_case(g: &mut Gen) -> Case {
    let (b, h, w) = (g.size(1, 2), g.size(1, 4), g.inner());
    let n = b * h * w;
    let s = [b, 1, h, w];
    let rep = g.uniform(n, 0.05, 0.5);
    let id = g.uniform(n, 0.05, 0.5);
    let am: Vec<f64> = (0..n).map(|_| g.rng().below(2) as f64).collect();
    Case::new(
        "where",
        format!("identity_masked_mean {s:?}"),
        vec![
            Input::var(&s, rep),
            Input::constant(&s, id),
            Input::constant(&s, am),
        ],
        Box::new(|v| {
            let (id, m) = (v[1].to_tensor(), v[2].to_tensor());
            loss::identity_masked_mean(v[0], &id, &m)
        }),
        Box::new(move |x| {
            let s: f64 = (0..n)
                .map(|i| if x[2][i] != 0.0 { x[0][i] } else { x[1][i] })
                .sum();
            vec![s / n as f64]
        }),
    )
}

fn reference_case(g: &mut Gen) -> Case {
    let (b, h, w) = (g.size(1, 2), g.size(2, 3), g.size(2, 5));
    let (oh, ow) = (h * 2 + g.size(0, 2), w * 3);
    let r = g.uniform(b * h * w, 0.05, 0.5);
    // Disparities whose scaled value stays away from the upsampled reference (|·| kink).
    let m = g.uniform(b * oh * ow, 0.06, 0.09);
    Case::new(
        "resize_bilinear",
        format!("reference_loss ref [{b},1,{h},{w}] main [{b},1,{oh},{ow}]"),
        vec![Input::var(&[b, 1, h, w], r), Input::var(&[b, 1, oh, ow], m)],
        Box::new(|v| loss::reference_loss(v[0], v[1], 0.1, 100.0)),
        Box::new(move |x| {
            let up = resize_bilinear_reference(&x[0], b, (h, w), (oh, ow), false);
            let s: f64 = up
                .iter()
                .zip(&x[1])
                .map(|(u, d)| (0.01 + 9.99 * d - u).abs())
                .sum();
            vec![s / up.len() as f64]
        }),
    )
}

fn photometric_error_case(g: &mut Gen) -> Case {
    let (b, c, h, w) = (g.size(1, 2), 3, g.size(3, 6), g.size(3, 9));
    let n = b * c * h * w;
    let pred = g.uniform(n, 0.05, 0.95);
    // |target − pred| away from the abs kink.
    let target: Vec<f64> = pred
        .iter()
        .zip(g.away_from(n, -0.3, 0.3, &[0.0], 0.01))
        .map(|(p, d)| (p + d).clamp(0.0, 1.0))
        .collect();
    let s = [b, c, h, w];
    Case::new(
        "ssim",
        format!("photometric_error {s:?}"),
        vec![Input::var(&s, pred), Input::var(&s, target)],
        Box::new(|v| loss::photometric_error(v[0], v[1])),
        Box::new(move |x| {
            let ss = ssim_reference(&x[0], &x[1], b * c, h, w);
            let mut out = vec![0.0; b * h * w];
            for bi in 0..b {
                for ch in 0..c {
                    for p in 0..h * w {
                        let i = (bi * c + ch) * h * w + p;
                        out[bi * h * w + p] +=
                            (0.85 * ss[i] + 0.15 * (x[1][i] - x[0][i]).abs()) / c as f64;
                    }
                }
            }
            out
        }),
    )
}

#[test]
fn photometric_error() {
    run(photometric_error_case);
}

#[test]
fn reference() {
    run(reference_case);
}

#[test]
fn edge_aware_smoothness() {
    run(smoothness_case);
}

#[test]
fn smooth_loss_batch() {
    run(raw_smoothness_case);
}

#[test]
fn geometric_error() {
    run(geometric_error_case);
}

#[test]
fn geometric_loss_masked() {
    run(geometric_loss_case);
}

#[test]
fn geometric_loss_min_over_sources() {
    run(geometric_min_case);
}

#[test]
fn motion_consistency() {
    run(motion_case);
}

#[test]
fn photometric_masked_min() {
    run(photometric_case);
}

#[test]
fn photometric_identity_masked() {
    run(identity_masked_case);
}
