//! Reading prediction maps from files.
//!
//! Accepted layouts (float32/float64/… numeric dtypes, C order):
//! * `.npy` with shape `[N, H, W]` or `[N, 1, H, W]` (N maps), or `[H, W]` (one map);
//! * `.npy` holding a 1-d object array of 2-d maps (different sizes allowed);
//! * `.npz`: the named key, else the first of `disp`, `pred_disps`, `depth`, `data`, else the only
//!   array of the archive — each member in one of the layouts above;
//! * a directory of per-frame `.npy` files, each one map, named by frame number (`000042.npy`,
//!   `0000000042.npy`, `frame_42.npy`, `Image_0042_depth.npy`: the last run of digits of the
//!   stem is the number; [`crate::data::folder::frame_numbers`] maps numbers to frames).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::data::npy::{NpyArray, NpyData, read_npy, read_npz};
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Keys tried, in order, when an `.npz` is given without a key.
pub const DEFAULT_KEYS: [&str; 4] = ["disp", "pred_disps", "depth", "data"];

/// Splits an array into `[H, W]` maps (layouts in the module docs). `what` names the source.
pub fn maps_from_array(a: &NpyArray, what: &str) -> Result<Vec<Tensor>> {
    let bad = |why: String| Error::Data(format!("{what}: {why}"));
    if let NpyData::Object(items) = &a.data {
        return items
            .iter()
            .enumerate()
            .map(|(i, it)| {
                let v = it
                    .to_f32()
                    .ok_or_else(|| bad(format!("item {i} is not numeric")))?;
                let s = &it.shape;
                if s.len() < 2 || s[..s.len() - 2].iter().any(|&d| d != 1) {
                    return Err(bad(format!("item {i} has shape {s:?}, expected [H, W]")));
                }
                Ok(Tensor::from_vec(&[s[s.len() - 2], s[s.len() - 1]], v))
            })
            .collect();
    }
    let v = a.to_f32().ok_or_else(|| bad("not numeric".into()))?;
    let (n, h, w) = match a.shape.as_slice() {
        [h, w] => (1, *h, *w),
        [n, h, w] | [n, 1, h, w] => (*n, *h, *w),
        s => {
            return Err(bad(format!(
                "shape {s:?}: expected N×H×W, N×1×H×W or H×W maps"
            )));
        }
    };
    if h == 0 || w == 0 {
        return Err(bad(format!("empty maps of shape {:?}", a.shape)));
    }
    Ok((0..n)
        .map(|i| Tensor::from_vec(&[h, w], v[i * h * w..(i + 1) * h * w].to_vec()))
        .collect())
}

/// Picks an array of an `.npz`: `key` if given (error if absent), else the first of
/// [`DEFAULT_KEYS`], else the only member.
pub fn npz_member(
    path: &Path,
    arrays: Vec<(String, NpyArray)>,
    key: Option<&str>,
) -> Result<(String, NpyArray)> {
    let names: Vec<String> = arrays.iter().map(|(n, _)| n.clone()).collect();
    let pick = match key {
        Some(k) => Some(k.to_string()),
        None => DEFAULT_KEYS
            .iter()
            .find(|k| names.iter().any(|n| n == *k))
            .map(|k| k.to_string())
            .or_else(|| (names.len() == 1).then(|| names[0].clone())),
    };
    let Some(pick) = pick else {
        return Err(Error::Data(format!(
            "{}: which array? it holds {names:?}; none of {DEFAULT_KEYS:?}",
            path.display()
        )));
    };
    arrays.into_iter().find(|(n, _)| *n == pick).ok_or_else(|| {
        Error::Data(format!(
            "{}: no array `{pick}` (it holds {names:?})",
            path.display()
        ))
    })
}

/// Reads the maps of an `.npy` or `.npz` file (`key` selects the `.npz` member).
pub fn read_maps(path: &Path, key: Option<&str>) -> Result<Vec<Tensor>> {
    if !path.is_file() {
        return Err(Error::Data(format!("{}: no such file", path.display())));
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "npz" => {
            let (name, a) = npz_member(path, read_npz(path)?, key)?;
            maps_from_array(&a, &format!("{}[{name}]", path.display()))
        }
        "npy" => maps_from_array(&read_npy(path)?, &path.display().to_string()),
        _ => Err(Error::Data(format!(
            "{}: expected a .npy or .npz file",
            path.display()
        ))),
    }
    .and_then(|maps| check_values(&maps, path).map(|()| maps))
}

