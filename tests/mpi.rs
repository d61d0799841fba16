//! Data-parallel training under `mpirun` (feature `mpi`): two ranks on localhost stay identical
//! (every 2-rank run here passes `--param-check-every 1`: the ranks compare a hash of their
//! parameters after every step and at the end, and the run fails if they differ), `--sync-bn` at
//! 2 × batch 1 equals one process at batch 2, `mpirun -np 1` is bit-identical to a run without
//! MPI, resume needs the same N and is exact, a killed rank, a NaN on one rank and Ctrl-C fail
//! the job with the last checkpoint intact. Tiny sizes (TC-Depth at 64×192, width 0.25) so each run takes seconds.
#![cfg(feature = "mpi")]

mod scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use tcdepth::Tensor;
use tcdepth::data::synth::{SynthOptions, generate};
use tcdepth::infer::Networks;
use tcdepth::train::checkpoint::{self, Loaded};
use tcdepth::train::open_networks;

fn tmp(name: &str) -> Scratch {
    Scratch::new(&format!("mpi_{name}"))
}

fn drive(dir: &Path) -> PathBuf {
    let out = dir.join("synth");
    generate(&SynthOptions {
        out: out.clone(),
        width: 192,
        height: 64,
        frames: 16,
        seed: 3,
        ..SynthOptions::default()
    })
    .expect("synth");
    out
}

/// `tcdepth train` on `data` into `out` with tiny settings plus `extra`.
fn train_args(data: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--height",
        "64",
        "--width",
        "192",
        "--width-multiplier",
        "0.25",
        "--learning-rate",
        "1e-3",
        "--no-augment",
        "--no-validate",
        "--param-check-every",
        "1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// The binary without MPI.
fn plain(args: &[String]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tcdepth"));
    c.args(args).env("RAYON_NUM_THREADS", "1");
    c
}

/// The binary as `n` ranks on this machine (as root in CI: `--allow-run-as-root`; more ranks than
/// cores: `--oversubscribe`).
fn mpirun(n: usize, args: &[String]) -> Command {
    mpirun_with_env(n, &[], args)
}

/// [`mpirun`] with extra `NAME=value` variables for every rank (`-x`).
fn mpirun_with_env(n: usize, env: &[&str], args: &[String]) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--allow-run-as-root", "--oversubscribe", "-np"])
        .arg(n.to_string())
        .args([
            "-x",
            "RAYON_NUM_THREADS=1",
            "--mca",
            "btl",
            "self,vader,tcp",
        ]);
    for e in env {
        c.args(["-x", e]);
    }
    c.arg(env!("CARGO_BIN_EXE_tcdepth")).args(args);
    c
}

