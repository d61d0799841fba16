//! Reading the parity vectors computed by the reference PyTorch code (`shared/parity/` layout:
//! `manifest.json` + one `<case>.safetensors` per case), the deterministic weight formula, and the
//! comparison rule. `tests/parity.rs` drives it; any directory laid out the same way can be
//! checked (`TCDEPTH_PARITY_DIR`).
//!
//! Facts used (from the parity README): `fnv1a64` hashing, the SplitMix64 finaliser `mix64`,
//! `hwave(key, i) = sin(2π·u)` for weights, `wave(key, i) = sin(2π·frac(phase + i·φ))` for inputs and
//! objectives, and the per-tensor weight rules (conv weight, BatchNorm weight, bias, running stats).

pub mod kinks;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::error::{Error, Result};
use crate::nn::ParamStore;
use crate::tensor::rng::mix64;
use crate::tensor::safetensors::SafetensorsFile;
use crate::tensor::{Tensor, numel};

pub use crate::tensor::rng::{fnv1a64, fnv1a64_bytes};

/// The weight sequence `hwave(key, i)` (f64; round once to f32).
pub fn hwave(key: &str, i: usize) -> f64 {
    let z = fnv1a64(key).wrapping_add((i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let u = (mix64(z) >> 11) as f64 / (1u64 << 53) as f64;
    (std::f64::consts::TAU * u).sin()
}

/// The smooth input/objective sequence `wave(key, i)` (f64).
pub fn wave(key: &str, i: usize) -> f64 {
    const PHI: f64 = 0.618_033_988_749_894_9;
    let phase = (fnv1a64(key) >> 11) as f64 / (1u64 << 53) as f64;
    let x = phase + i as f64 * PHI;
    (std::f64::consts::TAU * (x - x.floor())).sin()
}

/// `f32(wave(key, i))` over a shape: the objective weights of output `t` use key `objective/<t>`.
pub fn wave_tensor(key: &str, shape: &[usize]) -> Tensor {
    Tensor::from_vec(
        shape,
        (0..numel(shape)).map(|i| wave(key, i) as f32).collect(),
    )
}

/// The deterministic value of a model tensor `<component>/<name>` of the given shape, or `None`
/// for tensors the formula leaves alone (`num_batches_tracked`, constants such as `gamma`).
pub fn weight_value(component: &str, name: &str, shape: &[usize]) -> Option<Tensor> {
    let key = format!("{component}/{name}");
    let n = numel(shape);
    let fill = |f: &dyn Fn(f64) -> f64| {
        Tensor::from_vec(shape, (0..n).map(|i| f(hwave(&key, i)) as f32).collect())
    };
    if name.ends_with("num_batches_tracked") {
        None
    } else if name.ends_with(".running_mean") {
        Some(fill(&|h| 0.1 * h))
    } else if name.ends_with(".running_var") {
        Some(fill(&|h| 1.0 + 0.25 * h))
    } else if name.ends_with(".bias") {
        Some(fill(&|h| 0.1 * h))
    } else if name.ends_with(".weight") && shape.len() == 4 {
        let fan_in = (shape[1] * shape[2] * shape[3]) as f64;
        let s = (4.0 / fan_in).sqrt();
        Some(fill(&|h| h * s))
    } else if name.ends_with(".weight") && shape.len() == 1 {
        Some(fill(&|h| 1.0 + 0.1 * h))
    } else {
        None
    }
}

/// Fills every tensor of `store` whose name starts with `prefix` (e.g. `""`) using component
/// `component` and the name after `prefix`; returns how many were set.
pub fn init_store(store: &mut ParamStore, component: &str, prefix: &str) -> usize {
    let ids: Vec<_> = store.ids().collect();
    let mut n = 0;
    for id in ids {
        let Some(name) = store.name(id).strip_prefix(prefix).map(str::to_string) else {
            continue;
        };
        let shape = store.get(id).shape().to_vec();
        if let Some(t) = weight_value(component, &name, &shape) {
            *store.get_mut(id) = t;
            n += 1;
        }
    }
    n
}

/// The directory holding the parity cases: `TCDEPTH_PARITY_DIR`, else `tests/data/parity` of this
/// crate.
pub fn default_dir() -> PathBuf {
    std::env::var_os("TCDEPTH_PARITY_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/parity"))
}

/// The manifest: every case entry, by name, in file order.
pub struct Manifest {
    /// Directory of the manifest.
    pub dir: PathBuf,
    /// Case entries in file order.
    pub cases: Vec<Value>,
}

impl Manifest {
    /// Reads `dir/manifest.json`.
    pub fn open(dir: &Path) -> Result<Manifest> {
        let p = dir.join("manifest.json");
        let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
        let v: Value =
            serde_json::from_str(&text).map_err(|e| Error::parse(&p, e.line(), e.to_string()))?;
        let cases = v["cases"]
            .as_array()
            .ok_or_else(|| Error::Data(format!("{}: no `cases` array", p.display())))?
            .clone();
        Ok(Manifest {
            dir: dir.to_path_buf(),
            cases,
        })
    }

    /// Opens one case's tensors.
    pub fn case(&self, entry: &Value) -> Result<CaseFile> {
        let file = entry["file"]
            .as_str()
            .ok_or_else(|| Error::Data(format!("case {} has no `file`", entry["name"])))?;
        let path = self.dir.join(file);
        let tensors = SafetensorsFile::read(&path)?.tensors()?;
        Ok(CaseFile {
            entry: entry.clone(),
            path,
            tensors,
        })
    }
}

/// Corrected reference gradients for shipped cases whose own are wrong
/// (`tests/data/parity_corrected/`: `manifest.json` + one `<case>.safetensors` holding only the
/// replaced gradients, under the shipped names and sampling; README there says how they were made).
pub struct Corrections {
    /// Directory of the corrections.
    pub dir: PathBuf,
    /// Entries of its `manifest.json`.
    pub cases: Vec<Value>,
}

impl Corrections {
    /// `tests/data/parity_corrected` of this crate. Deliberately not affected by
    /// `TCDEPTH_PARITY_DIR`: a correction names the exact shipped file it corrects.
    pub fn default_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/parity_corrected")
    }

    /// Reads `dir/manifest.json`.
    pub fn open(dir: &Path) -> Result<Corrections> {
        let m = Manifest::open(dir)?;
        Ok(Corrections {
            dir: m.dir,
            cases: m.cases,
        })
    }

    /// The entry for case `name`.
    pub fn entry(&self, name: &str) -> Option<&Value> {
        self.cases.iter().find(|c| c["name"] == name)
    }
}

