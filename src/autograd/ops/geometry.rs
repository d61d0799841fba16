//! Camera-geometry ops (spec §2.10, §3.1, §3.2). The public entry points are the functions of
//! [`crate::geometry`].
//!
//! | op | forward | VJP | kinks | PyTorch (reference code) |
//! |---|---|---|---|---|
//! | backproject | `X[:, n] = (D(n)·K⁻¹[:3,:3]·(u, v, 1)ᵀ ; 1)`, depth `[B,1,H,W]`, K⁻¹ `[B,4,4]` → `[B,4,H·W]` | `dD(n) += Σᵢ gᵢ(n)·rᵢ(n)`, `dK⁻¹[i][j] += Σₙ gᵢ(n)·D(n)·p̃ⱼ(n)` | none | `BackprojectDepth` |
//! | project | `P = (K·T)[:3]`, `c = P·X`, `u' = c₀/(c₂+1e−7)`, `g_x = (u'/(W−1) − 0.5)·2` (same for y), points `[B,4,N]`, K, T `[B,4,4]` → `[B,H,W,2]` | `g_u' = 2g_x/(W−1)`, `dc₀ = g_u'/z`, `dc₂ = −(g_u'u' + g_v'v')/z`, `dX += Pᵀ·dc`, `dP = dc·Xᵀ`, `dK += dP·Tᵀ`, `dT += Kᵀ·dP` | `c₂ = −1e−7` | `Project3D` |
//! | rot_from_axisangle | Rodrigues with `θ = ‖v‖`, `a = v/(θ + 1e−7)` (spec §2.10), `[B,1,3]` → `[B,4,4]` | chain rule through `a`, `cos θ`, `sin θ` (`∂θ/∂v = v/θ`, 0 at `θ = 0` like `torch.norm`) | `θ = 0`: the gradient is exactly 0 there | `rot_from_axisangle` |
//! | rot_from_axisangle_smooth | `R = I + A(t)·K + B(t)·K²`, `K = [v]×`, `t = θ² = ‖v‖²`, `A = sin θ/θ`, `B = (1 − cos θ)/θ²` (Taylor series in `t` for `t < 10⁻²`), `[B,1,3]` → `[B,4,4]` | `gₖ = 2vₖ(A′⟨G,K⟩ + B′⟨G,K²⟩) + A⟨G,[eₖ]×⟩ + B⟨GKᵀ + KᵀG, [eₖ]×⟩` (`A′ = dA/dt`, `B′ = dB/dt`); at `v = 0` it is `⟨G,[eₖ]×⟩`, the derivative of `exp([v]×)` | none (smooth everywhere) | `kornia.geometry.conversions.axis_angle_to_rotation_matrix` (same matrix; its small-angle branch is first order) |

use num_traits::Float;

use crate::autograd::Op;
use crate::tensor::Tensor;

/// The `eps` of `Project3D` and of `rot_from_axisangle`.
pub const EPS: f32 = 1e-7;

#[track_caller]
fn mat4(op: &str, what: &str, s: &[usize], b: usize) {
    assert!(
        s == [b, 4, 4],
        "{op}: {what} {s:?} must be [{b}, 4, 4] (batch {b})"
    );
}

/// `BackprojectDepth`: inputs depth `[B,1,H,W]`, inv_K `[B,4,4]`.
pub struct Backproject;

/// Shapes of a backproject call: (B, H, W).
#[track_caller]
pub fn backproject_dims(depth: &[usize], inv_k: &[usize]) -> (usize, usize, usize) {
    assert!(
        depth.len() == 4 && depth[1] == 1,
        "backproject: depth {depth:?} must be [B, 1, H, W]"
    );
    mat4("backproject", "inv_K", inv_k, depth[0]);
    (depth[0], depth[2], depth[3])
}

/// The ray `K⁻¹[:3,:3]·(u, v, 1)` of pixel `(u, v)`, summed as the reference's matmul.
#[inline]
fn ray(ik: &[f32], u: f32, v: f32) -> [f32; 3] {
    [
        ik[0] * u + ik[1] * v + ik[2],
        ik[4] * u + ik[5] * v + ik[6],
        ik[8] * u + ik[9] * v + ik[10],
    ]
}

