//! A trained model ready for inference ([`Predictor`]: networks plus the preprocessing of the
//! evaluation loader), the triplet of a frame in a sequence ([`triplet_of`]), the decoded frames
//! a sequence's triplets share ([`FrameWindow`]), the joint-pass snippet of the TCM protocol
//! ([`joint_snippet`]), and disparity → depth with the model's depth range.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::camera::Intrinsics;
use crate::data::Dataset;
use crate::data::resize::resize_lanczos;
use crate::error::{Error, Result};
use crate::geometry::PoseRotation;
use crate::metrics::SnippetDepths;
use crate::tensor::Tensor;
use crate::tensor::image_io::load_rgb;

use super::networks::{
    EncodedFrame, ModelKind, Networks, encode_frame, predict_dataset, predict_disp_triplets,
    predict_disp_views, predict_disp_views_encoded, predict_pose,
};

/// What inference needs to know of the run that trained the networks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InferenceOptions {
    /// Network input height (the training size).
    pub height: usize,
    /// Network input width (the training size).
    pub width: usize,
    /// Nearest depth of `disp_to_depth`.
    pub min_depth: f64,
    /// Farthest depth of `disp_to_depth`.
    pub max_depth: f64,
    /// How the pose network's rotations are formed.
    pub pose_rotation: PoseRotation,
    /// The normalised camera the run was trained with, when all its samples shared one.
    pub intrinsics: Option<Intrinsics>,
}

/// Whether the disparities of a data set are post-processed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PostProcess {
    /// The network's disparity as it is.
    Off,
    /// Monodepth2's post-processing: the disparity of the mirrored image, mirrored back, blended
    /// with the plain one ([`crate::metrics::post_process_disparity`]).
    FlipAverage,
}

/// One image: native resolution (for colours and output size) and resized network input.
#[derive(Clone, Debug)]
pub struct Frame {
    /// `[3, H, W]` in [0, 1] at the file's size.
    pub native: Tensor,
    /// `[3, h, w]` at the training size.
    pub input: Tensor,
}

/// A trained model ready for inference.
pub struct Predictor {
    /// The networks with the trained weights.
    pub nets: Networks,
    /// What the run that trained them recorded (size, depth range, camera, …).
    pub options: InferenceOptions,
}

impl Predictor {
    /// Wraps trained networks and the options of their run.
    pub fn new(nets: Networks, options: InferenceOptions) -> Predictor {
        Predictor { nets, options }
    }

    /// The network input size (H, W).
    pub fn size(&self) -> (usize, usize) {
        (self.options.height, self.options.width)
    }

    /// Reads an image and resizes it to the training size (the loader's Lanczos resize).
    ///
    /// # Errors
    /// [`Error::Image`] / [`Error::Io`] naming the file.
    pub fn load_frame(&self, path: &Path) -> Result<Frame> {
        let native = load_rgb(path)?;
        let (h, w) = self.size();
        let input = resize_lanczos(&native, h, w);
        Ok(Frame { native, input })
    }

    /// The scale-0 sigmoid disparity `[h, w]` of view 0 of `views` (`[0, −1, +1]`, each
    /// `[3, h, w]` at the training size).
    ///
    /// # Errors
    /// As the networks' forward.
    pub fn disparity(&self, views: [&Tensor; 3]) -> Result<Tensor> {
        let (h, w) = self.size();
        let x = Tensor::concat(&views, 0).into_reshape(&[1, 3, 3, h, w]);
        Ok(predict_disp_triplets(&self.nets, &x)?.into_reshape(&[h, w]))
    }

    /// The scale-0 sigmoid disparities `[h, w]` of all three views of one pass on `views`
    /// (`[0, −1, +1]`); see [`predict_disp_views`].
    ///
    /// # Errors
    /// As the networks' forward.
    pub fn disparities(&self, views: [&Tensor; 3]) -> Result<[Tensor; 3]> {
        let (h, w) = self.size();
        let x = Tensor::concat(&views, 0).into_reshape(&[1, 3, 3, h, w]);
        Ok(predict_disp_views(&self.nets, &x)?.map(|d| d.into_reshape(&[h, w])))
    }

