//! Agent kinematics: how each action moves the agent and its sensor mount
//! (ALGORITHM.md section 1 "Actions" and 7.2), shared by every backend so that all obey
//! the same code, and the agent state a backend reports. Pure math.

use cmp_messages::geometry::{
    quat_from_wxyz, rot_x, rot_y, to_euler_xyz_deg, transform, Transform, Vec3,
};
use cmp_messages::{Action, AgentState, Quat, SensorState};
use nalgebra::UnitQuaternion;

use crate::config::SensorSpec;
use crate::AgentKind;

/// An action the agent cannot take.
#[derive(Debug, Clone, PartialEq)]
pub enum ActionError {
    /// An action this agent kind does not have.
    Unsupported {
        /// The agent kind.
        agent: AgentKind,
        /// The action, formatted.
        action: String,
    },
    /// An action with unusable values.
    Invalid(String),
}

impl std::fmt::Display for ActionError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Unsupported { agent, action } => {
                write!(f, "the {agent:?} agent has no action {action}")
            }
            Self::Invalid(message) => write!(f, "invalid action: {message}"),
        }
    }
}

impl std::error::Error for ActionError {}

/// The pose of an agent and its sensor mount in the body frame B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentPose {
    /// Agent position `t_BA`, metres.
    pub position: Vec3,
    /// `R_BA` as a unit quaternion.
    pub rotation: Quat,
    /// Sensor-mount pitch `phi` about the agent's x axis, radians.
    pub sensor_pitch_rad: f64,
}

impl AgentPose {
    /// An agent at `position` with identity rotation and a level mount.
    pub fn at(position: Vec3) -> Self {
        Self {
            position,
            rotation: Quat::identity(),
            sensor_pitch_rad: 0.0,
        }
    }

    /// The agent state a backend reports: this pose, and each of `sensors` on the
    /// pitched mount at its offset.
    pub fn state(&self, agent_id: &str, sensors: &[SensorSpec]) -> AgentState {
        let mount_rotation = rot_x(self.sensor_pitch_rad);
        AgentState {
            agent_id: agent_id.to_owned(),
            body_from_agent: self.body_from_agent(),
            sensor_pitch_rad: self.sensor_pitch_rad,
            sensors: sensors
                .iter()
                .map(|s| SensorState {
                    sensor_id: s.id.clone(),
                    agent_from_sensor: transform(
                        mount_rotation,
                        mount_rotation * Vec3::from(s.offset_m),
                    ),
                })
                .collect(),
        }
    }

    /// `body_from_mount`: the agent pose followed by the mount pitch `Rx(phi)`. Every
    /// camera sits on the mount at its configured offset.
    pub fn body_from_mount(&self) -> Transform {
        let rotation = self.rotation.to_rotation_matrix() * rot_x(self.sensor_pitch_rad);
        transform(rotation, self.position)
    }

    /// `body_from_agent`.
    pub fn body_from_agent(&self) -> Transform {
        transform(self.rotation.to_rotation_matrix(), self.position)
    }

    fn axis(&self, axis: Vec3) -> Vec3 {
        self.rotation * axis
    }

    fn rotate_local(&mut self, local: nalgebra::Rotation3<f64>) {
        self.rotation *= UnitQuaternion::from_rotation_matrix(&local);
    }

    /// Applies `actions` in order for the agent `agent_id` of kind `kind`; an action
    /// of another agent is an error (and the ones after it are not applied).
    pub fn apply_all(
        &mut self,
        kind: AgentKind,
        agent_id: &str,
        actions: &[Action],
    ) -> Result<(), ActionError> {
        for action in actions {
            if action.agent_id() != agent_id {
                return Err(ActionError::Invalid(format!(
                    "action for agent '{}' but this environment's agent is '{agent_id}'",
                    action.agent_id()
                )));
            }
            self.apply(kind, action)?;
        }
        Ok(())
    }

