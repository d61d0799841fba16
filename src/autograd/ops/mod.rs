//! Every differentiable op, one file per family, and [`OPS`]: the list of all op names (our
//! "derivatives table"). `tests/gradcheck.rs` fails if a name here has no gradient-check case, and
//! the gradient check fails if a recorded op's name is missing here.
//!
//! The methods on [`Var`] below are the public way to record ops.

pub mod binary;
pub mod elementwise;
pub mod geometry;
pub mod grid_sample;
pub mod matmul;
pub mod pad;
pub mod reduce;
pub mod select;
pub mod shape;
pub mod softmax;
pub mod ssim;

use crate::autograd::Var;
use crate::tensor::Tensor;
use crate::tensor::kernels::elementwise::{Binary, Unary};

/// Names of every differentiable op (see [`crate::autograd::Op::name`]).
pub static OPS: &[&str] = &[
    // elementwise.rs
    "neg",
    "abs",
    "relu",
    "elu",
    "sigmoid",
    "tanh",
    "exp",
    "log",
    "sqrt",
    "affine",
    "pow",
    "clamp",
    // binary.rs
    "add",
    "sub",
    "mul",
    "div",
    "minimum",
    "maximum",
    // reduce.rs
    "sum",
    "mean",
    "sum_axes",
    "mean_axes",
    "min_axis",
    "max_axis",
    // shape.rs
    "reshape",
    "permute",
    "concat",
    "slice",
    "index_select",
    "broadcast_to",
    // matmul.rs
    "matmul",
    "bmm",
    // softmax.rs
    "softmax",
    // select.rs
    "where",
    "mask_mul",
    // grid_sample.rs, pad.rs, ssim.rs, geometry.rs (vision / geometry)
    "grid_sample",
    "reflection_pad2d",
    "zero_pad2d",
    "avg_pool3x3",
    "ssim",
    "backproject",
    "project",
    "rot_from_axisangle",
];

