//! Parity with the reference PyTorch implementation (see `tcdepth::parity` and
//! `tests/data/parity/README.md`).
//!
//! Reads the case directory from `TCDEPTH_PARITY_DIR` (default: `tests/data/parity`), runs the
//! Rust function matching each case's kind and compares every stored output and gradient. Prints
//! one line per case — `parity <case>: ok`, `FAIL (<tensor>, max error …)` or
//! `skipped (<kind> not implemented yet)` — and fails on any FAIL or error.
//!
//! Each family of kinds has a file under `tests/parity/` exposing `runners()`.

#[path = "parity/geometry.rs"]
mod geometry;
#[path = "parity/losses.rs"]
mod losses;
#[path = "parity/networks.rs"]
mod networks;

use tcdepth::parity::{CaseFile, Check, Manifest, default_dir};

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

/// Cases that fail today, with the reason; tracked in the open networks issue. They still run and
/// print `FAIL`; the suite fails if one of them starts passing (remove it from this list then) or
/// if any other case fails.
const KNOWN_FAILURES: &[(&str, &str)] = &[
    (
        "spa_temp_grad",
        "the reference's gradients upstream of block 2's temporal attention are wrong: torch 2.15 CPU BatchNorm \
         backward misreads the batch-1 permuted gradient of the temporal query; ours match a central difference \
         and a corrected PyTorch run; see README, \"The one parity disagreement\"",
    ),
    (
        "full_forward",
        "train-mode gradients go through the same attention module at batch 1 (all 21 outputs match)",
    ),
];

#[test]
fn parity_cases() {
    let dir = default_dir();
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
        let result = manifest.case(entry).and_then(|c| run(&c));
        match result {
            Ok(checks) => {
                let bad: Vec<&Check> = checks.iter().filter(|c| !c.ok()).collect();
                if checks.is_empty() {
                    println!("parity {name}: FAIL (runner compared nothing)");
                    failures.push(format!("{name}: nothing compared"));
                } else if bad.is_empty() {
                    let worst = checks.iter().map(|c| c.rel_err).fold(0.0, f64::max);
                    println!(
                        "parity {name}: ok ({} tensors, worst rel error {worst:.2e})",
                        checks.len()
                    );
                } else {
                    for b in &bad {
                        println!(
                            "parity {name}: FAIL ({}, max error {:.3e} > tol {:.1e})",
                            b.tensor, b.rel_err, b.tol
                        );
                    }
                    failures.push(format!("{name}: {} tensor(s) differ", bad.len()));
                }
            }
            Err(e) => {
                println!("parity {name}: FAIL (error: {e})");
                failures.push(format!("{name}: {e}"));
            }
        }
    }
    let mut unexpected = Vec::new();
    for f in &failures {
        let case = f.split(':').next().unwrap_or("");
        match KNOWN_FAILURES.iter().find(|(n, _)| *n == case) {
            Some((_, why)) => println!("parity {case}: known failure ({why})"),
            None => unexpected.push(f.clone()),
        }
    }
    let only = std::env::var("TCDEPTH_PARITY_ONLY").ok();
    for (n, _) in KNOWN_FAILURES {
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
