//! Running a whole experiment: training (with a model cache keyed by the training
//! setup), parallel evaluation episodes (one environment per worker thread), results
//! appended to JSONL as they finish, and resumption of a killed run.

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use environment::{AgentKind, Environment};
use learning_module::ModelStore;
use rayon::prelude::*;
use thiserror::Error;

use crate::config::{resolve_rotations, ExperimentConfig, ObjectSourceKind};
use crate::episode::{evaluate_episode, EpisodeError, EpisodeSpec, VIEW_FINDER};
use crate::results::{EpisodeResult, ExperimentSummary};
use crate::results_folder::{
    check_config_unchanged, check_earlier_episodes, finished_episodes, in_episode_order,
    ResultsFile,
};
pub use crate::results_folder::{interim_summaries, read_finished_episodes};
use crate::seeds::{episode_seed, monty_random_rotation};
pub use crate::training::{
    checkpoint_dir, model_path, model_paths, object_digests, train, training_env_config, Trained,
};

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
pub(crate) fn with_env<T>(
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
pub(crate) fn objects(
    config: &ExperimentConfig,
    env_config: &EnvConfig,
) -> Result<Vec<String>, RunError> {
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
        config.lm.hypotheses_updater,
        config.lm.evidence_threshold_config,
        config.lm.feature_weights.hsv,
    )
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
    check_recording(config, paths, &results_path, &previous)?;
    let run = Run {
        paths,
        progress,
        recorder,
        results: ResultsFile::open(&results_path)?,
        previous,
    };
    let (mut summaries, mut all) = (Vec::new(), Vec::new());
    // Conditions with the same training setup share one training (and its models).
    let mut trainings: Vec<(Vec<String>, Trained)> = Vec::new();
    for index in 0..config.evaluation.len() {
        let condition_started = Instant::now();
        let condition_config = config.for_condition(index);
        let ids = condition_config.training_patch_ids();
        let (slot, train_secs) = match trainings.iter().position(|(k, _)| *k == ids) {
            Some(slot) => (slot, 0.0),
            None => {
                let mut trained = train(&condition_config, paths, progress)?;
                // The stream holds the first training (all of it comes before any
                // evaluation episode).
                if let (Some(recorder), true) = (&run.recorder, trainings.is_empty()) {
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
        let (summary, episodes) = run.condition(
            &condition_config,
            index,
            &trainings[slot].1.stores,
            (condition_started, train_secs),
        )?;
        summaries.push(summary);
        all.extend(episodes);
    }
    if let Some(recorder) = run.recorder {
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

/// `--record` writes one stream: every condition needs the same number of LMs (one
/// header), and the results folder no earlier episodes of this experiment.
fn check_recording(
    config: &ExperimentConfig,
    paths: &RunPaths,
    results_path: &Path,
    previous: &[EpisodeResult],
) -> Result<(), RunError> {
    if paths.record.is_none() {
        return Ok(());
    }
    let lm_counts: BTreeSet<usize> = (0..config.evaluation.len())
        .map(|i| config.for_condition(i).patches.count)
        .collect();
    if lm_counts.len() > 1 {
        return Err(file_err(
            results_path,
            "--record needs every condition to have the same number of LMs (one stream header)",
        ));
    }
    if !previous.is_empty() {
        return Err(file_err(
            results_path,
            "--record needs a results folder without earlier episodes of this experiment",
        ));
    }
    Ok(())
}

/// What the conditions of one run share: where results and the stream go, and the
/// episodes an earlier run finished.
struct Run<'a> {
    paths: &'a RunPaths,
    progress: &'a (dyn Fn(Progress) + Sync),
    recorder: Option<Mutex<crate::record::StreamRecorder>>,
    results: ResultsFile,
    previous: Vec<EpisodeResult>,
}

impl Run<'_> {
    /// Runs condition `index` of `config` (already `for_condition(index)`) on `stores`,
    /// resuming its finished episodes; `timing` is the condition's start and its
    /// training time.
    fn condition(
        &self,
        config: &ExperimentConfig,
        index: usize,
        stores: &[Arc<ModelStore>],
        timing: (Instant, f64),
    ) -> Result<(ExperimentSummary, Vec<EpisodeResult>), RunError> {
        let eval = &config.evaluation[index];
        let env_config = eval_env_config(config, eval.agent, self.paths)?;
        let objects = objects(config, &env_config)?;
        let specs = episode_specs(config, index, &objects);
        let earlier: Vec<EpisodeResult> = self
            .previous
            .iter()
            .filter(|r| r.condition == eval.name)
            .cloned()
            .collect();
        check_earlier_episodes(&earlier, &specs, self.results.path())?;
        let done: BTreeSet<usize> = earlier.iter().map(|r| r.episode).collect();
        (self.progress)(Progress::ConditionStarted {
            name: condition_label(config, index),
            episodes: specs.len(),
            done: done.len(),
        });
        let todo: Vec<&EpisodeSpec> = specs
            .iter()
            .filter(|s| !done.contains(&s.episode))
            .collect();
        let fresh = self.episodes(config, index, stores, &env_config, todo)?;
        let episodes = in_episode_order(earlier.into_iter().chain(fresh).collect());
        // The wall time includes this condition's training (none when shared).
        let (started, train_secs) = timing;
        let wall = started.elapsed().as_secs_f64();
        let mut options = condition_options(config, index);
        if !done.is_empty() {
            options.push_str(&format!(
                "; resumed with {} of {} episodes finished by an earlier run: run time and training time cover this run only",
                done.len(),
                specs.len()
            ));
        }
        let summary = ExperimentSummary::from_episodes(
            &condition_label(config, index),
            &episodes,
            wall,
            train_secs,
            &options,
        );
        Ok((summary, episodes))
    }

    /// Runs the episodes `todo` of condition `index` in parallel, appending each result
    /// (and recording it) as it finishes.
    fn episodes(
        &self,
        config: &ExperimentConfig,
        index: usize,
        stores: &[Arc<ModelStore>],
        env_config: &EnvConfig,
        mut todo: Vec<&EpisodeSpec>,
    ) -> Result<Vec<EpisodeResult>, RunError> {
        // Run an object's episodes one after the other (results are reported in Monty's
        // epoch-major order all the same): a worker then loads each object's scene once
        // rather than once per epoch, as its scene cache holds fewer than 77 objects.
        // Every episode is seeded by its index, so the order changes no result.
        // When recording, they run in episode order instead, so that each is written to
        // the stream soon after it finishes.
        if let Some(recorder) = &self.recorder {
            todo.sort_by_key(|s| s.episode);
            recorder
                .lock()
                .expect("the recorder lock is never poisoned")
                .expect(index, todo.iter().map(|s| s.episode));
        } else {
            todo.sort_by(|a, b| (&a.object, a.episode).cmp(&(&b.object, b.episode)));
        }
        let record = self.paths.record.is_some();
        let run_one = |spec: &&EpisodeSpec| {
            let (result, recorded) = with_env(env_config, |env| {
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
            if let (Some(recorder), Some(recorded)) = (&self.recorder, recorded) {
                recorder
                    .lock()
                    .expect("the recorder lock is never poisoned")
                    .evaluated(index, spec.episode, recorded)?;
            }
            self.results.append(&result)?;
            (self.progress)(Progress::EpisodeFinished(Box::new(result.clone())));
            Ok(result)
        };
        // Recording hands the episodes to the workers in order (a split range would
        // leave the second half waiting for the first); results are ordered later.
        if self.recorder.is_some() {
            todo.iter().par_bridge().map(&run_one).collect()
        } else {
            todo.par_iter().map(run_one).collect()
        }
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
