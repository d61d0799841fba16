//! The loading pipeline: decode → resize (4-scale pyramid) → augment, in parallel and ahead of
//! the trainer (a producer thread fills a bounded channel; each batch's samples are decoded with
//! rayon). Every random draw comes from `seed`, the epoch and the sample index, so the batches are
//! identical whatever the thread timing.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};
use std::thread::JoinHandle;

use nalgebra::Matrix4;
use rayon::prelude::*;

use crate::camera::{Intrinsics, matrix_to_tensor};
use crate::data::augment::ColorJitter;
use crate::data::dataset::{Dataset, FrameItem};
use crate::data::poses::{mirrored, relative_pose};
use crate::data::resize::pyramid;
use crate::error::{Error, Result};
use crate::tensor::image_io::load_rgb;
use crate::tensor::{Rng, Tensor};

/// Number of scales of the image pyramid (spec §0).
pub const NUM_SCALES: usize = 4;

/// Loader settings.
#[derive(Clone, Debug, PartialEq)]
pub struct LoaderOptions {
    /// Training size (scale 0), e.g. 192 × 640. Both must be divisible by 8.
    pub height: usize,
    pub width: usize,
    pub batch_size: usize,
    pub shuffle: bool,
    /// Flip and colour jitter (training only).
    pub augment: bool,
    pub drop_last: bool,
    pub seed: u64,
    /// Batches prepared ahead of the consumer.
    pub prefetch: usize,
    /// Load the ground-truth depth of the centre frame when the data set has it.
    pub load_depth: bool,
    /// Which part of every batch this process loads (data-parallel training).
    pub shard: DataShard,
}

/// Shard `index` of `count` equal shards of every global batch: the global batch holds
/// `count · batch_size` samples of the epoch order and shard i is its i-th run of
/// `batch_size`, so the shards together are exactly the batch one process would load at
/// batch size `count · batch_size` (same samples, same per-sample augmentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DataShard {
    /// This shard, `0..count`.
    pub index: usize,
    /// Number of shards (ranks).
    pub count: usize,
}

impl DataShard {
    /// The whole batch (one process).
    pub const WHOLE: DataShard = DataShard { index: 0, count: 1 };
}

impl LoaderOptions {
    /// Training defaults of spec §4.1 (192×640, batch 6, shuffle, augment, drop_last).
    pub fn train(seed: u64) -> Self {
        LoaderOptions {
            height: 192,
            width: 640,
            batch_size: 6,
            shuffle: true,
            augment: true,
            drop_last: true,
            seed,
            prefetch: 2,
            load_depth: false,
            shard: DataShard::WHOLE,
        }
    }

    /// Evaluation: no shuffle, no augmentation, batch 1, ground truth loaded.
    pub fn eval() -> Self {
        LoaderOptions {
            batch_size: 1,
            shuffle: false,
            augment: false,
            drop_last: false,
            load_depth: true,
            ..LoaderOptions::train(0)
        }
    }
}

/// One decoded sample (views in order [0, −1, +1]).
#[derive(Clone, Debug)]
pub struct Sample {
    /// Raw (un-augmented, possibly flipped) images `[3, H/2^s, W/2^s]`: `color[view][scale]`.
    pub color: [[Tensor; NUM_SCALES]; 3],
    /// Network inputs (colour-jittered when augmenting): `color_aug[view][scale]`.
    pub color_aug: [[Tensor; NUM_SCALES]; 3],
    /// Pixel intrinsics per scale.
    pub k: [Intrinsics; NUM_SCALES],
    /// Ground-truth depth `[H_gt, W_gt]` of the centre frame at its native resolution (flipped
    /// with the sample), if loaded.
    pub depth_gt: Option<Tensor>,
    /// Camera-to-world poses of the views (not flipped), if the data set has them.
    pub poses: Option<[Matrix4<f64>; 3]>,
    pub flipped: bool,
    /// Index in the data set.
    pub index: usize,
}

impl Sample {
    /// The ground-truth `[T_{0→−1}, T_{0→+1}]` of this sample's images, `T_{0→f} = P_f⁻¹·P_0`
    /// from the camera-to-world poses (spec §2.10 / §6.5: it maps points in camera 0's frame into
    /// camera f's), mirrored ([`mirrored`]) when the images were flipped. `None` when the data set
    /// has no poses.
    pub fn relative_poses(&self) -> Option<[Matrix4<f64>; 2]> {
        let p = self.poses.as_ref()?;
        Some([1, 2].map(|f| {
            let t = relative_pose(&p[0], &p[f]);
            if self.flipped { mirrored(&t) } else { t }
        }))
    }
}

