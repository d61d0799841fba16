//! The one safetensors reader and writer of the crate: parameter files (`nn::weights`), training
//! checkpoints (`train::checkpoint`) and the parity cases all go through it.
//!
//! The format: an 8-byte little-endian header length `N`, `N` bytes of JSON, then the data
//! section. The JSON maps each tensor name to `{"dtype", "shape", "data_offsets": [begin, end]}`
//! (byte offsets into the data section) and may hold `"__metadata__"`, a map of strings.
//!
//! * **Reading** ([`read_header`], [`SafetensorsFile`]) validates everything before a tensor is
//!   decoded: the header length against the file, the JSON, every dtype (a known one), shape and
//!   offset pair, `numel · size = end − begin` with checked arithmetic, and that the tensors
//!   cover the data section exactly (no overlap, no gap, nothing past its end — a truncated file
//!   is caught here). Every error is [`Error::Weights`] naming the file, and the tensor when one
//!   is at fault. Only F32 tensors decode to a [`Tensor`]; another dtype is an error naming it.
//! * **Writing** ([`serialize`], [`write`]) emits a canonical file: tensors in name order, the
//!   header's keys (`__metadata__` among the tensor names, and within each entry) in sorted order,
//!   compact JSON padded with spaces to a multiple of 8 bytes so the data section is 8-byte
//!   aligned. The same tensors and metadata therefore give the same bytes in every process.
//!   [`write`] goes through [`write_atomic`], so a failed or killed write never leaves a
//!   half-written file in place of the old one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{Map, Value};

use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// Largest header accepted (the format's own reader uses the same bound).
pub const MAX_HEADER_BYTES: u64 = 100_000_000;

const METADATA_KEY: &str = "__metadata__";

/// Size in bytes of one element of a safetensors dtype, `None` for a name the format does not
/// define (or a sub-byte type, which none of our files use).
fn dtype_size(dtype: &str) -> Option<usize> {
    Some(match dtype {
        "BOOL" | "U8" | "I8" | "F8_E5M2" | "F8_E4M3" | "F8_E8M0" => 1,
        "I16" | "U16" | "F16" | "BF16" => 2,
        "I32" | "U32" | "F32" => 4,
        "I64" | "U64" | "F64" | "C64" => 8,
        _ => return None,
    })
}

/// One tensor's entry in the header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    /// The dtype name as the file spells it (`F32`, `F16`, …).
    pub dtype: String,
    /// The shape.
    pub shape: Vec<usize>,
    /// Byte range in the data section (`data_offsets`).
    pub begin: usize,
    /// End of the byte range (exclusive).
    pub end: usize,
}

/// A validated header: the metadata and every tensor's entry, by name.
#[derive(Clone, Debug)]
pub struct Header {
    /// `__metadata__` (empty when the file has none).
    pub metadata: BTreeMap<String, String>,
    /// Every tensor, in name order.
    pub tensors: BTreeMap<String, TensorInfo>,
    /// Offset of the data section in the file (8 + the header length).
    data_start: usize,
}

fn werr(path: &Path, why: impl std::fmt::Display) -> Error {
    Error::Weights(format!("{}: {why}", path.display()))
}

/// The header length stored in the first 8 bytes, checked against the file length.
fn header_len(first: &[u8], file_len: u64, path: &Path) -> Result<usize> {
    let bytes: [u8; 8] = first
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(|| {
            werr(
                path,
                format!("too short for a safetensors file ({file_len} bytes)"),
            )
        })?;
    let n = u64::from_le_bytes(bytes);
    if n > file_len.saturating_sub(8) || n > MAX_HEADER_BYTES {
        return Err(werr(
            path,
            format!(
                "header length {n} does not fit the file ({file_len} bytes): not a safetensors file"
            ),
        ));
    }
    usize::try_from(n).map_err(|_| werr(path, format!("header length {n} does not fit memory")))
}

