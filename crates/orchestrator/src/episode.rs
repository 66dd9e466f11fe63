//! One training or evaluation episode on an environment: the loop MuJoCo patch ->
//! sensor module -> learning module -> policy -> next patch (ALGORITHM.md 7.8, 8.5, 8.6).

use std::sync::Arc;
use std::time::Instant;

use cmp_messages::geometry::{from_euler_xyz_deg, quat_to_wxyz, transform, Rot3, Vec3};
use cmp_messages::Action;
use environment::{AgentKind, CameraImage, Environment, ObjectPlacement, Observation};
use goal_state_generator::GoalStateGenerator;
use learning_module::outcome::{self, Performance};
use learning_module::{Learner, LearningModule, ModelStore};
use motor_system::distant::{RandomWalk, SpiralScan};
use motor_system::jump::{jump_actions, jump_succeeded, undo_actions};
use motor_system::positioning::{GetGoodView, Positioning};
use motor_system::salience::{look_at, SalienceSaccades};
use motor_system::surface::{SurfaceAction, SurfaceInput, SurfacePolicy, ViewFinderReading};
use motor_system::DistantPolicy;
use rand_chacha::ChaCha8Rng;
use sensor_module::{SensorModule, SensorModuleConfig};
use thiserror::Error;

use crate::config::{EvaluationConfig, ExperimentConfig, NoiseKind};
use crate::results::{mean, median, EpisodeResult, TraceStep};

/// The object's position in B for every episode (ALGORITHM.md 8.4).
pub const OBJECT_POSITION: [f64; 3] = [0.0, 1.5, 0.0];
pub use crate::config::{PATCH, VIEW_FINDER};
/// Positioning gives up after this many environment steps.
const MAX_POSITIONING_STEPS: usize = 100;

/// Errors of an episode.
#[derive(Debug, Error)]
pub enum EpisodeError {
    /// The environment failed (its own error, typed by the backend).
    #[error("environment: {0}")]
    Env(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// The episode cannot be set up as configured.
    #[error("{0}")]
    Setup(String),
    /// The learning module rejected a State.
    #[error(transparent)]
    Lm(#[from] learning_module::LmError),
    /// A sensor-module config was rejected.
    #[error(transparent)]
    SensorConfig(#[from] sensor_module::config::ConfigError),
    /// The observation lacks a sensor.
    #[error("the observation has no '{0}' image")]
    MissingSensor(String),
}

/// An environment's error, kept with its type.
pub(crate) fn env_err<E: std::error::Error + Send + Sync + 'static>(e: E) -> EpisodeError {
    EpisodeError::Env(Box::new(e))
}

pub(crate) fn image<'a>(obs: &'a Observation, id: &str) -> Result<&'a CameraImage, EpisodeError> {
    obs.image(id)
        .ok_or_else(|| EpisodeError::MissingSensor(id.to_owned()))
}

/// The view finder's image, rendered now at the observation's poses if the step that
/// made `obs` skipped it (policy steps render the patches only: the view finder costs as
/// much as a patch and most steps never look at it).
pub(crate) fn view_finder<'a, E: Environment>(
    env: &mut E,
    obs: &'a mut Observation,
) -> Result<&'a CameraImage, EpisodeError> {
    if obs.image(VIEW_FINDER).is_none() {
        obs.images
            .push(env.render_sensor(VIEW_FINDER).map_err(env_err)?);
    }
    image(obs, VIEW_FINDER)
}

/// The distant agent's policy between jumps during inference (ALGORITHM.md 7.4): the
/// informed random walk, or salience saccades onto the view finder's best goal with the
/// walk when the view finder sees no object.
///
/// With saccades, the view finder's goals are computed on every step before the
/// hypothesis-testing policy decides on a jump ([`Self::propose`]), as HEAD's `SalienceSM`
/// steps with the other sensor modules, before the policy selector gives a jump
/// precedence (6.7). HEAD's distant agent has no motor-only steps, so the goals are
/// always fresh: after a jump (this project's one motor-only distant step, 7.7) the
/// view finder's current image is used.
pub(crate) struct DistantMover {
    agent_id: String,
    constraint_degrees: f64,
    walk: RandomWalk,
    saccades: Option<SalienceSaccades>,
    /// This step's saccade goal, from [`Self::propose`].
    goal: Option<Vec3>,
}

