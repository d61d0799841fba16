//! Every differentiable op, one file per family, and [`OPS`]: the list of all op names (our
//! "derivatives table"). `tests/gradcheck.rs` fails if a name here has no gradient-check case, and
//! the gradient check fails if a recorded op's name is missing here.
//!
//! The methods on [`Var`] below are the public way to record ops.

pub mod attention;
pub mod binary;
pub mod conv;
pub mod elementwise;
pub mod geometry;
pub mod grid_sample;
pub mod matmul;
pub mod norm;
pub mod pad;
pub mod pool;
pub mod reduce;
pub mod resize;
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
    // conv.rs
    "conv2d",
    // norm.rs
    "batch_norm_train",
    "batch_norm_eval",
    // pool.rs
    "max_pool2d",
    "global_avg_pool",
    // resize.rs
    "resize_bilinear",
    "upsample_nearest2x",
    // attention.rs (its `Var` methods, `attention` and `spatial_aggregate`, live in that file)
    "attention",
    "spatial_aggregate",
    // grid_sample.rs, pad.rs, ssim.rs, geometry.rs (vision / geometry)
    "grid_sample",
    "reflection_pad2d",
    "zero_pad2d",
    "avg_pool3x3",
    "ssim",
    "backproject",
    "project",
    "rot_from_axisangle",
    "rot_from_axisangle_smooth",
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

/// CNN layers (conv.rs, norm.rs, pool.rs, resize.rs).
impl<'t> Var<'t> {
    /// 2-D convolution of this `[N,C,H,W]` value with `weight` `[O,C,kh,kw]` and an optional
    /// `bias` `[O]` (PyTorch `F.conv2d`, zero padding, groups 1). See [`conv`].
    ///
    /// # Panics
    /// On inconsistent shapes (the message names every shape).
    #[track_caller]
    pub fn conv2d(&self, weight: Var<'t>, bias: Option<Var<'t>>, p: conv::Conv2dParams) -> Var<'t> {
        let op = Box::new(conv::Conv2d { params: p });
        match bias {
            Some(b) => self.apply(op, &[weight, b]),
            None => self.apply(op, &[weight]),
        }
    }

    /// Batch norm of this `[N,C,H,W]` value with per-channel `gamma`, `beta` (see [`norm`]).
    /// Train mode normalises with the batch statistics (biased variance), backpropagates through
    /// them and returns them so the caller can update the running statistics outside the tape
    /// ([`norm::update_running_stats`], momentum 0.1); eval mode uses `running_mean`/`running_var`
    /// and returns `None`.
    ///
    /// # Panics
    /// If the input is not 4-D, a per-channel tensor has the wrong length, or train mode sees a
    /// single value per channel (like PyTorch).
    #[track_caller]
    pub fn batch_norm(
        &self,
        gamma: Var<'t>,
        beta: Var<'t>,
        running_mean: &Tensor,
        running_var: &Tensor,
        mode: norm::BnMode,
        eps: f32,
    ) -> (Var<'t>, Option<norm::BnBatchStats>) {
        self.batch_norm_synced(gamma, beta, running_mean, running_var, mode, eps, None)
    }

    /// As [`Var::batch_norm`]; in train mode with `sync`, the statistics are those of the global
    /// batch (every rank's shard) and the backward's channel sums are reduced over the ranks too
    /// (`SyncBatchNorm`), see [`norm`]. Every rank must call this in the same order.
    ///
    /// # Panics
    /// As [`Var::batch_norm`].
    #[track_caller]
    #[allow(clippy::too_many_arguments)]
    pub fn batch_norm_synced(
        &self,
        gamma: Var<'t>,
        beta: Var<'t>,
        running_mean: &Tensor,
        running_var: &Tensor,
        mode: norm::BnMode,
        eps: f32,
        sync: Option<std::rc::Rc<dyn crate::autograd::collective::Collective>>,
    ) -> (Var<'t>, Option<norm::BnBatchStats>) {
        let s = self.shape();
        assert!(
            s.len() == 4,
            "batch_norm: expected an [N,C,H,W] input, got {s:?}"
        );
        let c = s[1];
        let (mean, var, stats) = match mode {
            norm::BnMode::Train => {
                let ranks = sync.as_ref().map_or(1, |c| c.size());
                let m = s[0] * s[2] * s[3] * ranks;
                assert!(
                    m > 1,
                    "batch_norm: expected more than 1 value per channel when training, got input {s:?}"
                );
                let (mean, var) = match sync.as_deref() {
                    Some(c) => norm::batch_stats_synced(&self.value(), c),
                    None => norm::batch_stats(&self.value()),
                };
                let stats = norm::BnBatchStats {
                    mean: mean.iter().map(|&v| v as f32).collect(),
                    var_unbiased: var
                        .iter()
                        .map(|&v| (v * m as f64 / (m - 1) as f64) as f32)
                        .collect(),
                };
                (mean, var, Some(stats))
            }
            norm::BnMode::Eval => {
                assert!(
                    running_mean.numel() == c && running_var.numel() == c,
                    "batch_norm: input {s:?} has {c} channels but running mean/var are {:?}/{:?}",
                    running_mean.shape(),
                    running_var.shape()
                );
                let f = |t: &Tensor| t.data().iter().map(|&v| v as f64).collect::<Vec<_>>();
                (f(running_mean), f(running_var), None)
            }
        };
        let op = norm::BatchNorm {
            mode,
            sync: if mode == norm::BnMode::Train {
                sync
            } else {
                None
            },
            mean: mean.iter().map(|&v| v as f32).collect(),
            inv_std: var
                .iter()
                .map(|&v| (1.0 / (v + eps as f64).sqrt()) as f32)
                .collect(),
        };
        (self.apply(Box::new(op), &[gamma, beta]), stats)
    }

    /// Max-pool with a square `kernel`, `stride` and −∞ `padding` (PyTorch `F.max_pool2d`);
    /// gradient to the arg-max, the first one on ties.
    ///
    /// # Panics
    /// If the input is not 4-D or the window is invalid.
    #[track_caller]
    pub fn max_pool2d(&self, kernel: usize, stride: usize, padding: usize) -> Var<'t> {
        self.apply(
            Box::new(pool::MaxPool2d {
                kernel,
                stride,
                padding,
                arg: Vec::new(),
            }),
            &[],
        )
    }

    /// Mean over H and W: `[N,C,H,W] → [N,C,1,1]`.
    ///
    /// # Panics
    /// If the input is not 4-D or empty.
    #[track_caller]
    pub fn global_avg_pool(&self) -> Var<'t> {
        self.apply(Box::new(pool::GlobalAvgPool), &[])
    }

    /// Bilinear resize to `out_h × out_w`, exactly `F.interpolate(mode='bilinear',
    /// align_corners=…)` (see [`resize`]).
    ///
    /// # Panics
    /// If the input is not 4-D or a size is zero.
    #[track_caller]
    pub fn resize_bilinear(&self, out_h: usize, out_w: usize, align_corners: bool) -> Var<'t> {
        self.apply(
            Box::new(resize::ResizeBilinear {
                out_h,
                out_w,
                align_corners,
            }),
            &[],
        )
    }

    /// Nearest-neighbour ×2 upsampling (`F.interpolate(scale_factor=2, mode='nearest')`).
    ///
    /// # Panics
    /// If the input is not 4-D or empty.
    #[track_caller]
    pub fn upsample_nearest2x(&self) -> Var<'t> {
        self.apply(Box::new(resize::UpsampleNearest2x), &[])
    }
}

/// Vision ops (grid_sample.rs, pad.rs, ssim.rs).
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