    /// `(scaled disparity, depth)` of a sigmoid disparity with the model's depth range.
    pub fn to_depth(&self, sigmoid: &Tensor) -> (Tensor, Tensor) {
        crate::metrics::disp_to_depth(sigmoid, self.options.min_depth, self.options.max_depth)
    }

    /// The pose network's `T_{a→b}` for two frames in temporal order (`[3, h, w]` at the
    /// training size), with the run's pose rotation; see [`predict_pose`].
    ///
    /// # Errors
    /// As [`predict_pose`].
    pub fn relative_pose(&self, a: &Tensor, b: &Tensor) -> Result<nalgebra::Matrix4<f64>> {
        predict_pose(&self.nets, a, b, self.options.pose_rotation)
    }

    /// The scaled disparities `[h, w]` (`disp_to_depth` with the model's depth range) of every
    /// sample of `ds` at the training size, in sample order, as [`predict_dataset`] runs them;
    /// `what` names the data set in errors. With `progress`, shows a bar with that message.
    ///
    /// # Errors
    /// As [`predict_dataset`]; a failed post-processing names `what` and the sample.
    pub fn dataset_disparities(
        &self,
        ds: &dyn Dataset,
        post: PostProcess,
        what: &str,
        progress: Option<&str>,
    ) -> Result<Vec<Tensor>> {
        let mut out = Vec::with_capacity(ds.len());
        predict_dataset(
            &self.nets,
            ds,
            self.size(),
            false,
            progress,
            |i, batch, disp| {
                let d = match post {
                    PostProcess::FlipAverage => {
                        let flipped =
                            predict_disp_triplets(&self.nets, &batch.color[0].flip_last_axis())?;
                        let s = flipped.shape().to_vec();
                        let r = self.to_depth(&flipped.into_reshape(&[s[2], s[3]])).0;
                        crate::metrics::post_process_disparity(
                            &self.to_depth(&disp).0,
                            &r.flip_last_axis(),
                        )
                        .map_err(|e| Error::Data(format!("{what}: sample {i}: {e}")))?
                    }
                    PostProcess::Off => self.to_depth(&disp).0,
                };
                out.push(d);
                Ok(())
            },
        )?;
        Ok(out)
    }
}

/// The view indices `[i, i−1, i+1]` of frame `i` among `n`, a missing neighbour replaced by `i`.
pub fn triplet_of(i: usize, n: usize) -> [usize; 3] {
    [
        i,
        i.checked_sub(1).unwrap_or(i),
        if i + 1 < n { i + 1 } else { i },
    ]
}

/// Decoded frames of a sequence, kept while they are needed by nearby triplets, and for TC-Depth
/// their codes ([`encode_frame`]): each frame is encoded once, not once per triplet it is in
/// (three times for the per-frame protocol, up to nine for the joint k = 7 one).
pub struct FrameWindow {
    paths: Vec<PathBuf>,
    cache: BTreeMap<usize, Frame>,
    codes: BTreeMap<usize, EncodedFrame>,
    encoded: usize,
    /// Native (H, W) and file of the first frame loaded: every frame of a sequence must match it
    /// (the intrinsics, the fused cloud and the triplets assume one camera).
    first: Option<((usize, usize), PathBuf)>,
}

impl FrameWindow {
    /// A window over the image files `paths` (frame i = `paths[i]`).
    pub fn new(paths: Vec<PathBuf>) -> FrameWindow {
        FrameWindow {
            paths,
            cache: BTreeMap::new(),
            codes: BTreeMap::new(),
            encoded: 0,
            first: None,
        }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.paths.len()
    }

    /// True without frames.
    pub fn is_empty(&self) -> bool {
        self.paths.is_empty()
    }

    /// How many frames TC-Depth's encoder has run on: once per frame when the triplets are
    /// visited in order.
    pub fn encoded(&self) -> usize {
        self.encoded
    }

    /// The file of frame `i`.
    pub fn path(&self, i: usize) -> &Path {
        &self.paths[i]
    }

