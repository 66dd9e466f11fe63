//! What the xtask tests share: running the binary, and reading a run's results without
//! what differs between any two runs (timings).

#![allow(dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs `cargo xtask ARGS` (the binary built for the tests).
pub fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .output()
        .expect("the xtask binary runs")
}

/// The episodes of a results file without their timings (wall and step times differ
/// between any two runs), sorted by experiment, condition and episode.
pub fn episodes_without_timings(path: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut episodes: Vec<serde_json::Value> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let mut value: serde_json::Value = serde_json::from_str(l).unwrap();
            let map = value.as_object_mut().unwrap();
            map.retain(|key, _| !(key.ends_with("_secs") || key.contains("_ms_")));
            value
        })
        .collect();
    episodes.sort_by_key(|e| {
        (
            e["experiment"].as_str().unwrap_or("").to_owned(),
            e["condition"].as_str().unwrap_or("").to_owned(),
            e["episode"].as_u64(),
        )
    });
    episodes
}

/// The model files (`*.tbsm`) of a models folder: name and bytes, by name.
pub fn model_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "tbsm"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no model files in {}", dir.display());
    files
}
