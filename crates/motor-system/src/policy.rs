//! The one interface of the motor policies that run between jumps (ALGORITHM.md 7.4,
//! 7.6): [`MotorPolicy`], with what a policy reads each step ([`PolicyInput`]) and what
//! it decides ([`Decision`]).
//!
//! The caller owns the environment: it renders the view finder when a policy asks for
//! it, executes a decision's actions in one environment step, and executes goal-state
//! jumps and their undo itself (7.7), telling the policy when a jump landed.

use cmp_messages::{Action, AgentState, PatchReading, State};
use environment::CameraImage;
use rand_chacha::ChaCha8Rng;

/// A motor policy of one agent during an episode: each step, the actions that follow
/// from the first patch's reading and the agent's state. Implemented by the distant
/// agent's inference policy ([`crate::distant::InferencePolicy`], 7.4) and the surface
/// agent's policy ([`crate::surface::SurfacePolicy`], 7.6). The spiral scan of learning
/// (7.5) is not one: it reads nothing and ends the episode, so it is a plain sequence of
/// actions ([`crate::distant::SpiralScan`]).
///
/// Per step the caller calls [`Self::propose`] (when [`Self::proposes`]), then lets the
/// goal-state generator decide on a jump, then, when there is no jump, [`Self::next`];
/// every method that takes `rng` may draw from it, in that order.
pub trait MotorPolicy {
    /// True when the episode's first observation is motor-only (the surface agent,
    /// 7.6.1).
    fn first_observation_motor_only(&self) -> bool {
        false
    }

    /// True when the policy reads the view finder's image on every step, through
    /// [`Self::propose`]; the caller then renders the view finder with every step.
    fn proposes(&self) -> bool {
        false
    }

    /// This step's proposal from the view finder's image, made before the goal-state
    /// generator decides whether to jump (7.4b, 6.7). Called once per step when
    /// [`Self::proposes`] is true.
    fn propose(&mut self, _view_finder: &CameraImage, _rng: &mut ChaCha8Rng) {}

    /// Whether [`Self::next`], on a step that sensed `percept`, reads
    /// [`PolicyInput::view_finder`]; when false the caller may skip rendering the view
    /// finder and pass `None`.
    fn needs_view_finder(&self, _percept: &PatchReading) -> bool {
        false
    }

    /// The decision of a step on which no jump is made.
    fn next(&mut self, input: &PolicyInput<'_>, rng: &mut ChaCha8Rng) -> Decision;

    /// A jump has landed (7.7): the policy continues from the new pose.
    fn after_jump(&mut self);
}

/// What a policy reads each step: the first patch's percept and State, and the agent.
#[derive(Debug, Clone, Copy)]
pub struct PolicyInput<'a> {
    /// The patch's raw percept (on-object flag, coverage, depths, normal, curvatures).
    pub percept: &'a PatchReading,
    /// The patch's State after noise (location, pose vectors).
    pub state: &'a State,
    /// The agent's proprioceptive state.
    pub agent: &'a AgentState,
    /// What the view finder shows, when [`MotorPolicy::needs_view_finder`] asked for it.
    pub view_finder: Option<ViewFinderReading>,
}

/// The two numbers the surface policy reads from the view finder when it re-finds the
/// object (7.6.1 `touch_object`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewFinderReading {
    /// Depth at the view finder's centre pixel, metres.
    pub centre_depth_m: f64,
    /// The view finder's offset behind the patch along the agent's z, metres.
    pub offset_z_m: f64,
}

impl ViewFinderReading {
    /// The reading of `view_finder`'s image, with its offset from `patch`'s camera.
    pub fn new(patch: &CameraImage, view_finder: &CameraImage) -> Self {
        let centre = view_finder.index(view_finder.height / 2, view_finder.width / 2);
        Self {
            centre_depth_m: f64::from(view_finder.depth_m[centre]),
            offset_z_m: (patch.body_from_camera.inverse() * view_finder.body_from_camera)
                .translation
                .vector
                .z,
        }
    }
}

/// A policy's decision: actions for one environment step, and whether the observation
/// they lead to is motor-only (not offered to the LM, 7.8).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Actions to execute in one step.
    pub actions: Vec<Action>,
    /// True when the next observation is motor-only.
    pub motor_only: bool,
}
