//! L1-resident probe of convolution micro-kernel shapes (BENCHMARKS.md, "Convolution"): the
//! tiles with vectors over positions and weights broadcast (`conv_direct`'s 4 × 96 and
//! `conv_rows`'s 8 × 48)
//! against tiles with vectors over output channels (`conv_ovec`: OV vectors × P positions,
//! inputs broadcast), on 16 channels × 9 taps of data that stays in L1. AVX-512 tiles where the
//! CPU has AVX-512F (wall time of a tight loop, so run it on an idle core); AVX2 + FMA tiles of
//! `W` 8-channel vectors × `Q` positions (the `conv_ovec` AVX2 bodies) where it has AVX2, timed
//! as on-CPU time of the thread.
//!
//! `cargo run --release --example kprobe`
#![allow(clippy::needless_range_loop)] // acc[i][j] with both indices reads clearer in a micro-kernel
#[cfg(not(target_arch = "x86_64"))]
fn main() {
    println!("kprobe: x86-64 only");
}

#[cfg(target_arch = "x86_64")]
fn main() {
    if std::arch::is_x86_feature_detected!("avx512f") {
        probe::run();
    } else {
        println!("kprobe: this CPU has no AVX-512F (AVX-512 tiles skipped)");
    }
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        probe_avx2::run();
    }
}

#[cfg(target_arch = "x86_64")]
mod probe_avx2 {
    use std::arch::x86_64::*;

    const STEPS: usize = 144; // 16 channels x 9 taps

    fn cpu_ns() -> u64 {
        std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
            .unwrap_or(0)
    }

