//! The surface agent's policy (ALGORITHM.md 7.6): a cycle of move-forward, orient
//! horizontally, orient vertically and move tangentially that keeps the patch 2.5 cm
//! from the surface and looking along its normal; a curvature-informed tangential
//! heading (7.6.2) that avoids revisiting recent locations (7.6.3); and an object search
//! with the view finder when the patch loses the object.

use std::f64::consts::{FRAC_PI_4, PI};

use cmp_messages::geometry::{angle_between, rot_z, Vec3};
use cmp_messages::{Action, PatchReading};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::policy::{Decision, MotorPolicy, PolicyInput};
use crate::MotorConfig;

/// How many previous locations the revisit check looks at.
const REVISIT_WINDOW: usize = 50;
/// Revisit check: locations closer than this count, metres.
const REVISIT_DISTANCE_M: f64 = 0.025;
/// Object search: orbit radius in multiples of `desired_object_distance`.
const SEARCH_RADIUS_FACTOR: f64 = 4.0;
/// Object search: orbit step, degrees.
const SEARCH_STEP_DEG: f64 = 30.0;

/// The kind of the last surface action, which decides the next one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceAction {
    /// Approach to the desired distance.
    MoveForward,
    /// Turn about the fixated point horizontally.
    OrientHorizontal,
    /// Turn about the fixated point vertically; the next observation goes to the LM.
    OrientVertical,
    /// Step along the surface.
    MoveTangentially,
}

/// The surface agent's [`MotorPolicy`] (ALGORITHM.md 7.6) with its curvature-informed
/// heading.
#[derive(Debug, Clone)]
pub struct SurfacePolicy {
    agent_id: String,
    config: MotorConfig,
    last: Option<SurfaceAction>,
    attempting_to_find_object: bool,
    touch_search_amount: f64,
    heading: Heading,
}

impl SurfacePolicy {
    /// A policy for `agent_id`.
    pub fn new(agent_id: &str, config: &MotorConfig) -> Self {
        Self {
            agent_id: agent_id.into(),
            config: config.clone(),
            last: None,
            attempting_to_find_object: false,
            touch_search_amount: 0.0,
            heading: Heading::new(),
        }
    }

    /// Resets all state at an episode start.
    pub fn reset(&mut self) {
        *self = Self::new(&self.agent_id, &self.config);
    }

    /// The last surface action issued.
    pub fn last_action(&self) -> Option<SurfaceAction> {
        self.last
    }

    fn normal(input: &PolicyInput<'_>) -> Option<Vec3> {
        input
            .state
            .morphological_features
            .pose_vectors
            .map(|p| p.normal)
            .or(input.percept.normal)
            .filter(|n| n.norm() > 1e-9)
    }

