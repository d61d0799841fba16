//! The `tcdepth` command line: wiring only; the logic lives in the library.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use tcdepth::metrics::tcm::sig4;

/// tcdepth — temporally consistent self-supervised monocular depth (TC-Depth), in pure Rust.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Print what this build can do (instruction sets, threads).
    Info,
    /// Render a synthetic driving data set in KITTI formats (raw, odometry, splits, LiDAR, GT depth).
    Synth(tcdepth::data::cli::SynthArgs),
    /// The whole method in minutes: synthetic drive → baseline → TC-Depth → metrics → report.
    Demo(tcdepth::cli::demo::DemoArgs),
    /// The paper's experiment: Monodepth2 vs TC-Depth over seeds → Eigen + TCM tables, results.json, plots.
    Reproduce(tcdepth::cli::reproduce::ReproduceArgs),
    /// Train TC-Depth or the Monodepth2 baseline.
    Train(Box<tcdepth::train::cli::TrainArgs>),
    /// Convert a ViSP Castle-simu sequence (frames, true depth and poses) into a folder data set.
    VispToFolder(tcdepth::data::cli::VispArgs),
    /// Export LiDAR ground truth of a split (or a folder's depth/) as a Monodepth2-style gt_depths.npz.
    ExportGt(tcdepth::data::cli::ExportGtArgs),
    /// Eigen depth metrics (abs_rel … δ<1.25³) of external predictions against gt_depths.npz.
    Eval(tcdepth::cli::EvalArgs),
    /// Absolute trajectory error over 5-frame snippets of a pose network or external poses.
    EvalPose(tcdepth::cli::EvalPoseArgs),
    /// Temporal Consistency Metric (k = 3, 5, 7) of per-frame predictions on a sequence with GT.
    Tcm(tcdepth::cli::TcmArgs),
    /// Test-time refinement: fine-tune a copy of a checkpoint on each sample, then predict it.
    Refine(tcdepth::cli::RefineArgs),
    /// Depth maps, 16-bit PNGs and point clouds from a checkpoint for an image, a triplet or a video folder.
    Predict(tcdepth::cli::PredictArgs),
    /// Import the official TC-Depth / Monodepth2 .pth checkpoints (no Python needed).
    Import(tcdepth::cli::import::ImportArgs),
}

