//! The depth decoders: the reference (auxiliary) decoder (§2.4), the TC-Depth depth decoder
//! (§2.8) and the Monodepth2 depth decoder used by the teacher (§2.9).
//!
//! Every ×2 upsampling is bilinear with `align_corners = False` (§2.8, and the TC-Depth copy of
//! the Monodepth2 decoder, §2.9 [QUIRK]).

use crate::autograd::Var;
use crate::nn::layers::{Builder, Conv3x3, ConvBlock, Ctx, join, scaled};
use crate::tensor::Tensor;

/// Number of disparity bins of the reference decoder (fixed by the topology, not by the width).
pub const REF_BINS: usize = 256;

/// Bilinear ×2 upsampling, `F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)`.
pub fn upsample2x(x: Var<'_>) -> Var<'_> {
    let s = x.shape();
    x.resize_bilinear(2 * s[2], 2 * s[3], false)
}

/// Reference decoder: ConvBlock(C→256·w) → Conv3x3(→256 bins) → softmax over bins → Σ pₖ·bₖ.
/// Names (prefix `ref_depth/`): `conv.conv.conv.*`, `ddv.conv.*`, `ref_disp` (bins, 1×256×1×1,
/// a non-trainable parameter as in the reference).
#[derive(Clone, Debug)]
pub struct RefDepthDecoder {
    conv: ConvBlock,
    ddv: Conv3x3,
    bins: crate::nn::ParamId,
}

impl RefDepthDecoder {
    /// Registers the decoder for `cin` input channels.
    pub fn new(b: &mut Builder, prefix: &str, cin: usize, width: f64) -> Self {
        let hidden = scaled(256, width);
        let bins = Tensor::from_vec(
            &[1, REF_BINS, 1, 1],
            // torch.linspace(0.01, 10, 256) in float32
            (0..REF_BINS)
                .map(|k| {
                    let step = (10.0f32 - 0.01) / (REF_BINS - 1) as f32;
                    if k < REF_BINS / 2 {
                        0.01 + step * k as f32
                    } else {
                        10.0 - step * (REF_BINS - 1 - k) as f32
                    }
                })
                .collect(),
        );
        RefDepthDecoder {
            conv: ConvBlock::new(b, &join(prefix, "conv"), cin, hidden),
            ddv: Conv3x3::new(b, &join(prefix, "ddv"), hidden, REF_BINS),
            bins: b.param(&join(prefix, "ref_disp"), bins, false),
        }
    }

    /// `x` (N, C, h, w) → scaled disparity r (N, 1, h, w) in [0.01, 10].
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        let p = self.ddv.forward(c, self.conv.forward(c, x)).softmax(1);
        (p * c.p(self.bins)).sum_axes(&[1], true)
    }
}

/// Disparity head: Conv3x3(c→1) → sigmoid.
#[derive(Clone, Debug)]
struct DispHead(Conv3x3);

impl DispHead {
    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        self.0.forward(c, x).sigmoid()
    }
}

/// The TC-Depth depth decoder (§2.8), names `decoder.{0..11}` under a prefix (`depth/decoder`):
/// 0 up3_0, 1 up3_1, 2 up2_0, 3 up2_1, 4 up1_0, 5 up1_1, 6 up0_0, 7 up0_1, 8–11 disp heads 3…0.
#[derive(Clone, Debug)]
pub struct DepthDecoder {
    up: Vec<ConvBlock>,
    heads: Vec<DispHead>, // index = scale
}

impl DepthDecoder {
    /// Registers the decoder for skip channels `[S1, S2, S3]` and bottleneck channels `cf`.
    pub fn new(b: &mut Builder, prefix: &str, skips: [usize; 3], cf: usize, width: f64) -> Self {
        let d = [16, 32, 64, 128].map(|c| scaled(c, width)); // decoder width at scale 0..3
        let ins = [
            (cf, d[3]),
            (d[3] + skips[2], d[3]),
            (d[3], d[2]),
            (d[2] + skips[1], d[2]),
            (d[2], d[1]),
            (d[1] + skips[0], d[1]),
            (d[1], d[0]),
            (d[0], d[0]),
        ];
        let up = ins
            .iter()
            .enumerate()
            .map(|(i, &(a, o))| ConvBlock::new(b, &join(prefix, &i.to_string()), a, o))
            .collect();
        let mut heads: Vec<DispHead> = (0..4)
            .map(|k| {
                let s = 3 - k; // decoder.8 is the head of scale 3
                DispHead(Conv3x3::new(
                    b,
                    &join(prefix, &(8 + k).to_string()),
                    d[s],
                    1,
                ))
            })
            .collect();
        heads.reverse();
        DepthDecoder { up, heads }
    }