impl<'t> Var<'t> {
    fn unary(&self, u: Unary) -> Var<'t> {
        self.apply(Box::new(elementwise::UnaryOp(u)), &[])
    }
    fn binary(&self, b: Binary, o: Var<'t>) -> Var<'t> {
        self.apply(Box::new(binary::BinaryOp(b)), &[o])
    }

    /// `-x`.
    pub fn neg(&self) -> Var<'t> {
        self.unary(Unary::Neg)
    }
    /// `|x|` (gradient 0 at 0).
    pub fn abs(&self) -> Var<'t> {
        self.unary(Unary::Abs)
    }
    /// `max(x, 0)`.
    pub fn relu(&self) -> Var<'t> {
        self.unary(Unary::Relu)
    }
    /// ELU with α = 1.
    pub fn elu(&self) -> Var<'t> {
        self.unary(Unary::Elu)
    }
    /// Logistic sigmoid.
    pub fn sigmoid(&self) -> Var<'t> {
        self.unary(Unary::Sigmoid)
    }
    /// Hyperbolic tangent.
    pub fn tanh(&self) -> Var<'t> {
        self.unary(Unary::Tanh)
    }
    /// `exp(x)`.
    pub fn exp(&self) -> Var<'t> {
        self.unary(Unary::Exp)
    }
    /// Natural logarithm.
    pub fn log(&self) -> Var<'t> {
        self.unary(Unary::Log)
    }
    /// Square root.
    pub fn sqrt(&self) -> Var<'t> {
        self.unary(Unary::Sqrt)
    }
    /// `a·x + b` for scalars.
    pub fn affine(&self, a: f32, b: f32) -> Var<'t> {
        self.apply(Box::new(elementwise::Affine { a, b }), &[])
    }
    /// `x · s`.
    pub fn scale(&self, s: f32) -> Var<'t> {
        self.affine(s, 0.0)
    }
    /// `x + s`.
    pub fn add_scalar(&self, s: f32) -> Var<'t> {
        self.affine(1.0, s)
    }
    /// `xᵖ`.
    pub fn pow(&self, p: f32) -> Var<'t> {
        self.apply(Box::new(elementwise::Pow(p)), &[])
    }
    /// `clamp(x, lo, hi)`; use infinities for a one-sided clamp.
    pub fn clamp(&self, lo: f32, hi: f32) -> Var<'t> {
        self.apply(Box::new(elementwise::Clamp { lo, hi }), &[])
    }

    /// `self + o` (broadcasting).
    pub fn add(&self, o: Var<'t>) -> Var<'t> {
        self.binary(Binary::Add, o)
    }
    /// `self - o` (broadcasting).
    pub fn sub(&self, o: Var<'t>) -> Var<'t> {
        self.binary(Binary::Sub, o)
    }
    /// `self * o` (broadcasting).
    pub fn mul(&self, o: Var<'t>) -> Var<'t> {
        self.binary(Binary::Mul, o)
    }
    /// `self / o` (broadcasting).
    pub fn div(&self, o: Var<'t>) -> Var<'t> {
        self.binary(Binary::Div, o)
    }
    /// Elementwise minimum (`torch.minimum`).
    pub fn minimum(&self, o: Var<'t>) -> Var<'t> {
        self.binary(Binary::Min, o)
    }
    /// Elementwise maximum (`torch.maximum`).
    pub fn maximum(&self, o: Var<'t>) -> Var<'t> {
        self.binary(Binary::Max, o)
    }

    /// Sum of all elements (0-D result).
    pub fn sum(&self) -> Var<'t> {
        self.apply(Box::new(reduce::SumAll { mean: false }), &[])
    }
    /// Mean of all elements (0-D result).
    pub fn mean(&self) -> Var<'t> {
        self.apply(Box::new(reduce::SumAll { mean: true }), &[])
    }
    /// Sum over `axes`.
    pub fn sum_axes(&self, axes: &[usize], keepdim: bool) -> Var<'t> {
        let mut axes = axes.to_vec();
        axes.sort_unstable();
        self.apply(
            Box::new(reduce::SumAxes {
                axes,
                keepdim,
                mean: false,
            }),
            &[],
        )
    }
    /// Mean over `axes`.
    pub fn mean_axes(&self, axes: &[usize], keepdim: bool) -> Var<'t> {
        let mut axes = axes.to_vec();
        axes.sort_unstable();
        self.apply(
            Box::new(reduce::SumAxes {
                axes,
                keepdim,
                mean: true,
            }),
            &[],
        )
    }
    fn extremum(&self, axis: usize, keepdim: bool, max: bool) -> (Var<'t>, Vec<usize>) {
        let indices = reduce::arg_extremum(&self.value(), axis, max);
        let name = if max { "max_axis" } else { "min_axis" };
        let op = reduce::GatherAxis {
            axis,
            indices: indices.clone(),
            keepdim,
            name,
        };
        (self.apply(Box::new(op), &[]), indices)
    }
    /// Minimum along `axis` and the arg-min indices (`torch.min(x, dim)`); the gradient goes to
    /// the arg-min element only, the first one on ties.
    pub fn min_axis(&self, axis: usize, keepdim: bool) -> (Var<'t>, Vec<usize>) {
        self.extremum(axis, keepdim, false)
    }
    /// Maximum along `axis` and the arg-max indices; gradient to the arg-max only.
    pub fn max_axis(&self, axis: usize, keepdim: bool) -> (Var<'t>, Vec<usize>) {
        self.extremum(axis, keepdim, true)
    }

    /// Reshape (same element count).
    pub fn reshape(&self, shape: &[usize]) -> Var<'t> {
        self.apply(Box::new(shape::Reshape(shape.to_vec())), &[])
    }
    /// Permute axes (output axis i is input axis `perm[i]`).
    pub fn permute(&self, perm: &[usize]) -> Var<'t> {
        self.apply(Box::new(shape::Permute(perm.to_vec())), &[])
    }
    /// Swap two axes.
    pub fn transpose(&self, a: usize, b: usize) -> Var<'t> {
        let mut p: Vec<usize> = (0..self.shape().len()).collect();
        p.swap(a, b);
        self.permute(&p)
    }
    /// Concatenate along `axis`.
    ///
    /// # Panics
    /// If `parts` is empty or shapes differ off `axis`.
    pub fn concat(parts: &[Var<'t>], axis: usize) -> Var<'t> {
        assert!(!parts.is_empty(), "concat: no inputs");
        parts[0].tape().apply(Box::new(shape::Concat(axis)), parts)
    }
    /// Elements `start..end` along `axis`.
    pub fn slice(&self, axis: usize, start: usize, end: usize) -> Var<'t> {
        self.apply(Box::new(shape::Slice { axis, start, end }), &[])
    }
    /// Select `indices` along `axis`.
    pub fn index_select(&self, axis: usize, indices: &[usize]) -> Var<'t> {
        self.apply(
            Box::new(shape::IndexSelect {
                axis,
                indices: indices.to_vec(),
            }),
            &[],
        )
    }
    /// Broadcast to `shape` (materialised).
    pub fn broadcast_to(&self, shape: &[usize]) -> Var<'t> {
        self.apply(Box::new(shape::BroadcastTo(shape.to_vec())), &[])
    }

    /// Matrix product of 2-D values, optionally transposing either side.
    pub fn matmul_t(&self, o: Var<'t>, ta: bool, tb: bool) -> Var<'t> {
        self.apply(
            Box::new(matmul::Matmul {
                ta,
                tb,
                batched: false,
            }),
            &[o],
        )
    }
    /// `self · o` for 2-D values.
    pub fn matmul(&self, o: Var<'t>) -> Var<'t> {
        self.matmul_t(o, false, false)
    }
    /// Batched product of 3-D values `[B, M, K] · [B, K, N]`, optionally transposing the matrices.
    pub fn bmm_t(&self, o: Var<'t>, ta: bool, tb: bool) -> Var<'t> {
        self.apply(
            Box::new(matmul::Matmul {
                ta,
                tb,
                batched: true,
            }),
            &[o],
        )
    }
    /// `self · o` batch by batch.
    pub fn bmm(&self, o: Var<'t>) -> Var<'t> {
        self.bmm_t(o, false, false)
    }

    /// Softmax along `axis`.
    pub fn softmax(&self, axis: usize) -> Var<'t> {
        self.apply(Box::new(softmax::Softmax(axis)), &[])
    }

    /// `where(cond, self, other)` with a constant mask (nonzero = true).
    pub fn where_(cond: &Tensor, a: Var<'t>, b: Var<'t>) -> Var<'t> {
        a.apply(Box::new(select::Where(cond.clone())), &[b])
    }
    /// `self · mask` with a constant mask (broadcast to `self`).
    pub fn mask_mul(&self, mask: &Tensor) -> Var<'t> {
        self.apply(Box::new(select::MaskMul(mask.clone())), &[])
    }
}

