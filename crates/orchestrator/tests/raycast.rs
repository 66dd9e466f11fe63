//! Issue 24: episode-level runs on the ray-cast backend, which needs no EGL or MuJoCo:
//! the distant agent with hypothesis testing (jumps and their undo), its salience
//! saccades, the surface agent, and two voting LMs, each trained and evaluated on
//! built-in objects. Serial and parallel runs give the same episodes, and the trained
//! models are keyed apart from MuJoCo's.

use std::path::Path;

use orchestrator::config::ExperimentConfig;
use orchestrator::run::{run_experiment, RunPaths};

mod support;
use support::outcome;

fn paths(root: &Path, out: &str) -> RunPaths {
    RunPaths {
        backend: std::sync::Arc::new(env_raycast::RaycastBackend),
        ..support::run_paths(root, out)
    }
}

fn config(training_agent: &str, evaluation: &str, extra: &str) -> ExperimentConfig {
    let text = format!(
        r#"
name = "raycast"
seed = 3
traced_episodes = 0
{extra}
[environment]
backend = "raycast"
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana", "bowl"]
[training]
agent = "{training_agent}"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
[[evaluation]]
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0], [0.0, 200.0, 0.0]]
noise = "full"
terminal = {{ min_eval_steps = 20, max_eval_steps = 50, max_total_steps = 300 }}
{evaluation}
"#
    );
    ExperimentConfig::parse(&text, Path::new("raycast.toml")).unwrap()
}

/// Runs `config` serially and on two threads, checks they agree, and returns the
/// episodes.
fn serial_equals_parallel(config: &ExperimentConfig) -> Vec<orchestrator::results::EpisodeResult> {
    let dir = tempfile::tempdir().unwrap();
    let run = |threads: usize, out: &str| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run_experiment(config, &paths(dir.path(), out), &|_| {}))
            .unwrap()
    };
    let (serial, parallel) = (run(1, "serial"), run(2, "parallel"));
    assert_eq!(serial.episodes.len(), 6);
    let a: Vec<String> = serial.episodes.iter().map(outcome).collect();
    let b: Vec<String> = parallel.episodes.iter().map(outcome).collect();
    assert_eq!(a, b);
    let models: Vec<String> = std::fs::read_dir(dir.path().join("models"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!models.is_empty(), "no model file");
    serial.episodes
}

#[test]
fn distant_agent_with_jumps_runs_on_raycast() {
    let config = config(
        "distant",
        "agent = \"distant\"\nhypothesis_testing = true",
        "",
    );
    let episodes = serial_equals_parallel(&config);
    assert!(episodes.iter().any(|e| e.jumps > 0), "no jump was tried");
    let correct = episodes
        .iter()
        .filter(|e| e.performance.as_str() == "correct")
        .count();
    assert!(correct >= 4, "{correct} of 6 correct");
}

#[test]
fn salience_saccades_run_on_raycast() {
    let config = config(
        "distant",
        "agent = \"distant\"\nhypothesis_testing = false\ndistant_policy = \"salience_saccades\"",
        "",
    );
    serial_equals_parallel(&config);
}

#[test]
fn surface_agent_runs_on_raycast() {
    let config = config(
        "surface",
        "agent = \"surface\"\nhypothesis_testing = true",
        "",
    );
    serial_equals_parallel(&config);
}

#[test]
fn two_voting_lms_run_on_raycast() {
    let config = config(
        "distant",
        "agent = \"distant\"\nhypothesis_testing = false",
        "[patches]\ncount = 2",
    );
    let episodes = serial_equals_parallel(&config);
    assert!(
        episodes.iter().all(|e| e.lm_steps.len() == 2),
        "two LMs per episode"
    );
}
