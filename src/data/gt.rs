//! Eigen-split ground truth as Monodepth2's `gt_depths.npz` (spec §6.3): key `data`, one float32
//! depth map per test line at the drive's native resolution, in split order, from camera 2's
//! velodyne projection with `vel_depth = True`.
//!
//! Layout written: Monodepth2 does `np.savez_compressed(path, data=np.array(gt_depths))`, so
//! * maps of different sizes (the real Eigen split) become a 1-d **object** array of 2-d `<f4`
//!   arrays — pickled inside the `.npy`, read back by numpy with `allow_pickle=True`;
//! * maps that all share one size (e.g. a synthetic drive) become one `<f4` array `[N, H, W]`.
//!
//! [`GtLayout::Auto`] reproduces exactly that; the reader accepts both layouts (and a single 2-d map).

use std::collections::BTreeMap;
use std::path::Path;

use rayon::prelude::*;

use crate::data::calib::{CalibFile, KittiRawCalib};
use crate::data::kitti_raw::raw_image_path;
use crate::data::maps::maps_from_array;
use crate::data::npy::{NpyArray, read_npz, write_npz};
use crate::data::split::read_split;
use crate::data::velodyne::{DepthMapOptions, generate_depth_map, read_velodyne};
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// How [`write_gt_depths`] stores the maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GtLayout {
    /// What `np.array(list_of_maps)` gives: stacked if all shapes agree, else an object array.
    Auto,
    /// Always a 1-d object array.
    Object,
}

/// Writes depth maps (`[H, W]` each) as a Monodepth2-style `gt_depths.npz` (deflated).
///
/// # Panics
/// If a tensor is not 2-d.
pub fn write_gt_depths(path: &Path, depths: &[Tensor], layout: GtLayout) -> Result<()> {
    for d in depths {
        assert_eq!(
            d.ndim(),
            2,
            "write_gt_depths: maps must be [H, W], got {:?}",
            d.shape()
        );
    }
    let same = depths.windows(2).all(|w| w[0].shape() == w[1].shape());
    let arr = if layout == GtLayout::Auto && same && !depths.is_empty() {
        let (h, w) = (depths[0].shape()[0], depths[0].shape()[1]);
        let mut data = Vec::with_capacity(depths.len() * h * w);
        for d in depths {
            data.extend_from_slice(d.data());
        }
        NpyArray::f32(&[depths.len(), h, w], data)
    } else {
        NpyArray::object(
            depths
                .iter()
                .map(|d| NpyArray::f32(d.shape(), d.data().to_vec()))
                .collect(),
        )
    };
    write_npz(path, &[("data", &arr)], true)
}

/// Reads the maps of a `gt_depths.npz` (either layout, and the other map layouts
/// [`maps_from_array`] accepts) as `[H, W]` tensors.
pub fn read_gt_depths(path: &Path) -> Result<Vec<Tensor>> {
    let arrays = read_npz(path)?;
    let Some((_, a)) = arrays.into_iter().find(|(n, _)| n == "data") else {
        return Err(Error::Data(format!("{}: no array `data`", path.display())));
    };
    maps_from_array(&a, &format!("{}: `data`", path.display()))
}

/// Computes the LiDAR ground truth of every line of a KITTI-raw split (like Monodepth2's
/// `export_gt_depth.py --split eigen`): camera and depth kind from `opts` (use
/// [`DepthMapOptions::eigen_gt`] for the official file). Runs in parallel; keeps split order.
pub fn eigen_gt_depths(root: &Path, split: &Path, opts: &DepthMapOptions) -> Result<Vec<Tensor>> {
    let entries = read_split(split)?;
    let mut calibs: BTreeMap<String, KittiRawCalib> = BTreeMap::new();
    for e in &entries {
        let date = date_of(&e.folder);
        if !calibs.contains_key(date) {
            let dir = root.join(date);
            let c2c = CalibFile::read(&dir.join("calib_cam_to_cam.txt"))?;
            let image = raw_image_path(root, &e.folder, e.frame, 2);
            if let Ok((w, h)) = image::image_dimensions(&image) {
                c2c.check_image_size("S_rect_02", &image, (w as usize, h as usize))?;
            }
            let v2c = CalibFile::read(&dir.join("calib_velo_to_cam.txt"))?;
            calibs.insert(date.to_string(), KittiRawCalib::from_files(&c2c, &v2c)?);
        }
    }
    entries
        .par_iter()
        .map(|e| {
            let velo = root
                .join(&e.folder)
                .join("velodyne_points/data")
                .join(format!("{:010}.bin", e.frame));
            if !velo.is_file() {
                return Err(Error::parse(
                    split,
                    e.line,
                    format!("velodyne file {} does not exist", velo.display()),
                ));
            }
            let pts = read_velodyne(&velo)?;
            let map = generate_depth_map(&calibs[date_of(&e.folder)], &pts, opts);
            if !map.data().iter().any(|&d| d > 0.0) {
                return Err(Error::parse(
                    split,
                    e.line,
                    format!(
                        "none of the {} points of {} projects into the image: is the \
                         calibration of {} right?",
                        pts.len(),
                        velo.display(),
                        root.join(date_of(&e.folder)).display()
                    ),
                ));
            }
            Ok(map)
        })
        .collect()
}

