//! Matrix multiplication on row-major slices through `faer`.
//!
//! `gemm` computes `C (+)= alpha · op(A) · op(B)` where `op` optionally transposes; operands are
//! plain row-major buffers, so a transpose is just a different view (no copy).
//!
//! Every faer product of the crate that may run in parallel goes through [`matmul`], which keeps
//! the result independent of the thread count: faer's general products split only the output
//! among threads (each element is reduced in the same order whatever the split), but its
//! matrix–vector path (`m == 1` or `n == 1`, column-major matrix) splits the *reduction* into one
//! partial sum per thread. [`matmul`] cuts such products into blocks of at most [`VEC_BLOCK`]
//! outputs — the same blocks at any thread count — and runs each block sequentially.

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

/// Products smaller than this many multiply-adds run on one thread (rayon's start-up costs more).
pub(crate) const PAR_MIN_MACS: usize = 1 << 18;

/// Outputs per block of a matrix–vector product in [`matmul`]. A constant, never derived from the
/// thread count, so the blocks (and the sums inside them) are the same on any machine.
pub const VEC_BLOCK: usize = 4096;

/// `dst (+)= alpha · a · b` (faer views, any strides) with a result that does not depend on the
/// thread count: products of fewer than `PAR_MIN_MACS` multiply-adds, or on one thread, run on
/// the calling thread; matrix–vector products run as fixed blocks of [`VEC_BLOCK`] outputs, in
/// parallel over the blocks; other shapes use faer's own parallelism (which splits only the
/// output). `beta` chooses between overwriting and accumulating.
///
/// # Panics
/// If the shapes do not chain (faer's check).
#[track_caller]
pub(crate) fn matmul(
    dst: MatMut<'_, f32>,
    beta: Accum,
    a: MatRef<'_, f32>,
    b: MatRef<'_, f32>,
    alpha: f32,
) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), a.ncols());
    let parallel = m * n * k >= PAR_MIN_MACS && rayon::current_num_threads() > 1;
    if m == 1 && n > 1 {
        // The row case is the column case transposed: dstᵀ = bᵀ·aᵀ.
        return matmul(
            dst.transpose_mut(),
            beta,
            b.transpose(),
            a.transpose(),
            alpha,
        );
    }
    if n == 1 && m > 1 {
        let mut blocks = Vec::with_capacity(m.div_ceil(VEC_BLOCK));
        let (mut dst, mut a) = (dst, a);
        while dst.nrows() > VEC_BLOCK {
            let (d0, d1) = dst.split_at_row_mut(VEC_BLOCK);
            let (a0, a1) = a.split_at_row(VEC_BLOCK);
            blocks.push((d0, a0));
            (dst, a) = (d1, a1);
        }
        blocks.push((dst, a));
        let one = |(d, a): (MatMut<'_, f32>, MatRef<'_, f32>)| {
            faer::linalg::matmul::matmul(d, beta, a, b, alpha, Par::Seq)
        };
        if parallel && blocks.len() > 1 {
            blocks.into_par_iter().for_each(one);
        } else {
            blocks.into_iter().for_each(one);
        }
        return;
    }
    let par = if parallel && m > 1 && n > 1 {
        Par::rayon(rayon::current_num_threads())
    } else {
        Par::Seq
    };
    faer::linalg::matmul::matmul(dst, beta, a, b, alpha, par);
}

/// A row-major matrix operand: `data` holds `rows × cols` (before the optional transpose).
#[derive(Clone, Copy)]
pub struct Operand<'a> {
    /// Row-major storage.
    pub data: &'a [f32],
    /// Stored rows.
    pub rows: usize,
    /// Stored columns.
    pub cols: usize,
    /// Use the transpose of the stored matrix.
    pub trans: bool,
}

impl<'a> Operand<'a> {
    /// The stored matrix as is.
    pub fn n(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Operand {
            data,
            rows,
            cols,
            trans: false,
        }
    }
    /// The transpose of the stored matrix.
    pub fn t(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Operand {
            data,
            rows,
            cols,
            trans: true,
        }
    }
    fn view(&self) -> MatRef<'a, f32> {
        let m = MatRef::from_row_major_slice(self.data, self.rows, self.cols);
        if self.trans { m.transpose() } else { m }
    }
    fn shape(&self) -> (usize, usize) {
        if self.trans {
            (self.cols, self.rows)
        } else {
            (self.rows, self.cols)
        }
    }
}

