//! One object ready to be ray cast: its triangles in the model frame (the cached
//! `model.obj`, as MuJoCo renders it), a bounding-volume hierarchy over them, each
//! triangle's face normal (MuJoCo shades our normal-less meshes flat), the texture's
//! mip chain, and the material colour.

use std::path::Path;

use cmp_messages::Vec3;
use object_assets::mesh::Mesh;
use object_assets::ObjectAsset;
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::Point;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy};
use parry3d_f64::query::Ray;

use crate::texture::MipChain;
use crate::EnvError;

/// A ray's nearest front-facing hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// The triangle.
    pub triangle: u32,
    /// The ray parameter: with a direction of camera z = -1, the planar depth (m).
    pub t: f64,
    /// The hit's barycentric weights of the triangle's second and third corners.
    pub barycentric: [f64; 2],
}

/// An object's geometry and appearance.
#[derive(Debug)]
pub struct Scene {
    /// Each triangle's corners, model frame.
    corners: Vec<[Vec3; 3]>,
    /// Each triangle's unit face normal (counter-clockwise from outside), model frame.
    normals: Vec<Vec3>,
    /// Each triangle's corner texture coordinates (u, v), when textured.
    uvs: Option<Vec<[[f64; 2]; 3]>>,
    bvh: Bvh,
    /// The texture's mip chain, when textured.
    pub texture: Option<MipChain>,
    /// The material colour (MuJoCo's `rgba`, alpha unused).
    pub rgb: [f64; 3],
}

impl Scene {
    /// Loads `asset`'s mesh and texture (the files env-mujoco gives MuJoCo).
    pub fn load(asset: &ObjectAsset) -> Result<Self, EnvError> {
        let mesh = Mesh::read_obj(&asset.mesh_obj)?;
        let texture = match &asset.texture_png {
            Some(path) if mesh.has_uvs() => Some(load_texture(path)?),
            _ => None,
        };
        let rgb = [0, 1, 2].map(|i| f64::from(asset.rgba[i]));
        Ok(Self::from_mesh(&mesh, texture, rgb))
    }

    /// The scene of `mesh` (positions as MuJoCo reads them: single precision).
    pub fn from_mesh(mesh: &Mesh, texture: Option<MipChain>, rgb: [f64; 3]) -> Self {
        let f32_point =
            |p: [f64; 3]| Vec3::new(p[0] as f32 as f64, p[1] as f32 as f64, p[2] as f32 as f64);
        let corners: Vec<[Vec3; 3]> = (mesh.triangles.iter())
            .map(|t| t.map(|i| f32_point(mesh.positions[i as usize])))
            .collect();
        let normals = (corners.iter())
            .map(|[a, b, c]| {
                let n = (b - a).cross(&(c - a));
                let norm = n.norm();
                if norm > 0.0 {
                    n / norm
                } else {
                    // MuJoCo's normal of a degenerate face; it covers no pixel.
                    Vec3::z()
                }
            })
            .collect();
        let uvs = (mesh.has_uvs() && texture.is_some()).then(|| {
            (mesh.triangles.iter())
                .map(|t| {
                    t.map(|i| {
                        let [u, v] = mesh.uvs[i as usize];
                        [u as f32 as f64, v as f32 as f64]
                    })
                })
                .collect()
        });
        let leaves: Vec<Aabb> = (corners.iter())
            .map(|c| {
                let points: Vec<Point<f64>> = c.iter().map(|p| Point::from(*p)).collect();
                Aabb::from_points(points)
            })
            .collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves);
        Self {
            corners,
            normals,
            uvs,
            bvh,
            texture,
            rgb,
        }
    }

    /// The nearest front-facing triangle along `origin + t dir` with `near <= t <= far`
    /// (OpenGL's culling of back faces and its near and far planes).
    pub fn cast(&self, origin: &Vec3, dir: &Vec3, near: f64, far: f64) -> Option<Hit> {
        let ray = Ray::new(Point::from(*origin), *dir);
        let (triangle, t) = self.bvh.cast_ray(&ray, far, |i, best| {
            let t = front_hit(&self.corners[i as usize], origin, dir)?;
            (t >= near && t <= best).then_some(t)
        })?;
        let barycentric = self.barycentric(triangle, origin, dir);
        Some(Hit {
            triangle,
            t,
            barycentric,
        })
    }

    /// The bounding-volume hierarchy over the triangles (leaf `i` is triangle `i`).
    pub(crate) fn bvh(&self) -> &Bvh {
        &self.bvh
    }

    /// Triangle `i`'s corners, model frame.
    pub(crate) fn corners(&self, i: u32) -> &[Vec3; 3] {
        &self.corners[i as usize]
    }

    /// Triangle `i`'s unit normal, model frame.
    pub fn normal(&self, i: u32) -> Vec3 {
        self.normals[i as usize]
    }

    /// The texture coordinates where the ray meets triangle `i`'s plane (inside the
    /// triangle or not, as a GPU extrapolates a triangle's attributes to the pixels of
    /// its 2x2 quads), or `None` for an untextured scene or a ray parallel to the plane.
    pub fn uv_on_plane(&self, i: u32, origin: &Vec3, dir: &Vec3) -> Option<[f64; 2]> {
        self.uvs.as_ref()?;
        let [a, b, c] = &self.corners[i as usize];
        let det = (b - a).dot(&dir.cross(&(c - a)));
        (det.abs() >= f64::MIN_POSITIVE).then(|| self.uv_at(i, self.barycentric(i, origin, dir)))
    }

    /// The barycentric weights of triangle `i`'s second and third corners where the ray
    /// meets its plane (the arithmetic of `front_hit`; not finite for a ray parallel to
    /// it).
    fn barycentric(&self, i: u32, origin: &Vec3, dir: &Vec3) -> [f64; 2] {
        let [a, b, c] = &self.corners[i as usize];
        let (e1, e2) = (b - a, c - a);
        let p = dir.cross(&e2);
        let det = e1.dot(&p);
        let s = origin - a;
        let q = s.cross(&e1);
        [s.dot(&p) / det, dir.dot(&q) / det]
    }

    /// The texture coordinates at barycentric weights `[b1, b2]` of triangle `i` (0 for
    /// an untextured scene).
    pub fn uv_at(&self, i: u32, [b1, b2]: [f64; 2]) -> [f64; 2] {
        let Some(uvs) = &self.uvs else {
            return [0.0; 2];
        };
        let [t0, t1, t2] = uvs[i as usize];
        let b0 = 1.0 - b1 - b2;
        [0, 1].map(|k| b0 * t0[k] + b1 * t1[k] + b2 * t2[k])
    }

    /// Whether the scene has a texture to sample.
    pub fn textured(&self) -> bool {
        self.uvs.is_some()
    }
}

