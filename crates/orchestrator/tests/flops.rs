//! Issue 21, FLOP counting (ALGORITHM.md 8.10): `[flops] count = true` counts every
//! module's operations without changing any result; each episode carries its counts,
//! and the training's are written beside the model and into the results folder. On the
//! ray-cast backend (no EGL or MuJoCo needed).

use std::path::Path;

use orchestrator::config::ExperimentConfig;
use orchestrator::flops::{in_results, TrainingFlops};
use orchestrator::results::EpisodeResult;
use orchestrator::run::{run_experiment, RunPaths};

mod support;

fn paths(root: &Path) -> RunPaths {
    RunPaths {
        backend: std::sync::Arc::new(env_raycast::RaycastBackend),
        ..support::run_paths(root, "out")
    }
}

/// Two built-in objects, two training rotations, one condition with and one without
/// hypothesis testing.
fn config(count: bool) -> ExperimentConfig {
    config_with(count, "")
}

/// [`config`] with `extra` TOML before the conditions.
fn config_with(count: bool, extra: &str) -> ExperimentConfig {
    let text = format!(
        r#"
name = "flops"
seed = 3
traced_episodes = 0
[environment]
backend = "raycast"
[flops]
count = {count}
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana"]
[training]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
num_exploratory_steps = 100
{extra}
[[evaluation]]
name = "nohyp"
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "none"
hypothesis_testing = false
terminal = {{ min_eval_steps = 10, max_eval_steps = 40, max_total_steps = 120 }}
[[evaluation]]
name = "hyp"
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "none"
hypothesis_testing = true
terminal = {{ min_eval_steps = 10, max_eval_steps = 40, max_total_steps = 120 }}
"#
    );
    ExperimentConfig::parse(&text, Path::new("flops.toml")).unwrap()
}

/// An episode without its counts and timings.
fn comparable(e: &EpisodeResult) -> EpisodeResult {
    EpisodeResult {
        flops: None,
        episode_secs: 0.0,
        lm_step_ms_median: 0.0,
        lm_step_ms_mean: 0.0,
        render_step_ms_median: 0.0,
        sm_step_ms_median: 0.0,
        policy_step_ms_median: 0.0,
        ..e.clone()
    }
}

#[test]
fn counting_changes_no_result_and_counts_every_module() {
    let dir = tempfile::tempdir().unwrap();
    let plain_paths = paths(&dir.path().join("plain"));
    let plain = run_experiment(&config(false), &plain_paths, &|_| {}).unwrap();
    let counted_paths = paths(&dir.path().join("counted"));
    let counted = run_experiment(&config(true), &counted_paths, &|_| {}).unwrap();

    // Off: nothing is counted; on: the same episodes, each with its counts.
    assert!(plain.episodes.iter().all(|e| e.flops.is_none()));
    assert!(!std::fs::exists(in_results(&plain_paths.out_dir, "flops")).unwrap());
    assert_eq!(plain.episodes.len(), counted.episodes.len());
    for (a, b) in plain.episodes.iter().zip(&counted.episodes) {
        assert_eq!(comparable(a), comparable(b));
    }
    for e in &counted.episodes {
        let f = e.flops.expect("a counting run counts every episode");
        assert!(f.sensor_module > 0 && f.lm > 0 && f.motor > 0, "{f:?}");
        assert!(f.lm_search_grid > 0 && f.lm_search_kd_tree > 0, "{f:?}");
        // Inference learns nothing; only hypothesis testing proposes goals.
        assert_eq!(f.learning + f.learning_search_grid, 0);
        if e.condition == "nohyp" {
            assert_eq!(f.gsg, 0);
        }
        assert!(f.total() > f.lm && f.total_kd_tree() > f.lm);
    }
    let hyp: u64 = (counted.episodes.iter())
        .filter(|e| e.condition == "hyp")
        .map(|e| e.flops.unwrap().gsg)
        .sum();
    assert!(hyp > 0, "the hypothesis-testing episodes ran the GSG");

    // The training: 2 objects x 2 rotations, written into the results folder.
    let text = std::fs::read_to_string(in_results(&counted_paths.out_dir, "flops")).unwrap();
    let trainings: Vec<TrainingFlops> = serde_json::from_str(&text).unwrap();
    assert_eq!(trainings.len(), 1, "both conditions share one training");
    let t = &trainings[0];
    assert_eq!((t.objects, t.episodes), (2, 4));
    assert!(t.flops.sensor_module > 0 && t.flops.learning > 0, "{t:?}");
    // The redundancy search: the k-d tree formula counts every query; our grid only
    // the candidates in the 27 cells around each point (cells of the 1 mm threshold,
    // often empty on a short scan).
    assert!(t.flops.learning_search_kd_tree > 0, "{t:?}");
    eprintln!("training counts: {t:?}");
    assert_eq!(
        t.flops.lm + t.flops.voting + t.flops.gsg,
        0,
        "training runs no inference"
    );
    assert!(t.model.ends_with(".tbsm"), "{}", t.model);

    // A second run on the same models finds the training's counts beside them.
    let again = paths(&dir.path().join("counted"));
    let again = RunPaths {
        out_dir: dir.path().join("counted").join("out2"),
        ..again
    };
    run_experiment(&config(true), &again, &|_| {}).unwrap();
    let text = std::fs::read_to_string(in_results(&again.out_dir, "flops")).unwrap();
    let reused: Vec<TrainingFlops> = serde_json::from_str(&text).unwrap();
    assert_eq!(&reused, &trainings);
}