fn ok(mut c: Command) -> Output {
    let o = c.output().expect("spawn");
    assert!(
        o.status.success(),
        "{c:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn load(out: &Path) -> (Networks, Loaded) {
    let (mut nets, _) = open_networks(out).expect("checkpoint");
    let l = checkpoint::load(&out.join("checkpoint.safetensors"), nets.store_mut()).unwrap();
    (nets, l)
}

/// Largest |a − b| over Adam's first moments (after one step `m = 0.1 · gradient`) relative to
/// the tensor's largest |b|, or to 1e-4 of the largest over all tensors for the tensors whose
/// gradient is zero but for rounding (a convolution's bias before a BatchNorm), and the name of
/// the worst tensor.
fn worst_moment_diff(a: &Loaded, b: &Loaded) -> (f32, String) {
    let amax = |t: &Tensor| t.data().iter().fold(0.0f32, |s, v| s.max(v.abs()));
    let global = b.adam.moments.iter().fold(0.0f32, |s, m| s.max(amax(&m.1)));
    let mut worst = (0.0f32, String::new());
    for ((n1, m1, _), (n2, m2, _)) in a.adam.moments.iter().zip(&b.adam.moments) {
        assert_eq!(n1, n2);
        let scale = amax(m2).max(1e-4 * global).max(f32::MIN_POSITIVE);
        let d = m1.max_abs_diff(m2) / scale;
        if d > worst.0 {
            worst = (d, n1.clone());
        }
    }
    worst
}

#[test]
fn sync_bn_at_two_ranks_equals_one_process_at_the_double_batch() {
    let dir = tmp("equal");
    let data = drive(&dir);
    let one = dir.join("one");
    let two_sync = dir.join("two_sync");
    let two = dir.join("two");
    let step = ["--max-steps", "1"];
    ok(plain(&train_args(
        &data,
        &one,
        &[&step[..], &["--batch-size", "2"]].concat(),
    )));
    ok(mpirun(
        2,
        &train_args(
            &data,
            &two_sync,
            &[&step[..], &["--batch-size", "1", "--sync-bn"]].concat(),
        ),
    ));
    ok(mpirun(
        2,
        &train_args(&data, &two, &[&step[..], &["--batch-size", "1"]].concat()),
    ));
    let (_, l1) = load(&one);
    let (_, ls) = load(&two_sync);
    let (_, lp) = load(&two);
    assert_eq!(ls.options.ranks, 2);
    // Gradients (through Adam's first moment) of 2 ranks × batch 1 with global batch statistics
    // match one process at batch 2 to float32 rounding; the running statistics too.
    let (d, name) = worst_moment_diff(&ls, &l1);
    assert!(
        d < 2e-3,
        "--sync-bn: gradient of {name} differs by {d} (relative)"
    );
    // With per-rank statistics the BatchNorm layers see other batches: a visible difference,
    // which is what makes the comparison above able to fail.
    let (d, name) = worst_moment_diff(&lp, &l1);
    assert!(
        d > 1e-2,
        "per-rank BatchNorm unexpectedly equal (worst {name}: {d})"
    );
}

/// Every tensor, Adam's moments, the progress and the options of two checkpoints are equal
/// bit for bit (the file bytes are not: the metadata's key order follows a `HashMap`).
fn assert_same_state(a: &Path, b: &Path) {
    let ((na, la), (nb, lb)) = (load(a), load(b));
    assert_eq!(la.progress, lb.progress);
    assert_eq!(la.adam.step, lb.adam.step);
    for id in na.store().ids() {
        let (x, y) = (na.store().get(id), nb.store().get(id));
        assert!(x == y, "{} differs", na.store().name(id));
    }
    for ((n, m1, v1), (_, m2, v2)) in la.adam.moments.iter().zip(&lb.adam.moments) {
        assert!(m1 == m2 && v1 == v2, "Adam moments of {n} differ");
    }
    assert_eq!(
        serde_json::to_string(&la.options).unwrap(),
        serde_json::to_string(&lb.options).unwrap()
    );
}

/// The loss columns of `log.csv` (everything but the examples-per-second rate).
fn losses(out: &Path) -> Vec<Vec<u64>> {
    let (names, rows) = tcdepth::train::log::read_log(&out.join("log.csv")).unwrap();
    let keep: Vec<usize> = (0..names.len())
        .filter(|&i| !names[i].contains("per_s") && !names[i].contains("rate"))
        .collect();
    rows.iter()
        .map(|(_, v)| keep.iter().map(|&i| v[i].to_bits()).collect())
        .collect()
}

#[test]
fn one_rank_under_mpirun_is_bit_identical_to_the_plain_binary() {
    let dir = tmp("np1");
    let data = drive(&dir);
    let (a, b) = (dir.join("plain"), dir.join("mpi"));
    // The same --out for both: it is recorded in the checkpoint.
    let out = dir.join("run");
    let args = train_args(&data, &out, &["--max-steps", "2", "--batch-size", "2"]);
    ok(plain(&args));
    std::fs::rename(&out, &a).unwrap();
    ok(mpirun(1, &args));
    std::fs::rename(&out, &b).unwrap();
    assert_same_state(&a, &b);
    assert_eq!(losses(&a), losses(&b), "logged losses differ");
}

#[test]
fn resume_with_the_same_ranks_is_exact_and_other_ranks_are_refused() {
    let dir = tmp("resume");
    let data = drive(&dir);
    let full = dir.join("full");
    let part = dir.join("part");
    let b = ["--batch-size", "1", "--checkpoint-every", "1"];
    ok(mpirun(
        2,
        &train_args(&data, &full, &[&b[..], &["--max-steps", "4"]].concat()),
    ));
    ok(mpirun(
        2,
        &train_args(&data, &part, &[&b[..], &["--max-steps", "2"]].concat()),
    ));
    let more = train_args(
        &data,
        &part,
        &[&b[..], &["--max-steps", "4", "--resume"]].concat(),
    );
    let o = mpirun(3, &more).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("ranks (mpirun -np) 2") && err.contains("asks for 3"),
        "resume with 3 ranks of a 2-rank run: {err}"
    );
    ok(mpirun(2, &more));
    let ((a, la), (bn, lb)) = (load(&full), load(&part));
    assert_eq!(la.progress, lb.progress);
    assert_eq!(lb.adam.step, 4);
    for id in a.store().ids() {
        let (x, y): (&Tensor, &Tensor) = (a.store().get(id), bn.store().get(id));
        assert!(x == y, "{} differs after resume", a.store().name(id));
    }
}

