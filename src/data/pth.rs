//! PyTorch `torch.save` files of a state dict (the official TC-Depth and Monodepth2 `.pth`
//! checkpoints), read without Python and without running any of the pickle's code.
//!
//! Two container layouts:
//!
//! * **zip** (PyTorch ≥ 1.6): `<name>/data.pkl` (the pickled state dict), `<name>/data/<key>` (one
//!   raw storage per key), `<name>/byteorder` (`little`; absent in old writers, meaning little)
//!   and `<name>/version`.
//! * **legacy** (PyTorch < 1.6, e.g. Monodepth2's released weights): five pickles back to back —
//!   the magic number, the protocol version 1001, the system info (`little_endian`), the state
//!   dict, the sorted list of storage keys — then per key an int64 element count and the raw
//!   storage.
//!
//! In both, a tensor is `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, …)` (or
//! that wrapped in `torch._utils._rebuild_parameter`) whose storage is a persistent id
//! `('storage', torch.<T>Storage, key, location, numel[, view])`; the state dict itself is a
//! `collections.OrderedDict`. Element `(i₀, i₁, …)` of a tensor is storage element
//! `offset + Σ iₖ·strideₖ`, so transposed and sliced views (and tensors sharing a storage) decode
//! as PyTorch would. Storages may be float32, float64, float16, bfloat16, int64 or int32 and are
//! converted to f32 as `tensor.to(torch.float32)` does (round to nearest). Every size, offset and
//! stride is checked against the storage; a truncated or corrupt file is an error, never a panic.
//!
//! The pickle is parsed by [`crate::data::pickle`] with an allow-list of globals (the names
//! above); any other global (`os.system`, a model class, …) or opcode is an error naming it.

use std::collections::BTreeMap;
use std::path::Path;
use std::rc::Rc;

use crate::data::pickle::{self, Py, Rules, as_int, as_str};
use crate::data::zip::read_zip;
use crate::error::{Error, Result};

/// Element type of a storage.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PthDtype {
    /// `torch.float32`.
    F32,
    /// `torch.float64`.
    F64,
    /// `torch.float16`.
    F16,
    /// `torch.bfloat16`.
    BF16,
    /// `torch.int64`.
    I64,
    /// `torch.int32`.
    I32,
}

impl PthDtype {
    fn from_storage(name: &str) -> Option<PthDtype> {
        Some(match name {
            "FloatStorage" => PthDtype::F32,
            "DoubleStorage" => PthDtype::F64,
            "HalfStorage" => PthDtype::F16,
            "BFloat16Storage" => PthDtype::BF16,
            "LongStorage" => PthDtype::I64,
            "IntStorage" => PthDtype::I32,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            PthDtype::F32 | PthDtype::I32 => 4,
            PthDtype::F64 | PthDtype::I64 => 8,
            PthDtype::F16 | PthDtype::BF16 => 2,
        }
    }

    /// Little-endian element `b` (exactly `size()` bytes) as f32, rounded to nearest.
    fn decode(self, b: &[u8]) -> f32 {
        match self {
            PthDtype::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            PthDtype::F64 => f64::from_le_bytes(b.try_into().expect("8 bytes")) as f32,
            PthDtype::F16 => f16_to_f32(u16::from_le_bytes([b[0], b[1]])),
            PthDtype::BF16 => f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16),
            PthDtype::I64 => i64::from_le_bytes(b.try_into().expect("8 bytes")) as f32,
            PthDtype::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32,
        }
    }
}

/// IEEE binary16 → binary32 (exact; NaN payloads kept, subnormals normalised).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let man = (h & 0x3ff) as u32;
    let bits = match (exp, man) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: value m·2⁻²⁴; shift the leading one into the implicit bit.
            let lz = m.leading_zeros() - 22; // zeros above bit 9 within the 10-bit field
            let m = (m << (lz + 1)) & 0x3ff;
            sign | ((127 - 15 - lz) << 23) | (m << 13)
        }
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

/// A decoded tensor: contiguous row-major values converted to f32.
#[derive(Clone, Debug, PartialEq)]
pub struct PthTensor {
    /// The storage's element type in the file.
    pub dtype: PthDtype,
    /// Sizes (empty for a 0-dim tensor).
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values in row-major order.
    pub data: Vec<f32>,
}

/// One value of a state dict.
#[derive(Clone, Debug, PartialEq)]
pub enum PthValue {
    /// A tensor.
    Tensor(PthTensor),
    /// A Python int (e.g. `height`, `width` in `encoder.pth`).
    Int(i64),
    /// A Python float.
    Float(f64),
    /// A Python bool (e.g. `use_stereo`).
    Bool(bool),
    /// A Python string.
    Str(String),
    /// `None`.
    None,
    /// Anything else (a nested container, …), described; never a tensor.
    Other(String),
}