/// `c (+)= alpha · a · b`, with `c` row-major `m × n`. `accumulate = false` overwrites `c`.
///
/// # Panics
/// If the operand shapes do not chain or a buffer has the wrong length.
#[track_caller]
pub fn gemm(
    c: &mut [f32],
    m: usize,
    n: usize,
    a: Operand,
    b: Operand,
    alpha: f32,
    accumulate: bool,
) {
    let (am, ak) = a.shape();
    let (bk, bn) = b.shape();
    assert!(
        am == m
            && bn == n
            && ak == bk
            && a.data.len() == a.rows * a.cols
            && b.data.len() == b.rows * b.cols,
        "gemm: cannot multiply {am}×{ak} by {bk}×{bn} into {m}×{n}"
    );
    assert_eq!(
        c.len(),
        m * n,
        "gemm: output buffer has {} elements, expected {m}×{n}",
        c.len()
    );
    if m == 0 || n == 0 {
        return;
    }
    if ak == 0 {
        if !accumulate {
            c.fill(0.0);
        }
        return;
    }
    let dst = MatMut::from_row_major_slice_mut(c, m, n);
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    matmul(dst, beta, a.view(), b.view(), alpha);
}

/// The naive triple loop (the test oracle for [`gemm`]), generic over the float type.
pub fn gemm_reference<F: num_traits::Float>(
    a: &[F],
    b: &[F],
    m: usize,
    k: usize,
    n: usize,
) -> Vec<F> {
    let mut c = vec![F::zero(); m * n];
    for i in 0..m {
        for p in 0..k {
            let av = a[i * k + p];
            for j in 0..n {
                c[i * n + j] = c[i * n + j] + av * b[p * n + j];
            }
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_matches_reference_with_transposes() {
        let (m, k, n) = (17, 9, 33);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 13) as f32 - 6.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 11) as f32 - 5.0).collect();
        let want = gemm_reference(&a, &b, m, k, n);
        let mut c = vec![1.0; m * n];
        gemm(
            &mut c,
            m,
            n,
            Operand::n(&a, m, k),
            Operand::n(&b, k, n),
            1.0,
            false,
        );
        assert_eq!(c, want);
        // (Aᵀ)ᵀ B with A stored transposed
        let at: Vec<f32> = (0..k * m).map(|i| a[(i % m) * k + i / m]).collect();
        let mut c2 = vec![0.0; m * n];
        gemm(
            &mut c2,
            m,
            n,
            Operand::t(&at, k, m),
            Operand::n(&b, k, n),
            1.0,
            true,
        );
        assert_eq!(c2, want);
    }

    /// `c = a·b` (row-major `m×k` by `k×n`) through [`gemm`] on a pool of `threads` threads.
    fn product_on(threads: usize, a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut c = vec![0.5f32; m * n];
            gemm(
                &mut c,
                m,
                n,
                Operand::n(a, m, k),
                Operand::n(b, k, n),
                1.0,
                true,
            );
            c
        })
    }

    #[test]
    fn gemm_gives_the_same_bits_on_one_and_two_threads() {
        // Matrix–vector shapes (where faer splits the reduction per thread), a long reduction
        // (k > faer's 512-deep panels) and ordinary conv-sized products.
        let shapes = [
            (1, 20_000, 40),
            (20_000, 1, 40),
            (300, 1, 900),
            (1, 1, 70_000),
            (64, 3000, 600),
            (5000, 16, 36),
            (33, 257, 1100),
        ];
        for (m, n, k) in shapes {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i as u64 * 2_654_435_761) % 1000) as f32 / 999.0 - 0.5)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i as u64 * 40_503 + 17) % 997) as f32 / 996.0 - 0.5)
                .collect();
            let one = product_on(1, &a, &b, m, k, n);
            let two = product_on(2, &a, &b, m, k, n);
            let same = one
                .iter()
                .zip(&two)
                .all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same, "gemm {m}×{k}·{k}×{n} differs between 1 and 2 threads");
        }
    }
}
