//! Synthetic objects for renderer-free tests: surfaces made of analytic pieces with
//! exact normals and principal curvature directions, sampled uniformly by area, and
//! sensor walks that turn them into CMP States (ALGORITHM.md 2.4 conventions: normal
//! out of the surface, convex curvature negative, `k1 >= k2`, `(n, d1, d2)` right-handed).
//!
//! Also the tests of other crates that need them include this file by path (the
//! orchestrator's replay tests): it uses only `cmp-messages` (with its `testing`
//! feature), `learning-module`, `rand` and `rand_distr`.

#![allow(dead_code)] // each test binary uses a different part

use std::f64::consts::{PI, TAU};

use cmp_messages::geometry::{from_euler_xyz_deg, Rot3};
use cmp_messages::{PoseVectors, State, Vec3};
use learning_module::{Learner, ModelStore};
use rand::Rng;
use rand_distr::{Distribution, Normal};

/// A point of an analytic surface in the model frame.
#[derive(Debug, Clone, Copy)]
pub struct SurfacePoint {
    pub location: Vec3,
    pub normal: Vec3,
    pub dir1: Vec3,
    pub k1: f64,
    pub k2: f64,
    pub hsv: [f64; 3],
}

impl SurfacePoint {
    fn new(location: Vec3, normal: Vec3, dir_a: Vec3, k_a: f64, k_b: f64, hsv: [f64; 3]) -> Self {
        // d1 goes with the algebraically larger curvature (2.4).
        let (dir1, k1, k2) = if k_a >= k_b {
            (dir_a, k_a, k_b)
        } else {
            (normal.cross(&dir_a), k_b, k_a)
        };
        Self {
            location,
            normal,
            dir1,
            k1,
            k2,
            hsv,
        }
    }

    pub fn pose_vectors(&self) -> PoseVectors {
        PoseVectors::new(self.normal, self.dir1, self.normal.cross(&self.dir1))
    }

    pub fn pose_fully_defined(&self) -> bool {
        (self.k1 - self.k2).abs() >= 10.0
    }

    pub fn curvatures_log(&self) -> [f64; 2] {
        [self.k1, self.k2].map(|k: f64| k.signum() * k.abs().ln_1p())
    }
}

/// One analytic piece of a surface.
#[derive(Debug, Clone)]
pub enum Piece {
    /// Side of a cylinder along y: centre of the bottom circle, radius, height,
    /// angular range.
    CylinderSide {
        base: Vec3,
        radius: f64,
        height: f64,
        theta: (f64, f64),
    },
    /// A disc with normal +y or -y.
    Disc { centre: Vec3, radius: f64, up: bool },
    /// A torus around the z axis through `centre` (ring in the x-y plane), limited to
    /// `u` in the given range.
    Torus {
        centre: Vec3,
        major: f64,
        minor: f64,
        u: (f64, f64),
    },
    /// An axis-aligned rectangle face `{x_axis = offset}` with the given half sizes.
    Face {
        centre: Vec3,
        normal_axis: usize,
        sign: f64,
        half: [f64; 2],
    },
    /// A quarter cylinder along `axis` (an edge fillet), outward quadrant given by signs.
    Edge {
        centre: Vec3,
        axis: usize,
        half_length: f64,
        radius: f64,
        signs: [f64; 2],
    },
    /// An eighth sphere (corner fillet) in the octant of `signs`.
    Corner {
        centre: Vec3,
        radius: f64,
        signs: [f64; 3],
    },
}

fn unit(axis: usize) -> Vec3 {
    let mut v = Vec3::zeros();
    v[axis] = 1.0;
    v
}

/// The two axes after `axis`, in cyclic order (a right-handed `(axis, a, b)`).
fn other_axes(axis: usize) -> [usize; 2] {
    [(axis + 1) % 3, (axis + 2) % 3]
}

impl Piece {
    fn area(&self) -> f64 {
        match *self {
            Piece::CylinderSide {
                radius,
                height,
                theta,
                ..
            } => radius * (theta.1 - theta.0) * height,
            Piece::Disc { radius, .. } => PI * radius * radius,
            Piece::Torus {
                major, minor, u, ..
            } => (u.1 - u.0) * major * TAU * minor,
            Piece::Face { half, .. } => 4.0 * half[0] * half[1],
            Piece::Edge {
                half_length,
                radius,
                ..
            } => 2.0 * half_length * radius * PI / 2.0,
            Piece::Corner { radius, .. } => 4.0 * PI * radius * radius / 8.0,
        }
    }

