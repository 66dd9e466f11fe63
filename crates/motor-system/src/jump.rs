//! Executing a goal state as an absolute jump of the agent, and undoing a failed one
//! (ALGORITHM.md 6.8 and 7.7).

use cmp_messages::flops;
use cmp_messages::geometry::{quat_to_wxyz, rot_x, rot_y, Quat, Vec3};
use cmp_messages::{Action, AgentState, GoalState};
use environment::CameraImage;
use nalgebra::UnitQuaternion;

/// The agent rotation whose -z axis is `look_direction`, with no roll:
/// `Ry(yaw) Rx(pitch)`, `yaw = atan2(-v.x, -v.z)`, `pitch = asin(v.y)`.
pub fn rotation_looking_along(look_direction: &Vec3) -> Option<Quat> {
    let v = look_direction.try_normalize(1e-12)?;
    let yaw = (-v.x).atan2(-v.z);
    let pitch = v.y.clamp(-1.0, 1.0).asin();
    Some(UnitQuaternion::from_rotation_matrix(
        &(rot_y(yaw) * rot_x(pitch)),
    ))
}

/// The operations of [`jump_actions`] (ALGORITHM.md 8.10): the direction's
/// normalisation (10), two negations, `arctan2`, `arcsin`, the two axis rotations (four
/// trig functions), their product (45) and the quaternion of the matrix (a root, a
/// division, about 23 sums and products).
pub const JUMP_FLOPS: u64 = 10 + 2 + flops::ARCTAN2 + flops::ARCSIN + 4 * flops::TRIG + 45 + 25;

/// The operations of [`undo_actions`]: the mount's axis rotation (two trig functions)
/// and its quaternion (25).
pub const UNDO_FLOPS: u64 = 2 * flops::TRIG + 25;

/// The jump actions for `goal`: `[SetAgentPose(goal location, look along row 0),
/// SetSensorRotation(identity)]`. `None` when the goal lacks a location or direction.
pub fn jump_actions(agent_id: &str, goal: &GoalState) -> Option<[Action; 2]> {
    let location = goal.location?;
    let rotation = rotation_looking_along(&goal.pose_vectors[0]?)?;
    Some(Action::jump(agent_id, location, &rotation))
}

/// The actions that restore `previous` exactly: agent pose and sensor-mount pitch.
pub fn undo_actions(previous: &AgentState) -> [Action; 2] {
    let mount = UnitQuaternion::from_rotation_matrix(&rot_x(previous.sensor_pitch_rad));
    [
        Action::SetAgentPose {
            agent_id: previous.agent_id.clone(),
            location: previous.body_from_agent.translation.vector,
            rotation_quat_wxyz: quat_to_wxyz(&previous.body_from_agent.rotation),
        },
        Action::SetSensorRotation {
            agent_id: previous.agent_id.clone(),
            rotation_quat_wxyz: quat_to_wxyz(&mount),
        },
    ]
}

/// Whether a jump landed: the view finder's centre pixel sees something closer than
/// 1 m (ALGORITHM.md 6.8).
pub fn jump_succeeded(view_finder: &CameraImage) -> bool {
    let depth =
        view_finder.depth_m[view_finder.index(view_finder.height / 2, view_finder.width / 2)];
    depth > 0.0 && depth < 1.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn jump_rotation_looks_along_the_goal_direction() {
        for v in [
            Vec3::new(0.3, -0.5, 0.8),
            Vec3::new(-1.0, 0.0, 0.0),
            Vec3::new(0.0, 0.2, -1.0),
        ] {
            let q = rotation_looking_along(&v).unwrap();
            assert_relative_eq!(q * -Vec3::z(), v.normalize(), epsilon = 1e-12);
            // No roll: the agent's x axis stays horizontal.
            assert!((q * Vec3::x()).y.abs() < 1e-12);
        }
        assert!(rotation_looking_along(&Vec3::zeros()).is_none());
    }
}
