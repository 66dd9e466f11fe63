//! The MuJoCo environment: one object (a YCB scan or a built-in shape) rendered
//! off-screen through EGL, seen by RGB-D cameras on a distant or surface agent
//! (ALGORITHM.md sections 2.1, 7.1, 7.2 and 8.4; MUJOCO.md).
//!
//! Invariant: this is the only crate that calls MuJoCo or GL, and all its `unsafe` is
//! here or in `mujoco-sys`. An environment is bound to the thread that created it (its
//! GL context is current there), so it is deliberately not `Send`; parallel runs create
//! one environment per worker thread.
#![allow(unsafe_code)]

mod chunks;
mod gl;
mod handlers;
mod scene;

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use cmp_messages::geometry::{quat_to_wxyz, Rot3, Transform, Vec3};
use cmp_messages::{Action, AgentState};
use environment::{AgentKind, CameraImage, Environment, ObjectPlacement, Observation};
use nalgebra::{Matrix3, UnitQuaternion};
use object_assets::ObjectAsset;
use thiserror::Error;

pub use chunks::CullingStats;
pub use environment::agent::AgentPose;
pub use environment::config::{
    DirectionalLight, EnvConfig, Lighting, ObjectSource, SensorSpec, DEFAULT_RENDER_CHUNK_M,
    RENDER_CHUNK_RANGE_M,
};
pub use gl::display_count as gl_display_count;

use crate::gl::GlContext;
use crate::scene::{Compiled, LoadedScene};

