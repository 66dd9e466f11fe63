//! Merging the shards of a run (see [`crate::shard`]) into the results of one run: the
//! model files assembled from every object's checkpoints (the bytes an unsharded
//! training writes) and `OUT/episodes.jsonl` with every episode once, in canonical
//! order (condition, then episode), from which the usual summaries follow. A merge
//! refuses, naming what is wrong, when a shard never ran, when an episode or an object's
//! checkpoint is missing, when shards disagree on the config, or when shards of
//! different counts are mixed; it can be run again (it replaces what it wrote).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::config::ExperimentConfig;
use crate::results::{EpisodeResult, ExperimentSummary};
use crate::results_folder::{
    check_config_record, check_earlier_episodes, config_json, finished_episodes, in_episode_order,
};
use crate::run::ExperimentOutcome;
use crate::setup::{
    condition_label, condition_options, episode_specs, eval_env_config, file_err, objects,
    RunError, RunPaths,
};
use crate::shard::{all_shard_records, shard_records, Shard, ShardTimes};

/// The experiments with shard records in `out_dir`, by name.
pub fn sharded_experiments(out_dir: &Path) -> Result<Vec<String>, RunError> {
    let records = all_shard_records(out_dir).map_err(|e| file_err(out_dir, e))?;
    let mut names: Vec<String> = records.into_iter().map(|(name, _, _)| name).collect();
    names.dedup();
    Ok(names)
}

/// The config the shards of `experiment` in `out_dir` ran with, and their count, after
/// checking that every shard of one count has a record and that all records agree.
pub fn shard_config(
    out_dir: &Path,
    experiment: &str,
) -> Result<(ExperimentConfig, usize), RunError> {
    let records = shard_records(out_dir, experiment).map_err(|e| file_err(out_dir, e))?;
    let Some((first, first_path)) = records.first() else {
        return Err(file_err(
            out_dir,
            format!("holds no shard of '{experiment}' (no {experiment}.shard-I-of-N.config.json)"),
        ));
    };
    let count = first.count();
    if let Some((other, path)) = records.iter().find(|(s, _)| s.count() != count) {
        return Err(file_err(
            path,
            format!(
                "shard {other} is of a run of '{experiment}' in {} shards, but {} is of a run \
                 in {count}: a results folder holds the shards of one run; move one run's \
                 files to another folder",
                other.count(),
                first_path.display()
            ),
        ));
    }
    for index in 0..count {
        let shard = Shard::new(index, count)?;
        if !records.iter().any(|(s, _)| *s == shard) {
            return Err(file_err(
                &shard.config_path(out_dir, experiment),
                format!(
                    "shard {shard} of '{experiment}' never ran (it has no config record): run \
                     it (`run-benchmark ... --shard {shard}`), then merge again"
                ),
            ));
        }
    }
    let read = |path: &PathBuf| std::fs::read_to_string(path).map_err(|e| file_err(path, e));
    let text = read(first_path)?;
    for (other, path) in &records[1..] {
        if read(path)? != text {
            return Err(file_err(
                path,
                format!(
                    "shard {other} of '{experiment}' ran with another version of the config \
                     than shard {first} ({}): shards of one run share one config",
                    first_path.display()
                ),
            ));
        }
    }
    let config = serde_json::from_str(&text)
        .map_err(|e| file_err(first_path, format!("not a config record: {e}")))?;
    Ok((config, count))
}

