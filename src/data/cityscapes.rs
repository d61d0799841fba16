//! Cityscapes sequences (`--dataset cityscapes`), the layout of the official
//! `leftImg8bit_sequence_trainvaltest.zip` and `camera_trainvaltest.zip`:
//!
//! ```text
//! <root>/leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png
//! <root>/camera/<split>/<city>/<city>_<seq>_<frame>_camera.json
//!        {"intrinsic": {"fx": …, "fy": …, "u0": …, "v0": …}, "extrinsic": {…}}
//! ```
//!
//! * **Snippets**: the frames of one `<city>_<seq>` with consecutive `<frame>` numbers, cut into
//!   blocks of [`SNIPPET_FRAMES`] = 30 counted from the first frame (the official sequences are
//!   30-frame snippets around the annotated 20th frame). A sample is a frame with both neighbours
//!   in its snippet, so triplets never straddle two snippets (28 samples per snippet).
//! * **Intrinsics**: the camera JSON of the frame itself, else that of any frame of the same
//!   `<city>_<seq>` (the official archive holds one per snippet, for the annotated frame).
//!   Missing both is an error naming the expected file.
//! * **Crop**: the bottom [`HOOD_CROP`] = 25 % of every frame is cut off before resizing (2048×1024
//!   → 2048×768), which removes the ego-car's bonnet and the Mercedes star: they move with the
//!   camera, so they photometrically "match" at every depth and teach the network wrong depth
//!   there. The TC-Depth paper compares its Cityscapes row with ManyDepth's, and this is
//!   ManyDepth's preprocessing (the spec gives no crop of its own); ManyDepth trains on it at
//!   512×192 (`--width 512 --height 192`), the aspect ratio of the cropped frame shrunk ×4 and
//!   trimmed to a multiple of 32. The normalised intrinsics refer to the cropped frame
//!   (`fy/768`, `v0/768`).
//! * `split` (the `open_dataset` argument): `None` = `train`; a directory name such as `val` or
//!   `test` (a sub-folder of `leftImg8bit_sequence/`); or a text file listing `<split>/<city>`
//!   folders, one a line (`#` comments allowed).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::camera::Intrinsics;
use crate::data::dataset::{Dataset, FrameItem};
use crate::error::{Error, Result};

/// Frames per official snippet.
pub const SNIPPET_FRAMES: usize = 30;

/// Fraction of rows removed from the bottom of every frame (the ego-car hood; ManyDepth's crop).
pub const HOOD_CROP: f64 = 0.25;

const IMAGE_SUFFIX: &str = "_leftImg8bit.png";

/// One frame file, parsed from its name.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct FrameName {
    city: String,
    seq: String,
    frame: u64,
}

fn parse_name(path: &Path) -> Result<FrameName> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let bad = || {
        Error::Data(format!(
            "{}: not a Cityscapes frame name `<city>_<seq>_<frame>_leftImg8bit.png`",
            path.display()
        ))
    };
    let stem = name.strip_suffix(IMAGE_SUFFIX).ok_or_else(bad)?;
    let mut parts = stem.rsplitn(3, '_');
    let (frame, seq, city) = (
        parts.next().ok_or_else(bad)?,
        parts.next().ok_or_else(bad)?,
        parts.next().ok_or_else(bad)?,
    );
    if city.is_empty() || seq.is_empty() || !seq.bytes().all(|b| b.is_ascii_digit()) {
        return Err(bad());
    }
    let frame = frame.parse::<u64>().map_err(|_| bad())?;
    Ok(FrameName {
        city: city.into(),
        seq: seq.into(),
        frame,
    })
}

