//! Run-time instruction-set dispatch.
//!
//! The kernels are written once as plain loops over slices (`#[inline(always)]` bodies) and
//! compiled three times: for AVX-512F, for AVX2+FMA, and for baseline x86-64 / any other target.
//! LLVM vectorises each copy to the width its `#[target_feature]` allows. The choice is made once
//! per call, never per element, and never with `-C target-cpu=native` (which would build binaries
//! that crash on older CPUs). None of these bodies use fused multiply-add, so all three copies give
//! bit-identical results; tests assert exactly that. (The hand-written convolution tiles do use
//! it: their AVX2 and AVX-512 versions agree bit for bit, the scalar oracle to a tolerance.)
//!
//! `TCDEPTH_SIMD=scalar|avx2|avx512` forces a path for the whole process; a request above what
//! the CPU has (or an unknown value) runs the best level the CPU has and says so on stderr
//! ([`isa_note`]).
//!
//! # Choosing a level in tests: [`with_isa`]
//! [`with_isa`]`(Isa::Scalar, || kernel(…))` runs a closure with the level [`isa`] returns
//! overridden **on the calling thread only** (a thread-local, so tests running in parallel never
//! see each other's choice). It reaches the rayon tasks of a kernel because every kernel reads
//! [`isa`] once, at its entry on the calling thread, and hands the resolved level to its tasks
//! as a value; no task reads the thread-local. Two consequences:
//!
//! * Put the override *inside* `ThreadPool::install`: `install` runs its closure on a worker of
//!   that pool, which does not see the installing thread's override.
//! * A kernel started from inside another call's rayon task (e.g. a per-channel reduction inside
//!   a parallel tape op) resolves its level on that worker thread. The whole engine at one level
//!   is `TCDEPTH_SIMD`, in its own process (`tests/determinism.rs`).

use std::cell::Cell;
use std::sync::OnceLock;

/// An instruction-set level a kernel can be run at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Isa {
    /// Plain code for the baseline target (the oracle).
    Scalar,
    /// AVX2 + FMA (256-bit).
    Avx2,
    /// AVX-512F (512-bit).
    Avx512,
}

impl Isa {
    /// Every level this CPU can run, lowest first (always includes `Scalar`).
    pub fn available() -> Vec<Isa> {
        let mut v = vec![Isa::Scalar];
        if detect_avx2() {
            v.push(Isa::Avx2);
        }
        if detect_avx512() {
            v.push(Isa::Avx512);
        }
        v
    }
}

#[cfg(target_arch = "x86_64")]
fn detect_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}
#[cfg(not(target_arch = "x86_64"))]
fn detect_avx2() -> bool {
    false
}
#[cfg(target_arch = "x86_64")]
fn detect_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}
#[cfg(not(target_arch = "x86_64"))]
fn detect_avx512() -> bool {
    false
}

/// `isa`, lowered to what this CPU supports (so a hand-made `Isa::Avx512` can never run AVX-512
/// code on a CPU without it).
#[inline]
pub fn supported(isa: Isa) -> Isa {
    static BEST: OnceLock<Isa> = OnceLock::new();
    isa.min(*BEST.get_or_init(|| *Isa::available().last().unwrap()))
}

/// The level kernels use: the innermost [`with_isa`] on this thread if there is one, else the
/// best the CPU has, unless `TCDEPTH_SIMD` asks for less. A request the CPU cannot run, or an
/// unknown value, prints a warning to stderr once ([`isa_note`]) and runs the best level the CPU
/// has.
pub fn isa() -> Isa {
    OVERRIDE.with(Cell::get).unwrap_or_else(|| choice().0)
}

thread_local! {
    /// The level set by [`with_isa`] on this thread, if any.
    static OVERRIDE: Cell<Option<Isa>> = const { Cell::new(None) };
}

