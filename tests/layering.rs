//! The house (STYLE.md): every top-level module of `src/` may import only the floors below it, so
//! that no import goes against the floors and no cycle closes between top-level modules.
//!
//! Reads every `.rs` file under `src/`, strips comments, and resolves each `crate::…` and
//! `super::…` path to the top-level module it names. Doc links are comments and do not count.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Each top-level module and the modules it may import. Bottom first.
const FLOORS: &[(&str, &[&str])] = &[
    ("error", &[]),
    ("progress", &[]),
    ("tensor", &["error"]),
    // Camera intrinsics and 4×4 matrices as tensors: what both the data sets and the geometry ops
    // speak, so it sits below both.
    ("camera", &["tensor", "error"]),
    ("autograd", &["tensor", "error"]),
    ("nn", &["autograd", "tensor", "error"]),
    ("geometry", &["autograd", "camera", "tensor", "error"]),
    (
        "model",
        &["nn", "geometry", "autograd", "camera", "tensor", "error"],
    ),
    (
        "loss",
        &[
            "model", "nn", "geometry", "autograd", "camera", "tensor", "error",
        ],
    ),
    // Beside the learning floors: files, data sets and metrics never see autograd or a model.
    ("data", &["camera", "tensor", "error", "progress"]),
    ("metrics", &["data", "tensor", "error"]),
    ("export", &["metrics", "data", "tensor", "error"]),
    // Test support for the parity suite.
    ("parity", &["nn", "autograd", "tensor", "error"]),
    // Inference: the networks of a run and their predictions; never the training options, the
    // checkpoint format or the losses.
    (
        "infer",
        &[
            "model", "nn", "geometry", "autograd", "camera", "tensor", "error", "data", "metrics",
            "progress",
        ],
    ),
    (
        "train",
        &[
            "infer", "loss", "model", "nn", "geometry", "autograd", "camera", "tensor", "error",
            "data", "metrics", "export", "progress",
        ],
    ),
    (
        "cli",
        &[
            "train", "infer", "loss", "model", "nn", "geometry", "autograd", "camera", "tensor",
            "error", "data", "metrics", "export", "progress",
        ],
    ),
];

/// Imports against the floors that are known and still to be removed, with the reason. The test
/// fails if one of them disappears (remove it here then) as well as on any other.
const KNOWN: &[(&str, &str, &str)] = &[];

/// The crate root's re-exports (src/lib.rs) and the module each comes from.
const ROOT_ALIASES: &[(&str, &str)] = &[
    ("Error", "error"),
    ("Result", "error"),
    ("Tensor", "tensor"),
    ("Grads", "autograd"),
    ("Op", "autograd"),
    ("Tape", "autograd"),
    ("Var", "autograd"),
];

fn top_module(id: &str) -> String {
    ROOT_ALIASES
        .iter()
        .find(|(a, _)| *a == id)
        .map_or(id, |(_, m)| m)
        .to_string()
}

/// Removes `//` comments (line, doc and trailing) and the contents of string literals, so that
/// only code is scanned.
fn code_only(src: &str) -> String {
    let mut out = String::with_capacity(src.len());
    for line in src.lines() {
        let mut in_str = false;
        let mut prev = '\0';
        let mut chars = line.chars().peekable();
        while let Some(c) = chars.next() {
            if in_str {
                if c == '"' && prev != '\\' {
                    in_str = false;
                    out.push('"');
                }
                prev = if prev == '\\' && c == '\\' { '\0' } else { c };
                continue;
            }
            if c == '/' && chars.peek() == Some(&'/') {
                break;
            }
            if c == '"' && prev != '\'' {
                in_str = true;
            }
            out.push(c);
            prev = c;
        }
        out.push('\n');
    }
    out
}

fn ident_at(s: &str) -> &str {
    let end = s
        .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .unwrap_or(s.len());
    &s[..end]
}

/// The top-level modules named by `crate::a…` and `crate::{a…, b…}` in `code`.
fn crate_targets(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (i, _) in code.match_indices("crate::") {
        if i > 0 {
            let before = code[..i].chars().next_back().unwrap_or(' ');
            if before.is_ascii_alphanumeric() || before == '_' || before == '$' {
                continue;
            }
        }
        let rest = &code[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let mut depth = 0usize;
            let mut start = true;
            for (j, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if c.is_whitespace() => {}
                    _ => {
                        if start && depth == 0 {
                            let id = ident_at(&group[j..]);
                            if !id.is_empty() {
                                out.insert(top_module(id));
                            }
                        }
                        start = false;
                    }
                }
            }
        } else {
            let id = ident_at(rest);
            if !id.is_empty() {
                out.insert(top_module(id));
            }
        }
    }
    out
}

/// The top-level modules reached by `super::` chains from a file at module path `path`
/// (`["train", "trainer"]` for src/train/trainer.rs).
fn super_targets(code: &str, path: &[String]) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (i, _) in code.match_indices("super::") {
        if i > 0 {
            let before = code[..i].chars().next_back().unwrap_or(' ');
            if before.is_ascii_alphanumeric() || before == '_' || before == ':' {
                continue;
            }
        }
        let mut rest = &code[i..];
        let mut depth = 0;
        while let Some(r) = rest.strip_prefix("super::") {
            depth += 1;
            rest = r;
        }
        // `super` of a module is its parent; the file's own module is the last element.
        if depth >= path.len() {
            let id = ident_at(rest);
            if !id.is_empty() {
                out.insert(top_module(id));
            }
        }
    }
    out
}

