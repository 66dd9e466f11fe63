//! The evaluation episode engine: one loop over N patches and N learning modules,
//! generic over [`Environment`], for the distant agent (any N) and the surface agent
//! (N = 1, which config validation enforces).
//!
//! With one LM the episode ends by the single-LM terminal rule (ALGORITHM.md 4.4, each
//! processed step checked at once); with several the LMs vote and the multi-LM rule of
//! 5.4 decides (`min_lms_match`). Everything else is one code path: the sensor modules,
//! the goal-state generators (6.7: the most confident proposal of the LMs that
//! processed wins, the first on ties), jumps and their undo (7.7), the policy step, the
//! step limits, the evidence trace of LM 0, recording, and the one outcome rule of 8.9
//! (`learning_module::outcome`, through `stream::Outcome::from_detections`).

use std::sync::Arc;
use std::time::Instant;

use cmp_messages::geometry::from_euler_xyz_deg;
use cmp_messages::{Action, State};
use environment::{AgentKind, Environment};
use goal_state_generator::{GoalStateGenerator, Proposal};
use learning_module::episode::EpisodeLms;
use learning_module::{LearningModule, ModelStore};
use motor_system::jump::{jump_actions, jump_succeeded, undo_actions};
use motor_system::surface::SurfacePolicy;
use sensor_module::SensorModule;

use crate::config::{ExperimentConfig, VIEW_FINDER};
use crate::episode::{
    env_err, eval_sm_config, image, placement, position_patch, surface_input, surface_view_finder,
    view_finder, DistantMover, EpisodeError, EpisodeSpec, RecordedEpisode,
};
use crate::results::{mean, median, EpisodeResult, TraceStep};

/// The per-episode measurements.
#[derive(Default)]
struct Tally {
    lm_ms: Vec<f64>,
    sm_ms: Vec<f64>,
    render_ms: Vec<f64>,
    hypotheses: Vec<f64>,
    env_steps: usize,
    jumps: usize,
    jumps_succeeded: usize,
    trace: Vec<TraceStep>,
    recorded: Vec<(usize, usize, State)>,
}

/// Runs one evaluation episode of `spec` with the models `stores` (one per LM, or one
/// shared by all).
pub fn evaluate<E: Environment>(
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
    let mut gsg_config = config.gsg.clone();
    if eval.agent == AgentKind::Surface {
        gsg_config.desired_object_distance = config.motor.desired_object_distance;
    }
    let (mut sms, mut lms, mut gsgs) = (Vec::new(), Vec::new(), Vec::new());
    for (i, id) in ids.iter().enumerate() {
        let noise_seed = crate::seeds::sensor_noise_seed(spec.seed, i);
        sms.push(SensorModule::new(
            id.clone(),
            eval_sm_config(eval),
            noise_seed,
        )?);
        let store = stores
            .get(i)
            .or(stores.first())
            .ok_or_else(|| EpisodeError::Setup("no models for the episode".into()))?;
        lms.push(LearningModule::new(lm_config.clone(), store.clone())?);
        gsgs.push(GoalStateGenerator::new(
            gsg_config.clone(),
            config.lm.x_percent_threshold,
        ));
    }
    let object_ids: Vec<String> = lms[0].store().object_ids().map(str::to_owned).collect();
    let mut lms = EpisodeLms::new(lms, &config.voting)
        .map_err(|e| EpisodeError::Setup(format!("voting config: {e}")))?;
    let mut distant = DistantMover::new(agent_id, eval, config);
    let mut surface = SurfacePolicy::new(agent_id, &config.motor);
    let patch_ids: Vec<&str> = ids.iter().map(String::as_str).collect();
    // A policy step renders the patches, and the view finder too when saccades need it.
    let mut policy_sensors = patch_ids.clone();
    if distant.needs_view_finder() {
        policy_sensors.push(VIEW_FINDER);
    }
    let distant_agent = eval.agent == AgentKind::Distant;
    let position = |env: &mut E, obs: &mut environment::Observation| {
        position_patch(env, obs, config, agent_id, &ids[0])
    };

    let t = Instant::now();
    let mut obs = env
        .reset(&placement(&spec.object, spec.rotation_deg))
        .map_err(env_err)?;
    let mut tally = Tally {
        render_ms: vec![t.elapsed().as_secs_f64() * 1e3],
        ..Tally::default()
    };
    if distant_agent {
        position(env, &mut obs)?;
    }
    // The surface agent's first observation is motor-only (ALGORITHM.md 7.6.1).
    let mut motor_only = !distant_agent;
    loop {
        // All patches' SMs of the step, as the render time covers all patches.
        let t = Instant::now();
        let mut states = Vec::with_capacity(ids.len());
        let mut percepts = Vec::with_capacity(ids.len());
        for (sm, id) in sms.iter_mut().zip(&ids) {
            let (state, percept) = sm.step_with_percept(image(&obs, id)?, motor_only);
            states.push(state);
            percepts.push(percept);
        }
        tally.sm_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if record {
            for (i, state) in states.iter().enumerate() {
                if state.pass_message && !lms.lm(i).is_done() {
                    tally.recorded.push((tally.env_steps, i, state.clone()));
                }
            }
        }
        let t = Instant::now();
        let results = lms.step(&states)?;
        let processed: Vec<usize> = (0..results.len())
            .filter(|&i| results[i].processed)
            .collect();
        if !processed.is_empty() {
            tally.lm_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let updated = processed.iter().map(|&i| results[i].hypotheses_updated);
            tally.hypotheses.push(updated.sum::<usize>() as f64);
        }
        if spec.traced && results[0].processed {
            tally.trace.push(TraceStep {
                lm_step: results[0].lm_steps,
                best_evidence: results[0].best_evidence.clone(),
                location: states[0].location.map(Into::into).unwrap_or([0.0; 3]),
            });
        }
        if lms.end_of_step(tally.env_steps) {
            break;
        }
        // Next action: a goal-state jump when a GSG proposes one, else the policy.
        if distant_agent {
            distant.propose(env, &mut obs, &mut rng)?;
        }
        let best = if eval.hypothesis_testing {
            best_proposal(&mut gsgs, &lms, &states, &processed, &mut rng)
        } else {
            None
        };
        let t = Instant::now();
        if let Some(jump) = best.as_ref().and_then(|p| jump_actions(agent_id, &p.goal)) {
            // ALGORITHM.md 7.7 (paper): the whole attempt is one motor-only step.
            let previous = env.agent_state();
            obs = env.step(&jump).map_err(env_err)?;
            tally.jumps += 1;
            if jump_succeeded(view_finder(env, &mut obs)?) {
                tally.jumps_succeeded += 1;
                distant.after_jump();
                surface.after_jump();
                if distant_agent {
                    position(env, &mut obs)?;
                }
            } else {
                obs = env
                    .step_rendering(&undo_actions(&previous), &patch_ids)
                    .map_err(env_err)?;
            }
            motor_only = true;
        } else {
            let actions: Vec<Action> = if distant_agent {
                motor_only = false;
                distant.next(&obs, percepts[0].on_object, &mut rng)
            } else {
                let reading = percepts[0].reading();
                let needed = surface.needs_view_finder(&reading);
                let finder = surface_view_finder(env, &mut obs, needed)?;
                let input = surface_input(&obs, &states[0], &reading, finder);
                let decision = surface.next(&input, &mut rng);
                motor_only = decision.motor_only;
                decision.actions
            };
            obs = env
                .step_rendering(&actions, &policy_sensors)
                .map_err(env_err)?;
        }
        tally.render_ms.push(t.elapsed().as_secs_f64() * 1e3);
        tally.env_steps += 1;
    }
    Ok(finish(
        config, spec, &mut lms, tally, object_ids, started, record,
    ))
}

