//! Bilinear `grid_sample` (PyTorch `F.grid_sample(mode="bilinear")` semantics), forward and
//! backward, on raw NCHW slices.
//!
//! Coordinate rules (those of PyTorch's vectorised CPU kernel, which produced the parity vectors):
//!
//! * unnormalise: `align_corners = true`: `x = (g + 1)·((W − 1)/2)`; `false`: `x = (g + 1)·(W/2) − 0.5`;
//! * `Padding::Border`: `x` is clamped to `[0, W − 1]` first, and a NaN coordinate becomes 0; the
//!   gradient multiplier is 0 where the clamp is active *including the bounds themselves*
//!   (`x ≤ 0` or `x ≥ W − 1`), as in PyTorch;
//! * `Padding::Zeros`: every tap outside the image reads 0. A NaN or infinite coordinate gives NaN
//!   (the weights are NaN and `0·NaN = NaN`), exactly like PyTorch on the CPU; a huge finite one
//!   gives 0.
//! * value `= v_nw·nw + v_ne·ne + v_sw·sw + v_se·se` with `nw = (1 − dy)(1 − dx)`, … in this order.
//!
//! Work is done in blocks of [`BLOCK`] output pixels: a vectorisable pass computes the four tap
//! offsets, weights and validity of every pixel of the block, then a gather pass loops over the
//! channels. Both are compiled per instruction set ([`multiversion!`](super::simd)); the results
//! are bit-identical for every ISA (no FMA contraction) and thread count (no reduction depends on
//! the split: the image gradient is accumulated in a fixed number of pixel ranges, [`SPLITS`],
//! chosen from the problem size only).
//!
//! Backward to a NaN coordinate under `Border` (undefined behaviour in PyTorch's kernel) is
//! defined here as the forward treats it: the coordinate is clamped to 0 with multiplier 0.

use rayon::prelude::*;

use super::simd::{Isa, isa, multiversion};

/// How samples outside the input are treated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// `padding_mode="zeros"`: taps outside the image read 0.
    Zeros,
    /// `padding_mode="border"`: coordinates are clamped into the image.
    Border,
}

/// Output pixels per block of the tap computation.
pub const BLOCK: usize = 64;

/// Output pixels per image above which the image gradient is accumulated in two independent
/// pixel ranges (second one into a private buffer) so two threads can share the work.
pub const SPLIT_MIN: usize = 1 << 14;

/// Number of pixel ranges the image gradient is accumulated in (fixed by size, never by the
/// number of threads, so results do not depend on it).
pub const SPLITS: usize = 2;

/// Sizes of one `grid_sample` call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Batch.
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// Input height.
    pub hi: usize,
    /// Input width.
    pub wi: usize,
    /// Output height (grid rows).
    pub ho: usize,
    /// Output width (grid columns).
    pub wo: usize,
}

/// Per-axis coordinate transform.
#[derive(Clone, Copy)]
struct Axis {
    scale: f32,
    shift: f32,
    max: f32,
    size: f32,
    border: bool,
}

impl Axis {
    fn new(size: usize, align_corners: bool, padding: Padding) -> Axis {
        let (scale, shift) = if align_corners {
            ((size as f32 - 1.0) / 2.0, 0.0)
        } else {
            (size as f32 / 2.0, 0.5)
        };
        Axis {
            scale,
            shift,
            max: size as f32 - 1.0,
            size: size as f32,
            border: padding == Padding::Border,
        }
    }

    /// Source coordinate and `d coordinate / d grid` (branch-free so the loop vectorises).
    #[inline(always)]
    fn apply<const BORDER: bool>(&self, g: f32) -> (f32, f32) {
        let x = (g + 1.0) * self.scale - self.shift;
        if BORDER {
            // `f32::max` returns the other operand for NaN: NaN is clamped to 0 (as PyTorch).
            let inside = (x > 0.0) & (x < self.max);
            (
                x.max(0.0).min(self.max),
                if inside { self.scale } else { 0.0 },
            )
        } else {
            (x, self.scale)
        }
    }
}

