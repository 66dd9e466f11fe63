//! A second environment backend: the scenes of `env-mujoco` (one object through
//! `object-assets`, the distant and surface agents, the patch cameras and the view
//! finder of `EnvConfig`) rendered by ray casting in pure Rust, with no OpenGL, EGL or
//! MuJoCo. Geometry: one ray per pixel centre against a bounding-volume hierarchy of the
//! mesh (parry3d-f64's `Bvh`, with our own double-precision front-face test so that
//! culling and the clip planes are OpenGL's). Colour: MuJoCo 2.2's fixed-function
//! lighting and mip-mapped texture sampling as they act on our scenes (see `render`).
//! The agent's kinematics are `environment::agent`, the same code as env-mujoco's.
//!
//! Invariant: no `unsafe`; an environment is `Send + Sync` and its scenes are shared
//! read-only; the images of a step's sensors are rendered side by side (rayon).

mod cast;
mod render;
mod scene;
mod texture;

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;

use cmp_messages::geometry::Transform;
use cmp_messages::{Action, AgentState};
use environment::agent::{ActionError, AgentPose};
use environment::config::{EnvConfig, SensorSpec};
use environment::{CameraImage, Environment, ObjectPlacement, Observation};
use rayon::prelude::*;

pub use cast::{pixel_hits, Pinhole};
pub use render::{render, View};
pub use scene::{Hit, Scene};
pub use texture::MipChain;

/// Errors of the ray-cast environment.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// `step` or `render_sensor` before `reset`.
    #[error("the environment has no object yet: call reset first")]
    NotReset,
    /// An action this agent cannot take, or an unknown sensor.
    #[error("invalid action: {0}")]
    InvalidAction(String),
    /// An action the kinematics refuse.
    #[error(transparent)]
    Action(#[from] ActionError),
    /// The config is invalid.
    #[error("environment config: {0}")]
    Config(#[from] environment::config::ConfigError),
    /// An object's asset could not be made or read.
    #[error(transparent)]
    Asset(#[from] object_assets::AssetError),
    /// A texture could not be decoded.
    #[error("texture {path}: {message}")]
    Texture {
        /// The PNG.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The object is not in the environment's object set.
    #[error("unknown object '{object}'; this environment has: {known}")]
    UnknownObject {
        /// The name asked for.
        object: String,
        /// The names it has, comma-separated.
        known: String,
    },
}

/// The ray-cast backend (`backend = "raycast"`).
#[derive(Debug, Clone, Copy, Default)]
pub struct RaycastBackend;

impl environment::Backend for RaycastBackend {
    fn name(&self) -> &'static str {
        "raycast"
    }

    fn make(
        &self,
        config: &EnvConfig,
    ) -> Result<environment::DynEnvironment, environment::BackendError> {
        let env =
            RaycastEnv::new(config.clone()).map_err(|e| environment::BackendError(e.into()))?;
        Ok(Box::new(environment::Boxed(env)))
    }
}

/// The ray-cast environment.
#[derive(Debug)]
pub struct RaycastEnv {
    config: EnvConfig,
    available: Vec<String>,
    /// Loaded scenes, most recently used first (at most `scene_cache_size`).
    scenes: VecDeque<(String, Arc<Scene>)>,
    placement: Option<ObjectPlacement>,
    agent: AgentPose,
}

impl RaycastEnv {
    /// An environment for `config` (checked); objects are loaded when first placed.
    pub fn new(config: EnvConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let available = config.objects.object_names()?;
        let agent = AgentPose::at(config.agent_start_position_m.into());
        Ok(Self {
            config,
            available,
            scenes: VecDeque::new(),
            placement: None,
            agent,
        })
    }

    /// The scene of `object`, loaded (and cached) if needed.
    fn scene(&mut self, object: &str) -> Result<Arc<Scene>, EnvError> {
        if let Some(i) = self.scenes.iter().position(|(name, _)| name == object) {
            let entry = self.scenes.remove(i).expect("found");
            self.scenes.push_front(entry);
            return Ok(self.scenes[0].1.clone());
        }
        if !self.available.iter().any(|n| n == object) {
            return Err(EnvError::UnknownObject {
                object: object.to_owned(),
                known: self.available.join(", "),
            });
        }
        let scene = Arc::new(Scene::load(&self.config.object_asset(object)?)?);
        self.scenes.push_front((object.to_owned(), scene.clone()));
        self.scenes.truncate(self.config.scene_cache_size);
        Ok(scene)
    }

    fn apply(&mut self, actions: &[Action]) -> Result<(), EnvError> {
        if self.placement.is_none() {
            return Err(EnvError::NotReset);
        }
        let (kind, agent_id) = (self.config.agent, &self.config.agent_id);
        Ok(self.agent.apply_all(kind, agent_id, actions)?)
    }

    fn sensor_indices(&self, ids: &[&str]) -> Result<Vec<usize>, EnvError> {
        (self.config.sensor_indices(ids)).map_err(EnvError::InvalidAction)
    }

    fn render_only(&mut self, indices: Option<&[usize]>) -> Result<Observation, EnvError> {
        let placement = self.placement.as_ref().ok_or(EnvError::NotReset)?;
        let body_from_model = placement.body_from_model;
        let scene = self.scene(&placement.object.clone())?;
        let view = View {
            scene: &scene,
            body_from_model: &body_from_model,
            lighting: &self.config.lighting,
            clip_m: (self.config.znear_m, self.config.zfar_m),
        };
        let mount = self.agent.body_from_mount();
        let sensors: Vec<&SensorSpec> = (self.config.sensors.iter().enumerate())
            .filter(|(i, _)| indices.is_none_or(|wanted| wanted.contains(i)))
            .map(|(_, sensor)| sensor)
            .collect();
        let render_one = |sensor: &&SensorSpec| {
            let offset = nalgebra::Translation3::from(cmp_messages::Vec3::from(sensor.offset_m));
            render(
                &view,
                sensor,
                mount * Transform::from_parts(offset, Default::default()),
            )
        };
        // Side by side on the current rayon pool (each image is its own; same images in
        // the same order either way).
        let images: Vec<CameraImage> = if sensors.len() > 1 {
            sensors.par_iter().map(render_one).collect()
        } else {
            sensors.iter().map(render_one).collect()
        };
        Ok(Observation {
            images,
            agent: self.agent_state(),
        })
    }
}

impl Environment for RaycastEnv {
    type Error = EnvError;

    fn object_names(&self) -> Vec<String> {
        self.available.clone()
    }

    fn reset(&mut self, placement: &ObjectPlacement) -> Result<Observation, EnvError> {
        self.scene(&placement.object)?;
        self.placement = Some(placement.clone());
        self.agent = AgentPose::at(self.config.agent_start_position_m.into());
        self.render_only(None)
    }

    fn step(&mut self, actions: &[Action]) -> Result<Observation, EnvError> {
        self.apply(actions)?;
        self.render_only(None)
    }

    fn step_rendering(
        &mut self,
        actions: &[Action],
        sensors: &[&str],
    ) -> Result<Observation, EnvError> {
        let indices = self.sensor_indices(sensors)?;
        self.apply(actions)?;
        self.render_only(Some(&indices))
    }

    fn render_sensor(&mut self, sensor_id: &str) -> Result<CameraImage, EnvError> {
        let indices = self.sensor_indices(&[sensor_id])?;
        let mut obs = self.render_only(Some(&indices))?;
        Ok(obs.images.remove(0))
    }

    fn agent_state(&self) -> AgentState {
        self.agent
            .state(&self.config.agent_id, &self.config.sensors)
    }
}
