//! The backend-neutral description of an environment (ALGORITHM.md 7.1): the agent, its
//! cameras ([`SensorSpec`]), the clip planes, the lighting, where objects come from, and
//! the rendering options. Every backend builds its scenes from an [`EnvConfig`], and the
//! orchestrator's model-cache key is made from it, so nothing outside a backend names a
//! simulator type.

use std::path::PathBuf;

pub use object_assets::{ImportOptions, ObjectAsset, ObjectSource};
use serde::{Deserialize, Serialize};

use crate::AgentKind;

/// An environment config value out of range, naming the key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// The key, e.g. `sensors[0].max_depth_m`.
    pub key: String,
    /// What was expected.
    pub message: String,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "environment config key '{}': {}", self.key, self.message)
    }
}

impl std::error::Error for ConfigError {}

/// One camera on the agent's sensor mount.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Sensor id, e.g. `"patch"` or `"view_finder"`.
    pub id: String,
    /// Offset on the mount in the agent frame, metres.
    pub offset_m: [f64; 3],
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Tangent of half the vertical field of view (patch 0.1, view finder 1.0).
    pub tan_half_fov: f64,
    /// The largest depth (metres, along the view axis) whose pixels the sensor's user
    /// reads, e.g. the surface agent's clip (ALGORITHM.md 2.2), or `None` (all). With
    /// chunked meshes, geometry lying wholly farther than this plus a millimetre is not
    /// drawn, so a pixel whose nearest surface lies beyond it may show the background or
    /// a farther surface instead (never anything nearer than `max_depth_m`); every pixel
    /// nearer than `max_depth_m` is the same as without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_depth_m: Option<f64>,
}

impl SensorSpec {
    /// The 64x64 patch camera with `tan(half-fov) = 0.1` (ALGORITHM.md 2.1).
    pub fn patch(id: &str, offset_m: [f64; 3]) -> Self {
        Self {
            id: id.into(),
            offset_m,
            width: 64,
            height: 64,
            tan_half_fov: 0.1,
            max_depth_m: None,
        }
    }

    /// The 64x64, 90 degree view finder.
    pub fn view_finder(offset_m: [f64; 3]) -> Self {
        Self {
            id: "view_finder".into(),
            offset_m,
            width: 64,
            height: 64,
            tan_half_fov: 1.0,
            max_depth_m: None,
        }
    }

    /// The vertical field of view in degrees (MuJoCo's `fovy`).
    pub fn fovy_deg(&self) -> f64 {
        2.0 * self.tan_half_fov.atan().to_degrees()
    }
}

/// A directional light.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectionalLight {
    /// Position (only its direction matters for a directional light).
    pub position: [f64; 3],
    /// Direction the light shines along.
    pub direction: [f64; 3],
    /// Diffuse intensity.
    pub diffuse: f64,
    /// Specular intensity.
    pub specular: f64,
}

/// Scene lighting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lighting {
    /// Headlight ambient intensity (grey).
    pub headlight_ambient: f64,
    /// Headlight diffuse intensity (grey).
    pub headlight_diffuse: f64,
    /// An optional extra directional light.
    pub directional_light: Option<DirectionalLight>,
}

impl Default for Lighting {
    /// A headlight only, ambient 0.5 + diffuse 0.5: a surface facing the camera renders
    /// at its material colour, and the colour of a patch does not depend on where the
    /// object sits in the scene.
    fn default() -> Self {
        Self {
            headlight_ambient: 0.5,
            headlight_diffuse: 0.5,
            directional_light: None,
        }
    }
}

