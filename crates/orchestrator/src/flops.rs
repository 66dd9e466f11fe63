//! Floating-point operation counts of a run (ALGORITHM.md 8.10), when `[flops] count =
//! true`: each evaluation episode's counts are in its result (`EpisodeResult::flops`);
//! a training's are written beside its model file as `MODEL.flops.json` and copied into
//! the results folder as `OUT/NAME.training-flops.json`, one entry per model file.

use std::path::{Path, PathBuf};

use cmp_messages::flops::Flops;
use serde::{Deserialize, Serialize};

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
