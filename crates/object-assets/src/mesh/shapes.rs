//! Procedural shapes. Every closed shape here is wound outward, has UVs, and is built from
//! one of two grids: a stack of rings ([`revolve`], [`sweep_circle`]) or six box faces
//! ([`cuboid`], [`rounded_box`]). Ring stacks repeat each ring's first vertex as its last
//! (the UV seam) and collapse zero-radius rings to poles, so no triangle is degenerate.

use std::f64::consts::{FRAC_PI_4, PI, TAU};

use super::{cross, dot, Mesh};

/// One ring of a ring stack: vertex positions around it (not repeated at the seam), its
/// `v` texture coordinate, and whether all its positions are one point (a pole).
struct Ring {
    points: Vec<[f64; 3]>,
    v: f64,
    pole: bool,
}

/// Joins consecutive rings with triangle bands. With ring points running along `∂ψ` and
/// rings advancing along `∂t`, triangle normals point along `∂t × ∂ψ`. A ring repeats its
/// first vertex at the end (the UV seam); a pole has one vertex per segment instead, at
/// `u` in the segment's middle, so every vertex is used by a triangle.
fn ring_stack(rings: &[Ring]) -> Mesh {
    // A pole next to no proper ring (a profile run along the axis) spans no triangle.
    let useful = |i: usize| {
        !rings[i].pole || (i > 0 && !rings[i - 1].pole) || rings.get(i + 1).is_some_and(|r| !r.pole)
    };
    let kept: Vec<&Ring> = (0..rings.len())
        .filter(|&i| useful(i))
        .map(|i| &rings[i])
        .collect();
    let rings = kept.as_slice();
    let mut mesh = Mesh::default();
    let Some(cols) = rings.first().map(|r| r.points.len()) else {
        return mesh;
    };
    if cols < 3 || rings.iter().any(|r| r.points.len() != cols) {
        return mesh;
    }
    let mut starts = Vec::with_capacity(rings.len());
    for ring in rings {
        starts.push(mesh.positions.len());
        let (count, shift) = if ring.pole {
            (cols, 0.5)
        } else {
            (cols + 1, 0.0)
        };
        for j in 0..count {
            mesh.positions.push(ring.points[j % cols]);
            mesh.uvs.push([(j as f64 + shift) / cols as f64, ring.v]);
        }
    }
    let index = |ring: usize, j: usize| u32::try_from(starts[ring] + j).unwrap_or(u32::MAX);
    for (k, pair) in rings.windows(2).enumerate() {
        let (a, b) = (pair[0], pair[1]);
        for j in 0..cols {
            match (a.pole, b.pole) {
                (true, true) => {}
                (true, false) => {
                    mesh.triangles
                        .push([index(k, j), index(k + 1, j), index(k + 1, j + 1)])
                }
                (false, true) => {
                    mesh.triangles
                        .push([index(k, j), index(k + 1, j), index(k, j + 1)])
                }
                (false, false) => {
                    let (a0, a1, b0, b1) = (
                        index(k, j),
                        index(k, j + 1),
                        index(k + 1, j),
                        index(k + 1, j + 1),
                    );
                    mesh.triangles.push([a0, b0, b1]);
                    mesh.triangles.push([a0, b1, a1]);
                }
            }
        }
    }
    mesh
}