/// Reads `intrinsic.{fx, fy, u0, v0}` of a Cityscapes camera JSON.
///
/// # Errors
/// I/O, JSON syntax (with line) and missing or non-positive fields, naming the file.
pub fn read_camera_json(path: &Path) -> Result<Intrinsics> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::parse(path, e.line(), format!("camera JSON: {e}")))?;
    let field = |k: &str| -> Result<f64> {
        v.get("intrinsic")
            .and_then(|i| i.get(k))
            .and_then(|x| x.as_f64())
            .ok_or_else(|| {
                Error::Data(format!(
                    "{}: camera JSON has no number intrinsic.{k}",
                    path.display()
                ))
            })
    };
    let k = Intrinsics {
        fx: field("fx")?,
        fy: field("fy")?,
        cx: field("u0")?,
        cy: field("v0")?,
    };
    if !(k.fx > 0.0 && k.fy > 0.0 && k.cx.is_finite() && k.cy.is_finite()) {
        return Err(Error::Data(format!(
            "{}: intrinsic fx, fy must be positive and u0, v0 finite, got {k:?}",
            path.display()
        )));
    }
    Ok(k)
}

/// A frame found on disk: (frame number, file, `<split>/<city>` folder it is in).
type FoundFrame = (u64, PathBuf, PathBuf);

/// The Cityscapes sequence frames of some cities as one data set.
#[derive(Clone, Debug)]
pub struct Cityscapes {
    pub root: PathBuf,
    /// Every frame file, grouped by snippet: `snippets[s]` is in frame order.
    pub snippets: Vec<Vec<PathBuf>>,
    /// Normalised intrinsics of each snippet's cropped frames.
    pub intrinsics: Vec<Intrinsics>,
    /// (snippet, position in it) of every sample.
    pub samples: Vec<(usize, usize)>,
    /// Fraction of rows kept from the top of each frame (1 − [`HOOD_CROP`]).
    pub keep_rows: f64,
}

impl Cityscapes {
    /// Opens the cities `split` selects under `root` (see the module docs).
    ///
    /// # Errors
    /// Missing folders, badly named frames, missing or malformed camera JSON, frames of
    /// different sizes — each naming the file; no samples at all.
    pub fn open(root: &Path, split: Option<&Path>) -> Result<Cityscapes> {
        let seq_root = root.join("leftImg8bit_sequence");
        if !seq_root.is_dir() {
            return Err(Error::Data(format!(
                "{}: no leftImg8bit_sequence/ folder (Cityscapes layout \
                 leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png)",
                root.display()
            )));
        }
        let cities: Vec<PathBuf> = match split {
            Some(f) if f.is_file() => {
                let text = std::fs::read_to_string(f).map_err(|e| Error::io(f, e))?;
                let mut v = Vec::new();
                for (i, l) in text.lines().enumerate() {
                    let l = l.trim();
                    if l.is_empty() || l.starts_with('#') {
                        continue;
                    }
                    let d = seq_root.join(l);
                    if !d.is_dir() {
                        return Err(Error::parse(
                            f,
                            i + 1,
                            format!("{l:?}: no folder {}", d.display()),
                        ));
                    }
                    v.push(PathBuf::from(l));
                }
                v
            }
            other => {
                let name = other
                    .map(Path::to_path_buf)
                    .unwrap_or_else(|| "train".into());
                let dir = seq_root.join(&name);
                let rd = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
                let mut v = Vec::new();
                for e in rd {
                    let p = e.map_err(|e| Error::io(&dir, e))?.path();
                    if p.is_dir()
                        && let Some(c) = p.file_name()
                    {
                        v.push(name.join(c));
                    }
                }
                v.sort();
                v
            }
        };
        let mut groups: BTreeMap<(String, String), Vec<FoundFrame>> = BTreeMap::new();
        for rel in &cities {
            let dir = seq_root.join(rel);
            let rd = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
            for e in rd {
                let p = e.map_err(|e| Error::io(&dir, e))?.path();
                if p.extension().and_then(|x| x.to_str()) != Some("png") {
                    continue;
                }
                let n = parse_name(&p)?;
                groups
                    .entry((n.city, n.seq))
                    .or_default()
                    .push((n.frame, p, rel.clone()));
            }
        }
        let keep_rows = 1.0 - HOOD_CROP;
        let mut size: Option<((u32, u32), PathBuf)> = None;
        let mut snippets = Vec::new();
        let mut intrinsics = Vec::new();
        for ((city, seq), mut frames) in groups {
            frames.sort();
            let first = &frames[0];
            let (w, h) = image::image_dimensions(&first.1).map_err(|e| Error::Image {
                path: first.1.clone(),
                reason: e.to_string(),
            })?;
            match &size {
                None => size = Some(((w, h), first.1.clone())),
                Some((s, p)) if *s != (w, h) => {
                    return Err(Error::Data(format!(
                        "{} is {w}×{h} but {} is {}×{}: one camera per data set",
                        first.1.display(),
                        p.display(),
                        s.0,
                        s.1
                    )));
                }
                Some(_) => {}
            }
            let k = Self::snippet_intrinsics(root, &first.2, &city, &seq, &frames)?;
            let kept_h = h as f64 * keep_rows;
            let n = Intrinsics {
                fx: k.fx / w as f64,
                fy: k.fy / kept_h,
                cx: k.cx / w as f64,
                cy: k.cy / kept_h,
            };
            // runs of consecutive frame numbers, cut into blocks of 30 from each run's start
            let mut run_start = 0;
            for i in 0..frames.len() {
                let breaks = i + 1 == frames.len() || frames[i + 1].0 != frames[i].0 + 1;
                if breaks {
                    for block in frames[run_start..=i].chunks(SNIPPET_FRAMES) {
                        snippets.push(block.iter().map(|f| f.1.clone()).collect::<Vec<_>>());
                        intrinsics.push(n);
                    }
                    run_start = i + 1;
                }
            }
        }
        let samples: Vec<(usize, usize)> = snippets
            .iter()
            .enumerate()
            .flat_map(|(s, f)| (1..f.len().saturating_sub(1)).map(move |j| (s, j)))
            .collect();
        if samples.is_empty() {
            return Err(Error::Data(format!(
                "{}: no Cityscapes triplets (snippets of at least 3 consecutive frames) in {:?}",
                seq_root.display(),
                cities
            )));
        }
        Ok(Cityscapes {
            root: root.to_path_buf(),
            snippets,
            intrinsics,
            samples,
            keep_rows,
        })
    }

