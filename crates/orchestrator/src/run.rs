//! Running a whole experiment: training (with a model cache keyed by the training
//! setup), parallel evaluation episodes (one environment per worker thread), results
//! appended to JSONL as they finish, and resumption of a killed run.

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::fs::OpenOptions;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use environment::{AgentKind, Environment};
use learning_module::ModelStore;
use rayon::prelude::*;
use serde::Serialize;
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::config::{resolve_rotations, ExperimentConfig, ObjectSourceKind};
use crate::episode::{
    evaluate_episode, learn_episodes, training_episode, training_sm_config, EpisodeError,
    EpisodeSpec, RecordedEpisode, VIEW_FINDER,
};
use crate::results::{EpisodeResult, ExperimentSummary};
use crate::seeds::{episode_seed, monty_random_rotation};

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
    Env(#[from] env_mujoco::EnvError),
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
    /// A YCB experiment without a YCB directory.
    #[error("experiment '{0}' uses YCB objects: pass --ycb-dir DIR")]
    NoYcbDir(String),
    /// Another run holds the results folder or the model being trained.
    #[error(transparent)]
    Lock(#[from] crate::lock::LockError),
}

/// Where a run reads and writes.
#[derive(Debug, Clone)]
pub struct RunPaths {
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

/// A finished experiment.
#[derive(Debug, Clone)]
pub struct ExperimentOutcome {
    /// One summary per condition.
    pub summaries: Vec<ExperimentSummary>,
    /// All episodes, sorted by condition and episode.
    pub episodes: Vec<EpisodeResult>,
}

fn file_err(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::File {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

fn env_config(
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
fn limit_patch_depth(env: &mut EnvConfig) {
    let clip = surface_clip_m();
    for sensor in env.sensors.iter_mut().filter(|s| s.id != VIEW_FINDER) {
        sensor.max_depth_m = Some(clip);
    }
}

/// The surface agent's depth clip, the same in training and evaluation.
fn surface_clip_m() -> f64 {
    sensor_module::SensorModuleConfig::training_surface().clip_value_m
}

/// The evaluation environment: the training one plus, with several patches, one patch
/// camera per LM at the layout's offsets (the view finder last), each a copy of the
/// central patch (so with its depth limit, if any).
fn eval_env_config(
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
            .map(|(id, offset_m)| env_mujoco::SensorSpec {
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
    static WORKER_ENVS: RefCell<Vec<(EnvConfig, MujocoEnv)>> = const { RefCell::new(Vec::new()) };
}

/// Idle environments kept per thread (each holds a GL context and its scenes).
const IDLE_ENVS_PER_THREAD: usize = 2;

/// Runs `f` with one of this thread's environments for `config`, creating it when none
/// is idle. The environment is taken out of the thread's pool while `f` runs: a rayon
/// job this thread steals while it waits inside `f` (the learning module's own parallel
/// loops) may be another episode, which then gets an environment of its own.
fn with_env<T>(
    config: &EnvConfig,
    f: impl FnOnce(&mut MujocoEnv) -> Result<T, RunError>,
) -> Result<T, RunError> {
    let idle = WORKER_ENVS.with(|pool| {
        let mut pool = pool.borrow_mut();
        let i = pool.iter().rposition(|(c, _)| c == config)?;
        Some(pool.remove(i))
    });
    let (config, mut env) = match idle {
        Some(entry) => entry,
        None => (config.clone(), MujocoEnv::new(config.clone())?),
    };
    let result = f(&mut env);
    WORKER_ENVS.with(|pool| {
        let mut pool = pool.borrow_mut();
        pool.push((config, env));
        while pool.len() > IDLE_ENVS_PER_THREAD {
            pool.remove(0);
        }
    });
    result
}

/// The experiment's object names, checked against the environment's.
fn objects(config: &ExperimentConfig, env_config: &EnvConfig) -> Result<Vec<String>, RunError> {
    let available = with_env(env_config, |env| Ok(env.object_names()))?;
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

/// Each object's `source_digest`, importing it into the asset cache first if needed (in
/// parallel): a missing or damaged source file is reported here, before any training.
pub fn object_digests(env_config: &EnvConfig, objects: &[String]) -> Result<Vec<String>, RunError> {
    objects
        .par_iter()
        .map(|o| Ok(env_mujoco::object_asset(env_config, o)?.source_digest))
        .collect()
}

#[derive(Serialize)]
struct TrainingKey<'a> {
    format: u32,
    source: ObjectSourceKind,
    objects: &'a [String],
    /// Each object's `source_digest`: models trained on other data get other keys.
    data: &'a [String],
    training: &'a crate::config::TrainingConfig,
    motor: &'a motor_system::MotorConfig,
    sm: sensor_module::SensorModuleConfig,
    /// Without `max_depth_m`: it changes no pixel the sensor modules read.
    sensors: Vec<env_mujoco::SensorSpec>,
    /// Chunked and whole meshes can differ at rare exact depth ties, so models trained
    /// with chunks get keys of their own (whole-mesh keys are as they were).
    #[serde(skip_serializing_if = "Option::is_none")]
    render_chunk_m: Option<f64>,
}

/// The training environment: the central patch, or with per-LM models one patch per LM.
pub fn training_env_config(
    config: &ExperimentConfig,
    paths: &RunPaths,
) -> Result<EnvConfig, RunError> {
    if config.training_patch_ids().len() > 1 {
        eval_env_config(config, config.training.agent, paths)
    } else {
        env_config(config, config.training.agent, paths)
    }
}

/// The model files for the experiment's training setup, one per LM that learns
/// (`-lm{i}` suffixes when there are several): the same setup in any config maps to the
/// same files.
pub fn model_paths(
    config: &ExperimentConfig,
    objects: &[String],
    data: &[String],
    env_config: &EnvConfig,
    models_dir: &Path,
) -> Vec<PathBuf> {
    let base = model_path(config, objects, data, env_config, models_dir);
    let n = config.training_patch_ids().len();
    if n == 1 {
        return vec![base];
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (0..n)
        .map(|i| base.with_file_name(format!("{stem}-lm{i}.tbsm")))
        .collect()
}

/// The model file for the experiment's training setup: the same setup in any config, on
/// the same data (`data`: each object's `source_digest`, see [`object_digests`]), maps to
/// the same file.
pub fn model_path(
    config: &ExperimentConfig,
    objects: &[String],
    data: &[String],
    env_config: &EnvConfig,
    models_dir: &Path,
) -> PathBuf {
    // The saccade parameters act at evaluation only; at their defaults they are not
    // serialised, so leaving them out keeps every key as it was.
    let motor = motor_system::MotorConfig {
        salience: Default::default(),
        ..config.motor.clone()
    };
    let key = TrainingKey {
        format: 2,
        source: config.objects.source,
        objects,
        data,
        training: &config.training,
        motor: &motor,
        sm: training_sm_config(config.training.agent),
        sensors: env_config
            .sensors
            .iter()
            .map(|s| env_mujoco::SensorSpec {
                max_depth_m: None,
                ..s.clone()
            })
            .collect(),
        render_chunk_m: env_config.render_chunk_m,
    };
    let json = serde_json::to_vec(&key).expect("training keys serialise");
    let digest = Sha256::digest(&json);
    let hex: String = digest[..8].iter().map(|b| format!("{b:02x}")).collect();
    models_dir.join(
        format!(
            "{:?}-{:?}-{}obj-{hex}.tbsm",
            config.objects.source,
            config.training.agent,
            objects.len()
        )
        .to_lowercase(),
    )
}

/// Trained models, with the training episodes' States when recording.
#[derive(Debug)]
pub struct Trained {
    /// The models, one store per LM (one for all LMs when they share the central
    /// patch's models).
    pub stores: Vec<Arc<ModelStore>>,
    /// Training wall time, seconds (0 for a cache hit).
    pub secs: f64,
    /// Per object (in order), its recorded training episodes.
    pub recorded: Vec<Vec<RecordedEpisode>>,
}

/// Loads a cached model file or checkpoint. One that is damaged or of another format
/// version (anything but an IO error) is moved aside as `NAME.corrupt` (`.corrupt.1`, ...
/// when that exists) with a warning naming both files, and `None` says to train again.
fn load_or_set_aside(path: &Path) -> Result<Option<ModelStore>, RunError> {
    let error = match ModelStore::load(path) {
        Ok(store) => return Ok(Some(store)),
        Err(e @ learning_module::StoreError::Io { .. }) => return Err(e.into()),
        Err(e) => e,
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let aside = (0..)
        .map(|i| match i {
            0 => path.with_file_name(format!("{name}.corrupt")),
            i => path.with_file_name(format!("{name}.corrupt.{i}")),
        })
        .find(|p| !p.exists())
        .expect("some name is free");
    std::fs::rename(path, &aside).map_err(|e| {
        file_err(
            path,
            format!(
                "{error}; moving it aside to {} failed: {e}",
                aside.display()
            ),
        )
    })?;
    tracing::warn!(
        "{error}: moved it aside to {} and training these models again",
        aside.display()
    );
    Ok(None)
}

/// A model file (or checkpoint) must hold exactly the models of `objects`, in order:
/// one found under this setup's name but trained on other objects is never used.
fn check_objects(store: &ModelStore, objects: &[String], path: &Path) -> Result<(), RunError> {
    let held: Vec<&str> = store.object_ids().collect();
    if held.iter().copied().eq(objects.iter().map(String::as_str)) {
        return Ok(());
    }
    Err(file_err(
        path,
        format!(
            "holds the models of {held:?}, not of this experiment's objects {objects:?}: it was \
             trained on other data; delete it (or pass another --models-dir) to retrain"
        ),
    ))
}

/// Trains (or loads from the cache) the models of `config`.
pub fn train(
    config: &ExperimentConfig,
    paths: &RunPaths,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Trained, RunError> {
    let env_config = training_env_config(config, paths)?;
    let objects = objects(config, &env_config)?;
    let data = object_digests(&env_config, &objects)?;
    let model_files = model_paths(config, &objects, &data, &env_config, &paths.models_dir);
    let path = model_files[0].clone();
    let record = paths.record.is_some();
    if model_files.iter().all(|p| p.is_file()) && !record {
        let loaded = model_files
            .iter()
            .map(|p| load_or_set_aside(p))
            .collect::<Result<Vec<_>, RunError>>()?;
        // A damaged file was moved aside: train again.
        if let Some(stores) = loaded.into_iter().collect::<Option<Vec<_>>>() {
            for (store, p) in stores.iter().zip(&model_files) {
                check_objects(store, &objects, p)?;
            }
            progress(Progress::ModelsCached { path });
            return Ok(Trained {
                stores: stores.into_iter().map(Arc::new).collect(),
                secs: 0.0,
                recorded: Vec::new(),
            });
        }
    }
    let rotations = resolve_rotations(
        &config.training.rotations,
        &config.training.rotations_euler_xyz_deg,
        config.seed,
    )
    .map_err(|m| file_err(&path, m))?;
    // Held while this setup's checkpoints and model files are written.
    let _model = crate::lock::lock_model(&path)?;
    // Each object's models are checkpointed as soon as they are finished, so a killed
    // run trains only the objects it had not finished. Recording needs every episode's
    // States, so it trains every object again.
    let checkpoint_dir = checkpoint_dir(&path);
    let checkpoints: Vec<Vec<PathBuf>> = objects
        .iter()
        .enumerate()
        .map(|(i, object)| object_checkpoints(&checkpoint_dir, i, object, model_files.len()))
        .collect();
    let resumable = |files: &[PathBuf]| !record && files.iter().all(|p| p.is_file());
    progress(Progress::TrainingStarted {
        objects: objects.len(),
        done: checkpoints.iter().filter(|f| resumable(f)).count(),
    });
    std::fs::create_dir_all(&checkpoint_dir).map_err(|e| file_err(&checkpoint_dir, e))?;
    let started = Instant::now();
    let per_object: Vec<(Vec<ModelStore>, Vec<RecordedEpisode>)> = objects
        .par_iter()
        .enumerate()
        .map(|(i, object)| {
            let files = &checkpoints[i];
            if resumable(files) {
                let loaded = files
                    .iter()
                    .map(|p| load_or_set_aside(p))
                    .collect::<Result<Vec<_>, RunError>>()?;
                if let Some(stores) = loaded.into_iter().collect::<Option<Vec<_>>>() {
                    for (store, p) in stores.iter().zip(files) {
                        check_objects(store, std::slice::from_ref(object), p)?;
                    }
                    return Ok((stores, Vec::new()));
                }
            }
            // The episodes of one object run in parallel too (they do not depend on
            // each other), so no worker idles while the last objects finish; they are
            // learned in epoch order.
            let episodes = rotations
                .par_iter()
                .enumerate()
                .map(|(epoch, rotation)| {
                    with_env(&env_config, |env| {
                        training_episode(env, config, object, i, epoch, *rotation, record).map_err(
                            |source| RunError::Episode {
                                context: format!("training '{object}', epoch {epoch}"),
                                source,
                            },
                        )
                    })
                })
                .collect::<Result<Vec<_>, RunError>>()?;
            let trained = learn_episodes(object, episodes);
            for (store, file) in trained.0.iter().zip(files) {
                store.save(file)?;
            }
            progress(Progress::ObjectTrained);
            Ok(trained)
        })
        .collect::<Result<_, RunError>>()?;
    let mut stores: Vec<ModelStore> = model_files.iter().map(|_| ModelStore::new()).collect();
    let mut recorded = Vec::new();
    for (singles, episodes) in per_object {
        for (store, single) in stores.iter_mut().zip(singles) {
            for model in single.models() {
                store.insert(model.clone());
            }
        }
        recorded.push(episodes);
    }
    std::fs::create_dir_all(&paths.models_dir).map_err(|e| file_err(&paths.models_dir, e))?;
    for (store, path) in stores.iter().zip(&model_files) {
        store.save(path)?;
    }
    // The finished model files make the checkpoints redundant; a failure to remove them
    // costs disk space only.
    let _ = std::fs::remove_dir_all(&checkpoint_dir);
    Ok(Trained {
        stores: stores.into_iter().map(Arc::new).collect(),
        secs: started.elapsed().as_secs_f64(),
        recorded,
    })
}

/// The folder of the per-object checkpoints of the training that writes `model_file`.
pub fn checkpoint_dir(model_file: &Path) -> PathBuf {
    let stem = model_file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    model_file.with_file_name(format!("{stem}.partial"))
}

/// The checkpoint files of object `index` (one per training LM).
fn object_checkpoints(dir: &Path, index: usize, object: &str, lms: usize) -> Vec<PathBuf> {
    let name: String = object
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    (0..lms)
        .map(|lm| dir.join(format!("{index:03}-{name}-lm{lm}.tbsm")))
        .collect()
}

/// The episodes of condition `index`, in Monty's order (epoch-major).
pub fn episode_specs(
    config: &ExperimentConfig,
    index: usize,
    objects: &[String],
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
                episode: k,
                epoch,
                object: object.clone(),
                rotation_deg,
                seed: u64::from(episode_seed(config.seed, k)),
                traced: k < config.traced_episodes,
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
    format!(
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
        config.lm.updater,
        config.lm.evidence_threshold_config,
        config.lm.feature_weights.hsv,
    )
}

/// The episodes of `experiment` that `OUT/episodes.jsonl` at `results_path` holds (none
/// when the file does not exist); see [`read_finished_episodes`].
fn finished_episodes(
    results_path: &Path,
    experiment: &str,
) -> Result<Vec<EpisodeResult>, RunError> {
    let Ok(file) = std::fs::File::open(results_path) else {
        return Ok(Vec::new());
    };
    read_finished_episodes(BufReader::new(file), results_path, experiment)
}

/// Reads a results file (`episodes.jsonl`, one JSON result per line) and returns the
/// episodes of `experiment`. A line that is not a result (a line cut off by a killed
/// run) is skipped with a warning and its episode runs again; an episode written twice
/// is an error naming both lines, since it would be counted twice. `path` names the file
/// in messages.
pub fn read_finished_episodes(
    reader: impl BufRead,
    path: &Path,
    experiment: &str,
) -> Result<Vec<EpisodeResult>, RunError> {
    let mut done: Vec<EpisodeResult> = Vec::new();
    let mut first_line: std::collections::HashMap<(String, usize), usize> =
        std::collections::HashMap::new();
    for (i, line) in reader.split(b'\n').enumerate() {
        let line = line.map_err(|e| file_err(path, e))?;
        let number = i + 1;
        let Ok(text) = std::str::from_utf8(&line) else {
            tracing::warn!(
                "{}:{number}: skipping a result line that is not UTF-8",
                path.display()
            );
            continue;
        };
        if text.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<EpisodeResult>(text) {
            Ok(r) if r.experiment == experiment => {
                let key = (r.condition.clone(), r.episode);
                if let Some(first) = first_line.insert(key, number) {
                    return Err(file_err(
                        path,
                        format!(
                            "line {number} repeats episode {} of condition '{}' (first at line \
                             {first}); a results file has one line per episode: remove one \
                             or use another --out",
                            r.episode, r.condition
                        ),
                    ));
                }
                done.push(r);
            }
            Ok(_) => {}
            // A line cut off by a kill is dropped; its episode runs again.
            Err(e) => tracing::warn!(
                "{}:{number}: skipping an unreadable result line: {e}",
                path.display()
            ),
        }
    }
    Ok(done)
}

/// Runs every condition of `config`, resuming from `OUT/episodes.jsonl`.
pub fn run_experiment(
    config: &ExperimentConfig,
    paths: &RunPaths,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<ExperimentOutcome, RunError> {
    let started = Instant::now();
    // Unknown objects are reported before anything is written, so that the corrected
    // config can use the same results folder.
    let training_objects = objects(config, &training_env_config(config, paths)?)?;
    // The stream is written as the run goes, into a temporary file beside its target
    // (checked here, before anything is written).
    let recorder = paths
        .record
        .as_deref()
        .map(|path| {
            crate::record::StreamRecorder::create(path, &config.for_condition(0), &training_objects)
        })
        .transpose()?
        .map(Mutex::new);
    std::fs::create_dir_all(&paths.out_dir).map_err(|e| file_err(&paths.out_dir, e))?;
    let _folder = crate::lock::lock_results_folder(&paths.out_dir)?;
    check_config_unchanged(config, &paths.out_dir)?;
    let results_path = paths.out_dir.join("episodes.jsonl");
    let previous = finished_episodes(&results_path, &config.name)?;
    let lm_counts: BTreeSet<usize> = (0..config.evaluation.len())
        .map(|i| config.for_condition(i).patches.count)
        .collect();
    if paths.record.is_some() && lm_counts.len() > 1 {
        return Err(file_err(
            &results_path,
            "--record needs every condition to have the same number of LMs (one stream header)",
        ));
    }
    if paths.record.is_some() && !previous.is_empty() {
        return Err(file_err(
            &results_path,
            "--record needs a results folder without earlier episodes of this experiment",
        ));
    }
    let mut file = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&results_path)
        .map_err(|e| file_err(&results_path, e))?;
    // A run killed mid-write leaves a cut-off last line: start on a fresh line, so the
    // next result stays readable (the cut-off one is skipped and its episode re-run).
    let ends_cut = std::fs::read(&results_path)
        .map(|bytes| bytes.last().is_some_and(|b| *b != b'\n'))
        .unwrap_or(false);
    if ends_cut {
        writeln!(file).map_err(|e| file_err(&results_path, e))?;
    }
    let writer = Mutex::new(file);
    let mut summaries = Vec::new();
    let mut all = Vec::new();
    let base_config = config;
    // Conditions with the same training setup share one training (and its models).
    let mut trainings: Vec<(Vec<String>, Trained)> = Vec::new();
    for index in 0..base_config.evaluation.len() {
        let condition_started = Instant::now();
        let condition_config = base_config.for_condition(index);
        let config = &condition_config;
        let ids = config.training_patch_ids();
        let (slot, train_secs) = match trainings.iter().position(|(k, _)| *k == ids) {
            Some(slot) => (slot, 0.0),
            None => {
                let mut trained = train(config, paths, progress)?;
                // The stream holds the first training (all of it comes before any
                // evaluation episode).
                if let (Some(recorder), true) = (&recorder, trainings.is_empty()) {
                    recorder
                        .lock()
                        .expect("the recorder lock is never poisoned")
                        .training(&std::mem::take(&mut trained.recorded))?;
                }
                let secs = trained.secs;
                trainings.push((ids, trained));
                (trainings.len() - 1, secs)
            }
        };
        let stores = &trainings[slot].1.stores;
        let eval = &config.evaluation[index];
        let env_config = eval_env_config(config, eval.agent, paths)?;
        let objects = objects(config, &env_config)?;
        let specs = episode_specs(config, index, &objects);
        // An earlier result must be one of these episodes (same object and rotation):
        // anything else is another experiment's result under this name, which would
        // be counted in this summary.
        for r in previous.iter().filter(|r| r.condition == eval.name) {
            let expected = specs.iter().find(|s| s.episode == r.episode);
            if !expected.is_some_and(|s| {
                s.object == r.object
                    && s.rotation_deg
                        .iter()
                        .zip(&r.rotation_euler_xyz_deg)
                        .all(|(a, b)| (a - b).abs() <= 1e-9)
            }) {
                return Err(file_err(
                    &results_path,
                    format!(
                        "holds episode {} of condition '{}' ({} at {:?}), which is not an \
                         episode of this experiment{}: use another --out",
                        r.episode,
                        r.condition,
                        r.object,
                        r.rotation_euler_xyz_deg,
                        expected.map_or(String::new(), |s| format!(
                            " (its episode {} is {} at {:?})",
                            s.episode, s.object, s.rotation_deg
                        ))
                    ),
                ));
            }
        }
        let done: BTreeSet<usize> = previous
            .iter()
            .filter(|r| r.condition == eval.name)
            .map(|r| r.episode)
            .collect();
        progress(Progress::ConditionStarted {
            name: condition_label(config, index),
            episodes: specs.len(),
            done: done.len(),
        });
        let mut todo: Vec<&EpisodeSpec> = specs
            .iter()
            .filter(|s| !done.contains(&s.episode))
            .collect();
        // Run an object's episodes one after the other (results are reported in Monty's
        // epoch-major order all the same): a worker then loads each object's scene once
        // rather than once per epoch, as its scene cache holds fewer than 77 objects.
        // Every episode is seeded by its index, so the order changes no result.
        // When recording, they run in episode order instead, so that each is written to
        // the stream soon after it finishes.
        if let Some(recorder) = &recorder {
            todo.sort_by_key(|s| s.episode);
            recorder
                .lock()
                .expect("the recorder lock is never poisoned")
                .expect(index, todo.iter().map(|s| s.episode));
        } else {
            todo.sort_by(|a, b| (&a.object, a.episode).cmp(&(&b.object, b.episode)));
        }
        let run_one = |spec: &&EpisodeSpec| {
            let (result, recorded) = with_env(&env_config, |env| {
                let record = paths.record.is_some();
                let run = if config.patches.count > 1 {
                    crate::multi::evaluate_multi_episode(env, config, stores, spec, record)
                } else {
                    evaluate_episode(env, config, &stores[0], spec, record)
                };
                run.map_err(|source| RunError::Episode {
                    context: format!(
                        "episode {} ({} at {:?})",
                        spec.episode, spec.object, spec.rotation_deg
                    ),
                    source,
                })
            })?;
            if let (Some(recorder), Some(recorded)) = (&recorder, recorded) {
                recorder
                    .lock()
                    .expect("the recorder lock is never poisoned")
                    .evaluated(index, spec.episode, recorded)?;
            }
            // One line, newline included, in one write to the append-only file.
            let mut line = serde_json::to_vec(&result).expect("results serialise");
            line.push(b'\n');
            {
                let mut file = writer
                    .lock()
                    .expect("the results file lock is never poisoned");
                file.write_all(&line)
                    .and_then(|_| file.flush())
                    .map_err(|e| file_err(&results_path, e))?;
            }
            progress(Progress::EpisodeFinished(Box::new(result.clone())));
            Ok(result)
        };
        // Recording hands the episodes to the workers in order (a split range would
        // leave the second half waiting for the first); results are ordered below.
        let fresh: Vec<EpisodeResult> = if recorder.is_some() {
            todo.iter()
                .par_bridge()
                .map(&run_one)
                .collect::<Result<_, RunError>>()?
        } else {
            todo.par_iter()
                .map(run_one)
                .collect::<Result<_, RunError>>()?
        };
        let episodes = in_episode_order(
            previous
                .iter()
                .filter(|r| r.condition == eval.name)
                .cloned()
                .chain(fresh)
                .collect(),
        );
        // The wall time includes this condition's training (none when shared).
        let wall = condition_started.elapsed().as_secs_f64();
        let mut options = condition_options(config, index);
        if !done.is_empty() {
            options.push_str(&format!(
                "; resumed with {} of {} episodes finished by an earlier run: run time and training time cover this run only",
                done.len(),
                specs.len()
            ));
        }
        summaries.push(ExperimentSummary::from_episodes(
            &condition_label(config, index),
            &episodes,
            wall,
            train_secs,
            &options,
        ));
        all.extend(episodes);
    }
    if let Some(recorder) = recorder {
        recorder
            .into_inner()
            .expect("the recorder lock is never poisoned")
            .finish()?;
    }
    tracing::info!(experiment = %config.name, secs = started.elapsed().as_secs_f64(), "experiment finished");
    Ok(ExperimentOutcome {
        summaries,
        episodes: all,
    })
}

/// The summaries of the episodes a run of `config` has finished so far in `out_dir`, one
/// per condition with at least one finished episode, and those episodes: a report on a
/// run that is still going or was killed. Run and training times are not known there
/// (0 in the summaries; their options say so).
pub fn interim_summaries(
    config: &ExperimentConfig,
    out_dir: &Path,
) -> Result<(Vec<ExperimentSummary>, Vec<EpisodeResult>), RunError> {
    let (config_path, json, stored) = stored_config(config, out_dir);
    match stored {
        Ok(previous) if previous == json => {}
        Ok(_) => {
            return Err(file_err(
                &config_path,
                "these results were written by another version of the config",
            ))
        }
        Err(e) => return Err(file_err(&config_path, e)),
    }
    let finished = finished_episodes(&out_dir.join("episodes.jsonl"), &config.name)?;
    let mut summaries = Vec::new();
    let mut all = Vec::new();
    for (index, eval) in config.evaluation.iter().enumerate() {
        let episodes = in_episode_order(
            finished
                .iter()
                .filter(|r| r.condition == eval.name)
                .cloned()
                .collect(),
        );
        if episodes.is_empty() {
            continue;
        }
        let options = format!(
            "{}; interim report of the {} episodes finished so far (run time not known)",
            condition_options(config, index),
            episodes.len()
        );
        summaries.push(ExperimentSummary::from_episodes(
            &condition_label(config, index),
            &episodes,
            0.0,
            0.0,
            &options,
        ));
        all.extend(episodes);
    }
    Ok((summaries, all))
}

/// The results folder's record of `config` (`NAME.config.json`): its path, `config` as
/// it is stored there, and the stored text (an error when there is none).
fn stored_config(
    config: &ExperimentConfig,
    out_dir: &Path,
) -> (PathBuf, String, std::io::Result<String>) {
    let path = out_dir.join(format!("{}.config.json", config.name));
    let json = serde_json::to_string_pretty(config).expect("configs serialise");
    let stored = std::fs::read_to_string(&path);
    (path, json, stored)
}

/// A condition's episodes in episode order, each once.
fn in_episode_order(mut episodes: Vec<EpisodeResult>) -> Vec<EpisodeResult> {
    episodes.sort_by_key(|r| r.episode);
    episodes.dedup_by_key(|r| r.episode);
    episodes
}

/// A results folder belongs to one version of each experiment's config: resuming with a
/// changed config would mix incomparable episodes.
fn check_config_unchanged(config: &ExperimentConfig, out_dir: &Path) -> Result<(), RunError> {
    let (path, json, stored) = stored_config(config, out_dir);
    match stored {
        Ok(previous) if previous == json => Ok(()),
        Ok(_) => Err(file_err(
            &path,
            "the config changed since this results folder was written; use another --out or delete the folder",
        )),
        Err(_) => safe_write::write_atomic(&path, json.as_bytes()).map_err(|e| file_err(&path, e)),
    }
}

/// Trains (or loads) `config`'s models and runs one evaluation episode of condition
/// `condition` on `object` at `rotation_deg` with the seed of global episode `episode`,
/// keeping its evidence trace.
pub fn run_single_episode(
    config: &ExperimentConfig,
    paths: &RunPaths,
    condition: usize,
    object: &str,
    rotation_deg: [f64; 3],
    episode: usize,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<EpisodeResult, RunError> {
    let trained = train(config, paths, progress)?;
    let eval = &config.evaluation[condition];
    let env_config = eval_env_config(config, eval.agent, paths)?;
    let available = objects(config, &env_config)?;
    if !available.iter().any(|o| o == object) {
        return Err(RunError::MissingObjects {
            source_name: format!("the experiment's object list ({})", available.join(", ")),
            missing: object.to_owned(),
        });
    }
    let spec = EpisodeSpec {
        condition,
        episode,
        epoch: 0,
        object: object.to_owned(),
        rotation_deg,
        seed: u64::from(episode_seed(config.seed, episode)),
        traced: true,
    };
    with_env(&env_config, |env| {
        evaluate_episode(env, config, &trained.stores[0], &spec, false)
            .map(|(result, _)| result)
            .map_err(|source| RunError::Episode {
                context: format!("{object} at {rotation_deg:?}"),
                source,
            })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saccade_settings_do_not_change_the_model_key() {
        let text = "name = \"t\"\n[objects]\nsource = \"builtin\"\n[training]\n\
                    agent = \"distant\"\n[[evaluation]]\nagent = \"distant\"\n\
                    rotations = \"evaluation_5\"\n";
        let path = Path::new("configs/t.toml");
        let plain = ExperimentConfig::parse(text, path).unwrap();
        let saccades = ExperimentConfig::parse(
            &text.replace(
                "[[evaluation]]",
                "[motor.salience]\ntau_t = 4.0\n[[evaluation]]\ndistant_policy = \"salience_saccades\"",
            ),
            path,
        )
        .unwrap();
        let env = EnvConfig::distant(ObjectSource::Builtin, "cache");
        let objects = vec!["mug".to_owned()];
        let data = vec!["d".to_owned()];
        let key = |c: &ExperimentConfig| model_path(c, &objects, &data, &env, Path::new("models"));
        assert_eq!(key(&plain), key(&saccades));
        // Other data (another source digest) gives another key.
        assert_ne!(
            key(&plain),
            model_path(
                &plain,
                &objects,
                &["e".to_owned()],
                &env,
                Path::new("models")
            )
        );
        // A training setting does change it.
        let mut scan = plain.clone();
        scan.motor.rotation_degrees = 4.0;
        assert_ne!(key(&plain), key(&scan));
        // So does rendering the meshes whole instead of chunked.
        let whole = EnvConfig {
            render_chunk_m: None,
            ..env.clone()
        };
        assert_ne!(
            key(&plain),
            model_path(&plain, &objects, &data, &whole, Path::new("models"))
        );
    }

    /// The surface agent's patch is limited to the sensor module's clip, the same in
    /// training and evaluation (several surface patches are rejected by config
    /// validation); the view finder and distant-agent sensors are not; the limit leaves
    /// the model key as it was.
    #[test]
    fn surface_patches_are_limited_to_the_clip_and_the_key_ignores_it() {
        let clip = sensor_module::SensorModuleConfig::paper_eval_surface().clip_value_m;
        assert_eq!(clip, surface_clip_m());
        assert!(sensor_module::SensorModuleConfig::paper_eval_surface().is_surface_sm);
        let text = "name = \"t\"\n[objects]\nsource = \"builtin\"\n[training]\n\
                    agent = \"surface\"\n[[evaluation]]\nagent = \"surface\"\n\
                    rotations = \"evaluation_5\"\n";
        let paths = RunPaths {
            ycb_dir: None,
            cache_dir: PathBuf::from("cache"),
            models_dir: PathBuf::from("models"),
            out_dir: PathBuf::from("out"),
            record: None,
        };
        let config = ExperimentConfig::parse(text, Path::new("configs/t.toml")).unwrap();
        let limited = training_env_config(&config, &paths).unwrap();
        for env in [
            limited.clone(),
            eval_env_config(&config, AgentKind::Surface, &paths).unwrap(),
        ] {
            let (finders, patches): (Vec<_>, Vec<_>) =
                env.sensors.iter().partition(|s| s.id == VIEW_FINDER);
            assert_eq!(finders.len(), 1);
            assert!(finders.iter().all(|s| s.max_depth_m.is_none()));
            assert!(!patches.is_empty());
            assert!(patches.iter().all(|s| s.max_depth_m == Some(clip)));
        }
        let distant = eval_env_config(&config, AgentKind::Distant, &paths).unwrap();
        assert!(distant.sensors.iter().all(|s| s.max_depth_m.is_none()));
        let mut unlimited = limited.clone();
        unlimited
            .sensors
            .iter_mut()
            .for_each(|s| s.max_depth_m = None);
        let objects = vec!["mug".to_owned()];
        let data = vec!["d".to_owned()];
        assert_eq!(
            model_path(&config, &objects, &data, &limited, Path::new("models")),
            model_path(&config, &objects, &data, &unlimited, Path::new("models"))
        );
    }
}
