//! Users' own videos (`--dataset folder`): a directory of frames in order plus intrinsics.
//!
//! ```text
//! <dir>/images/*.{png,jpg,jpeg,pgm,ppm}  frames, in file-name order (zero-pad the numbers!);
//!                                        without an images/ folder, the image files in <dir> itself
//! <dir>/intrinsics.txt   `fx fy cx cy` in pixels of the frames' native size, or a 3×3 K (3 lines);
//!                        `#` comments allowed
//! <dir>/poses.txt        optional: one camera-to-world pose per frame, KITTI (12 numbers, 3×4
//!                        row-major) or TUM (`t tx ty tz qx qy qz qw`); lines in frame order
//! <dir>/depth/<stem>.png optional: 16-bit depth for the frame with the same file stem,
//!                        depth = value / scale, 0 = invalid; scale = 256 (KITTI) unless
//!                        <dir>/depth/scale.txt holds another number
//! ```
//! Every frame with both neighbours is a sample (first and last too with `include_ends`, their
//! missing neighbour replaced by the centre frame).

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;

use crate::camera::Intrinsics;
use crate::data::dataset::{Dataset, DepthSource, FrameItem};
use crate::data::depth_png::KITTI_DEPTH_SCALE;
use crate::data::poses::read_poses_auto;
use crate::error::{Error, Result};

const IMAGE_EXTS: [&str; 5] = ["png", "jpg", "jpeg", "pgm", "ppm"];

/// An own-video folder.
#[derive(Clone, Debug)]
pub struct FolderDataset {
    pub dir: PathBuf,
    pub frames: Vec<PathBuf>,
    /// Pixel intrinsics at `size`.
    pub k: Intrinsics,
    pub size: (usize, usize),
    pub poses: Option<Vec<Matrix4<f64>>>,
    /// Depth file per frame (None where missing) and its scale.
    pub depth: Option<(Vec<Option<PathBuf>>, f64)>,
    pub samples: Vec<usize>,
}

/// Parses `intrinsics.txt`: 4 numbers `fx fy cx cy`, or 9 numbers of a 3×3 K.
pub fn parse_intrinsics(text: &str, path: &Path) -> Result<Intrinsics> {
    let mut v = Vec::new();
    let mut last = 0;
    for (i, raw) in text.lines().enumerate() {
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        last = i + 1;
        for t in l.split_whitespace() {
            let x: f64 = t
                .parse()
                .map_err(|_| Error::parse(path, i + 1, format!("{t:?} is not a number")))?;
            v.push(x);
        }
    }
    let k = match v.len() {
        4 => Intrinsics {
            fx: v[0],
            fy: v[1],
            cx: v[2],
            cy: v[3],
        },
        9 => {
            if v[1] != 0.0 || v[3] != 0.0 || v[6] != 0.0 || v[7] != 0.0 || v[8] != 1.0 {
                return Err(Error::parse(
                    path,
                    last,
                    format!("3×3 K must be [[fx 0 cx] [0 fy cy] [0 0 1]], got {v:?}"),
                ));
            }
            Intrinsics {
                fx: v[0],
                fy: v[4],
                cx: v[2],
                cy: v[5],
            }
        }
        n => {
            return Err(Error::parse(
                path,
                last,
                format!("expected `fx fy cx cy` (4 numbers) or a 3×3 K (9), got {n} numbers"),
            ));
        }
    };
    if !(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite()) {
        return Err(Error::parse(
            path,
            last,
            format!("focal lengths must be positive: {k:?}"),
        ));
    }
    Ok(k)
}

