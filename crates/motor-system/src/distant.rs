//! Distant-agent policies: the inference policy (ALGORITHM.md 7.4), which is the
//! informed random walk (7.4a) or salience saccades with the walk as fallback (7.4b),
//! and the spiral scan used for learning (7.5).

use cmp_messages::geometry::Vec3;
use cmp_messages::Action;
use environment::CameraImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::policy::{Decision, MotorPolicy, PolicyInput};
use crate::salience::{look_at, SalienceSaccades};
use crate::{DistantPolicy, MotorConfig};

fn look_up(agent_id: &str, degrees: f64, constraint: f64) -> Action {
    Action::LookUp {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
        constraint_degrees: constraint,
    }
}

fn look_down(agent_id: &str, degrees: f64, constraint: f64) -> Action {
    Action::LookDown {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
        constraint_degrees: constraint,
    }
}

fn turn_left(agent_id: &str, degrees: f64) -> Action {
    Action::TurnLeft {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
    }
}

fn turn_right(agent_id: &str, degrees: f64) -> Action {
    Action::TurnRight {
        agent_id: agent_id.into(),
        rotation_degrees: degrees,
    }
}

/// The action that undoes `action` (same type, negated amount).
fn negated(action: &Action) -> Action {
    match action.clone() {
        Action::LookUp {
            agent_id,
            rotation_degrees,
            constraint_degrees,
        } => Action::LookUp {
            agent_id,
            rotation_degrees: -rotation_degrees,
            constraint_degrees,
        },
        Action::LookDown {
            agent_id,
            rotation_degrees,
            constraint_degrees,
        } => Action::LookDown {
            agent_id,
            rotation_degrees: -rotation_degrees,
            constraint_degrees,
        },
        Action::TurnLeft {
            agent_id,
            rotation_degrees,
        } => Action::TurnLeft {
            agent_id,
            rotation_degrees: -rotation_degrees,
        },
        Action::TurnRight {
            agent_id,
            rotation_degrees,
        } => Action::TurnRight {
            agent_id,
            rotation_degrees: -rotation_degrees,
        },
        other => other,
    }
}

/// The informed random walk (ALGORITHM.md 7.4a): while the patch centre is on the
/// object, a uniformly chosen 5-degree look or turn; after a step off the object, the
/// opposite of the last action, so the view returns to where it was.
#[derive(Debug, Clone)]
pub struct RandomWalk {
    agent_id: String,
    rotation_degrees: f64,
    constraint_degrees: f64,
    undo: Option<Action>,
}

impl RandomWalk {
    /// A walk for `agent_id` with the config's step and pitch bound.
    pub fn new(agent_id: &str, config: &MotorConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            rotation_degrees: config.rotation_degrees,
            constraint_degrees: config.constraint_degrees,
            undo: None,
        }
    }

    /// Forgets the last action (after a jump or at an episode start).
    pub fn reset(&mut self) {
        self.undo = None;
    }

    /// The next actions given whether the patch centre is on the object.
    pub fn next(&mut self, on_object: bool, rng: &mut ChaCha8Rng) -> Vec<Action> {
        let (id, step, bound) = (
            self.agent_id.as_str(),
            self.rotation_degrees,
            self.constraint_degrees,
        );
        if on_object {
            let action = match rng.gen_range(0..4) {
                0 => look_up(id, step, bound),
                1 => look_down(id, step, bound),
                2 => turn_left(id, step),
                _ => turn_right(id, step),
            };
            self.undo = Some(negated(&action));
            vec![action]
        } else if let Some(undo) = self.undo.take() {
            self.undo = Some(negated(&undo));
            vec![undo]
        } else {
            Vec::new()
        }
    }
}

/// The distant agent's [`MotorPolicy`] between jumps during inference (ALGORITHM.md
/// 7.4): the informed random walk, or salience saccades onto the view finder's best goal
/// with the walk when the view finder sees no object.
///
/// With saccades, the view finder's goals are computed on every step before the
/// hypothesis-testing policy decides on a jump ([`MotorPolicy::propose`]), as HEAD's
/// `SalienceSM` steps with the other sensor modules, before the policy selector gives a
/// jump precedence (6.7). HEAD's distant agent has no motor-only steps, so the goals are
/// always fresh: after a jump (this project's one motor-only distant step, 7.7) the
/// view finder's current image is used.
#[derive(Debug, Clone)]
pub struct InferencePolicy {
    agent_id: String,
    view_finder_id: String,
    constraint_degrees: f64,
    walk: RandomWalk,
    saccades: Option<SalienceSaccades>,
    /// This step's saccade goal, from [`MotorPolicy::propose`].
    goal: Option<Vec3>,
}