    /// Loads the frames `idx` (if not cached) and forgets those before `keep_from`.
    fn load(&mut self, p: &Predictor, idx: &[usize], keep_from: usize) -> Result<()> {
        self.cache.retain(|&k, _| k >= keep_from);
        self.codes.retain(|&k, _| k >= keep_from);
        for &j in idx {
            if !self.cache.contains_key(&j) {
                let f = p.load_frame(&self.paths[j])?;
                let size = (f.native.shape()[1], f.native.shape()[2]);
                match &self.first {
                    None => self.first = Some((size, self.paths[j].clone())),
                    Some((s0, p0)) if *s0 != size => {
                        return Err(Error::Data(format!(
                            "{} is {}×{} but {} is {}×{}: all frames of a sequence must have one \
                             size (one camera)",
                            self.paths[j].display(),
                            size.1,
                            size.0,
                            p0.display(),
                            s0.1,
                            s0.0
                        )));
                    }
                    Some(_) => {}
                }
                self.cache.insert(j, f);
            }
        }
        Ok(())
    }

    /// Frame `i` (loaded by an earlier [`FrameWindow::predict`]).
    pub fn frame(&self, i: usize) -> Option<&Frame> {
        self.cache.get(&i)
    }

    /// The sigmoid disparity `[h, w]` of frame `i` from its triplet ([`triplet_of`]).
    ///
    /// # Errors
    /// Image errors naming the file; the networks' errors.
    pub fn predict(&mut self, p: &Predictor, i: usize) -> Result<Tensor> {
        let idx = triplet_of(i, self.len());
        let lo = idx.iter().copied().min().unwrap_or(0);
        self.load(p, &idx, lo)?;
        if p.nets.kind() == ModelKind::TcDepth {
            let [d, _, _] = self.joint_pass(p, idx)?;
            return Ok(d);
        }
        let v = idx.map(|j| &self.cache[&j].input);
        p.disparity(v)
    }

    /// The sigmoid disparities `[h, w]` of the three views of one pass on the frames
    /// `idx = [centre, before, after]` ([`Predictor::disparities`]); frames before `keep_from`
    /// are forgotten.
    ///
    /// # Errors
    /// [`Error::Config`] for a frame index outside the sequence; image and network errors.
    pub fn predict_views(
        &mut self,
        p: &Predictor,
        idx: [usize; 3],
        keep_from: usize,
    ) -> Result<[Tensor; 3]> {
        if let Some(&j) = idx.iter().find(|&&j| j >= self.len()) {
            return Err(Error::Config(format!(
                "frame {j} is outside the sequence of {} frames",
                self.len()
            )));
        }
        self.load(p, &idx, keep_from)?;
        if p.nets.kind() == ModelKind::TcDepth {
            return self.joint_pass(p, idx);
        }
        let v = idx.map(|j| &self.cache[&j].input);
        p.disparities(v)
    }

    /// TC-Depth's [`Predictor::disparities`] of the loaded frames `idx` from their codes,
    /// encoding the frames that have none yet.
    fn joint_pass(&mut self, p: &Predictor, idx: [usize; 3]) -> Result<[Tensor; 3]> {
        for j in idx {
            if !self.codes.contains_key(&j) {
                let code = encode_frame(&p.nets, &self.cache[&j].input)?
                    .ok_or_else(|| Error::Config("only TC-Depth encodes frames".into()))?;
                self.codes.insert(j, code);
                self.encoded += 1;
            }
        }
        let (h, w) = p.size();
        let d = predict_disp_views_encoded(&p.nets, idx.map(|j| &self.codes[&j]))?;
        Ok(d.map(|d| d.into_reshape(&[h, w])))
    }
}

