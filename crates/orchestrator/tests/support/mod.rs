//! Helpers shared by the orchestrator's integration tests (each test file uses a part).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use orchestrator::run::RunPaths;

/// The read-only YCB objects beside the checkout (`../shared/ycb`).
pub fn ycb_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/ycb"))
}

/// Run paths under `root` (asset cache, model cache, results in `root/out`), without
/// YCB objects and without recording; tests set those fields as they need.
pub fn run_paths(root: &Path, out: &str) -> RunPaths {
    RunPaths {
        ycb_dir: None,
        cache_dir: root.join("cache"),
        models_dir: root.join("models"),
        out_dir: root.join(out),
        record: None,
    }
}