/// Errors from the MuJoCo environment.
#[derive(Debug, Error)]
pub enum EnvError {
    /// No headless OpenGL context could be created; the message names the packages.
    #[error("{0}")]
    Gl(String),
    /// MuJoCo could not compile a scene file.
    #[error("MuJoCo could not load scene {path}: {message}")]
    Scene {
        /// The MJCF file.
        path: PathBuf,
        /// MuJoCo's message.
        message: String,
    },
    /// A MuJoCo runtime error caught by the error guard.
    #[error("MuJoCo error: {0}")]
    MuJoCo(String),
    /// Importing or generating an object failed.
    #[error(transparent)]
    Asset(#[from] object_assets::AssetError),
    /// The placement names an object this environment does not have.
    #[error("unknown object '{name}'; known objects: {known}")]
    UnknownObject {
        /// The requested name.
        name: String,
        /// Some known names.
        known: String,
    },
    /// An action this agent kind does not have.
    #[error("the {agent:?} agent has no action {action}")]
    UnsupportedAction {
        /// The agent kind.
        agent: AgentKind,
        /// The action, formatted.
        action: String,
    },
    /// An action with unusable values.
    #[error("invalid action: {0}")]
    InvalidAction(String),
    /// A bad configuration value.
    #[error("invalid environment config: {key}: {message}")]
    Config {
        /// The offending key.
        key: String,
        /// What was expected.
        message: String,
    },
    /// Writing a scene file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A mesh or texture file named by an object asset cannot be read.
    #[error("object '{object}': cannot read its {what} {path}: {source}")]
    AssetFile {
        /// The object.
        object: String,
        /// `"mesh"` or `"texture"`.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// `step` was called before `reset`.
    #[error("no episode is running: call reset first")]
    NotReset,
}

/// The MuJoCo environment. Not `Send`: it owns a GL context current on its thread.
#[derive(Debug)]
pub struct MujocoEnv {
    // Field order matters: scenes are dropped (in Drop) while the GL context is current.
    scenes: VecDeque<(String, LoadedScene)>,
    assets: BTreeMap<String, ObjectAsset>,
    available: Vec<String>,
    config: EnvConfig,
    agent: AgentPose,
    placement: Option<ObjectPlacement>,
    gl: GlContext,
    _not_send: std::marker::PhantomData<*const ()>,
}

impl MujocoEnv {
    /// Creates the GL context and the object list. Objects are converted (YCB) or
    /// generated (built-in) into the cache when first placed.
    pub fn new(config: EnvConfig) -> Result<Self, EnvError> {
        config.validate()?;
        handlers::install();
        let available = config.objects.object_names()?;
        let gl = GlContext::new()?;
        Ok(Self {
            scenes: VecDeque::new(),
            assets: BTreeMap::new(),
            available,
            agent: AgentPose::at(config.agent_start_position_m.into()),
            config,
            placement: None,
            gl,
            _not_send: std::marker::PhantomData,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// For the current object's scene when its mesh is chunked
    /// ([`EnvConfig::render_chunk_m`]): the chunks drawn, offered and left out as facing
    /// away, summed over every camera rendered since the scene was loaded; `None`
    /// otherwise.
    pub fn culling_stats(&self) -> Option<CullingStats> {
        self.scenes.front().and_then(|(_, s)| s.culling_stats())
    }

    /// Which of the process's EGL displays ([`gl_display_count`]) this environment
    /// renders on. A thread's first environment takes the display with the fewest live
    /// threads, so environments on two threads render on two llvmpipe screens.
    pub fn gl_display(&self) -> usize {
        self.gl.display_index()
    }

    /// Adds an object from an already prepared asset (for example a test shape);
    /// it replaces any object of the same name.
    pub fn add_object(&mut self, asset: ObjectAsset) {
        let name = asset.name.clone();
        if self.scenes.iter().any(|(n, _)| *n == name) {
            // The stale scene frees GL objects: under our context and lock.
            let (stale, kept) = std::mem::take(&mut self.scenes)
                .into_iter()
                .partition::<VecDeque<_>, _>(|(n, _)| *n == name);
            self.scenes = kept;
            match self.gl.current() {
                Ok(_gl) => drop(stale),
                // Leaking is safer than freeing GL objects in the wrong context.
                Err(_) => std::mem::forget(stale),
            }
        }
        if !self.available.contains(&name) {
            self.available.push(name.clone());
        }
        self.assets.insert(name, asset);
    }

    /// The agent's pose.
    pub fn agent_pose(&self) -> AgentPose {
        self.agent
    }

    fn asset(&mut self, name: &str) -> Result<ObjectAsset, EnvError> {
        if let Some(asset) = self.assets.get(name) {
            return Ok(asset.clone());
        }
        if !self.available.iter().any(|n| n == name) {
            let known: Vec<&str> = self.available.iter().take(12).map(String::as_str).collect();
            return Err(EnvError::UnknownObject {
                name: name.into(),
                known: known.join(", "),
            });
        }
        let asset = self.config.object_asset(name)?;
        self.assets.insert(name.to_owned(), asset.clone());
        Ok(asset)
    }

    /// Makes the scene for `name` the front of the cache, compiling it if needed.
    fn activate(&mut self, name: &str) -> Result<(), EnvError> {
        if let Some(i) = self.scenes.iter().position(|(n, _)| n == name) {
            let entry = self.scenes.remove(i).expect("index is in range");
            self.scenes.push_front(entry);
            return Ok(());
        }
        let asset = self.asset(name)?;
        check_readable(&asset.name, "mesh", &asset.mesh_obj)?;
        if let Some(png) = &asset.texture_png {
            check_readable(&asset.name, "texture", png)?;
        }
        let dir = self.config.cache_dir.join("scenes");
        std::fs::create_dir_all(&dir).map_err(|source| EnvError::Io {
            path: dir.clone(),
            source,
        })?;
        let xml = scene::scene_xml(&self.config, &asset, None);
        let stem = format!("{}-{:016x}", sanitize(name), fnv1a(xml.as_bytes()));
        let path = dir.join(format!("{stem}.xml"));
        write_atomic(&path, xml.as_bytes())?;
        // Held until the end: loading uploads to GL, and evicting frees GL objects.
        let _gl = self.gl.current()?;
        let cameras = self.config.sensors.len();
        let loaded = match self.config.render_chunk_m {
            None => LoadedScene::load(&path, cameras)?,
            Some(cell) => {
                let whole = Compiled::load(&path)?;
                match self.load_chunked(&whole, &asset, &dir, &stem, cell) {
                    Ok(Some(scene)) => scene,
                    Ok(None) => LoadedScene::from_compiled(whole, &path, cameras)?,
                    Err(e) => {
                        tracing::warn!(
                            object = name,
                            error = %e,
                            "chunked rendering unavailable, rendering the mesh whole"
                        );
                        LoadedScene::from_compiled(whole, &path, cameras)?
                    }
                }
            }
        };
        while self.scenes.len() >= self.config.scene_cache_size {
            self.scenes.pop_back();
        }
        self.scenes.push_front((name.to_owned(), loaded));
        Ok(())
    }

    /// The chunked scene of `asset` (see the `chunks` module) from its whole-mesh
    /// model, in cells of at least `cell` metres (`EnvConfig::render_chunk_triangles`
    /// picks each mesh's), or `None` when its mesh is not worth splitting or is transparent (MuJoCo
    /// would sort and blend each chunk on its own).
    fn load_chunked(
        &self,
        whole: &Compiled,
        asset: &ObjectAsset,
        dir: &Path,
        stem: &str,
        cell: f64,
    ) -> Result<Option<LoadedScene>, EnvError> {
        let (Some(mesh), Some(pose)) = (whole.mesh(0), whole.geom_pose(0)) else {
            return Ok(None);
        };
        if whole.triangles() < chunks::MIN_TRIANGLES || asset.rgba[3] < 1.0 {
            return Ok(None);
        }
        let cell = environment::config::chunk_cell_m(
            cell,
            self.config.render_chunk_triangles,
            chunks::surface_area(&mesh),
            mesh.face.len(),
        );
        let parts = chunks::partition(&mesh, cell);
        let chunk_dir = dir.join(format!("{stem}-chunks-{cell}"));
        std::fs::create_dir_all(&chunk_dir).map_err(|source| EnvError::Io {
            path: chunk_dir.clone(),
            source,
        })?;
        // The XML names its mesh files by absolute path (a relative cache directory
        // would otherwise be resolved against the XML's own folder).
        let chunk_dir = std::fs::canonicalize(&chunk_dir).map_err(|source| EnvError::Io {
            path: chunk_dir.clone(),
            source,
        })?;
        let files = parts
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let file = chunk_dir.join(format!("chunk_{i}.msh"));
                chunks::write_msh(&file, &mesh, c).map(|()| file)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let xml = scene::scene_xml(&self.config, asset, Some(&files));
        let path = chunk_dir.join("scene.xml");
        write_atomic(&path, xml.as_bytes())?;
        let cameras = self.config.sensors.len();
        LoadedScene::load_chunked(&path, cameras, &mesh, pose, &parts).map(Some)
    }

    /// The current agent state (pose and sensors).
    fn current_agent_state(&self) -> AgentState {
        self.agent
            .state(&self.config.agent_id, &self.config.sensors)
    }

    /// Writes the poses, runs kinematics and renders every sensor.
    fn render(&mut self) -> Result<Observation, EnvError> {
        self.render_only(None)
    }

    /// The indices of the sensors named in `ids`, in sensor order.
    fn sensor_indices(&self, ids: &[&str]) -> Result<Vec<usize>, EnvError> {
        (self.config.sensor_indices(ids)).map_err(EnvError::InvalidAction)
    }

    /// Writes the poses, runs kinematics and renders the sensors at `indices` (all when
    /// `None`). The first rendered camera updates the scene, the others only the camera;
    /// either way an image does not depend on which other cameras were rendered
    /// (MUJOCO.md: `mjv_updateCamera` and a full `mjv_updateScene` give the same pixels).
    fn render_only(&mut self, indices: Option<&[usize]>) -> Result<Observation, EnvError> {
        let placement = self.placement.as_ref().ok_or(EnvError::NotReset)?;
        let object_position: [f64; 3] = placement.body_from_model.translation.vector.into();
        let object_quat = quat_to_wxyz(&placement.body_from_model.rotation);
        let mount = self.agent.body_from_mount();
        let mount_position: [f64; 3] = mount.translation.vector.into();
        let mount_quat = quat_to_wxyz(&mount.rotation);
        let _gl = self.gl.current()?;
        let agent = self.current_agent_state();
        let (_, scene) = self.scenes.front_mut().ok_or(EnvError::NotReset)?;
        scene.set_object_pose(object_position, object_quat);
        scene.set_agent_mount_pose(mount_position, mount_quat);
        scene.forward()?;
        let (znear, zfar) = scene.clip_planes_m();
        let mut images = Vec::with_capacity(self.config.sensors.len());
        for (index, sensor) in self.config.sensors.iter().enumerate() {
            if indices.is_some_and(|wanted| !wanted.contains(&index)) {
                continue;
            }
            let (w, h) = (sensor.width, sensor.height);
            let mut raw_rgb = vec![0u8; 3 * w * h];
            let mut raw_depth = vec![0f32; w * h];
            scene.render(
                index,
                sensor,
                images.is_empty(),
                &mut raw_rgb,
                &mut raw_depth,
            )?;
            let (position, matrix) = scene.camera_pose(index);
            let rotation = Rot3::from_matrix_unchecked(Matrix3::from_row_slice(&matrix));
            let body_from_camera = Transform::from_parts(
                nalgebra::Translation3::from(Vec3::from(position)),
                UnitQuaternion::from_rotation_matrix(&rotation),
            );
            images.push(flip_and_linearise(
                sensor,
                &raw_rgb,
                &raw_depth,
                znear,
                zfar,
                body_from_camera,
            ));
        }
        Ok(Observation { images, agent })
    }
}

/// Flips MuJoCo's bottom-first rows to top-first and turns the [0, 1] depth buffer into
/// metric planar z: `z = n f / (f - d (f - n))` (MUJOCO.md section 5).
fn flip_and_linearise(
    sensor: &SensorSpec,
    raw_rgb: &[u8],
    raw_depth: &[f32],
    znear: f64,
    zfar: f64,
    body_from_camera: Transform,
) -> CameraImage {
    let (w, h) = (sensor.width, sensor.height);
    let mut rgb = vec![0u8; 3 * w * h];
    let mut depth_m = vec![0f32; w * h];
    for row in 0..h {
        let src = h - 1 - row;
        rgb[3 * w * row..3 * w * (row + 1)]
            .copy_from_slice(&raw_rgb[3 * w * src..3 * w * (src + 1)]);
        for col in 0..w {
            let d = f64::from(raw_depth[w * src + col]);
            let z = if d >= 1.0 {
                zfar
            } else {
                znear * zfar / (zfar - d * (zfar - znear))
            };
            depth_m[w * row + col] = z as f32;
        }
    }
    CameraImage {
        sensor_id: sensor.id.clone(),
        width: w,
        height: h,
        tan_half_fov: sensor.tan_half_fov,
        rgb,
        depth_m,
        body_from_camera,
    }
}

/// The MuJoCo backend: makes a [`MujocoEnv`] (a GL context of its own) per call.
#[derive(Debug, Clone, Copy, Default)]
pub struct MujocoBackend;

impl environment::Backend for MujocoBackend {
    fn name(&self) -> &'static str {
        "mujoco"
    }

    fn make(
        &self,
        config: &EnvConfig,
    ) -> Result<environment::DynEnvironment, environment::BackendError> {
        let env =
            MujocoEnv::new(config.clone()).map_err(|e| environment::BackendError(e.into()))?;
        Ok(Box::new(environment::Boxed(env)))
    }
}

impl Environment for MujocoEnv {
    type Error = EnvError;

    fn object_names(&self) -> Vec<String> {
        self.available.clone()
    }

    fn reset(&mut self, placement: &ObjectPlacement) -> Result<Observation, EnvError> {
        self.activate(&placement.object)?;
        self.placement = Some(placement.clone());
        self.agent = AgentPose::at(self.config.agent_start_position_m.into());
        self.render()
    }

    fn step(&mut self, actions: &[Action]) -> Result<Observation, EnvError> {
        self.apply(actions)?;
        self.render()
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
        self.current_agent_state()
    }
}

impl MujocoEnv {
    /// Applies `actions` in order to the agent (no rendering).
    fn apply(&mut self, actions: &[Action]) -> Result<(), EnvError> {
        if self.placement.is_none() {
            return Err(EnvError::NotReset);
        }
        let (kind, agent_id) = (self.config.agent, &self.config.agent_id);
        Ok(self.agent.apply_all(kind, agent_id, actions)?)
    }
}

impl Drop for MujocoEnv {
    fn drop(&mut self) {
        // Scenes free GL objects: make our context current first (MUJOCO.md section 3).
        if let Ok(_gl) = self.gl.current() {
            self.scenes.clear();
        } else {
            // Leaking is safer than freeing GL objects in the wrong context.
            std::mem::forget(std::mem::take(&mut self.scenes));
        }
    }
}

/// MuJoCo's load errors do not always name the file (a missing texture is reported by
/// texture id only), so check the asset's files first.
fn check_readable(object: &str, what: &'static str, path: &Path) -> Result<(), EnvError> {
    std::fs::File::open(path)
        .map(drop)
        .map_err(|source| EnvError::AssetFile {
            object: object.into(),
            what,
            path: path.to_owned(),
            source,
        })
}

fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Writes `path` through a temporary file unique to this process and call, so that
/// environments on several threads (or processes) writing the same scene never collide.
/// A file that already holds exactly `bytes` is left as it is: an object's scene and
/// chunk files are the same at every load, and writing and syncing its hundreds of chunk
/// files again took longer than the load itself. (Anything else there, a cut-off or
/// stale file, is replaced.)
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), EnvError> {
    if std::fs::read(path).is_ok_and(|held| held == bytes) {
        return Ok(());
    }
    safe_write::write_atomic(path, bytes).map_err(|source| EnvError::Io {
        path: path.to_owned(),
        source,
    })
}

impl From<environment::agent::ActionError> for EnvError {
    fn from(e: environment::agent::ActionError) -> Self {
        match e {
            environment::agent::ActionError::Unsupported { agent, action } => {
                Self::UnsupportedAction { agent, action }
            }
            environment::agent::ActionError::Invalid(message) => Self::InvalidAction(message),
        }
    }
}

impl From<environment::config::ConfigError> for EnvError {
    fn from(e: environment::config::ConfigError) -> Self {
        Self::Config {
            key: e.key,
            message: e.message,
        }
    }
}

/// The default cache directory: `$TBS_CACHE_DIR`, else `target/tbs-assets` in the
/// workspace this crate was built from.
pub fn default_cache_dir() -> PathBuf {
    std::env::var_os("TBS_CACHE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/tbs-assets"))
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::MetadataExt;

    #[test]
    fn a_file_holding_the_bytes_already_is_not_written_again_and_any_other_is() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("chunk_0.msh");
        let inode = || std::fs::metadata(&path).unwrap().ino();
        super::write_atomic(&path, b"mesh").unwrap();
        let first = inode();
        super::write_atomic(&path, b"mesh").unwrap();
        assert_eq!(inode(), first, "the same bytes were written again");
        // A cut-off file (and so any other content) is replaced through a new file.
        std::fs::write(&path, b"me").unwrap();
        super::write_atomic(&path, b"mesh").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"mesh");
        assert_ne!(inode(), first);
    }
}
