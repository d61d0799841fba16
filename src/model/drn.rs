//! DRN encoders (Yu et al., "Dilated Residual Networks"): DRN-C-26, the depth encoder TC-Depth
//! uses (§2.1), and DRN-D-54 (§2.2, not released with weights).
//!
//! Parameter names follow the fyu/drn module tree under a prefix (the reference checkpoint uses
//! `encoder.`): `conv1`, `bn1`, `layerL.k.{conv1,bn1,conv2,bn2}`, `layerL.0.downsample.{0,1}` for
//! arch C; `layer0.{0,1}`, `layer1/2/7/8.{0,1}` (conv, BN) and bottlenecks `layerL.k.{conv1..3,
//! bn1..3}` for arch D. The classification head (`fc`) is never evaluated and not built.
//!
//! Dilations follow DRN's `_make_layer` (layers 5–8 are built with `new_level=False`, so every
//! block of a stage has dilation `(d, d)`): layer5 (2, 2), layer6 (4, 4), layer7 (2, 2) and
//! layer8 (1, 1); layers 7 and 8 have no residual ("de-gridding").

use crate::autograd::Var;
use crate::nn::Conv2dParams;
use crate::nn::layers::{BatchNorm2d, Builder, Conv2d, Ctx, join, normalize_input, scaled};

/// The four feature maps TC-Depth takes from the DRN, each `(N, C, h, w)`.
#[derive(Clone, Copy, Debug)]
pub struct DrnFeatures<'t> {
    /// layer2 output (skip S1), 32 ch at H/2 (arch C).
    pub s1: Var<'t>,
    /// layer3 output (skip S2), 64 ch at H/4.
    pub s2: Var<'t>,
    /// layer4 output (skip S3), 128 ch at H/8.
    pub s3: Var<'t>,
    /// layer8 output (bottleneck X), 512 ch at H/8.
    pub x: Var<'t>,
}

/// DRN BasicBlock (arch C).
#[derive(Clone, Debug)]
pub struct BasicBlock {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
    downsample: Option<(Conv2d, BatchNorm2d)>,
    residual: bool,
}

/// Registration arguments shared by the block constructors.
struct BlockSpec {
    cin: usize,
    planes: usize,
    stride: usize,
    dilation: (usize, usize),
    residual: bool,
}

impl BasicBlock {
    fn new(b: &mut Builder, name: &str, s: &BlockSpec) -> Self {
        let (d1, d2) = s.dilation;
        let conv = |b: &mut Builder, n: &str, cin, stride, d| {
            Conv2d::new(
                b,
                &join(name, n),
                cin,
                s.planes,
                3,
                Conv2dParams::new(stride, d, d),
                false,
            )
        };
        let conv1 = conv(b, "conv1", s.cin, s.stride, d1);
        let bn1 = BatchNorm2d::new(b, &join(name, "bn1"), s.planes);
        let conv2 = conv(b, "conv2", s.planes, 1, d2);
        let bn2 = BatchNorm2d::new(b, &join(name, "bn2"), s.planes);
        let downsample = (s.stride != 1 || s.cin != s.planes).then(|| {
            let ds = join(name, "downsample");
            (
                Conv2d::new(
                    b,
                    &join(&ds, "0"),
                    s.cin,
                    s.planes,
                    1,
                    Conv2dParams::new(s.stride, 0, 1),
                    false,
                ),
                BatchNorm2d::new(b, &join(&ds, "1"), s.planes),
            )
        });
        BasicBlock {
            conv1,
            bn1,
            conv2,
            bn2,
            downsample,
            residual: s.residual,
        }
    }

    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        let y = self.bn1.forward(c, self.conv1.forward(c, x)).relu();
        let y = self.bn2.forward(c, self.conv2.forward(c, y));
        let y = if self.residual {
            let r = match &self.downsample {
                Some((conv, bn)) => bn.forward(c, conv.forward(c, x)),
                None => x,
            };
            y + r
        } else {
            y
        };
        y.relu()
    }
}

/// DRN Bottleneck (arch D, expansion 4); the 3×3 conv uses the block's second dilation.
#[derive(Clone, Debug)]
pub struct Bottleneck {
    convs: [Conv2d; 3],
    bns: [BatchNorm2d; 3],
    downsample: Option<(Conv2d, BatchNorm2d)>,
}