    /// Decodes one set of features (any batch: views are independent, no BatchNorm) into the
    /// sigmoid disparities `[disp_s0, disp_s1, disp_s2, disp_s3]`.
    pub fn forward<'t>(
        &self,
        c: &Ctx<'t, '_>,
        s1: Var<'t>,
        s2: Var<'t>,
        s3: Var<'t>,
        f: Var<'t>,
    ) -> [Var<'t>; 4] {
        let u = &self.up;
        let x = u[0].forward(c, f);
        let x = u[1].forward(c, Var::concat(&[x, s3], 1));
        let d3 = self.heads[3].forward(c, x);
        let x = upsample2x(u[2].forward(c, x));
        let x = u[3].forward(c, Var::concat(&[x, s2], 1));
        let d2 = self.heads[2].forward(c, x);
        let x = upsample2x(u[4].forward(c, x));
        let x = u[5].forward(c, Var::concat(&[x, s1], 1));
        let d1 = self.heads[1].forward(c, x);
        let x = upsample2x(u[6].forward(c, x));
        let x = u[7].forward(c, x);
        let d0 = self.heads[0].forward(c, x);
        [d0, d1, d2, d3]
    }
}

/// The Monodepth2 depth decoder (teacher, §2.9), names `decoder.{0..13}` under a prefix
/// (`teacher_depth/decoder`): upconv (4,0),(4,1),(3,0),…,(0,1), then dispconv 0…3.
#[derive(Clone, Debug)]
pub struct TeacherDepthDecoder {
    up: Vec<[ConvBlock; 2]>, // index i = 4..0 stored at 4 - i
    heads: Vec<DispHead>,    // index = scale
}

impl TeacherDepthDecoder {
    /// Registers the decoder for encoder channels `num_ch_enc` (`[64,64,128,256,512]`·w).
    pub fn new(b: &mut Builder, prefix: &str, num_ch_enc: [usize; 5], width: f64) -> Self {
        let dec = [16, 32, 64, 128, 256].map(|c| scaled(c, width));
        let mut up = Vec::new();
        let mut k = 0;
        for i in (0..5).rev() {
            let cin0 = if i == 4 { num_ch_enc[4] } else { dec[i + 1] };
            let a = ConvBlock::new(b, &join(prefix, &k.to_string()), cin0, dec[i]);
            let cin1 = dec[i] + if i > 0 { num_ch_enc[i - 1] } else { 0 };
            let bb = ConvBlock::new(b, &join(prefix, &(k + 1).to_string()), cin1, dec[i]);
            up.push([a, bb]);
            k += 2;
        }
        let heads = (0..4)
            .map(|s| {
                DispHead(Conv3x3::new(
                    b,
                    &join(prefix, &(10 + s).to_string()),
                    dec[s],
                    1,
                ))
            })
            .collect();
        TeacherDepthDecoder { up, heads }
    }

    /// Features `f0 … f4` → sigmoid disparities `[disp_s0, …, disp_s3]`.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, f: &[Var<'t>; 5]) -> [Var<'t>; 4] {
        let mut x = f[4];
        let mut disp = [x; 4];
        for (k, i) in (0..5).rev().enumerate() {
            let [a, bb] = &self.up[k];
            x = upsample2x(a.forward(c, x));
            if i > 0 {
                x = Var::concat(&[x, f[i - 1]], 1);
            }
            x = bb.forward(c, x);
            if i < 4 {
                disp[i] = self.heads[i].forward(c, x);
            }
        }
        disp
    }
}