/// Validates the JSON header `json` of a file whose data section has `data_len` bytes.
fn parse_header(json: &[u8], data_start: usize, data_len: u64, path: &Path) -> Result<Header> {
    let value: Value =
        serde_json::from_slice(json).map_err(|e| werr(path, format!("header is not JSON: {e}")))?;
    let Value::Object(entries) = value else {
        return Err(werr(path, "header is not a JSON object"));
    };
    let mut metadata = BTreeMap::new();
    let mut tensors = BTreeMap::new();
    for (name, entry) in entries {
        if name == METADATA_KEY {
            let bad = || werr(path, format!("`{METADATA_KEY}` is not a map of strings"));
            let Value::Object(m) = entry else {
                return Err(bad());
            };
            for (k, v) in m {
                let Value::String(v) = v else {
                    return Err(bad());
                };
                metadata.insert(k, v);
            }
            continue;
        }
        let info = tensor_info(&name, &entry, path)?;
        tensors.insert(name, info);
    }
    check_coverage(&tensors, data_len, path)?;
    Ok(Header {
        metadata,
        tensors,
        data_start,
    })
}

/// One header entry, with its byte count checked against dtype and shape.
fn tensor_info(name: &str, entry: &Value, path: &Path) -> Result<TensorInfo> {
    let bad = |why: String| werr(path, format!("tensor `{name}`: {why}"));
    let dtype = entry
        .get("dtype")
        .and_then(Value::as_str)
        .ok_or_else(|| bad("no `dtype` string".into()))?;
    let size = dtype_size(dtype).ok_or_else(|| bad(format!("unknown dtype `{dtype}`")))?;
    let to_usize = |v: &Value| v.as_u64().and_then(|n| usize::try_from(n).ok());
    let shape: Vec<usize> = entry
        .get("shape")
        .and_then(Value::as_array)
        .and_then(|dims| dims.iter().map(to_usize).collect())
        .ok_or_else(|| bad("`shape` is not a list of sizes".into()))?;
    let offsets: Vec<usize> = entry
        .get("data_offsets")
        .and_then(Value::as_array)
        .and_then(|o| o.iter().map(to_usize).collect::<Option<Vec<usize>>>())
        .filter(|o| o.len() == 2)
        .ok_or_else(|| bad("`data_offsets` is not [begin, end]".into()))?;
    let (begin, end) = (offsets[0], offsets[1]);
    if begin > end {
        return Err(bad(format!("data_offsets [{begin}, {end}] are reversed")));
    }
    let bytes = shape
        .iter()
        .try_fold(size, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| bad(format!("shape {shape:?} of {dtype} overflows")))?;
    if end - begin != bytes {
        return Err(bad(format!(
            "dtype {dtype} and shape {shape:?} need {bytes} bytes but data_offsets [{begin}, {end}] \
             hold {}",
            end - begin
        )));
    }
    Ok(TensorInfo {
        dtype: dtype.to_string(),
        shape,
        begin,
        end,
    })
}

/// The tensors must tile the data section `[0, data_len)` exactly.
fn check_coverage(
    tensors: &BTreeMap<String, TensorInfo>,
    data_len: u64,
    path: &Path,
) -> Result<()> {
    let mut by_offset: Vec<(&String, &TensorInfo)> = tensors.iter().collect();
    by_offset.sort_by_key(|(_, t)| (t.begin, t.end));
    let mut cursor = 0usize;
    let mut previous: Option<&String> = None;
    for (name, t) in by_offset {
        if t.end as u64 > data_len {
            return Err(werr(
                path,
                format!(
                    "tensor `{name}`: data_offsets [{}, {}] run past the data section ({data_len} \
                     bytes): the file is truncated or the offsets are wrong",
                    t.begin, t.end
                ),
            ));
        }
        if t.begin < cursor {
            let other = previous.map_or(String::new(), |p| format!(" and `{p}`"));
            return Err(werr(
                path,
                format!(
                    "tensors `{name}`{other} overlap (`{name}` starts at byte {} of the data \
                     section, before {cursor})",
                    t.begin
                ),
            ));
        }
        if t.begin > cursor {
            return Err(werr(
                path,
                format!(
                    "bytes {cursor}..{} of the data section belong to no tensor (before `{name}`)",
                    t.begin
                ),
            ));
        }
        cursor = t.end;
        previous = Some(name);
    }
    if cursor as u64 != data_len {
        return Err(werr(
            path,
            format!("the data section has {data_len} bytes but the tensors cover {cursor}"),
        ));
    }
    Ok(())
}