    /// A uniform sample by area (the torus by rejection on its area element).
    fn sample(&self, rng: &mut impl Rng, hsv: [f64; 3]) -> SurfacePoint {
        match *self {
            Piece::CylinderSide {
                base,
                radius,
                height,
                theta,
            } => {
                let t = rng.gen_range(theta.0..theta.1);
                let y = rng.gen_range(0.0..height);
                let n = Vec3::new(t.cos(), 0.0, t.sin());
                SurfacePoint::new(
                    base + n * radius + Vec3::y() * y,
                    n,
                    Vec3::y(),
                    0.0,
                    -1.0 / radius,
                    hsv,
                )
            }
            Piece::Disc { centre, radius, up } => {
                let r = radius * rng.gen::<f64>().sqrt();
                let t = rng.gen_range(0.0..TAU);
                let n = if up { Vec3::y() } else { -Vec3::y() };
                let p = centre + Vec3::new(r * t.cos(), 0.0, r * t.sin());
                SurfacePoint::new(p, n, Vec3::x(), 0.0, 0.0, hsv)
            }
            Piece::Torus {
                centre,
                major,
                minor,
                u,
            } => loop {
                let uu = rng.gen_range(u.0..u.1);
                let v = rng.gen_range(0.0..TAU);
                // Area element (R + r cos v): accept proportionally.
                if rng.gen::<f64>() * (major + minor) > major + minor * v.cos() {
                    continue;
                }
                let radial = Vec3::new(uu.cos(), uu.sin(), 0.0);
                let n = radial * v.cos() + Vec3::z() * v.sin();
                let p = centre + radial * (major + minor * v.cos()) + Vec3::z() * (minor * v.sin());
                let e_u = Vec3::new(-uu.sin(), uu.cos(), 0.0);
                let k_u = -v.cos() / (major + minor * v.cos());
                break SurfacePoint::new(p, n, e_u, k_u, -1.0 / minor, hsv);
            },
            Piece::Face {
                centre,
                normal_axis,
                sign,
                half,
            } => {
                let [a, b] = other_axes(normal_axis);
                let p = centre
                    + unit(a) * rng.gen_range(-half[0]..half[0])
                    + unit(b) * rng.gen_range(-half[1]..half[1]);
                SurfacePoint::new(p, unit(normal_axis) * sign, unit(a), 0.0, 0.0, hsv)
            }
            Piece::Edge {
                centre,
                axis,
                half_length,
                radius,
                signs,
            } => {
                let [a, b] = other_axes(axis);
                let t = rng.gen_range(0.0..PI / 2.0);
                let n = unit(a) * signs[0] * t.cos() + unit(b) * signs[1] * t.sin();
                let p = centre + n * radius + unit(axis) * rng.gen_range(-half_length..half_length);
                SurfacePoint::new(p, n, unit(axis), 0.0, -1.0 / radius, hsv)
            }
            Piece::Corner {
                centre,
                radius,
                signs,
            } => {
                // Uniform on the sphere, folded into the octant.
                let g = Normal::new(0.0, 1.0).unwrap();
                let v = Vec3::new(g.sample(rng), g.sample(rng), g.sample(rng)).normalize();
                let n = Vec3::new(
                    v.x.abs() * signs[0],
                    v.y.abs() * signs[1],
                    v.z.abs() * signs[2],
                );
                let tangent = n.cross(&Vec3::new(0.3, 0.5, 0.8)).normalize();
                SurfacePoint::new(
                    centre + n * radius,
                    n,
                    tangent,
                    -1.0 / radius,
                    -1.0 / radius,
                    hsv,
                )
            }
        }
    }
}

/// A synthetic object: pieces with colours, and an optional carve-out (points of a
/// piece inside another solid are dropped).
#[derive(Debug, Clone)]
pub struct SyntheticObject {
    pub name: String,
    pieces: Vec<(Piece, [f64; 3])>,
    /// Drop samples for which this returns true (e.g. the handle inside the mug).
    exclude_inside_cylinder: Option<f64>,
}

impl SyntheticObject {
    /// Uniform samples of the surface.
    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Vec<SurfacePoint> {
        let areas: Vec<f64> = self.pieces.iter().map(|(p, _)| p.area()).collect();
        let total: f64 = areas.iter().sum();
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let mut pick = rng.gen::<f64>() * total;
            let mut index = 0;
            while index + 1 < areas.len() && pick >= areas[index] {
                pick -= areas[index];
                index += 1;
            }
            let (piece, hsv) = &self.pieces[index];
            let p = piece.sample(rng, *hsv);
            if let (Some(r), Piece::Torus { .. }) = (self.exclude_inside_cylinder, piece) {
                if p.location.x * p.location.x + p.location.z * p.location.z < r * r {
                    continue;
                }
            }
            out.push(p);
        }
        out
    }
}

const MUG_HSV: [f64; 3] = [0.55, 0.7, 0.8];