    /// `W` weight vectors held in registers, one broadcast per position.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hold_w<const W: usize, const Q: usize>(
        a: *const f32,
        b: *const f32,
        offs: &[usize; STEPS],
        y: *mut f32,
    ) {
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); Q]; W];
            for w in 0..W {
                for q in 0..Q {
                    acc[w][q] = _mm256_loadu_ps(y.add((w * Q + q) * 8));
                }
            }
            for (p, &off) in offs.iter().enumerate() {
                let bp = b.add(off);
                let ap = a.add(p * 8 * W);
                let wv: [__m256; W] = std::array::from_fn(|w| _mm256_loadu_ps(ap.add(8 * w)));
                for q in 0..Q {
                    let x = _mm256_broadcast_ss(&*bp.add(q));
                    for w in 0..W {
                        acc[w][q] = _mm256_fmadd_ps(wv[w], x, acc[w][q]);
                    }
                }
            }
            for w in 0..W {
                for q in 0..Q {
                    _mm256_storeu_ps(y.add((w * Q + q) * 8), acc[w][q]);
                }
            }
        }
    }

    /// `Q` broadcasts held in registers, one weight vector loaded at a time.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hold_x<const W: usize, const Q: usize>(
        a: *const f32,
        b: *const f32,
        offs: &[usize; STEPS],
        y: *mut f32,
    ) {
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); Q]; W];
            for w in 0..W {
                for q in 0..Q {
                    acc[w][q] = _mm256_loadu_ps(y.add((w * Q + q) * 8));
                }
            }
            for (p, &off) in offs.iter().enumerate() {
                let bp = b.add(off);
                let ap = a.add(p * 8 * W);
                let xv: [__m256; Q] = std::array::from_fn(|q| _mm256_broadcast_ss(&*bp.add(q)));
                for w in 0..W {
                    let wv = _mm256_loadu_ps(ap.add(8 * w));
                    for q in 0..Q {
                        acc[w][q] = _mm256_fmadd_ps(wv, xv[q], acc[w][q]);
                    }
                }
            }
            for w in 0..W {
                for q in 0..Q {
                    _mm256_storeu_ps(y.add((w * Q + q) * 8), acc[w][q]);
                }
            }
        }
    }

    /// Position vectors (`conv_rows`): `V` input vectors of 8 positions held, `R` weights
    /// broadcast one at a time (`R·V` accumulators).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pvec<const R: usize, const V: usize>(
        a: *const f32,
        b: *const f32,
        offs: &[usize; STEPS],
        y: *mut f32,
    ) {
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); V]; R];
            for i in 0..R {
                for j in 0..V {
                    acc[i][j] = _mm256_loadu_ps(y.add(i * 64 + 8 * j));
                }
            }
            for (p, &off) in offs.iter().enumerate() {
                let bp = b.add(off);
                let ap = a.add(p * 8);
                let xv: [__m256; V] = std::array::from_fn(|j| _mm256_loadu_ps(bp.add(8 * j)));
                for i in 0..R {
                    let w = _mm256_broadcast_ss(&*ap.add(i));
                    for j in 0..V {
                        acc[i][j] = _mm256_fmadd_ps(w, xv[j], acc[i][j]);
                    }
                }
            }
            for i in 0..R {
                for j in 0..V {
                    _mm256_storeu_ps(y.add(i * 64 + 8 * j), acc[i][j]);
                }
            }
        }
    }

    #[repr(align(64))]
    struct A([f32; 65536]);

    pub fn run() {
        let mut a = Box::new(A([0.01; 65536]));
        let b = Box::new(A([0.02; 65536]));
        let mut y = Box::new(A([0.0; 65536]));
        for (i, v) in a.0.iter_mut().enumerate() {
            *v = (i % 7) as f32 * 1e-3;
        }
        let mut offs = [0usize; STEPS];
        for c in 0..16 {
            for t in 0..9 {
                offs[c * 9 + t] = c * 330 + (t / 3) * 104 + (t % 3);
            }
        }
        let reps = 200_000;
        let run = |name: &str, flops_per: f64, f: &dyn Fn()| {
            for _ in 0..1000 {
                f();
            }
            let c = cpu_ns();
            for _ in 0..reps {
                f();
            }
            let s = (cpu_ns() - c) as f64 / 1e9;
            println!(
                "AVX2 {name}: {:.1} GFLOP/s (on-CPU)",
                flops_per * reps as f64 / s / 1e9
            );
        };
        let (ap, bp, yp) = (a.0.as_ptr(), b.0.as_ptr(), y.0.as_mut_ptr());
        let f = |w: usize, q: usize| 2.0 * 8.0 * (w * q) as f64 * STEPS as f64;
        let o = &offs;
        run("weights held 2x6", f(2, 6), &|| unsafe {
            hold_w::<2, 6>(ap, bp.add(3), o, yp)
        });
        run("weights held 3x4", f(3, 4), &|| unsafe {
            hold_w::<3, 4>(ap, bp.add(3), o, yp)
        });
        run("weights held 4x3", f(4, 3), &|| unsafe {
            hold_w::<4, 3>(ap, bp.add(3), o, yp)
        });
        run("weights held 2x7", f(2, 7), &|| unsafe {
            hold_w::<2, 7>(ap, bp.add(3), o, yp)
        });
        run("weights held 1x12", f(1, 12), &|| unsafe {
            hold_w::<1, 12>(ap, bp.add(3), o, yp)
        });
        run("inputs held 4x3", f(4, 3), &|| unsafe {
            hold_x::<4, 3>(ap, bp.add(3), o, yp)
        });
        run("inputs held 6x2", f(6, 2), &|| unsafe {
            hold_x::<6, 2>(ap, bp.add(3), o, yp)
        });
        run("inputs held 3x4", f(3, 4), &|| unsafe {
            hold_x::<3, 4>(ap, bp.add(3), o, yp)
        });
        run("inputs held 2x6", f(2, 6), &|| unsafe {
            hold_x::<2, 6>(ap, bp.add(3), o, yp)
        });
        run("position vectors 4x3 (conv_rows)", f(4, 3), &|| unsafe {
            pvec::<4, 3>(ap, bp.add(3), o, yp)
        });
        run("position vectors 6x2", f(6, 2), &|| unsafe {
            pvec::<6, 2>(ap, bp.add(3), o, yp)
        });
        run("position vectors 3x4", f(3, 4), &|| unsafe {
            pvec::<3, 4>(ap, bp.add(3), o, yp)
        });
        run("position vectors 2x6", f(2, 6), &|| unsafe {
            pvec::<2, 6>(ap, bp.add(3), o, yp)
        });
        run("position vectors 8x1", f(8, 1), &|| unsafe {
            pvec::<8, 1>(ap, bp.add(3), o, yp)
        });
        run("position vectors 4x2", f(4, 2), &|| unsafe {
            pvec::<4, 2>(ap, bp.add(3), o, yp)
        });
        let _ = &mut y;
    }
}

