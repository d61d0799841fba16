//! The procedural driving world: analytic primitives (ground plane, yaw-oriented boxes, vertical
//! cylinders, spheres) in a uniform XZ grid, a smooth road centreline, and a ray caster.
//!
//! World frame: right-handed, Y up, ground at Y = 0. Heading θ points the car along
//! `(sin θ, 0, cos θ)`; its right-hand side is `(−cos θ, 0, sin θ)`.
//! All colours are functions of the hit point in the object's own frame, so shading (Lambert with a
//! fixed sun) is identical from every viewpoint — frames are photo-consistent.

use nalgebra::Vector3;

use crate::tensor::Rng;

pub type V3 = Vector3<f64>;

/// What a surface looks like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Material {
    Ground,
    Kerb,
    Sidewalk,
    Facade { hue: u32 },
    CarBody { colour: [f32; 3] },
    CarGlass,
    Wheel,
    Trunk,
    Foliage,
    Pole,
}

#[derive(Clone, Debug)]
pub struct BoxPrim {
    pub centre: V3,
    pub half: V3,
    /// Rotation about Y (radians): local x axis = (cos, 0, −sin), local z = (sin, 0, cos).
    pub yaw: f64,
    pub material: Material,
    /// `yaw.sin_cos()`, cached (the ray caster's hot path).
    sc: (f64, f64),
}

impl BoxPrim {
    pub fn new(centre: V3, half: V3, yaw: f64, material: Material) -> BoxPrim {
        BoxPrim {
            centre,
            half,
            yaw,
            material,
            sc: yaw.sin_cos(),
        }
    }
}

#[derive(Clone, Debug)]
pub enum Shape {
    Box(BoxPrim),
    /// Vertical cylinder: centre (x, z), radius, y range.
    Cylinder {
        x: f64,
        z: f64,
        r: f64,
        y0: f64,
        y1: f64,
        material: Material,
    },
    Sphere {
        c: V3,
        r: f64,
        material: Material,
    },
}

/// A ray hit: distance along the (unnormalised) direction, normal, material, local texture
/// coordinates, and whether the object moves.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: V3,
    pub material: Material,
    pub local: V3,
    /// For boxes, the local axis of the face normal (0 = x, 1 = y, 2 = z); 3 otherwise.
    pub face: u8,
    pub moving: bool,
}

fn rot_y(v: &V3, (s, c): (f64, f64)) -> V3 {
    // World → box-local (inverse rotation).
    V3::new(c * v.x - s * v.z, v.y, s * v.x + c * v.z)
}

fn rot_y_inv(v: &V3, (s, c): (f64, f64)) -> V3 {
    V3::new(c * v.x + s * v.z, v.y, -s * v.x + c * v.z)
}

