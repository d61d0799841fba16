//! Owned, contiguous, row-major `f32` tensors (NCHW for images). No views, no strides: every
//! reshaping operation that moves data materialises a new buffer, which keeps kernels simple and
//! makes every buffer safe to hand to SIMD code.
//!
//! # Broadcasting
//! Binary elementwise ops follow NumPy/PyTorch rules: shapes are aligned at their last axis; a
//! missing leading axis counts as size 1; two sizes are compatible when equal or when one of them is
//! 1, and the result takes the larger. `[2,3,4] ⊕ [3,1]` → `[2,3,4]`; `[2,3] ⊕ [4]` panics. In the
//! backward pass the gradient of a broadcast operand is summed over the broadcast axes
//! ([`Tensor::sum_to_shape`]).

pub mod alloc;
pub mod image_io;
pub mod kernels;
pub mod rng;
pub mod safetensors;

pub use rng::Rng;

use std::fmt;

/// An owned, contiguous, row-major `f32` tensor.
#[derive(Clone, PartialEq)]
pub struct Tensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.data.len().min(8);
        write!(f, "Tensor{:?} {:?}", self.shape, &self.data[..n])?;
        if self.data.len() > n {
            write!(f, "…")?;
        }
        Ok(())
    }
}

/// Number of elements of a shape (1 for a scalar `[]`).
#[inline]
pub fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

/// Row-major strides of a contiguous tensor of this shape.
pub fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for i in (0..shape.len().saturating_sub(1)).rev() {
        s[i] = s[i + 1] * shape[i + 1];
    }
    s
}

/// The broadcast shape of `a` and `b` (see the module docs), or `None` if they are incompatible.
pub fn broadcast_shape(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
    let n = a.len().max(b.len());
    let mut out = vec![0; n];
    for i in 0..n {
        let da = if i + a.len() >= n {
            a[i + a.len() - n]
        } else {
            1
        };
        let db = if i + b.len() >= n {
            b[i + b.len() - n]
        } else {
            1
        };
        out[i] = if da == db || db == 1 {
            da
        } else if da == 1 {
            db
        } else {
            return None;
        };
    }
    Some(out)
}

/// For each flat index of `out_shape`, the flat index into a tensor of `in_shape` broadcast to it.
pub fn broadcast_index_map(in_shape: &[usize], out_shape: &[usize]) -> Vec<usize> {
    let n = out_shape.len();
    let off = n - in_shape.len();
    let in_str = strides(in_shape);
    // Stride 0 along broadcast axes.
    let mut eff = vec![0usize; n];
    for i in 0..in_shape.len() {
        if in_shape[i] != 1 {
            eff[i + off] = in_str[i];
        }
    }
    let total = numel(out_shape);
    let mut map = Vec::with_capacity(total);
    let mut idx = vec![0usize; n];
    let mut cur = 0usize;
    for _ in 0..total {
        map.push(cur);
        for ax in (0..n).rev() {
            idx[ax] += 1;
            cur += eff[ax];
            if idx[ax] < out_shape[ax] {
                break;
            }
            cur -= eff[ax] * idx[ax];
            idx[ax] = 0;
        }
    }
    map
}

impl Tensor {
    // ---------------------------------------------------------------- constructors

    /// A tensor of the given shape holding `data` (row-major).
    ///
    /// # Panics
    /// If `data.len()` is not the product of `shape`.
    #[track_caller]
    pub fn from_vec(shape: &[usize], data: Vec<f32>) -> Self {
        assert_eq!(
            numel(shape),
            data.len(),
            "Tensor::from_vec: shape {shape:?} needs {} elements, got {}",
            numel(shape),
            data.len()
        );
        Tensor {
            shape: shape.to_vec(),
            data,
        }
    }

    /// A shape without data: what the tape leaves of a value it has released
    /// ([`Tape::release_unneeded`](crate::autograd::Tape::release_unneeded)), for the backward of
    /// an op that reads only that value's shape. Its data is empty.
    pub(crate) fn hollow(shape: &[usize]) -> Self {
        Tensor {
            shape: shape.to_vec(),
            data: Vec::new(),
        }
    }

    /// A tensor filled with `v`.
    pub fn full(shape: &[usize], v: f32) -> Self {
        Tensor {
            shape: shape.to_vec(),
            data: vec![v; numel(shape)],
        }
    }

