//! The Cortical Messaging Protocol: the message types every module exchanges
//! (ALGORITHM.md section 1) and the rotation math they are written in (section 0).
//!
//! Invariant: this crate is the API boundary between modules. It holds data types and
//! pure math only: no IO, no simulator types, no module logic.

pub mod flops;
pub mod geometry;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use geometry::{PoseVectors, Quat, Rot3, Transform, Vec3};

/// Who sent a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SenderType {
    /// A sensor module.
    #[serde(rename = "SM")]
    SensorModule,
    /// A learning module.
    #[serde(rename = "LM")]
    LearningModule,
    /// A goal-state generator.
    #[serde(rename = "GSG")]
    GoalStateGenerator,
}

/// Morphological features: the pose of the sensed surface patch.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MorphologicalFeatures {
    /// Rows `n`, `d1`, `d2` in the body frame; present only when features were extracted.
    pub pose_vectors: Option<PoseVectors>,
    /// `|k1 - k2| >= pc1_is_pc2_threshold`: the curvature directions are meaningful.
    pub pose_fully_defined: Option<bool>,
    /// 1.0 when the centre pixel is on the object, else 0.0.
    pub on_object: f64,
}

/// Non-morphological features (ALGORITHM.md 2.5). Each is present only when configured
/// and extracted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Features {
    /// Hue, saturation, value of the centre pixel, each in [0, 1] before noise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hsv: Option<[f64; 3]>,
    /// `sign(k) ln(1 + |k|)` of `(k1, k2)`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub principal_curvatures_log: Option<[f64; 2]>,
    /// `(k1, k2)` in 1/m, `k1 >= k2`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub principal_curvatures: Option<[f64; 2]>,
    /// Fraction of the patch's pixels on the object mask.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_coverage: Option<f64>,
    /// Minimum depth over on-mask pixels, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_depth: Option<f64>,
    /// Mean depth over on-mask pixels, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_depth: Option<f64>,
    /// RGBA of the centre pixel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rgba: Option<[u8; 4]>,
    /// `k1 k2`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaussian_curvature: Option<f64>,
    /// `(k1 + k2) / 2`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_curvature: Option<f64>,
    /// Scaled and clipped Gaussian curvature.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaussian_curvature_sc: Option<f64>,
    /// Scaled and clipped mean curvature.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_curvature_sc: Option<f64>,
    /// In an LM's output: the recognised object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_id: Option<String>,
}

/// A CMP State (Monty's `Message`): a location, the pose at that location and features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Location in the body frame; `None` only in an LM's hierarchical output.
    pub location: Option<Vec3>,
    /// Pose vectors, pose_fully_defined and on_object.
    pub morphological_features: MorphologicalFeatures,
    /// Colour, curvature and the other configured features.
    pub non_morphological_features: Features,
    /// In [0, 1]; sensor modules always send 1.0.
    pub confidence: f64,
    /// Deliver the message this step (false on motor-only steps).
    pub pass_message: bool,
    /// True: the LM runs its evidence update. False: location-only (the LM only
    /// displaces its hypotheses). Monty's old `use_state`.
    pub process_features_in_lm: bool,
    /// `"patch"`, `"view_finder"`, `"LM_0"`, ...
    pub sender_id: String,
    /// The kind of sender.
    pub sender_type: SenderType,
    /// Attached by the receiving LM: sensed location minus the last location, in B.
    #[serde(default)]
    pub displacement: Option<Vec3>,
}

/// Why a message failed the CMP checks of ALGORITHM.md section 1.
#[derive(Debug, Error, PartialEq)]
pub enum MessageError {
    /// A State that processes features lacks pose vectors or pose_fully_defined.
    #[error("state from '{sender}' processes features but has no {missing}")]
    MissingFeature {
        /// The sender id.
        sender: String,
        /// The missing field.
        missing: &'static str,
    },
    /// A value outside its documented range, or not finite.
    #[error("state from '{sender}': {field} = {value} is out of range ({expected})")]
    OutOfRange {
        /// The sender id.
        sender: String,
        /// The offending field.
        field: &'static str,
        /// The value found, formatted.
        value: String,
        /// What was expected.
        expected: &'static str,
    },
}