fn main() {
    tcdepth::tensor::alloc::tune_allocator();
    let cli = parse_args();
    match cli.command {
        Some(Command::Synth(args)) => match args.run() {
            Ok(s) => println!(
                "wrote {} drive(s) × {} frames to {}: splits train {} / val {} / test {}",
                s.drives.len(),
                s.frames,
                args.out.display(),
                s.train,
                s.val,
                s.test
            ),
            Err(e) => fail(e),
        },
        Some(Command::Reproduce(args)) => match args.run() {
            Ok(r) => {
                for m in &r.models {
                    let g = |k: &str| m.summary.get(k).map(|v| v.mean).unwrap_or(f64::NAN);
                    println!(
                        "{:<48} abs_rel {}  TCM k=3 {}  k=5 {}  k=7 {}",
                        m.name,
                        sig4(g("abs_rel")),
                        sig4(g("tcm3")),
                        sig4(g("tcm5")),
                        sig4(g("tcm7"))
                    );
                }
                println!("report: {}", args.out.join("report.md").display());
            }
            Err(e) => fail(e),
        },
        Some(Command::Demo(args)) => match args.run() {
            Ok(s) => {
                for r in &s.rows {
                    println!(
                        "{:<22} abs_rel {}  δ<1.25 {}  TCM(3) {}",
                        r.name,
                        sig4(r.abs_rel),
                        sig4(r.a1),
                        sig4(r.tcm3)
                    );
                }
                println!("report: {}", s.report.display());
            }
            Err(e) => fail(e),
        },
        Some(Command::Train(args)) => match args.run() {
            Ok(s) if s.rank != 0 => {}
            Ok(s) => {
                if let Some(c) = &s.communication {
                    println!("{c}");
                }
                println!(
                    "trained {} steps; checkpoint {}",
                    s.steps,
                    s.checkpoint.display()
                );
                if let (Some(a), Some(b)) = (s.first_loss, s.last_loss) {
                    println!("loss {a:.4} → {b:.4}");
                }
                for (e, r) in &s.validation {
                    println!("epoch {e} validation abs_rel {:.4}", r.mean.abs_rel);
                }
            }
            Err(e) => fail(e),
        },
        Some(Command::VispToFolder(args)) => match args.run() {
            Ok(n) => println!("wrote {n} frames to {}", args.out.display()),
            Err(e) => fail(e),
        },
        Some(Command::ExportGt(args)) => match args.run() {
            Ok(n) => println!("wrote {n} depth maps to {}", args.out.display()),
            Err(e) => fail(e),
        },
        Some(Command::Eval(args)) => match args.run() {
            Ok(report) => {
                print!("{}", report.table());
                if let Some(j) = &args.json {
                    println!("wrote {}", j.display());
                }
            }
            Err(e) => fail(e),
        },
        Some(Command::EvalPose(args)) => match args.run() {
            Ok(r) => {
                println!("{}: {} frames; {}", r.sequence, r.frames, r.prediction);
                print!("{}", r.report.table());
                for (what, p) in [("json", &args.json), ("plot", &args.plot)] {
                    if let Some(p) = p {
                        println!("wrote {what} {}", p.display());
                    }
                }
            }
            Err(e) => fail(e),
        },
        Some(Command::Tcm(args)) => match args.run() {
            Ok(run) => {
                println!("{}: {} snippets", run.sequence, run.targets.len());
                println!("protocol: {}", run.protocol);
                for r in &run.reports {
                    print!("{}", r.table());
                }
                if let Some(j) = &args.json {
                    println!("wrote {}", j.display());
                }
            }
            Err(e) => fail(e),
        },
        Some(Command::Refine(args)) => match args.run() {
            Ok(s) => println!(
                "refined {} sample(s) × {} steps ({:.2} s per sample): {}",
                s.samples.len(),
                s.options.steps,
                s.seconds_per_sample,
                args.out.join("disp.npy").display()
            ),
            Err(e) => fail(e),
        },
        Some(Command::Predict(args)) => match args.run() {
            Ok(s) => {
                println!(
                    "{:?} checkpoint at {}×{}: predicted {} frame(s) into {}",
                    s.model,
                    s.size.1,
                    s.size.0,
                    s.frames,
                    args.out.display()
                );
                for f in &s.fused {
                    println!("fused cloud {}", f.display());
                }
            }
            Err(e) => fail(e),
        },
        Some(Command::Import(args)) => match args.run() {
            Ok(s) => {
                for (f, n) in &s.files {
                    println!("{}: {n} tensors", f.display());
                }
                println!(
                    "{:?} at {}×{} (width ×{}): {}",
                    s.options.model,
                    s.options.width,
                    s.options.height,
                    s.options.width_multiplier,
                    s.checkpoint.display()
                );
            }
            Err(e) => fail(e),
        },
        Some(Command::Info) | None => {
            println!("tcdepth {}", env!("CARGO_PKG_VERSION"));
            println!(
                "SIMD levels available: {:?}",
                tcdepth::tensor::kernels::simd::Isa::available()
            );
            println!(
                "SIMD level in use: {:?}",
                tcdepth::tensor::kernels::simd::isa()
            );
            if let Some(note) = tcdepth::tensor::kernels::simd::isa_note() {
                println!("SIMD note: {note}");
            }
            println!("rayon threads: {}", rayon::current_num_threads());
        }
    }
    if tcdepth::autograd::profile::enabled() {
        eprint!("{}", tcdepth::autograd::profile::report(40));
    }
}

/// Parses the command line with every option that takes a value accepting a leading `-`: a
/// negative number then reaches the option's own parser, whose message names the option
/// (`invalid value '-1' for '--epochs <EPOCHS>'`) instead of clap's `unexpected argument '-1'`.
fn parse_args() -> Cli {
    let mut cmd = Cli::command();
    let names: Vec<String> = cmd
        .get_subcommands()
        .map(|c| c.get_name().to_string())
        .collect();
    for name in names {
        cmd = cmd.mut_subcommand(name, |c| {
            c.mut_args(|a| {
                if a.get_action().takes_values() {
                    a.allow_negative_numbers(true)
                } else {
                    a
                }
            })
        });
    }
    let matches = cmd.get_matches();
    Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit())
}

fn fail(e: tcdepth::Error) -> ! {
    eprintln!("error: {e}");
    std::process::exit(1)
}
