//! The parts of an episode on an environment: the training episode, positioning, a motor
//! policy's step, the sensor-module presets and the view finder (ALGORITHM.md 7.8,
//! 8.5); the evaluation loop is [`crate::engine`].

use cmp_messages::flops::Flops;
use cmp_messages::geometry::{from_euler_xyz_deg, transform, Vec3};
use cmp_messages::{PatchReading, State};
use environment::{AgentKind, CameraImage, Environment, ObjectPlacement, Observation};
use learning_module::{Learner, ModelStore};
use motor_system::distant::SpiralScan;
use motor_system::policy::{Decision, MotorPolicy, PolicyInput, ViewFinderReading};
use motor_system::positioning::{GetGoodView, Positioning};
use motor_system::surface::{SurfaceAction, SurfacePolicy};
use rand_chacha::ChaCha8Rng;
use sensor_module::{SensorModule, SensorModuleConfig};
use thiserror::Error;

use crate::config::{EvaluationConfig, ExperimentConfig, NoiseKind};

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

/// The placement of `object` at Euler "xyz" `rotation_deg`.
pub fn placement(object: &str, rotation_deg: [f64; 3]) -> ObjectPlacement {
    ObjectPlacement {
        object: object.into(),
        body_from_model: transform(from_euler_xyz_deg(rotation_deg), OBJECT_POSITION.into()),
    }
}

/// Runs `GetGoodView` (distant agent) orienting the patch `patch_id` (the central patch
/// of a multi-patch agent); its steps reach no module. A failure is logged and the
/// episode goes on from where positioning stopped.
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
    pub states: Vec<(usize, usize, State)>,
    /// The episode's outcome (evaluation only): with several LMs the combined label of
    /// ALGORITHM.md 5.4, `lm_steps` counting the steps on which any LM processed.
    pub outcome: Option<stream::Outcome>,
    /// With several LMs, each LM's outcome (when every LM has a detection).
    pub per_lm: Option<Vec<stream::Outcome>>,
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
    /// The sensor modules' operations, when the run counts them (8.10); learning adds
    /// its own in [`learn_into`].
    pub flops: Option<Flops>,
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
    let training = &config.training;
    let ids = config.training_patch_ids();
    if ids.len() > 1 && training.agent != AgentKind::Distant {
        return Err(EpisodeError::Setup(
            "training with several patches is implemented for the distant agent only".into(),
        ));
    }
    let learners = ids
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
    if config.flops.count {
        sms.iter_mut().for_each(SensorModule::count_flops);
    }
    let obs = env.reset(&placement(object, rotation)).map_err(env_err)?;
    let mut run = Exploration {
        config,
        ids,
        learners,
        sms,
        obs,
        env_steps: 0,
        processed: 0,
        states: record.then(Vec::new),
    };
    match training.agent {
        AgentKind::Distant => run.spiral_scan(env)?,
        AgentKind::Surface => run.surface_walk(env, &mut crate::seeds::policy_rng(seed))?,
    }
    // The spiral scan's and the surface walk's own arithmetic is not counted.
    let flops = config.flops.count.then(|| Flops {
        sensor_module: run
            .sms
            .iter_mut()
            .filter_map(SensorModule::take_flops)
            .sum(),
        ..Flops::default()
    });
    Ok(TrainingEpisode {
        epoch,
        rotation_deg: rotation,
        flops,
        learners: run.learners,
        processed: run.processed,
        env_steps: run.env_steps,
        recorded: run.states.map(|states| RecordedEpisode {
            object: object.into(),
            rotation_deg: rotation,
            states,
            outcome: None,
            per_lm: None,
            env_steps: run.env_steps,
        }),
    })
}

/// A training episode in progress: the patches' SMs and learners, the current
/// observation, the step counts and, when recording, the delivered States.
struct Exploration<'a> {
    config: &'a ExperimentConfig,
    ids: Vec<String>,
    learners: Vec<Learner>,
    sms: Vec<SensorModule>,
    obs: Observation,
    env_steps: usize,
    /// Steps on which an LM buffered an observation (Monty's exploratory steps).
    processed: usize,
    states: Option<Vec<(usize, usize, State)>>,
}