    /// Zeros.
    pub fn zeros(shape: &[usize]) -> Self {
        Self::full(shape, 0.0)
    }

    /// Ones.
    pub fn ones(shape: &[usize]) -> Self {
        Self::full(shape, 1.0)
    }

    /// A 0-dimensional tensor holding `v`.
    pub fn scalar(v: f32) -> Self {
        Tensor {
            shape: vec![],
            data: vec![v],
        }
    }

    /// `[0, 1, …, n-1]` as a 1-D tensor.
    pub fn arange(n: usize) -> Self {
        Tensor {
            shape: vec![n],
            data: (0..n).map(|i| i as f32).collect(),
        }
    }

    /// Seeded uniform values in `[lo, hi)`.
    pub fn rand_uniform(shape: &[usize], lo: f32, hi: f32, seed: u64) -> Self {
        let mut r = Rng::new(seed);
        let data = (0..numel(shape))
            .map(|_| r.uniform(lo as f64, hi as f64) as f32)
            .collect();
        Tensor {
            shape: shape.to_vec(),
            data,
        }
    }

    /// Seeded normal values with the given mean and standard deviation.
    pub fn rand_normal(shape: &[usize], mean: f32, std: f32, seed: u64) -> Self {
        let mut r = Rng::new(seed);
        let data = (0..numel(shape))
            .map(|_| (mean as f64 + std as f64 * r.normal()) as f32)
            .collect();
        Tensor {
            shape: shape.to_vec(),
            data,
        }
    }

    /// The tensor mirrored along its last axis (a horizontal flip of `[.., H, W]` images and
    /// maps). A 0-d tensor or an empty last axis is returned unchanged.
    pub fn flip_last_axis(&self) -> Self {
        let mut d = self.data().to_vec();
        if let Some(&w) = self.shape().last().filter(|&&w| w > 0) {
            for row in d.chunks_exact_mut(w) {
                row.reverse();
            }
        }
        Tensor::from_vec(self.shape(), d)
    }

    /// A tensor with the same shape whose elements are `f(x)`.
    pub fn map(&self, f: impl Fn(f32) -> f32) -> Self {
        Tensor {
            shape: self.shape.clone(),
            data: self.data.iter().map(|&x| f(x)).collect(),
        }
    }

    // ---------------------------------------------------------------- accessors

    /// The shape.
    #[inline]
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of axes.
    #[inline]
    pub fn ndim(&self) -> usize {
        self.shape.len()
    }

    /// Number of elements.
    #[inline]
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// Size of axis `ax`.
    ///
    /// # Panics
    /// If `ax` is out of range.
    #[track_caller]
    pub fn dim(&self, ax: usize) -> usize {
        assert!(
            ax < self.shape.len(),
            "Tensor::dim: axis {ax} out of range for shape {:?}",
            self.shape
        );
        self.shape[ax]
    }

    /// The row-major data.
    #[inline]
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The row-major data, mutable.
    #[inline]
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Consumes the tensor, returning its data.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// The single value of a one-element tensor.
    ///
    /// # Panics
    /// If the tensor has more than one element.
    #[track_caller]
    pub fn item(&self) -> f32 {
        assert_eq!(
            self.data.len(),
            1,
            "Tensor::item: tensor of shape {:?} is not a scalar",
            self.shape
        );
        self.data[0]
    }

    #[track_caller]
    fn flat_index(&self, idx: &[usize]) -> usize {
        assert_eq!(
            idx.len(),
            self.shape.len(),
            "Tensor index {idx:?} has the wrong rank for shape {:?}",
            self.shape
        );
        let mut f = 0;
        for (i, (&k, &n)) in idx.iter().zip(&self.shape).enumerate() {
            assert!(
                k < n,
                "Tensor index {idx:?} out of range for shape {:?} (axis {i})",
                self.shape
            );
            f = f * n + k;
        }
        f
    }

    /// The element at a multi-index.
    ///
    /// # Panics
    /// If the index has the wrong rank or is out of range.
    #[track_caller]
    pub fn at(&self, idx: &[usize]) -> f32 {
        self.data[self.flat_index(idx)]
    }

    /// Sets the element at a multi-index.
    ///
    /// # Panics
    /// If the index has the wrong rank or is out of range.
    #[track_caller]
    pub fn set(&mut self, idx: &[usize], v: f32) {
        let f = self.flat_index(idx);
        self.data[f] = v;
    }

