//! The surface agent's patches render with `max_depth_m` = the sensor module's clip
//! (`run.rs`, `limit_patch_depth`): leaving out the chunks beyond it changes no model and
//! no evaluation result. Checked here against patches without the limit, on the built-in
//! objects, training and a noisy evaluation with hypothesis testing.
//!
//! Needs MuJoCo: renders with env-mujoco, so it runs only with the orchestrator's
//! `mujoco` feature (on by default; its `[[test]]` entry requires it).

use std::path::Path;
use std::sync::Arc;

use env_mujoco::{EnvConfig, MujocoEnv, ObjectSource};
use orchestrator::config::ExperimentConfig;
use orchestrator::engine::evaluate;
use orchestrator::episode::{learn_episodes, training_episode};
use orchestrator::results::EpisodeResult;
use orchestrator::run::episode_specs;
use sensor_module::SensorModuleConfig;

const CONFIG: &str = r#"
name = "depth-limit"
seed = 5
traced_episodes = 0
[objects]
source = "builtin"
list = "custom"
names = ["mug", "banana"]
[training]
agent = "surface"
rotations = "custom"
rotations_euler_xyz_deg = [[0.0, 0.0, 0.0], [0.0, 90.0, 0.0]]
num_exploratory_steps = 200
[[evaluation]]
agent = "surface"
rotations = "custom"
rotations_euler_xyz_deg = [[10.0, 20.0, 30.0]]
noise = "full"
hypothesis_testing = true
terminal = { min_eval_steps = 20, max_eval_steps = 40, max_total_steps = 400 }
"#;

mod support;

/// [`support::outcome`] with the rotation error and the hypotheses per step to the bit.
fn outcome(r: &EpisodeResult) -> String {
    format!(
        "{} {:?} {}",
        support::outcome(r),
        r.rotation_error_deg.map(f64::to_bits),
        r.hypotheses_per_step.to_bits(),
    )
}

/// Model bytes, evaluation outcomes and the chunks drawn, with or without the limit.
fn run(limit: bool) -> (Vec<u8>, Vec<String>, u64) {
    let config = ExperimentConfig::parse(CONFIG, Path::new("depth-limit.toml")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut env_config = EnvConfig::surface(ObjectSource::Builtin, dir.path());
    if limit {
        env_config.sensors[0].max_depth_m =
            Some(SensorModuleConfig::training_surface().clip_value_m);
    }
    let mut env = MujocoEnv::new(env_config).expect("a headless GL context");
    let objects = ["mug".to_owned(), "banana".to_owned()];
    let mut store = learning_module::ModelStore::new();
    let rotations = &config.training.rotations_euler_xyz_deg;
    let mut drawn = 0;
    for (i, object) in objects.iter().enumerate() {
        let episodes = rotations
            .iter()
            .enumerate()
            .map(|(epoch, r)| {
                training_episode(&mut env, &config, object, i, epoch, *r, false).unwrap()
            })
            .collect();
        drawn += env.culling_stats().expect("chunked meshes").drawn;
        let (stores, _, _, _) = learn_episodes(object, episodes, &[]);
        for model in stores[0].models() {
            store.insert(model.clone());
        }
    }
    let store = Arc::new(store);
    let outcomes = episode_specs(&config, 0, &objects)
        .iter()
        .map(|spec| {
            let (result, _) =
                evaluate(&mut env, &config, std::slice::from_ref(&store), spec, false).unwrap();
            drawn += env.culling_stats().unwrap().drawn;
            outcome(&result)
        })
        .collect();
    (store.to_bytes(), outcomes, drawn)
}

#[test]
fn the_surface_patch_depth_limit_changes_no_model_and_no_result() {
    let (model, outcomes, drawn) = run(false);
    let (limited_model, limited_outcomes, limited_drawn) = run(true);
    println!("chunks drawn: {drawn} without the limit, {limited_drawn} with it; {outcomes:?}");
    assert!(
        model == limited_model,
        "the limit changed the learned models"
    );
    assert_eq!(outcomes, limited_outcomes);
    // The comparison means something: the limit left chunks out.
    assert!(
        limited_drawn < drawn,
        "{limited_drawn} chunks drawn with the limit, {drawn} without"
    );
}
