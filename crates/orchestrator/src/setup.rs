//! What every part of a run shares: its paths, progress events and errors; the
//! environment of each phase (one pooled per worker thread, so results do not depend on
//! the number of workers); the experiment's objects, episodes and condition labels.

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use environment::config::{EnvConfig, ObjectSource, SensorSpec};
use environment::{AgentKind, Backend, DynEnvironment};
use thiserror::Error;

use crate::config::{resolve_rotations, ExperimentConfig, ObjectSourceKind};
use crate::episode::{EpisodeError, EpisodeSpec, VIEW_FINDER};
use crate::results::EpisodeResult;
use crate::seeds::{episode_seed, monty_random_rotation};

pub use crate::lock::checkpoint_dir;

impl RunPaths {
    /// The backend that renders the training episodes.
    pub fn training_backend(&self) -> &dyn Backend {
        self.train_backend
            .as_deref()
            .unwrap_or(self.backend.as_ref())
    }

    /// An error unless the backends are the ones `config`'s `[environment]` names (a
    /// model key names the training backend, so a mismatch would file models under the
    /// wrong key).
    pub fn check_backends(&self, config: &ExperimentConfig) -> Result<(), RunError> {
        let env = &config.environment;
        for (key, wanted, given) in [
            ("backend", env.backend.name(), self.backend.name()),
            (
                "train_backend",
                env.training().name(),
                self.training_backend().name(),
            ),
        ] {
            if wanted != given {
                return Err(RunError::Backend(format!(
                    "experiment '{}' has [environment] {key} = \"{wanted}\" but runs on the \
                     {given} backend",
                    config.name
                )));
            }
        }
        Ok(())
    }
}