impl State {
    /// Monty's `use_state`: whether the LM processes this State's features.
    pub fn use_state(&self) -> bool {
        self.process_features_in_lm
    }

    /// The pose vectors and pose_fully_defined flag, when features are processed.
    pub fn pose(&self) -> Option<(PoseVectors, bool)> {
        let m = &self.morphological_features;
        Some((m.pose_vectors?, m.pose_fully_defined?))
    }

    /// True when the centre of the sensed patch was on the object.
    pub fn on_object(&self) -> bool {
        self.morphological_features.on_object > 0.0
    }

    /// The checks Monty's `Message` constructor runs (ALGORITHM.md section 1), plus
    /// finiteness: a State never carries NaN or infinity.
    pub fn validate(&self) -> Result<(), MessageError> {
        let out_of_range = |field, value: String, expected| MessageError::OutOfRange {
            sender: self.sender_id.clone(),
            field,
            value,
            expected,
        };
        if !(0.0..=1.0).contains(&self.confidence) {
            return Err(out_of_range(
                "confidence",
                self.confidence.to_string(),
                "[0, 1]",
            ));
        }
        if let Some(location) = &self.location {
            if !location.iter().all(|v| v.is_finite()) {
                return Err(out_of_range("location", format!("{location:?}"), "finite"));
            }
        }
        if !self.process_features_in_lm {
            return Ok(());
        }
        let m = &self.morphological_features;
        let pose_vectors = m.pose_vectors.ok_or_else(|| MessageError::MissingFeature {
            sender: self.sender_id.clone(),
            missing: "pose_vectors",
        })?;
        if m.pose_fully_defined.is_none() {
            return Err(MessageError::MissingFeature {
                sender: self.sender_id.clone(),
                missing: "pose_fully_defined",
            });
        }
        if !pose_vectors.is_finite() {
            return Err(out_of_range(
                "pose_vectors",
                format!("{pose_vectors:?}"),
                "finite",
            ));
        }
        let f = &self.non_morphological_features;
        let finite = f
            .hsv
            .iter()
            .flatten()
            .chain(f.principal_curvatures_log.iter().flatten());
        for v in finite {
            if !v.is_finite() {
                return Err(out_of_range("features", v.to_string(), "finite"));
            }
        }
        Ok(())
    }
}

/// Extra information a hypothesis-testing goal carries (ALGORITHM.md section 1).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GoalInfo {
    /// The surface point the goal wants to sense, in B.
    pub proposed_surface_loc: Option<Vec3>,
    /// Which hypothesis the goal tests (object id).
    pub hypothesis_to_test: Option<String>,
    /// Whether the motor system reached the goal.
    pub achieved: Option<bool>,
    /// The LM step at which the goal was produced.
    pub matching_step_when_output_goal_set: Option<usize>,
}

/// A CMP goal state (Monty's `Goal`): where an agent should go and which way to look.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalState {
    /// Target agent position in B.
    pub location: Option<Vec3>,
    /// Rows of the goal's pose vectors; row 0 is the direction to look. Absent rows are
    /// `None` (Monty writes NaN).
    pub pose_vectors: [Option<Vec3>; 3],
    /// How confident the sender is that this goal is useful, in [0, 1].
    pub confidence: f64,
    /// The sender id.
    pub sender_id: String,
    /// The kind of sender (`GSG` or `SM`).
    pub sender_type: SenderType,
    /// Hypothesis-testing details.
    pub info: GoalInfo,
}

/// One hypothesis in a vote: a location in the object's model frame and the
/// hypothesised `body_from_model` rotation, with its scaled evidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VoteHypothesis {
    /// Hypothesis location in the model frame M.
    pub location: Vec3,
    /// The hypothesis' `R_BM`.
    pub body_from_model: Rot3,
    /// Scaled evidence in [-1, 1].
    pub confidence: f64,
}

/// A vote from one LM to others (ALGORITHM.md section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Vote {
    /// The sending LM.
    pub sender_id: String,
    /// Per object, the hypotheses above the vote threshold.
    pub possible_states: BTreeMap<String, Vec<VoteHypothesis>>,
    /// The sender's current sensed location in B.
    pub sensed_location: Vec3,
    /// The sender's current sensed pose vectors in B.
    pub sensed_pose_vectors: PoseVectors,
}