/// The scene and sensors of an environment, for any backend: the agent and its cameras,
/// the clip planes, the lighting, where objects come from, and the rendering options (a
/// backend ignores the options it has no use for).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// The agent kind.
    pub agent: AgentKind,
    /// The agent's id in actions.
    pub agent_id: String,
    /// Cameras on the mount, in observation order.
    pub sensors: Vec<SensorSpec>,
    /// Agent start position in B at every reset.
    pub agent_start_position_m: [f64; 3],
    /// Near clip plane, metres.
    pub znear_m: f64,
    /// Far clip plane, metres; background pixels read this depth.
    pub zfar_m: f64,
    /// Lighting.
    pub lighting: Lighting,
    /// Where objects come from.
    pub objects: ObjectSource,
    /// Where converted meshes, textures and scene files are written.
    pub cache_dir: PathBuf,
    /// Side of the square PNG textures made from YCB textures.
    pub texture_size: u32,
    /// How many compiled scenes (one per object) to keep loaded. Default 1: training
    /// and evaluation visit the objects one after another on each worker, and a MuJoCo
    /// scene holds tens of MiB (its model and GL context): with 8, the 77-object distant
    /// evaluation peaked at 1972 MiB against 687 with 1, in the same time.
    pub scene_cache_size: usize,
    /// Edge (m) of the grid cells by which object meshes are split into chunks for
    /// frustum culling (default [`DEFAULT_RENDER_CHUNK_M`]), or `None` to render each
    /// mesh whole. With [`Self::render_chunk_triangles`] it is the smallest edge. The
    /// images are the same either way, apart from rare exact depth ties and the pixels a
    /// sensor's [`SensorSpec::max_depth_m`] gives up; culling only saves time (see the
    /// `chunks` module).
    #[serde(default = "default_render_chunk_m")]
    pub render_chunk_m: Option<f64>,
    /// With chunked meshes, about how many triangles a chunk should hold (default
    /// [`DEFAULT_RENDER_CHUNK_TRIANGLES`]): each mesh gets the cell edge
    /// `sqrt(n x area / triangles)`, at least `render_chunk_m` (see
    /// [`chunk_cell_m`]). A camera's cost is a share per chunk offered and per chunk
    /// drawn besides one per triangle, so a fixed edge suits only one density: the YCB
    /// scans all have 16,384 triangles, over 60 cm^2 (a golf ball) to 1,200 cm^2 (the
    /// cracker box). `None`: every mesh gets `render_chunk_m`.
    #[serde(default = "default_render_chunk_triangles")]
    pub render_chunk_triangles: Option<u32>,
}

/// The default [`EnvConfig::render_chunk_m`]: cells of at least 1 cm.
pub const DEFAULT_RENDER_CHUNK_M: f64 = 0.01;

/// The default [`EnvConfig::render_chunk_triangles`].
pub const DEFAULT_RENDER_CHUNK_TRIANGLES: u32 = 256;

fn default_render_chunk_triangles() -> Option<u32> {
    Some(DEFAULT_RENDER_CHUNK_TRIANGLES)
}

/// The chunk cell edge (m) of a mesh of `triangles` triangles and surface `area_m2`:
/// `sqrt(n x area / triangles)` for `n` = [`EnvConfig::render_chunk_triangles`], at
/// least `min_cell_m` and within [`RENDER_CHUNK_RANGE_M`], rounded to 0.1 mm (cells name
/// their cache folders); `min_cell_m` itself without `n`, or for a mesh without area.
pub fn chunk_cell_m(min_cell_m: f64, n: Option<u32>, area_m2: f64, triangles: usize) -> f64 {
    let (_, hi) = RENDER_CHUNK_RANGE_M;
    let Some(n) = n.filter(|_| triangles > 0 && area_m2 > 0.0 && area_m2.is_finite()) else {
        return min_cell_m;
    };
    let edge = (f64::from(n) * area_m2 / triangles as f64).sqrt();
    // min/max, not clamp: clamp panics on bounds out of order or NaN.
    ((edge.min(hi).max(min_cell_m) * 1e4).round() / 1e4).max(min_cell_m)
}

fn default_render_chunk_m() -> Option<f64> {
    Some(DEFAULT_RENDER_CHUNK_M)
}

/// Accepted [`EnvConfig::render_chunk_m`]: below a few millimetres a scan would make
/// thousands of chunk meshes.
pub const RENDER_CHUNK_RANGE_M: (f64, f64) = (0.005, 1.0);

