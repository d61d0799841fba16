//! Gradient-check cases for the vision and geometry ops: grid_sample, padding, 3×3 mean pool,
//! fused SSIM, back-projection, projection, axis-angle rotation.
//!
//! Sample coordinates are kept at least 0.02 px away from integers (where bilinear weights switch
//! cells and the border clamp sits), depths and projected z away from 0.

use tcdepth::Var;
use tcdepth::autograd::gradcheck::{Case, Gen, Input};
use tcdepth::autograd::ops::geometry as geo;
use tcdepth::autograd::ops::grid_sample::{self as gs, Padding};
use tcdepth::autograd::ops::{pad, ssim};
use tcdepth::geometry;
use tcdepth::tensor::numel;

use super::CaseGen;

pub fn cases() -> Vec<CaseGen> {
    vec![
        ("grid_sample", grid_sample),
        ("reflection_pad2d", |g| pad_case(g, true)),
        ("zero_pad2d", |g| pad_case(g, false)),
        ("avg_pool3x3", avg_pool),
        ("ssim", ssim_case),
        ("backproject", backproject),
        ("project", project),
        ("rot_from_axisangle", rot),
        ("rot_from_axisangle_smooth", rot_smooth),
    ]
}

/// A pixel coordinate in `[lo, hi)` at least `margin` from every integer.
fn off_integer(g: &mut Gen, lo: f64, hi: f64, margin: f64) -> f64 {
    loop {
        let v = g.rng().uniform(lo, hi);
        let f = v - v.floor();
        if f > margin && f < 1.0 - margin {
            return v;
        }
    }
}

fn grid_sample(g: &mut Gen) -> Case {
    let n = g.size(1, 2);
    let c = g.size(1, 3);
    let (hi, wi) = (g.size(1, 9), g.inner().clamp(1, 17));
    let (ho, wo) = (g.size(1, 5), g.inner().clamp(1, 9));
    let padding = if g.size(0, 1) == 0 {
        Padding::Zeros
    } else {
        Padding::Border
    };
    let ac = g.size(0, 1) == 1;
    // Normalised coordinate of pixel position p (inverse of the unnormalisation).
    let norm = |p: f64, size: usize| {
        let s = size as f64;
        if ac {
            if size == 1 {
                0.0
            } else {
                2.0 * p / (s - 1.0) - 1.0
            }
        } else {
            (2.0 * p + 1.0) / s - 1.0
        }
    };
    let mut grid = Vec::with_capacity(n * ho * wo * 2);
    for _ in 0..n * ho * wo {
        let x = off_integer(g, -1.6, wi as f64 + 0.6, 0.02);
        let y = off_integer(g, -1.6, hi as f64 + 0.6, 0.02);
        grid.push(norm(x, wi));
        grid.push(norm(y, hi));
    }
    let is = [n, c, hi, wi];
    let gsh = [n, ho, wo, 2];
    let img = g.uniform(numel(&is), -1.0, 1.0);
    let d = gs::dims(&is, &gsh);
    Case::new(
        "grid_sample",
        format!("{is:?} grid {gsh:?} {padding:?} align_corners={ac}"),
        vec![Input::var(&is, img), Input::var(&gsh, grid)],
        Box::new(move |v: &[Var]| v[0].grid_sample(v[1], padding, ac)),
        Box::new(move |x| gs::reference(&d, &x[0], &x[1], padding, ac)),
    )
}

fn pad_case(g: &mut Gen, reflect: bool) -> Case {
    let p = g.size(1, 3);
    let s = [
        g.size(1, 2),
        g.size(1, 3),
        g.size(p + 1, 7),
        g.inner().max(p + 1),
    ];
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let planes = s[0] * s[1];
    Case::new(
        if reflect {
            "reflection_pad2d"
        } else {
            "zero_pad2d"
        },
        format!("{s:?} pad {p}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| {
            if reflect {
                v[0].reflection_pad2d(p)
            } else {
                v[0].zero_pad2d(p)
            }
        }),
        Box::new(move |x| pad::pad_reference(&x[0], planes, s[2], s[3], p, reflect)),
    )
}

