//! Several LMs on the real environment with two built-in objects: every LM learns its own
//! models from its own patch (ALGORITHM.md 3.2), and a recorded multi-LM run replays
//! through the learning modules alone with the same outcomes (STREAM.md).
//!
//! Needs MuJoCo: renders with env-mujoco, so it runs only with the orchestrator's
//! `mujoco` feature (on by default; its `[[test]]` entry requires it).

use std::path::Path;

use learning_module::ModelStore;
use orchestrator::config::ExperimentConfig;
use orchestrator::replay::{run as replay, ReplayOptions};
use orchestrator::run::{run_experiment, RunPaths};
use stream::{Line, StreamReader};

mod support;

const CONFIG: &str = r#"
name = "tiny_2lms"
seed = 11
traced_episodes = 0
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana"]
[training]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
[patches]
count = 2
layout = "paper_grid"
[voting]
min_lms_match = 2
[[evaluation]]
agent = "distant"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "location"
hypothesis_testing = true
terminal = { min_eval_steps = 20, max_eval_steps = 40, max_total_steps = 300 }
"#;

fn paths(root: &Path, record: bool) -> RunPaths {
    RunPaths {
        record: record.then(|| root.join("run.jsonl")),
        ..support::run_paths(root, "out")
    }
}

#[test]
fn every_lm_learns_its_own_models_and_a_recorded_run_replays_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let config = ExperimentConfig::parse(CONFIG, Path::new("tiny_2lms.toml")).unwrap();
    let run = run_experiment(&config, &paths(dir.path(), true), &|_| {}).unwrap();
    assert_eq!(run.episodes.len(), 2);
    // Per-step timings cover every part of the step.
    for e in &run.episodes {
        support::assert_timings_fit_the_episode(e);
    }

    // Two model files, one per LM, each with both objects; the patches are 1 cm apart,
    // so the LMs' models differ but lie in one frame (their centroids nearly agree).
    let mut files: Vec<_> = std::fs::read_dir(dir.path().join("models"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 2, "{files:?}");
    assert!(files[0].to_string_lossy().ends_with("-lm0.tbsm"));
    let stores: Vec<ModelStore> = files.iter().map(|f| ModelStore::load(f).unwrap()).collect();
    for object in ["mug", "banana"] {
        let models: Vec<_> = stores
            .iter()
            .map(|s| s.models().iter().find(|m| m.id() == object).unwrap())
            .collect();
        let centroid = |m: &learning_module::ObjectModel| {
            let n = m.len() as f64;
            m.locations().iter().fold([0.0; 3], |a, p| {
                [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
            })
        };
        assert_ne!(models[0].locations(), models[1].locations(), "{object}");
        let (a, b) = (centroid(models[0]), centroid(models[1]));
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!(d < 0.02, "{object}: centroids {d} m apart");
    }

    // The stream lists both LMs, with every LM's States.
    let file = std::fs::File::open(dir.path().join("run.jsonl")).unwrap();
    let (header, mut reader) = StreamReader::new(std::io::BufReader::new(file)).unwrap();
    assert_eq!(header.lms.len(), 2);
    assert_eq!(header.vote_matrix, Some(vec![vec![1], vec![0]]));
    let mut per_lm = [0usize; 2];
    while let Some(line) = reader.next_line().unwrap() {
        if let Line::State(s) = line {
            per_lm[if s.lm == "LM_0" { 0 } else { 1 }] += 1;
        }
    }
    assert!(per_lm[0] > 100 && per_lm[1] > 100, "{per_lm:?}");

    // Replaying it through two voting LMs gives the run's outcomes.
    let report = replay(&dir.path().join("run.jsonl"), &ReplayOptions::default()).unwrap();
    assert_eq!(report.episodes, 2);
    for (replayed, produced) in report.per_episode.iter().zip(&run.episodes) {
        assert_eq!(replayed.detected_object, produced.detected_object);
        assert_eq!(replayed.steps, produced.matching_steps);
        assert_eq!(
            replayed.terminal_state.as_str(),
            produced.terminal_state,
            "episode {}",
            produced.episode
        );
    }
}

/// The multi-LM loop with Monty HEAD's salience saccades (ALGORITHM.md 7.4b): the agent
/// looks where the view finder proposes (the sensed point jumps several times farther
/// per step than on the 5-degree random walk), both patches' LMs vote, and the two
/// objects are recognised.
#[test]
fn voting_lms_recognise_the_objects_with_salience_saccades() {
    let walk_dir = tempfile::tempdir().unwrap();
    let config = ExperimentConfig::parse(CONFIG, Path::new("tiny_2lms.toml")).unwrap();
    run_experiment(&config, &paths(walk_dir.path(), true), &|_| {}).unwrap();
    let walk_step = support::median_lm0_step_m(&walk_dir.path().join("run.jsonl"));

    let dir = tempfile::tempdir().unwrap();
    let text = CONFIG.replace(
        "hypothesis_testing = true",
        "hypothesis_testing = true\ndistant_policy = \"salience_saccades\"",
    );
    let config = ExperimentConfig::parse(&text, Path::new("tiny_2lms.toml")).unwrap();
    let run = run_experiment(&config, &paths(dir.path(), true), &|_| {}).unwrap();
    assert_eq!(run.episodes.len(), 2);
    for e in &run.episodes {
        assert!(e.performance.is_correct(), "{e:#?}");
        support::assert_timings_fit_the_episode(e);
    }
    let saccade_step = support::median_lm0_step_m(&dir.path().join("run.jsonl"));
    support::assert_saccades_outpace_the_walk(saccade_step, walk_step);
}

/// The environment with every patch blind (its depth image all "missing", so nothing
/// is on the object); the view finder still sees the object, so positioning works.
struct BlindPatches(env_mujoco::MujocoEnv);

impl BlindPatches {
    fn blind(mut obs: environment::Observation) -> environment::Observation {
        for image in obs
            .images
            .iter_mut()
            .filter(|i| i.sensor_id.starts_with("patch"))
        {
            image.depth_m.iter_mut().for_each(|d| *d = 0.0);
        }
        obs
    }
}

impl environment::Environment for BlindPatches {
    type Error = env_mujoco::EnvError;

    fn object_names(&self) -> Vec<String> {
        self.0.object_names()
    }

    fn reset(
        &mut self,
        placement: &environment::ObjectPlacement,
    ) -> Result<environment::Observation, Self::Error> {
        self.0.reset(placement).map(Self::blind)
    }

    fn step(
        &mut self,
        actions: &[cmp_messages::Action],
    ) -> Result<environment::Observation, Self::Error> {
        self.0.step(actions).map(Self::blind)
    }

    fn step_rendering(
        &mut self,
        actions: &[cmp_messages::Action],
        sensor_ids: &[&str],
    ) -> Result<environment::Observation, Self::Error> {
        self.0.step_rendering(actions, sensor_ids).map(Self::blind)
    }

    fn render_sensor(&mut self, sensor_id: &str) -> Result<environment::CameraImage, Self::Error> {
        let mut image = self.0.render_sensor(sensor_id)?;
        if sensor_id.starts_with("patch") {
            image.depth_m.iter_mut().for_each(|d| *d = 0.0);
        }
        Ok(image)
    }

    fn agent_state(&self) -> cmp_messages::AgentState {
        self.0.agent_state()
    }
}

/// ALGORITHM.md 8.9 with several LMs: when no LM ever receives an on-object observation
/// the episode is `patch_off_object` (it used to be a `confused_mlh` time-out).
#[test]
fn a_multi_lm_episode_whose_patches_never_see_the_object_is_patch_off_object() {
    use environment::AgentKind;
    let dir = tempfile::tempdir().unwrap();
    let config = ExperimentConfig::parse(CONFIG, Path::new("tiny_2lms.toml")).unwrap();
    let config = config.for_condition(0);
    let p = paths(dir.path(), false);
    let trained = orchestrator::run::train(&config, &p, &|_| {}).unwrap();
    let env_config = orchestrator::run::eval_env_config(&config, AgentKind::Distant, &p).unwrap();
    let mut env = BlindPatches(env_mujoco::MujocoEnv::new(env_config).unwrap());
    let objects = vec!["mug".to_owned(), "banana".to_owned()];
    let spec = &orchestrator::run::episode_specs(&config, 0, &objects)[0];
    let (result, _) =
        orchestrator::engine::evaluate(&mut env, &config, &trained.stores, spec, false).unwrap();
    assert_eq!(
        result.performance,
        orchestrator::results::Performance::PatchOffObject,
        "{result:?}"
    );
    assert_eq!(result.detected_object, None);
    assert_eq!(result.matching_steps, 0);
}

/// Issue 20: a recorded run, of one LM and of five voting LMs, replays through the
/// same LM-side engine (`learning_module::episode::EpisodeLms`) to the same outcomes:
/// class, terminal state, detected object, matching steps and rotation error. With
/// noise, hypothesis testing and a step limit low enough that some episodes time out.
#[test]
fn a_recorded_run_of_one_or_five_lms_replays_to_the_same_outcomes() {
    let limits = [
        "max_eval_steps = 40, max_total_steps = 300",
        // Time-outs: by matching steps, and by env steps.
        "max_eval_steps = 24, max_total_steps = 300",
        "max_eval_steps = 40, max_total_steps = 27",
    ];
    let mut ends = std::collections::BTreeSet::new();
    for (count, layout, limit) in [
        (1, "paper_grid", limits[0]),
        (5, "monty_cross", limits[0]),
        (1, "paper_grid", limits[1]),
        (5, "monty_cross", limits[1]),
        (1, "paper_grid", limits[2]),
        (5, "monty_cross", limits[2]),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let text = CONFIG
            .replace("count = 2", &format!("count = {count}"))
            .replace("layout = \"paper_grid\"", &format!("layout = \"{layout}\""))
            .replace(
                "rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]",
                "rotations_euler_xyz_deg = [[10.0, 20.0, 30.0], [200.0, 10.0, 90.0]]",
            )
            .replace("noise = \"location\"", "noise = \"full\"")
            .replace("max_eval_steps = 40, max_total_steps = 300", limit);
        let config = ExperimentConfig::parse(&text, Path::new("tiny.toml")).unwrap();
        let run = run_experiment(&config, &paths(dir.path(), true), &|_| {}).unwrap();
        assert_eq!(run.episodes.len(), 4);
        let report = replay(&dir.path().join("run.jsonl"), &ReplayOptions::default()).unwrap();
        assert_eq!(report.episodes, 4, "{count} LMs");
        for (replayed, produced) in report.per_episode.iter().zip(&run.episodes) {
            let what = format!("{count} LMs, {limit}, episode {}", produced.episode);
            ends.insert((produced.terminal_state.clone(), produced.env_steps == 27));
            assert_eq!(replayed.performance, produced.performance, "{what}");
            assert_eq!(
                replayed.terminal_state.as_str(),
                produced.terminal_state,
                "{what}"
            );
            assert_eq!(replayed.detected_object, produced.detected_object, "{what}");
            assert_eq!(replayed.steps, produced.matching_steps, "{what}");
            assert!(!replayed.stream_exhausted, "{what}");
            match (replayed.rotation_error_deg, produced.rotation_error_deg) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-6, "{what}: {a} vs {b}"),
                (a, b) => assert_eq!(a, b, "{what}"),
            }
        }
    }
    // Both kinds of time-out happened, and matches.
    for end in [("match", false), ("time_out", false), ("time_out", true)] {
        assert!(
            ends.contains(&(end.0.to_owned(), end.1)),
            "{end:?} in {ends:?}"
        );
    }
}