/// Tap data of one block of output pixels.
struct Taps {
    /// Offsets of nw, ne, sw, se within one input plane (0 where invalid).
    off: [[u32; BLOCK]; 4],
    /// Validity of each tap (1.0 / 0.0).
    ok: [[f32; BLOCK]; 4],
    /// Weights nw, ne, sw, se.
    w: [[f32; BLOCK]; 4],
    /// Distances n (= dy), s (= 1 − dy), w (= dx), e (= 1 − dx), for the grid gradient.
    d: [[f32; BLOCK]; 4],
    /// Gradient multipliers (x, y).
    mult: [[f32; BLOCK]; 2],
}

impl Taps {
    fn new() -> Box<Taps> {
        Box::new(Taps {
            off: [[0; BLOCK]; 4],
            ok: [[0.0; BLOCK]; 4],
            w: [[0.0; BLOCK]; 4],
            d: [[0.0; BLOCK]; 4],
            mult: [[0.0; BLOCK]; 2],
        })
    }
}

#[derive(Clone, Copy)]
struct Geo {
    ax: Axis,
    ay: Axis,
    wi: usize,
}

#[inline(always)]
fn taps_loop<const BORDER: bool>(geo: &Geo, grid: &[f32], t: &mut Taps) {
    let len = (grid.len() / 2).min(BLOCK);
    let (wf, hf) = (geo.ax.size, geo.ay.size);
    let (wi, hi) = (geo.wi as i32, geo.ay.size as i32);
    for p in 0..len {
        let (x, mx) = geo.ax.apply::<BORDER>(grid[2 * p]);
        let (y, my) = geo.ay.apply::<BORDER>(grid[2 * p + 1]);
        let xw = x.floor();
        let yn = y.floor();
        let w = x - xw;
        let e = 1.0 - w;
        let n = y - yn;
        let s = 1.0 - n;
        t.w[0][p] = s * e;
        t.w[1][p] = s * w;
        t.w[2][p] = n * e;
        t.w[3][p] = n * w;
        t.d[0][p] = n;
        t.d[1][p] = s;
        t.d[2][p] = w;
        t.d[3][p] = e;
        t.mult[0][p] = mx;
        t.mult[1][p] = my;
        // Clamp into [−2, size] before converting (NaN → −2): exact small integers whose
        // validity is then an integer range test (both taps stay outside when the cell is
        // entirely left of / right of the image); huge values never overflow.
        let (xc, yc) = (xw.max(-2.0).min(wf), yn.max(-2.0).min(hf));
        // SAFETY: `xc`, `yc` are finite integers in [−2, size] (`max` maps NaN to −2), so the
        // conversion is exact and in range; the unchecked form lets the loop vectorise.
        let (x0, y0) = unsafe { (xc.to_int_unchecked::<i32>(), yc.to_int_unchecked::<i32>()) };
        let (x1, y1) = (x0 + 1, y0 + 1);
        let vx0 = (x0 >= 0) & (x0 < wi);
        let vx1 = (x1 >= 0) & (x1 < wi);
        let vy0 = (y0 >= 0) & (y0 < hi);
        let vy1 = (y1 >= 0) & (y1 < hi);
        let oks = [vx0 & vy0, vx1 & vy0, vx0 & vy1, vx1 & vy1];
        let offs = [y0 * wi + x0, y0 * wi + x1, y1 * wi + x0, y1 * wi + x1];
        for k in 0..4 {
            t.ok[k][p] = if oks[k] { 1.0 } else { 0.0 };
            t.off[k][p] = if oks[k] { offs[k] as u32 } else { 0 };
        }
    }
}

#[inline(always)]
fn taps_body(geo: &Geo, grid: &[f32], t: &mut Taps) {
    if geo.ax.border {
        taps_loop::<true>(geo, grid, t)
    } else {
        taps_loop::<false>(geo, grid, t)
    }
}
multiversion!(fn taps_isa(geo: &Geo, grid: &[f32], t: &mut Taps) => taps_body);