/// 6.7: the most confident goal among the LMs that processed features this step (the
/// first on ties).
fn best_proposal(
    gsgs: &mut [GoalStateGenerator],
    lms: &EpisodeLms,
    states: &[State],
    processed: &[usize],
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Option<Proposal> {
    let mut best: Option<Proposal> = None;
    for &i in processed {
        let Some(location) = states[i].location else {
            continue;
        };
        if let Some(p) = gsgs[i].step(lms.lm(i), &location, rng) {
            if best
                .as_ref()
                .is_none_or(|b| p.goal.confidence > b.goal.confidence)
            {
                best = Some(p);
            }
        }
    }
    best
}

/// The episode's result (and recording) from the finished LMs.
fn finish(
    config: &ExperimentConfig,
    spec: &EpisodeSpec,
    lms: &mut EpisodeLms,
    tally: Tally,
    object_ids: Vec<String>,
    started: Instant,
    record: bool,
) -> (EpisodeResult, Option<RecordedEpisode>) {
    let eval = &config.evaluation[spec.condition];
    let env_steps = tally.env_steps;
    let matching_steps = lms.matching_steps();
    let truth = from_euler_xyz_deg(spec.rotation_deg);
    // The one outcome rule; with several LMs the combined label of 5.4.
    let outcome = lms.outcome(&spec.object, Some(&truth), env_steps);
    let recorded = record.then(|| RecordedEpisode {
        object: spec.object.clone(),
        rotation_deg: spec.rotation_deg,
        states: tally.recorded,
        outcome: Some(outcome.clone()),
        per_lm: lms.per_lm_outcomes(&spec.object, Some(&truth), env_steps),
        env_steps,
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
        lm_steps: (0..lms.count()).map(|i| lms.lm(i).lm_steps()).collect(),
        env_steps,
        jumps: tally.jumps,
        jumps_succeeded: tally.jumps_succeeded,
        hypotheses_per_step: mean(&tally.hypotheses).unwrap_or(0.0),
        episode_secs: started.elapsed().as_secs_f64(),
        lm_step_ms_median: median(&tally.lm_ms).unwrap_or(0.0),
        lm_step_ms_mean: mean(&tally.lm_ms).unwrap_or(0.0),
        render_step_ms_median: median(&tally.render_ms).unwrap_or(0.0),
        sm_step_ms_median: median(&tally.sm_ms).unwrap_or(0.0),
        trace_objects: if spec.traced { object_ids } else { Vec::new() },
        trace: tally.trace,
    };
    (result, recorded)
}
