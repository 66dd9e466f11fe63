//! The whole loop on real YCB meshes from `../shared/ycb` (issue 6, for CI): a tiny
//! config of 3 objects and 2 rotations is trained and evaluated end to end, and the
//! outcome file `episodes.jsonl` is checked line by line.
//!
//! Needs MuJoCo: renders with env-mujoco, so it runs only with the orchestrator's
//! `mujoco` feature (on by default; its `[[test]]` entry requires it).

use std::collections::BTreeSet;
use std::path::Path;

use orchestrator::config::ExperimentConfig;
use orchestrator::results::{EpisodeResult, ExperimentSummary};
use orchestrator::run::{run_experiment, RunPaths};

mod support;
use support::{run_paths, ycb_dir};

const CONFIG: &str = r#"
name = "ycb_tiny"
seed = 3
traced_episodes = 0
[objects]
source = "ycb"
list = "custom"
names = ["mug", "banana", "tomato_soup_can"]
[training]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 10.0, 0.0], [0.0, 80.0, 0.0]]
noise = "location"
hypothesis_testing = true
terminal = { min_eval_steps = 20, max_eval_steps = 60, max_total_steps = 600 }
"#;

#[test]
fn a_tiny_ycb_experiment_runs_end_to_end_and_writes_its_outcome_file() {
    let dir = tempfile::tempdir().unwrap();
    let config = ExperimentConfig::parse(CONFIG, Path::new("ycb_tiny.toml")).unwrap();
    let paths = RunPaths {
        ycb_dir: Some(ycb_dir()),
        ..run_paths(dir.path(), "out")
    };
    let run = run_experiment(&config, &paths, &|_| {}).unwrap();

    // One line per episode (3 objects x 2 rotations), each a complete result.
    let text = std::fs::read_to_string(paths.out_dir.join("episodes.jsonl")).unwrap();
    let lines: Vec<EpisodeResult> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    assert_eq!(lines.len(), 6);
    let episodes: BTreeSet<usize> = lines.iter().map(|r| r.episode).collect();
    assert_eq!(episodes, (0..6).collect());
    let shown: BTreeSet<(&str, usize)> =
        lines.iter().map(|r| (r.object.as_str(), r.epoch)).collect();
    assert_eq!(shown.len(), 6);
    for r in &lines {
        assert_eq!(r.experiment, "ycb_tiny");
        assert!(
            ["match", "no_match", "time_out"].contains(&r.terminal_state.as_str()),
            "{r:?}"
        );
        assert!(r.matching_steps > 0 && r.matching_steps <= 60, "{r:?}");
        assert!(r.env_steps <= 600, "{r:?}");
        assert_eq!(r.lm_steps, vec![r.matching_steps]);
        support::assert_timings_fit_the_episode(r);
        if r.performance.is_correct() {
            assert!(
                r.rotation_error_deg.is_some(),
                "a correct episode has an error"
            );
        }
    }
    // The pose is found too, up to a half turn: measured at this seed, the tomato soup
    // can 3.0 and 8.0 degrees, the mug 0.3 and 171.7, the banana 179.8 and 179.0 (both
    // near-symmetric under a half turn, which the noisy patch cannot tell apart). So
    // every error is within 15 degrees of 0 or 180; a wrong rotation convention or
    // frame gives errors near 90.
    for r in &lines {
        if let Some(e) = r.rotation_error_deg {
            assert!(
                e.min(180.0 - e) < 15.0,
                "{} at epoch {}: {e} deg",
                r.object,
                r.epoch
            );
        }
    }
    // The loop recognises these three distinct objects (near the training rotations,
    // location noise only); a broken stage anywhere drops this far below.
    let correct = lines.iter().filter(|r| r.performance.is_correct()).count();
    assert!(correct >= 5, "{correct} of 6 correct: {lines:#?}");

    // The summary agrees with the file.
    let summary: &ExperimentSummary = &run.summaries[0];
    assert_eq!(summary.episodes, 6);
    assert!((summary.accuracy_pct - 100.0 * correct as f64 / 6.0).abs() < 1e-9);
    // Training ran here (no cached models) and took at most the whole run's time.
    assert!(
        summary.train_secs > 0.0 && summary.train_secs <= summary.wall_secs,
        "{summary:#?}"
    );
}

/// The same loop with Monty HEAD's salience saccades (ALGORITHM.md 7.4b) instead of the
/// random walk: the agent looks where the view finder proposes, so the sensed point
/// jumps far farther per step than on the 5-degree walk, and the three objects are
/// still recognised.
#[test]
fn the_tiny_ycb_experiment_recognises_its_objects_with_salience_saccades() {
    let run_with = |text: &str, root: &Path| {
        let config = ExperimentConfig::parse(text, Path::new("ycb_tiny.toml")).unwrap();
        let paths = RunPaths {
            ycb_dir: Some(ycb_dir()),
            record: Some(root.join("run.jsonl")),
            ..run_paths(root, "out")
        };
        let run = run_experiment(&config, &paths, &|_| {}).unwrap();
        let step = support::median_lm0_step_m(&root.join("run.jsonl"));
        (config, run, step)
    };
    let walk_dir = tempfile::tempdir().unwrap();
    let (_, _, walk_step) = run_with(CONFIG, walk_dir.path());
    let dir = tempfile::tempdir().unwrap();
    let text = CONFIG.replace(
        "hypothesis_testing = true",
        "hypothesis_testing = true\ndistant_policy = \"salience_saccades\"",
    );
    let (config, run, saccade_step) = run_with(&text, dir.path());
    let summary: &ExperimentSummary = &run.summaries[0];
    assert_eq!(summary.episodes, 6);
    // At least 4 of 6: with independent sensor-noise streams (issue 19) this seed gives 4
    // (tomato_soup_can times out on the mug), seeds 1, 2, 4-9 give 5 or 6 (50 of 54 over
    // seeds 1-9, against 47 of 54 with the old shared stream); a broken stage gives
    // 2 or fewer.
    assert!(summary.accuracy_pct >= 66.0, "{summary:#?}");
    let options = orchestrator::run::condition_options(&config, 0);
    assert!(options.contains("salience saccades"), "{options}");
    support::assert_saccades_outpace_the_walk(saccade_step, walk_step);
}

/// Issue 22 item 5: an object the YCB directory does not have is reported with the
/// nearest name before anything is written, so the results folder stays free for the
/// corrected config.
#[test]
fn an_unknown_ycb_object_is_named_before_the_results_folder_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let text = CONFIG.replace("\"banana\"", "\"bananna\"");
    let config = ExperimentConfig::parse(&text, Path::new("ycb_tiny.toml")).unwrap();
    let paths = RunPaths {
        ycb_dir: Some(ycb_dir()),
        ..run_paths(dir.path(), "out")
    };
    let Err(err) = run_experiment(&config, &paths, &|_| {}) else {
        panic!("an unknown object ran");
    };
    let err = err.to_string();
    assert!(err.contains("'bananna' (did you mean 'banana'?)"), "{err}");
    assert!(!paths.out_dir.exists(), "the results folder was written");
}
