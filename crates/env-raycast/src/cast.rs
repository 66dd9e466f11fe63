//! The nearest hits of all pixel rays of one camera, triangle by triangle. Every ray of
//! a pinhole camera starts at the same point, so instead of one BVH descent per ray
//! (about 1.5 us each on a YCB mesh) the BVH is descended once with the camera's
//! frustum, and each front-facing triangle in it is tested against the rays of the
//! pixels its projection can cover. The hits are the same: the same per-ray triangle
//! test (`scene::front_hit`), the same ray directions, the same clip planes; where two
//! triangles meet a ray at exactly the same distance the lower triangle index wins.

use cmp_messages::Vec3;
use nalgebra::{Matrix3, UnitQuaternion};
use parry3d_f64::partitioning::BvhNode;

use crate::scene::{FromOrigin, Hit, Scene};

/// A pinhole camera in the model frame: where it is, how it is turned, its image size,
/// focal length (pixels) and clip planes.
#[derive(Debug, Clone, Copy)]
pub struct Pinhole {
    /// The camera centre, model frame.
    pub origin: Vec3,
    /// Camera axes in the model frame (camera looks along -z).
    pub rotation: UnitQuaternion<f64>,
    /// Image width and height, pixels.
    pub size: (usize, usize),
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Near and far clip planes, m.
    pub clip_m: (f64, f64),
}

/// Pixels of slack around a triangle's projected bounding box and the image's rays. A
/// ray that the double-precision triangle test accepts passes within about 1e-9 px of
/// the triangle's projection, so this is ample.
const MARGIN_PX: f64 = 0.01;

/// A triangle whose plane lies this far behind the camera centre (m) cannot be hit by a
/// ray with `t >= near`; closer ones are left to the per-ray test.
const BACK_FACE_SLACK_M: f64 = 1e-9;

impl Pinhole {
    /// The planes `n . (p - origin) >= d` (model frame) that bound the rays of the
    /// image (with `MARGIN_PX` of slack) between the clip planes.
    fn frustum(&self) -> [(Vec3, f64); 6] {
        let (w, h) = (self.size.0 as f64, self.size.1 as f64);
        let f = self.focal_px;
        let (x_min, x_max) = ((-0.5 * w - MARGIN_PX) / f, (0.5 * w + MARGIN_PX) / f);
        let (y_min, y_max) = ((-0.5 * h - MARGIN_PX) / f, (0.5 * h + MARGIN_PX) / f);
        let (near, far) = self.clip_m;
        // Camera frame: a point p with depth -p.z has x in [x_min, x_max] (-p.z), etc.
        let planes = [
            (Vec3::new(1.0, 0.0, x_min), 0.0),
            (Vec3::new(-1.0, 0.0, -x_max), 0.0),
            (Vec3::new(0.0, 1.0, y_min), 0.0),
            (Vec3::new(0.0, -1.0, -y_max), 0.0),
            (Vec3::new(0.0, 0.0, -1.0), near * (1.0 - 1e-9)),
            (Vec3::new(0.0, 0.0, 1.0), -far * (1.0 + 1e-9)),
        ];
        planes.map(|(n, d)| (self.rotation * n, d))
    }

    /// Whether some point of `node`'s box may lie inside `frustum`.
    fn may_see(&self, frustum: &[(Vec3, f64); 6], node: &BvhNode) -> bool {
        let (lo, hi) = (
            node.mins().coords - self.origin,
            node.maxs().coords - self.origin,
        );
        frustum.iter().all(|(n, d)| {
            // The box corner furthest along n.
            let corner = Vec3::new(
                if n.x >= 0.0 { hi.x } else { lo.x },
                if n.y >= 0.0 { hi.y } else { lo.y },
                if n.z >= 0.0 { hi.z } else { lo.z },
            );
            n.dot(&corner) >= *d
        })
    }

