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

/// Below this many elements elementwise kernels run on the calling thread: measured on the 2-core
/// AVX-512 machine, rayon's fork/join (~5 µs) only pays off beyond ~32 K elements (BENCHMARKS.md).
pub const PAR_MIN_ELEMS: usize = 1 << 15;

/// Fixed chunk length for parallel elementwise work and for blocked reductions.
pub const CHUNK: usize = 1 << 13;