    /// True if every element is finite.
    pub fn all_finite(&self) -> bool {
        // A branch-free fold per chunk vectorises; `all` tests and branches at every element.
        let finite = |c: &[f32]| c.iter().fold(true, |ok, x| ok & x.is_finite());
        if self.data.len() >= kernels::PAR_MIN_ELEMS {
            use rayon::prelude::*;
            self.data.par_chunks(kernels::CHUNK).all(finite)
        } else {
            finite(&self.data)
        }
    }

    /// Largest absolute value (0 for an empty tensor).
    pub fn abs_max(&self) -> f32 {
        self.data.iter().fold(0.0f32, |m, x| m.max(x.abs()))
    }

    // ---------------------------------------------------------------- shape ops (materialising)

    /// The same data with a new shape.
    ///
    /// # Panics
    /// If the element counts differ.
    #[track_caller]
    pub fn reshape(&self, shape: &[usize]) -> Tensor {
        self.clone().into_reshape(shape)
    }

    /// Like [`Tensor::reshape`] without copying.
    ///
    /// # Panics
    /// If the element counts differ.
    #[track_caller]
    pub fn into_reshape(mut self, shape: &[usize]) -> Tensor {
        assert_eq!(
            numel(shape),
            self.data.len(),
            "reshape: cannot reshape {:?} ({} elements) to {shape:?}",
            self.shape,
            self.data.len()
        );
        self.shape = shape.to_vec();
        self
    }

    /// Axes reordered: output axis `i` is input axis `perm[i]` (like `torch.permute`).
    ///
    /// # Panics
    /// If `perm` is not a permutation of `0..ndim`.
    #[track_caller]
    pub fn permute(&self, perm: &[usize]) -> Tensor {
        let n = self.ndim();
        let mut seen = vec![false; n];
        assert!(
            perm.len() == n
                && perm
                    .iter()
                    .all(|&p| p < n && !std::mem::replace(&mut seen[p], true)),
            "permute: {perm:?} is not a permutation of the axes of {:?}",
            self.shape
        );
        let in_str = strides(&self.shape);
        let out_shape: Vec<usize> = perm.iter().map(|&p| self.shape[p]).collect();
        let src_str: Vec<usize> = perm.iter().map(|&p| in_str[p]).collect();
        let total = self.numel();
        let mut out = Vec::with_capacity(total);
        if n == 0 {
            return self.clone();
        }
        // Walk the output in order, keeping the source offset incrementally; the innermost axis is
        // a strided copy.
        let inner = out_shape[n - 1];
        let inner_str = src_str[n - 1];
        let outer = total / inner.max(1);
        let mut idx = vec![0usize; n.saturating_sub(1)];
        let mut base = 0usize;
        for _ in 0..outer {
            for k in 0..inner {
                out.push(self.data[base + k * inner_str]);
            }
            for ax in (0..n - 1).rev() {
                idx[ax] += 1;
                base += src_str[ax];
                if idx[ax] < out_shape[ax] {
                    break;
                }
                base -= src_str[ax] * idx[ax];
                idx[ax] = 0;
            }
        }
        Tensor {
            shape: out_shape,
            data: out,
        }
    }

    /// Swaps two axes (materialising).
    ///
    /// # Panics
    /// If an axis is out of range.
    #[track_caller]
    pub fn transpose(&self, a: usize, b: usize) -> Tensor {
        let mut perm: Vec<usize> = (0..self.ndim()).collect();
        assert!(
            a < self.ndim() && b < self.ndim(),
            "transpose: axes ({a}, {b}) out of range for {:?}",
            self.shape
        );
        perm.swap(a, b);
        self.permute(&perm)
    }

    /// (outer, axis, inner) sizes around `axis`.
    #[track_caller]
    pub(crate) fn split_at_axis(shape: &[usize], axis: usize, op: &str) -> (usize, usize, usize) {
        assert!(
            axis < shape.len(),
            "{op}: axis {axis} out of range for shape {shape:?}"
        );
        (
            numel(&shape[..axis]),
            shape[axis],
            numel(&shape[axis + 1..]),
        )
    }