/// The image files (`.png`, `.jpg`, `.jpeg`, `.pgm`, `.ppm`, any case) directly in `dir`, sorted by
/// file name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v = Vec::new();
    for e in rd {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .unwrap_or_default();
        if p.is_file() && IMAGE_EXTS.contains(&ext.as_str()) {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

/// The (width, height) every frame shares, read from the file headers (one camera: the
/// intrinsics hold at one size).
///
/// # Errors
/// [`Error::Image`] for an unreadable header, [`Error::Data`] naming the first frame whose size
/// differs from the first frame's.
fn same_size(frames: &[PathBuf]) -> Result<(usize, usize)> {
    let dims = |p: &PathBuf| {
        image::image_dimensions(p).map_err(|e| Error::Image {
            path: p.clone(),
            reason: e.to_string(),
        })
    };
    let first = dims(&frames[0])?;
    for f in &frames[1..] {
        let d = dims(f)?;
        if d != first {
            return Err(Error::Data(format!(
                "{} is {}×{} but {} is {}×{}: all frames of a folder data set must have one size \
                 (one camera; resize them all, e.g. with ffmpeg's -vf scale=W:H, and scale \
                 intrinsics.txt with them)",
                f.display(),
                d.0,
                d.1,
                frames[0].display(),
                first.0,
                first.1
            )));
        }
    }
    Ok((first.0 as usize, first.1 as usize))
}

/// The number in a frame or prediction file's name: the last run of ASCII digits of its stem
/// (`Image_0001.png` → 1, `frame-12.jpg` → 12, `000005.png` → 5, `frame_0003_depth.npy` → 3);
/// `None` without digits.
pub fn frame_number(path: &Path) -> Option<usize> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// The frame numbers of a sequence's image files (frame i = `images[i]`, file-name order): the
/// one rule by which `predict` names and `tcm` finds per-frame files. When every image has a
/// number ([`frame_number`]) and no two share one, frame i's number is its image's (a folder
/// `Image_0001.png … Image_0040.png` gives 1 … 40, so `Image_0001_depth.npy` is frame 0);
/// otherwise frame i's number is i.
pub fn frame_numbers(images: &[PathBuf]) -> Vec<usize> {
    let nums: Option<Vec<usize>> = images.iter().map(|p| frame_number(p)).collect();
    if let Some(n) = nums {
        let mut sorted = n.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() == n.len() {
            return n;
        }
    }
    (0..images.len()).collect()
}

/// The stem `predict` gives the per-frame outputs of `image` when its frame number is `number`
/// ([`frame_numbers`]): the image's own stem when that already carries the number, else the stem
/// with `_f<number>` appended, so that [`frame_number`] of every output is the frame's number.
pub fn output_stem(image: &Path, number: usize) -> String {
    let stem = image
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    if frame_number(image) == Some(number) {
        stem
    } else if stem.is_empty() {
        format!("{number:06}")
    } else {
        format!("{stem}_f{number:06}")
    }
}

impl FolderDataset {
    /// Opens an own-video folder (see the module docs).
    pub fn open(dir: &Path, include_ends: bool) -> Result<FolderDataset> {
        let img_dir = if dir.join("images").is_dir() {
            dir.join("images")
        } else {
            dir.to_path_buf()
        };
        let frames = list_images(&img_dir)?;
        if frames.is_empty() {
            return Err(Error::Data(format!(
                "{}: no frames (.png/.jpg/.pgm/.ppm)",
                img_dir.display()
            )));
        }
        let kp = dir.join("intrinsics.txt");
        if !kp.is_file() {
            return Err(Error::Data(format!(
                "{}: missing; a folder data set needs its camera's intrinsics there: one line                  `fx fy cx cy` in pixels of the frames' size, or a 3×3 K (see the README's                  own-video section)",
                kp.display()
            )));
        }
        let ktext = std::fs::read_to_string(&kp).map_err(|e| Error::io(&kp, e))?;
        let k = parse_intrinsics(&ktext, &kp)?;
        let (w, h) = same_size(&frames)?;
        let pp = dir.join("poses.txt");
        let poses = if pp.is_file() {
            let p = read_poses_auto(&pp)?;
            if p.len() != frames.len() {
                return Err(Error::Data(format!(
                    "{}: {} poses for {} frames",
                    pp.display(),
                    p.len(),
                    frames.len()
                )));
            }
            Some(p.into_iter().map(|s| s.pose).collect())
        } else {
            None
        };
        let dd = dir.join("depth");
        let depth = if dd.is_dir() {
            let sp = dd.join("scale.txt");
            let scale = if sp.is_file() {
                let t = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
                let s: f64 = t
                    .trim()
                    .parse()
                    .map_err(|_| Error::parse(&sp, 1, format!("{:?} is not a number", t.trim())))?;
                if !(s > 0.0 && s.is_finite()) {
                    return Err(Error::parse(&sp, 1, format!("scale {s} must be positive")));
                }
                s
            } else {
                KITTI_DEPTH_SCALE
            };
            let files = frames
                .iter()
                .map(|f| {
                    let stem = f.file_stem().unwrap_or_default();
                    let p = dd.join(stem).with_extension("png");
                    p.is_file().then_some(p)
                })
                .collect();
            Some((files, scale))
        } else {
            None
        };
        let n = frames.len();
        let samples: Vec<usize> = if include_ends {
            (0..n).collect()
        } else {
            (1..n.saturating_sub(1)).collect()
        };
        if samples.is_empty() {
            return Err(Error::Data(format!(
                "{}: {n} frame(s): need at least 3 for a triplet",
                img_dir.display()
            )));
        }
        Ok(FolderDataset {
            dir: dir.to_path_buf(),
            frames,
            k,
            size: (w, h),
            poses,
            depth,
            samples,
        })
    }
}

impl Dataset for FolderDataset {
    fn len(&self) -> usize {
        self.samples.len()
    }

    fn item(&self, i: usize) -> Result<FrameItem> {
        let f = self.samples[i];
        let n = self.frames.len();
        let idx = [
            f,
            f.checked_sub(1).unwrap_or(f),
            if f + 1 < n { f + 1 } else { f },
        ];
        Ok(FrameItem {
            frames: idx.map(|j| self.frames[j].clone()),
            intrinsics: self.k.normalised(self.size.0, self.size.1),
            depth: self.depth.as_ref().and_then(|(files, scale)| {
                files[f].clone().map(|path| DepthSource::Png {
                    path,
                    scale: *scale,
                })
            }),
            poses: self.poses.as_ref().map(|p| idx.map(|j| p[j])),
            origin: self.frames[f].display().to_string(),
            keep_rows: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rule_maps_file_names_to_frames() {
        let num = |s: &str| frame_number(Path::new(s));
        assert_eq!(num("Image_0001.png"), Some(1));
        assert_eq!(num("frame-12.jpg"), Some(12));
        assert_eq!(num("000005.png"), Some(5));
        assert_eq!(num("d/Image_0001_depth.npy"), Some(1));
        assert_eq!(num("0000000042.npy"), Some(42));
        assert_eq!(num("disp.npy"), None);
        let paths = |v: &[&str]| v.iter().map(PathBuf::from).collect::<Vec<_>>();
        let phone = paths(&["Image_0001.png", "Image_0002.png", "Image_0003.png"]);
        assert_eq!(frame_numbers(&phone), [1, 2, 3]);
        let kitti = paths(&["000000.png", "000001.png", "000002.png"]);
        assert_eq!(frame_numbers(&kitti), [0, 1, 2]);
        // Sorted by name, numbered by name: frame-12 before frame-9 keeps its 12.
        let mixed = paths(&["frame-12.jpg", "frame-9.jpg"]);
        assert_eq!(frame_numbers(&mixed), [12, 9]);
        // Repeated or missing numbers: positions.
        assert_eq!(frame_numbers(&paths(&["a.png", "b1.png"])), [0, 1]);
        assert_eq!(frame_numbers(&paths(&["x1.png", "y1.png"])), [0, 1]);
        // predict's output names carry the number tcm looks for.
        for (img, n) in [
            ("Image_0001.png", 1),
            ("a.png", 0),
            ("x1.png", 1),
            ("y1.png", 1),
        ] {
            let stem = output_stem(Path::new(img), n);
            let out = format!("{stem}_depth.npy");
            assert_eq!(frame_number(Path::new(&out)), Some(n), "{img} → {out}");
        }
        assert_eq!(output_stem(Path::new("Image_0001.png"), 1), "Image_0001");
        assert_eq!(output_stem(Path::new("a.png"), 0), "a_f000000");
    }

    #[test]
    fn intrinsics_formats() {
        let p = Path::new("k.txt");
        let k = parse_intrinsics("# c\n700 700 320 240\n", p).unwrap();
        assert_eq!((k.fx, k.cy), (700.0, 240.0));
        let k = parse_intrinsics("700 0 320\n0 710 240\n0 0 1\n", p).unwrap();
        assert_eq!((k.fy, k.cx), (710.0, 320.0));
        let e = parse_intrinsics("700 700 320\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("k.txt:1") && e.contains("3 numbers"), "{e}");
        let e = parse_intrinsics("700 7o0 320 240\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("\"7o0\""), "{e}");
        assert!(parse_intrinsics("-1 700 320 240", p).is_err());
    }
}
