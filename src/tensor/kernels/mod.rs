//! Compute kernels on raw `f32` slices. Each kernel family has a scalar path (the test oracle) and
//! SIMD paths chosen once per call at run time ([`simd::Isa`]); above a measured size the work is
//! split over rayon in fixed-size chunks, so results never depend on the thread count.

pub mod attention;
pub mod conv;
pub mod elementwise;
pub mod gemm;
pub mod grid_sample;
pub mod norm;
pub mod pool;
pub mod reduce;
pub mod resize;
pub mod simd;
pub mod ssim;

/// Below this many elements elementwise kernels run on the calling thread. Measured with
/// `cargo run --release --example par_threshold`: a sigmoid costs about 0.6 ns per element on one
/// core (≈ 19 µs at 32 K), against rayon's fork/join of a few µs, so splitting pays from a few tens
/// of thousands of elements when the second core is free (BENCHMARKS.md, "Engine core").
pub const PAR_MIN_ELEMS: usize = 1 << 15;

/// Fixed chunk length for parallel elementwise work and for blocked reductions.
pub const CHUNK: usize = 1 << 13;