impl Op for Backproject {
    fn name(&self) -> &'static str {
        "backproject"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (b, h, w) = backproject_dims(x[0].shape(), x[1].shape());
        let n = h * w;
        let d = x[0].data();
        let mut out = vec![0.0f32; b * 4 * n];
        for bi in 0..b {
            let ik = &x[1].data()[bi * 16..(bi + 1) * 16];
            let o = &mut out[bi * 4 * n..(bi + 1) * 4 * n];
            for p in 0..n {
                let r = ray(ik, (p % w) as f32, (p / w) as f32);
                let dv = d[bi * n + p];
                o[p] = dv * r[0];
                o[n + p] = dv * r[1];
                o[2 * n + p] = dv * r[2];
                o[3 * n + p] = 1.0;
            }
        }
        Tensor::from_vec(&[b, 4, n], out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let (b, h, w) = backproject_dims(x[0].shape(), x[1].shape());
        let n = h * w;
        let (dd, dk) = dx.split_at_mut(1);
        let gd = g.data();
        for bi in 0..b {
            let ik = &x[1].data()[bi * 16..(bi + 1) * 16];
            let gb = &gd[bi * 4 * n..(bi + 1) * 4 * n];
            if let Some(dd) = dd[0].as_deref_mut() {
                let o = &mut dd.data_mut()[bi * n..(bi + 1) * n];
                for p in 0..n {
                    let r = ray(ik, (p % w) as f32, (p / w) as f32);
                    o[p] += gb[p] * r[0] + gb[n + p] * r[1] + gb[2 * n + p] * r[2];
                }
            }
            if let Some(dk) = dk[0].as_deref_mut() {
                let dv = &x[0].data()[bi * n..(bi + 1) * n];
                let mut acc = [0.0f64; 9];
                for p in 0..n {
                    let pt = [(p % w) as f64, (p / w) as f64, 1.0];
                    for i in 0..3 {
                        let gi = gb[i * n + p] as f64 * dv[p] as f64;
                        for j in 0..3 {
                            acc[i * 3 + j] += gi * pt[j];
                        }
                    }
                }
                let o = &mut dk.data_mut()[bi * 16..(bi + 1) * 16];
                for i in 0..3 {
                    for j in 0..3 {
                        o[i * 4 + j] += acc[i * 3 + j] as f32;
                    }
                }
            }
        }
    }
}

/// `Project3D(B, H, W)`: inputs points `[B,4,H·W]`, K `[B,4,4]`, T `[B,4,4]`.
pub struct Project {
    /// Height of the target grid.
    pub height: usize,
    /// Width of the target grid.
    pub width: usize,
}

impl Project {
    #[track_caller]
    fn check(&self, pts: &[usize], k: &[usize], t: &[usize]) -> usize {
        assert!(
            pts.len() == 3 && pts[1] == 4 && pts[2] == self.height * self.width,
            "project: points {pts:?} must be [B, 4, {}] for a {}×{} grid",
            self.height * self.width,
            self.height,
            self.width
        );
        assert!(
            self.height > 1 && self.width > 1,
            "project: the grid must be at least 2×2"
        );
        mat4("project", "K", k, pts[0]);
        mat4("project", "T", t, pts[0]);
        pts[0]
    }
}

/// `(K·T)[:3, :]` of one batch item (row-major 3×4), summed in f32 as `torch.matmul`.
fn p_matrix(k: &[f32], t: &[f32]) -> [f32; 12] {
    let mut p = [0.0f32; 12];
    for i in 0..3 {
        for j in 0..4 {
            let mut s = 0.0f32;
            for m in 0..4 {
                s += k[i * 4 + m] * t[m * 4 + j];
            }
            p[i * 4 + j] = s;
        }
    }
    p
}

