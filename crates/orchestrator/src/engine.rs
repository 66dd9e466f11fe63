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
//! (`learning_module::outcome::episode_outcome`, through `EpisodeLms::outcome`).

use std::sync::Arc;
use std::time::Instant;

use cmp_messages::flops::Flops;
use cmp_messages::geometry::from_euler_xyz_deg;
use cmp_messages::{Action, AgentState, State};
use environment::{AgentKind, CameraImage, Environment, ObjectPlacement, Observation};
use goal_state_generator::{GoalStateGenerator, Proposal};
use learning_module::episode::EpisodeLms;
use learning_module::{LearningModule, ModelStore};
use motor_system::distant::InferencePolicy;
use motor_system::jump::{jump_actions, jump_succeeded, undo_actions, JUMP_FLOPS, UNDO_FLOPS};
use motor_system::policy::MotorPolicy;
use motor_system::surface::SurfacePolicy;
use rand_chacha::ChaCha8Rng;
use sensor_module::percept::Percept;
use sensor_module::SensorModule;

use crate::config::{EvaluationConfig, ExperimentConfig, VIEW_FINDER};
use crate::episode::{
    decide, env_err, eval_sm_config, image, placement, position_patch, view_finder, EpisodeError,
    EpisodeSpec, RecordedEpisode,
};
use crate::results::{mean, median, EpisodeResult, TraceStep};

/// An environment whose calls are timed: `ms` adds up their wall time.
struct TimedEnv<'a, E> {
    env: &'a mut E,
    ms: f64,
}

impl<E: Environment> TimedEnv<'_, E> {
    fn timed<T>(&mut self, call: impl FnOnce(&mut E) -> T) -> T {
        let t = Instant::now();
        let out = call(self.env);
        self.ms += t.elapsed().as_secs_f64() * 1e3;
        out
    }
}

impl<E: Environment> Environment for TimedEnv<'_, E> {
    type Error = E::Error;

    fn object_names(&self) -> Vec<String> {
        self.env.object_names()
    }

    fn reset(&mut self, placement: &ObjectPlacement) -> Result<Observation, E::Error> {
        self.timed(|env| env.reset(placement))
    }

    fn step(&mut self, actions: &[Action]) -> Result<Observation, E::Error> {
        self.timed(|env| env.step(actions))
    }

    fn step_rendering(
        &mut self,
        actions: &[Action],
        sensors: &[&str],
    ) -> Result<Observation, E::Error> {
        self.timed(|env| env.step_rendering(actions, sensors))
    }

    fn render_sensor(&mut self, sensor_id: &str) -> Result<CameraImage, E::Error> {
        self.timed(|env| env.render_sensor(sensor_id))
    }

    fn agent_state(&self) -> AgentState {
        self.env.agent_state()
    }
}

/// The per-episode measurements.
#[derive(Default)]
struct Tally {
    lm_ms: Vec<f64>,
    sm_ms: Vec<f64>,
    render_ms: Vec<f64>,
    policy_ms: Vec<f64>,
    hypotheses: Vec<f64>,
    env_steps: usize,
    jumps: usize,
    jumps_succeeded: usize,
    trace: Vec<TraceStep>,
    recorded: Vec<(usize, usize, State)>,
    /// The episode's operation counts, when the run counts them (8.10).
    flops: Option<Flops>,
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
    let started = Instant::now();
    let mut episode = Episode::new(env, config, stores, spec, record)?;
    loop {
        let (states, percepts) = episode.sense()?;
        let processed = episode.infer(&states)?;
        if episode.lms.end_of_step(episode.tally.env_steps) {
            break;
        }
        episode.act(env, &states, &percepts, &processed)?;
    }
    episode.collect_flops();
    let Episode {
        mut lms,
        object_ids,
        tally,
        ..
    } = episode;
    Ok(finish(
        config, spec, &mut lms, tally, object_ids, started, record,
    ))
}

/// The modules and state of an episode in progress.
struct Episode<'a> {
    config: &'a ExperimentConfig,
    eval: &'a EvaluationConfig,
    spec: &'a EpisodeSpec,
    record: bool,
    ids: Vec<String>,
    sms: Vec<SensorModule>,
    lms: EpisodeLms,
    gsgs: Vec<GoalStateGenerator>,
    object_ids: Vec<String>,
    /// The agent's motor policy between jumps (ALGORITHM.md 7.4, 7.6).
    policy: Box<dyn MotorPolicy>,
    rng: ChaCha8Rng,
    obs: Observation,
    /// The sensors a policy step renders: the patches, and the view finder too when the
    /// policy reads it every step.
    policy_sensors: Vec<String>,
    /// The next observation is motor-only (7.6.1, 7.7).
    motor_only: bool,
    tally: Tally,
}

const AGENT: &str = "agent_0";