    /// Applies one action. Angles are degrees and distances metres, as in the action
    /// API; an action the agent kind does not have is an error.
    pub fn apply(&mut self, kind: AgentKind, action: &Action) -> Result<(), ActionError> {
        let applied = self.apply_common(action)
            || if kind == AgentKind::Distant {
                self.apply_distant(action)
            } else {
                self.apply_surface(action)
            };
        if !applied {
            return Err(ActionError::Unsupported {
                agent: kind,
                action: format!("{action:?}"),
            });
        }
        if !self.position.iter().all(|v| v.is_finite())
            || !self.rotation.coords.iter().all(|v| v.is_finite())
        {
            return Err(ActionError::Invalid(format!(
                "{action:?} produced a non-finite pose"
            )));
        }
        Ok(())
    }

    /// Applies an action every agent kind has; false (and no change) for any other.
    fn apply_common(&mut self, action: &Action) -> bool {
        match *action {
            Action::MoveForward { distance, .. } => {
                self.position -= distance * self.axis(Vec3::z());
            }
            Action::SetAgentPose {
                location,
                rotation_quat_wxyz,
                ..
            } => {
                self.position = location;
                self.rotation = quat_from_wxyz(rotation_quat_wxyz);
            }
            Action::SetSensorRotation {
                rotation_quat_wxyz, ..
            } => {
                // MuJoCo's agents keep only the x Euler angle (ALGORITHM.md 7.2).
                let rotation = quat_from_wxyz(rotation_quat_wxyz).to_rotation_matrix();
                self.sensor_pitch_rad = to_euler_xyz_deg(&rotation)[0].to_radians();
            }
            _ => return false,
        }
        true
    }

    /// Applies an action only the distant agent has; false (and no change) for any
    /// other.
    fn apply_distant(&mut self, action: &Action) -> bool {
        match *action {
            Action::LookUp {
                rotation_degrees,
                constraint_degrees,
                ..
            } => {
                self.pitch_by(rotation_degrees, constraint_degrees);
            }
            Action::LookDown {
                rotation_degrees,
                constraint_degrees,
                ..
            } => {
                self.pitch_by(-rotation_degrees, constraint_degrees);
            }
            Action::TurnLeft {
                rotation_degrees, ..
            } => {
                self.rotate_local(rot_y(rotation_degrees.to_radians()));
            }
            Action::TurnRight {
                rotation_degrees, ..
            } => {
                self.rotate_local(rot_y(-rotation_degrees.to_radians()));
            }
            _ => return false,
        }
        true
    }

    /// Applies an action only the surface agent has; false (and no change) for any
    /// other.
    fn apply_surface(&mut self, action: &Action) -> bool {
        match *action {
            Action::MoveTangentially {
                distance,
                direction,
                ..
            } => {
                // ALGORITHM.md 7.2: the direction is already in B; apply it once.
                if distance != 0.0 {
                    self.position += distance * direction;
                }
            }
            Action::OrientHorizontal {
                rotation_degrees,
                left_distance,
                forward_distance,
                ..
            } => {
                self.position -= left_distance * self.axis(Vec3::x());
                self.rotate_local(rot_y(-rotation_degrees.to_radians()));
                self.position -= forward_distance * self.axis(Vec3::z());
            }
            Action::OrientVertical {
                rotation_degrees,
                down_distance,
                forward_distance,
                ..
            } => {
                self.position -= down_distance * self.axis(Vec3::y());
                self.rotate_local(rot_x(rotation_degrees.to_radians()));
                self.position -= forward_distance * self.axis(Vec3::z());
            }
            _ => return false,
        }
        true
    }

    fn pitch_by(&mut self, delta_deg: f64, constraint_deg: f64) {
        let bound = constraint_deg.abs().to_radians();
        self.sensor_pitch_rad =
            (self.sensor_pitch_rad + delta_deg.to_radians()).clamp(-bound, bound);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn actions_of_another_agent_are_refused_and_stop_the_rest() {
        let mut pose = AgentPose::at(Vec3::zeros());
        let turn = |id: &str| Action::TurnLeft {
            agent_id: id.into(),
            rotation_degrees: 10.0,
        };
        let e = pose
            .apply_all(
                AgentKind::Distant,
                "agent_0",
                &[turn("agent_1"), turn("agent_0")],
            )
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid action: action for agent 'agent_1' but this environment's agent is 'agent_0'"
        );
        assert_eq!(pose, AgentPose::at(Vec3::zeros()));
        pose.apply_all(AgentKind::Distant, "agent_0", &[turn("agent_0")])
            .unwrap();
        assert_ne!(pose, AgentPose::at(Vec3::zeros()));
    }

