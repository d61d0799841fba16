//! Selection by a constant mask: `where(cond, a, b)` and `mask_mul(x, mask)`.
//!
//! The mask is plain data (nonzero = true), not a tape input: it never receives a gradient, exactly
//! like PyTorch's boolean masks. Masks themselves are built with non-differentiable comparisons.
//!
//! | op | forward | VJP | PyTorch |
//! |---|---|---|---|
//! | where | cond ? a : b | da += g·[cond], db += g·[¬cond] | `torch.where(cond, a, b)` |
//! | mask_mul | x·m (m broadcast to x) | dx += g·m | `x * mask.float()` |

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::elementwise as ek;

/// `where(cond, a, b)` with `cond`, `a`, `b` of one shape.
pub struct Where(pub Tensor);

impl Op for Where {
    fn name(&self) -> &'static str {
        "where"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let c = &self.0;
        assert!(
            x[0].shape() == c.shape() && x[1].shape() == c.shape(),
            "where: cond {:?}, a {:?} and b {:?} must have one shape",
            c.shape(),
            x[0].shape(),
            x[1].shape()
        );
        let data = c
            .data()
            .iter()
            .zip(x[0].data().iter().zip(x[1].data()))
            .map(|(&m, (&a, &b))| if m != 0.0 { a } else { b })
            .collect();
        Tensor::from_vec(c.shape(), data)
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        for (slot, take) in dx.iter_mut().zip([true, false]) {
            if let Some(d) = slot.as_deref_mut() {
                for ((d, &m), &gv) in d.data_mut().iter_mut().zip(self.0.data()).zip(g.data()) {
                    if (m != 0.0) == take {
                        *d += gv;
                    }
                }
            }
        }
    }
}

/// `x · mask` with a constant mask broadcast to `x`'s shape.
pub struct MaskMul(pub Tensor);

impl Op for MaskMul {
    fn name(&self) -> &'static str {
        "mask_mul"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        if self.0.shape() != x[0].shape() {
            self.0 = self.0.broadcast_to(x[0].shape());
        }
        Tensor::from_vec(
            x[0].shape(),
            ek::binary(ek::Binary::Mul, x[0].data(), self.0.data()),
        )
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(d) = dx[0].as_deref_mut() {
            ek::mul_acc(d.data_mut(), 1.0, g.data(), self.0.data());
        }
    }
}
