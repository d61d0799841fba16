//! The data-parallel scale model of BENCHMARKS.md: the expected wall time of the paper's schedule
//! (30 epochs of the Eigen-Zhou split, batch 6 per machine) on N = 1…64 machines, from a measured
//! batch-1 step time and gradient size.
//!
//! ```text
//! cargo run --release --example scale_model -- --step 10.8 --grad-mb 167.1
//! cargo run --release --example scale_model -- --step 10.8 --grad-mb 167.1 --big-speedup 8
//! ```
//!
//! Per step `t = t_compute + t_comm`: `t_compute` = 6 × the batch-1 step (the step is linear in
//! the batch), and a ring all-reduce of S bytes at link bandwidth B and latency L takes
//! `2 (N−1)/N · S / B + 2 (N−1) · L`. "No overlap" charges that whole time; "overlap" charges only
//! the share of the last 25 MiB bucket (what is left after the backward pass ends).

const TRIPLETS: u64 = 39_810;
const EPOCHS: u64 = 30;
const BATCH: u64 = 6;
const BUCKET_MB: f64 = 25.0 * 1.048_576;
/// Usable bandwidths of 1 and 10 GbE in GB/s.
const GBE1: f64 = 0.117;
const GBE10: f64 = 1.17;

fn arg(args: &[String], name: &str, default: Option<f64>) -> f64 {
    match args.iter().position(|a| a == name) {
        Some(i) => {
            let v = args.get(i + 1).unwrap_or_else(|| {
                eprintln!("{name} needs a value");
                std::process::exit(2)
            });
            v.parse().unwrap_or_else(|_| {
                eprintln!("{name}: `{v}` is not a number");
                std::process::exit(2)
            })
        }
        None => default.unwrap_or_else(|| {
            eprintln!("{name} is required (see the example's doc)");
            std::process::exit(2)
        }),
    }
}

fn human(seconds: f64) -> String {
    let hours = seconds / 3600.0;
    if hours < 48.0 {
        format!("{hours:.1} h")
    } else {
        format!("{:.1} days", hours / 24.0)
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let step = arg(&args, "--step", None);
    let grad_mb = arg(&args, "--grad-mb", None);
    let latency = arg(&args, "--latency-us", Some(50.0)) * 1e-6;
    let big = arg(&args, "--big-speedup", Some(8.0));
    let ring = |n: u64, bw: f64| {
        if n == 1 {
            0.0
        } else {
            let n = n as f64;
            2.0 * (n - 1.0) / n * grad_mb * 1e-3 / bw + 2.0 * (n - 1.0) * latency
        }
    };
    let compute = BATCH as f64 * step;
    println!(
        "t_compute = {BATCH} × {step} s = {compute:.1} s (2-core machine); {big}× faster for the \
         many-core columns; S = {grad_mb} MB; latency {:.0} µs",
        latency * 1e6
    );
    println!();
    println!(
        "| N | steps (30 epochs) | all-reduce, 1 GbE | 2-core, 1 GbE, no overlap | 2-core, 1 GbE, \
         overlap | all-reduce, 10 GbE | 2-core, 10 GbE, no overlap | {big}× machines, 10 GbE, no \
         overlap | {big}× machines, 1 GbE, no overlap |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for n in [1u64, 2, 4, 8, 16, 32, 64] {
        let steps = TRIPLETS / (BATCH * n) * EPOCHS;
        let (r1, r10) = (ring(n, GBE1), ring(n, GBE10));
        let tail = (BUCKET_MB / grad_mb).min(1.0);
        let total = |per_step: f64| human(steps as f64 * per_step);
        let dash = |r: f64| {
            if n == 1 {
                "—".to_string()
            } else {
                format!("{r:.2} s")
            }
        };
        println!(
            "| {n} | {steps} | {} | {} | {} | {} | {} | {} | {} |",
            dash(r1),
            total(compute + r1),
            total(compute + tail * r1),
            dash(r10),
            total(compute + r10),
            total(compute / big + r10),
            total(compute / big + r1),
        );
    }
}
