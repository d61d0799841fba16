//! Matrix products through faer: `matmul` (2-D) and `bmm` (batched 3-D), each with optional
//! transposes of either operand (no copy: a transpose is a different view of the row-major data).
//!
//! Forward `C = op(A)·op(B)`. VJP: `d op(A) = G·op(B)ᵀ`, `d op(B) = op(A)ᵀ·G`, transposed back to
//! the stored layout when the operand was transposed; the products accumulate straight into the
//! engine's gradient buffers (`beta = 1`). PyTorch: `a @ b`, `torch.bmm`, with `.mT` for the flags.

use num_traits::Float;
use rayon::prelude::*;

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::gemm::{Operand, gemm, gemm_reference};

/// `op(A)·op(B)` on 2-D tensors, or on 3-D tensors batch by batch (`bmm`).
pub struct Matmul {
    /// Use Aᵀ.
    pub ta: bool,
    /// Use Bᵀ.
    pub tb: bool,
    /// Batched (3-D) form.
    pub batched: bool,
}

struct Dims {
    batch: usize,
    ar: usize,
    ac: usize,
    br: usize,
    bc: usize,
    m: usize,
    n: usize,
}

impl Matmul {
    #[track_caller]
    fn dims(&self, a: &[usize], b: &[usize]) -> Dims {
        let name = self.name();
        let rank = if self.batched { 3 } else { 2 };
        assert!(
            a.len() == rank && b.len() == rank,
            "{name}: expected {rank}-D operands, got {a:?} and {b:?}"
        );
        let (batch, a2, b2) = if self.batched {
            assert_eq!(a[0], b[0], "{name}: batch sizes differ in {a:?} and {b:?}");
            (a[0], &a[1..], &b[1..])
        } else {
            (1, a, b)
        };
        let (m, ka) = if self.ta {
            (a2[1], a2[0])
        } else {
            (a2[0], a2[1])
        };
        let (kb, n) = if self.tb {
            (b2[1], b2[0])
        } else {
            (b2[0], b2[1])
        };
        assert_eq!(
            ka,
            kb,
            "{name}: inner sizes differ: {a:?}{} · {b:?}{}",
            if self.ta { "ᵀ" } else { "" },
            if self.tb { "ᵀ" } else { "" }
        );
        Dims {
            batch,
            ar: a2[0],
            ac: a2[1],
            br: b2[0],
            bc: b2[1],
            m,
            n,
        }
    }
}

fn operand(data: &[f32], rows: usize, cols: usize, trans: bool) -> Operand<'_> {
    if trans {
        Operand::t(data, rows, cols)
    } else {
        Operand::n(data, rows, cols)
    }
}

impl Op for Matmul {
    fn name(&self) -> &'static str {
        if self.batched { "bmm" } else { "matmul" }
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let d = self.dims(x[0].shape(), x[1].shape());
        let (sa, sb, sc) = (d.ar * d.ac, d.br * d.bc, d.m * d.n);
        let mut out = vec![0.0f32; d.batch * sc];
        let (ad, bd) = (x[0].data(), x[1].data());
        let run = |(i, c): (usize, &mut [f32])| {
            let a = operand(&ad[i * sa..(i + 1) * sa], d.ar, d.ac, self.ta);
            let b = operand(&bd[i * sb..(i + 1) * sb], d.br, d.bc, self.tb);
            gemm(c, d.m, d.n, a, b, 1.0, false);
        };
        if d.batch > 1 && sc > 0 && rayon::current_num_threads() > 1 && d.m * d.n * d.ac < 1 << 20 {
            out.par_chunks_mut(sc.max(1)).enumerate().for_each(run);
        } else {
            out.chunks_mut(sc.max(1)).enumerate().for_each(run);
        }
        let shape = if self.batched {
            vec![d.batch, d.m, d.n]
        } else {
            vec![d.m, d.n]
        };
        Tensor::from_vec(&shape, out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let d = self.dims(x[0].shape(), x[1].shape());
        let (sa, sb, sc) = (d.ar * d.ac, d.br * d.bc, d.m * d.n);
        let (ad, bd, gd) = (x[0].data(), x[1].data(), g.data());
        let (da, db) = dx.split_at_mut(1);
        if let Some(da) = da[0].as_deref_mut() {
            for i in 0..d.batch {
                let gi = &gd[i * sc..(i + 1) * sc];
                let bi = &bd[i * sb..(i + 1) * sb];
                let dst = &mut da.data_mut()[i * sa..(i + 1) * sa];
                // op(B)ᵀ as a view of the stored B.
                let bt = operand(bi, d.br, d.bc, !self.tb);
                if self.ta {
                    // dA (k×m) = op(B)·Gᵀ
                    gemm(
                        dst,
                        d.ar,
                        d.ac,
                        operand(bi, d.br, d.bc, self.tb),
                        Operand::t(gi, d.m, d.n),
                        1.0,
                        true,
                    );
                } else {
                    gemm(dst, d.ar, d.ac, Operand::n(gi, d.m, d.n), bt, 1.0, true);
                }
            }
        }
        if let Some(db) = db[0].as_deref_mut() {
            for i in 0..d.batch {
                let gi = &gd[i * sc..(i + 1) * sc];
                let ai = &ad[i * sa..(i + 1) * sa];
                let dst = &mut db.data_mut()[i * sb..(i + 1) * sb];
                if self.tb {
                    // dB (n×k) = Gᵀ·op(A)
                    gemm(
                        dst,
                        d.br,
                        d.bc,
                        Operand::t(gi, d.m, d.n),
                        operand(ai, d.ar, d.ac, self.ta),
                        1.0,
                        true,
                    );
                } else {
                    gemm(
                        dst,
                        d.br,
                        d.bc,
                        operand(ai, d.ar, d.ac, !self.ta),
                        Operand::n(gi, d.m, d.n),
                        1.0,
                        true,
                    );
                }
            }
        }
    }
}

/// Reference `op(A)·op(B)` for one 2-D pair stored row-major, generic over the float type.
pub fn matmul_reference<F: Float>(
    a: &[F],
    ash: (usize, usize),
    b: &[F],
    bsh: (usize, usize),
    ta: bool,
    tb: bool,
) -> Vec<F> {
    let t = |x: &[F], (r, c): (usize, usize)| -> Vec<F> {
        (0..r * c).map(|i| x[(i % r) * c + i / r]).collect()
    };
    let (a, (m, k)) = if ta {
        (t(a, ash), (ash.1, ash.0))
    } else {
        (a.to_vec(), ash)
    };
    let (b, n) = if tb {
        (t(b, bsh), bsh.0)
    } else {
        (b.to_vec(), bsh.1)
    };
    gemm_reference(&a, &b, m, k, n)
}
