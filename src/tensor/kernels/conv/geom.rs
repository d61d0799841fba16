//! The geometry of one convolution and the index arithmetic every path shares.

/// The geometry of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Geom {
    /// Batch.
    pub n: usize,
    /// Input channels.
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub o: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride (rows, cols).
    pub stride: (usize, usize),
    /// Zero padding (rows, cols).
    pub pad: (usize, usize),
    /// Dilation (rows, cols).
    pub dil: (usize, usize),
    /// Output height.
    pub oh: usize,
    /// Output width.
    pub ow: usize,
}

impl Geom {
    /// The geometry for input `[n, c, h, w]` and weight `[o, c, kh, kw]`, or `None` when the
    /// (dilated) kernel does not fit in the padded input or a stride/dilation is zero.
    pub fn new(
        x: [usize; 4],
        wt: [usize; 4],
        stride: (usize, usize),
        pad: (usize, usize),
        dil: (usize, usize),
    ) -> Option<Geom> {
        let [n, c, h, w] = x;
        let [o, _, kh, kw] = wt;
        if stride.0 == 0 || stride.1 == 0 || dil.0 == 0 || dil.1 == 0 || kh == 0 || kw == 0 {
            return None;
        }
        let eh = dil.0 * (kh - 1) + 1;
        let ew = dil.1 * (kw - 1) + 1;
        if h + 2 * pad.0 < eh || w + 2 * pad.1 < ew {
            return None;
        }
        Some(Geom {
            n,
            c,
            h,
            w,
            o,
            kh,
            kw,
            stride,
            pad,
            dil,
            oh: (h + 2 * pad.0 - eh) / stride.0 + 1,
            ow: (w + 2 * pad.1 - ew) / stride.1 + 1,
        })
    }
    /// Multiply-adds of the forward pass.
    pub fn macs(&self) -> usize {
        self.n * self.o * self.oh * self.ow * self.c * self.kh * self.kw
    }
    pub(super) fn in_plane(&self) -> usize {
        self.h * self.w
    }
    pub(super) fn out_plane(&self) -> usize {
        self.oh * self.ow
    }
    pub(super) fn k(&self) -> usize {
        self.c * self.kh * self.kw
    }
    /// Input row for output row `oy` and kernel row `ky` (may be out of range: padding).
    #[inline]
    pub(super) fn iy(&self, oy: usize, ky: usize) -> isize {
        (oy * self.stride.0 + ky * self.dil.0) as isize - self.pad.0 as isize
    }
    #[inline]
    pub(super) fn ix(&self, ox: usize, kx: usize) -> isize {
        (ox * self.stride.1 + kx * self.dil.1) as isize - self.pad.1 as isize
    }
    /// The range of `ox` whose input column for `kx` is inside `0..w`.
    pub(super) fn valid_ox(&self, kx: usize) -> (usize, usize) {
        let lo = (0..self.ow)
            .find(|&ox| self.ix(ox, kx) >= 0)
            .unwrap_or(self.ow);
        let hi = (lo..self.ow)
            .find(|&ox| self.ix(ox, kx) >= self.w as isize)
            .unwrap_or(self.ow);
        (lo, hi)
    }
}

/// True when the convolution is a plain per-pixel matrix product (1×1, stride 1, no padding):
/// the input plane is its own im2col matrix.
pub(crate) fn is_pointwise(g: &Geom) -> bool {
    g.kh == 1 && g.kw == 1 && g.stride == (1, 1) && g.pad == (0, 0)
}