/// Every prediction value must be finite and not negative: depth, scaled disparity and a sigmoid
/// are all ≥ 0, and a NaN, infinite or negative value would otherwise be clamped or turn the
/// metric into NaN without notice. Zero stays allowed: it marks a pixel without a prediction (as
/// in a sparse GT map used as a prediction), and `eval` reports one that falls inside its mask.
///
/// # Errors
/// [`Error::Data`] naming the file, the map, the first bad pixel and how many there are.
pub fn check_values(maps: &[Tensor], path: &Path) -> Result<()> {
    for (i, m) in maps.iter().enumerate() {
        let bad = |v: f32| !(v.is_finite() && v >= 0.0);
        let Some(first) = m.data().iter().position(|&v| bad(v)) else {
            continue;
        };
        let count = m.data().iter().filter(|&&v| bad(v)).count();
        let w = m.shape()[m.ndim() - 1].max(1);
        let v = m.data()[first];
        let what = if v.is_nan() {
            "NaN"
        } else if v.is_infinite() {
            "infinite"
        } else {
            "negative"
        };
        return Err(Error::Data(format!(
            "{}: map {i} has {count} value(s) that are not finite and ≥ 0, the first {what} ({v}) \
             at row {}, column {}: predictions must be depths or disparities (0 = none)",
            path.display(),
            first / w,
            first % w
        )));
    }
    Ok(())
}

/// The frame number of a per-frame file: [`crate::data::folder::frame_number`], the last run of
/// ASCII digits of its stem.
pub fn frame_index_of(path: &Path) -> Option<usize> {
    crate::data::folder::frame_number(path)
}

/// Lists the `.npy` files of `dir` by frame number ([`frame_index_of`]). Errors on a file without an index or two files
/// with the same index.
pub fn list_frame_files(dir: &Path) -> Result<BTreeMap<usize, PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = BTreeMap::new();
    for e in rd {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        if p.extension().and_then(|e| e.to_str()) != Some("npy") {
            continue;
        }
        let i = frame_index_of(&p).ok_or_else(|| {
            Error::Data(format!("{}: no frame number in the file name", p.display()))
        })?;
        if let Some(prev) = out.insert(i, p.clone()) {
            return Err(Error::Data(format!(
                "{} and {} both hold frame {i}",
                prev.display(),
                p.display()
            )));
        }
    }
    if out.is_empty() {
        return Err(Error::Data(format!("{}: no .npy files", dir.display())));
    }
    Ok(out)
}

/// Reads a per-frame file holding exactly one map.
pub fn read_single_map(path: &Path) -> Result<Tensor> {
    let mut maps = read_maps(path, None)?;
    if maps.len() != 1 {
        return Err(Error::Data(format!(
            "{}: holds {} maps, expected one",
            path.display(),
            maps.len()
        )));
    }
    Ok(maps.remove(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_and_frame_numbers() {
        let a = NpyArray::f32(&[2, 1, 2, 3], (0..12).map(|i| i as f32).collect());
        let m = maps_from_array(&a, "x").unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[1].shape(), &[2, 3]);
        assert_eq!(m[1].data()[0], 6.0);
        let e = maps_from_array(&NpyArray::f32(&[12], vec![0.0; 12]), "p.npy").unwrap_err();
        assert!(
            e.to_string().contains("p.npy") && e.to_string().contains("[12]"),
            "{e}"
        );
        let o = NpyArray::object(vec![
            NpyArray::f32(&[1, 2], vec![1.0, 2.0]),
            NpyArray::f32(&[2, 1], vec![3.0, 4.0]),
        ]);
        assert_eq!(maps_from_array(&o, "o").unwrap()[1].shape(), &[2, 1]);
        assert_eq!(frame_index_of(Path::new("a/0000000042.npy")), Some(42));
        assert_eq!(frame_index_of(Path::new("frame_7.npy")), Some(7));
        assert_eq!(frame_index_of(Path::new("x12_disp.npy")), Some(12));
        assert_eq!(frame_index_of(Path::new("disp.npy")), None);
    }
}