    fn agent() -> String {
        "agent_0".into()
    }

    #[test]
    fn distant_actions_follow_the_spec() {
        let mut pose = AgentPose::at(Vec3::new(0.0, 1.5, 0.2));
        pose.apply(
            AgentKind::Distant,
            &Action::MoveForward {
                agent_id: agent(),
                distance: 0.05,
            },
        )
        .unwrap();
        assert_relative_eq!(pose.position, Vec3::new(0.0, 1.5, 0.15), epsilon = 1e-12);
        // turn_left swings the view towards -x.
        pose.apply(
            AgentKind::Distant,
            &Action::TurnLeft {
                agent_id: agent(),
                rotation_degrees: 90.0,
            },
        )
        .unwrap();
        let forward = -(pose.rotation * Vec3::z());
        assert_relative_eq!(forward, Vec3::new(-1.0, 0.0, 0.0), epsilon = 1e-12);
        // look_up tilts towards +y and is clamped at the constraint.
        for _ in 0..30 {
            pose.apply(
                AgentKind::Distant,
                &Action::LookUp {
                    agent_id: agent(),
                    rotation_degrees: 5.0,
                    constraint_degrees: 90.0,
                },
            )
            .unwrap();
        }
        assert_relative_eq!(
            pose.sensor_pitch_rad,
            std::f64::consts::FRAC_PI_2,
            epsilon = 1e-12
        );
        let view = -(pose.body_from_mount().rotation * Vec3::z());
        assert_relative_eq!(view, Vec3::new(0.0, 1.0, 0.0), epsilon = 1e-12);
        assert!(pose
            .apply(
                AgentKind::Distant,
                &Action::MoveTangentially {
                    agent_id: agent(),
                    distance: 0.1,
                    direction: Vec3::x()
                }
            )
            .is_err());
    }

    #[test]
    fn surface_orient_actions_orbit_the_fixated_point() {
        // Looking at a point D ahead, orient_horizontal with l = tan(t) D and
        // f = D (1 - cos t) / cos t keeps that point at distance D straight ahead.
        let d = 0.025;
        let theta: f64 = 20.0;
        let t = theta.to_radians();
        let mut pose = AgentPose::at(Vec3::new(0.0, 1.5, 0.1));
        let target = pose.position - Vec3::z() * d;
        pose.apply(
            AgentKind::Surface,
            &Action::OrientHorizontal {
                agent_id: agent(),
                rotation_degrees: theta,
                left_distance: t.tan() * d,
                forward_distance: d * (1.0 - t.cos()) / t.cos(),
            },
        )
        .unwrap();
        let ahead = pose.position - (pose.rotation * Vec3::z()) * d;
        assert_relative_eq!(ahead, target, epsilon = 1e-12);
        let mut pose = AgentPose::at(Vec3::new(0.0, 1.5, 0.1));
        pose.apply(
            AgentKind::Surface,
            &Action::OrientVertical {
                agent_id: agent(),
                rotation_degrees: theta,
                down_distance: t.tan() * d,
                forward_distance: d * (1.0 - t.cos()) / t.cos(),
            },
        )
        .unwrap();
        let ahead = pose.position - (pose.rotation * Vec3::z()) * d;
        assert_relative_eq!(ahead, target, epsilon = 1e-12);
    }

    #[test]
    fn set_sensor_rotation_keeps_only_the_pitch() {
        let mut pose = AgentPose::at(Vec3::zeros());
        let q =
            UnitQuaternion::from_rotation_matrix(&cmp_messages::geometry::from_euler_xyz_deg([
                30.0, 0.0, 0.0,
            ]));
        pose.apply(
            AgentKind::Distant,
            &Action::SetSensorRotation {
                agent_id: agent(),
                rotation_quat_wxyz: cmp_messages::geometry::quat_to_wxyz(&q),
            },
        )
        .unwrap();
        assert_relative_eq!(pose.sensor_pitch_rad, 30f64.to_radians(), epsilon = 1e-12);
    }
}