/// Rank r's process among the children of `mpirun` (OpenMPI starts local ranks directly).
fn rank_pid(mpirun_pid: u32, rank: usize) -> Option<u32> {
    let want = format!("OMPI_COMM_WORLD_RANK={rank}");
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        // Field 4 of /proc/<pid>/stat is the parent's pid (after the parenthesised name).
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid != Some(mpirun_pid) {
            continue;
        }
        let env = std::fs::read(e.path().join("environ")).unwrap_or_default();
        if env.split(|&b| b == 0).any(|v| v == want.as_bytes()) {
            return Some(pid);
        }
    }
    None
}

/// [`train_args`] at batch 1 with a checkpoint after every step, for `max_steps` steps.
fn every_step_args(data: &Path, out: &Path, max_steps: u64, extra: &[&str]) -> Vec<String> {
    let steps = max_steps.to_string();
    let mut a = vec![
        "--batch-size",
        "1",
        "--checkpoint-every",
        "1",
        "--max-steps",
    ];
    a.push(&steps);
    a.extend_from_slice(extra);
    train_args(data, out, &a)
}

/// Starts a long 2-rank run into `out` (a checkpoint after every step) and returns once its
/// first checkpoint exists.
fn start_long_run(data: &Path, out: &Path) -> std::process::Child {
    let args = every_step_args(data, out, 100_000, &[]);
    let job = mpirun(2, &args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let ckpt = out.join("checkpoint.safetensors");
    let t0 = Instant::now();
    while !ckpt.is_file() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint written"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    job
}

/// Waits (at most a minute) for `job` to end after `what`; its status and stderr.
fn wait_for_end(mut job: std::process::Child, what: &str) -> (std::process::ExitStatus, String) {
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = job.try_wait().unwrap() {
            break s;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(60),
            "the job did not end after {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(job.stderr.as_mut().unwrap(), &mut err).unwrap();
    (status, err)
}

#[test]
fn a_killed_rank_fails_the_job_and_keeps_the_last_checkpoint() {
    let dir = tmp("kill");
    let data = drive(&dir);
    let out = dir.join("run");
    let job = start_long_run(&data, &out);
    let victim = rank_pid(job.id(), 1).expect("rank 1's process");
    let killed = Command::new("kill")
        .args(["-9", &victim.to_string()])
        .status();
    assert!(killed.unwrap().success());
    let (status, err) = wait_for_end(job, "a rank died");
    assert!(!status.success(), "a job with a dead rank succeeded");
    assert!(
        err.contains("rank 1") && (err.contains("signal 9") || err.contains("Killed")),
        "mpirun's message should name the dead rank: {err}"
    );
    let (_, l) = load(&out);
    assert!(l.progress.step >= 1, "the last good checkpoint loads");
}

#[test]
fn a_nan_on_one_rank_stops_every_rank_at_that_step_and_keeps_the_checkpoint() {
    let dir = tmp("nan");
    let data = drive(&dir);
    let out = dir.join("run");
    let args = every_step_args(&data, &out, 8, &[]);
    // Rank 1's batch of step 3 (0-based) carries a NaN; steps 0–2 are good.
    let o = mpirun_with_env(2, &["TCDEPTH_INJECT_NAN=1:3"], &args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a job with a NaN succeeded: {err}");
    // Rank 1 names its non-finite term, rank 0 names rank 1; both stop at the same step.
    assert!(
        err.contains("step 4: rank 1 of 2: loss term") && err.contains("NaN"),
        "rank 1 should name its non-finite term at step 4: {err}"
    );
    assert!(
        err.contains("step 4: rank 1 of 2 failed its forward pass"),
        "rank 0 should stop at the same step and name rank 1: {err}"
    );
    assert!(err.contains("the last good checkpoint"), "{err}");
    let (_, l) = load(&out);
    assert_eq!(
        l.progress.step, 3,
        "the checkpoint after the last good step"
    );
}

#[test]
fn ctrl_c_on_mpirun_stops_the_job_and_the_run_resumes_from_its_checkpoint() {
    let dir = tmp("sigint");
    let data = drive(&dir);
    let out = dir.join("run");
    let job = start_long_run(&data, &out);
    // What a terminal's Ctrl-C sends to mpirun.
    let sent = Command::new("kill")
        .args(["-INT", &job.id().to_string()])
        .status();
    assert!(sent.unwrap().success());
    let (status, _) = wait_for_end(job, "Ctrl-C");
    assert!(!status.success(), "an interrupted job reported success");
    let (_, l) = load(&out);
    let stopped_at = l.progress.step;
    assert!(stopped_at >= 1, "the last good checkpoint loads");
    // The same job resumes from it and finishes two more steps.
    let resume = every_step_args(&data, &out, stopped_at + 2, &["--resume"]);
    ok(mpirun(2, &resume));
    let (_, l) = load(&out);
    assert_eq!(l.progress.step, stopped_at + 2);
}