    fn action_for(
        &mut self,
        kind: SurfaceAction,
        input: &PolicyInput<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Action {
        let agent_id = self.agent_id.clone();
        let (min_depth, mean_depth) = input.percept.min_mean_depth_m.unwrap_or((0.0, 0.0));
        let agent_from_body = input.agent.body_from_agent.rotation.inverse();
        match kind {
            SurfaceAction::MoveForward => Action::MoveForward {
                agent_id,
                distance: min_depth - self.config.desired_object_distance,
            },
            SurfaceAction::OrientHorizontal | SurfaceAction::OrientVertical => {
                let n = Self::normal(input)
                    .map(|n| agent_from_body * n)
                    .unwrap_or_else(Vec3::z);
                let lateral = if kind == SurfaceAction::OrientHorizontal {
                    n.x
                } else {
                    n.y
                };
                let angle_deg = if n.z == 0.0 {
                    -numpy_sign(lateral) * 90.0
                } else {
                    -(lateral / n.z).atan().to_degrees()
                };
                let (side, forward) = orbit_distances(angle_deg, mean_depth);
                if kind == SurfaceAction::OrientHorizontal {
                    Action::OrientHorizontal {
                        agent_id,
                        rotation_degrees: angle_deg,
                        left_distance: side,
                        forward_distance: forward,
                    }
                } else {
                    Action::OrientVertical {
                        agent_id,
                        rotation_degrees: angle_deg,
                        down_distance: side,
                        forward_distance: forward,
                    }
                }
            }
            SurfaceAction::MoveTangentially => {
                let coverage = input.percept.object_coverage;
                let step = self.config.translation_distance;
                let distance = if coverage >= 0.75 {
                    step
                } else if coverage >= 0.2 {
                    step / 4.0
                } else {
                    step / (4.0 / coverage)
                };
                let direction = self.heading.tangential_direction(input, &self.config, rng);
                Action::MoveTangentially {
                    agent_id,
                    distance,
                    direction,
                }
            }
        }
    }

    /// Re-finding the object with the view finder (`_touch_object`).
    fn touch_object(&mut self, input: &PolicyInput<'_>, rng: &mut ChaCha8Rng) -> Action {
        let agent_id = self.agent_id.clone();
        if let Some(finder) = input.view_finder.filter(|f| f.centre_depth_m < 1.0) {
            self.attempting_to_find_object = false;
            return Action::MoveForward {
                agent_id,
                distance: finder.centre_depth_m
                    - self.config.desired_object_distance
                    - finder.offset_z_m,
            };
        }
        self.attempting_to_find_object = true;
        let radius = SEARCH_RADIUS_FACTOR * self.config.desired_object_distance;
        let (vertical, angle_deg) = if self.touch_search_amount < 360.0 {
            (false, SEARCH_STEP_DEG)
        } else if self.touch_search_amount < 720.0 {
            (true, SEARCH_STEP_DEG)
        } else {
            (rng.gen_bool(0.5), rng.gen_range(-180.0..180.0))
        };
        self.touch_search_amount += angle_deg;
        let (side, forward) = orbit_distances(angle_deg, radius);
        if vertical {
            Action::OrientVertical {
                agent_id,
                rotation_degrees: angle_deg,
                down_distance: side,
                forward_distance: forward,
            }
        } else {
            Action::OrientHorizontal {
                agent_id,
                rotation_degrees: angle_deg,
                left_distance: side,
                forward_distance: forward,
            }
        }
    }
}

impl MotorPolicy for SurfacePolicy {
    /// ALGORITHM.md 7.6.1: the agent starts 10 cm away, beyond its 5 cm sensing range.
    fn first_observation_motor_only(&self) -> bool {
        true
    }

    /// It re-finds the object: too little of it in the patch, or a search under way.
    fn needs_view_finder(&self, percept: &PatchReading) -> bool {
        percept.object_coverage < self.config.min_object_coverage || self.attempting_to_find_object
    }

    /// ALGORITHM.md 7.6.1. Without `input.view_finder` when it was needed, the object
    /// counts as not in view.
    fn next(&mut self, input: &PolicyInput<'_>, rng: &mut ChaCha8Rng) -> Decision {
        if self.last == Some(SurfaceAction::OrientVertical) {
            self.heading.record(input);
        }
        if self.needs_view_finder(input.percept) {
            return Decision {
                actions: vec![self.touch_object(input, rng)],
                motor_only: true,
            };
        }
        self.touch_search_amount = 0.0;
        let last = self.last.unwrap_or(SurfaceAction::MoveForward);
        let next = match last {
            SurfaceAction::MoveForward => SurfaceAction::OrientHorizontal,
            SurfaceAction::OrientHorizontal => SurfaceAction::OrientVertical,
            SurfaceAction::OrientVertical => SurfaceAction::MoveTangentially,
            SurfaceAction::MoveTangentially if !input.percept.on_object => {
                SurfaceAction::OrientHorizontal
            }
            SurfaceAction::MoveTangentially => SurfaceAction::MoveForward,
        };
        self.last = Some(next);
        let action = self.action_for(next, input, rng);
        Decision {
            actions: vec![action],
            motor_only: next != SurfaceAction::OrientVertical,
        }
    }