/// Tap `k` of pixel `p` (0 outside the image).
///
/// Branch-free so the pixel loops vectorise into masked gathers: the load always happens (at
/// offset 0 for an invalid tap) and is then selected away.
#[inline(always)]
fn tap(plane: &[f32], t: &Taps, k: usize, p: usize) -> f32 {
    let off = t.off[k][p] as usize;
    debug_assert!(off < plane.len());
    // SAFETY: `taps_loop` stores offsets `y·W + x` with 0 ≤ x < W, 0 ≤ y < H for valid taps and 0
    // for invalid ones; every caller passes a whole, non-empty `H × W` plane (`check`).
    let v = unsafe { *plane.get_unchecked(off) };
    if t.ok[k][p] != 0.0 { v } else { 0.0 }
}

#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn gather_body(plane: &[f32], t: &Taps, out: &mut [f32]) {
    let len = out.len().min(BLOCK);
    let out = &mut out[..len];
    for p in 0..len {
        let v0 = tap(plane, t, 0, p);
        let v1 = tap(plane, t, 1, p);
        let v2 = tap(plane, t, 2, p);
        let v3 = tap(plane, t, 3, p);
        out[p] = v0 * t.w[0][p] + v1 * t.w[1][p] + v2 * t.w[2][p] + v3 * t.w[3][p];
    }
}
multiversion!(fn gather_isa(plane: &[f32], t: &Taps, out: &mut [f32]) => gather_body);

/// `gx, gy += ∂out/∂(x, y) · gout` for one channel (before the multipliers).
#[inline(always)]
fn grid_grad_body(plane: &[f32], t: &Taps, gout: &[f32], gx: &mut [f32], gy: &mut [f32]) {
    let len = gout.len().min(BLOCK);
    let (gout, gx, gy) = (&gout[..len], &mut gx[..len], &mut gy[..len]);
    for p in 0..len {
        let nw = tap(plane, t, 0, p);
        let ne = tap(plane, t, 1, p);
        let sw = tap(plane, t, 2, p);
        let se = tap(plane, t, 3, p);
        let (n, s, w, e) = (t.d[0][p], t.d[1][p], t.d[2][p], t.d[3][p]);
        let g = gout[p];
        gx[p] += ((ne - nw) * s + (se - sw) * n) * g;
        gy[p] += ((sw - nw) * e + (se - ne) * w) * g;
    }
}
multiversion!(fn grid_grad_isa(plane: &[f32], t: &Taps, gout: &[f32], gx: &mut [f32], gy: &mut [f32]) => grid_grad_body);

/// Scatter of `w · gout` into one gradient plane (sequential: taps may collide).
#[inline(always)]
fn scatter(gplane: &mut [f32], t: &Taps, gout: &[f32]) {
    for p in 0..gout.len() {
        let g = gout[p];
        for k in 0..4 {
            if t.ok[k][p] != 0.0 {
                gplane[t.off[k][p] as usize] += t.w[k][p] * g;
            }
        }
    }
}

#[track_caller]
fn check(d: &Dims, input: usize, grid: usize) {
    assert!(
        input == d.n * d.c * d.hi * d.wi && grid == d.n * d.ho * d.wo * 2,
        "grid_sample: slice lengths {input}/{grid} do not match {d:?}"
    );
    assert!(
        d.hi > 0 && d.wi > 0 && d.hi * d.wi <= i32::MAX as usize,
        "grid_sample: input plane {}×{} is empty or too large",
        d.hi,
        d.wi
    );
}

/// The optional image- and grid-gradient slices of one batch item.
type GradSlots<'a> = (Option<&'a mut [f32]>, Option<&'a mut [f32]>);

struct SendPtr(*mut f32);
// SAFETY: used only to write disjoint ranges from different rayon tasks.
unsafe impl Sync for SendPtr {}
unsafe impl Send for SendPtr {}
impl SendPtr {
    // A method (not the field) so closures capture the whole `Sync` wrapper.
    fn get(&self) -> *mut f32 {
        self.0
    }
}

