//! Data sets: KITTI raw and odometry, users' own video folders, split files, velodyne ground
//! truth, augmentation, and the built-in synthetic driving world. Each data set gives its camera
//! as a normalised [`crate::camera::Intrinsics`].
//!
//! | module | what |
//! |---|---|
//! | [`calib`] | KITTI calibration files (`key: values`), [`calib::KittiRawCalib`], intrinsics from a calibration file |
//! | [`split`] | Monodepth2 split files `folder frame side` |
//! | [`velodyne`] | `.bin` scans and `generate_depth_map` (§6.3) |
//! | [`npy`], [`zip`], [`pickle`] | `.npy` / `.npz` without Python, numpy object arrays |
//! | [`pth`] | PyTorch `torch.save` state dicts (the official `.pth` checkpoints), no code run |
//! | [`gt`] | `gt_depths.npz` read/write and the Eigen GT export |
//! | [`depth_png`] | 16-bit depth PNG (`depth · scale`, 0 = invalid) |
//! | [`maps`] | prediction files: `.npy` / `.npz` stacks, object arrays, folders of per-frame `.npy` |
//! | [`poses`] | KITTI 3×4 / TUM / 4×4 trajectories, relative poses |
//! | [`dataset`] | the [`Dataset`] trait and [`FrameItem`] every data set kind produces |
//! | [`kitti_raw`] | KITTI raw (Monodepth2 layout) |
//! | [`kitti_odom`] | KITTI odometry sequences with poses |
//! | [`folder`] | own videos: frames + `intrinsics.txt` (+ `poses.txt`, `depth/`) |
//! | [`cityscapes`] | Cityscapes sequences: 30-frame snippets, camera JSON intrinsics, the ego-car hood crop |
//! | [`visp`] | ViSP Castle-simu reader and converter to a folder data set |
//! | [`resize`], [`augment`] | Lanczos-3 pyramid, nearest depth resize, flip, colour jitter |
//! | [`pipeline`] | [`pipeline::Sample`], [`pipeline::Batch`], the prefetching [`pipeline::EpochLoader`] |
//! | [`synth`] | `tcdepth synth`: the procedural driving world and its KITTI-format writer |
//! | [`tcm_sequence`] | the sequences of `tcdepth tcm`: images, camera, poses, target and source ground-truth depth |
//! | [`cli`] | clap arguments of `synth` and `export-gt` |

pub mod augment;
pub mod calib;
pub mod cityscapes;
pub mod cli;
pub mod dataset;
pub mod depth_png;
pub mod folder;
pub mod gt;
pub mod kitti_odom;
pub mod kitti_raw;
pub mod maps;
pub mod npy;
pub mod pickle;
pub mod pipeline;
pub mod poses;
pub mod pth;
pub mod resize;
pub mod split;
pub mod synth;
pub mod tcm_sequence;
pub mod velodyne;
pub mod visp;
pub mod zip;

pub use dataset::{Dataset, DatasetKind, DepthSource, FRAME_IDS, FrameItem, Subset, open_dataset};
pub use folder::FolderDataset;
pub use kitti_odom::{KittiOdom, OdomSequence};
pub use kitti_raw::KittiRaw;
pub use pipeline::{Batch, EpochLoader, LoaderOptions, Sample};
pub use split::{Side, SplitEntry};