impl Bottleneck {
    fn new(b: &mut Builder, name: &str, s: &BlockSpec) -> Self {
        let p = s.planes;
        let d = s.dilation.1;
        let c1 = Conv2d::new(
            b,
            &join(name, "conv1"),
            s.cin,
            p,
            1,
            Conv2dParams::new(1, 0, 1),
            false,
        );
        let b1 = BatchNorm2d::new(b, &join(name, "bn1"), p);
        let c2 = Conv2d::new(
            b,
            &join(name, "conv2"),
            p,
            p,
            3,
            Conv2dParams::new(s.stride, d, d),
            false,
        );
        let b2 = BatchNorm2d::new(b, &join(name, "bn2"), p);
        let c3 = Conv2d::new(
            b,
            &join(name, "conv3"),
            p,
            4 * p,
            1,
            Conv2dParams::new(1, 0, 1),
            false,
        );
        let b3 = BatchNorm2d::new(b, &join(name, "bn3"), 4 * p);
        let downsample = (s.stride != 1 || s.cin != 4 * p).then(|| {
            let ds = join(name, "downsample");
            (
                Conv2d::new(
                    b,
                    &join(&ds, "0"),
                    s.cin,
                    4 * p,
                    1,
                    Conv2dParams::new(s.stride, 0, 1),
                    false,
                ),
                BatchNorm2d::new(b, &join(&ds, "1"), 4 * p),
            )
        });
        Bottleneck {
            convs: [c1, c2, c3],
            bns: [b1, b2, b3],
            downsample,
        }
    }

    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        let y = self.bns[0].forward(c, self.convs[0].forward(c, x)).relu();
        let y = self.bns[1].forward(c, self.convs[1].forward(c, y)).relu();
        let y = self.bns[2].forward(c, self.convs[2].forward(c, y));
        let r = match &self.downsample {
            Some((conv, bn)) => bn.forward(c, conv.forward(c, x)),
            None => x,
        };
        (y + r).relu()
    }
}

/// `conv3×3 (no bias) → BN → ReLU`, DRN-D's plain conv layers (`layerL.{0,1}`); also the 7×7 stem.
#[derive(Clone, Debug)]
pub struct ConvBnRelu {
    conv: Conv2d,
    bn: BatchNorm2d,
}

impl ConvBnRelu {
    #[allow(clippy::too_many_arguments)]
    fn new(
        b: &mut Builder,
        conv_name: &str,
        bn_name: &str,
        cin: usize,
        cout: usize,
        k: usize,
        p: Conv2dParams,
    ) -> Self {
        ConvBnRelu {
            conv: Conv2d::new(b, conv_name, cin, cout, k, p, false),
            bn: BatchNorm2d::new(b, bn_name, cout),
        }
    }

    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        self.bn.forward(c, self.conv.forward(c, x)).relu()
    }
}

#[derive(Clone, Debug)]
enum Block {
    Basic(BasicBlock),
    Bottleneck(Bottleneck),
    Plain(ConvBnRelu),
}

impl Block {
    fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        match self {
            Block::Basic(b) => b.forward(c, x),
            Block::Bottleneck(b) => b.forward(c, x),
            Block::Plain(b) => b.forward(c, x),
        }
    }
}

/// Which DRN (`train --encoder`).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
pub enum DrnArch {
    /// DRN-C-26: BasicBlocks [1,1,2,2,2,2,1,1] (the TC-Depth encoder).
    #[default]
    #[serde(rename = "drn-c-26")]
    #[value(name = "drn-c-26")]
    C26,
    /// DRN-D-54: Bottlenecks [1,1,3,4,6,3,1,1] (the paper's larger variant; weights not released).
    #[serde(rename = "drn-d-54")]
    #[value(name = "drn-d-54")]
    D54,
}

/// A DRN encoder returning [`DrnFeatures`].
#[derive(Clone, Debug)]
pub struct DrnEncoder {
    arch: DrnArch,
    stem: ConvBnRelu,
    layers: Vec<Vec<Block>>, // layer1 … layer8
    channels: [usize; 8],
    out_channels: [usize; 4],
}