/// A state dict in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateDict {
    /// `(key, value)` in the order the file lists them.
    pub entries: Vec<(String, PthValue)>,
}

impl StateDict {
    /// The value under `key`.
    pub fn get(&self, key: &str) -> Option<&PthValue> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// The integer under `key`, if there is one.
    pub fn int(&self, key: &str) -> Option<i64> {
        match self.get(key) {
            Some(PthValue::Int(v)) => Some(*v),
            _ => None,
        }
    }

    /// The tensors, in file order.
    pub fn tensors(&self) -> impl Iterator<Item = (&str, &PthTensor)> {
        self.entries.iter().filter_map(|(k, v)| match v {
            PthValue::Tensor(t) => Some((k.as_str(), t)),
            _ => None,
        })
    }
}

const STORAGES: [&str; 6] = [
    "FloatStorage",
    "DoubleStorage",
    "HalfStorage",
    "BFloat16Storage",
    "LongStorage",
    "IntStorage",
];

/// The only globals a state dict needs. CUDA storage names appear in files saved from a GPU
/// (Monodepth2's); they are names only, and the bytes are read on the CPU.
const TORCH_RULES: Rules = Rules {
    globals: &[
        ("collections", "OrderedDict"),
        ("torch._utils", "_rebuild_tensor_v2"),
        ("torch._utils", "_rebuild_parameter"),
        ("torch", "FloatStorage"),
        ("torch", "DoubleStorage"),
        ("torch", "HalfStorage"),
        ("torch", "BFloat16Storage"),
        ("torch", "LongStorage"),
        ("torch", "IntStorage"),
        ("torch.cuda", "FloatStorage"),
        ("torch.cuda", "DoubleStorage"),
        ("torch.cuda", "HalfStorage"),
        ("torch.cuda", "BFloat16Storage"),
        ("torch.cuda", "LongStorage"),
        ("torch.cuda", "IntStorage"),
    ],
    persistent_ids: true,
};

/// Plain pickles of the legacy header (ints, a dict of ints and bools): no globals at all.
const PLAIN_RULES: Rules = Rules {
    globals: &[],
    persistent_ids: false,
};

/// Reads a `torch.save` file holding a state dict.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Weights`] naming the file and the problem
/// (not a PyTorch file, truncated, a foreign global or opcode, a storage too short for a tensor, an
/// unsupported storage type, big-endian storages, a top-level object that is not a dict).
pub fn read_pth(path: &Path) -> Result<StateDict> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_pth(&bytes).map_err(|e| Error::Weights(format!("{}: {e}", path.display())))
}

/// Parses the bytes of a `torch.save` file (zip or legacy layout); see [`read_pth`].
///
/// # Errors
/// A message naming the problem.
pub fn parse_pth(b: &[u8]) -> std::result::Result<StateDict, String> {
    if b.starts_with(b"PK\x03\x04") {
        parse_zip(b)
    } else if b.first() == Some(&0x80) {
        parse_legacy(b)
    } else {
        Err(format!(
            "not a PyTorch checkpoint ({} bytes, neither a zip archive nor a pickle)",
            b.len()
        ))
    }
}

fn parse_zip(b: &[u8]) -> std::result::Result<StateDict, String> {
    let members = read_zip(b).map_err(|e| format!("PyTorch zip checkpoint: {e}"))?;
    let pkl = members
        .iter()
        .find(|(n, _)| n.ends_with("/data.pkl") && n.matches('/').count() == 1)
        .ok_or("PyTorch zip checkpoint without a <name>/data.pkl member")?;
    let prefix = &pkl.0[..pkl.0.len() - "data.pkl".len()];
    let member = |n: &str| {
        members
            .iter()
            .find(|(m, _)| m.strip_prefix(prefix) == Some(n))
            .map(|(_, d)| d.as_slice())
    };
    if let Some(order) = member("byteorder").filter(|o| *o != b"little") {
        return Err(format!(
            "{prefix}byteorder is {:?}: only little-endian storages are supported",
            String::from_utf8_lossy(order)
        ));
    }
    let root = pickle::load(&pkl.1, &TORCH_RULES).map_err(|e| format!("{}: {e}", pkl.0))?;
    let entries = entries(&root).map_err(|e| format!("{}: {e}", pkl.0))?;
    let mut storages = BTreeMap::new();
    for (name, data) in &members {
        if let Some(key) = name
            .strip_prefix(prefix)
            .and_then(|n| n.strip_prefix("data/"))
        {
            storages.insert(key.to_string(), data.as_slice());
        }
    }
    decode_all(entries, &storages, &format!("{prefix}data/"))
}

