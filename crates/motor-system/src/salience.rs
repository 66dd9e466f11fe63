//! Monty HEAD's salience saccades for the distant agent (ALGORITHM.md 7.4b; HEAD
//! `frameworks/models/salience/`): every step the view finder proposes one goal per
//! on-object pixel, weighted by a uniform salience, an inhibition of return around the
//! recently visited locations and a little noise, and the agent turns its view onto the
//! best one (`LookAtGoal`). The random walk (7.4a) runs when the view finder sees no
//! object.

use cmp_messages::geometry::Vec3;
use cmp_messages::{Action, AgentState};
use environment::mask::ObjectMask;
use environment::CameraImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::{require, MotorError};

/// The saccade parameters, named and valued as in HEAD's `SalienceSM`, `ReturnInhibitor`
/// and `DecayKernel` (ALGORITHM.md 7.4b).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SalienceConfig {
    /// `decay_factor`: how much a fully inhibited location's salience drops.
    pub decay_factor: f64,
    /// `randomness_factor`: standard deviation of the Gaussian noise added to each
    /// pixel's salience.
    pub randomness_factor: f64,
    /// `tau_t`: half-life of a visited location's inhibition, steps.
    pub tau_t: f64,
    /// `tau_s`: half-distance of the inhibition around a visited location, metres.
    pub tau_s: f64,
    /// `spatial_cutoff`: no inhibition beyond this distance, metres.
    pub spatial_cutoff: f64,
    /// `w_t_min`: a visited location is forgotten once its time weight drops below this.
    pub w_t_min: f64,
}

impl Default for SalienceConfig {
    fn default() -> Self {
        Self {
            decay_factor: 0.75,
            randomness_factor: 0.05,
            tau_t: 10.0,
            tau_s: 0.01,
            spatial_cutoff: 0.02,
            w_t_min: 0.1,
        }
    }
}

impl SalienceConfig {
    /// True for the default values (configs that never mention saccades serialise, and
    /// so key their cached models, as before the option existed).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// Checks ranges; the error names the key.
    pub fn validate(&self) -> Result<(), MotorError> {
        let positive = [
            ("salience.tau_t", self.tau_t),
            ("salience.tau_s", self.tau_s),
            ("salience.spatial_cutoff", self.spatial_cutoff),
        ];
        require(&positive, "a positive number", |v| v.is_finite() && v > 0.0)?;
        let non_negative = [
            ("salience.decay_factor", self.decay_factor),
            ("salience.randomness_factor", self.randomness_factor),
        ];
        require(&non_negative, "a non-negative number", |v| {
            v.is_finite() && v >= 0.0
        })?;
        if !(self.w_t_min > 0.0 && self.w_t_min < 1.0) {
            return Err(MotorError::Config {
                key: "salience.w_t_min",
                message: format!("expected a value in (0, 1), got {}", self.w_t_min),
            });
        }
        Ok(())
    }
}

/// A visited location's time weight after `age` steps, `exp(-age ln2 / tau_t)` (HEAD
/// `DecayKernel.w_t`).
fn time_weight(tau_t: f64, age: u32) -> f64 {
    (-f64::from(age) * std::f64::consts::LN_2 / tau_t).exp()
}

/// One visited location and the steps since it was visited (HEAD `DecayKernel`).
#[derive(Debug, Clone, Copy)]
struct Kernel {
    location: Vec3,
    age: u32,
}

/// Inhibition of return (HEAD `ReturnInhibitor` over a `DecayField`): each visited
/// location inhibits the points around it, `exp(-t ln2 / tau_t) * exp(-d ln2 / tau_s)`
/// (0 beyond `spatial_cutoff`), the strongest kernel counting at each point.
#[derive(Debug, Clone)]
pub struct ReturnInhibitor {
    config: SalienceConfig,
    kernels: Vec<Kernel>,
}

impl ReturnInhibitor {
    /// An inhibitor with no visited location.
    pub fn new(config: &SalienceConfig) -> Self {
        Self {
            config: config.clone(),
            kernels: Vec::new(),
        }
    }

    /// Forgets every visited location.
    pub fn reset(&mut self) {
        self.kernels.clear();
    }

    /// Each kernel's time weight `exp(-t ln2 / tau_t)`, in kernel order.
    fn time_weights(&self) -> Vec<f64> {
        self.kernels
            .iter()
            .map(|k| time_weight(self.config.tau_t, k.age))
            .collect()
    }