/// Merges the shards of `experiment` in `paths.out_dir` (see the module doc) and returns
/// the merged run's summaries and episodes. `paths` names the models, assets and YCB
/// folders the shards ran with.
pub fn merge_experiment(experiment: &str, paths: &RunPaths) -> Result<ExperimentOutcome, RunError> {
    let out_dir = &paths.out_dir;
    // Refused while a shard still runs.
    let _folder = crate::lock::lock_results_folder(out_dir)?;
    let (config, count) = shard_config(out_dir, experiment)?;
    let whole_record = out_dir.join(format!("{experiment}.config.json"));
    check_merged_record(&config, &whole_record)?;
    let shards: Vec<Shard> = (0..count)
        .map(|i| Shard::new(i, count))
        .collect::<Result<_, _>>()?;
    let by_shard = shards
        .iter()
        .map(|s| finished_episodes(&s.results_path(out_dir), experiment))
        .collect::<Result<Vec<_>, _>>()?;
    // Every episode is checked to be there before anything is written or removed.
    let per_condition = (0..config.evaluation.len())
        .map(|index| {
            let condition = config.for_condition(index);
            condition_episodes(&condition, index, paths, &shards, &by_shard)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let times = read_times(out_dir, experiment, &shards);
    let mut setups: Vec<crate::config::TrainingSetup> = Vec::new();
    let mut training_flops = Vec::new();
    let (mut summaries, mut all) = (Vec::new(), Vec::new());
    for (index, episodes) in per_condition.into_iter().enumerate() {
        let condition = config.for_condition(index);
        let ids = condition.training_setup();
        // A condition's training is the first of its setup (the later ones share it).
        let training: Vec<[f64; 2]> = if setups.contains(&ids) {
            Vec::new()
        } else {
            crate::training::assemble_models(&condition, paths)?;
            if config.flops.count {
                training_flops.push(crate::run::counted_training(&condition, paths)?);
            }
            let key = ids.key(&config);
            setups.push(ids);
            times
                .iter()
                .filter_map(|t| t.training.get(&key).copied())
                .collect()
        };
        let name = &config.evaluation[index].name;
        let evaluation = times.iter().filter_map(|t| t.conditions.get(name).copied());
        // From the first start to the last end, training included (a shard may have
        // trained and evaluated in one go).
        let wall = span(training.iter().copied().chain(evaluation));
        let options = format!(
            "{}; merged from {count} shards: run time is from the first shard's start to the \
             last one's end (training included), for the last run of each",
            condition_options(&condition, index)
        );
        summaries.push(ExperimentSummary::from_episodes(
            &condition_label(&condition, index),
            &episodes,
            wall,
            span(training.into_iter()),
            &options,
        ));
        all.extend(episodes);
    }
    write_episodes(out_dir, experiment, &all)?;
    crate::flops::write_training(out_dir, experiment, training_flops)?;
    check_config_record(&config, &whole_record)?;
    Ok(ExperimentOutcome {
        summaries,
        episodes: all,
    })
}

/// An earlier merge's record of the config (`NAME.config.json`) must be the shards'.
fn check_merged_record(config: &ExperimentConfig, path: &Path) -> Result<(), RunError> {
    match std::fs::read_to_string(path) {
        Ok(text) if text != config_json(config) => Err(file_err(
            path,
            "records another version of the config than the shards ran with: these are the \
             results of another run; use another --out for one of them",
        )),
        _ => Ok(()),
    }
}

/// Condition `index`'s episodes from the shards' results, each checked to be an episode
/// of the condition in its own shard; an error names the first missing one.
fn condition_episodes(
    config: &ExperimentConfig,
    index: usize,
    paths: &RunPaths,
    shards: &[Shard],
    by_shard: &[Vec<EpisodeResult>],
) -> Result<Vec<EpisodeResult>, RunError> {
    let eval = &config.evaluation[index];
    let env_config = eval_env_config(config, eval.agent, paths)?;
    let specs = episode_specs(config, index, &objects(config, &env_config)?);
    let mut found = BTreeMap::new();
    for (shard, results) in shards.iter().zip(by_shard) {
        let path = shard.results_path(&paths.out_dir);
        let mine: Vec<EpisodeResult> = results
            .iter()
            .filter(|r| r.condition == eval.name)
            .cloned()
            .collect();
        check_earlier_episodes(&mine, &specs, &path)?;
        if let Some(stray) = mine.iter().find(|r| !shard.holds(r.episode)) {
            return Err(file_err(
                &path,
                format!(
                    "holds episode {} of condition '{}', which is not shard {shard}'s: each \
                     shard's file holds its own episodes only",
                    stray.episode, eval.name
                ),
            ));
        }
        found.extend(mine.into_iter().map(|r| (r.episode, r)));
    }
    let missing: Vec<_> = specs
        .iter()
        .filter(|s| !found.contains_key(&s.episode))
        .collect();
    if let Some(first) = missing.first() {
        let shard = shards[first.episode % shards.len()];
        return Err(file_err(
            &shard.results_path(&paths.out_dir),
            format!(
                "episode {} of condition '{}' ({} at {:?}) is missing ({} of {} episodes of \
                 the condition are): run shard {shard} again (it resumes and runs only what \
                 is missing), then merge again",
                first.episode,
                eval.name,
                first.object,
                first.rotation_deg,
                missing.len(),
                specs.len()
            ),
        ));
    }
    Ok(in_episode_order(found.into_values().collect()))
}

/// Each shard's record of its run times (a missing or unreadable one counts as empty).
fn read_times(out_dir: &Path, experiment: &str, shards: &[Shard]) -> Vec<ShardTimes> {
    shards
        .iter()
        .map(|s| {
            std::fs::read(s.times_path(out_dir, experiment))
                .ok()
                .and_then(|bytes| serde_json::from_slice(&bytes).ok())
                .unwrap_or_default()
        })
        .collect()
}

/// From the earliest start to the latest end of `spans`, seconds (0 for none).
fn span(spans: impl Iterator<Item = [f64; 2]>) -> f64 {
    let (start, end) = spans.fold((f64::INFINITY, f64::NEG_INFINITY), |(s, e), [a, b]| {
        (s.min(a), e.max(b))
    });
    if end >= start {
        end - start
    } else {
        0.0
    }
}

/// Writes `OUT/episodes.jsonl` with `episodes` as the results of `experiment`: lines of
/// other experiments are kept as they are, earlier lines of this one (an earlier merge)
/// replaced. Written whole and atomically.
fn write_episodes(
    out_dir: &Path,
    experiment: &str,
    episodes: &[EpisodeResult],
) -> Result<(), RunError> {
    let path = out_dir.join("episodes.jsonl");
    let mut bytes = Vec::new();
    match std::fs::read(&path) {
        Ok(existing) => {
            for line in existing.split(|&b| b == b'\n') {
                let ours = serde_json::from_slice::<EpisodeResult>(line)
                    .is_ok_and(|r| r.experiment == experiment);
                if !ours && !line.iter().all(u8::is_ascii_whitespace) {
                    bytes.extend_from_slice(line);
                    bytes.push(b'\n');
                }
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(file_err(&path, e)),
    }
    for result in episodes {
        bytes.extend(serde_json::to_vec(result).expect("results serialise"));
        bytes.push(b'\n');
    }
    safe_write::write_atomic(&path, &bytes).map_err(|e| file_err(&path, e))
}

/// How far one shard of a run has got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardProgress {
    /// The shard's objects whose models are trained (checkpointed, or in the model file).
    pub objects_trained: usize,
    /// The shard's objects (of the first condition's training setup).
    pub objects: usize,
    /// The shard's episodes in its results file, over all conditions.
    pub episodes_done: usize,
    /// The shard's episodes.
    pub episodes: usize,
}

/// The progress of each of the `count` shards of a run of `config`, from their files in
/// `paths`.
pub fn shard_progress(
    config: &ExperimentConfig,
    paths: &RunPaths,
    count: usize,
) -> Result<Vec<ShardProgress>, RunError> {
    let trained = crate::training::trained_objects(&config.for_condition(0), paths)?;
    let mut specs = Vec::new();
    for (index, eval) in config.evaluation.iter().enumerate() {
        let condition = config.for_condition(index);
        let env_config = eval_env_config(&condition, eval.agent, paths)?;
        specs.extend(episode_specs(
            &condition,
            index,
            &objects(&condition, &env_config)?,
        ));
    }
    (0..count)
        .map(|index| {
            let shard = Shard::new(index, count)?;
            let finished = finished_episodes(&shard.results_path(&paths.out_dir), &config.name)?;
            let mine = |i: &usize| shard.holds(*i);
            Ok(ShardProgress {
                objects_trained: (0..trained.len())
                    .filter(mine)
                    .filter(|&i| trained[i])
                    .count(),
                objects: (0..trained.len()).filter(mine).count(),
                episodes_done: finished.iter().filter(|r| shard.holds(r.episode)).count(),
                episodes: specs.iter().filter(|s| shard.holds(s.episode)).count(),
            })
        })
        .collect()
}