impl EnvConfig {
    /// The distant agent of ALGORITHM.md 7.1: at (0, 1.5, 0.2), patch and view finder
    /// both at the mount origin.
    pub fn distant(objects: ObjectSource, cache_dir: impl Into<PathBuf>) -> Self {
        Self {
            agent: AgentKind::Distant,
            agent_id: "agent_0".into(),
            sensors: vec![
                SensorSpec::patch("patch", [0.0; 3]),
                SensorSpec::view_finder([0.0; 3]),
            ],
            agent_start_position_m: [0.0, 1.5, 0.2],
            znear_m: 0.005,
            zfar_m: 100.0,
            lighting: Lighting::default(),
            objects,
            cache_dir: cache_dir.into(),
            texture_size: 1024,
            scene_cache_size: 1,
            render_chunk_m: default_render_chunk_m(),
            render_chunk_triangles: default_render_chunk_triangles(),
        }
    }

    /// The surface agent of ALGORITHM.md 7.1: at (0, 1.5, 0.1), view finder 3 cm behind
    /// the patch.
    pub fn surface(objects: ObjectSource, cache_dir: impl Into<PathBuf>) -> Self {
        Self {
            agent: AgentKind::Surface,
            sensors: vec![
                SensorSpec::patch("patch", [0.0; 3]),
                SensorSpec::view_finder([0.0, 0.0, 0.03]),
            ],
            agent_start_position_m: [0.0, 1.5, 0.1],
            ..Self::distant(objects, cache_dir)
        }
    }

    /// The size of the shared offscreen buffer: the largest sensor.
    pub fn offscreen_size(&self) -> (usize, usize) {
        let w = self.sensors.iter().map(|s| s.width).max().unwrap_or(1);
        let h = self.sensors.iter().map(|s| s.height).max().unwrap_or(1);
        (w, h)
    }

    /// Checks ranges; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, message: &str| {
            Err(ConfigError {
                key: key.into(),
                message: message.into(),
            })
        };
        if self.sensors.is_empty() {
            return bad("sensors", "at least one sensor is needed");
        }
        for (i, s) in self.sensors.iter().enumerate() {
            if s.width == 0 || s.height == 0 || s.width > 4096 || s.height > 4096 {
                return bad(
                    &format!("sensors[{i}].width/height"),
                    "expected 1..=4096 pixels",
                );
            }
            if !(s.tan_half_fov.is_finite() && s.tan_half_fov > 0.0 && s.tan_half_fov < 100.0) {
                return bad(
                    &format!("sensors[{i}].tan_half_fov"),
                    "expected a value in (0, 100)",
                );
            }
            if s.max_depth_m.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
                return bad(
                    &format!("sensors[{i}].max_depth_m"),
                    "expected a positive number of metres (or none)",
                );
            }
            if s.id.is_empty() || !s.id.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                return bad(
                    &format!("sensors[{i}].id"),
                    "expected a non-empty [A-Za-z0-9_] name",
                );
            }
        }
        if !(self.znear_m > 0.0 && self.znear_m < self.zfar_m && self.zfar_m.is_finite()) {
            return bad("znear_m/zfar_m", "expected 0 < znear_m < zfar_m < infinity");
        }
        if self.zfar_m <= 1.0 {
            return bad("zfar_m", "must exceed 1 m: depth >= 1 m means 'off object'");
        }
        if self.scene_cache_size == 0 {
            return bad("scene_cache_size", "expected at least 1");
        }
        if self.texture_size < 16 || self.texture_size > 8192 {
            return bad("texture_size", "expected 16..=8192");
        }
        if self.render_chunk_triangles == Some(0) {
            return bad(
                "render_chunk_triangles",
                "expected at least 1 (or none, for the fixed cell render_chunk_m)",
            );
        }
        if let Some(cell) = self.render_chunk_m {
            let (lo, hi) = RENDER_CHUNK_RANGE_M;
            if !(lo..=hi).contains(&cell) {
                return bad(
                    "render_chunk_m",
                    &format!("expected {lo} to {hi} m (or none, to render meshes whole)"),
                );
            }
        }
        Ok(())
    }
}