/// The joint-protocol depths of the snippet around `t`: `pass([t, t−d, t+d])` returns the depths
/// of the three views of one pass; view 0 of the d = 1 pass is the target, views 1 and 2 of the
/// d pass are frames t − d and t + d (the paper's TCM protocol, spec §7.2).
///
/// # Errors
/// Those of `pass`.
pub fn joint_snippet(
    t: usize,
    half: usize,
    mut pass: impl FnMut([usize; 3]) -> Result<[Tensor; 3]>,
) -> Result<SnippetDepths> {
    let mut snippet = SnippetDepths::new();
    for d in 1..=half {
        let [c, before, after] = pass([t, t - d, t + d])?;
        if d == 1 {
            snippet.insert(0, c);
        }
        snippet.insert(-(d as i32), before);
        snippet.insert(d as i32, after);
    }
    Ok(snippet)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triplets_replace_missing_neighbours_by_the_frame() {
        assert_eq!(triplet_of(0, 1), [0, 0, 0]);
        assert_eq!(triplet_of(0, 5), [0, 0, 1]);
        assert_eq!(triplet_of(2, 5), [2, 1, 3]);
        assert_eq!(triplet_of(4, 5), [4, 3, 4]);
        // explicit triplet input is stored [prev, cur, next]: frame 1's views are (cur, prev, next)
        assert_eq!(triplet_of(1, 3), [1, 0, 2]);
    }

    /// The joint protocol maps pass views to snippet offsets: with a "model" whose views are the
    /// frames' own maps (ground truth as the prediction), the joint snippet is exactly the
    /// per-frame one, so both protocols give ground truth a TCM of 0; a swap of views 1 and 2 or
    /// a wrong dilation would put another frame's map at an offset.
    #[test]
    fn joint_snippet_views_land_on_their_offsets() {
        let map = |j: usize| Tensor::full(&[2, 2], j as f32);
        for (t, half) in [(1usize, 1usize), (5, 2), (9, 3)] {
            let mut passes = Vec::new();
            let snip = joint_snippet(t, half, |idx| {
                passes.push(idx);
                Ok(idx.map(map))
            })
            .unwrap();
            assert_eq!(passes.len(), half);
            assert_eq!(passes[0], [t, t - 1, t + 1]);
            assert_eq!(snip.len(), 2 * half + 1);
            for (&o, m) in &snip {
                let f = (t as i32 + o) as f32;
                assert!(
                    m.data().iter().all(|&v| v == f),
                    "offset {o}: {:?}",
                    m.data()
                );
            }
        }
    }

    /// A sequence's frames are encoded once and their codes reused by every triplet: the
    /// window's per-frame and joint-pass disparities are the bytes of whole forwards on the
    /// triplets. Width 0.5 puts the DRN's last layers (256 channels) on the Winograd path, so
    /// the check covers every convolution algorithm of the encoder on batches of 1 and 3.
    #[test]
    fn encoded_frames_give_the_bytes_of_whole_forwards() {
        use crate::infer::networks::NetworkSpec;
        use crate::model::{ModelConfig, TcDepthVariant, Training};
        let (h, w) = (32, 96);
        let nets = Networks::build(&NetworkSpec {
            model: ModelKind::TcDepth,
            config: ModelConfig {
                width: 0.5,
                seed: 11,
            },
            variant: TcDepthVariant::default(),
            teacher: false,
            pose: Training::Frozen,
        });
        let p = Predictor::new(
            nets,
            InferenceOptions {
                height: h,
                width: w,
                min_depth: 0.1,
                max_depth: 100.0,
                pose_rotation: PoseRotation::Reference,
                intrinsics: None,
            },
        );
        let dir = tempfile::tempdir().unwrap();
        let mut rng = crate::tensor::Rng::new(5);
        let paths: Vec<PathBuf> = (0..5)
            .map(|i| {
                let path = dir.path().join(format!("{i}.png"));
                let img = Tensor::from_vec(
                    &[3, h, w],
                    (0..3 * h * w)
                        .map(|_| rng.uniform(0.0, 1.0) as f32)
                        .collect(),
                );
                crate::tensor::image_io::save_rgb(&img, &path).unwrap();
                path
            })
            .collect();
        let mut window = FrameWindow::new(paths.clone());
        let frames: Vec<Frame> = paths.iter().map(|f| p.load_frame(f).unwrap()).collect();
        for i in 0..paths.len() {
            let whole = p
                .disparity(triplet_of(i, paths.len()).map(|j| &frames[j].input))
                .unwrap();
            assert_eq!(window.predict(&p, i).unwrap(), whole, "frame {i}");
        }
        assert_eq!(window.encoded(), paths.len(), "each frame encoded once");
        assert!(
            window.codes.len() <= 3,
            "codes kept: {}",
            window.codes.len()
        );
        let idx = [3, 1, 4];
        let whole = p.disparities(idx.map(|j| &frames[j].input)).unwrap();
        assert_eq!(window.predict_views(&p, idx, 1).unwrap(), whole);
        assert_eq!(
            window.encoded(),
            paths.len() + 1,
            "frame 1 was forgotten, 3 and 4 kept"
        );
    }
}
