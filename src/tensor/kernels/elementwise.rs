//! Elementwise kernels: unary maps and their derivatives, binary ops, scalar ops, accumulation.
//!
//! Bodies are `#[inline(always)]` loops compiled per instruction set by
//! [`multiversion!`](super::simd); `exp` uses a branch-free Cody–Waite + degree-7 polynomial
//! (Cephes `expf` coefficients, ≤ 2 ulp on the normal range) written without FMA so every ISA copy
//! returns the same bits. Large slices are split over rayon in [`CHUNK`]-sized pieces.

use rayon::prelude::*;

use super::simd::{isa, multiversion};
use super::{CHUNK, PAR_MIN_ELEMS};

/// Unary elementwise functions with a vectorised kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unary {
    /// `-x`
    Neg,
    /// `|x|`
    Abs,
    /// `max(x, 0)`
    Relu,
    /// `x` if `x > 0` else `exp(x) - 1` (α = 1)
    Elu,
    /// `1 / (1 + exp(-x))`
    Sigmoid,
    /// `exp(x)`
    Exp,
    /// `sqrt(x)`
    Sqrt,
    /// `ln(x)` (scalar libm; not on a hot path)
    Log,
    /// `tanh(x)` (scalar libm; not on a hot path)
    Tanh,
}

/// `exp(x)` without libm, vectorisable: overflow gives `inf`, underflow `0`, NaN stays NaN.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const MAGIC: f32 = 12_582_912.0;
    let xc = x.clamp(-103.9, 88.722_84);
    // Round-to-nearest via the 1.5·2^23 trick (exact for |n| < 2^22); the integer n is read from
    // the bits of `t` (a float→int conversion would keep LLVM from vectorising the loop).
    let t = xc * LOG2E + MAGIC;
    let n = t - MAGIC;
    let r = xc - n * LN2_HI - n * LN2_LO;
    let r2 = r * r;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let e = p * r2 + r + 1.0;
    // 2^n split in two factors so that n = -150…-127 (and +128) stay representable. A NaN input
    // gives a garbage `ni`, but `e` is NaN already.
    let ni = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let h = ni >> 1;
    let s1 = f32::from_bits((h.wrapping_add(127) as u32) << 23);
    let s2 = f32::from_bits((ni.wrapping_sub(h).wrapping_add(127) as u32) << 23);
    let y = e * s1 * s2;
    if x > 88.722_84 {
        f32::INFINITY
    } else if x < -103.97 {
        0.0
    } else {
        y
    }
}

/// The kernel's definition of each function (shared by every ISA path).
#[inline(always)]
pub fn unary_scalar(op: Unary, x: f32) -> f32 {
    match op {
        Unary::Neg => -x,
        Unary::Abs => x.abs(),
        Unary::Relu => {
            if x > 0.0 {
                x
            } else {
                0.0
            }
        }
        Unary::Elu => {
            if x > 0.0 {
                x
            } else {
                exp_f32(x) - 1.0
            }
        }
        Unary::Sigmoid => 1.0 / (1.0 + exp_f32(-x)),
        Unary::Exp => exp_f32(x),
        Unary::Sqrt => x.sqrt(),
        Unary::Log => x.ln(),
        Unary::Tanh => x.tanh(),
    }
}