    /// The cycle continues as after a tangential move (7.7).
    fn after_jump(&mut self) {
        self.last = Some(SurfaceAction::MoveTangentially);
    }
}

/// NumPy's `sign`: -1, 0 or 1 (`f64::signum` gives 1 for +0.0).
fn numpy_sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Sideways and forward distances that orbit a point `distance` ahead by `angle_deg`.
fn orbit_distances(angle_deg: f64, distance: f64) -> (f64, f64) {
    let a = angle_deg.to_radians();
    (a.tan() * distance, distance * (1.0 - a.cos()) / a.cos())
}

fn wrap(angle: f64) -> f64 {
    let mut a = (angle + PI).rem_euclid(2.0 * PI) - PI;
    if a == -PI {
        a = PI;
    }
    a
}

fn dtheta(a: f64, b: f64) -> f64 {
    wrap(a - b)
}

/// Heading `t` in the agent's xy plane: `(sin t, cos t, 0)`, t = 0 is "up".
fn heading_vec(angle: f64) -> Vec3 {
    Vec3::new(angle.sin(), angle.cos(), 0.0)
}

/// The curvature-informed tangential heading state (ALGORITHM.md 7.6.2).
#[derive(Debug, Clone)]
struct Heading {
    angle: Option<f64>,
    min_dir_pref: bool,
    using_pc: bool,
    ignoring_pc_counter: usize,
    heading_counter: usize,
    pc_counter: usize,
    continuous_pc: usize,
    prev_angle: Option<f64>,
    new_heading: bool,
    locations: Vec<Vec3>,
    normals: Vec<Option<Vec3>>,
}

impl Heading {
    fn new() -> Self {
        Self {
            angle: None,
            min_dir_pref: true,
            using_pc: false,
            ignoring_pc_counter: 8,
            heading_counter: 0,
            pc_counter: 0,
            continuous_pc: 0,
            prev_angle: None,
            new_heading: false,
            locations: Vec::new(),
            normals: Vec::new(),
        }
    }

    fn record(&mut self, input: &PolicyInput<'_>) {
        if let Some(location) = input.state.location {
            self.locations.push(location);
            self.normals.push(SurfacePolicy::normal(input));
        }
    }

    fn vec(&self) -> Vec3 {
        heading_vec(self.angle.unwrap_or(0.0))
    }

    /// Projects `v` (agent frame) onto the heading plane.
    fn set_vec(&mut self, v: &Vec3) {
        self.angle = Some(v.x.atan2(v.y));
    }

    fn reset_pc(&mut self) {
        self.ignoring_pc_counter = 0;
        self.using_pc = false;
        self.continuous_pc = 0;
        self.prev_angle = None;
    }

    /// The direction of the next tangential move, in the body frame.
    fn tangential_direction(
        &mut self,
        input: &PolicyInput<'_>,
        config: &MotorConfig,
        rng: &mut ChaCha8Rng,
    ) -> Vec3 {
        self.new_heading = false;
        let pose_fully_defined = input
            .state
            .morphological_features
            .pose_fully_defined
            .unwrap_or(false);
        let v = if pose_fully_defined && self.ignoring_pc_counter >= config.min_general_steps {
            self.pc_step(input, config, rng)
        } else {
            if self.using_pc {
                self.reset_pc();
            }
            self.ignoring_pc_counter += 1;
            self.standard_step(input, config, rng)
        };
        input.agent.body_from_agent.rotation * v
    }