impl<'a> Episode<'a> {
    /// The episode's modules, one SM, LM and GSG per patch, and the first observation
    /// (the reset, and for the distant agent the patch positioned on the object).
    fn new<E: Environment>(
        env: &mut E,
        config: &'a ExperimentConfig,
        stores: &[Arc<ModelStore>],
        spec: &'a EpisodeSpec,
        record: bool,
    ) -> Result<Self, EpisodeError> {
        let eval = &config.evaluation[spec.condition];
        let ids = config.patches.ids();
        let (sms, lms, gsgs) = modules(config, eval, stores, spec, &ids)?;
        let object_ids = lms[0].store().object_ids().map(str::to_owned).collect();
        let lms = EpisodeLms::new(lms, &config.voting)
            .map_err(|e| EpisodeError::Setup(format!("voting config: {e}")))?;
        let policy: Box<dyn MotorPolicy> = match eval.agent {
            AgentKind::Distant => Box::new(InferencePolicy::new(
                AGENT,
                VIEW_FINDER,
                eval.distant_policy,
                &config.motor,
            )),
            AgentKind::Surface => Box::new(SurfacePolicy::new(AGENT, &config.motor)),
        };
        let mut policy_sensors = ids.clone();
        if policy.proposes() {
            policy_sensors.push(VIEW_FINDER.to_owned());
        }
        let t = Instant::now();
        let obs = env
            .reset(&placement(&spec.object, spec.rotation_deg))
            .map_err(env_err)?;
        let mut episode = Self {
            config,
            eval,
            spec,
            record,
            sms,
            lms,
            gsgs,
            object_ids,
            motor_only: policy.first_observation_motor_only(),
            policy,
            rng: crate::seeds::policy_rng(spec.seed),
            obs,
            policy_sensors,
            tally: Tally {
                render_ms: vec![t.elapsed().as_secs_f64() * 1e3],
                flops: config.flops.count.then(Flops::default),
                ..Tally::default()
            },
            ids,
        };
        if episode.distant_agent() {
            episode.position(env)?;
        }
        Ok(episode)
    }

    /// Adds every module's operation counts to the episode's, when counting (8.10).
    fn collect_flops(&mut self) {
        let Some(total) = &mut self.tally.flops else {
            return;
        };
        for sm in &mut self.sms {
            total.sensor_module += sm.take_flops().unwrap_or(0);
        }
        for i in 0..self.lms.count() {
            if let Some(f) = self.lms.lm(i).flops() {
                total.add(f);
            }
        }
        total.gsg += self
            .gsgs
            .iter()
            .filter_map(GoalStateGenerator::flops)
            .sum::<u64>();
    }

    /// Adds `n` motor-system operations, when counting.
    fn add_motor_flops(&mut self, n: u64) {
        if let Some(f) = &mut self.tally.flops {
            f.motor += n;
        }
    }

    fn distant_agent(&self) -> bool {
        self.eval.agent == AgentKind::Distant
    }

    /// Moves the distant agent so that the first patch looks at the object (7.3).
    fn position<E: Environment>(&mut self, env: &mut E) -> Result<(), EpisodeError> {
        position_patch(env, &mut self.obs, self.config, AGENT, &self.ids[0])
    }

    /// Every patch's SM on the current observation (timed together, as the render
    /// time covers all patches); the States each LM will receive are recorded.
    fn sense(&mut self) -> Result<(Vec<State>, Vec<Percept>), EpisodeError> {
        let t = Instant::now();
        let mut states = Vec::with_capacity(self.ids.len());
        let mut percepts = Vec::with_capacity(self.ids.len());
        for (sm, id) in self.sms.iter_mut().zip(&self.ids) {
            let (state, percept) = sm.step_with_percept(image(&self.obs, id)?, self.motor_only);
            states.push(state);
            percepts.push(percept);
        }
        self.tally.sm_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if self.record {
            for (i, state) in states.iter().enumerate() {
                if state.pass_message && !self.lms.lm(i).is_done() {
                    let step = self.tally.env_steps;
                    self.tally.recorded.push((step, i, state.clone()));
                }
            }
        }
        Ok((states, percepts))
    }

    /// One step of the LMs; returns the LMs that processed features.
    fn infer(&mut self, states: &[State]) -> Result<Vec<usize>, EpisodeError> {
        let t = Instant::now();
        let results = self.lms.step(states)?;
        let processed: Vec<usize> = (0..results.len())
            .filter(|&i| results[i].processed)
            .collect();
        if !processed.is_empty() {
            self.tally.lm_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let updated = processed.iter().map(|&i| results[i].hypotheses_updated);
            self.tally.hypotheses.push(updated.sum::<usize>() as f64);
        }
        if self.spec.traced && results[0].processed {
            self.tally.trace.push(TraceStep {
                lm_step: results[0].lm_steps,
                best_evidence: results[0].best_evidence.clone(),
                location: states[0].location.map(Into::into).unwrap_or([0.0; 3]),
            });
        }
        Ok(processed)
    }