    /// The inhibition at `point` from the current kernels, given their time weights: the
    /// strongest kernel's.
    fn weight(&self, point: &Vec3, time_weights: &[f64]) -> f64 {
        self.kernels
            .iter()
            .zip(time_weights)
            .map(|(k, w_t)| {
                let d = (k.location - point).norm();
                if d > self.config.spatial_cutoff {
                    0.0
                } else {
                    w_t * (-d * std::f64::consts::LN_2 / self.config.tau_s).exp()
                }
            })
            .fold(0.0, f64::max)
    }

    /// One step, as HEAD's `ReturnInhibitor.__call__`: adds `visited` (when there is
    /// one), returns the inhibition at each of `points`, then ages every kernel and drops
    /// the expired ones.
    pub fn step(&mut self, visited: Option<Vec3>, points: &[Vec3]) -> Vec<f64> {
        if let Some(location) = visited {
            self.kernels.push(Kernel { location, age: 0 });
        }
        let time_weights = self.time_weights();
        let weights = points
            .iter()
            .map(|p| self.weight(p, &time_weights))
            .collect();
        for k in &mut self.kernels {
            k.age += 1;
        }
        let (tau_t, w_t_min) = (self.config.tau_t, self.config.w_t_min);
        self.kernels
            .retain(|k| time_weight(tau_t, k.age) >= w_t_min);
        weights
    }

    /// Number of remembered locations.
    pub fn len(&self) -> usize {
        self.kernels.len()
    }

    /// True when no location is remembered.
    pub fn is_empty(&self) -> bool {
        self.kernels.is_empty()
    }
}

/// The view finder's on-object pixels in the body frame (row-major order, as NumPy's
/// `where`) and the centre pixel's location when it is on the object. On-object is the
/// sensor's mask of ALGORITHM.md 7.3: depth under 1 m, on the side of the depth-histogram
/// split that holds the centre pixel (2.2).
pub fn on_object_locations(view_finder: &CameraImage) -> (Vec<Vec3>, Option<Vec3>) {
    let mask = ObjectMask::new(view_finder, None);
    let mut locations = Vec::new();
    let mut centre = None;
    let (cr, cc) = (view_finder.height / 2, view_finder.width / 2);
    for row in 0..view_finder.height {
        for col in 0..view_finder.width {
            if mask.mask[view_finder.index(row, col)] {
                let p = view_finder.point_in_body(row, col);
                if (row, col) == (cr, cc) {
                    centre = Some(p);
                }
                locations.push(p);
            }
        }
    }
    (locations, centre)
}

/// The salience-saccade policy of one agent: picks the next location to look at.
#[derive(Debug, Clone)]
pub struct SalienceSaccades {
    config: SalienceConfig,
    inhibitor: ReturnInhibitor,
}

impl SalienceSaccades {
    /// A policy with no visited location.
    pub fn new(config: &SalienceConfig) -> Self {
        Self {
            config: config.clone(),
            inhibitor: ReturnInhibitor::new(config),
        }
    }

    /// Forgets the visited locations (an episode start).
    pub fn reset(&mut self) {
        self.inhibitor.reset();
    }

    /// The goal of this step (HEAD `SalienceSM.step` and `highest_confidence_goal`): the
    /// on-object view-finder pixel with the highest weighted salience
    /// `1 - decay_factor * ior + N(0, randomness_factor)`, the first on ties; one noise
    /// draw per on-object pixel. `None` when the view finder sees no object.
    pub fn goal(&mut self, view_finder: &CameraImage, rng: &mut ChaCha8Rng) -> Option<Vec3> {
        let (locations, centre) = on_object_locations(view_finder);
        let ior = self.inhibitor.step(centre, &locations);
        let salience: Vec<f64> = ior
            .iter()
            .map(|w| {
                let noise: f64 = rng.sample(StandardNormal);
                1.0 - self.config.decay_factor * w + self.config.randomness_factor * noise
            })
            .collect();
        best(&salience).map(|i| locations[i])
    }
}

/// The index HEAD's goal selection ends on: the maximum of the min-max normalised
/// salience, which is the raw maximum, except that a range of about 0 (NumPy's
/// `isclose`, 1e-8) clips instead of normalising; ties go to the first.
fn best(salience: &[f64]) -> Option<usize> {
    let (lo, hi) = salience
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
    let value = |s: f64| {
        if hi - lo <= 1e-8 {
            s.clamp(0.0, 1.0)
        } else {
            s
        }
    };
    let mut best: Option<(usize, f64)> = None;
    for (i, &s) in salience.iter().enumerate() {
        let v = value(s);
        if best.is_none_or(|(_, b)| v > b) {
            best = Some((i, v));
        }
    }
    best.map(|(i, _)| i)
}