impl Op for Project {
    fn name(&self) -> &'static str {
        "project"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let b = self.check(x[0].shape(), x[1].shape(), x[2].shape());
        let n = self.height * self.width;
        let (sw, sh) = ((self.width - 1) as f32, (self.height - 1) as f32);
        let mut out = vec![0.0f32; b * n * 2];
        for bi in 0..b {
            let p = p_matrix(
                &x[1].data()[bi * 16..(bi + 1) * 16],
                &x[2].data()[bi * 16..(bi + 1) * 16],
            );
            let pts = &x[0].data()[bi * 4 * n..(bi + 1) * 4 * n];
            let o = &mut out[bi * 2 * n..(bi + 1) * 2 * n];
            for q in 0..n {
                let xv = [pts[q], pts[n + q], pts[2 * n + q], pts[3 * n + q]];
                let c = |i: usize| {
                    p[i * 4] * xv[0]
                        + p[i * 4 + 1] * xv[1]
                        + p[i * 4 + 2] * xv[2]
                        + p[i * 4 + 3] * xv[3]
                };
                let z = c(2) + EPS;
                let u = c(0) / z;
                let v = c(1) / z;
                o[2 * q] = (u / sw - 0.5) * 2.0;
                o[2 * q + 1] = (v / sh - 0.5) * 2.0;
            }
        }
        Tensor::from_vec(&[b, self.height, self.width, 2], out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let b = self.check(x[0].shape(), x[1].shape(), x[2].shape());
        let n = self.height * self.width;
        let (sw, sh) = ((self.width - 1) as f32, (self.height - 1) as f32);
        let (dpts, rest) = dx.split_at_mut(1);
        let (dk, dt) = rest.split_at_mut(1);
        let need_p = dk[0].is_some() || dt[0].is_some();
        for bi in 0..b {
            let kk = &x[1].data()[bi * 16..(bi + 1) * 16];
            let tt = &x[2].data()[bi * 16..(bi + 1) * 16];
            let p = p_matrix(kk, tt);
            let pts = &x[0].data()[bi * 4 * n..(bi + 1) * 4 * n];
            let gb = &g.data()[bi * 2 * n..(bi + 1) * 2 * n];
            let mut gp = [0.0f64; 12];
            let mut dp_slice = dpts[0]
                .as_deref_mut()
                .map(|t| &mut t.data_mut()[bi * 4 * n..(bi + 1) * 4 * n]);
            for q in 0..n {
                let xv = [pts[q], pts[n + q], pts[2 * n + q], pts[3 * n + q]];
                let c = |i: usize| {
                    p[i * 4] * xv[0]
                        + p[i * 4 + 1] * xv[1]
                        + p[i * 4 + 2] * xv[2]
                        + p[i * 4 + 3] * xv[3]
                };
                let z = c(2) + EPS;
                let u = c(0) / z;
                let v = c(1) / z;
                let gu = gb[2 * q] * 2.0 / sw;
                let gv = gb[2 * q + 1] * 2.0 / sh;
                let gc = [gu / z, gv / z, -(gu * u + gv * v) / z];
                if let Some(dp) = dp_slice.as_deref_mut() {
                    for j in 0..4 {
                        dp[j * n + q] += p[j] * gc[0] + p[4 + j] * gc[1] + p[8 + j] * gc[2];
                    }
                }
                if need_p {
                    for i in 0..3 {
                        for j in 0..4 {
                            gp[i * 4 + j] += gc[i] as f64 * xv[j] as f64;
                        }
                    }
                }
            }
            // dK = dP4 · Tᵀ, dT = Kᵀ · dP4 with dP4 = [dP; 0].
            if let Some(dk) = dk[0].as_deref_mut() {
                let o = &mut dk.data_mut()[bi * 16..(bi + 1) * 16];
                for i in 0..3 {
                    for m in 0..4 {
                        let s: f64 = (0..4).map(|j| gp[i * 4 + j] * tt[m * 4 + j] as f64).sum();
                        o[i * 4 + m] += s as f32;
                    }
                }
            }
            if let Some(dt) = dt[0].as_deref_mut() {
                let o = &mut dt.data_mut()[bi * 16..(bi + 1) * 16];
                for m in 0..4 {
                    for j in 0..4 {
                        let s: f64 = (0..3).map(|i| kk[i * 4 + m] as f64 * gp[i * 4 + j]).sum();
                        o[m * 4 + j] += s as f32;
                    }
                }
            }
        }
    }
}

/// `rot_from_axisangle`: input `[B,1,3]` (or any `[.., 3]` with `B` leading rows) → `[B,4,4]`.
pub struct RotFromAxisAngle;

#[track_caller]
fn aa_batch(s: &[usize]) -> usize {
    assert!(
        !s.is_empty() && s[s.len() - 1] == 3,
        "rot_from_axisangle: input {s:?} must end in 3 (axis-angle vectors)"
    );
    s.iter().product::<usize>() / 3
}

/// Rodrigues terms `[R00..R22]` from `v` (generic; the f32 instance is the forward).
fn rodrigues<F: Float>(v: [F; 3]) -> [F; 9] {
    let eps = F::from(EPS).unwrap();
    let theta = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let (x, y, z) = (
        v[0] / (theta + eps),
        v[1] / (theta + eps),
        v[2] / (theta + eps),
    );
    let ca = theta.cos();
    let sa = theta.sin();
    let c = F::one() - ca;
    let (xs, ys, zs) = (x * sa, y * sa, z * sa);
    let (xc, yc, zc) = (x * c, y * c, z * c);
    let (xyc, yzc, zxc) = (x * yc, y * zc, z * xc);
    [
        x * xc + ca,
        xyc - zs,
        zxc + ys,
        xyc + zs,
        y * yc + ca,
        yzc - xs,
        zxc - ys,
        yzc + xs,
        z * zc + ca,
    ]
}

