//! Several patches, each with its own sensor module and learning module, voting
//! (ALGORITHM.md 5, 7.1, 8.8): the multi-LM evaluation episode (the patch layout is
//! `config::PatchesConfig`).
//!
//! By default every LM has its own models, learned from its own patch into the shared
//! object frame (ALGORITHM.md 3.2, [`crate::training::train`]); with
//! `patches.per_lm_models = false` all LMs use the central patch's single-LM models.
//! Goals: every LM's goal-state generator may propose; the most confident wins (6.7,
//! ties to the first LM).

use std::sync::Arc;
use std::time::Instant;

use cmp_messages::geometry::from_euler_xyz_deg;
use environment::Environment;
use goal_state_generator::GoalStateGenerator;
use learning_module::stream::Outcome;
use learning_module::voting::VotingLms;
use learning_module::{LearningModule, ModelStore};
use motor_system::jump::{jump_actions, jump_succeeded, undo_actions};
use sensor_module::SensorModule;

use crate::config::ExperimentConfig;
pub use crate::config::{PatchLayout, PatchesConfig};
use crate::episode::{
    env_err, eval_sm_config, placement, position_patch, view_finder, DistantMover, EpisodeError,
    EpisodeSpec, RecordedEpisode, VIEW_FINDER,
};
use crate::results::{mean, median, EpisodeResult};

