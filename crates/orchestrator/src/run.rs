//! Running a whole experiment: training (with a model cache keyed by the training
//! setup), parallel evaluation episodes (one environment per worker thread), results
//! appended to JSONL as they finish, and resumption of a killed run.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use environment::config::EnvConfig;
use learning_module::ModelStore;
use rayon::prelude::*;

use crate::config::{ExperimentConfig, TrainingSetup};
use crate::episode::EpisodeSpec;
use crate::results::{EpisodeResult, ExperimentSummary};
use crate::results_folder::{
    check_earlier_episodes, claim_folder, finished_episodes, in_episode_order, update_shard_times,
    ResultsFile,
};
pub use crate::results_folder::{interim_summaries, read_finished_episodes};
use crate::seeds::episode_seed;
#[cfg(test)]
use crate::setup::surface_clip_m;
pub use crate::setup::{
    condition_label, condition_options, episode_specs, eval_env_config, Progress, RunError,
    RunPaths,
};
use crate::setup::{file_err, objects, with_env};
use crate::shard::Shard;
pub use crate::training::{
    assemble_models, checkpoint_dir, load_trained, model_path, model_paths, object_digests, train,
    train_shard, training_env_config, Trained,
};

/// A finished experiment.
#[derive(Debug, Clone)]
pub struct ExperimentOutcome {
    /// One summary per condition.
    pub summaries: Vec<ExperimentSummary>,
    /// All episodes, sorted by condition and episode.
    pub episodes: Vec<EpisodeResult>,
}

/// Which part of a run a process does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stage {
    /// Training (or the cached models), then evaluation.
    #[default]
    All,
    /// Training only: the model files, or a shard's object checkpoints.
    Train,
    /// Evaluation only, on models trained before (an error names the objects that are
    /// not).
    Evaluate,
}

/// What part of a run of an experiment a process does: which stages, of which shard
/// (all of the run when `None`), and of which conditions (all when `None`).
#[derive(Debug, Clone, Default)]
pub struct RunScope {
    /// The shard, or the whole run.
    pub shard: Option<Shard>,
    /// The stages.
    pub stage: Stage,
    /// The names of the conditions (`[[evaluation]] name`) to train for and evaluate,
    /// or every condition. The results folder is the whole run's: a later run of the
    /// other conditions (or of all) resumes there.
    pub conditions: Option<Vec<String>>,
}

impl RunScope {
    /// The indices of `config`'s conditions in this scope, in config order; an error
    /// names a condition the config does not have.
    pub fn condition_indices(&self, config: &ExperimentConfig) -> Result<Vec<usize>, RunError> {
        let all = 0..config.evaluation.len();
        let Some(names) = &self.conditions else {
            return Ok(all.collect());
        };
        if let Some(unknown) = names
            .iter()
            .find(|n| !config.evaluation.iter().any(|e| &e.name == *n))
        {
            let known: Vec<&str> = config.evaluation.iter().map(|e| e.name.as_str()).collect();
            return Err(RunError::UnknownCondition {
                experiment: config.name.clone(),
                name: unknown.clone(),
                known: known.join(", "),
            });
        }
        Ok(all
            .filter(|&i| names.contains(&config.evaluation[i].name))
            .collect())
    }
}