fn avg_pool(g: &mut Gen) -> Case {
    let s = [g.size(1, 2), g.size(1, 3), g.size(3, 7), g.inner().max(3)];
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let planes = s[0] * s[1];
    Case::new(
        "avg_pool3x3",
        format!("{s:?}"),
        vec![Input::var(&s, data)],
        Box::new(|v: &[Var]| v[0].avg_pool3x3()),
        Box::new(move |x| pad::avg_pool3x3_reference(&x[0], planes, s[2], s[3])),
    )
}

fn ssim_case(g: &mut Gen) -> Case {
    let s = [g.size(1, 2), g.size(1, 3), g.size(2, 9), g.inner().max(2)];
    let n = numel(&s);
    let (x, y) = (g.uniform(n, 0.0, 1.0), g.uniform(n, 0.0, 1.0));
    let planes = s[0] * s[1];
    Case::new(
        "ssim",
        format!("{s:?}"),
        vec![Input::var(&s, x), Input::var(&s, y)],
        Box::new(|v: &[Var]| v[0].ssim(v[1])),
        Box::new(move |x| ssim::reference(&x[0], &x[1], planes, s[2], s[3])),
    )
    .rtol(5e-3)
}

/// A plausible `K` (row-major 4×4) for an `h × w` image, perturbed.
fn camera(g: &mut Gen, h: usize, w: usize) -> Vec<f64> {
    let fx = w as f64 * g.rng().uniform(0.5, 0.7);
    let fy = h as f64 * g.rng().uniform(1.5, 2.0);
    let cx = w as f64 * g.rng().uniform(0.4, 0.6);
    let cy = h as f64 * g.rng().uniform(0.4, 0.6);
    vec![
        fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ]
}

fn inverse_camera(k: &[f64]) -> Vec<f64> {
    let (fx, fy, cx, cy) = (k[0], k[5], k[2], k[6]);
    vec![
        1.0 / fx,
        0.0,
        -cx / fx,
        0.0,
        0.0,
        1.0 / fy,
        -cy / fy,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
    ]
}

fn backproject(g: &mut Gen) -> Case {
    let b = g.size(1, 2);
    let (h, w) = (g.size(1, 5), g.inner().min(17));
    let ds = [b, 1, h, w];
    let depth = g.uniform(numel(&ds), 0.5, 5.0);
    let mut ik = Vec::new();
    for _ in 0..b {
        let mut m = inverse_camera(&camera(g, h.max(2), w.max(2)));
        // perturb the 3×3 block so every entry's gradient is exercised
        for i in 0..3 {
            for j in 0..3 {
                m[i * 4 + j] += g.rng().uniform(-0.05, 0.05);
            }
        }
        ik.extend(m);
    }
    Case::new(
        "backproject",
        format!("depth {ds:?}"),
        vec![Input::var(&ds, depth), Input::var(&[b, 4, 4], ik)],
        Box::new(|v: &[Var]| geometry::backproject(v[0], v[1])),
        Box::new(move |x| {
            (0..b)
                .flat_map(|i| {
                    geo::backproject_reference(
                        &x[0][i * h * w..(i + 1) * h * w],
                        &x[1][i * 16..(i + 1) * 16],
                        h,
                        w,
                    )
                })
                .collect()
        }),
    )
}