impl Op for RotFromAxisAngle {
    fn name(&self) -> &'static str {
        "rot_from_axisangle"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let b = aa_batch(x[0].shape());
        let d = x[0].data();
        let mut out = vec![0.0f32; b * 16];
        for bi in 0..b {
            let r = rodrigues([d[bi * 3], d[bi * 3 + 1], d[bi * 3 + 2]]);
            let o = &mut out[bi * 16..(bi + 1) * 16];
            for i in 0..3 {
                for j in 0..3 {
                    o[i * 4 + j] = r[i * 3 + j];
                }
            }
            o[15] = 1.0;
        }
        Tensor::from_vec(&[b, 4, 4], out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(dv) = dx[0].as_deref_mut() else {
            return;
        };
        let b = aa_batch(x[0].shape());
        for bi in 0..b {
            let v: [f64; 3] = std::array::from_fn(|i| x[0].data()[bi * 3 + i] as f64);
            let gg = &g.data()[bi * 16..(bi + 1) * 16];
            let gr = |i: usize, j: usize| gg[i * 4 + j] as f64;
            let grad = rodrigues_vjp(v, &gr);
            for (i, gv) in grad.iter().enumerate() {
                dv.data_mut()[bi * 3 + i] += *gv as f32;
            }
        }
    }
}

/// `Σᵢⱼ G[i][j]·∂R[i][j]/∂v` of the reference Rodrigues formula (f64).
pub fn rodrigues_vjp(v: [f64; 3], gr: &dyn Fn(usize, usize) -> f64) -> [f64; 3] {
    let eps = EPS as f64;
    let theta = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let den = theta + eps;
    let (x, y, z) = (v[0] / den, v[1] / den, v[2] / den);
    let (ca, sa) = (theta.cos(), theta.sin());
    let c = 1.0 - ca;
    // Partials of the nine entries with respect to (x, y, z), s = sin θ, C = 1 − cos θ, and
    // cos θ appearing directly on the diagonal.
    let gx = gr(0, 0) * 2.0 * x * c + gr(0, 1) * y * c + gr(0, 2) * z * c + gr(1, 0) * y * c
        - gr(1, 2) * sa
        + gr(2, 0) * z * c
        + gr(2, 1) * sa;
    let gy = gr(0, 1) * x * c
        + gr(0, 2) * sa
        + gr(1, 0) * x * c
        + gr(1, 1) * 2.0 * y * c
        + gr(1, 2) * z * c
        - gr(2, 0) * sa
        + gr(2, 1) * z * c;
    let gz = -gr(0, 1) * sa
        + gr(0, 2) * x * c
        + gr(1, 0) * sa
        + gr(1, 2) * y * c
        + gr(2, 0) * x * c
        + gr(2, 1) * y * c
        + gr(2, 2) * 2.0 * z * c;
    let gs =
        -gr(0, 1) * z + gr(0, 2) * y + gr(1, 0) * z - gr(1, 2) * x - gr(2, 0) * y + gr(2, 1) * x;
    let g_c = gr(0, 0) * x * x
        + (gr(0, 1) + gr(1, 0)) * x * y
        + (gr(0, 2) + gr(2, 0)) * z * x
        + gr(1, 1) * y * y
        + (gr(1, 2) + gr(2, 1)) * y * z
        + gr(2, 2) * z * z;
    let g_ca = gr(0, 0) + gr(1, 1) + gr(2, 2) - g_c;
    let ga = [gx, gy, gz];
    let g_theta = -sa * g_ca + ca * gs - (ga[0] * v[0] + ga[1] * v[1] + ga[2] * v[2]) / (den * den);
    let mut out = [0.0; 3];
    for i in 0..3 {
        let dtheta = if theta > 0.0 { v[i] / theta } else { 0.0 };
        out[i] = ga[i] / den + g_theta * dtheta;
    }
    out
}