impl DistantMover {
    pub(crate) fn new(agent_id: &str, eval: &EvaluationConfig, config: &ExperimentConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            constraint_degrees: config.motor.constraint_degrees,
            walk: RandomWalk::new(agent_id, &config.motor),
            saccades: (eval.distant_policy == DistantPolicy::SalienceSaccades)
                .then(|| SalienceSaccades::new(&config.motor.salience)),
            goal: None,
        }
    }

    /// True when every policy step needs the view finder's image.
    pub(crate) fn needs_view_finder(&self) -> bool {
        self.saccades.is_some()
    }

    /// After a successful jump.
    pub(crate) fn after_jump(&mut self) {
        self.walk.reset();
    }

    /// With saccades, this step's goal from the view finder's image of `obs` (rendered
    /// now if the step skipped it): the return inhibitor steps and the noise is drawn
    /// whether or not a jump then wins. Call once per step, before the goal-state
    /// generator.
    pub(crate) fn propose<E: Environment>(
        &mut self,
        env: &mut E,
        obs: &mut Observation,
        rng: &mut ChaCha8Rng,
    ) -> Result<(), EpisodeError> {
        if let Some(saccades) = &mut self.saccades {
            self.goal = saccades.goal(view_finder(env, obs)?, false, rng);
        }
        Ok(())
    }

    /// The next actions when no jump is made: a look at this step's saccade goal, or the
    /// random walk given the (central) patch's on-object flag.
    pub(crate) fn next(
        &mut self,
        obs: &Observation,
        patch_on_object: bool,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Action> {
        if let Some(goal) = self.goal.take() {
            match look_at(&obs.agent, VIEW_FINDER, &goal, self.constraint_degrees) {
                Ok(actions) => return actions,
                Err(e) => tracing::trace!("{}: {e}", self.agent_id),
            }
        }
        self.walk.next(patch_on_object, rng)
    }
}

/// The placement of `object` at Euler "xyz" `rotation_deg`.
pub fn placement(object: &str, rotation_deg: [f64; 3]) -> ObjectPlacement {
    ObjectPlacement {
        object: object.into(),
        body_from_model: transform(from_euler_xyz_deg(rotation_deg), OBJECT_POSITION.into()),
    }
}

/// Runs `GetGoodView` (distant agent); its steps reach no module. A failure is logged
/// and the episode goes on from where positioning stopped.
fn position<E: Environment>(
    env: &mut E,
    obs: &mut Observation,
    config: &ExperimentConfig,
    agent_id: &str,
) -> Result<(), EpisodeError> {
    position_patch(env, obs, config, agent_id, PATCH)
}

/// [`position`] orienting the patch `patch_id` (the central patch of a multi-patch agent).
pub(crate) fn position_patch<E: Environment>(
    env: &mut E,
    obs: &mut Observation,
    config: &ExperimentConfig,
    agent_id: &str,
    patch_id: &str,
) -> Result<(), EpisodeError> {
    let mut procedure = GetGoodView::new(agent_id, patch_id, VIEW_FINDER, &config.motor);
    for _ in 0..MAX_POSITIONING_STEPS {
        match procedure.next(obs) {
            Ok(Positioning::Done) => return Ok(()),
            Ok(Positioning::Act(actions)) => *obs = env.step(&actions).map_err(env_err)?,
            Err(e) => {
                tracing::debug!("positioning: {e}");
                return Ok(());
            }
        }
    }
    tracing::debug!("positioning did not finish in {MAX_POSITIONING_STEPS} steps");
    Ok(())
}

/// The sensor-module config of an evaluation condition.
pub fn eval_sm_config(eval: &EvaluationConfig) -> SensorModuleConfig {
    let base = match eval.agent {
        AgentKind::Distant => SensorModuleConfig::paper_eval_distant(),
        AgentKind::Surface => SensorModuleConfig::paper_eval_surface(),
    };
    let mut config = match eval.noise {
        NoiseKind::Full => base,
        NoiseKind::None => base.without_noise(),
        NoiseKind::Location => {
            let mut c = base.without_noise();
            c.noise_params.location_sigma_m = Some(0.002);
            c
        }
    };
    config.new_colour = eval.new_colour;
    config
}