/// The legacy layout's first pickle: protocol 2, `LONG1` of the 10-byte magic number.
const LEGACY_MAGIC: [u8; 15] = [
    0x80, 0x02, 0x8a, 0x0a, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19, 0x2e,
];

fn parse_legacy(b: &[u8]) -> std::result::Result<StateDict, String> {
    if !b.starts_with(&LEGACY_MAGIC) {
        return Err(
            "a pickle without PyTorch's magic number: not a torch.save file (or one saved with \
             a pickle protocol other than 2)"
                .into(),
        );
    }
    let mut p = LEGACY_MAGIC.len();
    let mut next = |rules: &Rules, what: &str| -> std::result::Result<Rc<Py>, String> {
        let (o, n) = pickle::load_prefix(&b[p.min(b.len())..], rules)
            .map_err(|e| format!("legacy PyTorch checkpoint, {what}: {e}"))?;
        p += n;
        Ok(o)
    };
    let version = next(&PLAIN_RULES, "protocol version")?;
    if as_int(&version) != Some(1001) {
        return Err("legacy PyTorch checkpoint whose protocol version is not 1001".into());
    }
    let info = next(&PLAIN_RULES, "system info")?;
    let little = dict_items(&info)
        .ok()
        .and_then(|d| {
            d.into_iter()
                .find(|(k, _)| as_str(k).as_deref() == Some("little_endian"))
        })
        .and_then(|(_, v)| as_int(&v));
    if little != Some(1) {
        return Err(
            "legacy PyTorch checkpoint from a big-endian machine (or without system \
                    info): only little-endian storages are supported"
                .into(),
        );
    }
    let root = next(&TORCH_RULES, "state dict")?;
    let keys = next(&PLAIN_RULES, "storage keys")?;
    let entries = entries(&root).map_err(|e| format!("legacy PyTorch checkpoint: {e}"))?;
    let Py::List(keys) = &*keys else {
        return Err("legacy PyTorch checkpoint: the storage keys are not a list".into());
    };
    let mut dtypes: BTreeMap<&str, PthDtype> = BTreeMap::new();
    for (_, e) in &entries {
        if let Entry::Tensor(t) = e {
            dtypes.insert(&t.storage.key, t.storage.dtype);
        }
    }
    let mut storages: BTreeMap<String, &[u8]> = BTreeMap::new();
    for k in keys.borrow().iter() {
        let key = as_str(k).ok_or("legacy PyTorch checkpoint: a storage key is not a string")?;
        let &dtype = dtypes
            .get(key.as_str())
            .ok_or_else(|| format!("storage `{key}` is listed but no tensor uses it"))?;
        let head = p
            .checked_add(8)
            .and_then(|end| b.get(p..end))
            .ok_or_else(|| {
                format!("storage `{key}`: the file ends before its element count (truncated)")
            })?;
        let numel = usize::try_from(u64::from_le_bytes(head.try_into().expect("8 bytes")))
            .map_err(|_| format!("storage `{key}`: element count does not fit"))?;
        p += 8;
        let len = numel
            .checked_mul(dtype.size())
            .ok_or_else(|| format!("storage `{key}`: {numel} elements overflow"))?;
        let data = p
            .checked_add(len)
            .and_then(|end| b.get(p..end))
            .ok_or_else(|| {
                format!(
                    "storage `{key}`: {len} bytes announced but only {} remain (truncated)",
                    b.len().saturating_sub(p)
                )
            })?;
        p += len;
        storages.insert(key, data);
    }
    decode_all(entries, &storages, "the storage list")
}

/// A storage a tensor refers to (its persistent id).
#[derive(Debug)]
struct StorageRef {
    key: String,
    dtype: PthDtype,
    numel: usize,
}

/// A tensor before its storage is read.
#[derive(Debug)]
struct TensorRef {
    storage: StorageRef,
    offset: usize,
    size: Vec<usize>,
    stride: Vec<usize>,
}

enum Entry {
    Tensor(TensorRef),
    Value(PthValue),
}

/// A dict's `(key, value)` pairs.
type Items = Vec<(Rc<Py>, Rc<Py>)>;

fn dict_items(o: &Py) -> std::result::Result<Items, String> {
    match o {
        Py::Dict(d) => Ok(d.borrow().clone()),
        other => Err(format!(
            "the top-level object is {}, not a state dict (an OrderedDict of tensors)",
            describe(other)
        )),
    }
}