/// The pieces of a closed cylinder along y (radius `r`, height `h`, bottom centre
/// `base`) with their colours: the side, the bottom disc and the top disc.
fn closed_cylinder(
    base: Vec3,
    r: f64,
    h: f64,
    [side, bottom, top]: [[f64; 3]; 3],
) -> Vec<(Piece, [f64; 3])> {
    vec![
        (
            Piece::CylinderSide {
                base,
                radius: r,
                height: h,
                theta: (0.0, TAU),
            },
            side,
        ),
        (
            Piece::Disc {
                centre: base,
                radius: r,
                up: false,
            },
            bottom,
        ),
        (
            Piece::Disc {
                centre: base + Vec3::y() * h,
                radius: r,
                up: true,
            },
            top,
        ),
    ]
}

/// A closed cup (radius 3.5 cm, height 9 cm, centred at the origin) with a torus handle
/// set 1.5 cm above the middle and a lid of another hue, so that no rotation maps it
/// onto itself.
pub fn mug() -> SyntheticObject {
    let (r, h) = (0.035, 0.09);
    let base = Vec3::new(0.0, -h / 2.0, 0.0);
    let mut pieces = closed_cylinder(base, r, h, [MUG_HSV, MUG_HSV, [0.8, 0.6, 0.5]]);
    pieces.push((
        Piece::Torus {
            centre: Vec3::new(r, 0.015, 0.0),
            major: 0.022,
            minor: 0.006,
            u: (-PI / 2.0, PI / 2.0),
        },
        [0.6, 0.7, 0.8],
    ));
    SyntheticObject {
        name: "mug".into(),
        pieces,
        exclude_inside_cylinder: Some(r),
    }
}

/// A plain cylinder (radius 3 cm, height 8 cm) with flat caps: symmetric about y.
pub fn cylinder() -> SyntheticObject {
    let (r, h) = (0.03, 0.08);
    let base = Vec3::new(0.0, -h / 2.0, 0.0);
    let hsv = [0.35, 0.6, 0.7];
    SyntheticObject {
        name: "cylinder".into(),
        pieces: closed_cylinder(base, r, h, [hsv; 3]),
        exclude_inside_cylinder: None,
    }
}

/// A box with rounded edges: inner half extents (4, 2.5, 1.5) cm, fillet radius 1 cm;
/// one large face has a different hue, which breaks the box's 180-degree symmetries.
pub fn rounded_box() -> SyntheticObject {
    let half = [0.04, 0.025, 0.015];
    let rho = 0.01;
    let hsv = [0.1, 0.8, 0.8];
    let mut pieces = Vec::new();
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let [a, b] = other_axes(axis);
            let centre = unit(axis) * sign * (half[axis] + rho);
            let colour = if axis == 2 && sign > 0.0 {
                [0.2, 0.8, 0.8]
            } else {
                hsv
            };
            pieces.push((
                Piece::Face {
                    centre,
                    normal_axis: axis,
                    sign,
                    half: [half[a], half[b]],
                },
                colour,
            ));
            for sa in [-1.0, 1.0] {
                for sb in [-1.0, 1.0] {
                    if sign > 0.0 {
                        // Each edge once: along `axis`, at the (a, b) corner of the inner box.
                        let centre = unit(a) * sa * half[a] + unit(b) * sb * half[b];
                        pieces.push((
                            Piece::Edge {
                                centre,
                                axis,
                                half_length: half[axis],
                                radius: rho,
                                signs: [sa, sb],
                            },
                            hsv,
                        ));
                    }
                }
            }
        }
    }
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let centre = Vec3::new(sx * half[0], sy * half[1], sz * half[2]);
                pieces.push((
                    Piece::Corner {
                        centre,
                        radius: rho,
                        signs: [sx, sy, sz],
                    },
                    hsv,
                ));
            }
        }
    }
    SyntheticObject {
        name: "box".into(),
        pieces,
        exclude_inside_cylinder: None,
    }
}

/// The object position of every episode (ALGORITHM.md section 0).
pub fn object_position() -> Vec3 {
    Vec3::new(0.0, 1.5, 0.0)
}

/// A processed SM State of a surface point of an object placed at
/// `(body_from_model, position)`.
pub fn state_of(p: &SurfacePoint, body_from_model: &Rot3, position: &Vec3) -> State {
    let mut state = cmp_messages::testing::on_object_state(
        body_from_model * p.location + position,
        p.pose_vectors().rotated(body_from_model),
        p.hsv,
        p.curvatures_log(),
    );
    state.morphological_features.pose_fully_defined = Some(p.pose_fully_defined());
    state
}

/// Sensor noise of ALGORITHM.md 2.7 (location and pose vectors only).
#[derive(Debug, Clone, Copy)]
pub struct Noise {
    pub location_m: f64,
    pub pose_deg: f64,
}