impl InferencePolicy {
    /// The `policy` of `agent_id`, whose saccades aim the sensor `view_finder_id`.
    pub fn new(
        agent_id: &str,
        view_finder_id: &str,
        policy: DistantPolicy,
        config: &MotorConfig,
    ) -> Self {
        Self {
            agent_id: agent_id.into(),
            view_finder_id: view_finder_id.into(),
            constraint_degrees: config.constraint_degrees,
            walk: RandomWalk::new(agent_id, config),
            saccades: (policy == DistantPolicy::SalienceSaccades)
                .then(|| SalienceSaccades::new(&config.salience)),
            goal: None,
        }
    }
}

impl MotorPolicy for InferencePolicy {
    /// With saccades, every step.
    fn proposes(&self) -> bool {
        self.saccades.is_some()
    }

    /// With saccades, this step's goal: the return inhibitor steps and the noise is drawn
    /// whether or not a jump then wins.
    fn propose(&mut self, view_finder: &CameraImage, rng: &mut ChaCha8Rng) {
        if let Some(saccades) = &mut self.saccades {
            self.goal = saccades.goal(view_finder, rng);
        }
    }

    /// A look at this step's saccade goal, or the random walk given the (central)
    /// patch's on-object flag. HEAD's distant agent has no motor-only steps.
    fn next(&mut self, input: &PolicyInput<'_>, rng: &mut ChaCha8Rng) -> Decision {
        let decision = |actions| Decision {
            actions,
            motor_only: false,
        };
        if let Some(goal) = self.goal.take() {
            match look_at(
                input.agent,
                &self.view_finder_id,
                &goal,
                self.constraint_degrees,
            ) {
                Ok(actions) => return decision(actions),
                Err(e) => tracing::trace!("{}: {e}", self.agent_id),
            }
        }
        decision(self.walk.next(input.percept.on_object, rng))
    }

    /// The walk forgets its last action: there is nothing to undo.
    fn after_jump(&mut self) {
        self.walk.reset();
    }
}

/// The spiral scan of ALGORITHM.md 7.5: legs of Up 1, Left 1, Down 2, Right 2, Up 3, ...
/// 5-degree steps, stopping once a leg would span 90 degrees (307 actions).
#[derive(Debug, Clone)]
pub struct SpiralScan {
    agent_id: String,
    step_degrees: f64,
    constraint_degrees: f64,
    steps_per_leg: usize,
    action_index: usize,
    steps_on_leg: usize,
}