    /// The pixel `(column, row)` coordinates and depth of camera-frame point `c`.
    fn project(&self, c: &Vec3) -> (f64, f64, f64) {
        let (w, h) = self.size;
        let depth = -c.z;
        let col = c.x / depth * self.focal_px + 0.5 * w as f64 - 0.5;
        let row = -c.y / depth * self.focal_px + 0.5 * h as f64 - 0.5;
        (col, row, depth)
    }

    /// The pixels p with `lo - MARGIN_PX <= p <= hi + MARGIN_PX` of a row or column of
    /// `n` (start, end exclusive).
    fn span([lo, hi]: [f64; 2], n: usize) -> [usize; 2] {
        let start = (lo - MARGIN_PX).ceil().clamp(0.0, n as f64) as usize;
        let end = ((hi + MARGIN_PX).floor() + 1.0).clamp(0.0, n as f64) as usize;
        [start, end.max(start)]
    }

    /// The mesh's triangles per pixel of its bounding box's projection (not clipped to
    /// the image), or 0 when the box reaches before the near plane.
    fn triangles_per_pixel(&self, scene: &Scene, camera_from_model: &Matrix3<f64>) -> f64 {
        let corners = scene.bvh().root_aabb().vertices().map(|p| p.coords);
        match self.projected_box(camera_from_model, &corners) {
            Some(([c0, c1], [r0, r1])) => {
                f64::from(scene.bvh().leaf_count()) / ((c1 - c0) * (r1 - r0)).max(1.0)
            }
            None => 0.0,
        }
    }

    /// The bounding box (columns, rows; not clipped to the image) of the projections
    /// of model-frame `points`, or `None` when one lies before the near plane.
    fn projected_box(
        &self,
        camera_from_model: &Matrix3<f64>,
        points: &[Vec3],
    ) -> Option<([f64; 2], [f64; 2])> {
        let mut cols = [f64::INFINITY, f64::NEG_INFINITY];
        let mut rows = cols;
        for p in points {
            let (col, row, depth) = self.project(&(camera_from_model * (p - self.origin)));
            if depth < self.clip_m.0 {
                return None;
            }
            cols = [cols[0].min(col), cols[1].max(col)];
            rows = [rows[0].min(row), rows[1].max(row)];
        }
        Some((cols, rows))
    }

    /// The pixel rectangle (rows, cols; end exclusive) that triangle `corners`' rays
    /// can come from: the projection's bounding box with a margin, or the whole image
    /// when a corner lies before the near plane.
    fn pixel_box(
        &self,
        camera_from_model: &Matrix3<f64>,
        corners: &[Vec3; 3],
    ) -> ([usize; 2], [usize; 2]) {
        let (w, h) = self.size;
        match self.projected_box(camera_from_model, corners) {
            Some((cols, rows)) => (Self::span(rows, h), Self::span(cols, w)),
            None => ([0, h], [0, w]),
        }
    }
}

/// Above this many triangles per pixel of the mesh's projection one BVH descent per ray
/// is cheaper than one test per triangle (the view finder seeing a whole YCB mesh); both
/// give the same hits.
const PER_RAY_ABOVE_TRIANGLES_PER_PIXEL: f64 = 8.0;

/// The nearest front-facing hit of each pixel's ray (row-major), the ray of pixel `i`
/// being `origin + t dirs[i]` with `near <= t <= far`.
pub fn pixel_hits(scene: &Scene, camera: &Pinhole, dirs: &[Vec3]) -> Vec<Option<Hit>> {
    debug_assert_eq!(dirs.len(), camera.size.0 * camera.size.1);
    let (near, far) = camera.clip_m;
    let camera_from_model = camera.rotation.inverse().to_rotation_matrix().into_inner();
    if camera.triangles_per_pixel(scene, &camera_from_model) > PER_RAY_ABOVE_TRIANGLES_PER_PIXEL {
        return (dirs.iter())
            .map(|dir| scene.cast(&camera.origin, dir, near, far))
            .collect();
    }
    hits_by_triangle(scene, camera, dirs, &camera_from_model)
}

