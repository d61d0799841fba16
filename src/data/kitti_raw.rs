//! KITTI raw drives in the Monodepth2 layout (spec §6.1) read through a split file (§6.2).
//!
//! ```text
//! <root>/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt
//! <root>/<date>/<date>_drive_<dddd>_sync/image_0{2,3}/data/<%010d>.{png,jpg}
//! <root>/<date>/<date>_drive_<dddd>_sync/velodyne_points/data/<%010d>.bin
//! ```
//! Intrinsics are Monodepth2's normalised default (§6.4) unless [`KittiRaw::calib_intrinsics`] is
//! set, in which case `P_rect_0c` normalised by `S_rect_0c` of the date folder is used.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::camera::{Intrinsics, KITTI_NORMALISED};
use crate::data::calib::CalibFile;
use crate::data::dataset::{Dataset, DepthSource, FrameItem};
use crate::data::gt::date_of;
use crate::data::split::{SplitEntry, read_split};
use crate::error::{Error, Result};

/// A KITTI raw data set (root + split).
#[derive(Clone, Debug)]
pub struct KittiRaw {
    pub root: PathBuf,
    pub split_path: PathBuf,
    pub entries: Vec<SplitEntry>,
    /// Use each date's calibration instead of the default normalised K.
    pub calib_intrinsics: bool,
    calib_k: BTreeMap<(String, usize), Intrinsics>,
}

/// The image file of `frame` in `<root>/<folder>/image_0c/data/`, `.png` if it exists, else `.jpg`
/// (`.png` is returned when neither exists, for error messages).
pub fn raw_image_path(root: &Path, folder: &str, frame: usize, cam: usize) -> PathBuf {
    let dir = root.join(folder).join(format!("image_{cam:02}/data"));
    let png = dir.join(format!("{frame:010}.png"));
    if png.is_file() {
        return png;
    }
    let jpg = dir.join(format!("{frame:010}.jpg"));
    if jpg.is_file() { jpg } else { png }
}

impl KittiRaw {
    /// Opens `root` with the samples of `split`; every line's centre frame must exist (else an
    /// error `split:line: … does not exist`).
    pub fn open(root: &Path, split: &Path) -> Result<KittiRaw> {
        let entries = read_split(split)?;
        if entries.is_empty() {
            return Err(Error::Data(format!("{}: split is empty", split.display())));
        }
        for e in &entries {
            let p = raw_image_path(root, &e.folder, e.frame, e.side.camera());
            if !p.is_file() {
                return Err(Error::parse(
                    split,
                    e.line,
                    format!("frame `{e}`: {} does not exist", p.display()),
                ));
            }
        }
        Ok(KittiRaw {
            root: root.to_path_buf(),
            split_path: split.to_path_buf(),
            entries,
            calib_intrinsics: false,
            calib_k: BTreeMap::new(),
        })
    }

    /// Switches to per-date calibrated intrinsics (reads each date's `calib_cam_to_cam.txt` now).
    pub fn with_calib_intrinsics(mut self) -> Result<KittiRaw> {
        for e in &self.entries {
            let date = date_of(&e.folder).to_string();
            let cam = e.side.camera();
            if self.calib_k.contains_key(&(date.clone(), cam)) {
                continue;
            }
            let c = CalibFile::read(&self.root.join(&date).join("calib_cam_to_cam.txt"))?;
            let p = c.mat3x4(&format!("P_rect_{cam:02}"))?;
            let (w, h) = c.size(&format!("S_rect_{cam:02}"))?;
            let image = raw_image_path(&self.root, &e.folder, e.frame, cam);
            if let Ok((iw, ih)) = image::image_dimensions(&image) {
                c.check_image_size(
                    &format!("S_rect_{cam:02}"),
                    &image,
                    (iw as usize, ih as usize),
                )?;
            }
            let k = crate::data::calib::intrinsics_from_projection(&p);
            self.calib_k.insert((date, cam), k.normalised(w, h));
        }
        self.calib_intrinsics = true;
        Ok(self)
    }

    /// Image files of sample `i` in view order [0, −1, +1]; a neighbour that does not exist
    /// (drive boundary) is replaced by the centre frame (spec §4.2).
    pub fn triplet_paths(&self, i: usize) -> [PathBuf; 3] {
        let e = &self.entries[i];
        let cam = e.side.camera();
        let centre = raw_image_path(&self.root, &e.folder, e.frame, cam);
        let neighbour = |f: Option<usize>| {
            f.map(|f| raw_image_path(&self.root, &e.folder, f, cam))
                .filter(|p| p.is_file())
                .unwrap_or_else(|| centre.clone())
        };
        let prev = neighbour(e.frame.checked_sub(1));
        let next = neighbour(e.frame.checked_add(1));
        [centre, prev, next]
    }

    /// The velodyne scan of sample `i`.
    pub fn velodyne_path(&self, i: usize) -> PathBuf {
        let e = &self.entries[i];
        self.root
            .join(&e.folder)
            .join("velodyne_points/data")
            .join(format!("{:010}.bin", e.frame))
    }
}

impl Dataset for KittiRaw {
    fn len(&self) -> usize {
        self.entries.len()
    }

    fn item(&self, i: usize) -> Result<FrameItem> {
        let e = &self.entries[i];
        let date = date_of(&e.folder);
        let intrinsics = if self.calib_intrinsics {
            self.calib_k[&(date.to_string(), e.side.camera())]
        } else {
            KITTI_NORMALISED
        };
        let velo = self.velodyne_path(i);
        let depth = velo.is_file().then(|| DepthSource::Velodyne {
            calib_dir: self.root.join(date),
            bin: velo,
            cam: e.side.camera(),
        });
        Ok(FrameItem {
            frames: self.triplet_paths(i),
            intrinsics,
            depth,
            poses: None,
            origin: format!("{}:{}", self.split_path.display(), e.line),
            keep_rows: None,
        })
    }
}
