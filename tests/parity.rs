//! Parity with the reference PyTorch implementation (see `tcdepth::parity` and
//! `tests/data/parity/README.md`).
//!
//! Reads the case directory from `TCDEPTH_PARITY_DIR` (default: `tests/data/parity`), runs the
//! Rust function matching each case's kind and compares every stored output and gradient. Prints
//! one line per case — `parity <case>: ok`, `FAIL (<tensor>, max error …)` or
//! `skipped (<kind> not implemented yet)` — and fails on any FAIL or error.
//!
//! Cases in [`REFERENCE_DEFECTS`] have wrong reference gradients in the shipped set: their
//! gradients are compared against `tests/data/parity_corrected/` instead (always that in-repo
//! directory, whatever `TCDEPTH_PARITY_DIR` says), their forward outputs against the shipped case.
//!
//! Each family of kinds has a file under `tests/parity/` exposing `runners()`.

#[path = "parity/geometry.rs"]
mod geometry;
#[path = "parity/losses.rs"]
mod losses;
#[path = "parity/networks.rs"]
mod networks;

use tcdepth::parity::{CaseFile, Check, Corrections, Manifest, default_dir};

/// Runs one case and returns the comparisons it made.
pub type Runner = fn(&CaseFile) -> tcdepth::Result<Vec<Check>>;

#[path = "parity/metrics.rs"]
mod metrics;

fn runners() -> Vec<(&'static str, Runner)> {
    let mut table: Vec<(&'static str, Runner)> = Vec::new();
    table.extend(networks::runners());
    table.extend(geometry::runners());
    table.extend(losses::runners());
    table.extend(metrics::runners());
    table
}

/// Cases whose shipped reference gradients are wrong, with the reason. Their gradients are
/// compared against the corrected reference in `tests/data/parity_corrected/` (made by
/// `tools/parity/`, see the README there); their forward outputs, which are right, against the
/// shipped case. A correction names the exact shipped file it was made for; against any other
/// file (say a regenerated set) the case is compared as shipped, and the printed line says so.
const REFERENCE_DEFECTS: &[(&str, &str)] = &[
    (
        "spa_temp_grad",
        "shipped fixture has the torch 2.15 BatchNorm-backward defect, see README",
    ),
    (
        "full_forward",
        "shipped fixture's train-mode gradients have the torch 2.15 BatchNorm-backward defect, see README",
    ),
];

/// Cases that fail today, with the reason (none at the moment). They still run and print `FAIL`;
/// the suite fails if one of them starts passing (remove it from this list then) or if any other
/// case fails.
const KNOWN_FAILURES: &[(&str, &str)] = &[];

/// Opens a case, swapping in its corrected gradients if it is a [`REFERENCE_DEFECTS`] case.
/// Returns the case and the note for its printed line.
fn open_case(
    manifest: &Manifest,
    entry: &serde_json::Value,
) -> tcdepth::Result<(CaseFile, String)> {
    let mut case = manifest.case(entry)?;
    let Some((_, why)) = REFERENCE_DEFECTS.iter().find(|(n, _)| *n == case.name()) else {
        return Ok((case, String::new()));
    };
    let corrections = Corrections::open(&Corrections::default_dir())?;
    let note = match case.apply_correction(&corrections)? {
        None if manifest.dir == default_dir_in_repo() => {
            format!("against corrected reference: {why}")
        }
        None => format!(
            "gradients against corrected reference {}/{}.safetensors, not {}: {why}",
            corrections.dir.display(),
            case.name(),
            case.path.display()
        ),
        Some(not) => format!("corrected reference not applicable, compared as shipped: {not}"),
    };
    Ok((case, note))
}

fn default_dir_in_repo() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/parity")
}

#[test]
fn parity_cases() {
    run_cases(&default_dir(), KNOWN_FAILURES);
}

/// Batch-2, 96×320 ResNet18-encoder cases made by `tests/data/parity_kinks/generate.py`
/// (train-mode BatchNorm, and eval mode with running statistics from the case file's buffer
/// overrides). Always this in-repo directory.
#[test]
fn parity_kink_cases() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/parity_kinks");
    run_cases(&dir, KINK_CASE_FAILURES);
}

