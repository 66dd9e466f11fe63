//! Splitting a run into shards that run apart (array tasks of a cluster scheduler) and
//! are merged afterwards into the results of one run.
//!
//! Shard `I` of `N` trains the objects whose index in the experiment's object list is
//! congruent to `I` mod `N` (as per-object checkpoints beside the model file) and runs
//! the evaluation episodes whose index is congruent to `I` mod `N`, appending them to
//! `OUT/episodes.shard-I-of-N.jsonl`. Every episode is seeded by its index, so which
//! shard runs it changes nothing in its result.
//!
//! A results folder records what wrote it: `NAME.config.json` for an unsharded (or
//! merged) run of experiment `NAME`, `NAME.shard-I-of-N.config.json` for each shard. A
//! shard run refuses a folder holding an unsharded run of its experiment, or shards of
//! another `N`; an unsharded run refuses one holding shards not merged yet.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// One shard of a run: index `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Shard {
    index: usize,
    count: usize,
}

/// A shard that cannot be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// Not of the form `I/N` (or `slurm`).
    #[error(
        "--shard {0:?}: expected I/N with 0 <= I < N (e.g. 0/3 is the first of three), or \
         `slurm` to take them from the array task (SLURM_ARRAY_TASK_ID)"
    )]
    Syntax(String),
    /// `N = 0`.
    #[error("--shard {0}/0: a run has at least one shard (N >= 1)")]
    NoShards(usize),
    /// `I >= N`.
    #[error("--shard {index}/{count}: the shard index must be below the number of shards (0 to {last})", last = count - 1)]
    OutOfRange {
        /// The index given.
        index: usize,
        /// The number of shards.
        count: usize,
    },
    /// `--shard slurm` outside an array task, or with unreadable variables.
    #[error("--shard slurm: {0}")]
    Environment(String),
}

impl Shard {
    /// Shard `index` of `count`.
    pub fn new(index: usize, count: usize) -> Result<Self, ShardError> {
        if count == 0 {
            return Err(ShardError::NoShards(index));
        }
        if index >= count {
            return Err(ShardError::OutOfRange { index, count });
        }
        Ok(Self { index, count })
    }

    /// `I/N`, or `slurm` for the array task of the Slurm job this process runs in (see
    /// [`Self::from_slurm`]).
    pub fn parse(text: &str) -> Result<Self, ShardError> {
        if text.trim() == "slurm" {
            return Self::from_slurm(|name| std::env::var(name).ok());
        }
        let syntax = || ShardError::Syntax(text.to_owned());
        let (i, n) = text.split_once('/').ok_or_else(syntax)?;
        let i: usize = i.trim().parse().map_err(|_| syntax())?;
        let n: usize = n.trim().parse().map_err(|_| syntax())?;
        Self::new(i, n)
    }

    /// The shard of a Slurm array task, from `var` (the process environment): index
    /// `SLURM_ARRAY_TASK_ID - SLURM_ARRAY_TASK_MIN` of `SLURM_ARRAY_TASK_COUNT`, so an
    /// array of `--array=0-2` or `1-3` gives shards 0 to 2 of 3. Other schedulers put the
    /// index elsewhere and pass it as `I/N` (see the README).
    pub fn from_slurm(var: impl Fn(&str) -> Option<String>) -> Result<Self, ShardError> {
        let number = |name: &str| -> Result<usize, ShardError> {
            let value = var(name).ok_or_else(|| {
                ShardError::Environment(format!(
                    "{name} is not set: this is not a Slurm array task (submit with \
                     `sbatch --array`, or give the shard as I/N)"
                ))
            })?;
            value.trim().parse().map_err(|_| {
                ShardError::Environment(format!("{name}={value:?} is not a whole number"))
            })
        };
        let id = number("SLURM_ARRAY_TASK_ID")?;
        let count = number("SLURM_ARRAY_TASK_COUNT")?;
        let min = match var("SLURM_ARRAY_TASK_MIN") {
            Some(_) => number("SLURM_ARRAY_TASK_MIN")?,
            None => 0,
        };
        let index = id.checked_sub(min).ok_or_else(|| {
            ShardError::Environment(format!(
                "SLURM_ARRAY_TASK_ID={id} is below SLURM_ARRAY_TASK_MIN={min}"
            ))
        })?;
        Self::new(index, count)
    }

    /// The shard's index, `0..count`.
    pub fn index(self) -> usize {
        self.index
    }

    /// The number of shards.
    pub fn count(self) -> usize {
        self.count
    }

    /// Whether the item (object or episode) of index `i` is this shard's.
    pub fn holds(self, i: usize) -> bool {
        i % self.count == self.index
    }

    /// `I-of-N`, as file names spell it.
    pub fn label(self) -> String {
        format!("{}-of-{}", self.index, self.count)
    }

    /// The shard's results file in `out_dir`: `episodes.shard-I-of-N.jsonl`.
    pub fn results_path(self, out_dir: &Path) -> PathBuf {
        out_dir.join(format!("episodes.shard-{}.jsonl", self.label()))
    }

    /// The shard's record of experiment `experiment`'s config in `out_dir`.
    pub fn config_path(self, out_dir: &Path, experiment: &str) -> PathBuf {
        out_dir.join(format!("{experiment}.shard-{}.config.json", self.label()))
    }

    /// The shard's record of its run times (see [`ShardTimes`]).
    pub fn times_path(self, out_dir: &Path, experiment: &str) -> PathBuf {
        out_dir.join(format!("{experiment}.shard-{}.times.json", self.label()))
    }

