//! The **Shifted** algorithm: implicit GEMM through faer on shifted views of the zero-padded
//! input (stride 1 only; see the [module docs](super)).

use faer::{MatMut, MatRef, Par};
use rayon::prelude::*;

use super::geom::Geom;
use super::shared::{Accum, Threads};
use crate::tensor::kernels::gemm::matmul;

/// A strided read-only matrix view into a slice.
#[derive(Clone, Copy)]
struct View<'a> {
    data: &'a [f32],
    off: usize,
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    #[track_caller]
    fn mat(&self) -> MatRef<'a, f32> {
        if self.rows > 0 && self.cols > 0 {
            let last = self.off + (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            assert!(last < self.data.len(), "conv view out of bounds");
        }
        // SAFETY: every addressed element is inside `data` (checked above), which outlives 'a.
        unsafe {
            MatRef::from_raw_parts(
                self.data.as_ptr().add(self.off),
                self.rows,
                self.cols,
                self.rs as isize,
                self.cs as isize,
            )
        }
    }
    fn t(self) -> View<'a> {
        View {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }
}

/// `dst[off + i·rs + j] (+)= (a·b)[i, j]`, with rows of `dst` not overlapping (`rs ≥ n`):
/// [`Threads::Any`] through [`matmul`] (the same result at any thread count),
/// [`Threads::One`] on the calling thread (inside a parallel loop of the caller's).
#[track_caller]
fn gemm_view(
    dst: &mut [f32],
    off: usize,
    rs: usize,
    a: View,
    b: View,
    accum: Accum,
    threads: Threads,
) {
    let (m, n) = (a.rows, b.cols);
    assert!(
        a.cols == b.rows && rs >= n && (m == 0 || n == 0 || off + (m - 1) * rs + n <= dst.len()),
        "conv gemm_view: bad shapes"
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the m×n view with row stride rs ≥ n has distinct elements, all inside `dst`
    // (checked above), and `dst` is borrowed mutably for the call.
    let c = unsafe { MatMut::from_raw_parts_mut(dst.as_mut_ptr().add(off), m, n, rs as isize, 1) };
    let beta = match accum {
        Accum::Add => faer::Accum::Add,
        Accum::Replace => faer::Accum::Replace,
    };
    match threads {
        Threads::Any => matmul(c, beta, a.mat(), b.mat(), 1.0),
        Threads::One => faer::linalg::matmul::matmul(c, beta, a.mat(), b.mat(), 1.0, Par::Seq),
    }
}

/// Layout of the padded input of the shifted algorithm.
struct Padded {
    wp: usize,
    /// Channel stride: `hp·wp` plus slack for the largest shift.
    cs: usize,
    /// Output-grid length `OH·wp`.
    q: usize,
}

impl Padded {
    fn new(g: &Geom) -> Padded {
        let (hp, wp) = (g.h + 2 * g.pad.0, g.w + 2 * g.pad.1);
        Padded {
            wp,
            cs: hp * wp + (g.kw - 1) * g.dil.1,
            q: g.oh * wp,
        }
    }
    fn shift(&self, g: &Geom, ky: usize, kx: usize) -> usize {
        ky * g.dil.0 * self.wp + kx * g.dil.1
    }
    /// Copies one image `[c, h, w]` into the zeroed padded buffer (padding stays zero).
    fn fill(&self, g: &Geom, x: &[f32], xp: &mut [f32]) {
        let f = |(c, dst): (usize, &mut [f32])| {
            for y in 0..g.h {
                let d = (y + g.pad.0) * self.wp + g.pad.1;
                dst[d..d + g.w].copy_from_slice(&x[(c * g.h + y) * g.w..][..g.w]);
            }
        };
        if xp.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            xp.par_chunks_mut(self.cs).enumerate().for_each(f);
        } else {
            xp.chunks_mut(self.cs).enumerate().for_each(f);
        }
    }
}

pub(super) fn forward(g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let pd = Padded::new(g);
    let (p, kk) = (g.out_plane(), g.kh * g.kw);
    let mut out = vec![0.0f32; g.n * g.o * p];
    let mut xp = vec![0.0f32; g.c * pd.cs];
    let mut ybig = vec![0.0f32; g.o * pd.q];
    for b in 0..g.n {
        pd.fill(
            g,
            &x[b * g.c * g.in_plane()..][..g.c * g.in_plane()],
            &mut xp,
        );
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let tap = ky * g.kw + kx;
                let a = View {
                    data: wt,
                    off: tap,
                    rows: g.o,
                    cols: g.c,
                    rs: g.c * kk,
                    cs: kk,
                };
                let bm = View {
                    data: &xp,
                    off: pd.shift(g, ky, kx),
                    rows: g.c,
                    cols: pd.q,
                    rs: pd.cs,
                    cs: 1,
                };
                gemm_view(
                    &mut ybig,
                    0,
                    pd.q,
                    a,
                    bm,
                    Accum::after_first(tap),
                    Threads::Any,
                );
            }
        }
        let ob = &mut out[b * g.o * p..(b + 1) * g.o * p];
        let crop = |(o, dst): (usize, &mut [f32])| {
            let bv = bias.map_or(0.0, |bb| bb[o]);
            for y in 0..g.oh {
                let src = &ybig[o * pd.q + y * pd.wp..][..g.ow];
                for (d, &s) in dst[y * g.ow..(y + 1) * g.ow].iter_mut().zip(src) {
                    *d = s + bv;
                }
            }
        };
        if ob.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            ob.par_chunks_mut(p).enumerate().for_each(crop);
        } else {
            ob.chunks_mut(p).enumerate().for_each(crop);
        }
    }
    out
}

