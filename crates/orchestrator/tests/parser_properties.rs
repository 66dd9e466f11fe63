//! Issue 22: the orchestrator's parsers, experiment configs and results files
//! (`episodes.jsonl`), on arbitrary bytes and damaged valid files: an error (naming the
//! file, and for configs the line) or a valid result, never a panic;
//! [`byte_mutations::CASES`] cases each. Also the two results-file defects the
//! properties look for: an episode written twice, and a result that is not one of the
//! experiment's episodes.
//!
//! Needs MuJoCo: renders with env-mujoco, so it runs only with the orchestrator's
//! `mujoco` feature (on by default; its `[[test]]` entry requires it).

use std::path::{Path, PathBuf};

use orchestrator::config::ExperimentConfig;
use orchestrator::run::{read_finished_episodes, run_experiment};

mod support;
use support::run_paths;

/// Every config of the repository, as bytes.
fn configs() -> Vec<Vec<u8>> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 5, "{files:?}");
    files.iter().map(|f| std::fs::read(f).unwrap()).collect()
}

const TINY: &str = "name = \"t\"\nseed = 3\n[objects]\nsource = \"builtin\"\nlist = \"custom\"\n\
                    names = [\"mug\", \"banana\"]\n[training]\nagent = \"distant\"\n\
                    rotations = \"custom\"\nrotations_euler_xyz_deg = [[0.0, 0.0, 0.0]]\n\
                    [[evaluation]]\nagent = \"distant\"\nrotations = \"custom\"\n\
                    rotations_euler_xyz_deg = [[0.0, 10.0, 0.0], [0.0, 20.0, 0.0]]\n";

/// The results file of a tiny real run (two objects, two rotations).
fn results_file(root: &Path) -> Vec<u8> {
    let config = ExperimentConfig::parse(TINY, Path::new("t.toml")).unwrap();
    let paths = run_paths(root, "out");
    run_experiment(&config, &paths, &|_| {}).unwrap();
    std::fs::read(paths.out_dir.join("episodes.jsonl")).unwrap()
}

proptest::proptest! {
    #![proptest_config(byte_mutations::config())]

    /// A config that parses passes every check made at load; one that does not gives
    /// an error naming the file.
    #[test]
    fn config_parsing_never_panics(bytes in byte_mutations::damaged(configs())) {
        let text = String::from_utf8_lossy(&bytes);
        match ExperimentConfig::parse(&text, Path::new("configs/x.toml")) {
            Ok(config) => proptest::prop_assert!(!config.evaluation.is_empty()),
            Err(e) => proptest::prop_assert!(e.to_string().contains("configs/x.toml"), "{e}"),
        }
    }
}

#[test]
fn results_file_reading_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let valid = results_file(dir.path());
    let path = Path::new("out/episodes.jsonl");
    let whole = read_finished_episodes(&valid[..], path, "t").unwrap();
    assert_eq!(whole.len(), 4);
    let mut runner = proptest::test_runner::TestRunner::new(byte_mutations::config());
    runner
        .run(&byte_mutations::damaged(vec![valid]), |bytes| {
            match read_finished_episodes(&bytes[..], path, "t") {
                // Damaged lines are skipped (their episodes run again), never invented.
                Ok(read) => proptest::prop_assert!(read.len() <= 5, "{}", read.len()),
                Err(e) => proptest::prop_assert!(e.to_string().contains("episodes.jsonl"), "{e}"),
            }
            Ok(())
        })
        .unwrap();
}

/// An episode written twice would be counted twice: an error naming both lines.
#[test]
fn a_results_file_with_an_episode_twice_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let valid = String::from_utf8(results_file(dir.path())).unwrap();
    let first = valid.lines().next().unwrap();
    let doubled = format!("{valid}{first}\n");
    let err = read_finished_episodes(doubled.as_bytes(), Path::new("e.jsonl"), "t").unwrap_err();
    let err = err.to_string();
    assert!(
        err.contains("line 5 repeats episode") && err.contains("first at line 1"),
        "{err}"
    );

    // The run refuses to resume from it, rather than reporting five episodes of four.
    let out = dir.path().join("out/episodes.jsonl");
    std::fs::write(&out, &doubled).unwrap();
    let config = ExperimentConfig::parse(TINY, Path::new("t.toml")).unwrap();
    let Err(err) = run_experiment(&config, &run_paths(dir.path(), "out"), &|_| {}) else {
        panic!("a doubled episode was counted");
    };
    assert!(err.to_string().contains("repeats episode"), "{err}");
}

/// A result under this experiment's name that is not one of its episodes (another
/// object or rotation at that index) is refused, not counted in the summary.
#[test]
fn a_results_file_with_a_foreign_episode_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let valid = String::from_utf8(results_file(dir.path())).unwrap();
    let changed: String = valid
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            if i == 0 {
                v["rotation_euler_xyz_deg"] = serde_json::json!([0.0, 45.0, 0.0]);
            }
            format!("{v}\n")
        })
        .collect();
    std::fs::write(dir.path().join("out/episodes.jsonl"), changed).unwrap();
    let config = ExperimentConfig::parse(TINY, Path::new("t.toml")).unwrap();
    let Err(err) = run_experiment(&config, &run_paths(dir.path(), "out"), &|_| {}) else {
        panic!("a foreign episode was counted");
    };
    let err = err.to_string();
    assert!(err.contains("not an episode of this experiment"), "{err}");
}