    fn pc_step(
        &mut self,
        input: &PolicyInput<'_>,
        config: &MotorConfig,
        rng: &mut ChaCha8Rng,
    ) -> Vec3 {
        self.using_pc = true;
        if self.pc_counter == config.max_pc_bias_steps {
            self.min_dir_pref = !self.min_dir_pref;
            self.pc_counter = 0;
            self.continuous_pc = 0;
            self.prev_angle = None;
        }
        // ALGORITHM.md 7.6: the percept's features after SM noise, i.e. the State's
        // `principal_curvatures` when it carries them, else the raw fit.
        let curvatures = input
            .state
            .non_morphological_features
            .principal_curvatures
            .or(input.percept.curvatures);
        let (Some(curvatures), Some(pose)) =
            (curvatures, input.state.morphological_features.pose_vectors)
        else {
            return self.standard_step(input, config, rng);
        };
        let k = curvatures.map(f64::abs);
        let use_first = if self.min_dir_pref {
            k[0] <= k[1]
        } else {
            k[0] >= k[1]
        };
        let direction = if use_first { pose.dir1 } else { pose.dir2 };
        let w = input.agent.body_from_agent.rotation.inverse() * direction;
        if w.z.abs() >= w.x.abs() && w.z.abs() >= w.y.abs() {
            // The curvature direction points along the view axis: no usable heading.
            return self.standard_step(input, config, rng);
        }
        self.set_vec(&w);
        if let (Some(prev), Some(angle)) = (self.prev_angle, self.angle) {
            if dtheta(prev, angle + PI).abs() <= FRAC_PI_4 {
                let flipped = -self.vec();
                self.set_vec(&flipped);
            }
        }
        self.avoid_revisits(input, rng);
        if self.new_heading {
            self.reset_pc();
            self.heading_counter = 0;
            return self.vec();
        }
        let angle = self.angle.unwrap_or(0.0);
        match self.prev_angle {
            None => self.prev_angle = Some(angle),
            Some(prev) => {
                let smoothed = wrap(angle + config.pc_alpha * dtheta(prev, angle));
                self.angle = Some(smoothed);
                self.prev_angle = Some(smoothed);
            }
        }
        self.pc_counter += 1;
        self.continuous_pc += 1;
        self.vec()
    }

    fn standard_step(
        &mut self,
        input: &PolicyInput<'_>,
        config: &MotorConfig,
        rng: &mut ChaCha8Rng,
    ) -> Vec3 {
        let r = rng.gen_range(-PI..PI);
        // ALGORITHM.md 7.6.2: the intended old + alpha * wrap(new - old) (Monty's sign
        // flip has the same distribution).
        self.angle = Some(match self.angle {
            None => r,
            Some(a) => wrap(a + config.alpha * dtheta(r, a)),
        });
        if self.heading_counter >= config.min_heading_steps {
            self.avoid_revisits(input, rng);
            if self.new_heading {
                self.heading_counter = 0;
            }
        }
        self.heading_counter += 1;
        self.vec()
    }