/// The cotangent of one image on the padded-width grid (`o × q`, zero in the garbage columns).
fn grad_grid(g: &Geom, pd: &Padded, gb: &[f32], gbig: &mut [f32]) {
    let p = g.out_plane();
    let f = |(o, dst): (usize, &mut [f32])| {
        for y in 0..g.oh {
            dst[y * pd.wp..y * pd.wp + g.ow].copy_from_slice(&gb[o * p + y * g.ow..][..g.ow]);
        }
    };
    if gbig.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
        gbig.par_chunks_mut(pd.q).enumerate().for_each(f);
    } else {
        gbig.chunks_mut(pd.q).enumerate().for_each(f);
    }
}

pub(super) fn backward_input(g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    let pd = Padded::new(g);
    let (p, kk) = (g.out_plane(), g.kh * g.kw);
    let mut gbig = vec![0.0f32; g.o * pd.q];
    let mut dxp = vec![0.0f32; g.c * pd.cs];
    for b in 0..g.n {
        grad_grid(g, &pd, &gy[b * g.o * p..][..g.o * p], &mut gbig);
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let tap = ky * g.kw + kx;
                // W_tapᵀ: c × o.
                let a = View {
                    data: wt,
                    off: tap,
                    rows: g.c,
                    cols: g.o,
                    rs: kk,
                    cs: g.c * kk,
                };
                let bm = View {
                    data: &gbig,
                    off: 0,
                    rows: g.o,
                    cols: pd.q,
                    rs: pd.q,
                    cs: 1,
                };
                gemm_view(
                    &mut dxp,
                    pd.shift(g, ky, kx),
                    pd.cs,
                    a,
                    bm,
                    Accum::Add,
                    Threads::Any,
                );
            }
        }
        let db = &mut dx[b * g.c * g.in_plane()..][..g.c * g.in_plane()];
        let crop = |(c, dst): (usize, &mut [f32])| {
            for y in 0..g.h {
                let src = &dxp[c * pd.cs + (y + g.pad.0) * pd.wp + g.pad.1..][..g.w];
                for (d, &s) in dst[y * g.w..(y + 1) * g.w].iter_mut().zip(src) {
                    *d += s;
                }
            }
        };
        if db.len() >= 1 << 16 && rayon::current_num_threads() > 1 {
            db.par_chunks_mut(g.in_plane()).enumerate().for_each(crop);
        } else {
            db.chunks_mut(g.in_plane()).enumerate().for_each(crop);
        }
        if b + 1 < g.n {
            dxp.fill(0.0);
        }
    }
}

pub(super) fn backward_weight(g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    let pd = Padded::new(g);
    let (p, kk) = (g.out_plane(), g.kh * g.kw);
    let mut gbig = vec![0.0f32; g.o * pd.q];
    let mut xp = vec![0.0f32; g.c * pd.cs];
    // Tap-major accumulator [tap][o][c], added into dw once at the end.
    let mut acc = vec![0.0f32; kk * g.o * g.c];
    for b in 0..g.n {
        grad_grid(g, &pd, &gy[b * g.o * p..][..g.o * p], &mut gbig);
        pd.fill(
            g,
            &x[b * g.c * g.in_plane()..][..g.c * g.in_plane()],
            &mut xp,
        );
        // One sequential GEMM per tap, the taps in parallel: faer's own parallelism splits only
        // the small O×C output of these long reductions, which made 2 threads slower than one
        // (64→64 at 96×320: 140 vs 62 ms). Each tap's sum is the same at any thread count.
        let (gbig, xp) = (&gbig, &xp);
        let tap_gemm = |(tap, dst): (usize, &mut [f32])| {
            let a = View {
                data: gbig,
                off: 0,
                rows: g.o,
                cols: pd.q,
                rs: pd.q,
                cs: 1,
            };
            let xs = View {
                data: xp,
                off: pd.shift(g, tap / g.kw, tap % g.kw),
                rows: g.c,
                cols: pd.q,
                rs: pd.cs,
                cs: 1,
            };
            gemm_view(dst, 0, g.c, a, xs.t(), Accum::after_first(b), Threads::One);
        };
        let per_tap = (g.o * g.c).max(1);
        if kk > 1 && rayon::current_num_threads() > 1 {
            acc.par_chunks_mut(per_tap).enumerate().for_each(tap_gemm);
        } else {
            acc.chunks_mut(per_tap).enumerate().for_each(tap_gemm);
        }
    }
    for o in 0..g.o {
        for c in 0..g.c {
            for tap in 0..kk {
                dw[(o * g.c + c) * kk + tap] += acc[(tap * g.o + o) * g.c + c];
            }
        }
    }
}
