//! Allocator tuning for the engine's allocation pattern.
//!
//! Every op allocates its output (and, in backward, its gradient) afresh, and at 192×640 many of
//! those buffers are megabytes. glibc serves allocations above its mmap threshold (128 KiB,
//! adapting up to 32 MiB) with fresh `mmap`s and returns them with `munmap` on free, so the next
//! step's buffers are new pages the kernel must zero: a profile of one training step put ≈ 17 %
//! of the time in page clearing and faults (BENCHMARKS.md, "Training step"). Raising the mmap
//! threshold to its maximum and the trim threshold far above the working set keeps freed buffers
//! in the heap for the next op instead; measured on the 192×640 training step: 13.6 s → 10.8 s.
//! The price is that the process keeps its peak heap until exit, which a training or inference
//! run reuses anyway.
//!
//! Buffers above 32 MiB (the threshold's ceiling; e.g. a 3×32×192×640 gradient) would still be
//! `mmap`ed and `munmap`ed per op, and with two threads every `munmap` sends the other core a
//! TLB-shootdown interrupt: a 2-thread profile of a 32→16 decoder convolution at 192×640 spent
//! over half its time there (2 threads 4× slower than one). `M_MMAP_MAX = 0` serves those from
//! the heap as well: that convolution's 2-thread forward+backward 252 → 87 ms, the 192×640
//! training step 10.97 → 10.12 s (2 threads) and 16.5 → 15.0 s (1 thread).

use std::sync::Once;

/// Buffers up to this size come from the heap and are reused (glibc's maximum mmap threshold on
/// 64-bit targets).
pub const MMAP_THRESHOLD: i32 = 32 << 20;

/// Tunes the process allocator once (later calls do nothing). Called by the `tcdepth` binary and
/// the benchmarks at start-up; library users opt in by calling it themselves. A no-op where the
/// allocator is not glibc's.
pub fn tune_allocator() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        // SAFETY: `mallopt` only changes allocator parameters; it is called once, before the
        // engine's worker threads start allocating (and glibc serialises it internally anyway).
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
            libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
            libc::mallopt(libc::M_TOP_PAD, 256 << 20);
            libc::mallopt(libc::M_MMAP_MAX, 0);
        }
    });
}

#[cfg(test)]
mod tests {
    #[test]
    fn tuning_twice_is_harmless_and_allocation_still_works() {
        super::tune_allocator();
        super::tune_allocator();
        let v = vec![1.0f32; 8 << 20];
        assert_eq!(v.iter().sum::<f32>(), (8 << 20) as f32);
    }
}