/// Forward at instruction set `isa`: `out` is `[n, c, ho, wo]`.
///
/// # Panics
/// If a slice length does not match `d`.
#[track_caller]
pub fn forward_with(
    isa: Isa,
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    padding: Padding,
    align_corners: bool,
) -> Vec<f32> {
    check(d, input.len(), grid.len());
    let geo = Geo {
        ax: Axis::new(d.wi, align_corners, padding),
        ay: Axis::new(d.hi, align_corners, padding),
        wi: d.wi,
    };
    let hw = d.ho * d.wo;
    let plane_in = d.hi * d.wi;
    let mut out = vec![0.0f32; d.n * d.c * hw];
    let blocks_per_img = hw.div_ceil(BLOCK);
    let ptr = SendPtr(out.as_mut_ptr());
    let run = |t: &mut Taps, job: usize| {
        let (b, blk) = (job / blocks_per_img, job % blocks_per_img);
        let p0 = blk * BLOCK;
        let p1 = (p0 + BLOCK).min(hw);
        taps_isa(isa, &geo, &grid[(b * hw + p0) * 2..(b * hw + p1) * 2], t);
        for c in 0..d.c {
            let plane = &input[(b * d.c + c) * plane_in..(b * d.c + c + 1) * plane_in];
            let start = (b * d.c + c) * hw + p0;
            // SAFETY: each job writes out[start .. start + (p1 − p0)] for its own (b, block) and
            // channel; these ranges are disjoint across jobs and inside `out`.
            let o = unsafe { std::slice::from_raw_parts_mut(ptr.get().add(start), p1 - p0) };
            gather_isa(isa, plane, t, o);
        }
    };
    let jobs = d.n * blocks_per_img;
    if d.n * d.c * hw >= super::PAR_MIN_ELEMS {
        (0..jobs)
            .into_par_iter()
            .with_min_len(16)
            .for_each_init(Taps::new, |t, j| run(t, j));
    } else {
        let mut t = Taps::new();
        (0..jobs).for_each(|j| run(&mut t, j));
    }
    out
}

/// Forward at the default instruction set.
#[track_caller]
pub fn forward(
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    padding: Padding,
    align_corners: bool,
) -> Vec<f32> {
    forward_with(isa(), d, input, grid, padding, align_corners)
}

/// Backward over output pixels `p0..p1` of image `b`: image gradient into `gimg` (one image's
/// `c` planes) when given, grid gradient into `ggrid` (that range's `2·(p1 − p0)` values).
#[allow(clippy::too_many_arguments)]
fn backward_range(
    isa: Isa,
    d: &Dims,
    geo: &Geo,
    input_b: &[f32],
    grid_b: &[f32],
    gout_b: &[f32],
    p0: usize,
    p1: usize,
    mut gimg: Option<&mut [f32]>,
    mut ggrid: Option<&mut [f32]>,
) {
    let hw = d.ho * d.wo;
    let plane_in = d.hi * d.wi;
    let mut t = Taps::new();
    let mut gx = [0.0f32; BLOCK];
    let mut gy = [0.0f32; BLOCK];
    let mut q0 = p0;
    while q0 < p1 {
        let q1 = (q0 + BLOCK).min(p1);
        let len = q1 - q0;
        taps_isa(isa, geo, &grid_b[q0 * 2..q1 * 2], &mut t);
        gx[..len].fill(0.0);
        gy[..len].fill(0.0);
        for c in 0..d.c {
            let plane = &input_b[c * plane_in..(c + 1) * plane_in];
            let go = &gout_b[c * hw + q0..c * hw + q1];
            if let Some(gi) = gimg.as_deref_mut() {
                scatter(&mut gi[c * plane_in..(c + 1) * plane_in], &t, go);
            }
            if ggrid.is_some() {
                grid_grad_isa(isa, plane, &t, go, &mut gx[..len], &mut gy[..len]);
            }
        }
        if let Some(gg) = ggrid.as_deref_mut() {
            for p in 0..len {
                let o = (q0 - p0 + p) * 2;
                gg[o] += gx[p] * t.mult[0][p];
                gg[o + 1] += gy[p] * t.mult[1][p];
            }
        }
        q0 = q1;
    }
}