impl<'t> Var<'t> {
    /// Bilinear `F.grid_sample(self, grid, mode="bilinear", padding_mode, align_corners)`:
    /// `self` `[N,C,Hi,Wi]`, `grid` `[N,Ho,Wo,2]` → `[N,C,Ho,Wo]` (see [`grid_sample`]).
    ///
    /// # Panics
    /// If the shapes are not as above.
    #[track_caller]
    pub fn grid_sample(
        &self,
        grid: Var<'t>,
        padding: grid_sample::Padding,
        align_corners: bool,
    ) -> Var<'t> {
        self.apply(
            Box::new(grid_sample::GridSample {
                padding,
                align_corners,
            }),
            &[grid],
        )
    }
    /// `nn.ReflectionPad2d(pad)` of `[N,C,H,W]` (see [`pad`]).
    ///
    /// # Panics
    /// If `self` is not 4-D or `pad ≥ H` / `pad ≥ W`.
    #[track_caller]
    pub fn reflection_pad2d(&self, pad: usize) -> Var<'t> {
        self.apply(Box::new(pad::Pad2d { pad, reflect: true }), &[])
    }
    /// `nn.ZeroPad2d(pad)` of `[N,C,H,W]`.
    ///
    /// # Panics
    /// If `self` is not 4-D.
    #[track_caller]
    pub fn zero_pad2d(&self, pad: usize) -> Var<'t> {
        self.apply(
            Box::new(pad::Pad2d {
                pad,
                reflect: false,
            }),
            &[],
        )
    }
    /// `nn.AvgPool2d(3, 1)` (no padding) of `[N,C,H,W]` → `[N,C,H−2,W−2]`.
    ///
    /// # Panics
    /// If `self` is not 4-D or smaller than 3×3.
    #[track_caller]
    pub fn avg_pool3x3(&self) -> Var<'t> {
        self.apply(Box::new(pad::AvgPool3x3), &[])
    }
    /// The fused SSIM term `clamp((1 − SSIM(self, y))/2, 0, 1)` per pixel (spec §5.3, see
    /// [`ssim`]; equal to [`ssim::ssim_composite`]).
    ///
    /// # Panics
    /// If the shapes differ or are not `[N,C,H,W]` with `H, W ≥ 2`.
    #[track_caller]
    pub fn ssim(&self, y: Var<'t>) -> Var<'t> {
        self.apply(Box::new(ssim::Ssim), &[y])
    }
}

macro_rules! binop {
    ($tr:ident, $f:ident, $m:ident) => {
        impl<'t> std::ops::$tr for Var<'t> {
            type Output = Var<'t>;
            fn $f(self, o: Var<'t>) -> Var<'t> {
                Var::$m(&self, o)
            }
        }
    };
}
binop!(Add, add, add);
binop!(Sub, sub, sub);
binop!(Mul, mul, mul);
binop!(Div, div, div);

impl<'t> std::ops::Mul<f32> for Var<'t> {
    type Output = Var<'t>;
    fn mul(self, s: f32) -> Var<'t> {
        self.scale(s)
    }
}
impl<'t> std::ops::Add<f32> for Var<'t> {
    type Output = Var<'t>;
    fn add(self, s: f32) -> Var<'t> {
        self.add_scalar(s)
    }
}
impl<'t> std::ops::Sub<f32> for Var<'t> {
    type Output = Var<'t>;
    fn sub(self, s: f32) -> Var<'t> {
        self.add_scalar(-s)
    }
}
impl<'t> std::ops::Neg for Var<'t> {
    type Output = Var<'t>;
    fn neg(self) -> Var<'t> {
        Var::neg(&self)
    }
}