    /// Pixel intrinsics (of the uncropped frame) of one `<city>_<seq>`.
    fn snippet_intrinsics(
        root: &Path,
        rel: &Path,
        city: &str,
        seq: &str,
        frames: &[FoundFrame],
    ) -> Result<Intrinsics> {
        let cam_dir = root.join("camera").join(rel);
        let file = |f: u64| cam_dir.join(format!("{city}_{seq}_{f:06}_camera.json"));
        if let Some(p) = frames.iter().map(|f| file(f.0)).find(|p| p.is_file()) {
            return read_camera_json(&p);
        }
        // the official archive names the annotated frame, which may lie outside the frames present
        let prefix = format!("{city}_{seq}_");
        if let Ok(rd) = std::fs::read_dir(&cam_dir) {
            let mut any: Vec<PathBuf> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with(&prefix) && n.ends_with("_camera.json"))
                })
                .collect();
            any.sort();
            if let Some(p) = any.first() {
                return read_camera_json(p);
            }
        }
        Err(Error::Data(format!(
            "{}: no camera JSON for {city}_{seq} (looked for {})",
            cam_dir.display(),
            file(frames[0].0).display()
        )))
    }
}

impl Dataset for Cityscapes {
    fn len(&self) -> usize {
        self.samples.len()
    }

    fn item(&self, index: usize) -> Result<FrameItem> {
        let (s, j) = self.samples[index];
        let f = &self.snippets[s];
        Ok(FrameItem {
            frames: [f[j].clone(), f[j - 1].clone(), f[j + 1].clone()],
            intrinsics: self.intrinsics[s],
            depth: None,
            poses: None,
            origin: f[j].display().to_string(),
            keep_rows: Some(self.keep_rows),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_from_the_right() {
        let n = parse_name(Path::new("a/aachen_000012_000019_leftImg8bit.png")).unwrap();
        assert_eq!(
            (n.city.as_str(), n.seq.as_str(), n.frame),
            ("aachen", "000012", 19)
        );
        for bad in [
            "aachen_000012_000019.png",
            "aachen_x_000019_leftImg8bit.png",
            "_000012_0000a9_leftImg8bit.png",
        ] {
            let e = parse_name(Path::new(bad)).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("<city>"), "{e}");
        }
    }
}