/// `dy/dx` of each function, given `x` and `y = f(x)`.
#[inline(always)]
pub fn unary_deriv(op: Unary, x: f32, y: f32) -> f32 {
    match op {
        Unary::Neg => -1.0,
        Unary::Abs => {
            if x > 0.0 {
                1.0
            } else if x < 0.0 {
                -1.0
            } else {
                0.0
            }
        }
        Unary::Relu => {
            if x > 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Unary::Elu => {
            if x > 0.0 {
                1.0
            } else {
                y + 1.0
            }
        }
        Unary::Sigmoid => y * (1.0 - y),
        Unary::Exp => y,
        Unary::Sqrt => 0.5 / y,
        Unary::Log => 1.0 / x,
        Unary::Tanh => 1.0 - y * y,
    }
}

#[inline(always)]
fn unary_body(op: Unary, x: &[f32], y: &mut [f32]) {
    macro_rules! run {
        ($v:expr) => {
            for (o, &a) in y.iter_mut().zip(x) {
                *o = unary_scalar($v, a);
            }
        };
    }
    // One specialised loop per function so each vectorises on its own.
    match op {
        Unary::Neg => run!(Unary::Neg),
        Unary::Abs => run!(Unary::Abs),
        Unary::Relu => run!(Unary::Relu),
        Unary::Elu => run!(Unary::Elu),
        Unary::Sigmoid => run!(Unary::Sigmoid),
        Unary::Exp => run!(Unary::Exp),
        Unary::Sqrt => run!(Unary::Sqrt),
        Unary::Log => run!(Unary::Log),
        Unary::Tanh => run!(Unary::Tanh),
    }
}

#[inline(always)]
fn unary_backward_body(op: Unary, x: &[f32], y: &[f32], g: &[f32], dx: &mut [f32]) {
    macro_rules! run {
        ($v:expr) => {
            for i in 0..dx.len() {
                dx[i] += g[i] * unary_deriv($v, x[i], y[i]);
            }
        };
    }
    match op {
        Unary::Neg => run!(Unary::Neg),
        Unary::Abs => run!(Unary::Abs),
        Unary::Relu => run!(Unary::Relu),
        Unary::Elu => run!(Unary::Elu),
        Unary::Sigmoid => run!(Unary::Sigmoid),
        Unary::Exp => run!(Unary::Exp),
        Unary::Sqrt => run!(Unary::Sqrt),
        Unary::Log => run!(Unary::Log),
        Unary::Tanh => run!(Unary::Tanh),
    }
}

multiversion!(fn unary_isa(op: Unary, x: &[f32], y: &mut [f32]) => unary_body);
multiversion!(fn unary_backward_isa(op: Unary, x: &[f32], y: &[f32], g: &[f32], dx: &mut [f32]) => unary_backward_body);

/// `y = f(x)` into a caller's buffer, at the level in use ([`isa`]).
///
/// # Panics
/// If the slices differ in length.
pub fn unary_into(op: Unary, x: &[f32], y: &mut [f32]) {
    assert_eq!(x.len(), y.len(), "unary {op:?}: length mismatch");
    let isa = isa();
    if x.len() < PAR_MIN_ELEMS {
        unary_isa(isa, op, x, y);
    } else {
        y.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(|(y, x)| unary_isa(isa, op, x, y));
    }
}

/// `y = f(x)` at the level in use ([`isa`]).
pub fn unary(op: Unary, x: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0; x.len()];
    unary_into(op, x, &mut y);
    y
}

/// `dx += g · f'(x)` (with `y = f(x)`) at the level in use ([`isa`]).
///
/// # Panics
/// If the slices differ in length.
pub fn unary_backward(op: Unary, x: &[f32], y: &[f32], g: &[f32], dx: &mut [f32]) {
    let isa = isa();
    let n = dx.len();
    assert!(
        x.len() == n && y.len() == n && g.len() == n,
        "unary backward {op:?}: length mismatch"
    );
    if n < PAR_MIN_ELEMS {
        unary_backward_isa(isa, op, x, y, g, dx);
    } else {
        dx.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .zip(y.par_chunks(CHUNK).zip(g.par_chunks(CHUNK)))
            .for_each(|((dx, x), (y, g))| unary_backward_isa(isa, op, x, y, g, dx));
    }
}

/// Same-shape binary operations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binary {
    /// `a + b`
    Add,
    /// `a - b`
    Sub,
    /// `a * b`
    Mul,
    /// `a / b`
    Div,
    /// `min(a, b)` (ties pick `a`)
    Min,
    /// `max(a, b)` (ties pick `a`)
    Max,
}

#[inline(always)]
fn binary_scalar(op: Binary, a: f32, b: f32) -> f32 {
    match op {
        Binary::Add => a + b,
        Binary::Sub => a - b,
        Binary::Mul => a * b,
        Binary::Div => a / b,
        Binary::Min => {
            if b < a {
                b
            } else {
                a
            }
        }
        Binary::Max => {
            if b > a {
                b
            } else {
                a
            }
        }
    }
}