    /// ALGORITHM.md 7.6.3.
    fn avoid_revisits(&mut self, input: &PolicyInput<'_>, rng: &mut ChaCha8Rng) {
        let n = self.locations.len();
        if n == 0 {
            return;
        }
        let agent_from_body = input.agent.body_from_agent.rotation.inverse();
        let last = self.locations[n - 1];
        let last_normal = self.normals[n - 1];
        // The previous (up to 49) locations that can conflict at all: within 2.5 cm, on a
        // surface whose normal is within 45 degrees, not the current location itself
        // (`angle` of a zero vector is infinite).
        let window = n.saturating_sub(REVISIT_WINDOW)..n - 1;
        let nearby: Vec<Vec3> = self.locations[window.clone()]
            .iter()
            .zip(&self.normals[window])
            .filter(|(_, normal)| match (last_normal, **normal) {
                (Some(a), Some(b)) => angle_between(&a, &b) <= FRAC_PI_4,
                _ => false,
            })
            .map(|(location, _)| agent_from_body * (location - last))
            .filter(|rel| rel.norm() >= 1e-12 && rel.norm() <= REVISIT_DISTANCE_M)
            .collect();
        let original = self.vec();
        let mut divisor = 3.0;
        let mut tries = 0usize;
        let mut first_attempt = true;
        self.new_heading = false;
        loop {
            let mut conflict = false;
            // ALGORITHM.md 7.6.3 (Monty's `avoid_revisiting_locations`): every conflict
            // changes the heading, and the pass goes on with the new one.
            for rel in &nearby {
                if angle_between(&self.vec(), rel) <= PI / divisor {
                    conflict = true;
                    if first_attempt && self.using_pc && self.continuous_pc == 0 {
                        self.set_vec(&-original);
                        first_attempt = false;
                    } else {
                        self.new_heading = true;
                        let limit = (0.1 + tries as f64 / 100.0).clamp(0.0, 1.0);
                        let turn = rot_z(rng.gen_range(-limit..=limit) * PI);
                        self.set_vec(&(turn * original));
                    }
                }
            }
            if !conflict {
                return;
            }
            if tries >= 100 {
                self.set_vec(&original);
                return;
            }
            tries += 1;
            if tries.is_multiple_of(20) {
                divisor += 1.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::ViewFinderReading;
    use cmp_messages::AgentState;

    #[test]
    fn wrap_and_dtheta_stay_in_range() {
        for a in [-7.0, -PI, -1.0, 0.0, 2.0, PI, 9.0] {
            let w = wrap(a);
            assert!((-PI..=PI).contains(&w));
            assert!(
                ((a - w) / (2.0 * PI)).fract().abs() < 1e-9
                    || ((a - w) / (2.0 * PI)).fract().abs() > 1.0 - 1e-9
            );
        }
        assert!((dtheta(0.1, -0.1) - 0.2).abs() < 1e-12);
        assert!((dtheta(PI - 0.1, -PI + 0.1) + 0.2).abs() < 1e-12);
    }

    #[test]
    fn orbit_keeps_the_point_at_the_same_distance() {
        let (side, forward) = orbit_distances(30.0, 0.025);
        assert!((side - 0.025 * 30f64.to_radians().tan()).abs() < 1e-12);
        assert!(forward > 0.0);
        assert_eq!(orbit_distances(0.0, 0.025), (0.0, 0.0));
    }

    #[test]
    fn numpy_sign_is_zero_at_zero() {
        assert_eq!(numpy_sign(0.0), 0.0);
        assert_eq!(numpy_sign(-0.0), 0.0);
        assert_eq!(numpy_sign(2.0), 1.0);
        assert_eq!(numpy_sign(-1e-300), -1.0);
    }

    /// `count` decisions of a policy seeded with `seed` that sees, every step, a flat
    /// surface filling the patch 2.5 cm ahead (no curvature: every heading is a
    /// random-walk step of 7.6.2).
    fn decisions_on_a_flat_wall(seed: u64, count: usize) -> Vec<Decision> {
        use environment::CameraImage;
        use rand::SeedableRng;
        use sensor_module::SensorModuleConfig;

        let body_from_camera = cmp_messages::geometry::transform(
            cmp_messages::Rot3::identity(),
            Vec3::new(0.0, 1.5, 0.1),
        );
        let image = CameraImage {
            sensor_id: "patch".into(),
            width: 64,
            height: 64,
            tan_half_fov: 0.1,
            rgb: vec![128; 3 * 64 * 64],
            depth_m: vec![0.025; 64 * 64],
            body_from_camera,
        };
        let config = SensorModuleConfig::training_surface();
        let raw = sensor_module::percept::Percept::extract(&image, &config);
        let state = raw.to_state("patch", &config);
        let percept = raw.reading();
        let agent = AgentState {
            agent_id: "agent_0".into(),
            body_from_agent: body_from_camera,
            sensor_pitch_rad: 0.0,
            sensors: Vec::new(),
        };
        let input = PolicyInput {
            percept: &percept,
            state: &state,
            agent: &agent,
            view_finder: Some(ViewFinderReading {
                centre_depth_m: 0.055,
                offset_z_m: 0.03,
            }),
        };
        let mut policy = SurfacePolicy::new("agent_0", &MotorConfig::default());
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count).map(|_| policy.next(&input, &mut rng)).collect()
    }

    fn headings(decisions: &[Decision]) -> Vec<Vec3> {
        decisions
            .iter()
            .filter_map(|d| match d.actions[0] {
                Action::MoveTangentially { direction, .. } => Some(direction),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn only_re_finding_the_object_reads_the_view_finder() {
        use environment::CameraImage;
        use rand::SeedableRng;
        use sensor_module::SensorModuleConfig;

        let body_from_camera = cmp_messages::geometry::transform(
            cmp_messages::Rot3::identity(),
            Vec3::new(0.0, 1.5, 0.1),
        );
        let image = |depth: f32| CameraImage {
            sensor_id: "patch".into(),
            width: 64,
            height: 64,
            tan_half_fov: 0.1,
            rgb: vec![128; 3 * 64 * 64],
            depth_m: vec![depth; 64 * 64],
            body_from_camera,
        };
        let config = SensorModuleConfig::training_surface();
        let on = sensor_module::percept::Percept::extract(&image(0.025), &config);
        let off_raw = sensor_module::percept::Percept::extract(&image(10.0), &config);
        let (on, off) = (on.reading(), off_raw.reading());
        let agent = AgentState {
            agent_id: "agent_0".into(),
            body_from_agent: body_from_camera,
            sensor_pitch_rad: 0.0,
            sensors: Vec::new(),
        };
        let motor = MotorConfig::default();
        let mut policy = SurfacePolicy::new("agent_0", &motor);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert!(!policy.needs_view_finder(&on));
        assert!(policy.needs_view_finder(&off));
        let state = off_raw.to_state("patch", &config);
        let input = |view_finder| PolicyInput {
            percept: &off,
            state: &state,
            agent: &agent,
            view_finder,
        };
        // Without a reading the object counts as not in view: a search turn, and the
        // search goes on (the view finder is needed again even for an on-object patch).
        let searching = policy.next(&input(None), &mut rng);
        assert!(!matches!(searching.actions[0], Action::MoveForward { .. }));
        assert!(policy.needs_view_finder(&on));
        // A reading with the object 20 cm ahead of the view finder moves towards it.
        let reading = ViewFinderReading {
            centre_depth_m: 0.2,
            offset_z_m: 0.03,
        };
        let found = policy.next(&input(Some(reading)), &mut rng);
        match found.actions[0] {
            Action::MoveForward { distance, .. } => {
                assert!((distance - (0.2 - motor.desired_object_distance - 0.03)).abs() < 1e-12)
            }
            ref other => panic!("expected MoveForward, got {other:?}"),
        }
        assert!(!policy.needs_view_finder(&on));
    }

    #[test]
    fn the_same_seed_gives_the_same_actions() {
        let a = decisions_on_a_flat_wall(1, 80);
        assert_eq!(a, decisions_on_a_flat_wall(1, 80));
        assert_ne!(headings(&a), headings(&decisions_on_a_flat_wall(2, 80)));
        // The cycle of 7.6.1 on an object, seeded as after a MoveForward: horizontal,
        // vertical, tangential, forward;
        // only the observation after OrientVertical goes to the LM.
        for (i, d) in a.iter().enumerate() {
            let expected_offered = i % 4 == 1;
            assert_eq!(!d.motor_only, expected_offered, "step {i}: {d:?}");
        }
        // 7.6.2 standard step: the heading turns by alpha * wrap(r - old), so by at most
        // 0.1 * 180 = 18 degrees per step (no revisits: every location is the same).
        let h = headings(&a);
        assert_eq!(h.len(), 20);
        for pair in h.windows(2) {
            let turn = angle_between(&pair[0], &pair[1]);
            assert!(turn <= 18f64.to_radians() + 1e-9, "turned {turn} rad");
        }
    }
}