/// An agent command (ALGORITHM.md section 1 "Actions", 7.2). Angles in degrees and
/// distances in metres, as in Monty's action API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
pub enum Action {
    /// Pitch the sensor mount up by `rotation_degrees`, clamped to +-`constraint_degrees`.
    LookUp {
        /// The agent.
        agent_id: String,
        /// Pitch increment.
        rotation_degrees: f64,
        /// Pitch bound.
        constraint_degrees: f64,
    },
    /// Pitch the sensor mount down.
    LookDown {
        /// The agent.
        agent_id: String,
        /// Pitch decrement.
        rotation_degrees: f64,
        /// Pitch bound.
        constraint_degrees: f64,
    },
    /// Yaw the agent body left: `R <- R Ry(+theta)`.
    TurnLeft {
        /// The agent.
        agent_id: String,
        /// Yaw increment.
        rotation_degrees: f64,
    },
    /// Yaw the agent body right: `R <- R Ry(-theta)`.
    TurnRight {
        /// The agent.
        agent_id: String,
        /// Yaw decrement.
        rotation_degrees: f64,
    },
    /// Move along the agent's -z; negative moves back.
    MoveForward {
        /// The agent.
        agent_id: String,
        /// Distance in metres.
        distance: f64,
    },
    /// Move by `distance` along `direction`, a unit vector in the **body** frame
    /// (applied once: ALGORITHM.md 7.2, Habitat semantics).
    MoveTangentially {
        /// The agent.
        agent_id: String,
        /// Distance in metres.
        distance: f64,
        /// Direction in the body frame.
        direction: Vec3,
    },
    /// Move left, turn right by theta, move forward (orbits the fixated point).
    OrientHorizontal {
        /// The agent.
        agent_id: String,
        /// Turn angle.
        rotation_degrees: f64,
        /// Leftward move before the turn.
        left_distance: f64,
        /// Forward move after the turn.
        forward_distance: f64,
    },
    /// Move down, pitch the body up by theta, move forward.
    OrientVertical {
        /// The agent.
        agent_id: String,
        /// Pitch angle.
        rotation_degrees: f64,
        /// Downward move before the pitch.
        down_distance: f64,
        /// Forward move after the pitch.
        forward_distance: f64,
    },
    /// Absolute agent pose in B.
    SetAgentPose {
        /// The agent.
        agent_id: String,
        /// Position in B.
        location: Vec3,
        /// Rotation `body_from_agent`, scalar first.
        rotation_quat_wxyz: [f64; 4],
    },
    /// Sensor-mount rotation relative to the agent (only the pitch is kept).
    SetSensorRotation {
        /// The agent.
        agent_id: String,
        /// Rotation `agent_from_sensor`, scalar first.
        rotation_quat_wxyz: [f64; 4],
    },
}

impl Action {
    /// The agent the action is for.
    pub fn agent_id(&self) -> &str {
        match self {
            Action::LookUp { agent_id, .. }
            | Action::LookDown { agent_id, .. }
            | Action::TurnLeft { agent_id, .. }
            | Action::TurnRight { agent_id, .. }
            | Action::MoveForward { agent_id, .. }
            | Action::MoveTangentially { agent_id, .. }
            | Action::OrientHorizontal { agent_id, .. }
            | Action::OrientVertical { agent_id, .. }
            | Action::SetAgentPose { agent_id, .. }
            | Action::SetSensorRotation { agent_id, .. } => agent_id,
        }
    }

    /// A jump to an absolute agent pose with the sensor mount reset (ALGORITHM.md 7.7).
    pub fn jump(agent_id: &str, location: Vec3, body_from_agent: &Quat) -> [Action; 2] {
        [
            Action::SetAgentPose {
                agent_id: agent_id.to_owned(),
                location,
                rotation_quat_wxyz: geometry::quat_to_wxyz(body_from_agent),
            },
            Action::SetSensorRotation {
                agent_id: agent_id.to_owned(),
                rotation_quat_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
        ]
    }
}

/// Proprioceptive state of one sensor: its pose relative to its agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorState {
    /// Sensor id (`"patch"`, `"view_finder"`, ...).
    pub sensor_id: String,
    /// `agent_from_sensor`.
    pub agent_from_sensor: Transform,
}