#[inline(always)]
fn binary_body(op: Binary, a: &[f32], b: &[f32], y: &mut [f32]) {
    macro_rules! run {
        ($v:expr) => {
            for i in 0..y.len() {
                y[i] = binary_scalar($v, a[i], b[i]);
            }
        };
    }
    match op {
        Binary::Add => run!(Binary::Add),
        Binary::Sub => run!(Binary::Sub),
        Binary::Mul => run!(Binary::Mul),
        Binary::Div => run!(Binary::Div),
        Binary::Min => run!(Binary::Min),
        Binary::Max => run!(Binary::Max),
    }
}

multiversion!(fn binary_isa(op: Binary, a: &[f32], b: &[f32], y: &mut [f32]) => binary_body);

/// `a ∘ b` (same lengths) at the level in use ([`isa`]).
///
/// # Panics
/// If the slices differ in length.
pub fn binary(op: Binary, a: &[f32], b: &[f32]) -> Vec<f32> {
    assert!(a.len() == b.len(), "binary {op:?}: length mismatch");
    let isa = isa();
    let mut y = vec![0.0; a.len()];
    if y.len() < PAR_MIN_ELEMS {
        binary_isa(isa, op, a, b, &mut y);
    } else {
        y.par_chunks_mut(CHUNK)
            .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
            .for_each(|(y, (a, b))| binary_isa(isa, op, a, b, y));
    }
    y
}

#[inline(always)]
fn axpby_body(dst: &mut [f32], alpha: f32, x: &[f32], y: &[f32]) {
    // dst += alpha * x * y (y empty means 1)
    if y.is_empty() {
        for i in 0..dst.len() {
            dst[i] += alpha * x[i];
        }
    } else {
        for i in 0..dst.len() {
            dst[i] += alpha * x[i] * y[i];
        }
    }
}
multiversion!(fn axpby_isa(dst: &mut [f32], alpha: f32, x: &[f32], y: &[f32]) => axpby_body);

/// `dst += alpha · x · y`, or `dst += alpha · x` when `y` is empty, at the level in use
/// ([`isa`]).
///
/// # Panics
/// If the lengths differ.
pub fn mul_acc(dst: &mut [f32], alpha: f32, x: &[f32], y: &[f32]) {
    assert!(
        x.len() == dst.len() && (y.is_empty() || y.len() == dst.len()),
        "mul_acc: length mismatch"
    );
    let isa = isa();
    if dst.len() < PAR_MIN_ELEMS {
        axpby_isa(isa, dst, alpha, x, y);
    } else if y.is_empty() {
        dst.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(|(d, x)| axpby_isa(isa, d, alpha, x, &[]));
    } else {
        dst.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK).zip(y.par_chunks(CHUNK)))
            .for_each(|(d, (x, y))| axpby_isa(isa, d, alpha, x, y));
    }
}

/// `dst += src`.
pub fn add_assign(dst: &mut [f32], src: &[f32]) {
    mul_acc(dst, 1.0, src, &[]);
}

#[inline(always)]
fn affine_body(x: &[f32], y: &mut [f32], a: f32, b: f32) {
    for i in 0..y.len() {
        y[i] = a * x[i] + b;
    }
}
multiversion!(fn affine_isa(x: &[f32], y: &mut [f32], a: f32, b: f32) => affine_body);

/// `a · x + b` at the level in use ([`isa`]; unfused: one rounding after the multiply).
pub fn affine(x: &[f32], a: f32, b: f32) -> Vec<f32> {
    let isa = isa();
    let mut y = vec![0.0; x.len()];
    if y.len() < PAR_MIN_ELEMS {
        affine_isa(isa, x, &mut y, a, b);
    } else {
        y.par_chunks_mut(CHUNK)
            .zip(x.par_chunks(CHUNK))
            .for_each(|(y, x)| affine_isa(isa, x, y, a, b));
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_accurate_and_handles_edges() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let got = exp_f32(x) as f64;
            let want = (x as f64).exp();
            worst = worst.max(((got - want) / want).abs());
            x += 0.0137;
        }
        assert!(worst < 3e-7, "exp rel err {worst}");
        let d = exp_f32(-95.0) as f64;
        assert!((d - (-95.0f64).exp()).abs() < 2e-45, "denormal exp {d}");
        assert_eq!(exp_f32(100.0), f32::INFINITY);
        assert_eq!(exp_f32(-200.0), 0.0);
        assert!(exp_f32(f32::NAN).is_nan());
        assert_eq!(exp_f32(0.0), 1.0);
    }
}