/// A batch, stacked for the networks.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Per scale `[B, 3 (views 0, −1, +1), 3, H/2^s, W/2^s]`; reshape to `[3B, 3, h, w]` for the
    /// encoder (sample-major, spec §0).
    pub color: Vec<Tensor>,
    pub color_aug: Vec<Tensor>,
    /// Per scale `[B, 4, 4]` K and K⁻¹.
    pub k: Vec<Tensor>,
    pub inv_k: Vec<Tensor>,
    /// Per sample (native resolution; sizes may differ between samples).
    pub depth_gt: Vec<Option<Tensor>>,
    /// `[B, 3, 4, 4]` camera-to-world poses when every sample has them.
    pub poses: Option<Tensor>,
    pub indices: Vec<usize>,
    pub samples: Vec<Sample>,
}

fn load_image(path: &std::path::Path, origin: &str) -> Result<Tensor> {
    load_rgb(path).map_err(|e| match e {
        Error::Image { path, reason } => Error::Image {
            path,
            reason: format!("{reason} (needed by {origin})"),
        },
        Error::Io { path, source } => Error::Image {
            path,
            reason: format!("{source} (needed by {origin})"),
        },
        e => e,
    })
}

/// The top `⌊keep · H⌉` rows (at least 1) of a `[C, H, W]` image.
pub fn crop_top_rows(img: &Tensor, keep: f64) -> Tensor {
    let h = img.shape()[1];
    let rows = ((keep * h as f64).round() as usize).clamp(1, h);
    img.slice(1, 0, rows)
}

/// Decodes one item: pyramid, flip, jitter, intrinsics (flip mirrors cx; identity for cx = 0.5).
pub fn load_sample(
    item: &FrameItem,
    index: usize,
    opts: &LoaderOptions,
    rng: &mut Rng,
) -> Result<Sample> {
    let (h, w) = (opts.height, opts.width);
    if h % 8 != 0 || w % 8 != 0 || h == 0 || w == 0 {
        return Err(Error::Config(format!(
            "training size {w}×{h} must be positive multiples of 8 (4 scales)"
        )));
    }
    let flip = opts.augment && rng.next_f64() < 0.5;
    let jitter = opts.augment && rng.next_f64() < 0.5;
    let jit: [Option<ColorJitter>; 3] =
        std::array::from_fn(|_| jitter.then(|| ColorJitter::sample(rng)));
    let mut color: Vec<[Tensor; NUM_SCALES]> = Vec::with_capacity(3);
    let mut color_aug: Vec<[Tensor; NUM_SCALES]> = Vec::with_capacity(3);
    for (v, path) in item.frames.iter().enumerate() {
        let mut img = load_image(path, &item.origin)?;
        if let Some(keep) = item.keep_rows {
            img = crop_top_rows(&img, keep);
        }
        let mut p = pyramid(&img, h, w, NUM_SCALES);
        if flip {
            p = p.iter().map(Tensor::flip_last_axis).collect();
        }
        let aug: Vec<Tensor> = match &jit[v] {
            Some(j) => p.iter().map(|t| j.apply(t)).collect(),
            None => p.clone(),
        };
        color.push(p.try_into().expect("4 scales"));
        color_aug.push(aug.try_into().expect("4 scales"));
    }
    let n = if flip {
        item.intrinsics.flipped_normalised()
    } else {
        item.intrinsics
    };
    let k: [Intrinsics; NUM_SCALES] =
        std::array::from_fn(|s| Intrinsics::from_normalised(&n, w >> s, h >> s));
    let depth_gt = match (&item.depth, opts.load_depth) {
        (Some(src), true) => {
            let d = src.load()?;
            Some(if flip { d.flip_last_axis() } else { d })
        }
        _ => None,
    };
    Ok(Sample {
        color: color.try_into().expect("3 views"),
        color_aug: color_aug.try_into().expect("3 views"),
        k,
        depth_gt,
        poses: item.poses,
        flipped: flip,
        index,
    })
}

