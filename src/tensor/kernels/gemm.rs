//! Matrix multiplication on row-major slices through `faer`.
//!
//! `gemm` computes `C (+)= alpha · op(A) · op(B)` where `op` optionally transposes; operands are
//! plain row-major buffers, so a transpose is just a different view (no copy).

use faer::{Accum, MatMut, MatRef, Par};

/// Products smaller than this many multiply-adds run on one thread (rayon's start-up costs more).
const PAR_MIN_MACS: usize = 1 << 18;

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
    let par = if m * n * ak < PAR_MIN_MACS || rayon::current_num_threads() == 1 {
        Par::Seq
    } else {
        Par::rayon(rayon::current_num_threads())
    };
    let dst = MatMut::from_row_major_slice_mut(c, m, n);
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    faer::linalg::matmul::matmul(dst, beta, a.view(), b.view(), alpha, par);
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
}
