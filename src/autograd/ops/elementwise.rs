//! Unary elementwise ops and scalar ops: neg, abs, relu, elu, sigmoid, tanh, exp, log, sqrt,
//! affine (`a·x + b`: scalar multiply/add), pow (scalar exponent), clamp.
//!
//! | op | forward | VJP `dx +=` | kinks / convention | PyTorch |
//! |---|---|---|---|---|
//! | neg | −x | −g | | `-x` |
//! | abs | \|x\| | g·sign(x), 0 at 0 | x = 0 | `abs` |
//! | relu | max(x,0) | g·[x>0] | x = 0 → 0 | `relu` |
//! | elu | x>0 ? x : eˣ−1 | g·(x>0 ? 1 : y+1) | x = 0 (α = 1) | `F.elu` |
//! | sigmoid | 1/(1+e⁻ˣ) | g·y(1−y) | | `sigmoid` |
//! | tanh | tanh x | g·(1−y²) | | `tanh` |
//! | exp | eˣ | g·y | | `exp` |
//! | log | ln x | g/x | x ≤ 0 | `log` |
//! | sqrt | √x | g/(2y) | x = 0 | `sqrt` |
//! | affine | a·x+b | a·g | | `a*x+b` |
//! | pow | xᵖ | g·p·xᵖ⁻¹ | x ≤ 0 for non-integer p | `pow(x, p)` |
//! | clamp | min(max(x,lo),hi) | g·[lo ≤ x ≤ hi] | x = lo, hi (inclusive, as PyTorch) | `clamp` |

use num_traits::Float;

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::elementwise::{self as k, Unary};

/// A unary elementwise function.
pub struct UnaryOp(pub Unary);

/// The name of a unary function in [`OPS`](super::OPS).
pub fn unary_name(u: Unary) -> &'static str {
    match u {
        Unary::Neg => "neg",
        Unary::Abs => "abs",
        Unary::Relu => "relu",
        Unary::Elu => "elu",
        Unary::Sigmoid => "sigmoid",
        Unary::Tanh => "tanh",
        Unary::Exp => "exp",
        Unary::Log => "log",
        Unary::Sqrt => "sqrt",
    }
}

impl Op for UnaryOp {
    fn name(&self) -> &'static str {
        unary_name(self.0)
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        Tensor::from_vec(x[0].shape(), k::unary(self.0, x[0].data()))
    }
    fn backward(&self, x: &[&Tensor], y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            // ReLU's derivative [x > 0] equals [y > 0] (also for NaN), so it reads the output,
            // as PyTorch's in-place ReLU does, and the tape may free the input.
            let xd = if self.0 == Unary::Relu {
                y.data()
            } else {
                x[0].data()
            };
            k::unary_backward(self.0, xd, y.data(), g.data(), dx.data_mut());
        }
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        self.0 != Unary::Relu
    }
}

/// The simplest definition of each unary function, generic over the float type.
pub fn unary_reference<F: Float>(u: Unary, x: F) -> F {
    let zero = F::zero();
    match u {
        Unary::Neg => -x,
        Unary::Abs => x.abs(),
        Unary::Relu => x.max(zero),
        Unary::Elu => {
            if x > zero {
                x
            } else {
                x.exp() - F::one()
            }
        }
        Unary::Sigmoid => F::one() / (F::one() + (-x).exp()),
        Unary::Tanh => x.tanh(),
        Unary::Exp => x.exp(),
        Unary::Log => x.ln(),
        Unary::Sqrt => x.sqrt(),
    }
}

/// `a·x + b` with scalars `a`, `b` (covers scalar multiply, add, subtract).
pub struct Affine {
    /// Multiplier.
    pub a: f32,
    /// Offset.
    pub b: f32,
}

impl Op for Affine {
    fn name(&self) -> &'static str {
        "affine"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        Tensor::from_vec(x[0].shape(), k::affine(x[0].data(), self.a, self.b))
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            k::mul_acc(dx.data_mut(), self.a, g.data(), &[]);
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Reference for [`Affine`].
pub fn affine_reference<F: Float>(x: F, a: f64, b: f64) -> F {
    F::from(a).unwrap() * x + F::from(b).unwrap()
}

/// `xᵖ` for a scalar exponent `p`.
pub struct Pow(pub f32);

impl Op for Pow {
    fn name(&self) -> &'static str {
        "pow"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let p = self.0;
        if p == 2.0 {
            return x[0].map(|v| v * v);
        }
        x[0].map(|v| v.powf(p))
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let p = self.0;
            for ((d, &xv), &gv) in dx.data_mut().iter_mut().zip(x[0].data()).zip(g.data()) {
                let dv = if p == 2.0 {
                    2.0 * xv
                } else {
                    p * xv.powf(p - 1.0)
                };
                *d += gv * dv;
            }
        }
    }
}

/// Reference for [`Pow`].
pub fn pow_reference<F: Float>(x: F, p: f64) -> F {
    x.powf(F::from(p).unwrap())
}

/// `clamp(x, lo, hi)`.
pub struct Clamp {
    /// Lower bound (`f32::NEG_INFINITY` for none).
    pub lo: f32,
    /// Upper bound (`f32::INFINITY` for none).
    pub hi: f32,
}

impl Op for Clamp {
    fn name(&self) -> &'static str {
        "clamp"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (lo, hi) = (self.lo, self.hi);
        // max-then-min keeps NaN as NaN, like torch.clamp.
        x[0].map(|v| if v.is_nan() { v } else { v.max(lo).min(hi) })
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            for ((d, &xv), &gv) in dx.data_mut().iter_mut().zip(x[0].data()).zip(g.data()) {
                if xv >= self.lo && xv <= self.hi {
                    *d += gv;
                }
            }
        }
    }
}

/// Reference for [`Clamp`].
pub fn clamp_reference<F: Float>(x: F, lo: f64, hi: f64) -> F {
    x.max(F::from(lo).unwrap()).min(F::from(hi).unwrap())
}
