//! Floating-point operation counts of a run (ALGORITHM.md 8.10), when `[flops] count =
//! true`: each evaluation episode's counts are in its result (`EpisodeResult::flops`);
//! a training's are written beside its model file as `MODEL.flops.json` and copied into
//! the results folder as `OUT/NAME.training-flops.json`, one entry per model file.

use std::path::{Path, PathBuf};

use cmp_messages::flops::Flops;
use serde::{Deserialize, Serialize};

use crate::setup::{file_err, RunError};

/// The counts of one training: every training episode's sensor module, motor system and
/// learning, summed (8.8: training FLOPs are the sum over the training episodes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingFlops {
    /// The model file the training wrote (its name in the models folder).
    pub model: String,
    /// Objects learned.
    pub objects: usize,
    /// Training episodes counted.
    pub episodes: usize,
    /// Their summed counts.
    pub flops: Flops,
}

/// Where a training's counts are kept beside its model file `model`: `MODEL.flops.json`.
pub fn beside_model(model: &Path) -> PathBuf {
    let mut name = model.file_name().unwrap_or_default().to_os_string();
    name.push(".flops.json");
    model.with_file_name(name)
}

/// The results folder's copy of the run's training counts: `OUT/NAME.training-flops.json`.
pub fn in_results(out_dir: &Path, experiment: &str) -> PathBuf {
    out_dir.join(format!("{experiment}.training-flops.json"))
}

/// Writes `counts` as JSON to `path`, atomically.
pub fn write<T: Serialize>(path: &Path, counts: &T) -> Result<(), RunError> {
    let json = serde_json::to_string_pretty(counts).expect("counts serialise");
    safe_write::write_atomic(path, json.as_bytes()).map_err(|e| file_err(path, e))
}

/// Reads a training's counts written by [`write`]; `None` when there is no such file.
pub fn read(path: &Path) -> Result<Option<TrainingFlops>, RunError> {
    read_json(path, "a training's operation counts")
}

/// The JSON `T` at `path` (`what` names it in the error), `None` when there is no such
/// file.
fn read_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    what: &str,
) -> Result<Option<T>, RunError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(file_err(path, e)),
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| file_err(path, format!("not {what} ({e}); delete it to count again")))
}

/// The counts of a training from its objects' counts (`None` if any object's is
/// missing: it was trained by a run that did not count).
pub fn sum_objects(model: &Path, objects: &[Option<TrainingFlops>]) -> Option<TrainingFlops> {
    let mut total = TrainingFlops {
        model: model.file_name()?.to_string_lossy().into_owned(),
        objects: 0,
        episodes: 0,
        flops: Flops::default(),
    };
    for o in objects {
        let o = o.as_ref()?;
        total.objects += o.objects;
        total.episodes += o.episodes;
        total.flops.add(&o.flops);
    }
    Some(total)
}

/// Writes the run's training counts, those that were counted, into
/// `OUT/NAME.training-flops.json`, beside the counts an earlier run of the experiment
/// wrote there for other model files (a run of some conditions counts only their
/// trainings); nothing when none was counted (the report then says how to count them).
pub fn write_training(
    out_dir: &Path,
    experiment: &str,
    counts: Vec<Option<TrainingFlops>>,
) -> Result<(), RunError> {
    let counted: Vec<TrainingFlops> = counts.into_iter().flatten().collect();
    if counted.is_empty() {
        return Ok(());
    }
    let path = in_results(out_dir, experiment);
    let mut all = read_training(&path)?;
    all.retain(|earlier| counted.iter().all(|c| c.model != earlier.model));
    all.extend(counted);
    write(&path, &all)
}

/// The counts [`write_training`] wrote to `path`; none when there is no such file.
pub fn read_training(path: &Path) -> Result<Vec<TrainingFlops>, RunError> {
    Ok(read_json(path, "a list of trainings' operation counts")?.unwrap_or_default())
}

/// Writes the counts of one object's training (`episodes` episodes) beside its
/// checkpoint `file`, when they were counted; the training's total is summed from these.
pub(crate) fn write_object(
    file: &Path,
    object: &str,
    episodes: usize,
    flops: Option<Flops>,
) -> Result<(), RunError> {
    let Some(flops) = flops else {
        return Ok(());
    };
    let counts = TrainingFlops {
        model: object.to_owned(),
        objects: 1,
        episodes,
        flops,
    };
    write(&beside_model(file), &counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn counts(model: &str, sensor_module: u64) -> TrainingFlops {
        TrainingFlops {
            model: model.to_owned(),
            objects: 1,
            episodes: 2,
            flops: Flops {
                sensor_module,
                ..Flops::default()
            },
        }
    }

    /// A run of some conditions writes its trainings' counts beside the other model
    /// files' that an earlier run wrote, and replaces those of the same model file.
    #[test]
    fn training_counts_of_other_models_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        write_training(out, "e", vec![Some(counts("a", 1)), Some(counts("b", 2))]).unwrap();
        write_training(out, "e", vec![Some(counts("b", 3)), None]).unwrap();
        write_training(out, "e", vec![None]).unwrap();
        let read = read_training(&in_results(out, "e")).unwrap();
        assert_eq!(read, vec![counts("a", 1), counts("b", 3)]);
        std::fs::write(in_results(out, "e"), "{").unwrap();
        let err = write_training(out, "e", vec![Some(counts("c", 1))]).unwrap_err();
        assert!(err.to_string().contains("e.training-flops.json"), "{err}");
    }
}
