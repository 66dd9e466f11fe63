//! What a results folder (`--out`) holds: the finished episodes of `episodes.jsonl`
//! (read for resuming and for interim reports) and the record of each experiment's
//! config (`NAME.config.json`), which a resumed run must match.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use crate::config::ExperimentConfig;
use crate::results::{EpisodeResult, ExperimentSummary};
use crate::run::{condition_label, condition_options, file_err, RunError};

/// The episodes of `experiment` that `OUT/episodes.jsonl` at `results_path` holds (none
/// when the file does not exist); see [`read_finished_episodes`].
pub(crate) fn finished_episodes(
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
pub(crate) fn in_episode_order(mut episodes: Vec<EpisodeResult>) -> Vec<EpisodeResult> {
    episodes.sort_by_key(|r| r.episode);
    episodes.dedup_by_key(|r| r.episode);
    episodes
}

/// A results folder belongs to one version of each experiment's config: resuming with a
/// changed config would mix incomparable episodes.
pub(crate) fn check_config_unchanged(
    config: &ExperimentConfig,
    out_dir: &Path,
) -> Result<(), RunError> {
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