/// The ray parameter of a hit on the front face (counter-clockwise seen from the ray's
/// origin) of the triangle `[a, b, c]` (Moller-Trumbore, double precision).
pub(crate) fn front_hit([a, b, c]: &[Vec3; 3], origin: &Vec3, dir: &Vec3) -> Option<f64> {
    let (e1, e2) = (b - a, c - a);
    let p = dir.cross(&e2);
    let det = e1.dot(&p);
    // det = -dir . (e1 x e2): positive for a face turned towards the ray.
    if det <= 0.0 {
        return None;
    }
    let s = origin - a;
    let u = s.dot(&p);
    if u < 0.0 || u > det {
        return None;
    }
    let q = s.cross(&e1);
    let v = dir.dot(&q);
    if v < 0.0 || u + v > det {
        return None;
    }
    Some(e2.dot(&q) / det)
}

/// The parts of the Moller-Trumbore test of one triangle that depend on the ray's
/// origin only, for many rays from one camera centre (the same arithmetic, so the same
/// result as `front_hit`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct FromOrigin {
    e1: Vec3,
    e2: Vec3,
    s: Vec3,
    q: Vec3,
    e2_q: f64,
}

impl FromOrigin {
    pub(crate) fn new([a, b, c]: &[Vec3; 3], origin: &Vec3) -> Self {
        let (e1, e2) = (b - a, c - a);
        let s = origin - a;
        let q = s.cross(&e1);
        Self {
            e1,
            e2,
            s,
            q,
            e2_q: e2.dot(&q),
        }
    }

    /// The ray parameter of a front-face hit along `dir` and its barycentric weights
    /// (as `Scene::cast` gives them).
    #[inline]
    pub(crate) fn front_hit(&self, dir: &Vec3) -> Option<(f64, [f64; 2])> {
        let p = dir.cross(&self.e2);
        let det = self.e1.dot(&p);
        // det = -dir . (e1 x e2): positive for a face turned towards the ray.
        if det <= 0.0 {
            return None;
        }
        let u = self.s.dot(&p);
        if u < 0.0 || u > det {
            return None;
        }
        let v = dir.dot(&self.q);
        if v < 0.0 || u + v > det {
            return None;
        }
        Some((self.e2_q / det, [u / det, v / det]))
    }
}

fn load_texture(path: &Path) -> Result<MipChain, EnvError> {
    let image = image::open(path).map_err(|e| EnvError::Texture {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    Ok(MipChain::new(image.to_rgb8()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> Mesh {
        // Two triangles of the square z = 0, |x|, |y| <= 0.5, facing +z.
        Mesh {
            positions: vec![
                [-0.5, -0.5, 0.0],
                [0.5, -0.5, 0.0],
                [0.5, 0.5, 0.0],
                [-0.5, 0.5, 0.0],
            ],
            uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn rays_hit_front_faces_only_between_the_planes() {
        let scene = Scene::from_mesh(&quad(), None, [1.0; 3]);
        let down = Vec3::new(0.0, 0.0, -1.0);
        let hit = scene
            .cast(&Vec3::new(0.1, 0.2, 0.3), &down, 0.005, 100.0)
            .unwrap();
        assert!((hit.t - 0.3).abs() < 1e-12);
        assert_eq!(scene.normal(hit.triangle), Vec3::z());
        // From below the square faces away: culled.
        assert!(scene
            .cast(&Vec3::new(0.1, 0.2, -0.3), &-down, 0.005, 100.0)
            .is_none());
        // Nearer than the near plane, or beyond the far one: clipped.
        assert!(scene
            .cast(&Vec3::new(0.1, 0.2, 0.001), &down, 0.005, 100.0)
            .is_none());
        assert!(scene
            .cast(&Vec3::new(0.1, 0.2, 0.3), &down, 0.005, 0.2)
            .is_none());
        assert!(scene
            .cast(&Vec3::new(0.7, 0.2, 0.3), &down, 0.005, 100.0)
            .is_none());
    }
}