fn describe(o: &Py) -> String {
    match o {
        Py::None => "None".into(),
        Py::Bool(_) => "a bool".into(),
        Py::Int(_) => "an int".into(),
        Py::Float(_) => "a float".into(),
        Py::Str(_) => "a string".into(),
        Py::Bytes(_) => "bytes".into(),
        Py::Tuple(_) => "a tuple".into(),
        Py::List(_) => "a list".into(),
        Py::Dict(_) => "a dict".into(),
        Py::Global(m, n) => format!("the global {m}.{n}"),
        Py::Object { func, .. } => match &**func {
            Py::Global(m, n) => format!("a {m}.{n}(…) object"),
            _ => "an object".into(),
        },
        Py::Persistent(_) => "a persistent id".into(),
    }
}

fn usize_of(o: &Py, what: &str) -> std::result::Result<usize, String> {
    as_int(o)
        .and_then(|v| usize::try_from(v).ok())
        .ok_or_else(|| format!("{what} is not a non-negative integer"))
}

fn usizes(o: &Py, what: &str) -> std::result::Result<Vec<usize>, String> {
    let Py::Tuple(t) = o else {
        return Err(format!("{what} is not a tuple"));
    };
    t.iter().map(|v| usize_of(v, what)).collect()
}

/// The global a call was made to, as `module.name`.
fn callee(o: &Py) -> Option<(String, &Py)> {
    match o {
        Py::Object { func, args, .. } => match &**func {
            Py::Global(m, n) => Some((format!("{m}.{n}"), &**args)),
            _ => None,
        },
        _ => None,
    }
}

fn tensor_ref(o: &Py) -> std::result::Result<TensorRef, String> {
    let (f, args) = callee(o).ok_or("not a tensor")?;
    let Py::Tuple(a) = args else {
        return Err(format!("{f}: arguments are not a tuple"));
    };
    match f.as_str() {
        "torch._utils._rebuild_parameter" => {
            let inner = a.first().ok_or("_rebuild_parameter without arguments")?;
            tensor_ref(inner)
        }
        "torch._utils._rebuild_tensor_v2" => {
            if a.len() < 4 {
                return Err(format!(
                    "{f} with {} arguments, expected at least 4",
                    a.len()
                ));
            }
            let Py::Persistent(pid) = &*a[0] else {
                return Err(format!(
                    "{f}: the storage is {}, not a persistent id",
                    describe(&a[0])
                ));
            };
            let Py::Tuple(pid) = &**pid else {
                return Err("a storage persistent id that is not a tuple".into());
            };
            // ('storage', torch.<T>Storage, key, location, numel[, view_metadata])
            if pid.len() < 5 || as_str(&pid[0]).as_deref() != Some("storage") {
                return Err(
                    "a persistent id that is not ('storage', type, key, location, numel)".into(),
                );
            }
            let dtype = match &*pid[1] {
                Py::Global(_, n) => PthDtype::from_storage(n).ok_or_else(|| {
                    format!(
                        "storage type {n} is not supported (only {})",
                        STORAGES.join(", ")
                    )
                })?,
                other => return Err(format!("storage type is {}", describe(other))),
            };
            let key = as_str(&pid[2]).ok_or("a storage key that is not a string")?;
            if pid.len() > 5 && !matches!(&*pid[5], Py::None) {
                return Err(format!(
                    "storage `{key}` is a legacy storage view, which is not supported"
                ));
            }
            Ok(TensorRef {
                storage: StorageRef {
                    numel: usize_of(&pid[4], "a storage's element count")?,
                    key,
                    dtype,
                },
                offset: usize_of(&a[1], "a tensor's storage offset")?,
                size: usizes(&a[2], "a tensor's size")?,
                stride: usizes(&a[3], "a tensor's stride")?,
            })
        }
        _ => Err(format!("{f}(…) is not a tensor")),
    }
}

fn entries(root: &Py) -> std::result::Result<Vec<(String, Entry)>, String> {
    let mut out = Vec::new();
    for (k, v) in dict_items(root)? {
        let key = match &*k {
            Py::Str(s) => s.clone(),
            other => {
                return Err(format!(
                    "a state dict key is {}, not a string",
                    describe(other)
                ));
            }
        };
        let e = match &*v {
            Py::None => Entry::Value(PthValue::None),
            Py::Bool(b) => Entry::Value(PthValue::Bool(*b)),
            Py::Int(i) => Entry::Value(PthValue::Int(*i)),
            Py::Float(x) => Entry::Value(PthValue::Float(*x)),
            Py::Str(s) => Entry::Value(PthValue::Str(s.clone())),
            o @ Py::Object { .. } => {
                Entry::Tensor(tensor_ref(o).map_err(|e| format!("entry `{key}`: {e}"))?)
            }
            other => Entry::Value(PthValue::Other(describe(other))),
        };
        out.push((key, e));
    }
    Ok(out)
}

