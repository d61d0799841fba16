//! Running the built `tcdepth` binary from the integration tests (tests/cli.rs,
//! tests/bad_input.rs): every invocation printed with its output, success and clean refusal
//! checked the same way everywhere.

// The suite and the MPI test binary each use a subset of it.
#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// The built binary.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tcdepth"))
}

/// Runs `tcdepth args…` and prints the command line and everything it wrote.
pub fn run(args: &[&str]) -> Output {
    let out = bin().args(args).output().expect("run tcdepth");
    println!(
        "$ tcdepth {}\n{}{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs a command that must succeed and returns its stdout.
#[track_caller]
pub fn ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "tcdepth {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs a case that must fail cleanly — a non-zero exit code, no panic, no signal — and returns
/// its stderr, checked to contain every needle.
#[track_caller]
pub fn refused(args: &[&str], needles: &[&str]) -> String {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "tcdepth {args:?} succeeded on bad input"
    );
    assert_ne!(
        out.status.code(),
        Some(101),
        "tcdepth {args:?} panicked: {err}"
    );
    assert!(
        out.status.code().is_some(),
        "tcdepth {args:?} was killed by a signal: {err}"
    );
    assert!(
        !err.contains("panicked"),
        "tcdepth {args:?} panicked: {err}"
    );
    for n in needles {
        assert!(
            err.contains(n),
            "tcdepth {args:?}: {err:?} does not mention {n:?}"
        );
    }
    err
}

/// [`refused`] without needles: the caller checks the message itself.
#[track_caller]
pub fn fails(args: &[&str]) -> String {
    refused(args, &[])
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}