/// Runs every condition of `config`, resuming from `OUT/episodes.jsonl`.
pub fn run_experiment(
    config: &ExperimentConfig,
    paths: &RunPaths,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<ExperimentOutcome, RunError> {
    run_experiment_in(config, paths, RunScope::default(), progress)
}

/// Runs the part `scope` of a run of `config`: the stages it names, of the whole run or
/// of one shard (whose episodes go to `OUT/episodes.shard-I-of-N.jsonl`, see
/// [`crate::shard`]), resuming what an earlier run of the same part finished. The
/// outcome holds the episodes evaluated (none for [`Stage::Train`]), the shard's only
/// for a shard.
pub fn run_experiment_in(
    config: &ExperimentConfig,
    paths: &RunPaths,
    scope: RunScope,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<ExperimentOutcome, RunError> {
    let started = Instant::now();
    paths.check_backends(config)?;
    // Unknown objects are reported before anything is written, so that the corrected
    // config can use the same results folder.
    let training_objects = objects(config, &training_env_config(config, paths)?)?;
    let selected = scope.condition_indices(config)?;
    if let (Some(record), true) = (
        &paths.record,
        scope.shard.is_some() || scope.stage != Stage::All || scope.conditions.is_some(),
    ) {
        return Err(file_err(
            record,
            "--record writes the stream of a whole run, training and evaluation: it cannot \
             be combined with --shard, --stage or --conditions",
        ));
    }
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
    let _folder = claim_folder(config, &paths.out_dir, scope.shard)?;
    if scope.stage == Stage::Train {
        train_only(config, paths, scope.shard, &selected, progress)?;
        return Ok(ExperimentOutcome {
            summaries: Vec::new(),
            episodes: Vec::new(),
        });
    }
    let results_path = match scope.shard {
        Some(shard) => shard.results_path(&paths.out_dir),
        None => paths.out_dir.join("episodes.jsonl"),
    };
    let previous = finished_episodes(&results_path, &config.name)?;
    check_recording(config, paths, &results_path, &previous)?;
    let run = Run {
        paths,
        scope,
        progress,
        recorder,
        results: ResultsFile::open(&results_path)?,
        previous,
    };
    let (mut summaries, mut all) = (Vec::new(), Vec::new());
    // Conditions with the same training setup share one training (and its models).
    let mut trainings: Vec<(TrainingSetup, Trained)> = Vec::new();
    let mut training_flops = Vec::new();
    for index in selected {
        let condition_started = Instant::now();
        let condition_config = config.for_condition(index);
        let ids = condition_config.training_setup();
        let (slot, train_secs) = match trainings.iter().position(|(k, _)| *k == ids) {
            Some(slot) => (slot, 0.0),
            None => {
                let continual = config.evaluation[index].continual.is_some();
                let key = ids.key(config);
                let mut trained = run.models(&condition_config, continual, &key)?;
                // The stream holds the first training (all of it comes before any
                // evaluation episode).
                if let (Some(recorder), true) = (&run.recorder, trainings.is_empty()) {
                    recorder
                        .lock()
                        .expect("the recorder lock is never poisoned")
                        .training(&std::mem::take(&mut trained.recorded))?;
                }
                let secs = trained.secs;
                if config.flops.count {
                    // A shard's training may not be assembled yet: the merge writes the
                    // counts then, so a shard neither warns nor writes without them.
                    training_flops.push(match run.scope.shard {
                        Some(_) => crate::training::training_flops(&condition_config, paths)?,
                        None => counted_training(&condition_config, paths)?,
                    });
                    // Written as soon as known, for the reports of a run still going.
                    let counts = training_flops.clone();
                    crate::flops::write_training(&paths.out_dir, &config.name, counts)?;
                }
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

/// The operation counts of `config`'s training, or `None` (and a warning) when its
/// models were trained by a run that did not count.
pub(crate) fn counted_training(
    config: &ExperimentConfig,
    paths: &RunPaths,
) -> Result<Option<crate::flops::TrainingFlops>, RunError> {
    let counts = crate::training::training_flops(config, paths)?;
    if counts.is_none() {
        tracing::warn!(
            experiment = %config.name,
            "the training's operations were not counted: its models were trained before \
             without [flops] count; run with an empty --models-dir to count them"
        );
    }
    Ok(counts)
}

/// Imports every object of `config` (training and every condition) into the asset
/// cache, so that the shards of a run start on a warm cache (and a missing source file
/// is reported before anything is submitted). Returns the number of objects.
pub fn import_assets(config: &ExperimentConfig, paths: &RunPaths) -> Result<usize, RunError> {
    let mut count = 0;
    for index in 0..config.evaluation.len() {
        let condition = config.for_condition(index);
        let training = training_env_config(&condition, paths)?;
        let eval = eval_env_config(&condition, condition.evaluation[index].agent, paths)?;
        for env_config in [training, eval] {
            let names = objects(&condition, &env_config)?;
            count = count.max(object_digests(&env_config, &names)?.len());
        }
    }
    Ok(count)
}

/// [`Stage::Train`]: every training setup of `config`'s conditions `selected`, whole or
/// the shard's objects.
fn train_only(
    config: &ExperimentConfig,
    paths: &RunPaths,
    shard: Option<Shard>,
    selected: &[usize],
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<(), RunError> {
    let mut setups: Vec<TrainingSetup> = Vec::new();
    for &index in selected {
        let condition_config = config.for_condition(index);
        let ids = condition_config.training_setup();
        if setups.contains(&ids) {
            continue;
        }
        let key = ids.key(config);
        setups.push(ids);
        match shard {
            None => drop(train(&condition_config, paths, progress)?),
            Some(shard) => {
                shard_training(&condition_config, &key, paths, shard, progress)?;
            }
        }
    }
    Ok(())
}

/// A shard's training of `config`'s setup, its time recorded for the merge under `key`
/// ([`TrainingSetup::key`]).
fn shard_training(
    config: &ExperimentConfig,
    key: &str,
    paths: &RunPaths,
    shard: Shard,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<f64, RunError> {
    let start = crate::shard::unix_now();
    let secs = train_shard(config, paths, shard, progress)?;
    if secs > 0.0 {
        update_shard_times(&paths.out_dir, &config.name, shard, |times| {
            times
                .training
                .insert(key.to_owned(), [start, crate::shard::unix_now()]);
        })?;
    }
    Ok(secs)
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
    scope: RunScope,
    progress: &'a (dyn Fn(Progress) + Sync),
    recorder: Option<Mutex<crate::record::StreamRecorder>>,
    results: ResultsFile,
    previous: Vec<EpisodeResult>,
}

impl Run<'_> {
    /// The models of `config` (one condition's), trained as the run's scope says; for a
    /// `continual` condition one task after another (the same models either way).
    fn models(
        &self,
        config: &ExperimentConfig,
        continual: bool,
        key: &str,
    ) -> Result<Trained, RunError> {
        let (paths, progress) = (self.paths, self.progress);
        match (self.scope.shard, self.scope.stage) {
            (None, Stage::All) if continual => {
                crate::continual::train_tasks(config, paths, progress)
            }
            (None, Stage::All) => train(config, paths, progress),
            (Some(shard), Stage::All) => {
                let secs = shard_training(config, key, paths, shard, progress)?;
                let trained = load_trained(config, paths, progress)?;
                Ok(Trained { secs, ..trained })
            }
            (_, Stage::Evaluate | Stage::Train) => load_trained(config, paths, progress),
        }
    }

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
        let mut specs = episode_specs(config, index, &objects);
        if let Some(shard) = self.scope.shard {
            specs.retain(|s| shard.holds(s.episode));
        }
        let eval_start = crate::shard::unix_now();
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
        let ran = !todo.is_empty();
        let fresh = match eval.continual {
            None => self.episodes(config, index, stores, &env_config, todo)?,
            Some(_) => self.task_episodes(config, index, stores, &env_config, todo, &objects)?,
        };
        let episodes = in_episode_order(earlier.into_iter().chain(fresh).collect());
        if let (Some(shard), true) = (self.scope.shard, ran) {
            update_shard_times(&self.paths.out_dir, &config.name, shard, |times| {
                let span = [eval_start, crate::shard::unix_now()];
                times.conditions.insert(eval.name.clone(), span);
            })?;
        }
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

    /// [`Self::episodes`] of a continual condition: each task's on the memory after it
    /// (the models of the objects of tasks 0 to t, in task order of `objects`).
    fn task_episodes(
        &self,
        config: &ExperimentConfig,
        index: usize,
        stores: &[Arc<ModelStore>],
        env_config: &EnvConfig,
        todo: Vec<&EpisodeSpec>,
        objects: &[String],
    ) -> Result<Vec<EpisodeResult>, RunError> {
        let order = crate::config::task_order(&config.condition_objects(index, objects));
        let mut by_task: BTreeMap<usize, Vec<&EpisodeSpec>> = BTreeMap::new();
        for spec in todo {
            by_task
                .entry(spec.task.unwrap_or(0))
                .or_default()
                .push(spec);
        }
        let mut fresh = Vec::new();
        for (task, specs) in by_task {
            let memory: Vec<Arc<ModelStore>> = (stores.iter())
                .map(|s| Arc::new(crate::continual::memory_after_task(s, &order, task)))
                .collect();
            fresh.extend(self.episodes(config, index, &memory, env_config, specs)?);
        }
        Ok(fresh)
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
            let (result, recorded) = with_env(self.paths.backend.as_ref(), env_config, |env| {
                let run = crate::engine::evaluate(env, config, stores, spec, record);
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
    paths.check_backends(config)?;
    if config.evaluation[condition].continual.is_some() {
        return Err(RunError::Unsupported(format!(
            "condition '{}' is continual: its episodes are evaluated on the memory after a task; run-episode runs the episodes of the other conditions",
            config.evaluation[condition].name
        )));
    }
    // The condition's own models (its training, checkpoint or patches).
    let config = &config.for_condition(condition);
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
        task: None,
    };
    with_env(paths.backend.as_ref(), &env_config, |env| {
        crate::engine::evaluate(env, config, &trained.stores, &spec, false)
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
    use crate::config::VIEW_FINDER;
    use environment::config::ObjectSource;
    use environment::AgentKind;
    use std::path::PathBuf;

    /// The smallest distant-agent config the key tests vary.
    const DISTANT_CONFIG: &str = "name = \"t\"\n[objects]\nsource = \"builtin\"\n[training]\n\
                                  agent = \"distant\"\n[[evaluation]]\nagent = \"distant\"\n\
                                  rotations = \"evaluation_5\"\n";

    #[test]
    fn saccade_settings_do_not_change_the_model_key() {
        let text = DISTANT_CONFIG;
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
        // So does rendering the meshes whole instead of chunked, and another chunk
        // size rule.
        let whole = EnvConfig {
            render_chunk_m: None,
            ..env.clone()
        };
        let fixed = EnvConfig {
            render_chunk_triangles: None,
            ..env.clone()
        };
        for other in [&whole, &fixed] {
            assert_ne!(
                key(&plain),
                model_path(&plain, &objects, &data, other, Path::new("models"))
            );
        }
    }

    /// Issue 24: the backend is part of the model key (models trained on other images
    /// are never reused), and a MuJoCo config's key and record are as they were.
    #[test]
    fn the_backend_is_in_the_model_key_and_mujoco_keys_are_unchanged() {
        let text = DISTANT_CONFIG;
        let path = Path::new("configs/t.toml");
        let plain = ExperimentConfig::parse(text, path).unwrap();
        let mujoco = ExperimentConfig::parse(
            &format!("{text}[environment]\nbackend = \"mujoco\"\n"),
            path,
        )
        .unwrap();
        let raycast = ExperimentConfig::parse(
            &format!("{text}[environment]\nbackend = \"raycast\"\n"),
            path,
        )
        .unwrap();
        assert_eq!(
            raycast.environment.backend,
            crate::config::BackendKind::Raycast
        );
        let env = EnvConfig::distant(ObjectSource::Builtin, "cache");
        let objects = vec!["mug".to_owned()];
        let data = vec!["d".to_owned()];
        let key = |c: &ExperimentConfig| model_path(c, &objects, &data, &env, Path::new("models"));
        assert_eq!(key(&plain), key(&mujoco));
        assert_ne!(key(&plain), key(&raycast));
        // The default is not written into results-folder records.
        let json = serde_json::to_string(&mujoco).unwrap();
        assert!(!json.contains("environment"), "{json}");
        assert!(serde_json::to_string(&raycast)
            .unwrap()
            .contains("\"raycast\""));
        // Models trained on MuJoCo and evaluated on raycast are MuJoCo's models, and the
        // reverse raycast's.
        let parse = |env: &str| {
            ExperimentConfig::parse(&format!("{text}[environment]\n{env}\n"), path).unwrap()
        };
        let transfer = parse("backend = \"raycast\"\ntrain_backend = \"mujoco\"");
        let reverse = parse("train_backend = \"raycast\"");
        assert_eq!(key(&transfer), key(&plain));
        assert_eq!(key(&reverse), key(&raycast));
        assert_eq!(
            transfer.environment.training(),
            crate::config::BackendKind::Mujoco
        );
        let bad = ExperimentConfig::parse(
            &format!("{text}[environment]\ntrain_backend = \"gl\"\n"),
            path,
        )
        .unwrap_err()
        .to_string();
        assert!(
            bad.contains("train_backend") && bad.contains("mujoco") && bad.contains("raycast"),
            "{bad}"
        );
    }

    /// A run refuses backends other than its config's, naming the key (models would be
    /// filed under the key of a backend that did not train them).
    #[test]
    fn a_run_checks_its_backends_against_the_config() {
        let text = "name = \"t\"\n[objects]\nsource = \"builtin\"\n[training]\n\
                    agent = \"distant\"\n[[evaluation]]\nagent = \"distant\"\n\
                    rotations = \"evaluation_5\"\n[environment]\ntrain_backend = \"raycast\"\n";
        let config = ExperimentConfig::parse(text, Path::new("configs/t.toml")).unwrap();
        let paths = |train: Option<Arc<dyn environment::Backend>>| RunPaths {
            backend: Arc::new(env_raycast::RaycastBackend),
            train_backend: train,
            ycb_dir: None,
            cache_dir: "cache".into(),
            models_dir: "models".into(),
            out_dir: "out".into(),
            record: None,
        };
        // The config's backend is MuJoCo (the default), trained on raycast.
        let err = paths(None).check_backends(&config).unwrap_err().to_string();
        assert!(
            err.contains("backend = \"mujoco\"") && err.contains("raycast backend"),
            "{err}"
        );
        let mut config = config;
        config.environment.backend = crate::config::BackendKind::Raycast;
        config.environment.train_backend = Some(crate::config::BackendKind::Mujoco);
        let err = paths(None).check_backends(&config).unwrap_err().to_string();
        assert!(
            err.contains("train_backend = \"mujoco\"") && err.contains("raycast backend"),
            "{err}"
        );
        config.environment.train_backend = None;
        paths(None).check_backends(&config).unwrap();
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
            backend: Arc::new(env_raycast::RaycastBackend),
            train_backend: None,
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
