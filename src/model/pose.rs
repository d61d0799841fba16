//! The pose decoder (Monodepth2 `PoseDecoder`, §2.10) and the pose network (ResNet18 on two
//! stacked frames + decoder).
//!
//! Names (prefix `pose/net`): `net.0` squeeze 1×1 C→256, `net.1` / `net.2` 3×3 256→256 (zero
//! pad 1), `net.3` 1×1 256→12. Output = 0.01 · spatial mean, reshaped (B, 2, 1, 6) and split into
//! axis-angle [..., 0:3] and translation [..., 3:6]; only frame 0 of the two is used.

use crate::autograd::Var;
use crate::nn::Conv2dParams;
use crate::nn::layers::{Builder, Conv2d, Ctx, join, scaled};

/// Frames predicted per pair (Monodepth2 `num_frames_to_predict_for`).
pub const POSE_FRAMES: usize = 2;

/// The decoder's two outputs.
#[derive(Clone, Copy, Debug)]
pub struct PoseOutputs<'t> {
    /// Axis-angle vectors (B, 2, 1, 3).
    pub axisangle: Var<'t>,
    /// Translations (B, 2, 1, 3).
    pub translation: Var<'t>,
}

/// The pose decoder.
#[derive(Clone, Debug)]
pub struct PoseDecoder {
    net: [Conv2d; 4],
}

impl PoseDecoder {
    /// Registers the decoder for `cin` (the encoder's last feature channels).
    pub fn new(b: &mut Builder, prefix: &str, cin: usize, width: f64) -> Self {
        let h = scaled(256, width);
        let n = |i: usize| join(prefix, &i.to_string());
        PoseDecoder {
            net: [
                Conv2d::new(b, &n(0), cin, h, 1, Conv2dParams::new(1, 0, 1), true),
                Conv2d::new(b, &n(1), h, h, 3, Conv2dParams::new(1, 1, 1), true),
                Conv2d::new(b, &n(2), h, h, 3, Conv2dParams::new(1, 1, 1), true),
                Conv2d::new(
                    b,
                    &n(3),
                    h,
                    6 * POSE_FRAMES,
                    1,
                    Conv2dParams::new(1, 0, 1),
                    true,
                ),
            ],
        }
    }

    /// `f4` (B, C, h, w) → axis-angle and translation.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, f4: Var<'t>) -> PoseOutputs<'t> {
        let x = self.net[0].forward(c, f4).relu();
        let x = self.net[1].forward(c, x).relu();
        let x = self.net[2].forward(c, x).relu();
        let x = self.net[3].forward(c, x);
        let b = x.shape()[0];
        let out = x
            .mean_axes(&[2, 3], false)
            .scale(0.01)
            .reshape(&[b, POSE_FRAMES, 1, 6]);
        PoseOutputs {
            axisangle: out.slice(3, 0, 3),
            translation: out.slice(3, 3, 6),
        }
    }
}
