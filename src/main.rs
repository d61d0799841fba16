//! The `tcdepth` command line: wiring only; the logic lives in the library.

use clap::{Parser, Subcommand};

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
}

fn main() {
    let cli = Cli::parse();
    match cli.command {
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
            println!("rayon threads: {}", rayon::current_num_threads());
        }
    }
}
