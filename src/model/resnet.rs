//! ResNet18 encoder (torchvision topology, Monodepth2 `ResnetEncoder`), for the teacher (1 image,
//! 3 channels) and the pose network (2 images stacked on channels, 6 channels) (§2.3).
//!
//! Names under a prefix (the reference uses `<component>/encoder`): `conv1`, `bn1`,
//! `layerL.k.{conv1,bn1,conv2,bn2}`, `layerL.0.downsample.{0,1}`. The unused `fc` head is not built.

use crate::autograd::Var;
use crate::nn::Conv2dParams;
use crate::nn::layers::{BatchNorm2d, Builder, Conv2d, Ctx, join, normalize_input, scaled};

/// The five ResNet feature maps `f0 … f4` (64@H/2, 64@H/4, 128@H/8, 256@H/16, 512@H/32).
#[derive(Clone, Copy, Debug)]
pub struct ResnetFeatures<'t> {
    /// `[f0, f1, f2, f3, f4]`.
    pub f: [Var<'t>; 5],
}

#[derive(Clone, Debug)]
struct Block {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
    downsample: Option<(Conv2d, BatchNorm2d)>,
}

impl Block {
    fn new(b: &mut Builder, name: &str, cin: usize, planes: usize, stride: usize) -> Self {
        let conv1 = Conv2d::new(
            b,
            &join(name, "conv1"),
            cin,
            planes,
            3,
            Conv2dParams::new(stride, 1, 1),
            false,
        );
        let bn1 = BatchNorm2d::new(b, &join(name, "bn1"), planes);
        let conv2 = Conv2d::new(
            b,
            &join(name, "conv2"),
            planes,
            planes,
            3,
            Conv2dParams::new(1, 1, 1),
            false,
        );
        let bn2 = BatchNorm2d::new(b, &join(name, "bn2"), planes);
        let downsample = (stride != 1 || cin != planes).then(|| {
            let ds = join(name, "downsample");
            (
                Conv2d::new(
                    b,
                    &join(&ds, "0"),
                    cin,
                    planes,
                    1,
                    Conv2dParams::new(stride, 0, 1),
                    false,
                ),
                BatchNorm2d::new(b, &join(&ds, "1"), planes),
            )
        });
        Block {
            conv1,
            bn1,
            conv2,
            bn2,
            downsample,
        }
    }

    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        let y = self.bn1.forward(c, self.conv1.forward(c, x)).relu();
        let y = self.bn2.forward(c, self.conv2.forward(c, y));
        let r = match &self.downsample {
            Some((conv, bn)) => bn.forward(c, conv.forward(c, x)),
            None => x,
        };
        (y + r).relu()
    }
}

/// ResNet18 with `3 · num_input_images` input channels.
#[derive(Clone, Debug)]
pub struct ResnetEncoder {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    layers: Vec<Vec<Block>>,
    num_ch_enc: [usize; 5],
    num_input_images: usize,
}

impl ResnetEncoder {
    /// Registers ResNet18 under `prefix`, channels scaled by `width` (1.0 = published:
    /// `num_ch_enc = [64, 64, 128, 256, 512]`).
    pub fn new(b: &mut Builder, prefix: &str, num_input_images: usize, width: f64) -> Self {
        let ch = [64, 64, 128, 256, 512].map(|c| scaled(c, width));
        let conv1 = Conv2d::new(
            b,
            &join(prefix, "conv1"),
            3 * num_input_images,
            ch[0],
            7,
            Conv2dParams::new(2, 3, 1),
            false,
        );
        let bn1 = BatchNorm2d::new(b, &join(prefix, "bn1"), ch[0]);
        let mut layers = Vec::new();
        let mut cin = ch[0];
        for (l, &planes) in ch.iter().enumerate().skip(1) {
            let stride = if l == 1 { 1 } else { 2 };
            let name = join(prefix, &format!("layer{l}"));
            layers.push(vec![
                Block::new(b, &join(&name, "0"), cin, planes, stride),
                Block::new(b, &join(&name, "1"), planes, planes, 1),
            ]);
            cin = planes;
        }
        ResnetEncoder {
            conv1,
            bn1,
            layers,
            num_ch_enc: ch,
            num_input_images,
        }
    }

    /// Channels of `f0 … f4`.
    pub fn num_ch_enc(&self) -> [usize; 5] {
        self.num_ch_enc
    }

    /// Number of stacked input images.
    pub fn num_input_images(&self) -> usize {
        self.num_input_images
    }

    /// `x` (N, 3·n, H, W) in [0,1] → (x − 0.45)/0.225 → features.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> ResnetFeatures<'t> {
        let f0 = self
            .bn1
            .forward(c, self.conv1.forward(c, normalize_input(x)))
            .relu();
        let mut y = f0.max_pool2d(3, 2, 1);
        let mut f = [f0; 5];
        for (l, layer) in self.layers.iter().enumerate() {
            for blk in layer {
                y = blk.forward(c, y);
            }
            f[l + 1] = y;
        }
        ResnetFeatures { f }
    }
}