fn decode_all(
    entries: Vec<(String, Entry)>,
    storages: &BTreeMap<String, &[u8]>,
    place: &str,
) -> std::result::Result<StateDict, String> {
    let mut out = Vec::with_capacity(entries.len());
    for (key, e) in entries {
        let v = match e {
            Entry::Value(v) => v,
            Entry::Tensor(t) => {
                let s = &t.storage;
                let data = storages.get(&s.key).ok_or_else(|| {
                    format!("tensor `{key}`: storage `{}` is not in {place}", s.key)
                })?;
                check_storage_len(&s.key, data.len(), s.dtype, s.numel)
                    .map_err(|e| format!("tensor `{key}`: {e}"))?;
                PthValue::Tensor(decode(&t, data).map_err(|e| format!("tensor `{key}`: {e}"))?)
            }
        };
        out.push((key, v));
    }
    Ok(StateDict { entries: out })
}

fn check_storage_len(
    key: &str,
    len: usize,
    dtype: PthDtype,
    numel: usize,
) -> std::result::Result<(), String> {
    let want = numel
        .checked_mul(dtype.size())
        .ok_or_else(|| format!("storage `{key}`: {numel} elements overflow"))?;
    if len != want {
        return Err(format!(
            "storage `{key}` holds {len} bytes, but its {numel} {dtype:?} elements need {want} \
             (a truncated or corrupt file)"
        ));
    }
    Ok(())
}

/// Gathers a strided view of `data` into a contiguous tensor.
fn decode(t: &TensorRef, data: &[u8]) -> std::result::Result<PthTensor, String> {
    let s = &t.storage;
    if t.size.len() != t.stride.len() {
        return Err(format!(
            "size {:?} and stride {:?} have different lengths",
            t.size, t.stride
        ));
    }
    let n = t
        .size
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| format!("size {:?} overflows", t.size))?;
    if n > 0 {
        // The farthest element the view touches must lie inside the storage.
        let last = t
            .size
            .iter()
            .zip(&t.stride)
            .try_fold(t.offset, |a, (&d, &st)| {
                (d - 1).checked_mul(st).and_then(|x| a.checked_add(x))
            })
            .ok_or_else(|| format!("offset {} with stride {:?} overflows", t.offset, t.stride))?;
        if last >= s.numel {
            return Err(format!(
                "size {:?}, stride {:?} and offset {} reach element {last} of storage `{}`, which \
                 has {} elements",
                t.size, t.stride, t.offset, s.key, s.numel
            ));
        }
    }
    let es = s.dtype.size();
    let mut out = Vec::with_capacity(n);
    let mut idx = vec![0usize; t.size.len()];
    for _ in 0..n {
        let e: usize = t.offset
            + idx
                .iter()
                .zip(&t.stride)
                .map(|(i, st)| i * st)
                .sum::<usize>();
        out.push(s.dtype.decode(&data[e * es..(e + 1) * es]));
        // Row-major odometer.
        for d in (0..idx.len()).rev() {
            idx[d] += 1;
            if idx[d] < t.size[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    Ok(PthTensor {
        dtype: s.dtype,
        shape: t.size.clone(),
        data: out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_to_float_is_exact() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x03ff), 1023.0 * 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x0200), 2f32.powi(-15));
        assert_eq!(f16_to_f32(0x7c00), f32::INFINITY);
        assert!(f16_to_f32(0x7e00).is_nan());
        assert_eq!(f16_to_f32(0x8000).to_bits(), (-0.0f32).to_bits());
        // Every normal and subnormal half against the f64 formula.
        for h in 0u16..0x7c00 {
            let e = (h >> 10) as i32;
            let m = (h & 0x3ff) as f64;
            let v = if e == 0 {
                m * 2f64.powi(-24)
            } else {
                (1.0 + m / 1024.0) * 2f64.powi(e - 15)
            };
            assert_eq!(f16_to_f32(h) as f64, v, "{h:#06x}");
        }
    }

    #[test]
    fn not_a_checkpoint() {
        assert!(parse_pth(b"").unwrap_err().contains("not a PyTorch"));
        assert!(parse_pth(b"hello").unwrap_err().contains("not a PyTorch"));
        assert!(parse_pth(b"\x80\x02K\x01.").unwrap_err().contains("magic"));
        assert!(parse_pth(b"PK\x03\x04trunc").unwrap_err().contains("zip"));
    }
}