/// Runs `f` with [`isa`] returning `level` (lowered to what the CPU supports, [`supported`]) on
/// this thread, and restores the previous choice afterwards, also when `f` panics. Nests: the
/// innermost call wins. Kernels called by `f` on this thread run at that level, their rayon tasks
/// included (see the module docs for why, and for the one place it does not reach).
///
/// ```
/// use tcdepth::tensor::kernels::{reduce, simd::{Isa, isa, with_isa}};
/// let x = vec![0.5f32; 100_000];
/// let scalar = with_isa(Isa::Scalar, || reduce::sum(&x));
/// assert_eq!(scalar.to_bits(), reduce::sum(&x).to_bits());
/// assert_eq!(with_isa(Isa::Scalar, isa), Isa::Scalar);
/// ```
pub fn with_isa<T>(level: Isa, f: impl FnOnce() -> T) -> T {
    /// Puts the previous override back when dropped (so a panic in `f` cannot leak the level
    /// into whatever this thread runs next, such as the next test).
    struct Restore(Option<Isa>);
    impl Drop for Restore {
        fn drop(&mut self) {
            OVERRIDE.with(|o| o.set(self.0));
        }
    }
    let _restore = Restore(OVERRIDE.with(|o| o.replace(Some(supported(level)))));
    f()
}

/// Why the level in use differs from what `TCDEPTH_SIMD` asked for, if it does: e.g.
/// `TCDEPTH_SIMD=avx512 asks for AVX-512F, which this CPU does not have; running Avx2`.
pub fn isa_note() -> Option<&'static str> {
    choice().1.as_deref()
}

fn choice() -> &'static (Isa, Option<String>) {
    static CHOICE: OnceLock<(Isa, Option<String>)> = OnceLock::new();
    CHOICE.get_or_init(|| {
        let var = std::env::var("TCDEPTH_SIMD").ok();
        let c = resolve(var.as_deref(), *Isa::available().last().unwrap());
        if let Some(note) = &c.1 {
            eprintln!("warning: {note}");
        }
        c
    })
}

/// The level for a `TCDEPTH_SIMD` value on a CPU whose best level is `best`, and a note when
/// the request cannot be honoured.
fn resolve(var: Option<&str>, best: Isa) -> (Isa, Option<String>) {
    let want = match var {
        None | Some("") => return (best, None),
        Some("scalar") => Isa::Scalar,
        Some("avx2") => Isa::Avx2,
        Some("avx512") => Isa::Avx512,
        Some(other) => {
            return (
                best,
                Some(format!(
                    "TCDEPTH_SIMD={other} is not one of scalar, avx2, avx512; running {best:?}"
                )),
            );
        }
    };
    if want <= best {
        return (want, None);
    }
    let what = match want {
        Isa::Avx512 => "AVX-512F",
        _ => "AVX2 + FMA",
    };
    (
        best,
        Some(format!(
            "TCDEPTH_SIMD={} asks for {what}, which this CPU does not have; running {best:?}",
            var.unwrap_or_default()
        )),
    )
}