/// A sharded run, trained then evaluated shard by shard and merged, counts what the
/// unsharded run counts: each episode's operations and the training's.
#[test]
fn a_sharded_run_counts_as_the_unsharded_one() {
    use orchestrator::run::{run_experiment_in, RunScope, Stage};
    use orchestrator::shard::Shard;
    let dir = tempfile::tempdir().unwrap();
    let whole = paths(&dir.path().join("whole"));
    let unsharded = run_experiment(&config(true), &whole, &|_| {}).unwrap();
    let sharded = paths(&dir.path().join("sharded"));
    for stage in [Stage::Train, Stage::Evaluate] {
        for i in 0..2 {
            let scope = RunScope {
                shard: Some(Shard::new(i, 2).unwrap()),
                stage,
                ..RunScope::default()
            };
            run_experiment_in(&config(true), &sharded, scope, &|_| {}).unwrap();
        }
    }
    let merged = orchestrator::merge::merge_experiment("flops", &sharded).unwrap();
    let counts = |e: &[EpisodeResult]| -> Vec<_> { e.iter().map(|e| e.flops).collect() };
    assert_eq!(counts(&merged.episodes), counts(&unsharded.episodes));
    let read = |p: &RunPaths| -> Vec<TrainingFlops> {
        let text = std::fs::read_to_string(in_results(&p.out_dir, "flops")).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    assert_eq!(read(&sharded), read(&whole));
    assert_eq!(read(&whole).len(), 1);
}

/// The model files in `dir`, sorted, with their bytes.
fn models(dir: &Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "tbsm"))
        .map(|p| (p.file_name().unwrap().into(), std::fs::read(&p).unwrap()))
        .collect();
    files.sort();
    files
}

/// Counting changes nothing either with burst sampling (4.6), with two voting LMs
/// (section 5), or with noise (whose off-object steps queue displacements): the same
/// episodes and the same model bytes; the votes are counted.
#[test]
fn counting_changes_nothing_with_burst_sampling_voting_and_noise() {
    let burst = r#"
[lm]
hypotheses_updater = "burst_sampling"
evidence_threshold_config = "all"
"#;
    let voting = r#"
[patches]
layout = "paper_grid"
count = 2
[voting]
min_lms_match = 2
"#;
    for (name, extra) in [("burst", burst), ("voting", voting)] {
        let dir = tempfile::tempdir().unwrap();
        let mut runs = Vec::new();
        for count in [false, true] {
            let mut config = config_with(count, extra);
            for e in &mut config.evaluation {
                e.noise = orchestrator::config::NoiseKind::Full;
            }
            let p = paths(&dir.path().join(format!("{count}")));
            let outcome = run_experiment(&config, &p, &|_| {}).unwrap();
            runs.push((outcome.episodes, models(&p.models_dir)));
        }
        let (plain, counted) = (&runs[0], &runs[1]);
        assert_eq!(plain.1, counted.1, "{name}: the same model files");
        assert_eq!(plain.0.len(), counted.0.len());
        for (a, b) in plain.0.iter().zip(&counted.0) {
            assert_eq!(comparable(a), comparable(b), "{name}");
            let f = b.flops.expect("counted");
            assert!(f.lm > 0 && f.lm_search_kd_tree > 0, "{name}: {f:?}");
            if name == "voting" {
                assert!(f.voting > 0, "{name}: two LMs vote: {f:?}");
            }
        }
    }
}
