//! NumPy `.npy` arrays (format versions 1–3) and `.npz` archives (a zip of `.npy` members), written
//! and read without Python.
//!
//! Numeric dtypes (`f4 f8 u1 u2 i4 i8 b1`, either byte order, C order) are stored raw. Object arrays
//! (`|O`, e.g. Monodepth2's `gt_depths.npz` with one depth map per image of varying size) are a
//! pickle of `numpy.ndarray`; [`crate::data::pickle`] reads and writes the subset numpy produces
//! for arrays of numeric arrays.

use std::path::Path;

use crate::data::{pickle, zip};
use crate::error::{Error, Result};

/// The elements of an [`NpyArray`].
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    U8(Vec<u8>),
    U16(Vec<u16>),
    I32(Vec<i32>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    /// An object array whose elements are arrays (the only kind of object we support).
    Object(Vec<NpyArray>),
}

/// An n-d array in C (row-major) order.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: NpyData,
}

impl NpyArray {
    /// An f32 array.
    ///
    /// # Panics
    /// If `data.len()` does not match `shape`.
    #[track_caller]
    pub fn f32(shape: &[usize], data: Vec<f32>) -> NpyArray {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "NpyArray::f32: shape {shape:?} vs {} values",
            data.len()
        );
        NpyArray {
            shape: shape.to_vec(),
            data: NpyData::F32(data),
        }
    }

    /// A 1-d object array of arrays.
    pub fn object(items: Vec<NpyArray>) -> NpyArray {
        NpyArray {
            shape: vec![items.len()],
            data: NpyData::Object(items),
        }
    }

    /// The numpy dtype string (`<f4`, `|O`, …).
    pub fn descr(&self) -> &'static str {
        match self.data {
            NpyData::F32(_) => "<f4",
            NpyData::F64(_) => "<f8",
            NpyData::U8(_) => "|u1",
            NpyData::U16(_) => "<u2",
            NpyData::I32(_) => "<i4",
            NpyData::I64(_) => "<i8",
            NpyData::Bool(_) => "|b1",
            NpyData::Object(_) => "|O",
        }
    }

    /// Numeric elements converted to f32 (None for object arrays).
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        Some(match &self.data {
            NpyData::F32(v) => v.clone(),
            NpyData::F64(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::U8(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::U16(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::I32(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::I64(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::Bool(v) => v.iter().map(|&x| x as u8 as f32).collect(),
            NpyData::Object(_) => return None,
        })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True if the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Raw little-endian bytes of a numeric array (None for object arrays).
    pub(crate) fn raw_le_bytes(&self) -> Option<Vec<u8>> {
        fn le<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
            v.iter().flat_map(|&x| f(x)).collect()
        }
        Some(match &self.data {
            NpyData::F32(v) => le(v, f32::to_le_bytes),
            NpyData::F64(v) => le(v, f64::to_le_bytes),
            NpyData::U8(v) => v.clone(),
            NpyData::U16(v) => le(v, u16::to_le_bytes),
            NpyData::I32(v) => le(v, i32::to_le_bytes),
            NpyData::I64(v) => le(v, i64::to_le_bytes),
            NpyData::Bool(v) => v.iter().map(|&b| b as u8).collect(),
            NpyData::Object(_) => return None,
        })
    }
}

/// Decodes numeric data of dtype `descr` (e.g. `<f4`, `>f8`, `|u1`, or `f4` with a separate byte
/// order char) from raw bytes.
pub(crate) fn decode_numeric(
    descr: &str,
    shape: &[usize],
    bytes: &[u8],
    what: &str,
) -> std::result::Result<NpyArray, String> {
    let (order, kind) = match descr.chars().next() {
        Some(c @ ('<' | '>' | '|' | '=')) => (c, &descr[1..]),
        _ => ('<', descr),
    };
    let big = order == '>';
    let n = element_count(shape)
        .ok_or_else(|| format!("{what}: shape {shape:?} has more elements than fit in memory"))?;
    let size = match kind {
        "f4" | "i4" => 4,
        "f8" | "i8" => 8,
        "u2" => 2,
        "u1" | "b1" => 1,
        _ => return Err(format!("{what}: unsupported dtype {descr:?}")),
    };
    let need = n
        .checked_mul(size)
        .ok_or_else(|| format!("{what}: shape {shape:?} of {descr} is larger than memory"))?;
    if bytes.len() < need {
        return Err(format!(
            "{what}: {} bytes of data, shape {shape:?} of {descr} needs {need}",
            bytes.len(),
        ));
    }
    let b = &bytes[..need];
    macro_rules! conv {
        ($t:ty, $w:expr) => {
            b.chunks_exact($w)
                .map(|c| {
                    let a: [u8; $w] = c.try_into().unwrap();
                    if big {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    }
                })
                .collect()
        };
    }
    let data = match kind {
        "f4" => NpyData::F32(conv!(f32, 4)),
        "f8" => NpyData::F64(conv!(f64, 8)),
        "i4" => NpyData::I32(conv!(i32, 4)),
        "i8" => NpyData::I64(conv!(i64, 8)),
        "u2" => NpyData::U16(conv!(u16, 2)),
        "u1" => NpyData::U8(b.to_vec()),
        _ => NpyData::Bool(b.iter().map(|&x| x != 0).collect()),
    };
    Ok(NpyArray {
        shape: shape.to_vec(),
        data,
    })
}

/// The number of elements of `shape`, or `None` if the product overflows `usize` (a corrupt or
/// hostile header; wrapping would pass the size check and index out of range later).
pub(crate) fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d))
}