#[cfg(target_arch = "x86_64")]
mod probe {
    use std::arch::x86_64::*;
    use std::time::Instant;

    const STEPS: usize = 144; // 16 channels x 9 taps

    // MR broadcast weight rows x NV position vectors (conv_direct's 4 x 6, conv_rows's 8 x 3).
    #[target_feature(enable = "avx512f")]
    unsafe fn pvec<const MR: usize, const NV: usize>(
        a: *const f32,
        b: *const f32,
        offs: &[usize],
        y: *mut f32,
    ) {
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); NV]; MR];
            for i in 0..MR {
                for j in 0..NV {
                    acc[i][j] = _mm512_loadu_ps(y.add(i * 96 + 16 * j));
                }
            }
            for (p, &off) in offs.iter().enumerate() {
                let bp = b.add(off);
                let ap = a.add(p * MR);
                let mut xv = [_mm512_setzero_ps(); NV];
                for j in 0..NV {
                    xv[j] = _mm512_loadu_ps(bp.add(16 * j));
                }
                for i in 0..MR {
                    let w = _mm512_set1_ps(*ap.add(i));
                    for j in 0..NV {
                        acc[i][j] = _mm512_fmadd_ps(w, xv[j], acc[i][j]);
                    }
                }
            }
            for i in 0..MR {
                for j in 0..NV {
                    _mm512_storeu_ps(y.add(i * 96 + 16 * j), acc[i][j]);
                }
            }
        }
    }

    // OV output-channel vectors x P positions (broadcast inputs).
    #[target_feature(enable = "avx512f")]
    unsafe fn ovec<const OV: usize, const P: usize>(
        a: *const f32,
        b: *const f32,
        offs: &[usize; STEPS],
        y: *mut f32,
    ) {
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); P]; OV];
            for i in 0..OV {
                for j in 0..P {
                    acc[i][j] = _mm512_loadu_ps(y.add((i * P + j) * 16));
                }
            }
            for (p, &off) in offs.iter().enumerate() {
                let bp = b.add(off);
                let ap = a.add(p * 16 * OV);
                let mut wv = [_mm512_setzero_ps(); OV];
                for i in 0..OV {
                    wv[i] = _mm512_load_ps(ap.add(16 * i));
                }
                for j in 0..P {
                    let x = _mm512_set1_ps(*bp.add(j));
                    for i in 0..OV {
                        acc[i][j] = _mm512_fmadd_ps(wv[i], x, acc[i][j]);
                    }
                }
            }
            for i in 0..OV {
                for j in 0..P {
                    _mm512_storeu_ps(y.add((i * P + j) * 16), acc[i][j]);
                }
            }
        }
    }

    #[repr(align(64))]
    struct A([f32; 65536]);

    pub fn run() {
        let mut a = Box::new(A([0.01; 65536]));
        let mut b = Box::new(A([0.02; 65536]));
        let mut y = Box::new(A([0.0; 65536]));
        for (i, v) in a.0.iter_mut().enumerate() {
            *v = (i % 7) as f32 * 1e-3;
        }
        for (i, v) in b.0.iter_mut().enumerate() {
            *v = (i % 5) as f32 * 1e-3;
        }
        // 16 channels, rows of 104 floats, channel stride 3*104+ε, taps 3x3 dilation 1 in a row
        // grid of width 104.
        let mut offs = [0usize; STEPS];
        for c in 0..16 {
            for t in 0..9 {
                offs[c * 9 + t] = c * 330 + (t / 3) * 104 + (t % 3);
            }
        }
        let reps = 200_000;
        let run = |name: &str, flops_per: f64, f: &dyn Fn()| {
            for _ in 0..1000 {
                f();
            }
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            let s = t.elapsed().as_secs_f64();
            println!("{name}: {:.1} GFLOP/s", flops_per * reps as f64 / s / 1e9);
        };
        let (ap, bp, yp) = (a.0.as_ptr(), b.0.as_ptr(), y.0.as_mut_ptr());
        let offs2 = offs;
        // Every step's vectors 64-byte aligned (rows of 112 floats, channel stride 336).
        let mut offs_al = [0usize; STEPS];
        for (p, o) in offs_al.iter_mut().enumerate() {
            *o = (p / 9) * 336 + (p % 9 / 3) * 112 + (p % 3) * 16;
        }
        run(
            "pvec 4x6 (conv_direct)",
            2.0 * 4.0 * 96.0 * STEPS as f64,
            &|| unsafe { pvec::<4, 6>(ap, bp.add(3), &offs2, yp) },
        );
        run(
            "pvec 8x3 (conv_rows)",
            2.0 * 8.0 * 48.0 * STEPS as f64,
            &|| unsafe { pvec::<8, 3>(ap, bp.add(3), &offs2, yp) },
        );
        run(
            "pvec 8x3 aligned",
            2.0 * 8.0 * 48.0 * STEPS as f64,
            &|| unsafe { pvec::<8, 3>(ap, bp, &offs_al, yp) },
        );
        run("pvec 8x2", 2.0 * 8.0 * 32.0 * STEPS as f64, &|| unsafe {
            pvec::<8, 2>(ap, bp.add(3), &offs2, yp)
        });
        run("pvec 6x4", 2.0 * 6.0 * 64.0 * STEPS as f64, &|| unsafe {
            pvec::<6, 4>(ap, bp.add(3), &offs2, yp)
        });
        run("pvec 12x2", 2.0 * 12.0 * 32.0 * STEPS as f64, &|| unsafe {
            pvec::<12, 2>(ap, bp.add(3), &offs2, yp)
        });
        run("ovec 4x6", 2.0 * 64.0 * 6.0 * STEPS as f64, &|| unsafe {
            ovec::<4, 6>(ap, bp.add(3), &offs2, yp)
        });
        run("ovec 3x8", 2.0 * 48.0 * 8.0 * STEPS as f64, &|| unsafe {
            ovec::<3, 8>(ap, bp.add(3), &offs2, yp)
        });
        run("ovec 2x12", 2.0 * 32.0 * 12.0 * STEPS as f64, &|| unsafe {
            ovec::<2, 12>(ap, bp.add(3), &offs2, yp)
        });
        run("ovec 1x24", 2.0 * 16.0 * 24.0 * STEPS as f64, &|| unsafe {
            ovec::<1, 24>(ap, bp.add(3), &offs2, yp)
        });
        run("ovec 1x28", 2.0 * 16.0 * 28.0 * STEPS as f64, &|| unsafe {
            ovec::<1, 28>(ap, bp.add(3), &offs2, yp)
        });
        // A pointwise layer's reduction block: 64 channels of planes 1920 floats apart (the
        // 512→64 layer at 24×80) or packed 48 apart, 8 output tiles in turn.
        let big = vec![0.02f32; 1 << 20];
        let bigp = big.as_ptr();
        for (name, stride) in [
            ("plane stride 1920", 1920usize),
            ("packed 48", 48),
            ("plane stride 1936", 1936),
        ] {
            let offs: Vec<usize> = (0..64).map(|c| c * stride).collect();
            run(
                &format!("pvec 8x3, 64 steps, 8 o-tiles, {name}"),
                2.0 * 8.0 * 8.0 * 48.0 * 64.0,
                &|| unsafe {
                    for ot in 0..8 {
                        pvec::<8, 3>(ap.add(ot * 512), bigp, &offs, yp.add(ot * 8 * 96));
                    }
                },
            );
        }
        let _ = &mut y;
    }
}
