//! Same seed, same bytes: two training steps give bit-identical checkpoints at 1 and 2 threads and
//! at every SIMD level the CPU has (`TCDEPTH_SIMD=scalar|avx2|avx512`). Each configuration runs
//! the built binary in its own process, so no test changes another's thread pool or ISA choice.

use crate::scratch;
use scratch::Scratch;

use std::path::Path;
use std::process::Command;

use safetensors::SafeTensors;
use tcdepth::tensor::kernels::simd::Isa;

fn tmp() -> Scratch {
    Scratch::new("determinism")
}

fn tcdepth(args: &[&str], env: &[(&str, &str)]) {
    let out = Command::new(env!("CARGO_BIN_EXE_tcdepth"))
        .args(args)
        .envs(env.iter().copied())
        .output()
        .expect("run tcdepth");
    assert!(
        out.status.success(),
        "tcdepth {args:?} with {env:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn isa_name(isa: Isa) -> &'static str {
    match isa {
        Isa::Scalar => "scalar",
        Isa::Avx2 => "avx2",
        Isa::Avx512 => "avx512",
    }
}

/// Every tensor of a checkpoint (name → raw bytes) and its metadata without the run's options
/// (which name the output folder).
type Checkpoint = (Vec<(String, Vec<u8>)>, Vec<(String, String)>);

fn read_checkpoint(path: &Path) -> Checkpoint {
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| (name, view.data().to_vec()))
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta: Vec<(String, String)> = meta
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .filter(|(k, _)| k != "options")
        .collect();
    meta.sort();
    (tensors, meta)
}

#[test]
fn two_training_steps_are_bit_identical_across_threads_and_simd_levels() {
    let root = tmp();
    let data = root.join("synth");
    tcdepth(
        &[
            "synth",
            "--out",
            s(&data),
            "--width",
            "192",
            "--height",
            "64",
            "--frames",
            "8",
            "--lidar-azimuths",
            "600",
            "--moving-cars",
            "0",
            "--seed",
            "3",
        ],
        &[],
    );
    // 96×128 TC-Depth: the full-resolution 4→1 disparity convolution is a matrix–vector product
    // large enough for faer to split its reduction per thread (before the fix, step 2 differed).
    let mut first: Option<(String, Checkpoint)> = None;
    for isa in Isa::available() {
        for threads in ["1", "2"] {
            let label = format!("TCDEPTH_SIMD={} RAYON_NUM_THREADS={threads}", isa_name(isa));
            let out = root.join(format!("run_{}_{threads}", isa_name(isa)));
            tcdepth(
                &[
                    "train",
                    "--model",
                    "tcdepth",
                    "--data",
                    s(&data),
                    "--out",
                    s(&out),
                    "--height",
                    "96",
                    "--width",
                    "128",
                    "--batch-size",
                    "2",
                    "--max-steps",
                    "2",
                    "--epochs",
                    "1",
                    "--width-multiplier",
                    "0.25",
                    "--no-validate",
                ],
                &[
                    ("TCDEPTH_SIMD", isa_name(isa)),
                    ("RAYON_NUM_THREADS", threads),
                ],
            );
            let ckpt = read_checkpoint(&out.join("checkpoint.safetensors"));
            assert!(!ckpt.0.is_empty(), "{label}: empty checkpoint");
            match &first {
                None => first = Some((label, ckpt)),
                Some((want_label, want)) => {
                    assert_eq!(
                        want.1, ckpt.1,
                        "checkpoint metadata differs: {want_label} vs {label}"
                    );
                    assert_eq!(want.0.len(), ckpt.0.len(), "{want_label} vs {label}");
                    for ((name, a), (name_b, b)) in want.0.iter().zip(&ckpt.0) {
                        assert_eq!(name, name_b, "{want_label} vs {label}");
                        assert!(a == b, "{name} differs between {want_label} and {label}");
                    }
                }
            }
        }
    }
}
