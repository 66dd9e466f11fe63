//! Analytic test patches: surfaces ray-cast into a 64x64 [`CameraImage`] through the exact
//! pixel-centre pinhole model of ALGORITHM.md 2.1 (the same model the environment uses),
//! storing planar z-depth, with a 1000 m far plane for misses.
//!
//! Shared by the integration tests and the benchmark; each uses a subset.
#![allow(dead_code)]

use cmp_messages::geometry::{transform, Rot3, Transform, Vec3};
use environment::CameraImage;
use nalgebra::{Matrix3, Point3};

/// Patch size and field of view of the standard patch sensor (ALGORITHM.md 2.1).
pub const PATCH_PX: usize = 64;
pub const PATCH_TAN_HALF_FOV: f64 = 0.1;
/// Depth written for rays that hit nothing (MuJoCo's far plane, always > 1 m).
pub const FAR_PLANE_M: f64 = 1000.0;

/// An analytic surface in the body frame.
#[derive(Debug, Clone, Copy)]
pub enum Surface {
    /// The plane through `point` with normal `normal`.
    Plane { point: Vec3, normal: Vec3 },
    /// A sphere.
    Sphere { centre: Vec3, radius: f64 },
    /// An infinite cylinder through `point` along the unit `axis`.
    Cylinder {
        point: Vec3,
        axis: Vec3,
        radius: f64,
    },
    /// The height field `z = c[0] x^2 + c[1] y^2 + c[2] x y` in the frame `frame`
    /// (columns x, y, z in B) at `origin`.
    Quadric {
        origin: Vec3,
        frame: Rot3,
        c: [f64; 3],
    },
}

/// A surface, its colour, and an optional half-space `(point, direction)`: hits with
/// `(p - point) . direction < 0` are ignored (cuts a plane in half).
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    pub surface: Surface,
    pub rgb: [u8; 3],
    pub keep: Option<(Vec3, Vec3)>,
}

impl Shape {
    pub fn new(surface: Surface) -> Self {
        Self {
            surface,
            rgb: [200, 100, 50],
            keep: None,
        }
    }

    pub fn with_rgb(self, rgb: [u8; 3]) -> Self {
        Self { rgb, ..self }
    }

    pub fn keep(self, point: Vec3, direction: Vec3) -> Self {
        Self {
            keep: Some((point, direction)),
            ..self
        }
    }

    /// The smallest ray parameter `t > 0` at which `origin + t dir` hits the kept part.
    fn hit(&self, origin: &Vec3, dir: &Vec3) -> Option<f64> {
        let roots = match self.surface {
            Surface::Plane { point, normal } => {
                let denom = normal.dot(dir);
                if denom == 0.0 {
                    vec![]
                } else {
                    vec![normal.dot(&(point - origin)) / denom]
                }
            }
            Surface::Sphere { centre, radius } => {
                let w = origin - centre;
                quadratic_roots(dir.dot(dir), 2.0 * dir.dot(&w), w.dot(&w) - radius * radius)
            }
            Surface::Cylinder {
                point,
                axis,
                radius,
            } => {
                let perp = |x: Vec3| x - axis * axis.dot(&x);
                let (w, d) = (perp(origin - point), perp(*dir));
                quadratic_roots(d.dot(&d), 2.0 * d.dot(&w), w.dot(&w) - radius * radius)
            }
            Surface::Quadric {
                origin: o,
                frame,
                c,
            } => {
                let o_local = frame.inverse() * (origin - o);
                let d_local = frame.inverse() * dir;
                let form = |x: &Vec3, y: &Vec3| {
                    c[0] * x.x * y.x + c[1] * x.y * y.y + 0.5 * c[2] * (x.x * y.y + x.y * y.x)
                };
                quadratic_roots(
                    form(&d_local, &d_local),
                    2.0 * form(&o_local, &d_local) - d_local.z,
                    form(&o_local, &o_local) - o_local.z,
                )
            }
        };
        roots
            .into_iter()
            .filter(|&t| t > 1e-9)
            .filter(|&t| match self.keep {
                Some((point, direction)) => (origin + dir * t - point).dot(&direction) >= 0.0,
                None => true,
            })
            .reduce(f64::min)
    }
}