/// Defines `$name(isa, args…)` that runs the `#[inline(always)]` body `$body(args…)` compiled for
/// the requested instruction set.
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),*) => $body:path) => {
        $(#[$m])*
        $vis fn $name(isa: $crate::tensor::kernels::simd::Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                let isa = $crate::tensor::kernels::simd::supported(isa);
                #[target_feature(enable = "avx512f")]
                fn v512($($arg: $ty),*) { $body($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                fn v256($($arg: $ty),*) { $body($($arg),*) }
                match isa {
                    // SAFETY: `supported` lowered `isa` to what the CPU has.
                    $crate::tensor::kernels::simd::Isa::Avx512 => unsafe { v512($($arg),*) },
                    $crate::tensor::kernels::simd::Isa::Avx2 => unsafe { v256($($arg),*) },
                    $crate::tensor::kernels::simd::Isa::Scalar => $body($($arg),*),
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                let _ = isa;
                $body($($arg),*)
            }
        }
    };
    // The same for an `unsafe fn` body (one that writes through raw pointers); the wrapper is
    // `unsafe` with the body's contract.
    ($(#[$m:meta])* $vis:vis unsafe fn $name:ident($($arg:ident : $ty:ty),*) => $body:path) => {
        $(#[$m])*
        /// # Safety
        /// The contract of the body this dispatches to.
        $vis unsafe fn $name(isa: $crate::tensor::kernels::simd::Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                let isa = $crate::tensor::kernels::simd::supported(isa);
                #[target_feature(enable = "avx512f")]
                unsafe fn v512($($arg: $ty),*) { unsafe { $body($($arg),*) } }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v256($($arg: $ty),*) { unsafe { $body($($arg),*) } }
                match isa {
                    // SAFETY: `supported` lowered `isa` to what the CPU has; the body's
                    // contract is the caller's.
                    $crate::tensor::kernels::simd::Isa::Avx512 => unsafe { v512($($arg),*) },
                    $crate::tensor::kernels::simd::Isa::Avx2 => unsafe { v256($($arg),*) },
                    $crate::tensor::kernels::simd::Isa::Scalar => unsafe { $body($($arg),*) },
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                let _ = isa;
                // SAFETY: the caller's contract.
                unsafe { $body($($arg),*) }
            }
        }
    };
}
pub(crate) use multiversion;

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn with_isa_is_scoped_nested_per_thread_and_restored_after_a_panic() {
        let outer = isa();
        assert_eq!(with_isa(Isa::Scalar, isa), Isa::Scalar);
        assert_eq!(isa(), outer, "restored after the closure");
        let best = *Isa::available().last().unwrap();
        with_isa(Isa::Scalar, || {
            assert_eq!(with_isa(Isa::Avx512, isa), supported(Isa::Avx512).min(best));
            assert_eq!(isa(), Isa::Scalar, "the outer override is back");
            // Another thread keeps its own choice.
            let other = std::thread::spawn(isa).join().unwrap();
            assert_eq!(other, choice().0);
        });
        let caught = std::panic::catch_unwind(|| with_isa(Isa::Scalar, || panic!("inside")));
        assert!(caught.is_err());
        assert_eq!(isa(), outer, "restored after a panic");
    }

    #[test]
    fn with_isa_reaches_the_tasks_through_the_level_a_kernel_resolves_at_entry() {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        // The pattern every kernel follows: resolve once, hand the value to the tasks.
        let seen: Vec<Isa> = pool.install(|| {
            with_isa(Isa::Scalar, || {
                let level = isa();
                (0..64).into_par_iter().map(|_| level).collect()
            })
        });
        assert!(seen.iter().all(|&l| l == Isa::Scalar));
        // What it does not do: reach a worker that reads the thread-local itself, and the
        // installing thread's override does not reach the closure `install` runs.
        let inside = with_isa(Isa::Scalar, || pool.install(isa));
        assert_eq!(inside, choice().0);
    }

    #[test]
    fn a_level_above_the_cpu_is_reported_not_silently_lowered() {
        assert_eq!(resolve(None, Isa::Avx2), (Isa::Avx2, None));
        assert_eq!(resolve(Some("scalar"), Isa::Avx2), (Isa::Scalar, None));
        assert_eq!(resolve(Some("avx2"), Isa::Avx512), (Isa::Avx2, None));
        let (isa, note) = resolve(Some("avx512"), Isa::Avx2);
        assert_eq!(isa, Isa::Avx2);
        assert!(
            note.unwrap()
                .contains("AVX-512F, which this CPU does not have")
        );
        let (isa, note) = resolve(Some("avx3"), Isa::Scalar);
        assert_eq!(isa, Isa::Scalar);
        assert!(note.unwrap().contains("TCDEPTH_SIMD=avx3 is not one of"));
    }
}