/// A surface of revolution about the y axis.
///
/// `profile` holds `(r, y)` points, `r >= 0`, in counter-clockwise order in the `(r, y)`
/// half-plane (solid on the left when walking along it: out along the bottom, up the
/// outside, in across the top). The loop is closed from the last point back to the first.
/// Points with `r <= 0` lie on the axis and become poles. `segments` (at least 3) is the
/// number of steps around the axis. Texture `u` runs around, `v` along the profile.
pub fn revolve(profile: &[[f64; 2]], segments: usize) -> Mesh {
    let segments = segments.max(3);
    let mut closed: Vec<[f64; 2]> = profile.to_vec();
    if let Some(&first) = profile.first() {
        closed.push(first);
    }
    let lengths: Vec<f64> = std::iter::once(0.0)
        .chain(closed.windows(2).scan(0.0, |acc, w| {
            *acc += (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            Some(*acc)
        }))
        .collect();
    let total = lengths
        .last()
        .copied()
        .unwrap_or(0.0)
        .max(f64::MIN_POSITIVE);
    let angles: Vec<(f64, f64)> = (0..segments)
        .map(|j| (TAU * j as f64 / segments as f64).sin_cos())
        .collect();
    let rings: Vec<Ring> = closed
        .iter()
        .zip(&lengths)
        .map(|(&[r, y], &len)| {
            let pole = r <= 0.0;
            let points = if pole {
                vec![[0.0, y, 0.0]; segments]
            } else {
                angles.iter().map(|&(s, c)| [r * c, y, r * s]).collect()
            };
            Ring {
                points,
                v: len / total,
                pole,
            }
        })
        .collect();
    ring_stack(&rings)
}

/// A sphere of `radius` about the origin with poles on the y axis, `n_lat` (at least 2)
/// bands from pole to pole and `n_lon` (at least 3) segments around.
pub fn uv_sphere(radius: f64, n_lat: usize, n_lon: usize) -> Mesh {
    let n_lat = n_lat.max(2);
    let profile: Vec<[f64; 2]> = (0..=n_lat)
        .map(|i| match i {
            0 => [0.0, -radius],
            i if i == n_lat => [0.0, radius],
            i => {
                let (s, c) = (PI * i as f64 / n_lat as f64).sin_cos();
                [radius * s, -radius * c]
            }
        })
        .collect();
    revolve(&profile, n_lon)
}

/// One ring of a swept tube: `centre + radius * (cos ψ u − sin ψ v)`. `u` and `v` are
/// orthonormal with `u × v` along the direction of travel (towards the next ring). A ring
/// of radius 0 is a pole (a rounded or pointed end); end rings of non-zero radius are
/// closed with flat caps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepRing {
    /// Centre of the ring.
    pub centre: [f64; 3],
    /// First in-plane axis.
    pub u: [f64; 3],
    /// Second in-plane axis.
    pub v: [f64; 3],
    /// Ring radius in metres (0: a pole).
    pub radius: f64,
}

impl SweepRing {
    /// A ring whose axes are derived from the direction of travel `tangent` and a
    /// direction `normal` perpendicular to it (both unit vectors): `u = normal`,
    /// `v = tangent × normal`.
    pub fn from_frame(centre: [f64; 3], tangent: [f64; 3], normal: [f64; 3], radius: f64) -> Self {
        Self {
            centre,
            u: normal,
            v: cross(tangent, normal),
            radius,
        }
    }
}

/// A closed tube through `rings` with `segments` (at least 3) steps around. Ends whose
/// ring has a non-zero radius get flat caps.
pub fn sweep_circle(rings: &[SweepRing], segments: usize) -> Mesh {
    let segments = segments.max(3);
    let angles: Vec<(f64, f64)> = (0..segments)
        .map(|j| (TAU * j as f64 / segments as f64).sin_cos())
        .collect();
    let ring_points = |ring: &SweepRing, radius: f64| -> Ring {
        let pole = radius <= 0.0;
        let points = if pole {
            vec![ring.centre; segments]
        } else {
            angles
                .iter()
                .map(|&(s, c)| {
                    std::array::from_fn(|k| {
                        ring.centre[k] + radius * (c * ring.u[k] - s * ring.v[k])
                    })
                })
                .collect()
        };
        Ring {
            points,
            v: 0.0,
            pole,
        }
    };
    let mut stack: Vec<Ring> = Vec::with_capacity(rings.len() + 2);
    if let Some(first) = rings.first().filter(|r| r.radius > 0.0) {
        stack.push(ring_points(first, 0.0));
    }
    stack.extend(rings.iter().map(|r| ring_points(r, r.radius)));
    if let Some(last) = rings.last().filter(|r| r.radius > 0.0) {
        stack.push(ring_points(last, 0.0));
    }
    let n = stack.len().saturating_sub(1).max(1) as f64;
    for (i, ring) in stack.iter_mut().enumerate() {
        ring.v = i as f64 / n;
    }
    ring_stack(&stack)
}

/// A tube of radius `minor` along a circular arc of radius `major` about `centre`, in the
/// plane spanned by x and y, from angle `start` to `end` (radians from +x towards +y,
/// `end > start`), closed with flat caps. `n_arc` steps along the arc, `n_around` around.
pub fn torus_arc(
    centre: [f64; 3],
    major: f64,
    minor: f64,
    start: f64,
    end: f64,
    n_arc: usize,
    n_around: usize,
) -> Mesh {
    let n_arc = n_arc.max(1);
    let rings: Vec<SweepRing> = (0..=n_arc)
        .map(|i| {
            let angle = start + (end - start) * i as f64 / n_arc as f64;
            let (s, c) = angle.sin_cos();
            let radial = [c, s, 0.0];
            let spine = [centre[0] + major * c, centre[1] + major * s, centre[2]];
            SweepRing::from_frame(spine, [-s, c, 0.0], radial, minor)
        })
        .collect();
    sweep_circle(&rings, n_around)
}

