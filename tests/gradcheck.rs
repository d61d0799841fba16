//! Gradient checks for every op in `OPS` (see `tcdepth::autograd::gradcheck`).
//!
//! Each op family has a file under `tests/gradcheck/` exposing `cases()`: (op name, case generator)
//! pairs. `every_op_passes` runs each generator through proptest with seeds from a deterministic
//! RNG (set `TCDEPTH_GRADCHECK_SEED` to explore other seeds, `TCDEPTH_GRADCHECK_CASES` for more
//! cases per op); `every_op_has_a_case` fails if a name in `OPS` has no generator.

#[path = "gradcheck/attention.rs"]
mod attention_cases;
#[path = "gradcheck/cnn.rs"]
mod cnn_cases;
#[path = "gradcheck/core.rs"]
mod core_cases;
#[path = "gradcheck/geometry.rs"]
mod geometry_cases;

use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use tcdepth::autograd::gradcheck::{Case, Gen, check};
use tcdepth::autograd::ops::OPS;

/// A named case generator.
pub type CaseGen = (&'static str, fn(&mut Gen) -> Case);

fn all_cases() -> Vec<CaseGen> {
    [
        core_cases::cases(),
        cnn_cases::cases(),
        attention_cases::cases(),
        geometry_cases::cases(),
    ]
    .concat()
}

#[test]
fn every_op_has_a_case() {
    let cases = all_cases();
    let missing: Vec<&str> = OPS
        .iter()
        .copied()
        .filter(|op| !cases.iter().any(|(n, _)| n == op))
        .collect();
    assert!(
        missing.is_empty(),
        "ops in OPS without a gradcheck case: {missing:?}"
    );
    for (n, _) in &cases {
        assert!(
            OPS.contains(n),
            "gradcheck case for `{n}`, which is not in OPS"
        );
    }
}

#[test]
fn every_op_passes() {
    let n_cases: u32 = std::env::var("TCDEPTH_GRADCHECK_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(6);
    let seed: u64 = std::env::var("TCDEPTH_GRADCHECK_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20261215);
    let mut failures = Vec::new();
    for (name, make) in all_cases() {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[8..8 + name.len().min(24)].copy_from_slice(&name.as_bytes()[..name.len().min(24)]);
        let rng = TestRng::from_seed(RngAlgorithm::ChaCha, &key);
        let config = Config {
            cases: n_cases,
            failure_persistence: None,
            ..Config::default()
        };
        let mut runner = TestRunner::new_with_rng(config, rng);
        let result = runner.run(&proptest::num::u64::ANY, |s| {
            let case = make(&mut Gen::new(s));
            if case.op != name {
                return Err(TestCaseError::fail(format!(
                    "generator for `{name}` made a `{}` case",
                    case.op
                )));
            }
            check(&case, s).map(|_| ()).map_err(TestCaseError::fail)
        });
        if let Err(e) = result {
            failures.push(format!("{name}: {e}"));
        }
    }
    assert!(
        failures.is_empty(),
        "gradcheck failures:\n{}",
        failures.join("\n")
    );
}

#[test]
fn detach_blocks_the_gradient() {
    use tcdepth::{Tape, Tensor};
    let tape = Tape::new();
    let x = tape.leaf(Tensor::from_vec(&[3], vec![1.0, 2.0, 3.0]));
    let y = (x * x.detach()).sum();
    let g = tape.backward(y);
    // d/dx (x · stop(x)) = stop(x)
    assert_eq!(g.get(x).unwrap().data(), &[1.0, 2.0, 3.0]);
    assert!(!x.detach().requires_grad());
}
