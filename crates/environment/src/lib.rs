//! The environment seam: what an environment returns each step (RGB-D images with camera
//! poses, and the agent's proprioceptive state) and the [`Environment`] trait that the
//! orchestrator drives, and the on-object mask of an image ([`mask`], ALGORITHM.md 2.2),
//! which the sensor modules and the motor policies both read.
//!
//! Also the backend-neutral environment description ([`config::EnvConfig`], with the
//! sensor specs the model-cache key is made from) and the [`Backend`] trait, the
//! factory through which the orchestrator gets its environments.
//!
//! Invariant: no simulator types appear here. `env-mujoco` implements the trait and a
//! [`Backend`]; nothing else needs to know MuJoCo exists.

pub mod agent;
pub mod config;
pub mod mask;

use cmp_messages::geometry::{Transform, Vec3};
use cmp_messages::{Action, AgentState};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};

/// Which agent an episode uses (ALGORITHM.md 7.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentKind {
    /// Fixed position; yaws its body and pitches its sensor mount.
    Distant,
    /// Moves over the surface; its view finder sits 3 cm behind the patch.
    Surface,
}

/// One rendered camera image with the pose it was taken from.
///
/// Pixel `(row, col)` has row 0 at the **top** and col 0 at the left; flat index
/// `row * width + col`. Depth is the planar z-depth along the camera's -z axis, in metres;
/// pixels that hit nothing read the far-plane depth (always far beyond 1 m).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    /// Sensor id (`"patch"`, `"view_finder"`, `"patch_1"`, ...).
    pub sensor_id: String,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Tangent of half the vertical field of view (0.1 for the patch, 1.0 for the view
    /// finder). Square pixels: the horizontal tangent is this times width / height.
    pub tan_half_fov: f64,
    /// RGB, 3 bytes per pixel, row-major from the top row.
    pub rgb: Vec<u8>,
    /// Metric z-depth per pixel, row-major from the top row.
    pub depth_m: Vec<f32>,
    /// The camera pose: the camera looks along its -z, x right, y up.
    pub body_from_camera: Transform,
}

impl CameraImage {
    /// Focal length in pixels: `(height / 2) / tan_half_fov`.
    pub fn focal_px(&self) -> f64 {
        0.5 * self.height as f64 / self.tan_half_fov
    }

    /// The flat index of pixel `(row, col)`.
    pub fn index(&self, row: usize, col: usize) -> usize {
        row * self.width + col
    }

    /// The camera-frame point seen at pixel `(row, col)` with depth `depth_m`, using the
    /// exact pixel-centre pinhole mapping (ALGORITHM.md 2.1; not Monty's `linspace`).
    pub fn point_in_camera(&self, row: usize, col: usize, depth_m: f64) -> Vec3 {
        let f = self.focal_px();
        let x = (col as f64 + 0.5 - 0.5 * self.width as f64) / f;
        let y = -(row as f64 + 0.5 - 0.5 * self.height as f64) / f;
        Vec3::new(x * depth_m, y * depth_m, -depth_m)
    }

    /// The body-frame point seen at pixel `(row, col)` with its rendered depth.
    pub fn point_in_body(&self, row: usize, col: usize) -> Vec3 {
        let d = f64::from(self.depth_m[self.index(row, col)]);
        let p = self.point_in_camera(row, col, d);
        (self.body_from_camera * Point3::from(p)).coords
    }

    /// The RGB of pixel `(row, col)`.
    pub fn rgb_at(&self, row: usize, col: usize) -> [u8; 3] {
        let i = 3 * self.index(row, col);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

/// Everything an environment returns after a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// One image per sensor, in the agent's sensor order.
    pub images: Vec<CameraImage>,
    /// The agent's proprioceptive state after the step.
    pub agent: AgentState,
}

impl Observation {
    /// The image of the sensor named `sensor_id`.
    pub fn image(&self, sensor_id: &str) -> Option<&CameraImage> {
        self.images.iter().find(|i| i.sensor_id == sensor_id)
    }
}

/// Where and how the episode's single object is placed (ALGORITHM.md 8.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectPlacement {
    /// Object name as the environment's object set knows it.
    pub object: String,
    /// `body_from_model`: the object's rotation and position in B.
    pub body_from_model: Transform,
}

/// An environment the orchestrator can run episodes in.
pub trait Environment {
    /// The environment's error type.
    type Error: std::error::Error + Send + Sync + 'static;

    /// The objects this environment can place.
    fn object_names(&self) -> Vec<String>;

    /// Start an episode: place `placement`'s object (removing any other), put the agent
    /// at its start pose with the sensor mount level, and render.
    fn reset(&mut self, placement: &ObjectPlacement) -> Result<Observation, Self::Error>;

    /// Apply `actions` in order, then render once.
    fn step(&mut self, actions: &[Action]) -> Result<Observation, Self::Error>;