/// One case: its manifest entry and its stored tensors.
pub struct CaseFile {
    /// The manifest entry.
    pub entry: Value,
    /// The `.safetensors` path.
    pub path: PathBuf,
    tensors: BTreeMap<String, Tensor>,
}

/// The outcome of comparing one tensor.
#[derive(Debug, Clone)]
pub struct Check {
    /// `output.<name>`, `grad.<name>`, …
    pub tensor: String,
    /// Max |ours − reference| / max |reference|.
    pub rel_err: f64,
    /// Tolerance used.
    pub tol: f64,
}

impl Check {
    /// Whether the check passed.
    pub fn ok(&self) -> bool {
        self.rel_err <= self.tol
    }
}

fn shape_of(v: &Value) -> Vec<usize> {
    v["shape"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|d| d.as_u64().map(|d| d as usize))
                .collect()
        })
        .unwrap_or_default()
}

impl CaseFile {
    /// The case name.
    pub fn name(&self) -> &str {
        self.entry["name"].as_str().unwrap_or("?")
    }

    /// The case kind.
    pub fn kind(&self) -> &str {
        self.entry["kind"].as_str().unwrap_or("?")
    }

    /// An option of the case (`options.<key>`).
    pub fn option(&self, key: &str) -> &Value {
        &self.entry["options"][key]
    }

    /// A stored tensor by its full name (`input.image`, `sample.X`, …).
    pub fn raw(&self, name: &str) -> Result<&Tensor> {
        self.tensors
            .get(name)
            .ok_or_else(|| Error::Data(format!("{}: no tensor `{name}`", self.path.display())))
    }