/// Serialises an array in `.npy` format (version 1.0; object arrays as a protocol-3 pickle, as
/// `np.save` does).
pub fn to_npy_bytes(a: &NpyArray) -> Vec<u8> {
    let shape = match a.shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", a.shape[0]),
        _ => format!(
            "({})",
            a.shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        a.descr()
    );
    // magic(6) + version(2) + len(2) + header + '\n' is a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(header.len() + 10 + a.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    match a.raw_le_bytes() {
        Some(raw) => out.extend_from_slice(&raw),
        None => out.extend_from_slice(&pickle::dump_ndarray(a)),
    }
    out
}

/// Parses `.npy` bytes; `what` names the source in errors.
pub fn from_npy_bytes(bytes: &[u8], what: &str) -> std::result::Result<NpyArray, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(format!("{what}: not a .npy file (bad magic)"));
    }
    let (hlen, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("{what}: unsupported .npy version {v}")),
    };
    let header = start
        .checked_add(hlen)
        .and_then(|end| bytes.get(start..end))
        .ok_or_else(|| format!("{what}: truncated .npy header"))?;
    let header = String::from_utf8_lossy(header);
    let descr = dict_value(&header, "descr")
        .and_then(|v| v.strip_prefix('\'').and_then(|v| v.split('\'').next()))
        .ok_or_else(|| format!("{what}: no 'descr' in header {header:?}"))?
        .to_string();
    let fortran = dict_value(&header, "fortran_order")
        .map(|v| v.starts_with("True"))
        .unwrap_or(false);
    let shape_txt = dict_value(&header, "shape")
        .and_then(|v| v.strip_prefix('('))
        .and_then(|v| v.split(')').next())
        .ok_or_else(|| format!("{what}: no 'shape' in header {header:?}"))?;
    let shape: Vec<usize> = shape_txt
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| t.trim_end_matches('L').parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| format!("{what}: bad shape ({shape_txt})"))?;
    if fortran && shape.iter().filter(|&&d| d > 1).count() > 1 {
        return Err(format!(
            "{what}: Fortran-ordered arrays are not supported (shape {shape:?})"
        ));
    }
    if element_count(&shape).is_none() {
        return Err(format!(
            "{what}: shape {shape:?} has more elements than fit in memory"
        ));
    }
    let body = &bytes[start + hlen..];
    if descr.trim_start_matches('|') == "O" {
        let a = pickle::load_ndarray(body).map_err(|e| format!("{what}: pickle: {e}"))?;
        if a.shape != shape {
            return Err(format!(
                "{what}: header shape {shape:?} but pickled array has {:?}",
                a.shape
            ));
        }
        return Ok(a);
    }
    decode_numeric(&descr, &shape, body, what)
}

/// The text following `'key':` in a header dict.
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let pat = format!("'{key}':");
    let i = header.find(&pat)?;
    Some(header[i + pat.len()..].trim_start())
}

/// Writes a `.npy` file.
pub fn write_npy(path: &Path, a: &NpyArray) -> Result<()> {
    std::fs::write(path, to_npy_bytes(a)).map_err(|e| Error::io(path, e))
}

/// Reads a `.npy` file.
pub fn read_npy(path: &Path) -> Result<NpyArray> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    from_npy_bytes(&bytes, &path.display().to_string()).map_err(Error::Data)
}

/// Writes an `.npz` archive: member `<name>.npy` per array, deflated like `np.savez_compressed`
/// when `compress` is true.
pub fn write_npz(path: &Path, arrays: &[(&str, &NpyArray)], compress: bool) -> Result<()> {
    let members: Vec<(String, Vec<u8>)> = arrays
        .iter()
        .map(|(n, a)| (format!("{n}.npy"), to_npy_bytes(a)))
        .collect();
    let bytes = zip::write_zip(&members, compress);
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// Reads every array of an `.npz` archive, in archive order; names without the `.npy` suffix.
pub fn read_npz(path: &Path) -> Result<Vec<(String, NpyArray)>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let what = path.display().to_string();
    let members = zip::read_zip(&bytes).map_err(|e| Error::Data(format!("{what}: {e}")))?;
    members
        .into_iter()
        .map(|(name, data)| {
            let a = from_npy_bytes(&data, &format!("{what}[{name}]")).map_err(Error::Data)?;
            Ok((name.trim_end_matches(".npy").to_string(), a))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_roundtrip_and_header_alignment() {
        for a in [
            NpyArray::f32(&[2, 3], vec![0.5, 1.0, -2.0, 3.25, 4.0, 5.0]),
            NpyArray {
                shape: vec![4],
                data: NpyData::U16(vec![0, 1, 65535, 256]),
            },
            NpyArray {
                shape: vec![],
                data: NpyData::F64(vec![1.5]),
            },
        ] {
            let b = to_npy_bytes(&a);
            let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
            assert_eq!((10 + hlen) % 64, 0);
            assert_eq!(from_npy_bytes(&b, "t").unwrap(), a);
        }
    }

    #[test]
    fn reads_big_endian_and_rejects_garbage() {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        let h = "{'descr': '>f4', 'fortran_order': False, 'shape': (2,), }\n";
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&1.5f32.to_be_bytes());
        b.extend_from_slice(&(-2f32).to_be_bytes());
        let a = from_npy_bytes(&b, "t").unwrap();
        assert_eq!(a.data, NpyData::F32(vec![1.5, -2.0]));
        assert!(from_npy_bytes(b"hello world", "t").is_err());
        b.truncate(b.len() - 1);
        assert!(from_npy_bytes(&b, "t").unwrap_err().contains("bytes"));
    }
}