    /// Concatenation along `axis`.
    ///
    /// # Panics
    /// If `parts` is empty or the shapes differ off `axis`.
    #[track_caller]
    pub fn concat(parts: &[&Tensor], axis: usize) -> Tensor {
        assert!(!parts.is_empty(), "concat: no tensors");
        let first = parts[0].shape();
        for p in parts {
            assert!(
                p.ndim() == first.len()
                    && axis < first.len()
                    && p.shape()
                        .iter()
                        .zip(first)
                        .enumerate()
                        .all(|(i, (a, b))| i == axis || a == b),
                "concat: shapes {:?} do not match off axis {axis}",
                parts.iter().map(|p| p.shape().to_vec()).collect::<Vec<_>>()
            );
        }
        let (outer, _, inner) = Self::split_at_axis(first, axis, "concat");
        let total_axis: usize = parts.iter().map(|p| p.shape[axis]).sum();
        let mut out = Vec::with_capacity(outer * total_axis * inner);
        for o in 0..outer {
            for p in parts {
                let blk = p.shape[axis] * inner;
                out.extend_from_slice(&p.data[o * blk..(o + 1) * blk]);
            }
        }
        let mut shape = first.to_vec();
        shape[axis] = total_axis;
        Tensor { shape, data: out }
    }

    /// Elements `start..end` along `axis`.
    ///
    /// # Panics
    /// If the range is empty-reversed or beyond the axis.
    #[track_caller]
    pub fn slice(&self, axis: usize, start: usize, end: usize) -> Tensor {
        let (outer, n, inner) = Self::split_at_axis(&self.shape, axis, "slice");
        assert!(
            start <= end && end <= n,
            "slice: range {start}..{end} out of bounds for axis {axis} of {:?}",
            self.shape
        );
        let len = end - start;
        let mut out = Vec::with_capacity(outer * len * inner);
        for o in 0..outer {
            let b = (o * n + start) * inner;
            out.extend_from_slice(&self.data[b..b + len * inner]);
        }
        let mut shape = self.shape.clone();
        shape[axis] = len;
        Tensor { shape, data: out }
    }

    /// Splits along `axis` into pieces of the given sizes.
    ///
    /// # Panics
    /// If the sizes do not add up to the axis length.
    #[track_caller]
    pub fn split(&self, axis: usize, sizes: &[usize]) -> Vec<Tensor> {
        let n = Self::split_at_axis(&self.shape, axis, "split").1;
        assert_eq!(
            sizes.iter().sum::<usize>(),
            n,
            "split: sizes {sizes:?} do not add up to axis {axis} of {:?}",
            self.shape
        );
        let mut start = 0;
        sizes
            .iter()
            .map(|&s| {
                let t = self.slice(axis, start, start + s);
                start += s;
                t
            })
            .collect()
    }

    /// Selects `indices` along `axis` (like `torch.index_select`); indices may repeat.
    ///
    /// # Panics
    /// If an index is out of range.
    #[track_caller]
    pub fn index_select(&self, axis: usize, indices: &[usize]) -> Tensor {
        let (outer, n, inner) = Self::split_at_axis(&self.shape, axis, "index_select");
        let mut out = Vec::with_capacity(outer * indices.len() * inner);
        for o in 0..outer {
            for &i in indices {
                assert!(
                    i < n,
                    "index_select: index {i} out of range for axis {axis} of {:?}",
                    self.shape
                );
                let b = (o * n + i) * inner;
                out.extend_from_slice(&self.data[b..b + inner]);
            }
        }
        let mut shape = self.shape.clone();
        shape[axis] = indices.len();
        Tensor { shape, data: out }
    }

    /// This tensor broadcast (materialised) to `shape`.
    ///
    /// # Panics
    /// If the shapes are not broadcast-compatible in that direction.
    #[track_caller]
    pub fn broadcast_to(&self, shape: &[usize]) -> Tensor {
        let bs = broadcast_shape(&self.shape, shape);
        assert!(
            bs.as_deref() == Some(shape),
            "broadcast_to: cannot broadcast {:?} to {shape:?}",
            self.shape
        );
        if self.shape == shape {
            return self.clone();
        }
        let map = broadcast_index_map(&self.shape, shape);
        Tensor {
            shape: shape.to_vec(),
            data: map.iter().map(|&i| self.data[i]).collect(),
        }
    }

