//! Binary elementwise ops with broadcasting (rules in [`crate::tensor`]): add, sub, mul, div,
//! minimum, maximum.
//!
//! | op | forward | VJP (before summing over broadcast axes) | PyTorch |
//! |---|---|---|---|
//! | add | a+b | da += g, db += g | `a + b` |
//! | sub | a−b | da += g, db −= g | `a - b` |
//! | mul | a·b | da += g·b, db += g·a | `a * b` |
//! | div | a/b | da += g/b, db −= g·a/b² | `a / b` |
//! | minimum | min(a,b) | to the smaller; a tie splits g/2 each | `torch.minimum` |
//! | maximum | max(a,b) | to the larger; a tie splits g/2 each | `torch.maximum` |
//!
//! Kinks: ties of minimum/maximum (PyTorch also splits the gradient evenly there).

use num_traits::Float;

use crate::autograd::Op;
use crate::tensor::kernels::elementwise::{self as k, Binary};
use crate::tensor::{Tensor, broadcast_shape};

/// A broadcasting binary op.
pub struct BinaryOp(pub Binary);

/// The name of a binary op in [`OPS`](super::OPS).
pub fn binary_name(b: Binary) -> &'static str {
    match b {
        Binary::Add => "add",
        Binary::Sub => "sub",
        Binary::Mul => "mul",
        Binary::Div => "div",
        Binary::Min => "minimum",
        Binary::Max => "maximum",
    }
}

/// The broadcast output shape, panicking with the op's name and both shapes.
#[track_caller]
pub fn out_shape(op: &str, a: &[usize], b: &[usize]) -> Vec<usize> {
    broadcast_shape(a, b)
        .unwrap_or_else(|| panic!("{op}: shapes {a:?} and {b:?} cannot be broadcast together"))
}

/// Adds `full` (output-shaped) into `dst`, summing over the axes `dst` was broadcast along.
fn acc_reduced(dst: &mut Tensor, full: Tensor) {
    if dst.shape() == full.shape() {
        dst.add_assign(&full);
    } else {
        full.sum_to_shape_into(dst);
    }
}

impl Op for BinaryOp {
    fn name(&self) -> &'static str {
        binary_name(self.0)
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (a, b) = (x[0], x[1]);
        let shape = out_shape(self.name(), a.shape(), b.shape());
        if a.shape() == b.shape() {
            return Tensor::from_vec(&shape, k::binary(self.0, a.data(), b.data()));
        }
        let (a, b) = (a.broadcast_to(&shape), b.broadcast_to(&shape));
        Tensor::from_vec(&shape, k::binary(self.0, a.data(), b.data()))
    }
    fn backward(&self, x: &[&Tensor], y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let shape = y.shape();
        let same = x[0].shape() == shape && x[1].shape() == shape;
        fn bc<'a>(t: &'a Tensor, shape: &[usize]) -> std::borrow::Cow<'a, Tensor> {
            if t.shape() == shape {
                std::borrow::Cow::Borrowed(t)
            } else {
                std::borrow::Cow::Owned(t.broadcast_to(shape))
            }
        }
        let (da, db) = dx.split_at_mut(1);
        let (da, db) = (da[0].as_deref_mut(), db[0].as_deref_mut());
        match self.0 {
            Binary::Add | Binary::Sub => {
                let sign = if self.0 == Binary::Add { 1.0 } else { -1.0 };
                if let Some(da) = da {
                    acc_reduced(da, g.clone());
                }
                if let Some(db) = db {
                    if same {
                        k::mul_acc(db.data_mut(), sign, g.data(), &[]);
                    } else {
                        acc_reduced(db, Tensor::from_vec(shape, k::affine(g.data(), sign, 0.0)));
                    }
                }
            }
            Binary::Mul => {
                if let Some(da) = da {
                    let b = bc(x[1], shape);
                    if same {
                        k::mul_acc(da.data_mut(), 1.0, g.data(), b.data());
                    } else {
                        acc_reduced(
                            da,
                            Tensor::from_vec(shape, k::binary(Binary::Mul, g.data(), b.data())),
                        );
                    }
                }
                if let Some(db) = db {
                    let a = bc(x[0], shape);
                    if same {
                        k::mul_acc(db.data_mut(), 1.0, g.data(), a.data());
                    } else {
                        acc_reduced(
                            db,
                            Tensor::from_vec(shape, k::binary(Binary::Mul, g.data(), a.data())),
                        );
                    }
                }
            }
            Binary::Div => {
                let b = bc(x[1], shape);
                let g_over_b = k::binary(Binary::Div, g.data(), b.data());
                if let Some(db) = db {
                    // d(a/b)/db = −y/b
                    let t = k::binary(Binary::Mul, &g_over_b, y.data());
                    if same {
                        k::mul_acc(db.data_mut(), -1.0, &t, &[]);
                    } else {
                        acc_reduced(db, Tensor::from_vec(shape, k::affine(&t, -1.0, 0.0)));
                    }
                }
                if let Some(da) = da {
                    acc_reduced(da, Tensor::from_vec(shape, g_over_b));
                }
            }
            Binary::Min | Binary::Max => {
                let (a, b) = (bc(x[0], shape), bc(x[1], shape));
                let n = g.numel();
                let mut ga = vec![0.0f32; n];
                let mut gb = vec![0.0f32; n];
                for i in 0..n {
                    let (av, bv, gv) = (a.data()[i], b.data()[i], g.data()[i]);
                    let a_wins = if self.0 == Binary::Min {
                        av < bv
                    } else {
                        av > bv
                    };
                    if av == bv {
                        ga[i] = 0.5 * gv;
                        gb[i] = 0.5 * gv;
                    } else if a_wins {
                        ga[i] = gv;
                    } else {
                        gb[i] = gv;
                    }
                }
                if let Some(da) = da {
                    acc_reduced(da, Tensor::from_vec(shape, ga));
                }
                if let Some(db) = db {
                    acc_reduced(db, Tensor::from_vec(shape, gb));
                }
            }
        }
    }
    fn backward_reads_output(&self) -> bool {
        !matches!(self.0, Binary::Add | Binary::Sub)
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        !matches!(self.0, Binary::Add | Binary::Sub)
    }
}

/// Reference for [`BinaryOp`] on one pair of (already broadcast) elements.
pub fn binary_reference<F: Float>(op: Binary, a: F, b: F) -> F {
    match op {
        Binary::Add => a + b,
        Binary::Sub => a - b,
        Binary::Mul => a * b,
        Binary::Div => a / b,
        Binary::Min => a.min(b),
        Binary::Max => a.max(b),
    }
}