/// The real roots of `a t^2 + b t + c`, in the numerically stable form.
fn quadratic_roots(a: f64, b: f64, c: f64) -> Vec<f64> {
    if a.abs() < 1e-300 {
        return if b == 0.0 { vec![] } else { vec![-c / b] };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return vec![];
    }
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    if q == 0.0 {
        return vec![0.0];
    }
    vec![q / a, c / q]
}

/// A rendered patch and, per pixel, which shape it shows (`None`: background).
pub struct Render {
    pub image: CameraImage,
    pub shape_index: Vec<Option<usize>>,
}

/// Ray-casts `shapes` from the camera at `body_from_camera`: for each pixel centre, the
/// ray `R (x, y, -1)`; the hit parameter is then the planar depth.
pub fn render(shapes: &[Shape], body_from_camera: Transform) -> Render {
    let n = PATCH_PX * PATCH_PX;
    let mut image = CameraImage {
        sensor_id: "patch".into(),
        width: PATCH_PX,
        height: PATCH_PX,
        tan_half_fov: PATCH_TAN_HALF_FOV,
        rgb: vec![0; 3 * n],
        depth_m: vec![FAR_PLANE_M as f32; n],
        body_from_camera,
    };
    let mut shape_index = vec![None; n];
    let origin = body_from_camera.translation.vector;
    for row in 0..PATCH_PX {
        for col in 0..PATCH_PX {
            let dir = body_from_camera.rotation * image.point_in_camera(row, col, 1.0);
            let nearest = shapes
                .iter()
                .enumerate()
                .filter_map(|(i, s)| s.hit(&origin, &dir).map(|t| (i, t)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((i, t)) = nearest {
                let index = image.index(row, col);
                image.depth_m[index] = t as f32;
                image.rgb[3 * index..3 * index + 3].copy_from_slice(&shapes[i].rgb);
                shape_index[index] = Some(i);
            }
        }
    }
    Render { image, shape_index }
}

/// A camera at `eye` looking at `target` (its -z towards the target), with `up` as close
/// to its +y as possible.
pub fn look_at(eye: Vec3, target: Vec3, up: Vec3) -> Transform {
    let z = (eye - target).normalize();
    let x = up.cross(&z).normalize();
    let y = z.cross(&x);
    transform(
        Rot3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])),
        eye,
    )
}

/// The body-frame point the centre pixel (32, 32) shows.
pub fn centre_point(image: &CameraImage) -> Vec3 {
    image.point_in_body(PATCH_PX / 2, PATCH_PX / 2)
}

/// The camera's backward axis z_C in B.
pub fn camera_backward(body_from_camera: &Transform) -> Vec3 {
    body_from_camera.rotation * Vec3::z()
}

/// The body-frame ray direction of the centre pixel (unit).
pub fn centre_ray(body_from_camera: &Transform, image_template: &CameraImage) -> Vec3 {
    (body_from_camera.rotation * image_template.point_in_camera(PATCH_PX / 2, PATCH_PX / 2, 1.0))
        .normalize()
}

/// A unit vector from spherical angles in degrees (polar from +z).
pub fn unit_from_deg(polar_deg: f64, azimuth_deg: f64) -> Vec3 {
    let (p, a) = (polar_deg.to_radians(), azimuth_deg.to_radians());
    Vec3::new(p.sin() * a.cos(), p.sin() * a.sin(), p.cos())
}

/// The standard scene's object position (ALGORITHM.md section 0).
pub fn object_centre() -> Vec3 {
    Vec3::new(0.0, 1.5, 0.0)
}

/// Applies a point transform.
pub fn apply(t: &Transform, p: Vec3) -> Vec3 {
    (t * Point3::from(p)).coords
}