fn project(g: &mut Gen) -> Case {
    let b = g.size(1, 2);
    let (h, w) = (g.size(2, 5), g.inner().clamp(2, 17));
    let n = h * w;
    let mut pts = Vec::new();
    let mut ks = Vec::new();
    let mut ts = Vec::new();
    for _ in 0..b {
        let k = camera(g, h, w);
        let ik = inverse_camera(&k);
        let depth = g.uniform(n, 1.0, 5.0);
        let p = geo::backproject_reference(&depth, &ik, h, w);
        // wiggle the homogeneous row too (its gradient is checked)
        pts.extend(p.iter().enumerate().map(|(i, &v)| {
            if i >= 3 * n {
                v + 0.01 * ((i % 7) as f64 - 3.0)
            } else {
                v
            }
        }));
        ks.extend(k);
        let aa = [
            g.rng().uniform(-0.05, 0.05),
            g.rng().uniform(-0.05, 0.05),
            g.rng().uniform(-0.05, 0.05),
        ];
        let r = geo::rot_reference(aa);
        let t = [
            g.rng().uniform(-0.2, 0.2),
            g.rng().uniform(-0.1, 0.1),
            g.rng().uniform(-0.2, 0.2),
        ];
        for i in 0..3 {
            for j in 0..3 {
                ts.push(r[i * 3 + j]);
            }
            ts.push(t[i]);
        }
        ts.extend([0.0, 0.0, 0.0, 1.0]);
    }
    Case::new(
        "project",
        format!("points [{b}, 4, {n}] grid {h}×{w}"),
        vec![
            Input::var(&[b, 4, n], pts),
            Input::var(&[b, 4, 4], ks),
            Input::var(&[b, 4, 4], ts),
        ],
        Box::new(move |v: &[Var]| geometry::project(v[0], v[1], v[2], h, w)),
        Box::new(move |x| {
            (0..b)
                .flat_map(|i| {
                    geo::project_reference(
                        &x[0][i * 4 * n..(i + 1) * 4 * n],
                        &x[1][i * 16..(i + 1) * 16],
                        &x[2][i * 16..(i + 1) * 16],
                        h,
                        w,
                    )
                })
                .collect()
        }),
    )
    .vtol(1e-4)
}

fn rot(g: &mut Gen) -> Case {
    let b = g.size(1, 4);
    let scale = [0.02, 0.8, 2.0][g.size(0, 2)];
    let v = g.away_from(b * 3, -scale, scale, &[0.0], scale * 0.05);
    Case::new(
        "rot_from_axisangle",
        format!("[{b}, 1, 3] scale {scale}"),
        vec![Input::var(&[b, 1, 3], v)],
        Box::new(|v: &[Var]| geometry::rot_from_axisangle(v[0])),
        Box::new(move |x| {
            let mut out = Vec::new();
            for i in 0..b {
                let r = geo::rot_reference([x[0][3 * i], x[0][3 * i + 1], x[0][3 * i + 2]]);
                for row in 0..3 {
                    out.extend_from_slice(&r[row * 3..row * 3 + 3]);
                    out.push(0.0);
                }
                out.extend([0.0, 0.0, 0.0, 1.0]);
            }
            out
        }),
    )
}

/// Exactly zero rotation, θ ≈ 1e−4 (the series branch) and ordinary angles (the closed form),
/// against the textbook formula.
fn rot_smooth(g: &mut Gen) -> Case {
    let b = g.size(1, 4);
    let regime = g.size(0, 3);
    let v: Vec<f64> = match regime {
        0 => vec![0.0; b * 3],
        1 => (0..b * 3).map(|_| g.rng().uniform(-6e-5, 6e-5)).collect(),
        2 => (0..b * 3).map(|_| g.rng().uniform(-0.05, 0.05)).collect(),
        _ => (0..b * 3).map(|_| g.rng().uniform(-1.5, 1.5)).collect(),
    };
    Case::new(
        "rot_from_axisangle_smooth",
        format!("[{b}, 1, 3] regime {regime}"),
        vec![Input::var(&[b, 1, 3], v)],
        Box::new(|v: &[Var]| geometry::rot_from_axisangle_smooth(v[0])),
        Box::new(move |x| {
            let mut out = Vec::new();
            for i in 0..b {
                let r = geo::rot_smooth_reference([x[0][3 * i], x[0][3 * i + 1], x[0][3 * i + 2]]);
                for row in 0..3 {
                    out.extend_from_slice(&r[row * 3..row * 3 + 3]);
                    out.push(0.0);
                }
                out.extend([0.0, 0.0, 0.0, 1.0]);
            }
            out
        }),
    )
}