/// Reads and validates only the header of `path` (the metadata and tensor entries), without
/// reading the data section.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Weights`] naming the file (and tensor) if
/// the header is malformed or does not fit the file.
pub fn read_header(path: &Path) -> Result<Header> {
    use std::io::Read as _;
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let file_len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut first = Vec::with_capacity(8);
    (&mut f)
        .take(8)
        .read_to_end(&mut first)
        .map_err(|e| Error::io(path, e))?;
    let n = header_len(&first, file_len, path)?;
    let mut json = vec![0u8; n];
    f.read_exact(&mut json).map_err(|e| Error::io(path, e))?;
    parse_header(&json, 8 + n, file_len - 8 - n as u64, path)
}

/// A whole safetensors file in memory, its header validated.
pub struct SafetensorsFile {
    path: PathBuf,
    header: Header,
    bytes: Vec<u8>,
}

impl std::fmt::Debug for SafetensorsFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SafetensorsFile")
            .field("path", &self.path)
            .field("header", &self.header)
            .finish_non_exhaustive()
    }
}

impl SafetensorsFile {
    /// Reads and validates `path`.
    ///
    /// # Errors
    /// As [`read_header`].
    pub fn read(path: &Path) -> Result<SafetensorsFile> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        SafetensorsFile::from_bytes(bytes, path)
    }

    /// Validates the file contents `bytes`; `path` names it in errors.
    ///
    /// # Errors
    /// [`Error::Weights`] as [`read_header`].
    pub fn from_bytes(bytes: Vec<u8>, path: &Path) -> Result<SafetensorsFile> {
        let len = bytes.len() as u64;
        let n = header_len(&bytes, len, path)?;
        let header = parse_header(&bytes[8..8 + n], 8 + n, len - 8 - n as u64, path)?;
        Ok(SafetensorsFile {
            path: path.to_path_buf(),
            header,
            bytes,
        })
    }

    /// The file's path (as given).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The validated header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// `__metadata__` (empty when the file has none).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.header.metadata
    }

    /// Every tensor name, in sorted order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.header.tensors.keys().map(String::as_str)
    }

    /// The header entry of tensor `name`.
    pub fn info(&self, name: &str) -> Option<&TensorInfo> {
        self.header.tensors.get(name)
    }

    /// Tensor `name` decoded (little-endian F32).
    ///
    /// # Errors
    /// [`Error::Weights`] naming the file and the tensor when it is missing or not F32.
    pub fn tensor(&self, name: &str) -> Result<Tensor> {
        let t = self
            .info(name)
            .ok_or_else(|| werr(&self.path, format!("tensor `{name}` missing")))?;
        if t.dtype != "F32" {
            return Err(werr(
                &self.path,
                format!("tensor `{name}` has dtype {}, expected F32", t.dtype),
            ));
        }
        let start = self.header.data_start;
        let data = self.bytes[start + t.begin..start + t.end]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(Tensor::from_vec(&t.shape, data))
    }

    /// Every tensor decoded, by name.
    ///
    /// # Errors
    /// As [`SafetensorsFile::tensor`], for the first tensor (in name order) that is not F32.
    pub fn tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        self.names()
            .map(|n| Ok((n.to_string(), self.tensor(n)?)))
            .collect()
    }
}