impl DrnEncoder {
    /// Registers a DRN under `prefix` (the reference uses `encoder/encoder`), channels scaled by
    /// `width` (1.0 = published).
    pub fn new(b: &mut Builder, prefix: &str, arch: DrnArch, width: f64) -> Self {
        let base = [16, 32, 64, 128, 256, 512, 512, 512];
        let ch = base.map(|c| scaled(c, width));
        let n = |l: usize| join(prefix, &format!("layer{l}"));
        let mut layers = Vec::new();
        let stem;
        let out_channels;
        match arch {
            DrnArch::C26 => {
                stem = ConvBnRelu::new(
                    b,
                    &join(prefix, "conv1"),
                    &join(prefix, "bn1"),
                    3,
                    ch[0],
                    7,
                    Conv2dParams::new(1, 3, 1),
                );
                // (blocks, stride, dilation, new_level, residual) per layer, DRN's _make_layer.
                let cfg = [
                    (1, 1, 1, true, true),
                    (1, 2, 1, true, true),
                    (2, 2, 1, true, true),
                    (2, 2, 1, true, true),
                    (2, 1, 2, false, true),
                    (2, 1, 4, false, true),
                    (1, 1, 2, false, false),
                    (1, 1, 1, false, false),
                ];
                let mut cin = ch[0];
                for (l, &(blocks, stride, d, new_level, residual)) in cfg.iter().enumerate() {
                    let mut v = Vec::new();
                    for k in 0..blocks {
                        // `_make_layer`: the first block of a new level halves the first dilation.
                        let dilation = if k == 0 && new_level && d > 1 {
                            (d / 2, d)
                        } else {
                            (d, d)
                        };
                        let spec = BlockSpec {
                            cin,
                            planes: ch[l],
                            stride: if k == 0 { stride } else { 1 },
                            dilation,
                            residual,
                        };
                        v.push(Block::Basic(BasicBlock::new(
                            b,
                            &join(&n(l + 1), &k.to_string()),
                            &spec,
                        )));
                        cin = ch[l];
                    }
                    layers.push(v);
                }
                out_channels = [ch[1], ch[2], ch[3], ch[7]];
            }
            DrnArch::D54 => {
                let l0 = n(0);
                stem = ConvBnRelu::new(
                    b,
                    &join(&l0, "0"),
                    &join(&l0, "1"),
                    3,
                    ch[0],
                    7,
                    Conv2dParams::new(1, 3, 1),
                );
                let plain = |b: &mut Builder, l: usize, cin, cout, stride, d| {
                    vec![Block::Plain(ConvBnRelu::new(
                        b,
                        &join(&n(l), "0"),
                        &join(&n(l), "1"),
                        cin,
                        cout,
                        3,
                        Conv2dParams::new(stride, d, d),
                    ))]
                };
                layers.push(plain(b, 1, ch[0], ch[0], 1, 1));
                layers.push(plain(b, 2, ch[0], ch[1], 2, 1));
                let cfg = [(3, 2, 1), (4, 2, 1), (6, 1, 2), (3, 1, 4)];
                let mut cin = ch[1];
                for (i, &(blocks, stride, d)) in cfg.iter().enumerate() {
                    let l = i + 3;
                    let mut v = Vec::new();
                    for k in 0..blocks {
                        let dilation = (d, d);
                        let spec = BlockSpec {
                            cin,
                            planes: ch[l - 1],
                            stride: if k == 0 { stride } else { 1 },
                            dilation,
                            residual: true,
                        };
                        v.push(Block::Bottleneck(Bottleneck::new(
                            b,
                            &join(&n(l), &k.to_string()),
                            &spec,
                        )));
                        cin = 4 * ch[l - 1];
                    }
                    layers.push(v);
                }
                layers.push(plain(b, 7, cin, ch[6], 1, 2));
                layers.push(plain(b, 8, ch[6], ch[7], 1, 1));
                out_channels = [ch[1], 4 * ch[2], 4 * ch[3], ch[7]];
            }
        }
        DrnEncoder {
            arch,
            stem,
            layers,
            channels: ch,
            out_channels,
        }
    }

    /// DRN-C-26 under `encoder/encoder` (the reference names), published width.
    pub fn c26(b: &mut Builder) -> Self {
        Self::new(b, "encoder/encoder", DrnArch::C26, 1.0)
    }

    /// The architecture.
    pub fn arch(&self) -> DrnArch {
        self.arch
    }

    /// Stage widths (layer1 … layer8 `planes`).
    pub fn channels(&self) -> [usize; 8] {
        self.channels
    }

    /// Channels of S1, S2, S3, X.
    pub fn out_channels(&self) -> [usize; 4] {
        self.out_channels
    }

    /// Normalises `images` (N,3,H,W) in [0,1] with (x − 0.45)/0.225 and runs stem, layer1 … layer8.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, images: Var<'t>) -> DrnFeatures<'t> {
        let mut x = self.stem.forward(c, normalize_input(images));
        let mut outs = Vec::with_capacity(8);
        for layer in &self.layers {
            for blk in layer {
                x = blk.forward(c, x);
            }
            outs.push(x);
        }
        DrnFeatures {
            s1: outs[1],
            s2: outs[2],
            s3: outs[3],
            x: outs[7],
        }
    }
}