impl Shape {
    /// Nearest hit with `tmin < t < tmax`.
    pub fn intersect(&self, o: &V3, d: &V3, tmin: f64, tmax: f64) -> Option<Hit> {
        match self {
            Shape::Box(b) => {
                let lo = rot_y(&(o - b.centre), b.sc);
                let ld = rot_y(d, b.sc);
                let mut t0 = tmin;
                let mut t1 = tmax;
                let mut axis = 3;
                let mut sign = 0.0;
                for a in 0..3 {
                    if ld[a].abs() < 1e-12 {
                        if lo[a].abs() > b.half[a] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / ld[a];
                    let mut ta = (-b.half[a] - lo[a]) * inv;
                    let mut tb = (b.half[a] - lo[a]) * inv;
                    let mut s = -1.0;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                        s = 1.0;
                    }
                    if ta > t0 {
                        t0 = ta;
                        axis = a;
                        sign = s;
                    }
                    t1 = t1.min(tb);
                    if t0 > t1 {
                        return None;
                    }
                }
                if axis == 3 {
                    return None; // origin inside the box
                }
                let mut n = V3::zeros();
                n[axis] = sign;
                Some(Hit {
                    t: t0,
                    normal: rot_y_inv(&n, b.sc),
                    material: b.material,
                    local: lo + ld * t0 + b.half,
                    face: axis as u8,
                    moving: false,
                })
            }
            Shape::Cylinder {
                x,
                z,
                r,
                y0,
                y1,
                material,
            } => {
                let (ox, oz) = (o.x - x, o.z - z);
                let a = d.x * d.x + d.z * d.z;
                let mut best: Option<Hit> = None;
                if a > 1e-12 {
                    let b = ox * d.x + oz * d.z;
                    let c = ox * ox + oz * oz - r * r;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let y = o.y + t * d.y;
                        if t > tmin && t < tmax && y >= *y0 && y <= *y1 {
                            let px = ox + t * d.x;
                            let pz = oz + t * d.z;
                            best = Some(Hit {
                                t,
                                normal: V3::new(px / r, 0.0, pz / r),
                                material: *material,
                                local: V3::new(pz.atan2(px) * r, y, 0.0),
                                face: 3,
                                moving: false,
                            });
                        }
                    }
                }
                // Top cap.
                if d.y.abs() > 1e-12 {
                    let t = (y1 - o.y) / d.y;
                    let (px, pz) = (ox + t * d.x, oz + t * d.z);
                    if t > tmin
                        && t < tmax
                        && px * px + pz * pz <= r * r
                        && best.is_none_or(|h| t < h.t)
                    {
                        best = Some(Hit {
                            t,
                            normal: V3::new(0.0, 1.0, 0.0),
                            material: *material,
                            local: V3::new(px, *y1, pz),
                            face: 3,
                            moving: false,
                        });
                    }
                }
                best
            }
            Shape::Sphere { c, r, material } => {
                let oc = o - c;
                let a = d.norm_squared();
                let b = oc.dot(d);
                let cc = oc.norm_squared() - r * r;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if t <= tmin || t >= tmax {
                    return None;
                }
                let p = oc + d * t;
                Some(Hit {
                    t,
                    normal: p / *r,
                    material: *material,
                    local: p + c,
                    face: 3,
                    moving: false,
                })
            }
        }
    }

    /// XZ bounding rectangle (min x, min z, max x, max z).
    fn bounds_xz(&self) -> (f64, f64, f64, f64) {
        match self {
            Shape::Box(b) => {
                let (s, c) = b.yaw.sin_cos();
                let ex = (c * b.half.x).abs() + (s * b.half.z).abs();
                let ez = (s * b.half.x).abs() + (c * b.half.z).abs();
                (
                    b.centre.x - ex,
                    b.centre.z - ez,
                    b.centre.x + ex,
                    b.centre.z + ez,
                )
            }
            Shape::Cylinder { x, z, r, .. } => (x - r, z - r, x + r, z + r),
            Shape::Sphere { c, r, .. } => (c.x - r, c.z - r, c.x + r, c.z + r),
        }
    }

    fn top(&self) -> f64 {
        match self {
            Shape::Box(b) => b.centre.y + b.half.y,
            Shape::Cylinder { y1, .. } => *y1,
            Shape::Sphere { c, r, .. } => c.y + r,
        }
    }
}

/// A car that drives along the road at constant speed (arc length per frame).
#[derive(Clone, Debug)]
pub struct MovingCar {
    pub s0: f64,
    pub speed: f64,
    pub lateral: f64,
    /// Heading offset: 0 = same direction as the ego car, π = oncoming.
    pub reverse: bool,
    pub colour: [f32; 3],
}

/// The road centreline, sampled every `step` metres of arc length.
#[derive(Clone, Debug)]
pub struct Road {
    pub step: f64,
    pub pts: Vec<(f64, f64)>,
    pub heading: Vec<f64>,
    pub half_width: f64,
}

impl Road {
    /// Position (x, z) and heading at arc length `s` (linear interpolation, clamped).
    pub fn at(&self, s: f64) -> (f64, f64, f64) {
        let f = (s / self.step).clamp(0.0, (self.pts.len() - 2) as f64);
        let i = f.floor() as usize;
        let a = f - i as f64;
        let (x0, z0) = self.pts[i];
        let (x1, z1) = self.pts[i + 1];
        let h = self.heading[i] * (1.0 - a) + self.heading[i + 1] * a;
        (x0 + a * (x1 - x0), z0 + a * (z1 - z0), h)
    }