/// A flat square-cornered rectangle in the x-y plane, facing +z: `2 half_w` wide along x,
/// `2 half_h` high along y. Open (two triangles), UVs from (0, 0) to (1, 1).
pub fn quad(half_w: f64, half_h: f64) -> Mesh {
    Mesh {
        positions: vec![
            [-half_w, -half_h, 0.0],
            [half_w, -half_h, 0.0],
            [half_w, half_h, 0.0],
            [-half_w, half_h, 0.0],
        ],
        uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    }
}

/// A box centred at the origin with the given half extents, two triangles per face.
pub fn cuboid(half_extents: [f64; 3]) -> Mesh {
    let coords = half_extents.map(|h| vec![-h, h]);
    box_faces(&coords, |p| p)
}

/// A box centred at the origin with the given half extents whose edges and corners are
/// rounded with `radius` (clamped to the smallest half extent), `segments` (at least 1)
/// steps per quarter-round.
pub fn rounded_box(half_extents: [f64; 3], radius: f64, segments: usize) -> Mesh {
    let radius = radius.clamp(
        0.0,
        half_extents.iter().copied().fold(f64::INFINITY, f64::min),
    );
    if radius <= 0.0 {
        return cuboid(half_extents);
    }
    let segments = segments.max(1);
    let inner = half_extents.map(|h| h - radius);
    // Uniform angles across each quarter-round: the band [inner, h] of the outer box
    // maps to 0..45 degrees of the round on this face (the adjacent face does the rest).
    let coords = std::array::from_fn(|axis| {
        let h = half_extents[axis];
        let mut positive: Vec<f64> = (0..=segments)
            .map(|k| inner[axis] + radius * (FRAC_PI_4 * k as f64 / segments as f64).tan())
            .collect();
        if let Some(last) = positive.last_mut() {
            *last = h;
        }
        let mut all: Vec<f64> = positive.iter().rev().map(|x| -x).collect();
        all.extend(positive);
        all.dedup();
        all
    });
    box_faces(&coords, |p| {
        let core: [f64; 3] = std::array::from_fn(|k| p[k].clamp(-inner[k], inner[k]));
        let d: [f64; 3] = std::array::from_fn(|k| p[k] - core[k]);
        let len = dot(d, d).sqrt();
        if len > 0.0 {
            std::array::from_fn(|k| core[k] + radius * d[k] / len)
        } else {
            p
        }
    })
}

