//! One camera image by ray casting: a ray through each pixel centre (the mapping of
//! `CameraImage::point_in_camera`), the nearest front-facing triangle within the clip
//! planes, and MuJoCo's colour for it. MuJoCo 2.2 lights with OpenGL's fixed-function
//! pipeline; for our scenes (flat normals, material specular and emission 0, no global
//! ambient beside the headlight) that is, per channel and clamped to [0, 1],
//! `rgb * (ha + hd max(0, n . z_cam) + ld max(0, -n . l))`, modulated by the trilinear
//! texture sample at (u, 1 - v), rounded to 8 bits. The background is black at the far
//! plane.

use cmp_messages::geometry::Transform;
use cmp_messages::Vec3;
use environment::config::{Lighting, SensorSpec};
use environment::CameraImage;

use crate::cast::{pixel_hits, Pinhole};
use crate::scene::Scene;
use crate::texture::fast_log2;

/// What a camera sees: the scene, where the object and the camera are, the lights and
/// the clip planes.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// The object.
    pub scene: &'a Scene,
    /// The object's pose in B.
    pub body_from_model: &'a Transform,
    /// The lights.
    pub lighting: &'a Lighting,
    /// Near and far clip planes, m.
    pub clip_m: (f64, f64),
}

/// Renders `sensor` at `body_from_camera`.
pub fn render(view: &View, sensor: &SensorSpec, body_from_camera: Transform) -> CameraImage {
    let (w, h) = (sensor.width, sensor.height);
    let mut image = CameraImage {
        sensor_id: sensor.id.clone(),
        width: w,
        height: h,
        tan_half_fov: sensor.tan_half_fov,
        rgb: Vec::new(),
        depth_m: Vec::new(),
        body_from_camera,
    };
    let (mut rgb, mut depth_m) = (vec![0; 3 * w * h], vec![view.clip_m.1 as f32; w * h]);
    let model_from_camera = view.body_from_model.inverse() * body_from_camera;
    let origin = model_from_camera.translation.vector;
    let dirs: Vec<Vec3> = (0..w * h)
        .map(|i| model_from_camera.rotation * image.point_in_camera(i / w, i % w, 1.0))
        .collect();
    let camera = Pinhole {
        origin,
        rotation: model_from_camera.rotation,
        size: (w, h),
        focal_px: image.focal_px(),
        clip_m: view.clip_m,
    };
    let hits = pixel_hits(view.scene, &camera, &dirs);
    let shade = Shading::new(view, &model_from_camera);
    // The ray of any pixel position, also those of a quad beyond the image's edge.
    let dir =
        |row: usize, col: usize| model_from_camera.rotation * image.point_in_camera(row, col, 1.0);
    // The level of detail of each 2x2 quad, for the triangle it was last computed for.
    let quads_per_row = w.div_ceil(2);
    let mut quad_lods: Vec<Option<(u32, f64)>> = vec![None; quads_per_row * h.div_ceil(2)];
    for (i, hit) in hits.iter().enumerate() {
        let Some(hit) = hit else { continue };
        let (row, col) = (i / w, i % w);
        depth_m[i] = hit.t as f32;
        let lit = shade.lit(view.scene, hit.triangle);
        let texel = match &view.scene.texture {
            Some(texture) if view.scene.textured() => {
                let [u, v] = view.scene.uv_at(hit.triangle, hit.barycentric);
                let quad = &mut quad_lods[(row / 2) * quads_per_row + col / 2];
                let lod = match *quad {
                    Some((triangle, lod)) if triangle == hit.triangle => lod,
                    _ => {
                        let triangle = hit.triangle;
                        // On the triangle's plane at pixel (r, c): from that pixel's hit
                        // if it is on this triangle (the same arithmetic), else computed.
                        let uv = |r: usize, c: usize| match hits.get(r * w + c) {
                            Some(Some(other)) if r < h && c < w && other.triangle == triangle => {
                                Some(view.scene.uv_at(triangle, other.barycentric))
                            }
                            _ => view.scene.uv_on_plane(triangle, &origin, &dir(r, c)),
                        };
                        let lod = quad_lod(uv, (row, col), texture.size());
                        *quad = Some((hit.triangle, lod));
                        lod
                    }
                };
                texture.sample(u, 1.0 - v, lod).map(|c| c / 255.0)
            }
            _ => [1.0; 3],
        };
        for k in 0..3 {
            rgb[3 * i + k] = (255.0 * lit[k] * texel[k]).round().clamp(0.0, 255.0) as u8;
        }
    }
    image.rgb = rgb;
    image.depth_m = depth_m;
    image
}

/// The lights in the model frame.
struct Shading {
    ambient: f64,
    headlight: (f64, Vec3),
    directional: Option<(f64, Vec3)>,
    rgb: [f64; 3],
}

impl Shading {
    fn new(view: &View, model_from_camera: &Transform) -> Self {
        let l = view.lighting;
        let directional = l.directional_light.as_ref().and_then(|light| {
            let d = Vec3::from(light.direction);
            let norm = d.norm();
            // GL_POSITION (-dir, 0): the light comes from -dir, in B.
            (norm > 0.0).then(|| {
                (
                    light.diffuse,
                    view.body_from_model.rotation.inverse() * (-d / norm),
                )
            })
        });
        Self {
            ambient: l.headlight_ambient,
            headlight: (l.headlight_diffuse, model_from_camera.rotation * Vec3::z()),
            directional,
            rgb: view.scene.rgb,
        }
    }

    /// The lit material colour of triangle `i`, per channel in [0, 1].
    fn lit(&self, scene: &Scene, i: u32) -> [f64; 3] {
        let n = scene.normal(i);
        let mut factor = self.ambient + self.headlight.0 * n.dot(&self.headlight.1).max(0.0);
        if let Some((diffuse, towards)) = self.directional {
            factor += diffuse * n.dot(&towards).max(0.0);
        }
        self.rgb.map(|c| (c * factor).clamp(0.0, 1.0))
    }
}

/// The texture's level of detail at pixel `(row, col)` on a triangle whose texture
/// coordinates at any pixel position `uv` gives, as OpenGL picks
/// it once per 2x2 pixel quad: from the differences of the texture coordinates (in
/// texels of level 0) across the quad, on the triangle's plane, `0.5 log2(rho^2)` with
/// `rho^2` the larger squared length of the two differences.
fn quad_lod(
    uv: impl Fn(usize, usize) -> Option<[f64; 2]>,
    (row, col): (usize, usize),
    (tw, th): (usize, usize),
) -> f64 {
    let (r0, c0) = (row & !1, col & !1);
    let (Some(a), Some(b), Some(c)) = (uv(r0, c0), uv(r0, c0 + 1), uv(r0 + 1, c0)) else {
        return 0.0;
    };
    let texels = |p: [f64; 2], q: [f64; 2]| {
        let (du, dv) = ((q[0] - p[0]) * tw as f64, (q[1] - p[1]) * th as f64);
        du * du + dv * dv
    };
    let rho2 = texels(a, b).max(texels(a, c));
    0.5 * fast_log2(rho2)
}