    /// Sums a tensor of a broadcast shape back down to `shape` (the adjoint of
    /// [`Tensor::broadcast_to`]).
    ///
    /// # Panics
    /// If `shape` does not broadcast to this tensor's shape.
    #[track_caller]
    pub fn sum_to_shape(&self, shape: &[usize]) -> Tensor {
        let mut out = Tensor::zeros(shape);
        self.sum_to_shape_into(&mut out);
        out
    }

    /// Adds this (broadcast-shaped) tensor, summed down to `dst`'s shape, into `dst`.
    ///
    /// # Panics
    /// If `dst`'s shape does not broadcast to this tensor's shape.
    #[track_caller]
    pub fn sum_to_shape_into(&self, dst: &mut Tensor) {
        let bs = broadcast_shape(&dst.shape, &self.shape);
        assert!(
            bs.as_deref() == Some(&self.shape[..]),
            "sum_to_shape: {:?} does not broadcast to {:?}",
            dst.shape,
            self.shape
        );
        if dst.shape == self.shape {
            kernels::elementwise::add_assign(&mut dst.data, &self.data);
            return;
        }
        let map = broadcast_index_map(&dst.shape, &self.shape);
        for (g, &i) in self.data.iter().zip(&map) {
            dst.data[i] += g;
        }
    }

    /// `self += other` elementwise (same shape).
    ///
    /// # Panics
    /// If the shapes differ.
    #[track_caller]
    pub fn add_assign(&mut self, other: &Tensor) {
        assert_eq!(
            self.shape, other.shape,
            "add_assign: shapes {:?} and {:?} differ",
            self.shape, other.shape
        );
        kernels::elementwise::add_assign(&mut self.data, &other.data);
    }

    /// Largest absolute elementwise difference to `other` (same shape).
    ///
    /// # Panics
    /// If the shapes differ.
    #[track_caller]
    pub fn max_abs_diff(&self, other: &Tensor) -> f32 {
        assert_eq!(
            self.shape, other.shape,
            "max_abs_diff: shapes {:?} and {:?} differ",
            self.shape, other.shape
        );
        self.data
            .iter()
            .zip(&other.data)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(shape: &[usize]) -> Tensor {
        Tensor::from_vec(shape, (0..numel(shape)).map(|i| i as f32).collect())
    }

    #[test]
    fn broadcasting_rules() {
        assert_eq!(broadcast_shape(&[2, 3, 4], &[3, 1]), Some(vec![2, 3, 4]));
        assert_eq!(broadcast_shape(&[1], &[5]), Some(vec![5]));
        assert_eq!(broadcast_shape(&[], &[2, 2]), Some(vec![2, 2]));
        assert_eq!(broadcast_shape(&[2, 3], &[4]), None);
        let a = t(&[3, 1]);
        let b = a.broadcast_to(&[2, 3, 4]);
        assert_eq!(b.at(&[1, 2, 3]), 2.0);
        assert_eq!(b.sum_to_shape(&[3, 1]).data(), &[0.0, 8.0, 16.0]);
    }

    #[test]
    fn permute_matches_index_formula() {
        let a = t(&[2, 3, 4]);
        let p = a.permute(&[2, 0, 1]);
        assert_eq!(p.shape(), &[4, 2, 3]);
        for i in 0..2 {
            for j in 0..3 {
                for k in 0..4 {
                    assert_eq!(p.at(&[k, i, j]), a.at(&[i, j, k]));
                }
            }
        }
        assert_eq!(a.transpose(0, 2).permute(&[2, 1, 0]), a);
    }

    #[test]
    fn concat_slice_split_roundtrip() {
        let a = t(&[2, 5, 3]);
        let parts = a.split(1, &[2, 3]);
        assert_eq!(parts[1], a.slice(1, 2, 5));
        let back = Tensor::concat(&[&parts[0], &parts[1]], 1);
        assert_eq!(back, a);
        let s = a.index_select(1, &[4, 0, 4]);
        assert_eq!(s.shape(), &[2, 3, 3]);
        assert_eq!(s.at(&[1, 2, 1]), a.at(&[1, 4, 1]));
    }

    #[test]
    #[should_panic(expected = "reshape: cannot reshape [2, 3]")]
    fn reshape_misuse_names_shapes() {
        t(&[2, 3]).reshape(&[4]);
    }
}
