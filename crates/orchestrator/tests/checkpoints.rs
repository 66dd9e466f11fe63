//! Issue 21, few-shot learning (ALGORITHM.md 8.8): a training with `[training]
//! checkpoints` also writes the models after the first epochs, as model files of their
//! own, and those are the very files a training of only those epochs writes; a
//! condition with `checkpoint = n` is evaluated on them. On the ray-cast backend (no
//! EGL or MuJoCo needed).

use std::path::{Path, PathBuf};

use learning_module::ModelStore;
use orchestrator::config::ExperimentConfig;
use orchestrator::run::{run_experiment, RunPaths};
use orchestrator::training::train;

mod support;

fn paths(root: &Path, out: &str) -> RunPaths {
    RunPaths {
        backend: std::sync::Arc::new(env_raycast::RaycastBackend),
        ..support::run_paths(root, out)
    }
}

/// Two built-in objects, three training rotations (epochs), short spiral scans.
fn config(training_extra: &str, evaluation: &str) -> ExperimentConfig {
    let text = format!(
        r#"
name = "fewshot"
seed = 5
traced_episodes = 0
[environment]
backend = "raycast"
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana"]
[training]
agent = "distant"
rotations = "training_first_3"
num_exploratory_steps = 120
{training_extra}
{evaluation}
"#
    );
    ExperimentConfig::parse(&text, Path::new("fewshot.toml")).unwrap()
}

const ONE_CONDITION: &str = r#"
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "none"
hypothesis_testing = false
terminal = { min_eval_steps = 10, max_eval_steps = 30, max_total_steps = 100 }
"#;

/// The model files in `dir`, sorted.
fn model_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "tbsm"))
        .collect();
    files.sort();
    files
}

fn points(path: &Path) -> Vec<usize> {
    let store = ModelStore::load(path).unwrap();
    store.models().iter().map(|m| m.len()).collect()
}

