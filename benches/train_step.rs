//! One full training step (BENCHMARKS.md "Training step"): TC-Depth forward on the triplet, the
//! pose network on both pairs, the frozen Monodepth2 teacher (motion mask on, as in epochs 0–19),
//! the whole objective of §5 at 4 scales, backward, Adam and the BatchNorm updates — exactly
//! [`train_step`], the function `tcdepth train` calls.
//!
//! * `train_step/192x640_b1`: the published networks, batch 1 (the reference takes ≈ 16 s here).
//! * `train_step/96x320_b1`: the published networks at 96×320, batch 1.
//! * `train_step/small_64x192_b2`: the demo's configuration (width ×0.25, batch 2).
//!
//! Run: `cargo bench --bench train_step` (criterion, 10 samples each; the 192×640 case takes
//! several minutes). `TCDEPTH_BENCH_ONLY=96x320` runs the cases whose name contains it.
//! Before timing, two steps print their peak live bytes (a counting global allocator) and the
//! peak RSS so far; `TCDEPTH_BENCH_MEMORY=1` stops there (BENCHMARKS.md "Memory").
//! `TCDEPTH_PROFILE=1` adds one more step per case and prints where its time went, per op and
//! shape ([`tcdepth::autograd::profile`]).

use criterion::{Criterion, criterion_group, criterion_main};
use tcdepth::data::KittiRaw;
use tcdepth::data::pipeline::{LoaderOptions, make_batch};
use tcdepth::data::synth::{SynthOptions, generate};
use tcdepth::infer::Networks;
use tcdepth::nn::optim::{Adam, AdamConfig};
use tcdepth::tensor::alloc::{self, CountingAlloc};
use tcdepth::train::trainer::train_step;
use tcdepth::train::{ModelKind, TrainOptions};

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

const MIB: f64 = (1u64 << 20) as f64;

fn step(c: &mut Criterion) {
    tcdepth::tensor::alloc::tune_allocator();
    let only = std::env::var("TCDEPTH_BENCH_ONLY").ok();
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10);
    for (name, h, w, width, batch) in [
        ("192x640_b1", 192, 640, 1.0, 1),
        ("96x320_b1", 96, 320, 1.0, 1),
        ("small_64x192_b2", 64, 192, 0.25, 2),
    ] {
        if only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let dir = std::env::temp_dir().join(format!("tcdepth_bench_step_{h}x{w}"));
        if !dir.join("splits/synth/train_files.txt").exists() {
            generate(&SynthOptions {
                out: dir.clone(),
                width: w,
                height: h,
                frames: 6,
                lidar_azimuths: 200,
                ..SynthOptions::default()
            })
            .expect("synthetic drive");
        }
        let opts = TrainOptions {
            model: ModelKind::TcDepth,
            data: dir.clone(),
            out: dir.join("run"),
            height: h,
            width: w,
            batch_size: batch,
            width_multiplier: width,
            teacher: Some(dir.join("teacher")),
            ..TrainOptions::default()
        };
        let ds = KittiRaw::open(&dir, &dir.join("splits/synth/train_files.txt")).expect("split");
        let lopts = LoaderOptions {
            height: h,
            width: w,
            batch_size: batch,
            ..LoaderOptions::eval()
        };
        let order: Vec<usize> = (0..batch).collect();
        let b = make_batch(&ds, &order, 0, &lopts, 0).expect("batch");
        let mut nets = Networks::build(&opts.network_spec());
        let mut adam = Adam::new(AdamConfig {
            lr: opts.learning_rate,
            ..AdamConfig::default()
        });
        let mut k = 0u64;
        // The first step also allocates Adam's moments; the second is every later one.
        for _ in 0..2 {
            k += 1;
            alloc::reset_peak_live_bytes();
            let before = alloc::live_bytes();
            train_step(&mut nets, &mut adam, &b, &opts, true, k).expect("step");
            eprintln!(
                "{name}: step {k}: peak live {:.0} MiB ({:.0} MiB live before it), peak RSS so far {}",
                alloc::peak_live_bytes() as f64 / MIB,
                before as f64 / MIB,
                alloc::peak_rss_bytes()
                    .map_or("unknown".into(), |b| format!("{:.0} MiB", b as f64 / MIB)),
            );
        }
        if std::env::var_os("TCDEPTH_BENCH_MEMORY").is_some() {
            continue;
        }
        g.bench_function(name, |bench| {
            bench.iter(|| {
                k += 1;
                train_step(&mut nets, &mut adam, &b, &opts, true, k).expect("step")
            })
        });
        if tcdepth::autograd::profile::enabled() {
            // One more step on its own, so the table is one step's worth.
            let _ = tcdepth::autograd::profile::take();
            train_step(&mut nets, &mut adam, &b, &opts, true, k + 1).expect("step");
            eprintln!("{name}:\n{}", tcdepth::autograd::profile::report(60));
        }
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