    /// Like [`Environment::step`], but render only the sensors named in `sensors` (in the
    /// agent's sensor order; unknown names are an error). A sensor left out costs nothing
    /// and can still be rendered at the same poses by [`Environment::render_sensor`].
    fn step_rendering(
        &mut self,
        actions: &[Action],
        sensors: &[&str],
    ) -> Result<Observation, Self::Error>;

    /// Render one sensor at the current poses without moving anything: the same image
    /// the last step would have returned for it.
    fn render_sensor(&mut self, sensor_id: &str) -> Result<CameraImage, Self::Error>;

    /// The agent's current proprioceptive state, without rendering.
    fn agent_state(&self) -> AgentState;
}

/// An error of any backend, boxed (the error of a [`DynEnvironment`]).
#[derive(Debug)]
pub struct BackendError(pub Box<dyn std::error::Error + Send + Sync>);

impl std::fmt::Display for BackendError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl std::error::Error for BackendError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.0.source()
    }
}

/// An environment of any backend, its errors boxed: what a [`Backend`] makes.
pub type DynEnvironment = Box<dyn Environment<Error = BackendError>>;

/// A maker of environments, one per backend (e.g. `env_mujoco::MujocoBackend`). The
/// orchestrator runs every episode on environments it makes, so the runner never names
/// a simulator; `xtask` or a test chooses the backend.
pub trait Backend: Send + Sync + std::fmt::Debug {
    /// The backend's name, e.g. `mujoco`.
    fn name(&self) -> &'static str;

    /// A new environment for `config`, on the calling thread (an environment need not
    /// be `Send`: each worker thread makes its own).
    fn make(&self, config: &config::EnvConfig) -> Result<DynEnvironment, BackendError>;
}

/// An environment whose errors are boxed into [`BackendError`], for a [`Backend`] to
/// return as a [`DynEnvironment`].
#[derive(Debug)]
pub struct Boxed<E>(pub E);

impl<E: Environment> Environment for Boxed<E> {
    type Error = BackendError;

    fn object_names(&self) -> Vec<String> {
        self.0.object_names()
    }

    fn reset(&mut self, placement: &ObjectPlacement) -> Result<Observation, Self::Error> {
        self.0.reset(placement).map_err(|e| BackendError(e.into()))
    }

    fn step(&mut self, actions: &[Action]) -> Result<Observation, Self::Error> {
        self.0.step(actions).map_err(|e| BackendError(e.into()))
    }

    fn step_rendering(
        &mut self,
        actions: &[Action],
        sensors: &[&str],
    ) -> Result<Observation, Self::Error> {
        self.0
            .step_rendering(actions, sensors)
            .map_err(|e| BackendError(e.into()))
    }

    fn render_sensor(&mut self, sensor_id: &str) -> Result<CameraImage, Self::Error> {
        self.0
            .render_sensor(sensor_id)
            .map_err(|e| BackendError(e.into()))
    }

    fn agent_state(&self) -> AgentState {
        self.0.agent_state()
    }
}

impl<E: Environment + ?Sized> Environment for Box<E> {
    type Error = E::Error;

    fn object_names(&self) -> Vec<String> {
        (**self).object_names()
    }

    fn reset(&mut self, placement: &ObjectPlacement) -> Result<Observation, Self::Error> {
        (**self).reset(placement)
    }

    fn step(&mut self, actions: &[Action]) -> Result<Observation, Self::Error> {
        (**self).step(actions)
    }

    fn step_rendering(
        &mut self,
        actions: &[Action],
        sensors: &[&str],
    ) -> Result<Observation, Self::Error> {
        (**self).step_rendering(actions, sensors)
    }

    fn render_sensor(&mut self, sensor_id: &str) -> Result<CameraImage, Self::Error> {
        (**self).render_sensor(sensor_id)
    }

    fn agent_state(&self) -> AgentState {
        (**self).agent_state()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_centres_are_symmetric_about_the_axis() {
        let image = CameraImage {
            sensor_id: "patch".into(),
            width: 64,
            height: 64,
            tan_half_fov: 0.1,
            rgb: vec![0; 64 * 64 * 3],
            depth_m: vec![0.2; 64 * 64],
            body_from_camera: Transform::identity(),
        };
        assert_eq!(image.focal_px(), 320.0);
        let top_left = image.point_in_camera(0, 0, 1.0);
        let bottom_right = image.point_in_camera(63, 63, 1.0);
        assert!((top_left + bottom_right - Vec3::new(0.0, 0.0, -2.0)).norm() < 1e-15);
        // The outer pixel edge lies exactly on the frustum: centre + half a pixel.
        assert!((top_left.x - (-0.1 + 0.5 / 320.0)).abs() < 1e-15);
        assert!((top_left.y - (0.1 - 0.5 / 320.0)).abs() < 1e-15);
        assert!(
            (image.point_in_body(32, 32) - Vec3::new(0.5 / 320.0 * 0.2, -0.5 / 320.0 * 0.2, -0.2))
                .norm()
                < 1e-7
        );
    }
}