    /// Input `name` in full: stored, or regenerated from its `feature` formula (and checked
    /// against the stored sample).
    pub fn input(&self, name: &str) -> Result<Tensor> {
        let e = &self.entry["inputs"][name];
        if e.is_null() {
            return Err(Error::Data(format!(
                "case {}: no input `{name}`",
                self.name()
            )));
        }
        let shape = shape_of(e);
        if e["stored"] == "full" {
            return Ok(self.raw(&format!("input.{name}"))?.reshape(&shape));
        }
        let f = &e["formula"];
        if f["type"] != "feature" {
            return Err(Error::Data(format!(
                "case {}: input `{name}` has formula {f} (not regenerable)",
                self.name()
            )));
        }
        let key = f["key"].as_str().unwrap_or_default();
        let t = Tensor::from_vec(
            &shape,
            (0..numel(&shape))
                .map(|i| (0.5 + 0.5 * wave(key, i)) as f32)
                .collect(),
        );
        let stride = e["stride"].as_u64().unwrap_or(1) as usize;
        let sample = self.raw(&format!("inputsample.{name}"))?;
        for (j, &s) in sample.data().iter().enumerate() {
            let v = t.data()[j * stride];
            if (v - s).abs() > 1e-6 {
                return Err(Error::Data(format!(
                    "case {}: regenerated input {name}[{}] = {v} but the stored sample says {s}",
                    self.name(),
                    j * stride
                )));
            }
        }
        Ok(t)
    }