/// Exports `gt_depths.npz` for a split; returns the number of maps written.
pub fn export_gt(root: &Path, split: &Path, out: &Path, opts: &DepthMapOptions) -> Result<usize> {
    let maps = eigen_gt_depths(root, split, opts)?;
    write_gt_atomic(out, &maps)
}

/// The depth maps of every frame of a folder data set (`depth/<stem>.png`, `depth/scale.txt`;
/// [`crate::data::folder`]), in frame order: map i belongs to frame i, as in `predict --folder
/// --stack`.
///
/// # Errors
/// [`Error::Data`] naming the folder without `depth/` or the first frame without a depth file;
/// the PNG reader's errors.
pub fn folder_gt_depths(dir: &Path) -> Result<Vec<Tensor>> {
    let f = crate::data::FolderDataset::open(dir, true)?;
    let Some((files, scale)) = f.depth else {
        return Err(Error::Data(format!(
            "{}: no depth/ folder (ground truth: depth/<frame stem>.png, 16-bit, depth = value \
             / scale, scale in depth/scale.txt or 256)",
            dir.display()
        )));
    };
    files
        .iter()
        .zip(&f.frames)
        .map(|(d, frame)| match d {
            Some(p) => crate::data::depth_png::read_depth_png(p, scale),
            None => Err(Error::Data(format!(
                "{}: no depth file for frame {} (every frame needs one, so that map i is frame i)",
                dir.join("depth")
                    .join(frame.file_stem().unwrap_or_default())
                    .with_extension("png")
                    .display(),
                frame.display()
            ))),
        })
        .collect()
}

/// Exports `gt_depths.npz` of a folder data set ([`folder_gt_depths`]); returns the number of
/// maps written.
pub fn export_folder_gt(dir: &Path, out: &Path) -> Result<usize> {
    let maps = folder_gt_depths(dir)?;
    write_gt_atomic(out, &maps)
}

/// Writes `maps` as `gt_depths.npz` at `out` atomically; returns their number.
fn write_gt_atomic(out: &Path, maps: &[Tensor]) -> Result<usize> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    // Written next to `out` and renamed over it when complete: an interrupted export must not
    // leave a truncated `gt_depths.npz` that a later `eval` would read.
    let mut tmp = out.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    if let Err(e) = write_gt_depths(&tmp, maps, GtLayout::Auto) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, out).map_err(|e| Error::io(out, e))?;
    Ok(maps.len())
}

/// The date folder of `<date>/<drive>` (the first path component).
pub fn date_of(folder: &str) -> &str {
    folder.split('/').next().unwrap_or(folder)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_layouts_roundtrip() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let a = Tensor::from_vec(&[2, 3], vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        let b = Tensor::from_vec(&[1, 2], vec![7.0, 8.0]);
        let p = dir.join("obj.npz");
        write_gt_depths(&p, &[a.clone(), b.clone()], GtLayout::Auto).unwrap();
        let r = read_gt_depths(&p).unwrap();
        assert_eq!(r, vec![a.clone(), b]);
        let p = dir.join("stack.npz");
        write_gt_depths(&p, &[a.clone(), a.clone()], GtLayout::Auto).unwrap();
        let arrays = read_npz(&p).unwrap();
        assert_eq!(arrays[0].1.shape, vec![2, 2, 3]);
        assert_eq!(read_gt_depths(&p).unwrap(), vec![a.clone(), a.clone()]);
        write_gt_depths(&p, &[a.clone(), a.clone()], GtLayout::Object).unwrap();
        assert_eq!(read_npz(&p).unwrap()[0].1.descr(), "|O");
        assert_eq!(read_gt_depths(&p).unwrap(), vec![a.clone(), a]);
    }

    #[test]
    fn other_map_layouts_read_and_bad_shapes_name_the_file() {
        let scratch = tempfile::tempdir().unwrap();
        let p = scratch.path().join("gt.npz");
        let item = NpyArray::f32(&[1, 2, 3], vec![1.0; 6]);
        write_npz(&p, &[("data", &NpyArray::object(vec![item]))], true).unwrap();
        assert_eq!(
            read_gt_depths(&p).unwrap(),
            vec![Tensor::full(&[2, 3], 1.0)]
        );
        write_npz(&p, &[("data", &NpyArray::f32(&[6], vec![1.0; 6]))], true).unwrap();
        let e = read_gt_depths(&p).unwrap_err().to_string();
        assert!(
            e.contains("gt.npz") && e.contains("`data`") && e.contains("[6]"),
            "{e}"
        );
    }
}