impl Exploration<'_> {
    /// The episode is over: enough exploratory steps, or the env-step limit.
    fn done(&self) -> bool {
        let training = &self.config.training;
        self.processed >= training.num_exploratory_steps
            || self.env_steps >= training.max_total_steps
    }

    /// Keeps a delivered State of LM `lm` for the recording.
    fn keep(&mut self, lm: usize, state: &State) {
        if let Some(states) = &mut self.states {
            if state.pass_message {
                states.push((self.env_steps, lm, state.clone()));
            }
        }
    }

    /// The distant agent: positioned on the object, then the spiral scan (7.5), every
    /// patch's LM learning from its own patch.
    fn spiral_scan<E: Environment>(&mut self, env: &mut E) -> Result<(), EpisodeError> {
        let agent_id = "agent_0";
        position_patch(env, &mut self.obs, self.config, agent_id, &self.ids[0])?;
        let mut scan = SpiralScan::new(agent_id, &self.config.motor);
        let ids = self.ids.clone();
        let patch_ids: Vec<&str> = ids.iter().map(String::as_str).collect();
        loop {
            // A step counts when any LM processed it (Monty's exploratory steps).
            let mut any = false;
            for lm in 0..self.ids.len() {
                let state = self.sms[lm].step(image(&self.obs, &self.ids[lm])?, false);
                any |= self.learners[lm].observe(&state)?;
                self.keep(lm, &state);
            }
            self.processed += usize::from(any);
            if self.done() {
                break;
            }
            let Some(action) = scan.next_action() else {
                break;
            };
            self.obs = env.step_rendering(&[action], &patch_ids).map_err(env_err)?;
            self.env_steps += 1;
        }
        Ok(())
    }

    /// The surface agent's exploration (7.6) with one patch.
    fn surface_walk<E: Environment>(
        &mut self,
        env: &mut E,
        rng: &mut ChaCha8Rng,
    ) -> Result<(), EpisodeError> {
        let mut policy = SurfacePolicy::new("agent_0", &self.config.motor);
        let mut motor_only = policy.first_observation_motor_only();
        loop {
            // The policy reads a step's curvatures only where the step after an
            // OrientVertical chooses the tangential heading (7.6.2), a motor-only step
            // when a re-finding move came in between; no LM sees motor-only States. So
            // the other motor-only steps skip the curvature fit.
            let reads_curvatures = policy.last_action() == Some(SurfaceAction::OrientVertical);
            let (state, percept) = self.sms[0].step_with_percept_reading(
                image(&self.obs, PATCH)?,
                motor_only,
                reads_curvatures,
            );
            let reading = percept.reading();
            if self.learners[0].observe(&state)? {
                self.processed += 1;
            }
            self.keep(0, &state);
            if self.done() {
                break;
            }
            let decision = decide(env, &mut self.obs, &mut policy, &state, &reading, rng)?;
            motor_only = decision.motor_only;
            self.obs = env
                .step_rendering(&decision.actions, &[PATCH])
                .map_err(env_err)?;
            self.env_steps += 1;
        }
        Ok(())
    }
}

/// Learns the training episodes of `object`, sorted by epoch, into fresh stores holding
/// only it, one per patch (ALGORITHM.md 3.2: with several patches every LM learns from its
/// own patch; the locations are all in B, so the models share one frame); also returns
/// the recorded episodes, in the same order, and a copy of the stores after each epoch
/// count of `after` (the checkpoints of a few-shot training, ALGORITHM.md 8.8).
pub fn learn_episodes(
    object: &str,
    episodes: Vec<TrainingEpisode>,
    after: &[usize],
) -> (
    Vec<ModelStore>,
    Vec<RecordedEpisode>,
    Vec<Snapshot>,
    Option<Flops>,
) {
    let lms = episodes.first().map_or(0, |e| e.learners.len());
    let mut stores: Vec<ModelStore> = (0..lms).map(|_| ModelStore::new()).collect();
    let (recorded, snapshots, flops) = learn_into(&mut stores, object, episodes, after);
    (stores, recorded, snapshots, flops)
}

/// The models after the first episodes (the checkpoint of an earlier epoch count), with
/// the operations counted up to there when the run counts them.
pub type Snapshot = (Vec<ModelStore>, Option<Flops>);

/// [`learn_episodes`] into `stores` (one per patch), which may hold other objects'
/// models: learning `object` changes only its own (continual learning, ALGORITHM.md
/// 8.8). Returns the recorded episodes, the snapshots before the episodes `after` and
/// the operations counted (when the run counts them).
pub fn learn_into(
    stores: &mut [ModelStore],
    object: &str,
    mut episodes: Vec<TrainingEpisode>,
    after: &[usize],
) -> (Vec<RecordedEpisode>, Vec<Snapshot>, Option<Flops>) {
    episodes.sort_by_key(|e| e.epoch);
    let mut recorded = Vec::new();
    let mut snapshots = Vec::new();
    let mut total: Option<Flops> = None;
    for (learned, mut episode) in episodes.into_iter().enumerate() {
        if after.contains(&learned) {
            snapshots.push((stores.to_vec(), total));
        }
        let body_from_model = from_euler_xyz_deg(episode.rotation_deg);
        let mut added = 0;
        let mut flops = episode.flops;
        for (learner, store) in episode.learners.iter_mut().zip(stores.iter_mut()) {
            added += learner.finish_episode_counted(
                store,
                object,
                &body_from_model,
                &Vec3::from(OBJECT_POSITION),
                flops.as_mut(),
            );
        }
        if let Some(f) = &flops {
            total.get_or_insert_with(Flops::default).add(f);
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
    (recorded, snapshots, total)
}

/// The decision of `policy` on a step that sensed `state` and `percept` on the first
/// patch of `obs`, with the view finder's reading when the policy needs it (the view
/// finder is then rendered if the step skipped it).
pub(crate) fn decide<E: Environment, P: MotorPolicy + ?Sized>(
    env: &mut E,
    obs: &mut Observation,
    policy: &mut P,
    state: &State,
    percept: &PatchReading,
    rng: &mut ChaCha8Rng,
) -> Result<Decision, EpisodeError> {
    let finder = if policy.needs_view_finder(percept) {
        view_finder(env, obs)?;
        Some(ViewFinderReading::new(
            image(obs, PATCH)?,
            image(obs, VIEW_FINDER)?,
        ))
    } else {
        None
    };
    let input = PolicyInput {
        percept,
        state,
        agent: &obs.agent,
        view_finder: finder,
    };
    Ok(policy.next(&input, rng))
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
    /// In a continual condition, the task after which it is evaluated (the memory then
    /// holds the objects of tasks 0 to `task`).
    pub task: Option<usize>,
}