/// The six faces of a box whose grid lines sit at `coords[axis]` (ascending, endpoints
/// are the faces), each grid point mapped through `map`.
fn box_faces(coords: &[Vec<f64>; 3], map: impl Fn([f64; 3]) -> [f64; 3]) -> Mesh {
    let mut mesh = Mesh::default();
    for normal_axis in 0..3 {
        for positive in [false, true] {
            // (a, b) with e_a × e_b = ±e_normal, so the grid winds outward.
            let (mut a, mut b) = ((normal_axis + 1) % 3, (normal_axis + 2) % 3);
            if !positive {
                std::mem::swap(&mut a, &mut b);
            }
            let (ca, cb) = (&coords[a], &coords[b]);
            let side = &coords[normal_axis];
            let Some(&fixed) = (if positive { side.last() } else { side.first() }) else {
                continue;
            };
            let (na, nb) = (ca.len(), cb.len());
            if na < 2 || nb < 2 {
                continue;
            }
            let base = mesh.positions.len();
            for (i, &x) in ca.iter().enumerate() {
                for (j, &y) in cb.iter().enumerate() {
                    let mut p = [0.0; 3];
                    p[normal_axis] = fixed;
                    p[a] = x;
                    p[b] = y;
                    mesh.positions.push(map(p));
                    mesh.uvs
                        .push([i as f64 / (na - 1) as f64, j as f64 / (nb - 1) as f64]);
                }
            }
            let index = |i: usize, j: usize| u32::try_from(base + i * nb + j).unwrap_or(u32::MAX);
            for i in 0..na - 1 {
                for j in 0..nb - 1 {
                    mesh.triangles
                        .push([index(i, j), index(i + 1, j), index(i + 1, j + 1)]);
                    mesh.triangles
                        .push([index(i, j), index(i + 1, j + 1), index(i, j + 1)]);
                }
            }
        }
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn check_solid(mesh: &Mesh, volume: f64, rel_tol: f64) {
        assert!(mesh.validate().is_ok(), "{:?}", mesh.validate());
        assert!(mesh.is_closed(), "not closed");
        let v = mesh.signed_volume();
        assert!(
            (v - volume).abs() <= rel_tol * volume,
            "volume {v}, expected {volume}"
        );
    }

    #[test]
    fn uv_sphere_is_a_closed_outward_sphere() {
        let r = 0.035;
        let m = uv_sphere(r, 64, 128);
        // Inscribed polyhedron: volume short by about (pi/n)^2 / 2 relative, here < 0.2%.
        check_solid(&m, 4.0 / 3.0 * PI * r.powi(3), 2e-3);
        for p in &m.positions {
            assert!((dot(*p, *p).sqrt() - r).abs() < 1e-15, "{p:?}");
        }
    }

    #[test]
    fn cylinder_by_revolution_has_the_cylinder_volume() {
        let (r, h) = (0.03, 0.1);
        let m = revolve(&[[0.0, 0.0], [r, 0.0], [r, h], [0.0, h]], 256);
        // Inscribed 256-gon: area short by (2 pi / 256)^2 / 6 = 1e-4 relative.
        check_solid(&m, PI * r * r * h, 2e-4);
        assert_eq!(
            m.triangle_count(),
            256 * 4,
            "caps are fans, the wall is quads"
        );
    }

    #[test]
    fn annulus_by_revolution_is_a_closed_tube() {
        let m = revolve(&[[0.02, 0.0], [0.03, 0.0], [0.03, 0.1], [0.02, 0.1]], 256);
        check_solid(&m, PI * (0.03f64.powi(2) - 0.02f64.powi(2)) * 0.1, 2e-4);
    }

    #[test]
    fn torus_arc_is_closed_and_has_pappus_volume() {
        let (major, minor) = (0.03, 0.005);
        let span = 2.0;
        let m = torus_arc([0.1, 0.0, 0.0], major, minor, -1.0, 1.0, 128, 64);
        // Pappus: area of the disc times the length of the arc its centre travels.
        check_solid(&m, PI * minor * minor * major * span, 2e-3);
    }

    #[test]
    fn boxes_are_closed_with_their_volume() {
        let h = [0.08, 0.105, 0.03];
        check_solid(&cuboid(h), 8.0 * h[0] * h[1] * h[2], 1e-12);
        let r = 0.004;
        let rounded = rounded_box([0.02; 3], r, 8);
        // Minkowski sum of the inner cube (side l) and a ball of radius r: core, face
        // slabs, quarter-cylinders along the 12 edges, and one ball from the 8 corners.
        let l = 0.04 - 2.0 * r;
        let exact = l.powi(3) + 6.0 * l * l * r + 3.0 * PI * r * r * l + 4.0 / 3.0 * PI * r.powi(3);
        check_solid(&rounded, exact, 1e-3);
    }

    #[test]
    fn quad_faces_plus_z() {
        let q = quad(0.5, 0.25);
        for t in &q.triangles {
            let [a, b, c] = t.map(|i| q.positions[i as usize]);
            let n = cross(
                std::array::from_fn(|k| b[k] - a[k]),
                std::array::from_fn(|k| c[k] - a[k]),
            );
            assert!(n[2] > 0.0 && n[0] == 0.0 && n[1] == 0.0);
        }
        assert!(!q.is_closed());
    }

    proptest! {
        // A fixed seed: every run (and CI) checks the same cases.
        #![proptest_config(proptest::test_runner::Config {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x005a_a9e5),
            failure_persistence: None,
            ..proptest::test_runner::Config::default()
        })]
        #[test]
        fn spheres_of_any_tessellation_are_closed_and_on_the_radius(
            r in 0.001f64..1.0, n_lat in 2usize..40, n_lon in 3usize..40,
        ) {
            let m = uv_sphere(r, n_lat, n_lon);
            prop_assert!(m.is_closed());
            prop_assert!(m.signed_volume() > 0.0);
            for p in &m.positions {
                prop_assert!((dot(*p, *p).sqrt() - r).abs() <= 4.0 * f64::EPSILON * r);
            }
        }

        #[test]
        fn rounded_boxes_of_any_shape_are_closed(
            hx in 0.005f64..0.2, hy in 0.005f64..0.2, hz in 0.005f64..0.2,
            frac in 0.0f64..=1.0, segments in 1usize..6,
        ) {
            let r = frac * hx.min(hy).min(hz);
            let m = rounded_box([hx, hy, hz], r, segments);
            prop_assert!(m.is_closed());
            prop_assert!(m.signed_volume() > 0.0);
            let bbox = m.bbox().unwrap();
            for (got, want) in bbox.half_extents().iter().zip([hx, hy, hz]) {
                prop_assert!((got - want).abs() < 1e-12);
            }
        }
    }
}