/// The sensor-module config of training (no noise, no filter).
pub fn training_sm_config(agent: AgentKind) -> SensorModuleConfig {
    match agent {
        AgentKind::Distant => SensorModuleConfig::training_distant(),
        AgentKind::Surface => SensorModuleConfig::training_surface(),
    }
}

/// The States the LMs received in an episode, for `--record` (STREAM.md).
#[derive(Debug, Clone)]
pub struct RecordedEpisode {
    /// The object shown.
    pub object: String,
    /// Its rotation, Euler "xyz" degrees.
    pub rotation_deg: [f64; 3],
    /// `(env_step, LM index, State)` for every delivered State, by env step and then
    /// LM.
    pub states: Vec<(usize, usize, cmp_messages::State)>,
    /// The episode's outcome (evaluation only): with several LMs the combined label of
    /// ALGORITHM.md 5.4, `lm_steps` counting the steps on which any LM processed.
    pub outcome: Option<learning_module::stream::Outcome>,
    /// With several LMs, each LM's outcome (when every LM has a detection).
    pub per_lm: Option<Vec<learning_module::stream::Outcome>>,
    /// Environment steps of the episode.
    pub env_steps: usize,
}

/// One training episode's observations, not yet learned.
#[derive(Debug)]
pub struct TrainingEpisode {
    /// The epoch (training-rotation index).
    pub epoch: usize,
    /// The rotation, Euler "xyz" degrees.
    pub rotation_deg: [f64; 3],
    /// One learner per training patch, holding the episode's buffered observations.
    learners: Vec<Learner>,
    /// Steps on which an LM buffered an observation.
    pub processed: usize,
    /// Environment steps.
    pub env_steps: usize,
    /// The delivered States, when recording.
    pub recorded: Option<RecordedEpisode>,
}