/// `rot_from_axisangle_smooth`: input `[B,1,3]` (or any `[.., 3]`) → `[B,4,4]`. The same rotation
/// as [`RotFromAxisAngle`] (up to its `1e−7`), written so that value and derivative are exact and
/// finite at and near `θ = 0`: there it is `I + [v]×`, whose derivative gives a pose network that
/// starts at the identity a rotation gradient (the reference's has none at exactly zero).
pub struct RotFromAxisAngleSmooth;

/// Below this `t = θ²` the coefficients use their Taylor series: at `t = 10⁻²` the five-term series
/// is exact to ~10⁻¹⁸ and the closed forms lose ~10⁻¹⁴ to cancellation (in f64), so the two
/// branches meet to far below what any finite difference or f32 forward can see.
const SERIES_BELOW: f64 = 1e-2;

/// `(A, B, A′, B′)` at `t = θ²`: `A = sin θ/θ`, `B = (1 − cos θ)/θ²`, `A′ = dA/dt`, `B′ = dB/dt`.
fn smooth_coefficients(t: f64) -> (f64, f64, f64, f64) {
    if t < SERIES_BELOW {
        // sin θ/θ = Σ (−t)ⁿ/(2n+1)!, (1 − cos θ)/θ² = Σ (−t)ⁿ/(2n+2)!, and their t-derivatives.
        let a = 1.0 - t / 6.0 * (1.0 - t / 20.0 * (1.0 - t / 42.0 * (1.0 - t / 72.0)));
        let b = 0.5 - t / 24.0 * (1.0 - t / 30.0 * (1.0 - t / 56.0 * (1.0 - t / 90.0)));
        let da = -1.0 / 6.0 + t / 60.0 - t * t / 1680.0 + t * t * t / 90720.0;
        let db = -1.0 / 24.0 + t / 360.0 - t * t / 13440.0 + t * t * t / 907200.0;
        (a, b, da, db)
    } else {
        let th = t.sqrt();
        let (s, c) = th.sin_cos();
        let a = s / th;
        let b = (1.0 - c) / t;
        let da = (th * c - s) / (2.0 * t * th);
        let db = (th * s - 2.0 * (1.0 - c)) / (2.0 * t * t);
        (a, b, da, db)
    }
}

/// `[v]×` row-major.
fn skew(v: [f64; 3]) -> [f64; 9] {
    [0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0]
}

fn mat3_mul(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    std::array::from_fn(|k| {
        let (i, j) = (k / 3, k % 3);
        (0..3).map(|m| a[i * 3 + m] * b[m * 3 + j]).sum()
    })
}

fn mat3_transpose(a: &[f64; 9]) -> [f64; 9] {
    std::array::from_fn(|k| a[(k % 3) * 3 + k / 3])
}

/// `⟨M, [eₖ]×⟩` for k = 0, 1, 2.
fn skew_inner(m: &[f64; 9]) -> [f64; 3] {
    [m[7] - m[5], m[2] - m[6], m[3] - m[1]]
}

/// The smooth Rodrigues matrix (row-major 3×3), computed in f64.
fn rodrigues_smooth(v: [f64; 3]) -> [f64; 9] {
    let t = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let (a, b, _, _) = smooth_coefficients(t);
    let k = skew(v);
    let k2 = mat3_mul(&k, &k);
    std::array::from_fn(|i| {
        let id = if i % 4 == 0 { 1.0 } else { 0.0 };
        id + a * k[i] + b * k2[i]
    })
}

/// `Σᵢⱼ G[i][j]·∂R[i][j]/∂v` of [`RotFromAxisAngleSmooth`] (f64), `g` row-major 3×3.
pub fn rodrigues_smooth_vjp(v: [f64; 3], g: &[f64; 9]) -> [f64; 3] {
    let t = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let (a, b, da, db) = smooth_coefficients(t);
    let k = skew(v);
    let k2 = mat3_mul(&k, &k);
    let kt = mat3_transpose(&k);
    let dot = |m: &[f64; 9]| -> f64 { m.iter().zip(g).map(|(x, y)| x * y).sum() };
    let radial = 2.0 * (da * dot(&k) + db * dot(&k2));
    let h: [f64; 9] = {
        let (p, q) = (mat3_mul(g, &kt), mat3_mul(&kt, g));
        std::array::from_fn(|i| p[i] + q[i])
    };
    let (ga, gh) = (skew_inner(g), skew_inner(&h));
    std::array::from_fn(|i| radial * v[i] + a * ga[i] + b * gh[i])
}