#[test]
fn checkpoints_are_the_models_of_the_first_epochs() {
    let dir = tempfile::tempdir().unwrap();
    let checkpointed = config("checkpoints = [1, 2]", ONE_CONDITION);
    let full = paths(&dir.path().join("a"), "out");
    train(&checkpointed, &full, &|_| {}).unwrap();
    let written = model_files(&full.models_dir);
    assert_eq!(
        written.len(),
        3,
        "the full models and two checkpoints: {written:?}"
    );
    // No checkpoint folder is left behind.
    let left: Vec<_> = std::fs::read_dir(&full.models_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert!(left.is_empty(), "{left:?}");

    let mut sizes = Vec::new();
    for epochs in [1, 2, 3] {
        // A training of only the first `epochs` rotations, in a models folder of its own.
        let alone = paths(&dir.path().join(format!("e{epochs}")), "out");
        let fewer = config(&format!("epochs = {epochs}"), ONE_CONDITION);
        train(&fewer, &alone, &|_| {}).unwrap();
        let [file] = model_files(&alone.models_dir).try_into().unwrap();
        let twin = full.models_dir.join(file.file_name().unwrap());
        assert!(
            twin.is_file(),
            "{} was not written by the checkpointed training",
            twin.display()
        );
        assert_eq!(
            std::fs::read(&file).unwrap(),
            std::fs::read(&twin).unwrap(),
            "epochs {epochs}"
        );
        sizes.push(points(&file));
    }
    // Each epoch adds points to every object.
    for w in sizes.windows(2) {
        assert!(w[0].iter().zip(&w[1]).all(|(a, b)| a < b), "{sizes:?}");
    }
}

#[test]
fn a_condition_with_a_checkpoint_is_evaluated_on_its_models() {
    let dir = tempfile::tempdir().unwrap();
    let conditions = format!(
        "{}name = \"after_1\"\ncheckpoint = 1\n{}name = \"after_3\"\ncheckpoint = 3\n",
        ONE_CONDITION, ONE_CONDITION
    );
    let both = config("checkpoints = [1]", &conditions);
    let run = paths(dir.path(), "out");
    let outcome = run_experiment(&both, &run, &|_| {}).unwrap();
    assert_eq!(outcome.episodes.len(), 4);
    // One training wrote both model files; checkpoint 3 is the full training.
    assert_eq!(model_files(&run.models_dir).len(), 2);
    assert!(outcome.summaries[0].train_secs > 0.0);
    assert_eq!(outcome.summaries[1].train_secs, 0.0);
    // The first condition's episodes are those of a run trained on one epoch alone.
    let one = config(
        "epochs = 1",
        &ONE_CONDITION.replace("[[evaluation]]", "[[evaluation]]\nname = \"after_1\""),
    );
    let alone = run_experiment(&one, &paths(&dir.path().join("alone"), "out"), &|_| {}).unwrap();
    let a: Vec<String> = outcome.episodes[..2].iter().map(support::outcome).collect();
    let b: Vec<String> = alone.episodes.iter().map(support::outcome).collect();
    assert_eq!(a, b);
}

#[test]
fn checkpoints_outside_the_rotations_are_refused_naming_the_key() {
    let bad = [
        (
            "checkpoints = [2, 1]",
            ONE_CONDITION.to_string(),
            "training.checkpoints",
        ),
        (
            "checkpoints = [3]",
            ONE_CONDITION.to_string(),
            "training.checkpoints",
        ),
        ("epochs = 4", ONE_CONDITION.to_string(), "training.epochs"),
        (
            "epochs = 1\ncheckpoints = [1]",
            ONE_CONDITION.to_string(),
            "training.checkpoints",
        ),
        (
            "checkpoints = [1]",
            format!("{ONE_CONDITION}checkpoint = 2\n"),
            "evaluation.checkpoint",
        ),
    ];
    for (training, evaluation, key) in bad {
        let text = format!(
            "name = \"f\"\n[objects]\nsource = \"builtin\"\n[training]\nagent = \"distant\"\nrotations = \"training_first_3\"\n{training}\n{evaluation}"
        );
        let err = ExperimentConfig::parse(&text, Path::new("f.toml")).unwrap_err();
        let message = err.to_string();
        assert!(
            message.contains(key),
            "{training} / {evaluation}: {message}"
        );
    }
}

/// Issue 21, Fig. 5: a condition with a `training` table of its own is evaluated on
/// models trained as it says, beside the experiment's.
#[test]
fn a_condition_with_its_own_training_gets_its_own_models() {
    let dir = tempfile::tempdir().unwrap();
    let conditions = format!(
        "{ONE_CONDITION}name = \"distant_models\"\n{}name = \"surface_models\"\nagent = \"surface\"\n\
         training = {{ agent = \"surface\", rotations = \"training_first_3\", num_exploratory_steps = 60 }}\n",
        ONE_CONDITION.replace("agent = \"distant\"\n", "")
    );
    let both = config("", &conditions);
    let run = paths(dir.path(), "out");
    let outcome = run_experiment(&both, &run, &|_| {}).unwrap();
    assert_eq!(outcome.episodes.len(), 4);
    let names: Vec<String> = model_files(&run.models_dir)
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    assert!(names[0].starts_with("builtin-distant-2obj-"), "{names:?}");
    assert!(names[1].starts_with("builtin-surface-2obj-"), "{names:?}");
    // Both trained in this run; each condition has its training time.
    assert!(outcome.summaries.iter().all(|s| s.train_secs > 0.0));
    // A bad value in a condition's training table names it.
    let bad = conditions.replace("num_exploratory_steps = 60", "num_exploratory_steps = 0");
    let text = format!(
        "name = \"f\"\n[objects]\nsource = \"builtin\"\n[training]\nagent = \"distant\"\n{bad}"
    );
    let err = ExperimentConfig::parse(&text, Path::new("f.toml")).unwrap_err();
    assert!(
        err.to_string()
            .contains("evaluation.training.num_exploratory_steps"),
        "{err}"
    );
}

/// A training checkpointed after epochs 1 and 2, with two conditions: `after_1` on the
/// first epoch's models and `after_3` on the full training's.
fn after_1_and_after_3() -> ExperimentConfig {
    let conditions = format!(
        "{ONE_CONDITION}name = \"after_1\"\ncheckpoint = 1\n{ONE_CONDITION}name = \"after_3\"\n"
    );
    config("checkpoints = [1, 2]", &conditions)
}

/// A sharded run of a checkpointed training merges to the unsharded run's model files,
/// although the merge writes the earlier epochs' models (and removes their checkpoints)
/// before the full models; the same state as a training killed between the two.
#[test]
fn sharded_checkpoints_merge_to_the_unsharded_model_files() {
    use orchestrator::run::{run_experiment_in, RunScope, Stage};
    use orchestrator::shard::Shard;
    let both = after_1_and_after_3();
    let dir = tempfile::tempdir().unwrap();
    let whole = paths(&dir.path().join("whole"), "out");
    let unsharded = run_experiment(&both, &whole, &|_| {}).unwrap();
    let sharded = paths(&dir.path().join("sharded"), "out");
    // Every shard trains, then every shard evaluates (as the Slurm jobs do).
    for stage in [Stage::Train, Stage::Evaluate] {
        for i in 0..2 {
            let scope = RunScope {
                shard: Some(Shard::new(i, 2).unwrap()),
                stage,
                ..RunScope::default()
            };
            run_experiment_in(&both, &sharded, scope, &|_| {}).unwrap();
        }
    }
    let merged = orchestrator::merge::merge_experiment("fewshot", &sharded).unwrap();
    let (a, b) = (
        model_files(&whole.models_dir),
        model_files(&sharded.models_dir),
    );
    assert_eq!(a.len(), 3, "{a:?}");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.file_name(), y.file_name());
        assert_eq!(
            std::fs::read(x).unwrap(),
            std::fs::read(y).unwrap(),
            "{}",
            x.display()
        );
    }
    let outcome = |e: &Vec<orchestrator::results::EpisodeResult>| -> Vec<String> {
        e.iter().map(support::outcome).collect()
    };
    assert_eq!(outcome(&merged.episodes), outcome(&unsharded.episodes));
}