/// Runs training episode `epoch` of `object` (ALGORITHM.md 8.5) with fresh sensor modules
/// and learners, and returns what the learners buffered, to be learned in epoch order by
/// [`learn_episodes`]. Training runs no inference, so an episode does not depend on the
/// models of earlier ones: the episodes of an object may run in parallel, on any
/// environments, with the same result.
pub fn training_episode<E: Environment>(
    env: &mut E,
    config: &ExperimentConfig,
    object: &str,
    object_index: usize,
    epoch: usize,
    rotation: [f64; 3],
    record: bool,
) -> Result<TrainingEpisode, EpisodeError> {
    let agent_id = "agent_0";
    let training = &config.training;
    let ids = config.training_patch_ids();
    let patch_ids: Vec<&str> = ids.iter().map(String::as_str).collect();
    if ids.len() > 1 && training.agent != AgentKind::Distant {
        return Err(EpisodeError::Setup(
            "training with several patches is implemented for the distant agent only".into(),
        ));
    }
    let mut learners = ids
        .iter()
        .map(|_| Learner::new(training.learning.clone()))
        .collect::<Result<Vec<_>, _>>()?;
    let seed = crate::seeds::training_seed(config.seed, object_index, epoch);
    let mut sms = ids
        .iter()
        .enumerate()
        .map(|(i, id)| {
            let noise_seed = crate::seeds::sensor_noise_seed(seed, i);
            SensorModule::new(id.clone(), training_sm_config(training.agent), noise_seed)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut rng = crate::seeds::policy_rng(seed);
    let placement = placement(object, rotation);
    let mut obs = env.reset(&placement).map_err(env_err)?;
    let mut env_steps = 0usize;
    let mut processed = 0usize;
    let mut states = Vec::new();
    match training.agent {
        AgentKind::Distant => {
            position_patch(env, &mut obs, config, agent_id, &ids[0])?;
            let mut scan = SpiralScan::new(agent_id, &config.motor);
            loop {
                // A step counts when any LM processed it (Monty's exploratory steps).
                let mut any = false;
                for (lm, ((sm, learner), id)) in
                    sms.iter_mut().zip(&mut learners).zip(&ids).enumerate()
                {
                    let image = image(&obs, id)?;
                    let state = sm.step(image, false);
                    any |= learner.observe(&state)?;
                    if record && state.pass_message {
                        states.push((env_steps, lm, state));
                    }
                }
                processed += usize::from(any);
                if processed >= training.num_exploratory_steps
                    || env_steps >= training.max_total_steps
                {
                    break;
                }
                let Some(action) = scan.next_action() else {
                    break;
                };
                obs = env.step_rendering(&[action], &patch_ids).map_err(env_err)?;
                env_steps += 1;
            }
        }
        AgentKind::Surface => {
            let mut policy = SurfacePolicy::new(agent_id, &config.motor);
            let mut motor_only = true;
            let (sm, learner) = (&mut sms[0], &mut learners[0]);
            loop {
                // The policy reads a step's curvatures only where the step after an
                // OrientVertical chooses the tangential heading (7.6.2), a motor-only
                // step when a re-finding move came in between; no LM sees motor-only
                // States. So the other motor-only steps skip the curvature fit.
                let reads_curvatures = policy.last_action() == Some(SurfaceAction::OrientVertical);
                let (state, percept) =
                    sm.step_with_percept_reading(image(&obs, PATCH)?, motor_only, reads_curvatures);
                let reading = percept.reading();
                if learner.observe(&state)? {
                    processed += 1;
                }
                if record && state.pass_message {
                    states.push((env_steps, 0, state.clone()));
                }
                if processed >= training.num_exploratory_steps
                    || env_steps >= training.max_total_steps
                {
                    break;
                }
                let finder =
                    surface_view_finder(env, &mut obs, policy.needs_view_finder(&reading))?;
                let decision =
                    policy.next(&surface_input(&obs, &state, &reading, finder), &mut rng);
                motor_only = decision.motor_only;
                obs = env
                    .step_rendering(&decision.actions, &[PATCH])
                    .map_err(env_err)?;
                env_steps += 1;
            }
        }
    }
    Ok(TrainingEpisode {
        epoch,
        rotation_deg: rotation,
        learners,
        processed,
        env_steps,
        recorded: record.then(|| RecordedEpisode {
            object: object.into(),
            rotation_deg: rotation,
            states,
            outcome: None,
            per_lm: None,
            env_steps,
        }),
    })
}

/// Learns the training episodes of `object`, sorted by epoch, into fresh stores holding
/// only it, one per patch (ALGORITHM.md 3.2: with several patches every LM learns from its
/// own patch; the locations are all in B, so the models share one frame); also returns
/// the recorded episodes, in the same order.
pub fn learn_episodes(
    object: &str,
    mut episodes: Vec<TrainingEpisode>,
) -> (Vec<ModelStore>, Vec<RecordedEpisode>) {
    episodes.sort_by_key(|e| e.epoch);
    let lms = episodes.first().map_or(0, |e| e.learners.len());
    let mut stores: Vec<ModelStore> = (0..lms).map(|_| ModelStore::new()).collect();
    let mut recorded = Vec::new();
    for mut episode in episodes {
        let body_from_model = from_euler_xyz_deg(episode.rotation_deg);
        let mut added = 0;
        for (learner, store) in episode.learners.iter_mut().zip(&mut stores) {
            added += learner.finish_episode(
                store,
                object,
                &body_from_model,
                &Vec3::from(OBJECT_POSITION),
            );
        }
        tracing::debug!(
            object,
            epoch = episode.epoch,
            processed = episode.processed,
            env_steps = episode.env_steps,
            added,
            "training episode"
        );
        recorded.extend(episode.recorded);
    }
    (stores, recorded)
}

/// What the surface policy reads from the view finder, when it reads it (`needed`; the
/// view finder is then rendered if the step skipped it).
fn surface_view_finder<E: Environment>(
    env: &mut E,
    obs: &mut Observation,
    needed: bool,
) -> Result<Option<ViewFinderReading>, EpisodeError> {
    if !needed {
        return Ok(None);
    }
    let patch = image(obs, PATCH)?.body_from_camera;
    let finder = view_finder(env, obs)?;
    Ok(Some(ViewFinderReading {
        centre_depth_m: f64::from(
            finder.depth_m[finder.index(finder.height / 2, finder.width / 2)],
        ),
        offset_z_m: (patch.inverse() * finder.body_from_camera)
            .translation
            .vector
            .z,
    }))
}

fn surface_input<'a>(
    obs: &'a Observation,
    state: &'a cmp_messages::State,
    percept: &'a cmp_messages::PatchReading,
    view_finder: Option<ViewFinderReading>,
) -> SurfaceInput<'a> {
    SurfaceInput {
        percept,
        state,
        agent: &obs.agent,
        view_finder,
    }
}

