//! Per-plane statistics and affine maps for batch normalisation (NCHW: channel `c` of image `b` is
//! one contiguous plane).
//!
//! Sums are accumulated in 16 f32 lanes per [`CHUNK`] block and the blocks combined in f64, in a
//! fixed order: results do not depend on the ISA or the thread count.

use super::CHUNK;
use super::simd::{isa, multiversion};

#[inline(always)]
fn sq_dev_body(x: &[f32], m: f32, out: &mut [f32]) {
    let mut acc = [0.0f32; 16];
    let mut ch = x.chunks_exact(16);
    for c in &mut ch {
        for l in 0..16 {
            let d = c[l] - m;
            acc[l] += d * d;
        }
    }
    for (l, &v) in ch.remainder().iter().enumerate() {
        let d = v - m;
        acc[l] += d * d;
    }
    out[0] = lanes(acc);
}
multiversion!(fn sq_dev_isa(x: &[f32], m: f32, out: &mut [f32]) => sq_dev_body);

#[inline(always)]
fn dot_dev_body(g: &[f32], x: &[f32], m: f32, out: &mut [f32]) {
    let mut acc = [0.0f32; 16];
    let mut sg = [0.0f32; 16];
    let n = g.len().min(x.len());
    let (g, x) = (&g[..n], &x[..n]);
    let full = n / 16 * 16;
    for i in (0..full).step_by(16) {
        for l in 0..16 {
            acc[l] += g[i + l] * (x[i + l] - m);
            sg[l] += g[i + l];
        }
    }
    for i in full..n {
        acc[i - full] += g[i] * (x[i] - m);
        sg[i - full] += g[i];
    }
    out[0] = lanes(acc);
    out[1] = lanes(sg);
}
multiversion!(fn dot_dev_isa(g: &[f32], x: &[f32], m: f32, out: &mut [f32]) => dot_dev_body);

#[inline(always)]
fn lanes(mut acc: [f32; 16]) -> f32 {
    let mut w = 8;
    while w > 0 {
        for l in 0..w {
            acc[l] += acc[l + w];
        }
        w /= 2;
    }
    acc[0]
}

#[inline(always)]
fn norm_body(x: &[f32], y: &mut [f32], m: f32, a: f32, b: f32) {
    let n = y.len().min(x.len());
    for i in 0..n {
        y[i] = (x[i] - m) * a + b;
    }
}
multiversion!(fn norm_isa(x: &[f32], y: &mut [f32], m: f32, a: f32, b: f32) => norm_body);

#[inline(always)]
fn norm_back_body(dst: &mut [f32], g: &[f32], x: &[f32], c: [f32; 4]) {
    let [m, a, s, k] = c;
    let n = dst.len().min(g.len()).min(x.len());
    for i in 0..n {
        dst[i] += a * ((g[i] - s) - (x[i] - m) * k);
    }
}
multiversion!(fn norm_back_isa(dst: &mut [f32], g: &[f32], x: &[f32], c: [f32; 4]) => norm_back_body);

/// `Σ (x − m)²` over a plane at the level in use ([`isa`]).
pub fn sq_dev(x: &[f32], m: f32) -> f64 {
    let isa = isa();
    x.chunks(CHUNK)
        .map(|c| {
            let mut o = [0.0f32];
            sq_dev_isa(isa, c, m, &mut o);
            o[0] as f64
        })
        .sum()
}

/// `(Σ g·(x − m), Σ g)` over a plane at the level in use ([`isa`]).
pub fn dot_dev(g: &[f32], x: &[f32], m: f32) -> (f64, f64) {
    let isa = isa();
    assert_eq!(g.len(), x.len(), "dot_dev: length mismatch");
    g.chunks(CHUNK)
        .zip(x.chunks(CHUNK))
        .fold((0.0, 0.0), |(s, t), (g, x)| {
            let mut o = [0.0f32; 2];
            dot_dev_isa(isa, g, x, m, &mut o);
            (s + o[0] as f64, t + o[1] as f64)
        })
}

/// `y = (x − m)·a + b` at the level in use ([`isa`]).
pub fn norm(x: &[f32], y: &mut [f32], m: f32, a: f32, b: f32) {
    assert_eq!(x.len(), y.len(), "norm: length mismatch");
    norm_isa(isa(), x, y, m, a, b);
}

/// `dst += a·((g − s) − (x − m)·k)` at the level in use ([`isa`]), with `c = [m, a, s, k]`.
pub fn norm_back(dst: &mut [f32], g: &[f32], x: &[f32], c: [f32; 4]) {
    assert!(
        g.len() == dst.len() && x.len() == dst.len(),
        "norm_back: length mismatch"
    );
    norm_back_isa(isa(), dst, g, x, c);
}