    /// A point at arc length `s` and signed lateral offset `d` (positive = right of travel).
    pub fn point(&self, s: f64, d: f64) -> (f64, f64, f64) {
        let (x, z, h) = self.at(s);
        (x - d * h.cos(), z + d * h.sin(), h)
    }

    pub fn length(&self) -> f64 {
        (self.pts.len() - 1) as f64 * self.step
    }
}

/// Scene: static primitives in an XZ grid, the road, moving cars.
pub struct World {
    pub shapes: Vec<Shape>,
    pub road: Road,
    pub cars: Vec<MovingCar>,
    grid_x0: f64,
    grid_z0: f64,
    cell: f64,
    nx: usize,
    nz: usize,
    cells: Vec<Vec<u32>>,
    /// For ground texturing: nearest centreline sample, per grid cell (list of candidate indices).
    road_cells: Vec<Vec<u32>>,
    max_top: f64,
    pub seed: u64,
}

/// Integer hash → [0, 1).
pub fn hash01(a: i64, b: i64, c: u64) -> f64 {
    let mut z = (a as u64)
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add((b as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f))
        ^ c.wrapping_mul(0x1656_67b1_9e37_79f9);
    z = crate::tensor::rng::mix64(z);
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth 2-D value noise in [0, 1).
pub fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (xi as i64, yi as i64);
    let v00 = hash01(i, j, seed);
    let v10 = hash01(i + 1, j, seed);
    let v01 = hash01(i, j + 1, seed);
    let v11 = hash01(i + 1, j + 1, seed);
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

// Lateral layout (metres from the centreline).
/// Half width of the carriageway: two 3.5 m lanes plus a 2 m parking strip on each side.
pub const ROAD_HALF: f64 = 5.5;
/// Lateral position of the solid lines between the driving lanes and the parking strips.
pub const LANE_EDGE: f64 = 3.5;
pub const KERB_W: f64 = 0.3;
pub const KERB_H: f64 = 0.15;
pub const SIDEWALK_W: f64 = 3.0;

impl World {
    /// Builds a drive of `length` metres from `seed`.
    pub fn build(seed: u64, length: f64, n_moving: usize, ego_speed: f64) -> World {
        Self::build_curved(seed, length, n_moving, ego_speed, 1.0)
    }

    /// As [`World::build`] with the centreline's curvature multiplied by `curvature` (1 = the
    /// same world as [`World::build`]; the random draws do not depend on it).
    pub fn build_curved(
        seed: u64,
        length: f64,
        n_moving: usize,
        ego_speed: f64,
        curvature: f64,
    ) -> World {
        let mut rng = Rng::new(seed);
        // Centreline: curvature a slow sinusoid, max ≈ curvature/180 m⁻¹.
        let step = 0.5;
        let n = (length / step).ceil() as usize + 2;
        let (k_amp, k_wl, k_ph) = (
            curvature * rng.uniform(0.002, 0.0055),
            rng.uniform(120.0, 260.0),
            rng.uniform(0.0, std::f64::consts::TAU),
        );
        let mut pts = Vec::with_capacity(n);
        let mut heading = Vec::with_capacity(n);
        let (mut x, mut z, mut h) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..n {
            pts.push((x, z));
            heading.push(h);
            let s = i as f64 * step;
            let k = k_amp * (std::f64::consts::TAU * s / k_wl + k_ph).sin();
            let hm = h + 0.5 * k * step;
            x += step * hm.sin();
            z += step * hm.cos();
            h += k * step;
        }
        let road = Road {
            step,
            pts,
            heading,
            half_width: ROAD_HALF,
        };
        let mut shapes = Vec::new();
        let len = road.length();
        // Kerbs and sidewalks, 4 m pieces on both sides.
        let piece = 4.0;
        let mut s = 0.0;
        while s < len {
            let sm = (s + piece / 2.0).min(len);
            for side in [-1.0, 1.0] {
                let (kx, kz, kh) = road.point(sm, side * (ROAD_HALF + KERB_W / 2.0));
                shapes.push(Shape::Box(BoxPrim::new(
                    V3::new(kx, KERB_H / 2.0, kz),
                    V3::new(KERB_W / 2.0, KERB_H / 2.0, piece / 2.0 + 0.05),
                    kh,
                    Material::Kerb,
                )));
                let (wx, wz, wh) = road.point(sm, side * (ROAD_HALF + KERB_W + SIDEWALK_W / 2.0));
                shapes.push(Shape::Box(BoxPrim::new(
                    V3::new(wx, (KERB_H - 0.01) / 2.0, wz),
                    V3::new(SIDEWALK_W / 2.0, (KERB_H - 0.01) / 2.0, piece / 2.0 + 0.1),
                    wh,
                    Material::Sidewalk,
                )));
            }
            s += piece;
        }
        // Buildings: façades set back behind the sidewalk, with gaps.
        let back = ROAD_HALF + KERB_W + SIDEWALK_W;
        for side in [-1.0, 1.0] {
            let mut s = -10.0f64.max(0.0) + rng.uniform(0.0, 6.0);
            while s < len {
                let w = rng.uniform(7.0, 18.0);
                if rng.next_f64() < 0.85 {
                    let depth = rng.uniform(8.0, 14.0);
                    let height = rng.uniform(6.0, 18.0);
                    let set = rng.uniform(0.3, 2.5);
                    let (bx, bz, bh) = road.point(s + w / 2.0, side * (back + set + depth / 2.0));
                    shapes.push(Shape::Box(BoxPrim::new(
                        V3::new(bx, height / 2.0, bz),
                        V3::new(depth / 2.0, height / 2.0, w / 2.0),
                        bh,
                        Material::Facade {
                            hue: rng.below(1 << 20) as u32,
                        },
                    )));
                }
                s += w + rng.uniform(0.0, 4.0);
            }
        }
        // Poles and trees on the sidewalks.
        for side in [-1.0, 1.0] {
            let mut s = rng.uniform(2.0, 12.0);
            while s < len {
                let d = side * (ROAD_HALF + KERB_W + rng.uniform(0.4, 1.0));
                let (px, pz, _) = road.point(s, d);
                if rng.next_f64() < 0.5 {
                    shapes.push(Shape::Cylinder {
                        x: px,
                        z: pz,
                        r: 0.08,
                        y0: 0.0,
                        y1: rng.uniform(4.0, 7.0),
                        material: Material::Pole,
                    });
                } else {
                    let th = rng.uniform(2.0, 3.2);
                    shapes.push(Shape::Cylinder {
                        x: px,
                        z: pz,
                        r: 0.15,
                        y0: 0.0,
                        y1: th,
                        material: Material::Trunk,
                    });
                    let cr = rng.uniform(1.0, 1.8);
                    let (cx, cz, _) = road.point(s, d + side * 0.3 * cr);
                    shapes.push(Shape::Sphere {
                        c: V3::new(cx, th + cr * 0.8, cz),
                        r: cr,
                        material: Material::Foliage,
                    });
                }
                s += rng.uniform(8.0, 20.0);
            }
        }
        // Parked cars along both kerbs.
        for side in [-1.0, 1.0] {
            let mut s = rng.uniform(5.0, 15.0);
            while s < len {
                if rng.next_f64() < 0.6 {
                    let colour = car_colour(&mut rng);
                    let (cx, cz, ch) = road.point(s, side * (ROAD_HALF - 1.0));
                    let yaw = ch + rng.uniform(-0.04, 0.04);
                    shapes.extend(car_shapes(cx, cz, yaw, colour));
                }
                s += rng.uniform(5.5, 14.0);
            }
        }
        // Moving cars: oncoming in the left lane, and ahead in the ego lane.
        let mut cars = Vec::new();
        for i in 0..n_moving {
            let reverse = i % 2 == 0;
            // Same-direction cars start ahead of the ego car and are at least as fast, so they
            // never drive through the camera.
            cars.push(MovingCar {
                s0: if reverse {
                    rng.uniform(30.0, len.max(40.0))
                } else {
                    rng.uniform(20.0, 45.0)
                },
                speed: if reverse {
                    rng.uniform(0.6, 1.2) * ego_speed
                } else {
                    rng.uniform(1.0, 1.3) * ego_speed
                },
                lateral: if reverse { -1.75 } else { 1.75 },
                reverse,
                colour: car_colour(&mut rng),
            });
        }
        World::with_shapes(seed, shapes, road, cars)
    }

    fn with_shapes(seed: u64, shapes: Vec<Shape>, road: Road, cars: Vec<MovingCar>) -> World {
        let (mut x0, mut z0, mut x1, mut z1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for &(x, z) in &road.pts {
            x0 = x0.min(x);
            z0 = z0.min(z);
            x1 = x1.max(x);
            z1 = z1.max(z);
        }
        let margin = 40.0;
        let cell = 4.0;
        let (gx0, gz0) = (x0 - margin, z0 - margin);
        let nx = ((x1 - x0 + 2.0 * margin) / cell).ceil() as usize + 1;
        let nz = ((z1 - z0 + 2.0 * margin) / cell).ceil() as usize + 1;
        let mut cells = vec![Vec::new(); nx * nz];
        let clampi = |v: f64, n: usize| (v.floor().max(0.0) as usize).min(n - 1);
        let mut max_top: f64 = 0.0;
        for (i, sh) in shapes.iter().enumerate() {
            let (a, b, c, d) = sh.bounds_xz();
            max_top = max_top.max(sh.top());
            for iz in clampi((b - gz0) / cell, nz)..=clampi((d - gz0) / cell, nz) {
                for ix in clampi((a - gx0) / cell, nx)..=clampi((c - gx0) / cell, nx) {
                    cells[iz * nx + ix].push(i as u32);
                }
            }
        }
        // Centreline samples near each cell (within road half width + a cell).
        let mut road_cells = vec![Vec::new(); nx * nz];
        let reach = ROAD_HALF + cell;
        for (i, &(x, z)) in road.pts.iter().enumerate() {
            for iz in clampi((z - reach - gz0) / cell, nz)..=clampi((z + reach - gz0) / cell, nz) {
                for ix in
                    clampi((x - reach - gx0) / cell, nx)..=clampi((x + reach - gx0) / cell, nx)
                {
                    road_cells[iz * nx + ix].push(i as u32);
                }
            }
        }
        World {
            shapes,
            road,
            cars,
            grid_x0: gx0,
            grid_z0: gz0,
            cell,
            nx,
            nz,
            cells,
            road_cells,
            max_top: max_top.max(3.0),
            seed,
        }
    }

    /// Shapes of the moving cars at `frame`.
    pub fn moving_shapes(&self, frame: usize) -> Vec<Shape> {
        let mut v = Vec::new();
        for c in &self.cars {
            let dir = if c.reverse { -1.0 } else { 1.0 };
            let s = c.s0 + dir * c.speed * frame as f64;
            if s < 0.0 || s > self.road.length() {
                continue;
            }
            let (x, z, h) = self.road.point(s, c.lateral);
            let yaw = if c.reverse {
                h + std::f64::consts::PI
            } else {
                h
            };
            v.extend(car_shapes(x, z, yaw, c.colour));
        }
        v
    }

    /// Nearest hit of the ray `o + t·d` for `t` in (tmin, tmax), including `moving` shapes.
    pub fn cast(&self, o: &V3, d: &V3, tmin: f64, tmax: f64, moving: &[Shape]) -> Option<Hit> {
        let mut tmax = tmax;
        let mut best: Option<Hit> = None;
        // Ground plane.
        if d.y < -1e-12 {
            let t = -o.y / d.y;
            if t > tmin && t < tmax {
                let p = o + d * t;
                tmax = t;
                best = Some(Hit {
                    t,
                    normal: V3::new(0.0, 1.0, 0.0),
                    material: Material::Ground,
                    local: p,
                    face: 3,
                    moving: false,
                });
            }
        }
        // Rays going up above every object can stop where they cross max_top.
        if d.y > 1e-12 {
            let t_top = (self.max_top - o.y) / d.y;
            if t_top > tmin {
                tmax = tmax.min(t_top);
            }
        }
        for sh in moving {
            if let Some(mut h) = sh.intersect(o, d, tmin, tmax) {
                h.moving = true;
                tmax = h.t;
                best = Some(h);
            }
        }
        // 2-D DDA through the grid.
        let cell = self.cell;
        let px = (o.x - self.grid_x0) / cell;
        let pz = (o.z - self.grid_z0) / cell;
        let (mut ix, mut iz) = (px.floor() as i64, pz.floor() as i64);
        let (sx, sz) = (d.x.signum() as i64, d.z.signum() as i64);
        let dx = if d.x.abs() > 1e-15 {
            cell / d.x.abs()
        } else {
            f64::INFINITY
        };
        let dz = if d.z.abs() > 1e-15 {
            cell / d.z.abs()
        } else {
            f64::INFINITY
        };
        let mut tx = if d.x > 0.0 {
            ((ix + 1) as f64 - px) * dx
        } else if d.x < 0.0 {
            (px - ix as f64) * dx
        } else {
            f64::INFINITY
        };
        let mut tz = if d.z > 0.0 {
            ((iz + 1) as f64 - pz) * dz
        } else if d.z < 0.0 {
            (pz - iz as f64) * dz
        } else {
            f64::INFINITY
        };
        let mut t_enter = 0.0f64;
        loop {
            if t_enter > tmax {
                break;
            }
            if ix < 0 || iz < 0 || ix as usize >= self.nx || iz as usize >= self.nz {
                // Outside the grid: only continue if heading back in is impossible.
                let out_x = (ix < 0 && sx <= 0) || (ix >= self.nx as i64 && sx >= 0);
                let out_z = (iz < 0 && sz <= 0) || (iz >= self.nz as i64 && sz >= 0);
                if out_x || out_z {
                    break;
                }
            } else {
                for &si in &self.cells[iz as usize * self.nx + ix as usize] {
                    if let Some(h) = self.shapes[si as usize].intersect(o, d, tmin, tmax) {
                        tmax = h.t;
                        best = Some(h);
                    }
                }
            }
            if tx < tz {
                t_enter = tx;
                tx += dx;
                ix += sx;
            } else {
                t_enter = tz;
                tz += dz;
                iz += sz;
            }
            if !t_enter.is_finite() {
                break;
            }
        }
        best
    }

    /// Signed lateral offset and arc length of a ground point relative to the centreline (None if
    /// far from the road).
    pub fn road_coords(&self, x: f64, z: f64) -> Option<(f64, f64)> {
        let ix = ((x - self.grid_x0) / self.cell).floor();
        let iz = ((z - self.grid_z0) / self.cell).floor();
        if ix < 0.0 || iz < 0.0 || ix as usize >= self.nx || iz as usize >= self.nz {
            return None;
        }
        let cands = &self.road_cells[iz as usize * self.nx + ix as usize];
        let mut best = (f64::MAX, 0usize);
        for &i in cands {
            let (px, pz) = self.road.pts[i as usize];
            let d2 = (px - x).powi(2) + (pz - z).powi(2);
            if d2 < best.0 {
                best = (d2, i as usize);
            }
        }
        if best.0 == f64::MAX {
            return None;
        }
        let i = best.1;
        let (px, pz) = self.road.pts[i];
        let h = self.road.heading[i];
        let (rx, rz) = (-h.cos(), h.sin());
        let (fx, fz) = (h.sin(), h.cos());
        let lat = (x - px) * rx + (z - pz) * rz;
        let along = i as f64 * self.road.step + (x - px) * fx + (z - pz) * fz;
        Some((lat, along))
    }

    /// Albedo (linear RGB in [0, 1]) at a hit.
    pub fn albedo(&self, h: &Hit) -> [f32; 3] {
        let seed = self.seed;
        let p = h.local;
        let grey = |v: f64| [v as f32, v as f32, v as f32];
        match h.material {
            Material::Ground => {
                // Patches of a metre or so dominate: finer grain aliases at training sizes
                // (see `SynthOptions::supersample`) and gives self-supervision nothing to track.
                let n = value_noise(p.x * 1.2, p.z * 1.2, seed ^ 7) * 0.45
                    + value_noise(p.x * 4.0, p.z * 4.0, seed) * 0.35
                    + value_noise(p.x * 13.0, p.z * 13.0, seed ^ 1) * 0.2;
                match self.road_coords(p.x, p.z) {
                    Some((lat, along)) if lat.abs() < ROAD_HALF => {
                        let mut v = 0.14 + 0.26 * n;
                        // Dashed centre line, solid edge lines.
                        let dash = along.rem_euclid(6.0) < 3.0;
                        if (lat.abs() < 0.07 && dash) || (lat.abs() - LANE_EDGE).abs() < 0.08 {
                            v = 0.85 + 0.05 * n;
                        }
                        grey(v)
                    }
                    _ => {
                        let g = 0.25 + 0.25 * n;
                        [(g * 0.7) as f32, g as f32, (g * 0.45) as f32]
                    }
                }
            }
            Material::Kerb => grey(0.55 + 0.1 * value_noise(p.z * 4.0, p.y * 4.0, seed ^ 2)),
            Material::Sidewalk => {
                let tile = ((p.x / 0.5).floor() as i64 + (p.z / 0.5).floor() as i64) & 1;
                let n = value_noise(p.x * 9.0, p.z * 9.0, seed ^ 3);
                grey(0.45 + 0.08 * tile as f64 + 0.1 * n)
            }
            Material::Facade { hue } => {
                let base = [
                    0.35 + 0.4 * hash01(hue as i64, 0, seed),
                    0.3 + 0.35 * hash01(hue as i64, 1, seed),
                    0.25 + 0.3 * hash01(hue as i64, 2, seed),
                ];
                // Windows on the vertical faces: a grid in (horizontal, height).
                let horiz = match h.face {
                    0 => p.z,
                    2 => p.x,
                    _ => -1.0,
                };
                let (wu, wv) = ((horiz / 2.2).fract(), (p.y / 3.0).fract());
                let window =
                    horiz >= 0.0 && p.y > 2.5 && wu > 0.25 && wu < 0.75 && wv > 0.3 && wv < 0.8;
                let n = value_noise(horiz * 2.0, p.y * 2.0, seed ^ hue as u64) as f32;
                if window {
                    [0.12 + 0.05 * n, 0.15 + 0.05 * n, 0.2 + 0.07 * n]
                } else {
                    base.map(|b| (b * (0.85 + 0.3 * n as f64)) as f32)
                }
            }
            Material::CarBody { colour } => {
                let n = value_noise(p.x * 5.0, p.z * 5.0 + p.y * 3.0, seed ^ 4) as f32;
                colour.map(|c| c * (0.9 + 0.2 * n))
            }
            Material::CarGlass => grey(0.08),
            Material::Wheel => grey(0.05),
            Material::Trunk => {
                let n = value_noise(p.x * 3.0, p.y * 8.0, seed ^ 5) as f32;
                [0.3 + 0.1 * n, 0.2 + 0.08 * n, 0.1]
            }
            Material::Foliage => {
                let n = value_noise(p.x * 4.0 + p.y * 2.0, p.z * 4.0 - p.y * 3.0, seed ^ 6) as f32;
                [0.1 + 0.1 * n, 0.3 + 0.25 * n, 0.08 + 0.06 * n]
            }
            Material::Pole => grey(0.4),
        }
    }
}

fn car_colour(rng: &mut Rng) -> [f32; 3] {
    const PALETTE: [[f32; 3]; 6] = [
        [0.7, 0.08, 0.06],
        [0.1, 0.2, 0.6],
        [0.8, 0.8, 0.78],
        [0.1, 0.1, 0.1],
        [0.45, 0.46, 0.5],
        [0.15, 0.4, 0.2],
    ];
    PALETTE[rng.below(PALETTE.len())]
}

/// A car at ground point (x, z) facing `yaw`: body, cabin (glass), four wheels.
pub fn car_shapes(x: f64, z: f64, yaw: f64, colour: [f32; 3]) -> Vec<Shape> {
    let (s, c) = yaw.sin_cos();
    // Local axes: forward (s, 0, c); right (−c, 0, s).
    let at =
        |fwd: f64, right: f64, y: f64| V3::new(x + fwd * s - right * c, y, z + fwd * c + right * s);
    let mut v = vec![
        Shape::Box(BoxPrim::new(
            at(0.0, 0.0, 0.75),
            V3::new(0.85, 0.4, 2.1),
            yaw,
            Material::CarBody { colour },
        )),
        Shape::Box(BoxPrim::new(
            at(-0.2, 0.0, 1.4),
            V3::new(0.75, 0.28, 1.1),
            yaw,
            Material::CarGlass,
        )),
    ];
    for (f, r) in [(1.3, 0.8), (1.3, -0.8), (-1.3, 0.8), (-1.3, -0.8)] {
        v.push(Shape::Box(BoxPrim::new(
            at(f, r, 0.33),
            V3::new(0.12, 0.33, 0.33),
            yaw,
            Material::Wheel,
        )));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_hit_where_expected() {
        let b = Shape::Box(BoxPrim::new(
            V3::new(0.0, 1.0, 10.0),
            V3::new(1.0, 1.0, 1.0),
            0.3,
            Material::Pole,
        ));
        let h = b
            .intersect(&V3::new(0.0, 1.0, 0.0), &V3::new(0.0, 0.0, 1.0), 0.0, 100.0)
            .unwrap();
        assert!(h.t > 8.0 && h.t < 9.0, "{}", h.t);
        let c = Shape::Cylinder {
            x: 0.0,
            z: 5.0,
            r: 1.0,
            y0: 0.0,
            y1: 3.0,
            material: Material::Pole,
        };
        let h = c
            .intersect(&V3::new(0.0, 1.0, 0.0), &V3::new(0.0, 0.0, 2.0), 0.0, 100.0)
            .unwrap();
        assert!((h.t - 2.0).abs() < 1e-12);
        let s = Shape::Sphere {
            c: V3::new(0.0, 0.0, 5.0),
            r: 2.0,
            material: Material::Pole,
        };
        let h = s
            .intersect(&V3::zeros(), &V3::new(0.0, 0.0, 1.0), 0.0, 100.0)
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-12);
    }

    #[test]
    fn grid_cast_matches_brute_force() {
        let w = World::build(3, 120.0, 2, 1.0);
        let moving = w.moving_shapes(5);
        let mut rng = Rng::new(9);
        for _ in 0..2000 {
            let (ox, oz, h) = w
                .road
                .point(rng.uniform(0.0, 100.0), rng.uniform(-3.0, 3.0));
            let o = V3::new(ox, rng.uniform(0.5, 3.0), oz);
            let a = h + rng.uniform(-1.5, 1.5);
            let d = V3::new(a.sin(), rng.uniform(-0.3, 0.2), a.cos());
            let g = w.cast(&o, &d, 1e-6, 300.0, &moving).map(|h| h.t);
            let mut best: Option<f64> = None;
            if d.y < 0.0 && -o.y / d.y < 300.0 {
                best = Some(-o.y / d.y);
            }
            for sh in w.shapes.iter().chain(moving.iter()) {
                if let Some(hh) = sh.intersect(&o, &d, 1e-6, best.unwrap_or(300.0)) {
                    best = Some(hh.t);
                }
            }
            // The caster may stop early above max_top only when nothing is hit: compare hits.
            match (g, best) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{a} vs {b}"),
                (None, None) => {}
                (a, b) => panic!("grid {a:?} vs brute {b:?}"),
            }
        }
    }
}