/// What identifies one evaluation episode.
#[derive(Debug, Clone)]
pub struct EpisodeSpec {
    /// The condition.
    pub condition: usize,
    /// Episode index within the condition.
    pub episode: usize,
    /// Epoch (rotation index).
    pub epoch: usize,
    /// The object.
    pub object: String,
    /// Its rotation, Euler "xyz" degrees.
    pub rotation_deg: [f64; 3],
    /// Monty's episode seed.
    pub seed: u64,
    /// Keep the evidence trace.
    pub traced: bool,
}

/// Runs one evaluation episode.
pub fn evaluate_episode<E: Environment>(
    env: &mut E,
    config: &ExperimentConfig,
    store: &Arc<ModelStore>,
    spec: &EpisodeSpec,
    record: bool,
) -> Result<(EpisodeResult, Option<RecordedEpisode>), EpisodeError> {
    let mut states = Vec::new();
    let eval = &config.evaluation[spec.condition];
    let agent_id = "agent_0";
    let started = Instant::now();
    let mut rng = crate::seeds::policy_rng(spec.seed);
    let noise_seed = crate::seeds::sensor_noise_seed(spec.seed, 0);
    let mut sm = SensorModule::new(PATCH, eval_sm_config(eval), noise_seed)?;
    let mut lm_config = config.lm.clone();
    lm_config.terminal = eval.terminal.clone();
    let mut lm = LearningModule::new(lm_config, store.clone())?;
    let mut gsg_config = config.gsg.clone();
    if eval.agent == AgentKind::Surface {
        gsg_config.desired_object_distance = config.motor.desired_object_distance;
    }
    let mut gsg = GoalStateGenerator::new(gsg_config, config.lm.x_percent_threshold);
    let mut distant = DistantMover::new(agent_id, eval, config);
    let mut surface = SurfacePolicy::new(agent_id, &config.motor);

    let placement = placement(&spec.object, spec.rotation_deg);
    let t_render = Instant::now();
    let mut obs = env.reset(&placement).map_err(env_err)?;
    let mut render_ms = vec![t_render.elapsed().as_secs_f64() * 1e3];
    if eval.agent == AgentKind::Distant {
        position(env, &mut obs, config, agent_id)?;
    }
    let object_ids: Vec<String> = store.object_ids().map(str::to_owned).collect();
    let (mut lm_ms, mut sm_ms, mut hypotheses) = (Vec::new(), Vec::new(), Vec::new());
    let mut trace = Vec::new();
    let (mut env_steps, mut jumps, mut jumps_succeeded) = (0usize, 0usize, 0usize);
    // The surface agent's first observation is motor-only (ALGORITHM.md 7.6.1).
    let mut motor_only = eval.agent == AgentKind::Surface;
    loop {
        let t = Instant::now();
        let (state, percept) = sm.step_with_percept(image(&obs, PATCH)?, motor_only);
        sm_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let mut processed = false;
        if record && state.pass_message && !lm.is_done() {
            states.push((env_steps, 0, state.clone()));
        }
        if state.pass_message {
            let t = Instant::now();
            let result = lm.step(&state)?;
            if result.processed {
                lm_ms.push(t.elapsed().as_secs_f64() * 1e3);
                hypotheses.push(result.hypotheses_updated as f64);
                processed = true;
                if spec.traced {
                    trace.push(TraceStep {
                        lm_step: result.lm_steps,
                        best_evidence: result.best_evidence.clone(),
                        location: state.location.map(Into::into).unwrap_or([0.0; 3]),
                    });
                }
            }
        }
        if lm.is_done() {
            break;
        }
        if env_steps >= eval.terminal.max_total_steps {
            lm.time_out();
            break;
        }
        // Next action: a goal-state jump when the GSG proposes one, else the policy.
        if eval.agent == AgentKind::Distant {
            distant.propose(env, &mut obs, &mut rng)?;
        }
        let goal = match (eval.hypothesis_testing && processed, state.location) {
            (true, Some(location)) => gsg.step(&lm, &location, &mut rng),
            _ => None,
        };
        let t = Instant::now();
        if let Some(jump) = goal.as_ref().and_then(|p| jump_actions(agent_id, &p.goal)) {
            // ALGORITHM.md 7.7 (paper): the whole attempt is one motor-only step.
            let previous = env.agent_state();
            obs = env.step(&jump).map_err(env_err)?;
            jumps += 1;
            if jump_succeeded(view_finder(env, &mut obs)?) {
                jumps_succeeded += 1;
                distant.after_jump();
                surface.after_jump();
                if eval.agent == AgentKind::Distant {
                    position(env, &mut obs, config, agent_id)?;
                }
            } else {
                obs = env
                    .step_rendering(&undo_actions(&previous), &[PATCH])
                    .map_err(env_err)?;
            }
            motor_only = true;
        } else {
            let actions: Vec<Action> = match eval.agent {
                AgentKind::Distant => {
                    motor_only = false;
                    distant.next(&obs, percept.on_object, &mut rng)
                }
                AgentKind::Surface => {
                    let reading = percept.reading();
                    let finder =
                        surface_view_finder(env, &mut obs, surface.needs_view_finder(&reading))?;
                    let decision =
                        surface.next(&surface_input(&obs, &state, &reading, finder), &mut rng);
                    motor_only = decision.motor_only;
                    decision.actions
                }
            };
            let sensors: &[&str] = if distant.needs_view_finder() {
                &[PATCH, VIEW_FINDER]
            } else {
                &[PATCH]
            };
            obs = env.step_rendering(&actions, sensors).map_err(env_err)?;
        }
        render_ms.push(t.elapsed().as_secs_f64() * 1e3);
        env_steps += 1;
    }
    let detection = lm
        .detection()
        .cloned()
        .expect("the loop ends with a detection");
    let true_rotation: Rot3 = from_euler_xyz_deg(spec.rotation_deg);
    // One rule for every producer (ALGORITHM.md 8.9; learning_module::outcome).
    let performance = Performance::of(&detection, &spec.object);
    let detected = outcome::reported_object(&detection, performance).map(str::to_owned);
    let rotation_error = outcome::rotation_error(&detection, performance, &true_rotation);
    let detected_rotation = outcome::reported_pose(&detection, performance);
    let recorded = record.then(|| RecordedEpisode {
        object: spec.object.clone(),
        rotation_deg: spec.rotation_deg,
        states,
        outcome: Some(learning_module::stream::Outcome::from_detection(
            &detection,
            &spec.object,
            Some(&true_rotation),
            env_steps,
        )),
        per_lm: None,
        env_steps,
    });
    let result = EpisodeResult {
        experiment: config.name.clone(),
        condition: eval.name.clone(),
        episode: spec.episode,
        epoch: spec.epoch,
        object: spec.object.clone(),
        rotation_euler_xyz_deg: spec.rotation_deg,
        terminal_state: detection.terminal_state.as_str().to_owned(),
        performance,
        detected_object: detected,
        detected_rotation_quat_wxyz: detected_rotation
            .map(|r| quat_to_wxyz(&nalgebra::UnitQuaternion::from_rotation_matrix(&r))),
        symmetric_poses: detection.symmetric_rotations.len(),
        rotation_error_deg: rotation_error.map(f64::to_degrees),
        matching_steps: lm.lm_steps(),
        lm_steps: vec![lm.lm_steps()],
        env_steps,
        jumps,
        jumps_succeeded,
        hypotheses_per_step: mean(&hypotheses).unwrap_or(0.0),
        episode_secs: started.elapsed().as_secs_f64(),
        lm_step_ms_median: median(&lm_ms).unwrap_or(0.0),
        lm_step_ms_mean: mean(&lm_ms).unwrap_or(0.0),
        render_step_ms_median: median(&render_ms).unwrap_or(0.0),
        sm_step_ms_median: median(&sm_ms).unwrap_or(0.0),
        trace_objects: if spec.traced { object_ids } else { Vec::new() },
        trace,
    };
    Ok((result, recorded))
}