impl EnvConfig {
    /// The indices of the sensors named in `ids`, in sensor order, or a message naming
    /// the first unknown one and the agent's sensors.
    pub fn sensor_indices(&self, ids: &[&str]) -> Result<Vec<usize>, String> {
        let sensors = &self.sensors;
        if let Some(unknown) = ids.iter().find(|id| !sensors.iter().any(|s| s.id == **id)) {
            let known: Vec<&str> = sensors.iter().map(|s| s.id.as_str()).collect();
            return Err(format!(
                "no sensor '{unknown}' on this agent (it has: {})",
                known.join(", ")
            ));
        }
        Ok((0..sensors.len())
            .filter(|&i| ids.contains(&sensors[i].id.as_str()))
            .collect())
    }

    /// Object `name` from the configured source, imported into (or found in) the asset
    /// cache; no renderer is needed. Its `source_digest` identifies what it was made from.
    pub fn object_asset(&self, name: &str) -> Result<ObjectAsset, object_assets::AssetError> {
        let options = ImportOptions {
            texture_size: self.texture_size,
        };
        self.objects.asset(name, &self.cache_dir, &options)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensors_are_found_in_sensor_order_and_an_unknown_one_is_named() {
        let config = EnvConfig::distant(ObjectSource::Builtin, "cache");
        assert_eq!(
            config.sensor_indices(&["view_finder", "patch"]).unwrap(),
            vec![0, 1]
        );
        assert_eq!(config.sensor_indices(&["view_finder"]).unwrap(), vec![1]);
        let e = config.sensor_indices(&["patch", "eye"]).unwrap_err();
        assert_eq!(
            e,
            "no sensor 'eye' on this agent (it has: patch, view_finder)"
        );
    }

    #[test]
    fn a_bad_max_depth_is_named_in_the_error() {
        for bad in [0.0, -0.05, f64::NAN, f64::INFINITY] {
            let mut config = EnvConfig::surface(ObjectSource::Builtin, "unused");
            config.sensors[0].max_depth_m = Some(bad);
            let err = config.validate().unwrap_err().to_string();
            assert!(err.contains("sensors[0].max_depth_m"), "{bad}: {err}");
        }
        let mut config = EnvConfig::surface(ObjectSource::Builtin, "unused");
        config.sensors[0].max_depth_m = Some(0.05);
        config.validate().unwrap();
    }

    #[test]
    fn a_mesh_gets_cells_of_about_n_triangles_within_the_bounds() {
        // 16,384 triangles over 60 cm^2 (a golf ball) and 1,200 cm^2 (a cracker box).
        let n = Some(256);
        assert_eq!(chunk_cell_m(0.01, n, 0.0060, 16_384), 0.01);
        assert_eq!(chunk_cell_m(0.01, n, 0.1200, 16_384), 0.0433);
        // Without a rule, or without area or triangles: the smallest cell.
        assert_eq!(chunk_cell_m(0.01, None, 0.12, 16_384), 0.01);
        assert_eq!(chunk_cell_m(0.01, n, 0.0, 16_384), 0.01);
        assert_eq!(chunk_cell_m(0.01, n, f64::NAN, 16_384), 0.01);
        assert_eq!(chunk_cell_m(0.01, n, 0.12, 0), 0.01);
        // Never above the accepted range.
        assert_eq!(chunk_cell_m(0.01, n, 1e6, 1), RENDER_CHUNK_RANGE_M.1);
        // A smallest cell outside the range (not validated) is no panic.
        assert_eq!(chunk_cell_m(2.0, n, 0.12, 16_384), 2.0);
        let mut config = EnvConfig::surface(ObjectSource::Builtin, "unused");
        config.render_chunk_triangles = Some(0);
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains("render_chunk_triangles"), "{err}");
    }
}