/// `--conditions`: a run of some conditions trains for and evaluates only those, in the
/// whole run's folder; a later whole run resumes it (the finished condition is not run
/// again) and ends with the episodes of an uninterrupted whole run. A name the config
/// does not have is refused, naming the config's conditions, before anything is written.
#[test]
fn a_run_of_some_conditions_is_part_of_the_whole_run() {
    use orchestrator::run::{run_experiment_in, Progress, RunError, RunScope};
    use std::sync::Mutex;
    let both = after_1_and_after_3();
    let dir = tempfile::tempdir().unwrap();
    let whole = paths(&dir.path().join("whole"), "out");
    let uninterrupted = run_experiment(&both, &whole, &|_| {}).unwrap();
    let parts = paths(&dir.path().join("parts"), "out");
    let scope = |names: &[&str]| RunScope {
        conditions: Some(names.iter().map(|n| n.to_string()).collect()),
        ..RunScope::default()
    };
    let err = run_experiment_in(&both, &parts, scope(&["after_2"]), &|_| {}).unwrap_err();
    assert!(matches!(err, RunError::UnknownCondition { .. }), "{err}");
    assert!(
        err.to_string()
            .contains("has no condition 'after_2' (its conditions: after_1, after_3)"),
        "{err}"
    );
    assert!(
        !parts.out_dir.exists(),
        "nothing is written for a refused run"
    );
    let first = run_experiment_in(&both, &parts, scope(&["after_3"]), &|_| {}).unwrap();
    assert_eq!(first.summaries.len(), 1);
    assert!(first.episodes.iter().all(|e| e.condition == "after_3"));
    assert!(!first.episodes.is_empty());
    let started = Mutex::new(Vec::new());
    let record = |p: Progress| {
        if let Progress::ConditionStarted { name, done, .. } = p {
            started.lock().unwrap().push((name, done));
        }
    };
    let resumed = run_experiment(&both, &parts, &record).unwrap();
    let started = started.into_inner().unwrap();
    assert_eq!(started.len(), 2, "{started:?}");
    assert_eq!(started[0].1, 0, "after_1 had not run: {started:?}");
    assert_eq!(
        started[1].1,
        first.episodes.len(),
        "after_3 resumed: {started:?}"
    );
    let outcome = |e: &Vec<orchestrator::results::EpisodeResult>| -> Vec<String> {
        e.iter()
            .map(|e| format!("{} {}", e.condition, support::outcome(e)))
            .collect()
    };
    assert_eq!(outcome(&resumed.episodes), outcome(&uninterrupted.episodes));
}