    /// The lock file that keeps two processes off the same shard.
    pub fn lock_path(self, out_dir: &Path) -> PathBuf {
        out_dir.join(format!(".shard-{}.lock", self.label()))
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Every shard config record in `out_dir` (`NAME.shard-I-of-N.config.json`): the
/// experiment, the shard and the record's path, sorted.
pub fn all_shard_records(out_dir: &Path) -> std::io::Result<Vec<(String, Shard, PathBuf)>> {
    let mut found = Vec::new();
    let entries = match std::fs::read_dir(out_dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(found),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let entry = entry?;
        let name = entry.file_name();
        let Some((experiment, shard)) = name.to_str().and_then(parse_record_name) else {
            continue;
        };
        found.push((experiment.to_owned(), shard, entry.path()));
    }
    found.sort();
    Ok(found)
}

/// The shards of experiment `experiment` that have a config record in `out_dir`, with
/// the record's path, in shard order.
pub fn shard_records(out_dir: &Path, experiment: &str) -> std::io::Result<Vec<(Shard, PathBuf)>> {
    Ok(all_shard_records(out_dir)?
        .into_iter()
        .filter(|(name, _, _)| name == experiment)
        .map(|(_, shard, path)| (shard, path))
        .collect())
}

/// The experiment and shard of a config record's file name, as
/// [`Shard::config_path`] writes it.
fn parse_record_name(file: &str) -> Option<(&str, Shard)> {
    let (experiment, label) = file.strip_suffix(".config.json")?.rsplit_once(".shard-")?;
    let (i, n) = label.split_once("-of-")?;
    Some((
        experiment,
        Shard::new(i.parse().ok()?, n.parse().ok()?).ok()?,
    ))
}

/// When a shard's stages ran (seconds since the Unix epoch), for the merged summary's
/// run and training times. A resumed stage records its last run only.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ShardTimes {
    /// Each training setup's training (by [`crate::config::TrainingSetup::key`]): start and end.
    #[serde(default)]
    pub training: std::collections::BTreeMap<String, [f64; 2]>,
    /// Each evaluated condition (by name): start and end.
    #[serde(default)]
    pub conditions: std::collections::BTreeMap<String, [f64; 2]>,
}

/// Seconds since the Unix epoch.
pub(crate) fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_bad_ones_are_refused_with_what_was_expected() {
        assert_eq!(Shard::parse("1/3").unwrap(), Shard::new(1, 3).unwrap());
        assert_eq!(Shard::parse(" 0 / 1 ").unwrap().label(), "0-of-1");
        let out_of_range = Shard::parse("3/3").unwrap_err();
        assert_eq!(out_of_range, ShardError::OutOfRange { index: 3, count: 3 });
        assert!(
            out_of_range.to_string().contains("0 to 2"),
            "{out_of_range}"
        );
        assert_eq!(Shard::parse("0/0").unwrap_err(), ShardError::NoShards(0));
        for bad in ["", "1", "a/3", "1/b", "-1/3", "1/3/4"] {
            let e = Shard::parse(bad).unwrap_err();
            assert!(matches!(e, ShardError::Syntax(_)), "{bad}: {e}");
            assert!(e.to_string().contains("I/N"), "{e}");
        }
    }

    #[test]
    fn every_item_belongs_to_exactly_one_shard() {
        let shards: Vec<Shard> = (0..4).map(|i| Shard::new(i, 4).unwrap()).collect();
        for item in 0..37 {
            assert_eq!(shards.iter().filter(|s| s.holds(item)).count(), 1);
        }
        assert!(shards[1].holds(5) && !shards[1].holds(6));
    }

    #[test]
    fn the_slurm_array_task_gives_the_shard() {
        let env = |vars: &'static [(&'static str, &'static str)]| {
            move |name: &str| {
                vars.iter()
                    .find(|(k, _)| *k == name)
                    .map(|(_, v)| (*v).to_owned())
            }
        };
        let zero_based = env(&[
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        assert_eq!(
            Shard::from_slurm(zero_based).unwrap(),
            Shard::new(2, 3).unwrap()
        );
        let one_based = env(&[
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
        ]);
        assert_eq!(
            Shard::from_slurm(one_based).unwrap(),
            Shard::new(2, 3).unwrap()
        );
        let outside = Shard::from_slurm(env(&[])).unwrap_err().to_string();
        assert!(
            outside.contains("SLURM_ARRAY_TASK_ID is not set"),
            "{outside}"
        );
        let garbled = env(&[
            ("SLURM_ARRAY_TASK_ID", "x"),
            ("SLURM_ARRAY_TASK_COUNT", "3"),
        ]);
        let e = Shard::from_slurm(garbled).unwrap_err().to_string();
        assert!(e.contains("SLURM_ARRAY_TASK_ID=\"x\""), "{e}");
    }

    #[test]
    fn shard_records_are_found_by_experiment() {
        let dir = tempfile::tempdir().unwrap();
        for name in [
            "quick.shard-1-of-3.config.json",
            "quick.shard-0-of-3.config.json",
            "quick.config.json",
            "quick.shard-0-of-3.times.json",
            "other.shard-0-of-2.config.json",
            "quick.shard-5-of-3.config.json",
        ] {
            std::fs::write(dir.path().join(name), "{}").unwrap();
        }
        let found: Vec<Shard> = shard_records(dir.path(), "quick")
            .unwrap()
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        assert_eq!(
            found,
            vec![Shard::new(0, 3).unwrap(), Shard::new(1, 3).unwrap()]
        );
        assert!(shard_records(&dir.path().join("none"), "quick")
            .unwrap()
            .is_empty());
    }
}