/// Backward at instruction set `isa`: accumulates into `ginput` (`[n, c, hi, wi]`) and `ggrid`
/// (`[n, ho, wo, 2]`) where given.
///
/// # Panics
/// If a slice length does not match `d`.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn backward_with(
    isa: Isa,
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    gout: &[f32],
    padding: Padding,
    align_corners: bool,
    ginput: Option<&mut [f32]>,
    ggrid: Option<&mut [f32]>,
) {
    check(d, input.len(), grid.len());
    let hw = d.ho * d.wo;
    let plane_in = d.hi * d.wi;
    assert_eq!(
        gout.len(),
        d.n * d.c * hw,
        "grid_sample backward: gout length"
    );
    let geo = Geo {
        ax: Axis::new(d.wi, align_corners, padding),
        ay: Axis::new(d.hi, align_corners, padding),
        wi: d.wi,
    };
    let img = d.c * plane_in;
    let split = hw * d.c >= SPLIT_MIN;
    let parallel = d.n * d.c * hw >= super::PAR_MIN_ELEMS;
    // One image: pixel ranges [0, mid) and [mid, hw).
    let per_image = |b: usize, gi: Option<&mut [f32]>, gg: Option<&mut [f32]>| {
        let input_b = &input[b * img..(b + 1) * img];
        let grid_b = &grid[b * hw * 2..(b + 1) * hw * 2];
        let gout_b = &gout[b * d.c * hw..(b + 1) * d.c * hw];
        if !split {
            backward_range(isa, d, &geo, input_b, grid_b, gout_b, 0, hw, gi, gg);
            return;
        }
        let mid = (hw / 2).div_ceil(BLOCK) * BLOCK;
        let (gg0, gg1) = match gg {
            Some(g) => {
                let (a, b) = g.split_at_mut(mid * 2);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        let has_gi = gi.is_some();
        let first = |gi: Option<&mut [f32]>| {
            backward_range(isa, d, &geo, input_b, grid_b, gout_b, 0, mid, gi, gg0);
        };
        let second = || {
            let mut private = if has_gi {
                vec![0.0f32; img]
            } else {
                Vec::new()
            };
            let pg = if has_gi {
                Some(private.as_mut_slice())
            } else {
                None
            };
            backward_range(isa, d, &geo, input_b, grid_b, gout_b, mid, hw, pg, gg1);
            private
        };
        let (private, gi) = if parallel {
            let mut gi = gi;
            let ((), private) = rayon::join(|| first(gi.as_deref_mut()), second);
            (private, gi)
        } else {
            let mut gi = gi;
            first(gi.as_deref_mut());
            (second(), gi)
        };
        if let Some(gi) = gi {
            super::elementwise::add_assign(gi, &private);
        }
    };
    let gi_chunks: Vec<Option<&mut [f32]>> = match ginput {
        Some(g) => g.chunks_mut(img).map(Some).collect(),
        None => (0..d.n).map(|_| None).collect(),
    };
    let gg_chunks: Vec<Option<&mut [f32]>> = match ggrid {
        Some(g) => g.chunks_mut(hw * 2).map(Some).collect(),
        None => (0..d.n).map(|_| None).collect(),
    };
    let jobs: Vec<(usize, GradSlots<'_>)> =
        gi_chunks.into_iter().zip(gg_chunks).enumerate().collect();
    if parallel {
        jobs.into_par_iter()
            .for_each(|(b, (gi, gg))| per_image(b, gi, gg));
    } else {
        jobs.into_iter()
            .for_each(|(b, (gi, gg))| per_image(b, gi, gg));
    }
}

/// Backward at the default instruction set.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn backward(
    d: &Dims,
    input: &[f32],
    grid: &[f32],
    gout: &[f32],
    padding: Padding,
    align_corners: bool,
    ginput: Option<&mut [f32]>,
    ggrid: Option<&mut [f32]>,
) {
    backward_with(
        isa(),
        d,
        input,
        grid,
        gout,
        padding,
        align_corners,
        ginput,
        ggrid,
    );
}