impl Op for RotFromAxisAngleSmooth {
    fn name(&self) -> &'static str {
        "rot_from_axisangle_smooth"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let b = aa_batch(x[0].shape());
        let d = x[0].data();
        let mut out = vec![0.0f32; b * 16];
        for bi in 0..b {
            let v = std::array::from_fn(|i| d[bi * 3 + i] as f64);
            let r = rodrigues_smooth(v);
            let o = &mut out[bi * 16..(bi + 1) * 16];
            for i in 0..3 {
                for j in 0..3 {
                    o[i * 4 + j] = r[i * 3 + j] as f32;
                }
            }
            o[15] = 1.0;
        }
        Tensor::from_vec(&[b, 4, 4], out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(dv) = dx[0].as_deref_mut() else {
            return;
        };
        let b = aa_batch(x[0].shape());
        for bi in 0..b {
            let v: [f64; 3] = std::array::from_fn(|i| x[0].data()[bi * 3 + i] as f64);
            let gg = &g.data()[bi * 16..(bi + 1) * 16];
            let g3: [f64; 9] = std::array::from_fn(|k| gg[(k / 3) * 4 + k % 3] as f64);
            let grad = rodrigues_smooth_vjp(v, &g3);
            for (i, gv) in grad.iter().enumerate() {
                dv.data_mut()[bi * 3 + i] += *gv as f32;
            }
        }
    }
}

/// Naive reference of [`RotFromAxisAngleSmooth`] (row-major 3×3): the textbook closed form
/// `R = cos θ·I + sin θ·[a]× + (1 − cos θ)·a·aᵀ` with `a = v/θ`, and `I + [v]×` at `θ = 0`
/// — a different formula from the op's, so the gradient check compares two derivations.
pub fn rot_smooth_reference<F: Float>(v: [F; 3]) -> [F; 9] {
    let theta = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if theta == F::zero() {
        let o = F::one();
        return [o, -v[2], v[1], v[2], o, -v[0], -v[1], v[0], o];
    }
    let a = [v[0] / theta, v[1] / theta, v[2] / theta];
    let (s, c) = (theta.sin(), theta.cos());
    let cc = F::one() - c;
    let sk = [
        F::zero(),
        -a[2],
        a[1],
        a[2],
        F::zero(),
        -a[0],
        -a[1],
        a[0],
        F::zero(),
    ];
    std::array::from_fn(|k| {
        let (i, j) = (k / 3, k % 3);
        let id = if i == j { c } else { F::zero() };
        id + s * sk[k] + cc * a[i] * a[j]
    })
}

/// Reference Rodrigues matrix (row-major 3×3) for tests.
pub fn rot_reference<F: Float>(v: [F; 3]) -> [F; 9] {
    rodrigues(v)
}

/// Reference back-projection of one batch item (`[4, H·W]` row-major).
pub fn backproject_reference<F: Float>(depth: &[F], inv_k: &[F], h: usize, w: usize) -> Vec<F> {
    let n = h * w;
    let mut out = vec![F::zero(); 4 * n];
    for p in 0..n {
        let pt = [F::from(p % w).unwrap(), F::from(p / w).unwrap(), F::one()];
        for i in 0..3 {
            let r = (0..3).fold(F::zero(), |a, j| a + inv_k[i * 4 + j] * pt[j]);
            out[i * n + p] = depth[p] * r;
        }
        out[3 * n + p] = F::one();
    }
    out
}

/// Reference projection of one batch item: points `[4, N]`, K, T row-major 4×4 → `[N, 2]`.
pub fn project_reference<F: Float>(pts: &[F], k: &[F], t: &[F], h: usize, w: usize) -> Vec<F> {
    let n = h * w;
    let eps = F::from(EPS).unwrap();
    let two = F::from(2.0).unwrap();
    let half = F::from(0.5).unwrap();
    let mut p = [F::zero(); 12];
    for i in 0..3 {
        for j in 0..4 {
            p[i * 4 + j] = (0..4).fold(F::zero(), |a, m| a + k[i * 4 + m] * t[m * 4 + j]);
        }
    }
    let mut out = vec![F::zero(); 2 * n];
    for q in 0..n {
        let c: Vec<F> = (0..3)
            .map(|i| (0..4).fold(F::zero(), |a, j| a + p[i * 4 + j] * pts[j * n + q]))
            .collect();
        let z = c[2] + eps;
        out[2 * q] = (c[0] / z / F::from(w - 1).unwrap() - half) * two;
        out[2 * q + 1] = (c[1] / z / F::from(h - 1).unwrap() - half) * two;
    }
    out
}