/// HEAD's `LookAtGoal` (ALGORITHM.md 7.4b): the turn and the look that point the agent's
/// sensor mount at `goal` (body frame), yaw by the agent, pitch by the mount, in one
/// step. An error when the goal is at the sensor.
pub fn look_at(
    agent: &AgentState,
    sensor_id: &str,
    goal: &Vec3,
    constraint_degrees: f64,
) -> Result<Vec<Action>, MotorError> {
    let body_from_agent = &agent.body_from_agent;
    let v = body_from_agent
        .rotation
        .inverse_transform_vector(&(goal - body_from_agent.translation.vector));
    let sensor_offset = agent
        .sensors
        .iter()
        .find(|s| s.sensor_id == sensor_id)
        .map(|s| s.agent_from_sensor.translation.vector)
        .unwrap_or_else(Vec3::zeros);
    // NumPy `isclose(norm, 0)`, as HEAD checks.
    if (v - sensor_offset).norm() <= 1e-8 {
        return Err(MotorError::LookAt(format!(
            "the goal {goal:?} is at the sensor '{sensor_id}'"
        )));
    }
    let yaw = -v.x.atan2(-v.z);
    let pitch = v.y.atan2(v.x.hypot(v.z)) - agent.sensor_pitch_rad;
    Ok(vec![
        Action::TurnLeft {
            agent_id: agent.agent_id.clone(),
            rotation_degrees: yaw.to_degrees(),
        },
        Action::LookUp {
            agent_id: agent.agent_id.clone(),
            rotation_degrees: pitch.to_degrees(),
            constraint_degrees,
        },
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use cmp_messages::geometry::{rot_x, rot_y, sample_uniform_rotation, transform, Transform};
    use cmp_messages::SensorState;
    use nalgebra::{Point3, Rotation3};
    use rand::SeedableRng;

    #[test]
    fn a_kernel_halves_per_tau_and_stops_at_the_cutoff() {
        let config = SalienceConfig::default();
        let mut ior = ReturnInhibitor::new(&config);
        let points = [
            Vec3::zeros(),
            Vec3::new(0.01, 0.0, 0.0),
            Vec3::new(0.0, 0.0199, 0.0),
            Vec3::new(0.0, 0.0, 0.0201),
        ];
        let w = ior.step(Some(Vec3::zeros()), &points);
        assert_relative_eq!(w[0], 1.0, epsilon = 1e-12);
        assert_relative_eq!(w[1], 0.5, epsilon = 1e-12);
        assert_relative_eq!(w[2], 0.5f64.powf(1.99), epsilon = 1e-9);
        assert_eq!(w[3], 0.0);
        // Nine more steps: age 10 at the next query, half the weight.
        for _ in 0..9 {
            ior.step(None, &[]);
        }
        let w = ior.step(None, &points[..1]);
        assert_relative_eq!(w[0], 0.5, epsilon = 1e-12);
        // 0.5^(t/10) < 0.1 from t = 34: the kernel is dropped once it is 34 steps old.
        for _ in 0..22 {
            ior.step(None, &[]);
        }
        assert_eq!(ior.len(), 1, "age 33 is still remembered");
        ior.step(None, &[]);
        assert!(ior.is_empty(), "age 34 is forgotten");
    }

    #[test]
    fn the_strongest_kernel_counts() {
        let mut ior = ReturnInhibitor::new(&SalienceConfig::default());
        ior.step(Some(Vec3::zeros()), &[]);
        let p = Vec3::new(0.005, 0.0, 0.0);
        // At p the new kernel (1) beats the old one (0.5^0.1 * 0.5^0.5); at the origin
        // the old one (0.5^0.1) beats the new one (0.5^0.5).
        let w = ior.step(Some(p), &[p, Vec3::zeros()]);
        assert_relative_eq!(w[0], 1.0, epsilon = 1e-12);
        assert_relative_eq!(w[1], 0.5f64.powf(0.1), epsilon = 1e-12);
        let w = ior.step(None, &[Vec3::new(0.0025, 0.0, 0.0)]);
        assert_relative_eq!(w[0], 0.5f64.powf(0.1) * 0.5f64.powf(0.25), epsilon = 1e-12);
    }

    /// A 64x64 view finder looking down -z at a plane `depth` away, its pixels on the
    /// object where `on(row, col)`.
    fn plane_view(depth: f32, on: impl Fn(usize, usize) -> bool) -> CameraImage {
        let (w, h) = (64, 64);
        let mut depth_m = vec![0.0; w * h];
        for r in 0..h {
            for c in 0..w {
                if on(r, c) {
                    depth_m[r * w + c] = depth;
                }
            }
        }
        CameraImage {
            sensor_id: "view_finder".into(),
            width: w,
            height: h,
            tan_half_fov: 0.5,
            rgb: vec![0; 3 * w * h],
            depth_m,
            body_from_camera: Transform::identity(),
        }
    }

    #[test]
    fn saccades_avoid_recently_visited_locations_and_need_an_object() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut policy = SalienceSaccades::new(&SalienceConfig::default());
        let empty = plane_view(0.2, |_, _| false);
        assert_eq!(policy.goal(&empty, &mut rng), None);
        // Background beyond 1 m and NaN depths are not the object either.
        let mut far = plane_view(1.5, |_, _| true);
        far.depth_m[0] = f32::NAN;
        assert_eq!(policy.goal(&far, &mut rng), None);
        // The plane spans 0.2 m across: a goal is 0.1 m at most from the centre.
        let view = plane_view(0.2, |_, _| true);
        let centre = view.point_in_body(32, 32);
        let mut far = 0;
        for _ in 0..50 {
            let goal = policy.goal(&view, &mut rng).unwrap();
            // The centre (visited every step) inhibits its 2 cm neighbourhood by at
            // least 0.75 * 0.25 against noise of 0.05 over ~4000 pixels.
            if (goal - centre).norm() > 0.02 {
                far += 1;
            }
        }
        assert_eq!(far, 50);
    }

    #[test]
    fn saccades_are_seeded() {
        let view = plane_view(0.3, |r, c| (r + c) % 3 != 0);
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut policy = SalienceSaccades::new(&SalienceConfig::default());
            (0..10)
                .map(|_| policy.goal(&view, &mut rng).unwrap())
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    #[test]
    fn ties_go_to_the_first_and_a_flat_range_clips() {
        assert_eq!(best(&[0.2, 0.7, 0.7, 0.1]), Some(1));
        // A range of at most 1e-8 clips: both become 1, and the first wins.
        assert_eq!(best(&[1.3, 1.3 + 5e-9]), Some(0));
        assert_eq!(best(&[0.3, 0.3 + 5e-9]), Some(1));
        assert_eq!(best(&[]), None);
    }

    fn agent(rotation: Rotation3<f64>, position: Vec3, pitch: f64) -> AgentState {
        AgentState {
            agent_id: "agent_0".into(),
            body_from_agent: transform(rotation, position),
            sensor_pitch_rad: pitch,
            sensors: vec![SensorState {
                sensor_id: "view_finder".into(),
                agent_from_sensor: Transform::identity(),
            }],
        }
    }

    #[test]
    fn look_at_points_the_mount_at_the_goal() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let rotation = rot_y(rng.gen_range(-3.0..3.0));
            let position = Vec3::new(rng.gen(), rng.gen(), rng.gen());
            let pitch = rng.gen_range(-1.0..1.0);
            let state = agent(rotation, position, pitch);
            // Goals within 80 degrees of the horizon, so the 90-degree clamp never acts.
            let dir = sample_uniform_rotation(&mut rng) * Vec3::z();
            if dir.y.abs() > 80f64.to_radians().sin() {
                continue;
            }
            let goal = position + rng.gen_range(0.05..0.5) * dir;
            let actions = look_at(&state, "view_finder", &goal, 90.0).unwrap();
            let (mut yaw, mut new_pitch) = (0.0, pitch);
            for a in &actions {
                match a {
                    Action::TurnLeft {
                        rotation_degrees, ..
                    } => yaw = rotation_degrees.to_radians(),
                    Action::LookUp {
                        rotation_degrees, ..
                    } => new_pitch += rotation_degrees.to_radians(),
                    other => panic!("unexpected {other:?}"),
                }
            }
            // The mount as the environment composes it: R_agent Ry(yaw) Rx(pitch).
            let mount = transform(rotation * rot_y(yaw) * rot_x(new_pitch), position);
            let seen = mount.inverse() * Point3::from(goal);
            let forward = -seen.z;
            assert!(forward > 0.0);
            assert_relative_eq!(seen.x / forward, 0.0, epsilon = 1e-9);
            assert_relative_eq!(seen.y / forward, 0.0, epsilon = 1e-9);
        }
        let state = agent(Rotation3::identity(), Vec3::zeros(), 0.0);
        assert!(look_at(&state, "view_finder", &Vec3::zeros(), 90.0).is_err());
    }

    #[test]
    fn validation_names_the_key() {
        let bad = SalienceConfig {
            w_t_min: 1.5,
            ..SalienceConfig::default()
        };
        match bad.validate() {
            Err(MotorError::Config { key, .. }) => assert_eq!(key, "salience.w_t_min"),
            other => panic!("{other:?}"),
        }
        assert!(SalienceConfig::default().validate().is_ok());
    }
}