    /// The next action and its observation: a goal-state jump when a GSG proposes one
    /// (6.7, 7.7), else the policy's step. A policy that proposes from the view finder
    /// (saccades, 7.4b) does so first, whether or not a jump then wins.
    fn act<E: Environment>(
        &mut self,
        env: &mut E,
        states: &[State],
        percepts: &[Percept],
        processed: &[usize],
    ) -> Result<(), EpisodeError> {
        // The environment's time (every render and move of this step) and the rest: the
        // motor policy's and the goal-state generators' time.
        let t = Instant::now();
        let mut env = TimedEnv { env, ms: 0.0 };
        if self.policy.proposes() {
            let finder = view_finder(&mut env, &mut self.obs)?;
            self.policy.propose(finder, &mut self.rng);
        }
        let best = if self.eval.hypothesis_testing {
            best_proposal(&mut self.gsgs, &self.lms, states, processed, &mut self.rng)
        } else {
            None
        };
        match best.as_ref().and_then(|p| jump_actions(AGENT, &p.goal)) {
            Some(jump) => self.jump(&mut env, &jump)?,
            None => self.policy_step(&mut env, &states[0], &percepts[0])?,
        }
        let total_ms = t.elapsed().as_secs_f64() * 1e3;
        self.tally.render_ms.push(env.ms);
        self.tally.policy_ms.push((total_ms - env.ms).max(0.0));
        self.tally.env_steps += 1;
        Ok(())
    }

    /// ALGORITHM.md 7.7 (paper): the whole jump attempt, undone when the view finder
    /// sees no object, is one motor-only step.
    fn jump<E: Environment>(&mut self, env: &mut E, jump: &[Action]) -> Result<(), EpisodeError> {
        let previous = env.agent_state();
        self.obs = env.step(jump).map_err(env_err)?;
        self.tally.jumps += 1;
        self.add_motor_flops(JUMP_FLOPS);
        if jump_succeeded(view_finder(env, &mut self.obs)?) {
            self.tally.jumps_succeeded += 1;
            self.policy.after_jump();
            if self.distant_agent() {
                self.position(env)?;
            }
        } else {
            self.add_motor_flops(UNDO_FLOPS);
            let patches: Vec<&str> = self.ids.iter().map(String::as_str).collect();
            self.obs = env
                .step_rendering(&undo_actions(&previous), &patches)
                .map_err(env_err)?;
        }
        self.motor_only = true;
        Ok(())
    }

    /// The motor policy's step (7.4, 7.6) from the first patch's State and percept.
    fn policy_step<E: Environment>(
        &mut self,
        env: &mut E,
        state: &State,
        percept: &Percept,
    ) -> Result<(), EpisodeError> {
        let reading = percept.reading();
        let decision = decide(
            env,
            &mut self.obs,
            self.policy.as_mut(),
            state,
            &reading,
            &mut self.rng,
        )?;
        self.motor_only = decision.motor_only;
        // The random walk's one negation (its undo); the surface policy's and the
        // saccades' arithmetic is not counted (8.10 counts the distant agent's runs).
        self.add_motor_flops(1);
        let sensors: Vec<&str> = self.policy_sensors.iter().map(String::as_str).collect();
        self.obs = env
            .step_rendering(&decision.actions, &sensors)
            .map_err(env_err)?;
        Ok(())
    }
}

/// One SM, LM and GSG per patch of condition `eval` of `config`, with the models
/// `stores` (one per LM, or one shared by all), counting their operations when the run
/// counts them.
fn modules(
    config: &ExperimentConfig,
    eval: &EvaluationConfig,
    stores: &[Arc<ModelStore>],
    spec: &EpisodeSpec,
    ids: &[String],
) -> Result<Modules, EpisodeError> {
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
    if config.flops.count {
        count_flops(&mut sms, &mut lms, &mut gsgs);
    }
    Ok((sms, lms, gsgs))
}

/// The sensor modules, LMs and goal-state generators of an episode.
type Modules = (
    Vec<SensorModule>,
    Vec<LearningModule>,
    Vec<GoalStateGenerator>,
);

/// Switches on every module's operation count (ALGORITHM.md 8.10).
fn count_flops(
    sms: &mut [SensorModule],
    lms: &mut [LearningModule],
    gsgs: &mut [GoalStateGenerator],
) {
    sms.iter_mut().for_each(SensorModule::count_flops);
    lms.iter_mut().for_each(LearningModule::count_flops);
    gsgs.iter_mut().for_each(GoalStateGenerator::count_flops);
}

/// 6.7: the most confident goal among the LMs that processed features this step (the
/// first on ties).
fn best_proposal(
    gsgs: &mut [GoalStateGenerator],
    lms: &EpisodeLms,
    states: &[State],
    processed: &[usize],
    rng: &mut ChaCha8Rng,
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
        task: spec.task,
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
        policy_step_ms_median: median(&tally.policy_ms).unwrap_or(0.0),
        flops: tally.flops,
        trace_objects: if spec.traced { object_ids } else { Vec::new() },
        trace: tally.trace,
    };
    (result, recorded)
}