impl Noise {
    pub const NONE: Noise = Noise {
        location_m: 0.0,
        pose_deg: 0.0,
    };

    pub fn apply(&self, state: &mut State, rng: &mut impl Rng) {
        if self.pose_deg > 0.0 {
            let g = Normal::new(0.0, self.pose_deg).unwrap();
            let q = from_euler_xyz_deg([g.sample(rng), g.sample(rng), g.sample(rng)]);
            let m = &mut state.morphological_features;
            m.pose_vectors = m.pose_vectors.map(|p| p.rotated(&q));
        }
        if self.location_m > 0.0 {
            let g = Normal::new(0.0, self.location_m).unwrap();
            if let Some(x) = state.location.as_mut() {
                *x += Vec3::new(g.sample(rng), g.sample(rng), g.sample(rng));
            }
        }
    }
}

/// The States of a [`surface_walk`] of `steps` points over `cloud`, the object placed at
/// `body_from_model`, each with `noise` applied (walk first, then the noise per State in
/// order, from the same generator).
pub fn noisy_surface_walk(
    cloud: &[SurfacePoint],
    steps: usize,
    body_from_model: &Rot3,
    noise: Noise,
    rng: &mut impl Rng,
) -> Vec<State> {
    surface_walk(cloud, steps, rng)
        .iter()
        .map(|p| {
            let mut s = state_of(p, body_from_model, &object_position());
            noise.apply(&mut s, rng);
            s
        })
        .collect()
}

/// A random walk over a dense sample of the surface: each step moves 4 to 9 mm to a
/// point whose normal is within about 107 degrees (so it crosses edges, but does not
/// jump through thin parts), keeping roughly the previous heading. The
/// walk starts at a point with a fully defined pose: with the default updater an
/// umbilical start gives only 8 rotations 45 degrees apart (ALGORITHM.md 4.1), so the
/// 5-degree pose tests need a fully defined first observation.
pub fn surface_walk(cloud: &[SurfacePoint], steps: usize, rng: &mut impl Rng) -> Vec<SurfacePoint> {
    surface_walk_from(cloud, steps, rng, |_| true)
}

/// [`surface_walk`] starting at a random fully defined point that satisfies `start`.
pub fn surface_walk_from(
    cloud: &[SurfacePoint],
    steps: usize,
    rng: &mut impl Rng,
    start: impl Fn(&SurfacePoint) -> bool,
) -> Vec<SurfacePoint> {
    let mut current = loop {
        let i = rng.gen_range(0..cloud.len());
        if cloud[i].pose_fully_defined() && start(&cloud[i]) {
            break i;
        }
    };
    let mut heading: Option<Vec3> = None;
    let mut walk = vec![cloud[current]];
    while walk.len() < steps {
        let here = cloud[current];
        let candidates: Vec<usize> = (0..cloud.len())
            .filter(|&j| {
                let d = cloud[j].location - here.location;
                let dist = d.norm();
                (0.004..0.009).contains(&dist)
                    && cloud[j].normal.dot(&here.normal) > -0.3
                    && heading.is_none_or(|h| d.dot(&h) > 0.0)
            })
            .collect();
        let next = if candidates.is_empty() {
            rng.gen_range(0..cloud.len())
        } else {
            candidates[rng.gen_range(0..candidates.len())]
        };
        let d = cloud[next].location - here.location;
        // Keep the heading, with an occasional free turn (and after a dead end).
        heading = (!candidates.is_empty() && rng.gen::<f64>() >= 0.1).then(|| d.normalize());
        current = next;
        walk.push(cloud[current]);
    }
    walk
}

/// One supervised episode: `learner` observes the State of each of `points` of
/// `object` placed at `(body_from_model, object_position())`, each also passed to
/// `record` with its step, then learns the episode into `store`.
pub fn learn_episode(
    learner: &mut Learner,
    store: &mut ModelStore,
    object: &str,
    body_from_model: &Rot3,
    points: &[SurfacePoint],
    mut record: impl FnMut(usize, &State),
) {
    for (step, p) in points.iter().enumerate() {
        let state = state_of(p, body_from_model, &object_position());
        learner.observe(&state).unwrap();
        record(step, &state);
    }
    learner.finish_episode(store, object, body_from_model, &object_position());
}

/// The point of `cloud` nearest to `target` (the first of equally near ones).
pub fn nearest_point(cloud: &[SurfacePoint], target: Vec3) -> &SurfacePoint {
    cloud
        .iter()
        .min_by(|a, b| {
            (a.location - target)
                .norm()
                .total_cmp(&(b.location - target).norm())
        })
        .unwrap()
}
