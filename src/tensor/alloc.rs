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

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Once;
use std::sync::atomic::{AtomicUsize, Ordering};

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

/// The system allocator, counting the bytes it has handed out and not yet taken back.
///
/// A binary that installs it (`#[global_allocator] static A: CountingAlloc = CountingAlloc;`, as
/// `benches/train_step.rs` does) can read [`live_bytes`] and [`peak_live_bytes`]: the peak of
/// what the program itself holds, against which the process's peak RSS shows the allocator's
/// fragmentation and retained free memory. Only the counting is added (two relaxed atomic
/// operations per call); where memory comes from is unchanged, so [`tune_allocator`] still
/// applies. Without it installed both counters stay 0.
pub struct CountingAlloc;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

impl CountingAlloc {
    fn grew(n: usize) {
        let now = LIVE.fetch_add(n, Ordering::Relaxed) + n;
        PEAK.fetch_max(now, Ordering::Relaxed);
    }

    fn shrank(n: usize) {
        LIVE.fetch_sub(n, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to `System`; the counters do not touch memory.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract is `System`'s.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            Self::grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as `alloc`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            Self::grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as `alloc`.
        unsafe { System.dealloc(ptr, layout) };
        Self::shrank(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as `alloc`.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            Self::shrank(layout.size());
            Self::grew(new_size);
        }
        p
    }
}

/// Bytes allocated through [`CountingAlloc`] and not yet freed (0 when it is not installed).
pub fn live_bytes() -> usize {
    LIVE.load(Ordering::Relaxed)
}

/// The largest [`live_bytes`] since the start or the last [`reset_peak_live_bytes`].
pub fn peak_live_bytes() -> usize {
    PEAK.load(Ordering::Relaxed)
}

/// Starts a new peak from the current [`live_bytes`] (to measure one step, say).
pub fn reset_peak_live_bytes() {
    PEAK.store(LIVE.load(Ordering::Relaxed), Ordering::Relaxed);
}

/// This process's peak resident set size in bytes (`VmHWM` of `/proc/self/status`); `None` where
/// that file does not exist or has no such line.
pub fn peak_rss_bytes() -> Option<usize> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: usize = s
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .strip_suffix("kB")?
        .trim()
        .parse()
        .ok()?;
    kb.checked_mul(1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counting_allocator_counts_live_and_peak_bytes() {
        // Not installed in this test binary, so only this test moves the counters.
        let a = CountingAlloc;
        let base = live_bytes();
        reset_peak_live_bytes();
        let l1 = Layout::from_size_align(1000, 8).unwrap();
        let l2 = Layout::from_size_align(24, 8).unwrap();
        // SAFETY: non-zero layouts; each pointer is freed once with its current layout.
        unsafe {
            let p = a.alloc(l1);
            let q = a.alloc_zeroed(l2);
            assert_eq!(live_bytes(), base + 1024);
            let p = a.realloc(p, l1, 3000);
            assert_eq!(live_bytes(), base + 3024);
            a.dealloc(p, Layout::from_size_align(3000, 8).unwrap());
            a.dealloc(q, l2);
        }
        assert_eq!(live_bytes(), base);
        assert_eq!(peak_live_bytes(), base + 3024);
        reset_peak_live_bytes();
        assert_eq!(peak_live_bytes(), base);
    }

    #[test]
    fn tuning_twice_is_harmless_and_allocation_still_works() {
        super::tune_allocator();
        super::tune_allocator();
        let v = vec![1.0f32; 8 << 20];
        assert_eq!(v.iter().sum::<f32>(), (8 << 20) as f32);
    }
}
