//! Data-movement ops: reshape, permute, concat, slice, index_select, broadcast_to.
//!
//! All materialise (tensors are always contiguous). Their VJPs are the adjoint data movements:
//! reshape back, the inverse permutation, slicing the gradient into pieces, zero-padding the
//! slice's gradient, scatter-adding for index_select (repeated indices accumulate), and summing
//! over broadcast axes. PyTorch: `reshape`, `permute`, `torch.cat`, `narrow`, `index_select`,
//! `expand`.

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::elementwise as ek;

/// `reshape` to `shape`.
pub struct Reshape(pub Vec<usize>);

impl Op for Reshape {
    fn name(&self) -> &'static str {
        "reshape"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        x[0].reshape(&self.0)
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            ek::add_assign(dx.data_mut(), g.data());
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// `permute(perm)`: output axis i is input axis `perm[i]`.
pub struct Permute(pub Vec<usize>);

impl Op for Permute {
    fn name(&self) -> &'static str {
        "permute"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        x[0].permute(&self.0)
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let mut inv = vec![0; self.0.len()];
            for (i, &p) in self.0.iter().enumerate() {
                inv[p] = i;
            }
            ek::add_assign(dx.data_mut(), g.permute(&inv).data());
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Concatenation of all inputs along `axis`.
pub struct Concat(pub usize);

impl Op for Concat {
    fn name(&self) -> &'static str {
        "concat"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        Tensor::concat(x, self.0)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let mut start = 0;
        for (xi, d) in x.iter().zip(dx.iter_mut()) {
            let len = xi.shape()[self.0];
            if let Some(d) = d.as_deref_mut() {
                ek::add_assign(d.data_mut(), g.slice(self.0, start, start + len).data());
            }
            start += len;
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Elements `start..end` along `axis`.
pub struct Slice {
    /// Axis.
    pub axis: usize,
    /// First index.
    pub start: usize,
    /// One past the last index.
    pub end: usize,
}

impl Op for Slice {
    fn name(&self) -> &'static str {
        "slice"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        x[0].slice(self.axis, self.start, self.end)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let (outer, n, inner) = Tensor::split_at_axis(x[0].shape(), self.axis, "slice");
            let len = self.end - self.start;
            let dd = dx.data_mut();
            let gd = g.data();
            for o in 0..outer {
                let b = (o * n + self.start) * inner;
                ek::add_assign(
                    &mut dd[b..b + len * inner],
                    &gd[o * len * inner..(o + 1) * len * inner],
                );
            }
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// `index_select(axis, indices)`; indices may repeat (their gradients add).
pub struct IndexSelect {
    /// Axis.
    pub axis: usize,
    /// Indices along `axis`.
    pub indices: Vec<usize>,
}

impl Op for IndexSelect {
    fn name(&self) -> &'static str {
        "index_select"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        x[0].index_select(self.axis, &self.indices)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let (outer, n, inner) = Tensor::split_at_axis(x[0].shape(), self.axis, "index_select");
            let m = self.indices.len();
            let dd = dx.data_mut();
            let gd = g.data();
            for o in 0..outer {
                for (j, &i) in self.indices.iter().enumerate() {
                    let src = (o * m + j) * inner;
                    let dst = (o * n + i) * inner;
                    ek::add_assign(&mut dd[dst..dst + inner], &gd[src..src + inner]);
                }
            }
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Broadcast (materialised) to `shape` (`expand`).
pub struct BroadcastTo(pub Vec<usize>);

impl Op for BroadcastTo {
    fn name(&self) -> &'static str {
        "broadcast_to"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        x[0].broadcast_to(&self.0)
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            g.sum_to_shape_into(dx);
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}
