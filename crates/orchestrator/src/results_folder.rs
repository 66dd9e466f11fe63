//! What a results folder (`--out`) holds: the finished episodes of `episodes.jsonl`
//! (read for resuming and for interim reports) and the record of each experiment's
//! config (`NAME.config.json`), which a resumed run must match.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::config::ExperimentConfig;
use crate::episode::EpisodeSpec;
use crate::lock::{
    claim_results_folder, lock_results_folder, lock_results_folder_shared, try_lock, Lock,
};
use crate::results::{EpisodeResult, ExperimentSummary};
use crate::setup::{condition_label, condition_options, file_err, RunError};
use crate::shard::{shard_records, Shard, ShardTimes};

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
    let json = config_json(config);
    let stored = std::fs::read_to_string(&path);
    (path, json, stored)
}

/// `config` as the results folder records it.
pub(crate) fn config_json(config: &ExperimentConfig) -> String {
    serde_json::to_string_pretty(config).expect("configs serialise")
}

/// A condition's episodes in episode order, each once.
pub(crate) fn in_episode_order(mut episodes: Vec<EpisodeResult>) -> Vec<EpisodeResult> {
    episodes.sort_by_key(|r| r.episode);
    episodes.dedup_by_key(|r| r.episode);
    episodes
}

/// A results folder belongs to one version of each experiment's config: resuming with a
/// changed config would mix incomparable episodes. `path` is the record
/// (`NAME.config.json`, or a shard's), written when there is none.
pub(crate) fn check_config_record(config: &ExperimentConfig, path: &Path) -> Result<(), RunError> {
    let json = config_json(config);
    match std::fs::read_to_string(path) {
        Ok(previous) if previous == json => Ok(()),
        Ok(_) => Err(file_err(
            path,
            "the config changed since this results folder was written; use another --out or delete the folder",
        )),
        Err(_) => safe_write::write_atomic(path, json.as_bytes()).map_err(|e| file_err(path, e)),
    }
}

/// Takes `out_dir` for a run of `config` (whole, or shard `shard`), returning the locks
/// held while it runs: the folder's own lock (exclusive for a whole run, shared among
/// shards) and a shard's lock of its own. Refuses a folder whose results are of another
/// kind: a shard run one with an unsharded (or merged) run of the experiment or with
/// shards of another count or config; an unsharded run one with shards not merged yet
/// (see [`crate::shard`]). Writes the config record.
pub(crate) fn claim_folder(
    config: &ExperimentConfig,
    out_dir: &Path,
    shard: Option<Shard>,
) -> Result<Vec<Lock>, RunError> {
    let name = &config.name;
    let whole_record = out_dir.join(format!("{name}.config.json"));
    // Shards starting together check and write their records one at a time.
    let _claim = claim_results_folder(out_dir)?;
    let Some(shard) = shard else {
        let folder = lock_results_folder(out_dir)?;
        let shards = shard_records(out_dir, name).map_err(|e| file_err(out_dir, e))?;
        if let (Some((first, path)), false) = (shards.first(), whole_record.is_file()) {
            return Err(file_err(
                path,
                format!(
                    "this results folder holds shard {first} of a sharded run of '{name}', not \
                     merged yet: merge it (`cargo xtask merge {}`), or use another --out",
                    out_dir.display()
                ),
            ));
        }
        check_config_record(config, &whole_record)?;
        return Ok(vec![folder]);
    };
    let folder = lock_results_folder_shared(out_dir)?;
    let shards = shard_records(out_dir, name).map_err(|e| file_err(out_dir, e))?;
    let own = try_lock(
        &shard.lock_path(out_dir),
        &shard.results_path(out_dir),
        "shard results file",
        "--out or --shard",
    )?;
    if whole_record.is_file() {
        return Err(file_err(
            &whole_record,
            format!(
                "this results folder holds an unsharded (or already merged) run of '{name}'; \
                 shard {shard} needs a folder of its run's shards only: use another --out"
            ),
        ));
    }
    let own_record = shard.config_path(out_dir, name);
    for (other, path) in &shards {
        if other.count() != shard.count() {
            return Err(file_err(
                path,
                format!(
                    "this results folder holds shard {other} of a run of '{name}' in {} shards; \
                     shard {shard} is of a run in {}: use another --out",
                    other.count(),
                    shard.count()
                ),
            ));
        }
    }
    check_config_record(config, &own_record)?;
    let json = config_json(config);
    for (other, path) in shards.iter().filter(|(s, _)| *s != shard) {
        if std::fs::read_to_string(path).is_ok_and(|text| text != json) {
            return Err(file_err(
                path,
                format!(
                    "shard {other} of '{name}' ran with another version of the config than \
                     shard {shard}: shards of one run share one config; use another --out"
                ),
            ));
        }
    }
    Ok(vec![folder, own])
}

