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

use crate::scene::{Hit, Scene};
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
    let dir =
        |row: usize, col: usize| model_from_camera.rotation * image.point_in_camera(row, col, 1.0);
    let (near, far) = view.clip_m;
    let hits: Vec<Option<Hit>> = (0..w * h)
        .map(|i| view.scene.cast(&origin, &dir(i / w, i % w), near, far))
        .collect();
    let shade = Shading::new(view, &model_from_camera);
    for (i, hit) in hits.iter().enumerate() {
        let Some(hit) = hit else { continue };
        let (row, col) = (i / w, i % w);
        depth_m[i] = hit.t as f32;
        let lit = shade.lit(view.scene, hit.triangle);
        let texel = match &view.scene.texture {
            Some(texture) if view.scene.textured() => {
                let uv = view
                    .scene
                    .uv_on_plane(hit.triangle, &origin, &dir(row, col));
                let lod = quad_lod(
                    view.scene,
                    hit.triangle,
                    &origin,
                    &dir,
                    (row, col),
                    texture.size(),
                );
                uv.map(|[u, v]| texture.sample(u, 1.0 - v, lod).map(|c| c / 255.0))
                    .unwrap_or([1.0; 3])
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

/// The texture's level of detail at pixel `(row, col)` on triangle `i`, as OpenGL picks
/// it once per 2x2 pixel quad: from the differences of the texture coordinates (in
/// texels of level 0) across the quad, on the triangle's plane, `0.5 log2(rho^2)` with
/// `rho^2` the larger squared length of the two differences.
fn quad_lod(
    scene: &Scene,
    i: u32,
    origin: &Vec3,
    dir: &impl Fn(usize, usize) -> Vec3,
    (row, col): (usize, usize),
    (tw, th): (usize, usize),
) -> f64 {
    let (r0, c0) = (row & !1, col & !1);
    let uv = |r: usize, c: usize| scene.uv_on_plane(i, origin, &dir(r, c));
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