/// Without the replay the same comparison fails: the few decisions taken the other way here move
/// whole-layer gradients by more than the floor. (Keeps the kink cases from passing by tolerance.)
#[test]
fn parity_kink_case_fails_without_replay() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/parity_kinks");
    let manifest = Manifest::open(&dir).expect("parity manifest");
    let mut entry = manifest
        .cases
        .iter()
        .find(|c| c["name"] == "teacher_encoder_b2_eval")
        .expect("eval kink case")
        .clone();
    entry.as_object_mut().expect("case object").remove("kinks");
    let case = manifest.case(&entry).expect("case");
    let run = runners()
        .into_iter()
        .find(|(k, _)| *k == "resnet_encoder")
        .expect("runner")
        .1;
    let checks = run(&case).expect("run");
    let worst = checks
        .iter()
        .filter(|c| !c.ok())
        .map(|c| format!("{} {:.2e} > {:.2e}", c.tensor, c.rel_err, c.tol))
        .collect::<Vec<_>>();
    println!("without the kink replay: {worst:?}");
    assert!(
        !worst.is_empty(),
        "the eval kink case passed without replaying its kinks"
    );
}

/// Failing kink cases (none): each case's ReLU-kink and max-pool-tie decisions are replayed
/// from its `kinks` file, and everything else is compared at the usual floor.
const KINK_CASE_FAILURES: &[(&str, &str)] = &[];

/// Runs every case of `dir` and fails on a failure not in `known`.
fn run_cases(dir: &std::path::Path, known: &[(&str, &str)]) {
    let dir = dir.to_path_buf();
    let manifest = Manifest::open(&dir).expect("parity manifest");
    let table = runners();
    let mut failures = Vec::new();
    for entry in &manifest.cases {
        let name = entry["name"].as_str().unwrap_or("?");
        let kind = entry["kind"].as_str().unwrap_or("?");
        // TCDEPTH_PARITY_ONLY=<substring> runs only the matching cases (debugging).
        if let Ok(only) = std::env::var("TCDEPTH_PARITY_ONLY")
            && !name.contains(only.as_str())
        {
            continue;
        }
        let Some((_, run)) = table.iter().find(|(k, _)| *k == kind) else {
            println!("parity {name}: skipped ({kind} not implemented yet)");
            continue;
        };
        let file = dir.join(entry["file"].as_str().unwrap_or(""));
        if !file.exists() {
            println!("parity {name}: FAIL (case file {} missing)", file.display());
            failures.push(format!("{name}: case file missing"));
            continue;
        }
        let (result, note) = match open_case(&manifest, entry) {
            Ok((case, note)) => (run(&case), note),
            Err(e) => (Err(e), String::new()),
        };
        let note = if note.is_empty() {
            note
        } else {
            format!("; {note}")
        };
        match result {
            Ok(checks) => {
                let bad: Vec<&Check> = checks.iter().filter(|c| !c.ok()).collect();
                if checks.is_empty() {
                    println!("parity {name}: FAIL (runner compared nothing)");
                    failures.push(format!("{name}: nothing compared"));
                } else if bad.is_empty() {
                    let worst = checks.iter().map(|c| c.rel_err).fold(0.0, f64::max);
                    println!(
                        "parity {name}: ok ({} tensors, worst rel error {worst:.2e}{note})",
                        checks.len()
                    );
                } else {
                    for b in &bad {
                        println!(
                            "parity {name}: FAIL ({}, max error {:.3e} > tol {:.1e}{note})",
                            b.tensor, b.rel_err, b.tol
                        );
                    }
                    failures.push(format!("{name}: {} tensor(s) differ", bad.len()));
                }
            }
            Err(e) => {
                println!("parity {name}: FAIL (error: {e}{note})");
                failures.push(format!("{name}: {e}"));
            }
        }
    }
    let mut unexpected = Vec::new();
    for f in &failures {
        let case = f.split(':').next().unwrap_or("");
        match known.iter().find(|(n, _)| *n == case) {
            Some((_, why)) => println!("parity {case}: known failure ({why})"),
            None => unexpected.push(f.clone()),
        }
    }
    let only = std::env::var("TCDEPTH_PARITY_ONLY").ok();
    for (n, _) in known {
        let ran = only.as_deref().is_none_or(|o| n.contains(o));
        if ran && !failures.iter().any(|f| f.split(':').next() == Some(n)) {
            unexpected.push(format!(
                "{n}: listed in KNOWN_FAILURES but passes now — remove it from the list"
            ));
        }
    }
    assert!(
        unexpected.is_empty(),
        "parity failures:\n{}",
        unexpected.join("\n")
    );
}