/// Module path of a file relative to `src/`: `train/trainer.rs` → [train, trainer],
/// `train/mod.rs` → [train], `error.rs` → [error].
fn module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts
}

/// Every (from, to) import between distinct top-level modules, with one file that makes it.
fn imports(files: &BTreeMap<std::path::PathBuf, String>) -> BTreeMap<(String, String), String> {
    let mut out = BTreeMap::new();
    for (rel, src) in files {
        let path = module_path(rel);
        let Some(top) = path.first().cloned() else {
            continue;
        };
        if top == "lib" || top == "main" {
            continue;
        }
        let code = code_only(src);
        let mut targets = crate_targets(&code);
        targets.extend(super_targets(&code, &path));
        for t in targets {
            if t != top {
                out.entry((top.clone(), t))
                    .or_insert_with(|| rel.display().to_string());
            }
        }
    }
    out
}

/// Imports that the floors do not allow (unknown modules included), as messages.
fn violations(found: &BTreeMap<(String, String), String>) -> Vec<(String, String, String)> {
    let floors: BTreeMap<&str, &[&str]> = FLOORS.iter().copied().collect();
    let mut out = Vec::new();
    for ((from, to), file) in found {
        let ok = match floors.get(from.as_str()) {
            Some(allowed) => allowed.contains(&to.as_str()),
            None => false,
        };
        if !ok {
            out.push((from.clone(), to.clone(), file.clone()));
        }
    }
    out
}

fn read_src() -> BTreeMap<std::path::PathBuf, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = BTreeMap::new();
    let mut stack = vec![root.clone()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).expect("read src/") {
            let p = e.expect("dir entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let text = std::fs::read_to_string(&p).expect("read a source file");
                out.insert(
                    p.strip_prefix(&root).expect("under src").to_path_buf(),
                    text,
                );
            }
        }
    }
    out
}

#[test]
fn every_top_level_module_is_on_a_floor() {
    let src = read_src();
    let listed: BTreeSet<&str> = FLOORS.iter().map(|(m, _)| *m).collect();
    let present: BTreeSet<String> = src
        .keys()
        .filter_map(|p| module_path(p).first().cloned())
        .filter(|m| m != "lib" && m != "main")
        .collect();
    let missing: Vec<&String> = present
        .iter()
        .filter(|m| !listed.contains(m.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "top-level modules without a floor in tests/layering.rs: {missing:?}"
    );
}

#[test]
fn imports_follow_the_floors() {
    let found = imports(&read_src());
    let bad = violations(&found);
    let mut unexpected = Vec::new();
    for (from, to, file) in &bad {
        if !KNOWN.iter().any(|(f, t, _)| f == from && t == to) {
            unexpected.push(format!("{from} → {to} ({file})"));
        }
    }
    let gone: Vec<String> = KNOWN
        .iter()
        .filter(|(f, t, _)| !bad.iter().any(|(bf, bt, _)| bf == f && bt == t))
        .map(|(f, t, why)| format!("{f} → {t} ({why})"))
        .collect();
    for (from, to, why) in KNOWN {
        println!("known: {from} → {to}: {why}");
    }
    assert!(
        unexpected.is_empty(),
        "imports against the floors: {unexpected:?}"
    );
    assert!(
        gone.is_empty(),
        "known imports no longer present, remove them from KNOWN: {gone:?}"
    );
}

#[test]
fn floors_have_no_cycle() {
    // Every allowed import points to a module listed earlier, so the allowed graph is acyclic.
    for (i, (m, allowed)) in FLOORS.iter().enumerate() {
        for a in *allowed {
            let j = FLOORS.iter().position(|(n, _)| n == a);
            assert!(
                j.is_some_and(|j| j < i),
                "{m} may import {a}, which is not a floor below it"
            );
        }
    }
}

#[test]
fn a_planted_back_import_is_caught() {
    let mut files = BTreeMap::new();
    files.insert(
        "tensor/mod.rs".into(),
        "use crate::error::Result;\n/// [`Var`](crate::autograd::Var)\nfn f() {}\n".to_string(),
    );
    files.insert(
        "autograd/ops/x.rs".into(),
        "use crate::{tensor::Tensor, nn::ParamStore};\nconst S: &str = \"crate::train\";\n"
            .to_string(),
    );
    files.insert(
        "train/mod.rs".into(),
        "fn g() { super::cli::run(); }\n".to_string(),
    );
    let found = imports(&files);
    let bad: Vec<(String, String)> = violations(&found)
        .into_iter()
        .map(|(f, t, _)| (f, t))
        .collect();
    assert_eq!(
        bad,
        vec![
            ("autograd".to_string(), "nn".to_string()),
            ("train".to_string(), "cli".to_string())
        ]
    );
    assert!(found.contains_key(&("tensor".to_string(), "error".to_string())));
    assert!(!found.contains_key(&("tensor".to_string(), "autograd".to_string())));
    assert!(!found.contains_key(&("autograd".to_string(), "train".to_string())));
}