/// Stacks samples into a batch.
///
/// # Panics
/// If `samples` is empty.
pub fn collate(samples: Vec<Sample>) -> Batch {
    assert!(!samples.is_empty(), "collate: empty batch");
    let b = samples.len();
    let stack = |get: &dyn Fn(&Sample, usize) -> &Tensor, s: usize| {
        let shape = get(&samples[0], 0).shape().to_vec();
        let mut data = Vec::with_capacity(b * 3 * shape.iter().product::<usize>());
        for smp in &samples {
            for v in 0..3 {
                data.extend_from_slice(get(smp, v).data());
            }
        }
        let _ = s;
        Tensor::from_vec(&[b, 3, shape[0], shape[1], shape[2]], data)
    };
    let color = (0..NUM_SCALES)
        .map(|s| stack(&|x: &Sample, v| &x.color[v][s], s))
        .collect();
    let color_aug = (0..NUM_SCALES)
        .map(|s| stack(&|x: &Sample, v| &x.color_aug[v][s], s))
        .collect();
    let mats = |inv: bool| -> Vec<Tensor> {
        (0..NUM_SCALES)
            .map(|s| {
                let parts: Vec<Tensor> = samples
                    .iter()
                    .map(|x| {
                        if inv {
                            x.k[s].inv_k_tensor(1)
                        } else {
                            x.k[s].k_tensor(1)
                        }
                    })
                    .collect();
                Tensor::concat(&parts.iter().collect::<Vec<_>>(), 0)
            })
            .collect()
    };
    let poses = if samples.iter().all(|s| s.poses.is_some()) {
        let mut d = Vec::with_capacity(b * 48);
        for s in &samples {
            for m in s.poses.as_ref().unwrap() {
                d.extend_from_slice(matrix_to_tensor(m, 1).data());
            }
        }
        Some(Tensor::from_vec(&[b, 3, 4, 4], d))
    } else {
        None
    };
    Batch {
        color,
        color_aug,
        k: mats(false),
        inv_k: mats(true),
        depth_gt: samples.iter().map(|s| s.depth_gt.clone()).collect(),
        poses,
        indices: samples.iter().map(|s| s.index).collect(),
        samples,
    }
}

/// The sample order of `epoch` (a seeded Fisher–Yates shuffle when `shuffle`).
pub fn epoch_order(n: usize, opts: &LoaderOptions, epoch: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    if opts.shuffle {
        let mut rng = Rng::new(opts.seed).fork(0x5eed_0000 + epoch);
        for i in (1..n).rev() {
            order.swap(i, rng.below(i + 1));
        }
    }
    order
}

/// Builds batch `b` of an epoch (decoding its samples in parallel).
pub fn make_batch(
    ds: &dyn Dataset,
    order: &[usize],
    b: usize,
    opts: &LoaderOptions,
    epoch: u64,
) -> Result<Batch> {
    let global = opts.batch_size * opts.shard.count;
    let lo = (b * global + opts.shard.index * opts.batch_size).min(order.len());
    let hi = (lo + opts.batch_size).min(order.len());
    let samples = order[lo..hi]
        .par_iter()
        .map(|&i| {
            let mut rng = Rng::new(opts.seed).fork((epoch << 32) ^ i as u64);
            let item = ds.item(i)?;
            load_sample(&item, i, opts, &mut rng)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(collate(samples))
}

/// Number of (global) batches per epoch.
pub fn batches_per_epoch(n: usize, opts: &LoaderOptions) -> usize {
    let global = opts.batch_size * opts.shard.count;
    if opts.drop_last {
        n / global
    } else {
        n.div_ceil(global)
    }
}

/// Iterator over the batches of one epoch, produced by a background thread `prefetch` batches
/// ahead. An error ends the epoch after it is returned.
pub struct EpochLoader {
    rx: Receiver<Result<Batch>>,
    handle: Option<JoinHandle<()>>,
}

impl EpochLoader {
    /// Starts producing the batches of `epoch`.
    pub fn start(ds: Arc<dyn Dataset>, opts: LoaderOptions, epoch: u64) -> Result<EpochLoader> {
        Self::start_from(ds, opts, epoch, 0)
    }

    /// Starts producing the batches of `epoch` from batch index `first` on (resuming inside an
    /// epoch: the order and augmentation are those of the uninterrupted epoch).
    pub fn start_from(
        ds: Arc<dyn Dataset>,
        opts: LoaderOptions,
        epoch: u64,
        first: usize,
    ) -> Result<EpochLoader> {
        if opts.batch_size == 0 {
            return Err(Error::Config("batch size must be ≥ 1".into()));
        }
        if opts.shard.count > 1 && !opts.drop_last {
            // A last partial global batch would leave some shards short or empty.
            return Err(Error::Config(format!(
                "a batch split into {} shards needs drop_last (equal shards)",
                opts.shard.count
            )));
        }
        let (tx, rx) = sync_channel(opts.prefetch.max(1));
        let handle = std::thread::spawn(move || {
            let order = epoch_order(ds.len(), &opts, epoch);
            for b in first..batches_per_epoch(ds.len(), &opts) {
                let r = make_batch(ds.as_ref(), &order, b, &opts, epoch);
                let stop = r.is_err();
                if tx.send(r).is_err() || stop {
                    return;
                }
            }
        });
        Ok(EpochLoader {
            rx,
            handle: Some(handle),
        })
    }
}

impl Iterator for EpochLoader {
    type Item = Result<Batch>;
    fn next(&mut self) -> Option<Self::Item> {
        match self.rx.recv() {
            Ok(b) => Some(b),
            Err(_) => {
                if let Some(h) = self.handle.take() {
                    let _ = h.join();
                }
                None
            }
        }
    }
}