    /// Replaces the case's reference gradients with the corrected ones of `corrections`, if it has
    /// an entry for this case made from this very file (same byte length and FNV-1a 64). Returns
    /// `Ok(None)` when it applies, `Ok(Some(why not))` when this case file is a different one (the
    /// tensors are left alone), and an error when the correction is malformed: it must replace
    /// exactly the case's gradient tensors, with their shapes, and nothing else (the forward outputs
    /// always stay the shipped ones). The tolerance of a replaced gradient uses the larger of the
    /// shipped and the corrected `f64_rel_dev`.
    pub fn apply_correction(&mut self, corrections: &Corrections) -> Result<Option<String>> {
        let name = self.name().to_string();
        let Some(c) = corrections.entry(&name) else {
            return Err(Error::Data(format!(
                "{}: no corrected reference for case {name}",
                corrections.dir.display()
            )));
        };
        let bytes = std::fs::read(&self.path).map_err(|e| Error::io(&self.path, e))?;
        let hash = format!("{:016x}", fnv1a64_bytes(&bytes));
        let want_len = c["corrects"]["file_bytes"].as_u64().unwrap_or(0);
        let want_hash = c["corrects"]["file_fnv1a64"].as_str().unwrap_or("");
        if bytes.len() as u64 != want_len || hash != want_hash {
            return Ok(Some(format!(
                "{} ({} bytes, FNV-1a {hash}) is not the file the correction was made for \
                 ({want_len} bytes, FNV-1a {want_hash})",
                self.path.display(),
                bytes.len()
            )));
        }
        let file = corrections.dir.join(c["file"].as_str().unwrap_or_default());
        let fixed = SafetensorsFile::read(&file)?.tensors()?;
        let grads: BTreeMap<String, String> = self.entry["grads"]
            .as_object()
            .map(|o| {
                o.iter()
                    .map(|(g, e)| {
                        (
                            e["tensor"].as_str().unwrap_or_default().to_string(),
                            g.clone(),
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        let replaced: Vec<&String> = fixed.keys().collect();
        if replaced != grads.keys().collect::<Vec<_>>() {
            return Err(Error::Data(format!(
                "{}: replaces {replaced:?}, but case {name}'s gradients are {:?}",
                file.display(),
                grads.keys().collect::<Vec<_>>()
            )));
        }
        for (tname, t) in fixed {
            let shipped = self.raw(&tname)?;
            if shipped.shape() != t.shape() {
                return Err(Error::Data(format!(
                    "{}: {tname} has shape {:?}, the shipped one {:?}",
                    file.display(),
                    t.shape(),
                    shipped.shape()
                )));
            }
            let dev = c["replaces"][&tname]["f64_rel_dev"]
                .as_f64()
                .ok_or_else(|| {
                    Error::Data(format!("{}: no f64_rel_dev for {tname}", file.display()))
                })?;
            let e = &mut self.entry["grads"][&grads[&tname]]["f64_rel_dev"];
            *e = Value::from(e.as_f64().unwrap_or(0.0).max(dev));
            self.tensors.insert(tname, t);
        }
        Ok(None)
    }

    /// Applies the case's **buffer overrides** (README "Files"): each key `<component>/<name>` of
    /// the entry's `buffers` object replaces the store tensor of that name (stored under
    /// `<component>/<name>` as well, e.g. `teacher_encoder/encoder.bn1.running_var`) with the
    /// case's tensor `buffers.<key>.tensor`. Returns how many were replaced; an error names the
    /// case and the tensor when a key is not in the store or the shapes differ.
    pub fn apply_buffers(&self, store: &mut ParamStore) -> Result<usize> {
        let Some(buffers) = self.entry["buffers"].as_object() else {
            return Ok(0);
        };
        for (key, e) in buffers {
            let tname = e["tensor"].as_str().unwrap_or_default();
            let t = self.raw(tname)?;
            let id = store.find(key).ok_or_else(|| {
                Error::Data(format!(
                    "case {}: buffer override `{key}` names no tensor of the model",
                    self.name()
                ))
            })?;
            let want = store.get(id).shape().to_vec();
            if t.numel() != numel(&want) {
                return Err(Error::Data(format!(
                    "case {}: buffer override `{key}` ({tname}) has shape {:?}, the model's is {want:?}",
                    self.name(),
                    t.shape()
                )));
            }
            *store.get_mut(id) = t.reshape(&want);
        }
        Ok(buffers.len())
    }

    /// Names of the outputs in the manifest.
    pub fn output_names(&self) -> Vec<String> {
        self.entry["outputs"]
            .as_object()
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default()
    }

    /// Names of the gradients in the manifest (`<component>/<param>` or an input name).
    pub fn grad_names(&self) -> Vec<String> {
        self.entry["grads"]
            .as_object()
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default()
    }

    /// Compares `ours` with output (`section = "outputs"`) or gradient (`"grads"`) `name`,
    /// whether stored in full or as a strided sample. Tolerance: `max(default_tol, 4·f64_rel_dev)`.
    pub fn compare(
        &self,
        section: &str,
        name: &str,
        ours: &Tensor,
        default_tol: f64,
    ) -> Result<Check> {
        let e = &self.entry[section][name];
        if e.is_null() {
            return Err(Error::Data(format!(
                "case {}: no {section} entry `{name}`",
                self.name()
            )));
        }
        let shape = shape_of(e);
        if ours.numel() != numel(&shape) {
            return Err(Error::Data(format!(
                "case {}: {name}: ours has shape {:?}, reference {:?}",
                self.name(),
                ours.shape(),
                shape
            )));
        }
        let tname = e["tensor"].as_str().unwrap_or_default().to_string();
        let reference = self.raw(&tname)?;
        let stride = if e["stored"] == "sample" {
            e["stride"].as_u64().unwrap_or(1) as usize
        } else {
            1
        };
        let mut max_ref = 0.0f64;
        let mut max_err = 0.0f64;
        for (j, &r) in reference.data().iter().enumerate() {
            let o = ours.data()[j * stride] as f64;
            max_ref = max_ref.max((r as f64).abs());
            let d = (o - r as f64).abs();
            max_err = if d.is_nan() {
                f64::INFINITY
            } else {
                max_err.max(d)
            };
        }
        let dev = e["f64_rel_dev"].as_f64().unwrap_or(0.0);
        Ok(Check {
            tensor: tname,
            rel_err: max_err / max_ref.max(1e-30),
            tol: default_tol.max(4.0 * dev),
        })
    }

    /// Objective weights for output `t` (`objective.keys[t]`), shaped like the output.
    pub fn objective_weights(&self, t: &str) -> Result<Tensor> {
        let key = self.entry["objective"]["keys"][t].as_str().ok_or_else(|| {
            Error::Data(format!(
                "case {}: objective has no key for `{t}`",
                self.name()
            ))
        })?;
        Ok(wave_tensor(key, &shape_of(&self.entry["outputs"][t])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_matches_known_vectors() {
        assert_eq!(fnv1a64(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64("a"), 0xaf63_dc4c_8601_ec8c);
    }

    #[test]
    fn weight_rules() {
        let w = weight_value("encoder", "encoder.conv1.weight", &[16, 3, 7, 7]).unwrap();
        assert!(w.abs_max() <= (4.0f32 / 147.0).sqrt() + 1e-6);
        let bn = weight_value("encoder", "encoder.bn1.weight", &[16]).unwrap();
        assert!(bn.data().iter().all(|&v| (0.9..=1.1).contains(&v)));
        assert!(weight_value("encoder", "encoder.bn1.num_batches_tracked", &[]).is_none());
    }
}
