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
//! `TCDEPTH_SIMD=scalar|avx2|avx512` forces a path; a request above what the CPU has (or an
//! unknown value) runs the best level the CPU has and says so on stderr ([`isa_note`]).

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

/// The level kernels use by default: the best the CPU has, unless `TCDEPTH_SIMD` asks for less.
/// A request the CPU cannot run, or an unknown value, prints a warning to stderr once
/// ([`isa_note`]) and runs the best level the CPU has.
pub fn isa() -> Isa {
    choice().0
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