/// Errors of a run.
#[derive(Debug, Error)]
pub enum RunError {
    /// An episode failed.
    #[error("{context}: {source}")]
    Episode {
        /// Which episode.
        context: String,
        /// The cause.
        source: EpisodeError,
    },
    /// The environment could not be created.
    #[error("environment: {0}")]
    Env(#[from] environment::BackendError),
    /// An object's asset could not be made from its source files.
    #[error("environment: {0}")]
    Asset(#[from] object_assets::AssetError),
    /// Reading or writing models failed.
    #[error(transparent)]
    Store(#[from] learning_module::StoreError),
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The config names objects the source does not have.
    #[error("objects not available from {source_name}: {missing}")]
    MissingObjects {
        /// The source.
        source_name: String,
        /// The missing names.
        missing: String,
    },
    /// The backends given do not match the config's.
    #[error("{0}")]
    Backend(String),
    /// What was asked for is not implemented for this kind of condition.
    #[error("{0}")]
    Unsupported(String),
    /// A condition asked for by name that the config does not have.
    #[error("experiment '{experiment}' has no condition '{name}' (its conditions: {known})")]
    UnknownCondition {
        /// The experiment.
        experiment: String,
        /// The name asked for.
        name: String,
        /// Its conditions' names, comma-separated.
        known: String,
    },
    /// A YCB experiment without a YCB directory.
    #[error("experiment '{0}' uses YCB objects: pass --ycb-dir DIR")]
    NoYcbDir(String),
    /// Another run holds the results folder or the model being trained.
    #[error(transparent)]
    Lock(#[from] crate::lock::LockError),
    /// Evaluation without training found objects with neither a model file nor
    /// checkpoints.
    #[error(
        "the models of {missing} are not trained yet (no model file {model}, no checkpoints \
         in {checkpoints}): run the training first (every training shard, or --stage train)",
        model = model.display(),
        checkpoints = checkpoints.display()
    )]
    NotTrained {
        /// The (first) model file.
        model: PathBuf,
        /// Its checkpoint folder.
        checkpoints: PathBuf,
        /// The objects, comma-separated.
        missing: String,
    },
    /// A bad shard, or a shard mixed with other runs in one results folder.
    #[error(transparent)]
    Shard(#[from] crate::shard::ShardError),
}

/// Where a run reads and writes, and the environment backend it runs on.
#[derive(Debug, Clone)]
pub struct RunPaths {
    /// The environment backend (e.g. `env_mujoco::MujocoBackend`), chosen by the caller.
    pub backend: Arc<dyn Backend>,
    /// The backend of the training episodes, when it is not `backend` (the config's
    /// `[environment] train_backend`).
    pub train_backend: Option<Arc<dyn Backend>>,
    /// YCB directory (for `source = "ycb"`).
    pub ycb_dir: Option<PathBuf>,
    /// Converted assets.
    pub cache_dir: PathBuf,
    /// Trained model files.
    pub models_dir: PathBuf,
    /// Results of this run.
    pub out_dir: PathBuf,
    /// Write the run's observations as a stream (STREAM.md) to this file; training is
    /// then re-run even if cached models exist, so that its States can be recorded.
    pub record: Option<PathBuf>,
}

/// Progress events for a front end.
#[derive(Debug, Clone)]
pub enum Progress {
    /// Training starts: objects to train.
    TrainingStarted {
        /// Objects.
        objects: usize,
        /// Of these, objects whose models a killed run already finished (loaded from
        /// their checkpoints, not trained again).
        done: usize,
    },
    /// One object's model is finished.
    ObjectTrained,
    /// Models were loaded from the cache.
    ModelsCached {
        /// The model file.
        path: PathBuf,
    },
    /// A condition starts: episodes to run, already finished.
    ConditionStarted {
        /// Condition name.
        name: String,
        /// Episodes in total.
        episodes: usize,
        /// Episodes already in the results file.
        done: usize,
    },
    /// One episode finished.
    EpisodeFinished(Box<EpisodeResult>),
}

pub(crate) fn file_err(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::File {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

pub(crate) fn env_config(
    config: &ExperimentConfig,
    agent: AgentKind,
    paths: &RunPaths,
) -> Result<EnvConfig, RunError> {
    let source = match config.objects.source {
        ObjectSourceKind::Builtin => ObjectSource::Builtin,
        ObjectSourceKind::Ycb => ObjectSource::Ycb {
            dir: paths
                .ycb_dir
                .clone()
                .ok_or_else(|| RunError::NoYcbDir(config.name.clone()))?,
        },
    };
    Ok(match agent {
        AgentKind::Distant => EnvConfig::distant(source, &paths.cache_dir),
        AgentKind::Surface => {
            let mut env = EnvConfig::surface(source, &paths.cache_dir);
            limit_patch_depth(&mut env);
            env
        }
    })
}

/// The surface agent's sensor module reads no depth beyond its clip: deeper pixels are
/// off the object at the clip depth whatever they show (ALGORITHM.md 2.2), so its patches
/// get the clip as `max_depth_m` and the renderer leaves out what lies wholly beyond it.
/// The view finder keeps its full depth (the policy reads its centre depth, 7.6.1).
pub(crate) fn limit_patch_depth(env: &mut EnvConfig) {
    let clip = surface_clip_m();
    for sensor in env.sensors.iter_mut().filter(|s| s.id != VIEW_FINDER) {
        sensor.max_depth_m = Some(clip);
    }
}

/// The surface agent's depth clip, the same in training and evaluation.
pub(crate) fn surface_clip_m() -> f64 {
    sensor_module::SensorModuleConfig::training_surface().clip_value_m
}

/// The evaluation environment: the training one plus, with several patches, one patch
/// camera per LM at the layout's offsets (the view finder last), each a copy of the
/// central patch (so with its depth limit, if any).
pub fn eval_env_config(
    config: &ExperimentConfig,
    agent: AgentKind,
    paths: &RunPaths,
) -> Result<EnvConfig, RunError> {
    let mut env = env_config(config, agent, paths)?;
    if config.patches.count > 1 {
        let offsets = config.patches.offsets_m().map_err(|m| RunError::File {
            path: PathBuf::from(format!("{}.toml", config.name)),
            message: m,
        })?;
        let finder = env
            .sensors
            .pop()
            .expect("the default sensors end with the view finder");
        let central = env.sensors[0].clone();
        env.sensors = config
            .patches
            .ids()
            .iter()
            .zip(offsets)
            .map(|(id, offset_m)| SensorSpec {
                id: id.clone(),
                offset_m,
                ..central.clone()
            })
            .collect();
        env.sensors.push(finder);
    }
    Ok(env)
}

thread_local! {
    /// This thread's idle environments, most recently used last.
    static WORKER_ENVS: RefCell<Vec<(&'static str, EnvConfig, DynEnvironment)>> =
        const { RefCell::new(Vec::new()) };
}

/// Idle environments kept per thread (each holds a GL context and its scenes).
const IDLE_ENVS_PER_THREAD: usize = 2;

/// Runs `f` with one of this thread's environments of `backend` for `config`, making
/// it when none is idle. The environment is taken out of the thread's pool while `f` runs: a rayon
/// job this thread steals while it waits inside `f` (the learning module's own parallel
/// loops) may be another episode, which then gets an environment of its own.
pub(crate) fn with_env<T>(
    backend: &dyn Backend,
    config: &EnvConfig,
    f: impl FnOnce(&mut DynEnvironment) -> Result<T, RunError>,
) -> Result<T, RunError> {
    let name = backend.name();
    let idle = WORKER_ENVS.with(|pool| {
        let mut pool = pool.borrow_mut();
        let i = pool
            .iter()
            .rposition(|(b, c, _)| *b == name && c == config)?;
        Some(pool.remove(i))
    });
    let (name, config, mut env) = match idle {
        Some(entry) => entry,
        None => (name, config.clone(), backend.make(config)?),
    };
    let result = f(&mut env);
    WORKER_ENVS.with(|pool| {
        let mut pool = pool.borrow_mut();
        pool.push((name, config, env));
        while pool.len() > IDLE_ENVS_PER_THREAD {
            pool.remove(0);
        }
    });
    result
}

/// The experiment's object names, checked against the environment's.
pub(crate) fn objects(
    config: &ExperimentConfig,
    env_config: &EnvConfig,
) -> Result<Vec<String>, RunError> {
    let available = env_config.objects.object_names()?;
    let names = config.object_names(&available);
    let missing: Vec<&str> = names
        .iter()
        .filter(|n| !available.contains(n))
        .map(String::as_str)
        .collect();
    if !missing.is_empty() {
        let missing: Vec<String> = missing
            .iter()
            .map(
                |m| match crate::config::closest(m, available.iter().map(String::as_str)) {
                    Some(c) => format!("'{m}' (did you mean '{c}'?)"),
                    None => format!("'{m}'"),
                },
            )
            .collect();
        return Err(RunError::MissingObjects {
            source_name: format!(
                "{:?} ({} objects there)",
                config.objects.source,
                available.len()
            ),
            missing: missing.join(", "),
        });
    }
    Ok(names)
}

/// The episodes of condition `index`, in Monty's order (epoch-major). A continual
/// condition has the episodes of each evaluated task in turn, each task's numbered and
/// seeded as an experiment of its own (its first episode is that experiment's 0) on the
/// objects of tasks 0 to t.
pub fn episode_specs(
    config: &ExperimentConfig,
    index: usize,
    objects: &[String],
) -> Vec<EpisodeSpec> {
    let objects = config.condition_objects(index, objects);
    let Some(continual) = config.evaluation[index].continual else {
        return experiment_specs(config, index, &objects, 0, None);
    };
    let order = crate::config::task_order(&objects);
    let mut specs = Vec::new();
    for task in crate::config::evaluated_tasks(order.len(), continual.every) {
        let first = specs.len();
        specs.extend(experiment_specs(
            config,
            index,
            &order[..=task],
            first,
            Some(task),
        ));
    }
    specs
}

/// The episodes of one evaluation of condition `index` on `objects`, numbered from
/// `first`.
fn experiment_specs(
    config: &ExperimentConfig,
    index: usize,
    objects: &[String],
    first: usize,
    task: Option<usize>,
) -> Vec<EpisodeSpec> {
    let eval = &config.evaluation[index];
    let random_epochs = eval
        .rotations
        .strip_prefix("random_")
        .and_then(|n| n.parse::<usize>().ok());
    let fixed = match random_epochs {
        Some(_) => Vec::new(),
        None => resolve_rotations(&eval.rotations, &eval.rotations_euler_xyz_deg, config.seed)
            .unwrap_or_default(),
    };
    let epochs = random_epochs.unwrap_or(fixed.len());
    let mut specs = Vec::new();
    for epoch in 0..epochs {
        for (i, object) in objects.iter().enumerate() {
            let k = epoch * objects.len() + i;
            // ALGORITHM.md 8.2: with random rotations every episode draws its own.
            let rotation_deg = fixed
                .get(epoch)
                .copied()
                .unwrap_or_else(|| monty_random_rotation(config.seed, k));
            specs.push(EpisodeSpec {
                condition: index,
                episode: first + k,
                epoch,
                object: object.clone(),
                rotation_deg,
                seed: u64::from(episode_seed(config.seed, k)),
                traced: first + k < config.traced_episodes,
                task,
            });
        }
    }
    specs
}

/// The condition's row label.
pub fn condition_label(config: &ExperimentConfig, index: usize) -> String {
    if config.evaluation.len() == 1 {
        config.name.clone()
    } else {
        format!("{}/{}", config.name, config.evaluation[index].name)
    }
}

/// The options a condition ran with, for the report.
pub fn condition_options(config: &ExperimentConfig, index: usize) -> String {
    let eval = &config.evaluation[index];
    let mut extra = String::new();
    if let Some(epochs) = config.training.epochs {
        extra.push_str(&format!("; models after {epochs} training epochs"));
    }
    if let Some(list) = &eval.objects {
        extra.push_str(&format!("; evaluated on {list}"));
    }
    if let Some(c) = eval.continual {
        extra.push_str(&format!(
            "; continual, evaluated after every {}-th task",
            c.every
        ));
    }
    let options = format!(
        "objects {:?}/{}; training {:?} agent, {} rotations; eval {:?} agent, rotations {}, hypothesis testing {}, noise {:?}{}{}; LM updater {:?}, evidence threshold {:?}, hsv weights {:?}",
        config.objects.source,
        config.objects.list,
        config.training.agent,
        config.training.rotations,
        eval.agent,
        eval.rotations,
        if eval.hypothesis_testing { "on" } else { "off" },
        eval.noise,
        if eval.new_colour { ", new colour" } else { "" },
        match (eval.agent, eval.distant_policy) {
            (environment::AgentKind::Distant, motor_system::DistantPolicy::RandomWalk) => {
                ", policy random walk (7.4a)"
            }
            (environment::AgentKind::Distant, motor_system::DistantPolicy::SalienceSaccades) => {
                ", policy salience saccades (7.4b)"
            }
            _ => "",
        },
        config.lm.hypotheses_updater,
        config.lm.evidence_threshold_config,
        config.lm.feature_weights.hsv,
    );
    options + &extra
}