/// The canonical file holding `tensors` (F32, written in name order) and `metadata` (omitted
/// when empty); `path` names the file in errors.
///
/// # Errors
/// [`Error::Weights`] naming the file and the tensor if a name is given twice or is
/// `__metadata__`, or if the sizes overflow.
pub fn serialize(
    tensors: &[(String, &Tensor)],
    metadata: &BTreeMap<String, String>,
    path: &Path,
) -> Result<Vec<u8>> {
    let mut sorted: BTreeMap<&str, &Tensor> = BTreeMap::new();
    for (name, t) in tensors {
        if name == METADATA_KEY || sorted.insert(name.as_str(), t).is_some() {
            return Err(werr(
                path,
                format!("tensor name `{name}` is reserved or given twice"),
            ));
        }
    }
    let mut entries: BTreeMap<&str, Value> = BTreeMap::new();
    if !metadata.is_empty() {
        let m: Map<String, Value> = metadata
            .iter()
            .map(|(k, v)| (k.clone(), Value::String(v.clone())))
            .collect();
        entries.insert(METADATA_KEY, Value::Object(m));
    }
    let mut offset = 0usize;
    for (name, t) in &sorted {
        let end = t
            .numel()
            .checked_mul(4)
            .and_then(|b| b.checked_add(offset))
            .ok_or_else(|| werr(path, format!("tensor `{name}`: size overflows")))?;
        // Keys inserted in sorted order, so the entry is canonical whatever `Map` keeps.
        let mut e = Map::new();
        e.insert("data_offsets".into(), Value::from(vec![offset, end]));
        e.insert("dtype".into(), Value::from("F32"));
        e.insert("shape".into(), Value::from(t.shape().to_vec()));
        entries.insert(name, Value::Object(e));
        offset = end;
    }
    let mut json = serde_json::to_vec(&entries).map_err(|e| werr(path, e))?;
    while !json.len().is_multiple_of(8) {
        json.push(b' ');
    }
    let total = (8 + json.len())
        .checked_add(offset)
        .ok_or_else(|| werr(path, "file size overflows"))?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    for t in sorted.values() {
        for v in t.data() {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    Ok(out)
}

/// Writes the canonical file of `tensors` and `metadata` (see [`serialize`]) to `path`
/// atomically.
///
/// # Errors
/// As [`serialize`] and [`write_atomic`].
pub fn write(
    path: &Path,
    tensors: &[(String, &Tensor)],
    metadata: &BTreeMap<String, String>,
) -> Result<()> {
    write_atomic(path, &serialize(tensors, metadata, path)?)
}

/// Writes `bytes` to `path` atomically: `<path>.tmp` first, renamed over `path` when complete
/// (creating the parent folder), so a failed or killed write leaves the previous file intact.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("case.safetensors")
    }

    fn sample() -> (Tensor, Tensor, BTreeMap<String, String>) {
        let t = Tensor::from_vec(&[2, 3], vec![1.0, -2.0, 3.5, 4.0, f32::MIN_POSITIVE, 6.0]);
        let u = Tensor::from_vec(&[1], vec![7.0]);
        let meta = (0..24)
            .map(|i| (format!("key{i}"), format!("v\"{i}")))
            .collect();
        (t, u, meta)
    }

    /// A file built by hand from a JSON header and a data section.
    fn file(header: Value, data: &[u8]) -> Vec<u8> {
        let h = serde_json::to_vec(&header).unwrap();
        [(h.len() as u64).to_le_bytes().to_vec(), h, data.to_vec()].concat()
    }

    fn err(bytes: Vec<u8>) -> String {
        match SafetensorsFile::from_bytes(bytes, p()) {
            Ok(_) => panic!("accepted"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn round_trip_is_bit_exact_and_canonical() {
        let (t, u, meta) = sample();
        let list = [("b/x".to_string(), &t), ("a/y".to_string(), &u)];
        let bytes = serialize(&list, &meta, p()).unwrap();
        let swapped = [list[1].clone(), list[0].clone()];
        assert_eq!(bytes, serialize(&swapped, &meta, p()).unwrap());
        assert_eq!(u64::from_le_bytes(bytes[..8].try_into().unwrap()) % 8, 0);
        let f = SafetensorsFile::from_bytes(bytes, p()).unwrap();
        assert_eq!(f.metadata(), &meta);
        assert_eq!(f.names().collect::<Vec<_>>(), ["a/y", "b/x"]);
        let back = f.tensor("b/x").unwrap();
        assert_eq!(back.shape(), &[2, 3]);
        assert!(
            back.data()
                .iter()
                .zip(t.data())
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert_eq!(f.info("a/y").unwrap().begin, 0);
        assert!(
            f.tensor("c")
                .unwrap_err()
                .to_string()
                .contains("`c` missing")
        );
    }

    /// `v` with every object rebuilt through a `BTreeMap`, its keys sorted.
    fn sorted_keys(v: &Value) -> Value {
        match v {
            Value::Object(m) => {
                let b: BTreeMap<&String, Value> =
                    m.iter().map(|(k, v)| (k, sorted_keys(v))).collect();
                Value::Object(b.into_iter().map(|(k, v)| (k.clone(), v)).collect())
            }
            other => other.clone(),
        }
    }

    #[test]
    fn files_equal_the_format_crates_with_sorted_keys() {
        // The bytes the format's own writer gives, with the header re-serialised with sorted keys
        // and space padding: what checkpoints have always been.
        let (t, u, meta) = sample();
        let raw: Vec<(String, Vec<u8>, &Tensor)> = [("b/x", &t), ("a/y", &u)]
            .iter()
            .map(|(n, t)| {
                let b = t.data().iter().flat_map(|v| v.to_le_bytes()).collect();
                (n.to_string(), b, *t)
            })
            .collect();
        let views: Vec<(String, safetensors::tensor::TensorView)> = raw
            .iter()
            .map(|(n, b, t)| {
                let v = safetensors::tensor::TensorView::new(
                    safetensors::Dtype::F32,
                    t.shape().to_vec(),
                    b,
                )
                .unwrap();
                (n.clone(), v)
            })
            .collect();
        let hm: std::collections::HashMap<String, String> = meta.clone().into_iter().collect();
        let theirs = safetensors::tensor::serialize(views, Some(hm)).unwrap();
        let n = u64::from_le_bytes(theirs[..8].try_into().unwrap()) as usize;
        let header: Value = serde_json::from_slice(&theirs[8..8 + n]).unwrap();
        let mut text = serde_json::to_vec(&sorted_keys(&header)).unwrap();
        while !text.len().is_multiple_of(8) {
            text.push(b' ');
        }
        let expected = [
            (text.len() as u64).to_le_bytes().to_vec(),
            text,
            theirs[8 + n..].to_vec(),
        ]
        .concat();
        let list = [("b/x".to_string(), &t), ("a/y".to_string(), &u)];
        let ours = serialize(&list, &meta, p()).unwrap();
        assert_eq!(
            String::from_utf8_lossy(&ours[8..]),
            String::from_utf8_lossy(&expected[8..])
        );
        assert_eq!(ours, expected);
        // And the format's reader accepts ours.
        let st = safetensors::SafeTensors::deserialize(&ours).unwrap();
        assert_eq!(st.tensor("a/y").unwrap().data(), &7.0f32.to_le_bytes());
    }

    #[test]
    fn writer_refuses_duplicate_and_reserved_names() {
        let (t, _, meta) = sample();
        let dup = [("x".to_string(), &t), ("x".to_string(), &t)];
        let e = serialize(&dup, &meta, p()).unwrap_err().to_string();
        assert!(e.contains("case.safetensors") && e.contains("`x`"), "{e}");
        let res = [(METADATA_KEY.to_string(), &t)];
        assert!(serialize(&res, &meta, p()).is_err());
    }

    #[test]
    fn malformed_headers_are_named() {
        // Shorter than the length field, a length past the end, not JSON, not an object.
        let e = err(vec![1, 2, 3]);
        assert!(
            e.contains("case.safetensors") && e.contains("too short"),
            "{e}"
        );
        let mut b = file(serde_json::json!({}), &[]);
        b[0] = 200;
        let e = err(b);
        assert!(e.contains("header length 200 does not fit the file"), "{e}");
        let b = [8u64.to_le_bytes().to_vec(), b"{not js}".to_vec()].concat();
        assert!(err(b).contains("header is not JSON"));
        assert!(err(file(serde_json::json!([1]), &[])).contains("not a JSON object"));
        let e = err(file(serde_json::json!({"__metadata__": {"a": 1}}), &[]));
        assert!(e.contains("`__metadata__` is not a map of strings"), "{e}");
        // The metadata alone, no tensors, is a valid file.
        let f = SafetensorsFile::from_bytes(
            file(serde_json::json!({"__metadata__": {"a": "b"}}), &[]),
            p(),
        )
        .unwrap();
        assert_eq!(f.metadata()["a"], "b");
    }

    #[test]
    fn bad_entries_name_the_tensor() {
        let one = |entry: Value, data: &[u8]| err(file(serde_json::json!({ "w": entry }), data));
        let e = one(
            serde_json::json!({"dtype": "Q7", "shape": [1], "data_offsets": [0, 4]}),
            &[0; 4],
        );
        assert!(e.contains("tensor `w`: unknown dtype `Q7`"), "{e}");
        let e = one(
            serde_json::json!({"dtype": "F32", "shape": [-1], "data_offsets": [0, 4]}),
            &[0; 4],
        );
        assert!(e.contains("`shape` is not a list of sizes"), "{e}");
        let e = one(
            serde_json::json!({"dtype": "F32", "shape": [1], "data_offsets": [0]}),
            &[0; 4],
        );
        assert!(e.contains("`data_offsets` is not [begin, end]"), "{e}");
        let e = one(
            serde_json::json!({"dtype": "F32", "shape": [1], "data_offsets": [4, 0]}),
            &[0; 4],
        );
        assert!(e.contains("reversed"), "{e}");
        // Short data for the shape (and the shape's byte count overflowing).
        let e = one(
            serde_json::json!({"dtype": "F32", "shape": [2], "data_offsets": [0, 4]}),
            &[0; 4],
        );
        assert!(
            e.contains("need 8 bytes but data_offsets [0, 4] hold 4"),
            "{e}"
        );
        let big = u64::MAX / 2;
        let e = one(
            serde_json::json!({"dtype": "F32", "shape": [big, 4], "data_offsets": [0, 4]}),
            &[0; 4],
        );
        assert!(e.contains("overflows"), "{e}");
        // Offsets out of range: the data section is cut short.
        let e = one(
            serde_json::json!({"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}),
            &[0; 5],
        );
        assert!(
            e.contains("tensor `w`") && e.contains("run past the data section (5 bytes)"),
            "{e}"
        );
    }

    #[test]
    fn data_must_be_covered_exactly() {
        let entry = |a: usize, b: usize| serde_json::json!({"dtype": "F32", "shape": [(b - a) / 4], "data_offsets": [a, b]});
        let e = err(file(
            serde_json::json!({"a": entry(0, 8), "b": entry(4, 12)}),
            &[0; 12],
        ));
        assert!(
            e.contains("overlap") && e.contains("`b`") && e.contains("`a`"),
            "{e}"
        );
        let e = err(file(serde_json::json!({"a": entry(4, 8)}), &[0; 8]));
        assert!(
            e.contains("bytes 0..4 of the data section belong to no tensor"),
            "{e}"
        );
        let e = err(file(serde_json::json!({"a": entry(0, 4)}), &[0; 8]));
        assert!(e.contains("has 8 bytes but the tensors cover 4"), "{e}");
        // A wrong dtype is reported by name when the tensor is decoded.
        let f = SafetensorsFile::from_bytes(
            file(
                serde_json::json!({"h": {"dtype": "F16", "shape": [2], "data_offsets": [0, 4]}}),
                &[0; 4],
            ),
            p(),
        )
        .unwrap();
        let e = f.tensor("h").unwrap_err().to_string();
        assert!(
            e.contains("case.safetensors") && e.contains("tensor `h` has dtype F16, expected F32"),
            "{e}"
        );
        assert!(f.tensors().is_err());
    }

    #[test]
    fn the_header_is_read_alone_and_truncation_is_caught() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let path = dir.join("sub/x.safetensors");
        let (t, u, meta) = sample();
        write(&path, &[("t".into(), &t), ("u".into(), &u)], &meta).unwrap();
        let h = read_header(&path).unwrap();
        assert_eq!(h.metadata, meta);
        assert_eq!(h.tensors["u"].shape, [1]);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        let e = read_header(&path).unwrap_err().to_string();
        assert!(
            e.contains("x.safetensors") && e.contains("truncated"),
            "{e}"
        );
        std::fs::write(&path, &bytes[..20]).unwrap();
        let e = SafetensorsFile::read(&path).unwrap_err().to_string();
        assert!(e.contains("does not fit the file (20 bytes)"), "{e}");
    }
}