/// [`pixel_hits`] triangle by triangle, whatever the triangles' size.
fn hits_by_triangle(
    scene: &Scene,
    camera: &Pinhole,
    dirs: &[Vec3],
    camera_from_model: &Matrix3<f64>,
) -> Vec<Option<Hit>> {
    let (w, h) = camera.size;
    let (near, far) = camera.clip_m;
    let frustum = camera.frustum();
    let mut best: Vec<Option<Hit>> = vec![None; w * h];
    for triangle in scene.bvh().leaves(|node| camera.may_see(&frustum, node)) {
        let corners = scene.corners(triangle);
        let towards = (camera.origin - corners[0]).dot(&scene.normal(triangle));
        if towards < -BACK_FACE_SLACK_M {
            continue;
        }
        let (rows, cols) = camera.pixel_box(camera_from_model, corners);
        let test = FromOrigin::new(corners, &camera.origin);
        for row in rows[0]..rows[1] {
            for col in cols[0]..cols[1] {
                let i = row * w + col;
                let Some((t, barycentric)) = test.front_hit(&dirs[i]) else {
                    continue;
                };
                if t < near || t > far {
                    continue;
                }
                let better = match best[i] {
                    None => true,
                    Some(b) => t < b.t || (t == b.t && triangle < b.triangle),
                };
                if better {
                    best[i] = Some(Hit {
                        triangle,
                        t,
                        barycentric,
                    });
                }
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::geometry::{rot_x, rot_y};
    use object_assets::{builtin_mesh, builtin_object_names};

    /// The per-ray search and the per-triangle one give the same hits, for every
    /// built-in object seen from cameras far, near (triangles across the near plane) and
    /// tilted, with square and wide images.
    #[test]
    fn pixel_hits_equal_one_search_per_ray() {
        let mut compared = 0;
        for name in builtin_object_names() {
            let scene = Scene::from_mesh(&builtin_mesh(name).unwrap(), None, [1.0; 3]);
            for (k, distance) in [0.3, 0.06, 0.012].into_iter().enumerate() {
                let rotation = UnitQuaternion::from_rotation_matrix(
                    &(rot_y(0.7 * k as f64 - 0.4) * rot_x(0.3 - 0.25 * k as f64)),
                );
                let camera = Pinhole {
                    origin: rotation * Vec3::new(0.004, -0.003, distance),
                    rotation,
                    size: (48 + 16 * k, 40),
                    focal_px: 40.0 / (2.0 * (0.3 + 0.2 * k as f64)),
                    clip_m: (0.005, 100.0),
                };
                let (w, h) = camera.size;
                let dirs: Vec<Vec3> = (0..w * h)
                    .map(|i| {
                        let x = ((i % w) as f64 + 0.5 - 0.5 * w as f64) / camera.focal_px;
                        let y = -((i / w) as f64 + 0.5 - 0.5 * h as f64) / camera.focal_px;
                        rotation * Vec3::new(x, y, -1.0)
                    })
                    .collect();
                // Triangle by triangle even where the mesh is finer than the pixels (the
                // far camera), where pixel_hits itself would cast per ray.
                let inverse = rotation.inverse().to_rotation_matrix().into_inner();
                let fast = hits_by_triangle(&scene, &camera, &dirs, &inverse);
                let dispatched = pixel_hits(&scene, &camera, &dirs);
                assert_eq!(
                    fast.iter().map(|h| h.map(|h| h.t)).collect::<Vec<_>>(),
                    dispatched
                        .iter()
                        .map(|h| h.map(|h| h.t))
                        .collect::<Vec<_>>()
                );
                for (i, hit) in fast.iter().enumerate() {
                    let slow = scene.cast(&camera.origin, &dirs[i], 0.005, 100.0);
                    assert_eq!(
                        hit.map(|h| (h.t, h.barycentric)),
                        slow.map(|h| (h.t, h.barycentric)),
                        "{name} at {distance} m, pixel {i}"
                    );
                    compared += usize::from(hit.is_some());
                }
            }
        }
        assert!(compared > 10_000, "only {compared} hits compared");
    }
}