/// Proprioceptive state of one agent (Monty's `AgentState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    /// Agent id.
    pub agent_id: String,
    /// `body_from_agent`.
    pub body_from_agent: Transform,
    /// The sensor-mount pitch, radians (shared by all sensors of the agent).
    pub sensor_pitch_rad: f64,
    /// The agent's sensors.
    pub sensors: Vec<SensorState>,
}

/// What a motor policy reads of a patch besides its State: the sensor module's raw
/// percept before noise (the surface policy's distance keeping, re-finding and
/// curvature-informed headings, ALGORITHM.md 7.6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PatchReading {
    /// Whether the centre pixel is on the object.
    pub on_object: bool,
    /// Fraction of the patch on the object.
    pub object_coverage: f64,
    /// `(min_depth, mean_depth)` over on-object pixels, metres; `None` for none.
    pub min_mean_depth_m: Option<(f64, f64)>,
    /// The surface normal at the centre, when surface features were extracted.
    pub normal: Option<Vec3>,
    /// The principal curvatures `[k1, k2]` without noise, when extracted.
    pub curvatures: Option<[f64; 2]>,
}

/// Messages for tests, behind the `testing` feature (and in this crate's own tests).
#[cfg(any(test, feature = "testing"))]
pub mod testing {
    use super::*;

    /// A processed, on-object sensor-module State, as a patch sends it to its LM: the
    /// location in the body frame, the pose vectors (fully defined), the HSV colour and
    /// the log principal curvatures; sender `patch`, confidence 1.
    pub fn on_object_state(
        location: Vec3,
        pose_vectors: PoseVectors,
        hsv: [f64; 3],
        principal_curvatures_log: [f64; 2],
    ) -> State {
        State {
            location: Some(location),
            morphological_features: MorphologicalFeatures {
                pose_vectors: Some(pose_vectors),
                pose_fully_defined: Some(true),
                on_object: 1.0,
            },
            non_morphological_features: Features {
                hsv: Some(hsv),
                principal_curvatures_log: Some(principal_curvatures_log),
                ..Features::default()
            },
            confidence: 1.0,
            pass_message: true,
            process_features_in_lm: true,
            sender_id: "patch".into(),
            sender_type: SenderType::SensorModule,
            displacement: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor_state(process: bool) -> State {
        State {
            process_features_in_lm: process,
            ..testing::on_object_state(
                Vec3::new(0.0, 1.5, 0.01),
                PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
                [0.1, 0.5, 0.9],
                [2.0, -1.0],
            )
        }
    }

    #[test]
    fn state_round_trips_through_json() {
        let s = sensor_state(true);
        let json = serde_json::to_string(&s).unwrap();
        assert!(json.contains("\"sender_type\":\"SM\""));
        let back: State = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
        assert!(back.validate().is_ok());
    }

    #[test]
    fn validate_rejects_missing_pose_and_nan() {
        let mut s = sensor_state(true);
        s.morphological_features.pose_vectors = None;
        assert!(matches!(
            s.validate(),
            Err(MessageError::MissingFeature {
                missing: "pose_vectors",
                ..
            })
        ));
        // A location-only State needs no pose.
        s.process_features_in_lm = false;
        assert!(s.validate().is_ok());
        let mut s = sensor_state(true);
        s.non_morphological_features.hsv = Some([f64::NAN, 0.0, 0.0]);
        assert!(s.validate().is_err());
        let mut s = sensor_state(false);
        s.confidence = 1.5;
        assert!(s.validate().is_err());
    }

    #[test]
    fn actions_serialise_with_a_snake_case_tag() {
        let a = Action::TurnLeft {
            agent_id: "agent_0".into(),
            rotation_degrees: 5.0,
        };
        let json = serde_json::to_string(&a).unwrap();
        assert_eq!(
            json,
            r#"{"action":"turn_left","agent_id":"agent_0","rotation_degrees":5.0}"#
        );
        let back: Action = serde_json::from_str(&json).unwrap();
        assert_eq!(back, a);
        let jump = Action::jump("agent_0", Vec3::new(0.0, 1.5, 0.1), &Quat::identity());
        assert_eq!(jump[1].agent_id(), "agent_0");
        let bad = serde_json::from_str::<Action>(r#"{"action":"fly","agent_id":"a"}"#);
        assert!(bad.is_err());
    }
}