/// Changes a shard's record of its run times (`NAME.shard-I-of-N.times.json`) by
/// `change`; a record that is missing or unreadable starts afresh.
pub(crate) fn update_shard_times(
    out_dir: &Path,
    experiment: &str,
    shard: Shard,
    change: impl FnOnce(&mut ShardTimes),
) -> Result<(), RunError> {
    let path = shard.times_path(out_dir, experiment);
    let mut times: ShardTimes = std::fs::read(&path)
        .ok()
        .and_then(|bytes| serde_json::from_slice(&bytes).ok())
        .unwrap_or_default();
    change(&mut times);
    let json = serde_json::to_vec_pretty(&times).expect("times serialise");
    safe_write::write_atomic(&path, &json).map_err(|e| file_err(&path, e))
}

/// `OUT/episodes.jsonl` opened for appending: every result is one line written with one
/// `write` call, so results of parallel episodes never interleave.
#[derive(Debug)]
pub(crate) struct ResultsFile {
    path: PathBuf,
    file: Mutex<File>,
}

impl ResultsFile {
    /// Opens (or creates) the file. A run killed mid-write leaves a cut-off last line:
    /// a newline is added first, so the next result stays readable (the cut-off line is
    /// skipped when read, and its episode runs again).
    pub(crate) fn open(path: &Path) -> Result<Self, RunError> {
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(|e| file_err(path, e))?;
        // Only the last byte tells: the results so far were read by the caller already.
        let ends_cut = match file.metadata().map_err(|e| file_err(path, e))?.len() {
            0 => false,
            _ => {
                let mut last = [0u8];
                file.seek(SeekFrom::End(-1))
                    .and_then(|_| file.read_exact(&mut last))
                    .map_err(|e| file_err(path, e))?;
                last[0] != b'\n'
            }
        };
        if ends_cut {
            writeln!(file).map_err(|e| file_err(path, e))?;
        }
        Ok(Self {
            path: path.to_owned(),
            file: Mutex::new(file),
        })
    }

    /// The file's path.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Appends `result` as one line, newline included, in one write.
    pub(crate) fn append(&self, result: &EpisodeResult) -> Result<(), RunError> {
        let mut line = serde_json::to_vec(result).expect("results serialise");
        line.push(b'\n');
        let mut file = self
            .file
            .lock()
            .expect("the results file lock is never poisoned");
        file.write_all(&line)
            .and_then(|_| file.flush())
            .map_err(|e| file_err(&self.path, e))
    }
}

/// An earlier result must be one of the condition's episodes (same object and
/// rotation): anything else is another experiment's result under this name, which
/// would be counted in the summary.
pub(crate) fn check_earlier_episodes(
    earlier: &[EpisodeResult],
    specs: &[EpisodeSpec],
    results_path: &Path,
) -> Result<(), RunError> {
    for r in earlier {
        let expected = specs.iter().find(|s| s.episode == r.episode);
        let same = expected.is_some_and(|s| {
            s.object == r.object
                && s.rotation_deg
                    .iter()
                    .zip(&r.rotation_euler_xyz_deg)
                    .all(|(a, b)| (a - b).abs() <= 1e-9)
        });
        if !same {
            return Err(file_err(
                results_path,
                format!(
                    "holds episode {} of condition '{}' ({} at {:?}), which is not an episode \
                     of this experiment{}: use another --out",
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
    Ok(())
}
