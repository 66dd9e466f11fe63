//! Issue 21, continual learning (ALGORITHM.md 8.8, the paper's Fig. 7b): training one
//! object per task into one memory gives the batch-trained model file, byte for byte,
//! and a continual condition evaluates the memory after each task on the objects
//! learned so far; after the last task those are the batch model's episodes. On the
//! ray-cast backend (no EGL or MuJoCo needed).

use std::path::{Path, PathBuf};

use orchestrator::config::ExperimentConfig;
use orchestrator::continual::train_tasks;
use orchestrator::run::{run_experiment, RunPaths};
use orchestrator::training::train;

mod support;

fn paths(root: &Path) -> RunPaths {
    RunPaths {
        backend: std::sync::Arc::new(env_raycast::RaycastBackend),
        ..support::run_paths(root, "out")
    }
}

/// Three built-in objects (`names`), two training rotations, short spiral scans, and
/// `evaluation`.
fn config(names: &str, evaluation: &str) -> ExperimentConfig {
    let text = format!(
        r#"
name = "continual"
seed = 9
traced_episodes = 0
[environment]
backend = "raycast"
[objects]
source = "builtin"
list = "custom"
names = {names}
[training]
agent = "distant"
rotations = "training_first_3"
num_exploratory_steps = 120
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "none"
hypothesis_testing = false
terminal = {{ min_eval_steps = 10, max_eval_steps = 30, max_total_steps = 100 }}
{evaluation}
"#
    );
    ExperimentConfig::parse(&text, Path::new("continual.toml")).unwrap()
}

fn only_model_file(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "tbsm"))
        .collect();
    let [file] = files.try_into().unwrap();
    file
}

#[test]
fn training_task_by_task_writes_the_batch_model_file() {
    // The list order is not the task (alphabetical) order, so each object is learned
    // into a memory holding other objects than in the batch training.
    let config = config(r#"["mug", "banana", "bowl"]"#, "continual = { every = 1 }");
    let dir = tempfile::tempdir().unwrap();
    let (tasks, batch) = (
        paths(&dir.path().join("tasks")),
        paths(&dir.path().join("batch")),
    );
    let by_task = train_tasks(&config, &tasks, &|_| {}).unwrap();
    let at_once = train(&config, &batch, &|_| {}).unwrap();
    let (a, b) = (
        only_model_file(&tasks.models_dir),
        only_model_file(&batch.models_dir),
    );
    assert_eq!(a.file_name(), b.file_name(), "one training setup, one key");
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(by_task.stores[0], at_once.stores[0]);
    let ids: Vec<&str> = by_task.stores[0].object_ids().collect();
    assert_eq!(
        ids,
        ["mug", "banana", "bowl"],
        "the file keeps the object list's order"
    );
}

#[test]
fn a_continual_condition_evaluates_each_task_on_the_objects_learned_so_far() {
    let names = r#"["banana", "bowl", "mug"]"#;
    let dir = tempfile::tempdir().unwrap();
    let mut traced = config(names, "continual = { every = 1 }");
    traced.traced_episodes = 100;
    let continual = run_experiment(&traced, &paths(dir.path()), &|_| {}).unwrap();
    // Each episode's memory held the objects of the tasks so far (its trace's columns).
    for r in &continual.episodes {
        let learned = ["banana", "bowl", "mug"][..=r.task.unwrap()].to_vec();
        assert_eq!(r.trace_objects, learned, "episode {}", r.episode);
    }
    let seen: Vec<(Option<usize>, &str)> = (continual.episodes.iter())
        .map(|r| (r.task, r.object.as_str()))
        .collect();
    assert_eq!(
        seen,
        [
            (Some(0), "banana"),
            (Some(1), "banana"),
            (Some(1), "bowl"),
            (Some(2), "banana"),
            (Some(2), "bowl"),
            (Some(2), "mug")
        ]
    );
    // After the last task the memory is the batch models: the same episodes as a plain
    // condition (same seeds: each task's evaluation is numbered from 0).
    let plain_dir = tempfile::tempdir().unwrap();
    let plain = run_experiment(&config(names, ""), &paths(plain_dir.path()), &|_| {}).unwrap();
    let without_index = |r: &orchestrator::results::EpisodeResult| {
        let s = support::outcome(r);
        s.split_once(' ').unwrap().1.to_owned()
    };
    let last: Vec<String> = continual.episodes[3..].iter().map(without_index).collect();
    let batch: Vec<String> = plain.episodes.iter().map(without_index).collect();
    assert_eq!(last, batch);

    // Every second task, and the last.
    let sparse_dir = tempfile::tempdir().unwrap();
    let sparse = run_experiment(
        &config(names, "continual = { every = 2 }"),
        &paths(sparse_dir.path()),
        &|_| {},
    )
    .unwrap();
    let tasks: Vec<Option<usize>> = sparse.episodes.iter().map(|r| r.task).collect();
    assert_eq!(tasks, [Some(1), Some(1), Some(2), Some(2), Some(2)]);
}

#[test]
fn a_continual_condition_with_several_lms_or_a_checkpoint_is_refused() {
    for (extra, key) in [
        ("continual = { every = 0 }", "evaluation.continual.every"),
        (
            "continual = { every = 1 }\npatches = 2",
            "evaluation.continual",
        ),
        (
            "continual = { every = 1 }\ncheckpoint = 14",
            "evaluation.continual",
        ),
        (
            "continual = { every = 1 }\ntraining = { agent = \"distant\", rotations = \"training_first_3\", checkpoints = [1] }",
            "evaluation.continual",
        ),
    ] {
        let text = format!(
            "name = \"c\"\n[objects]\nsource = \"builtin\"\n[training]\nagent = \"distant\"\n\
             [[evaluation]]\nagent = \"distant\"\nrotations = \"evaluation_5\"\n{extra}\n"
        );
        let err = ExperimentConfig::parse(&text, Path::new("c.toml")).unwrap_err();
        assert!(err.to_string().contains(key), "{extra}: {err}");
    }
}