/// One multi-LM evaluation episode (distant agent).
/// LM `i` uses `stores[i]`, or `stores[0]` when there is one store for all.
pub fn evaluate_multi_episode<E: Environment>(
    env: &mut E,
    config: &ExperimentConfig,
    stores: &[Arc<ModelStore>],
    spec: &EpisodeSpec,
    record: bool,
) -> Result<(EpisodeResult, Option<RecordedEpisode>), EpisodeError> {
    let eval = &config.evaluation[spec.condition];
    let agent_id = "agent_0";
    let ids = config.patches.ids();
    let started = Instant::now();
    let mut rng = crate::seeds::policy_rng(spec.seed);
    let mut lm_config = config.lm.clone();
    lm_config.terminal = eval.terminal.clone();
    let mut sms = Vec::new();
    let mut lms = Vec::new();
    let mut gsgs = Vec::new();
    for (i, id) in ids.iter().enumerate() {
        sms.push(SensorModule::new(
            id.clone(),
            eval_sm_config(eval),
            crate::seeds::sensor_noise_seed(spec.seed, i),
        )?);
        let store = stores
            .get(i)
            .or(stores.first())
            .ok_or_else(|| EpisodeError::Setup("no models for the multi-LM episode".into()))?;
        lms.push(LearningModule::new(lm_config.clone(), store.clone())?);
        gsgs.push(GoalStateGenerator::new(
            config.gsg.clone(),
            config.lm.x_percent_threshold,
        ));
    }
    let mut voting = VotingLms::new(lms, config.voting.clone())
        .map_err(|e| EpisodeError::Setup(format!("voting config: {e}")))?;
    let mut distant = DistantMover::new(agent_id, eval, config);
    let placement = placement(&spec.object, spec.rotation_deg);
    let mut obs = env.reset(&placement).map_err(env_err)?;
    let patch_ids: Vec<&str> = ids.iter().map(String::as_str).collect();
    // A policy step renders the patches, and the view finder too when saccades need it.
    let mut policy_sensors = patch_ids.clone();
    if distant.needs_view_finder() {
        policy_sensors.push(VIEW_FINDER);
    }
    let position = |env: &mut E, obs: &mut environment::Observation| {
        position_patch(env, obs, config, agent_id, &ids[0])
    };
    position(env, &mut obs)?;
    let (mut lm_ms, mut render_ms, mut hypotheses) = (Vec::new(), Vec::new(), Vec::new());
    let mut sm_ms = Vec::new();
    let mut recorded = Vec::new();
    let (mut env_steps, mut jumps, mut landed) = (0usize, 0usize, 0usize);
    let mut motor_only = false;
    loop {
        let mut states = Vec::with_capacity(ids.len());
        let mut centre_on_object = false;
        // All patches' SMs of the step, as the render time covers all patches.
        let t = Instant::now();
        for (i, (sm, id)) in sms.iter_mut().zip(&ids).enumerate() {
            let image = crate::episode::image(&obs, id)?;
            let (state, percept) = sm.step_with_percept(image, motor_only);
            if i == 0 {
                centre_on_object = percept.on_object;
            }
            states.push(state);
        }
        sm_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if record {
            for (i, state) in states.iter().enumerate() {
                if state.pass_message && !voting.lms()[i].is_done() {
                    recorded.push((env_steps, i, state.clone()));
                }
            }
        }
        let t = Instant::now();
        let step = voting.step(&states)?;
        let processed: Vec<usize> = (0..ids.len())
            .filter(|&i| step.results[i].processed)
            .collect();
        if !processed.is_empty() {
            lm_ms.push(t.elapsed().as_secs_f64() * 1e3);
            hypotheses.push(
                processed
                    .iter()
                    .map(|&i| step.results[i].hypotheses_updated as f64)
                    .sum(),
            );
        }
        if voting.is_done() {
            break;
        }
        if env_steps >= eval.terminal.max_total_steps
            || voting.matching_steps() >= eval.terminal.max_eval_steps
        {
            voting.time_out();
            break;
        }
        distant.propose(env, &mut obs, &mut rng)?;
        // 6.7: the most confident goal among the LMs that processed features.
        let mut best: Option<goal_state_generator::Proposal> = None;
        if eval.hypothesis_testing {
            for &i in &processed {
                let (Some(location), lm) = (states[i].location, &voting.lms()[i]) else {
                    continue;
                };
                if let Some(p) = gsgs[i].step(lm, &location, &mut rng) {
                    if best
                        .as_ref()
                        .is_none_or(|b| p.goal.confidence > b.goal.confidence)
                    {
                        best = Some(p);
                    }
                }
            }
        }
        let t = Instant::now();
        if let Some(jump) = best.as_ref().and_then(|p| jump_actions(agent_id, &p.goal)) {
            let previous = env.agent_state();
            obs = env.step(&jump).map_err(env_err)?;
            jumps += 1;
            if jump_succeeded(view_finder(env, &mut obs)?) {
                landed += 1;
                distant.after_jump();
                position(env, &mut obs)?;
            } else {
                obs = env
                    .step_rendering(&undo_actions(&previous), &patch_ids)
                    .map_err(env_err)?;
            }
            motor_only = true;
        } else {
            motor_only = false;
            let actions = distant.next(&obs, centre_on_object, &mut rng);
            obs = env
                .step_rendering(&actions, &policy_sensors)
                .map_err(env_err)?;
        }
        render_ms.push(t.elapsed().as_secs_f64() * 1e3);
        env_steps += 1;
    }
    let matching_steps = voting.matching_steps();
    let detections = voting.detections();
    let truth = from_euler_xyz_deg(spec.rotation_deg);
    // The combined label of ALGORITHM.md 5.4, the same computation the replay uses.
    let outcome = Outcome::from_detections(
        &detections,
        &spec.object,
        Some(&truth),
        matching_steps,
        env_steps,
    );
    let recorded = record.then(|| {
        let per_lm: Option<Vec<_>> = voting
            .lms()
            .iter()
            .map(|lm| {
                lm.detection()
                    .map(|d| Outcome::from_detection(d, &spec.object, Some(&truth), env_steps))
            })
            .collect();
        RecordedEpisode {
            object: spec.object.clone(),
            rotation_deg: spec.rotation_deg,
            states: recorded,
            outcome: Some(outcome.clone()),
            per_lm,
            env_steps,
        }
    });
    let result = EpisodeResult {
        experiment: config.name.clone(),
        condition: eval.name.clone(),
        episode: spec.episode,
        epoch: spec.epoch,
        object: spec.object.clone(),
        rotation_euler_xyz_deg: spec.rotation_deg,
        terminal_state: outcome.terminal_state.as_str().to_owned(),
        performance: outcome.performance,
        detected_object: outcome.detected_object,
        detected_rotation_quat_wxyz: outcome.rotation_quat_wxyz,
        symmetric_poses: outcome.symmetric_rotations_quat_wxyz.map_or(0, |s| s.len()),
        rotation_error_deg: outcome.rotation_error_deg,
        matching_steps,
        lm_steps: voting.lms().iter().map(LearningModule::lm_steps).collect(),
        env_steps,
        jumps,
        jumps_succeeded: landed,
        hypotheses_per_step: mean(&hypotheses).unwrap_or(0.0),
        episode_secs: started.elapsed().as_secs_f64(),
        lm_step_ms_median: median(&lm_ms).unwrap_or(0.0),
        lm_step_ms_mean: mean(&lm_ms).unwrap_or(0.0),
        render_step_ms_median: median(&render_ms).unwrap_or(0.0),
        sm_step_ms_median: median(&sm_ms).unwrap_or(0.0),
        trace_objects: Vec::new(),
        trace: Vec::new(),
    };
    Ok((result, recorded))
}