impl SpiralScan {
    /// A scan for `agent_id` with the config's step.
    pub fn new(agent_id: &str, config: &MotorConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            step_degrees: config.rotation_degrees,
            constraint_degrees: config.constraint_degrees,
            steps_per_leg: 1,
            action_index: 0,
            steps_on_leg: 0,
        }
    }

    /// The next action, or `None` when the scan is finished.
    pub fn next_action(&mut self) -> Option<Action> {
        if self.steps_per_leg as f64 * self.step_degrees >= 90.0 {
            return None;
        }
        if self.steps_on_leg == self.steps_per_leg {
            self.action_index += 1;
            self.steps_on_leg = 0;
            if self.action_index == 2 {
                self.steps_per_leg += 1;
            }
            if self.action_index == 4 {
                self.action_index = 0;
                self.steps_per_leg += 1;
            }
        }
        self.steps_on_leg += 1;
        let (id, step, bound) = (
            self.agent_id.as_str(),
            self.step_degrees,
            self.constraint_degrees,
        );
        Some(match self.action_index {
            0 => look_up(id, step, bound),
            1 => turn_left(id, step),
            2 => look_down(id, step, bound),
            _ => turn_right(id, step),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::geometry::Transform;
    use cmp_messages::{AgentState, PatchReading, SenderType, State};
    use rand::SeedableRng;

    /// A view finder at the origin looking down -z at a plane 0.2 m away filling the
    /// image, or seeing nothing.
    fn view_finder(sees_object: bool) -> CameraImage {
        let depth = if sees_object { 0.2 } else { 0.0 };
        CameraImage {
            sensor_id: "view_finder".into(),
            width: 64,
            height: 64,
            tan_half_fov: 1.0,
            rgb: vec![0; 3 * 64 * 64],
            depth_m: vec![depth; 64 * 64],
            body_from_camera: Transform::identity(),
        }
    }

    #[test]
    fn inference_policy_looks_at_the_saccade_goal_else_walks() {
        let config = MotorConfig::default();
        let agent = AgentState {
            agent_id: "agent_0".into(),
            body_from_agent: Transform::identity(),
            sensor_pitch_rad: 0.0,
            sensors: Vec::new(),
        };
        let state = State {
            location: None,
            morphological_features: Default::default(),
            non_morphological_features: Default::default(),
            confidence: 1.0,
            pass_message: true,
            process_features_in_lm: false,
            sender_id: "patch".into(),
            sender_type: SenderType::SensorModule,
            displacement: None,
        };
        let reading = |on_object| PatchReading {
            on_object,
            object_coverage: 1.0,
            min_mean_depth_m: None,
            normal: None,
            curvatures: None,
        };
        let (on, off) = (reading(true), reading(false));
        let input = |percept| PolicyInput {
            percept,
            state: &state,
            agent: &agent,
            view_finder: None,
        };
        // The random walk: a bare walk's actions and draws, never motor-only.
        let mut policy =
            InferencePolicy::new("agent_0", "view_finder", DistantPolicy::RandomWalk, &config);
        assert!(!policy.proposes());
        let mut walk = RandomWalk::new("agent_0", &config);
        let (mut rng, mut walk_rng) = (ChaCha8Rng::seed_from_u64(5), ChaCha8Rng::seed_from_u64(5));
        for percept in [&on, &on, &off, &on] {
            let decision = policy.next(&input(percept), &mut rng);
            assert!(!decision.motor_only);
            assert_eq!(
                decision.actions,
                walk.next(percept.on_object, &mut walk_rng)
            );
        }
        // After a jump there is nothing to undo off the object.
        policy.after_jump();
        assert!(policy.next(&input(&off), &mut rng).actions.is_empty());

        // Saccades: a look at the proposed goal, used once; the walk when the view
        // finder sees no object.
        let mut policy = InferencePolicy::new(
            "agent_0",
            "view_finder",
            DistantPolicy::SalienceSaccades,
            &config,
        );
        assert!(policy.proposes());
        policy.propose(&view_finder(true), &mut rng);
        let look = policy.next(&input(&on), &mut rng).actions;
        assert!(
            matches!(look[..], [Action::TurnLeft { .. }, Action::LookUp { .. }]),
            "{look:?}"
        );
        let walked = policy.next(&input(&on), &mut rng).actions;
        assert!(matches!(walked[..], [_]), "{walked:?}");
        policy.propose(&view_finder(false), &mut rng);
        let undo = policy.next(&input(&off), &mut rng).actions;
        assert_eq!(undo, vec![negated(&walked[0])]);
    }

    #[test]
    fn spiral_has_307_actions_in_growing_legs() {
        let mut scan = SpiralScan::new("agent_0", &MotorConfig::default());
        let mut actions = Vec::new();
        while let Some(a) = scan.next_action() {
            actions.push(a);
        }
        assert_eq!(actions.len(), 307);
        // Legs: Up 1, Left 1, Down 2, Right 2, Up 3 ...
        let kinds: Vec<&str> = actions
            .iter()
            .map(|a| match a {
                Action::LookUp { .. } => "U",
                Action::TurnLeft { .. } => "L",
                Action::LookDown { .. } => "D",
                _ => "R",
            })
            .collect();
        assert_eq!(kinds[..9].concat(), "ULDDRRUUU");
        assert_eq!(*kinds.last().unwrap(), "D");
    }

    #[test]
    fn random_walk_undoes_an_off_object_step_and_is_seeded() {
        let config = MotorConfig::default();
        let mut walk = RandomWalk::new("agent_0", &config);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let first = walk.next(true, &mut rng);
        let undo = walk.next(false, &mut rng);
        assert_eq!(undo, vec![negated(&first[0])]);
        // Two further off-object steps alternate, never drifting further away.
        let redo = walk.next(false, &mut rng);
        assert_eq!(redo, first);
        let mut a = RandomWalk::new("agent_0", &config);
        let mut b = RandomWalk::new("agent_0", &config);
        let (mut ra, mut rb) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        for _ in 0..50 {
            assert_eq!(a.next(true, &mut ra), b.next(true, &mut rb));
        }
        let mut fresh = RandomWalk::new("agent_0", &config);
        assert!(fresh.next(false, &mut rng).is_empty());
    }
}
