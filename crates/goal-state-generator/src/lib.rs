//! The goal-state generator of ALGORITHM.md section 6: on an LM's feature steps it
//! decides whether to test a hypothesis (6.3), picks the two hypotheses to tell apart
//! (6.4), finds the point of the most likely model that the second hypothesis disagrees
//! with most (6.5), and turns it into a goal state for the motor system (6.6).
//!
//! Invariant: reads the LM's hypotheses and models (k-d trees included) without copying
//! them, and emits CMP `GoalState`s only; it never moves anything itself. The one random
//! draw (6.3 condition 4) comes from a seeded generator owned by the caller.

use cmp_messages::flops;
use cmp_messages::geometry::{to_euler_xyz_deg, Mat3, Rot3, Vec3};
use cmp_messages::{GoalInfo, GoalState, SenderType};
use learning_module::hypotheses::to_matrix;
use learning_module::lm::possible_matches;
use learning_module::{LearningModule, ObjectModel};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Parameters of ALGORITHM.md 6.1, with its values as defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GsgConfig {
    /// No goal until more than this many feature steps since the last goal.
    pub min_post_goal_success_steps: usize,
    /// "Nothing happened" goals come every `wait_factor * elapsed_steps_factor` steps.
    pub elapsed_steps_factor: usize,
    /// `wait_factor` grows by this factor after each such goal.
    pub wait_growth_multiplier: usize,
    /// The possible-match threshold is scaled by this for the `pm15` test.
    pub x_percent_scale_factor: f64,
    /// Distance the agent should keep from the surface, metres (distant 0.03, surface
    /// 0.025); the goal is 1.5 times this off the surface.
    pub desired_object_distance: f64,
    /// A goal counts as achieved when the sensed location moved more than this, metres.
    pub goal_tolerance_location: f64,
}

impl Default for GsgConfig {
    fn default() -> Self {
        Self {
            min_post_goal_success_steps: 5,
            elapsed_steps_factor: 10,
            wait_growth_multiplier: 2,
            x_percent_scale_factor: 0.75,
            desired_object_distance: 0.03,
            goal_tolerance_location: 0.015,
        }
    }
}

/// The goal's stand-off from the surface in multiples of `desired_object_distance`.
const STAND_OFF_FACTOR: f64 = 1.5;

/// Whether a goal tests two objects or two poses of one object (6.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TestMode {
    /// Tell the top object from the second.
    Object,
    /// Tell the top object's best pose from its second-best.
    Pose,
}

/// One hypothesis: object index, `model_from_body` rotation and location in M.
#[derive(Debug, Clone, Copy, PartialEq)]
struct HypothesisRef {
    object: usize,
    model_from_body: Mat3,
    location: Vec3,
}

/// A proposed goal with the details reports need.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    /// The goal for the motor system.
    pub goal: GoalState,
    /// Object or pose test.
    pub mode: TestMode,
    /// The chosen point of the top model, in its model frame.
    pub target_in_model: Vec3,
    /// The hypothesised target point in B.
    pub target_in_body: Vec3,
}

/// The per-episode state of the goal-state generator.
#[derive(Debug, Clone)]
pub struct GoalStateGenerator {
    config: GsgConfig,
    x_percent_threshold: f64,
    wait_factor: usize,
    prev_top_two: Option<(HypothesisRef, Option<HypothesisRef>)>,
    last_goal_step: Option<usize>,
    pending_goal: bool,
    previous_location: Option<Vec3>,
    /// The operations counted, when counting (ALGORITHM.md 8.10).
    flops: Option<u64>,
}

impl GoalStateGenerator {
    /// A generator; `x_percent_threshold` is the LM's (4.4).
    pub fn new(config: GsgConfig, x_percent_threshold: f64) -> Self {
        Self {
            config,
            x_percent_threshold,
            wait_factor: 1,
            prev_top_two: None,
            last_goal_step: None,
            pending_goal: false,
            previous_location: None,
            flops: None,
        }
    }

    /// Counts this generator's operations from now on (ALGORITHM.md 8.10).
    pub fn count_flops(&mut self) {
        self.flops.get_or_insert(0);
    }

    /// The operations counted since [`Self::count_flops`], or `None` when not counting.
    pub fn flops(&self) -> Option<u64> {
        self.flops
    }

    fn add_flops(&mut self, n: u64) {
        if let Some(f) = &mut self.flops {
            *f += n;
        }
    }

    /// Episode start (6.2).
    pub fn reset(&mut self) {
        let counting = self.flops.is_some();
        *self = Self::new(self.config.clone(), self.x_percent_threshold);
        if counting {
            self.count_flops();
        }
    }

    /// One GSG step, called right after the LM processed a feature step whose sensed
    /// location was `sensed_location` (6.2). Returns a goal when the conditions of 6.3
    /// hold.
    pub fn step(
        &mut self,
        lm: &LearningModule,
        sensed_location: &Vec3,
        rng: &mut ChaCha8Rng,
    ) -> Option<Proposal> {
        // n: feature steps before this one.
        let n = lm.lm_steps().saturating_sub(1);
        let elapsed = self.last_goal_step.map_or(n, |last| n.saturating_sub(last));
        // The distance moved since the last step (3 + 7).
        self.add_flops(10);
        let moved = self.previous_location.map(|p| (sensed_location - p).norm());
        self.previous_location = Some(*sensed_location);
        if std::mem::take(&mut self.pending_goal) {
            let achieved = moved.is_some_and(|d| d > self.config.goal_tolerance_location);
            if achieved {
                return None;
            }
        }
        let mode = self.decide(lm, elapsed, rng)?;
        let proposal = self.propose(lm, mode, sensed_location)?;
        self.last_goal_step = Some(n);
        self.pending_goal = true;
        Some(proposal)
    }

    /// 6.3: whether to propose, and in which mode.
    fn decide(
        &mut self,
        lm: &LearningModule,
        elapsed: usize,
        rng: &mut ChaCha8Rng,
    ) -> Option<TestMode> {
        if elapsed <= self.config.min_post_goal_success_steps {
            return None;
        }
        let (top, second) = top_two_objects(lm)?;
        let hypotheses_of = |object: usize| lm.hypotheses(object).len();
        let Some(second) = second else {
            return (hypotheses_of(top) > 1).then_some(TestMode::Pose);
        };
        let g: Vec<(usize, f64)> = (0..lm.store().len())
            .filter_map(|m| lm.hypotheses(m).best().map(|(_, e)| (m, e)))
            .collect();
        // Two possible-match tests (2 per object each) and the pm15 threshold's product.
        self.add_flops(4 * g.len() as u64 + 1);
        let pm20 = possible_matches(&g, self.x_percent_threshold);
        let pm15 = possible_matches(
            &g,
            self.x_percent_threshold * self.config.x_percent_scale_factor,
        );
        let coin = pm15.len() == 1 && rng.gen::<f64>() <= 0.5;
        if coin || pm20.len() == 1 {
            return (hypotheses_of(top) > 1).then_some(TestMode::Pose);
        }
        if let Some((prev_top, prev_second)) = &self.prev_top_two {
            if prev_top.object != top || prev_second.map(|h| h.object) != Some(second) {
                return Some(TestMode::Object);
            }
            if let Some(mlh) = lm.mlh() {
                let now = to_euler_xyz_deg(&mlh.body_from_model);
                let before = to_euler_xyz_deg(&Rot3::from_matrix_unchecked(
                    prev_top.model_from_body.transpose(),
                ));
                if (0..3).all(|i| now[i] != before[i]) {
                    return Some(TestMode::Object);
                }
            }
        }
        if elapsed.is_multiple_of(self.wait_factor * self.config.elapsed_steps_factor) {
            self.wait_factor *= self.config.wait_growth_multiplier;
            return Some(TestMode::Object);
        }
        None
    }

    /// 6.4 to 6.6.
    fn propose(
        &mut self,
        lm: &LearningModule,
        mode: TestMode,
        sensed_location: &Vec3,
    ) -> Option<Proposal> {
        let (top, second) = top_two_objects(lm)?;
        let top_h = best_hypothesis(lm, top, 0)?;
        let second_h = match mode {
            TestMode::Object => best_hypothesis(lm, second?, 0)?,
            TestMode::Pose => best_hypothesis(lm, top, 1)?,
        };
        self.prev_top_two = Some((
            top_h,
            second
                .and_then(|s| best_hypothesis(lm, s, 0))
                .or(Some(second_h)),
        ));
        let models = lm.store().models();
        let (index, _) =
            most_distinguishing_point(&models[top], &top_h, &models[second_h.object], &second_h)?;
        if self.flops.is_some() {
            let (top, second) = (models[top].len(), models[second_h.object].len());
            self.add_flops(distinguishing_point_flops(top, second));
        }
        let mlh = lm.mlh()?;
        let target_in_model = Vec3::from(models[top].locations()[index]);
        let normal_in_model = Vec3::from(models[top].normals()[index]);
        // 6.6: R_h^-1 = body_from_model of the MLH.
        let body_from_model = mlh.body_from_model;
        let target_in_body = sensed_location + body_from_model * (target_in_model - mlh.location);
        let normal_in_body = (body_from_model * normal_in_model).try_normalize(1e-12)?;
        let location = target_in_body
            + STAND_OFF_FACTOR * self.config.desired_object_distance * normal_in_body;
        let goal = GoalState {
            location: Some(location),
            pose_vectors: [Some(-normal_in_body), None, None],
            confidence: mlh.confidence.clamp(0.0, 1.0),
            sender_id: "LM_0".into(),
            sender_type: SenderType::GoalStateGenerator,
            info: GoalInfo {
                proposed_surface_loc: Some(target_in_body),
                hypothesis_to_test: Some(models[second_h.object].id().to_owned()),
                achieved: None,
                matching_step_when_output_goal_set: Some(lm.lm_steps().saturating_sub(1)),
            },
        };
        Some(Proposal {
            goal,
            mode,
            target_in_model,
            target_in_body,
        })
    }
}

/// 6.4: the two objects with the highest best evidence, the LM's MLH object first.
fn top_two_objects(lm: &LearningModule) -> Option<(usize, Option<usize>)> {
    let mut ranked: Vec<(usize, f64)> = (0..lm.store().len())
        .filter_map(|m| lm.hypotheses(m).best().map(|(_, e)| (m, e)))
        .collect();
    // Stable sort, descending: ties keep memory order.
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut top = ranked.first()?.0;
    let mut second = ranked.get(1).map(|r| r.0);
    if let Some(mlh) = lm.mlh() {
        if mlh.object_index != top {
            if second == Some(mlh.object_index) {
                second = Some(top);
            }
            top = mlh.object_index;
        }
    }
    Some((top, second))
}

/// The hypothesis of `object` with the `rank`-th highest evidence (0 = best).
fn best_hypothesis(lm: &LearningModule, object: usize, rank: usize) -> Option<HypothesisRef> {
    let h = lm.hypotheses(object);
    let evidence = h.evidence();
    let index = if rank == 0 {
        h.best()?.0
    } else {
        let mut order: Vec<usize> = (0..evidence.len()).collect();
        order.sort_by(|&a, &b| evidence[b].total_cmp(&evidence[a]));
        *order.get(rank)?
    };
    Some(HypothesisRef {
        object,
        model_from_body: to_matrix(&h.rotations()[index]),
        location: Vec3::from(h.locations()[index]),
    })
}

/// The operations of [`most_distinguishing_point`] over `top` points against a model of
/// `second` points (8.10): per point the offset (3), two 3 x 3 products (30), the sum
/// (3) and the root of the squared distance, with the k-d tree formula for the nearest
/// point (our search is a k-d tree); and the goal of 6.6: the offset, its rotation and
/// sum (21), the normal's rotation and normalisation (15 + 10), the stand-off (3 + 3 +
/// 1).
pub fn distinguishing_point_flops(top: usize, second: usize) -> u64 {
    let (top, second) = (top as u64, second as u64);
    top * (3 + 2 * flops::matmul(1, 3, 3, 1) + 3 + flops::SQRT)
        + flops::kd_tree_query(top, second, 1)
        + 21
        + 25
        + 7
}

/// 6.5: the index of the top model's point whose image in the second model (through the
/// body frame, both hypotheses aligned at the current location) is farthest from the
/// second model's nearest point, with that distance in metres (first index on ties).
fn most_distinguishing_point(
    top_model: &ObjectModel,
    top: &HypothesisRef,
    second_model: &ObjectModel,
    second: &HypothesisRef,
) -> Option<(usize, f64)> {
    let body_from_top = top.model_from_body.transpose();
    let mut best: Option<(usize, f64)> = None;
    for (i, p) in top_model.locations().iter().enumerate() {
        let q = second.model_from_body * (body_from_top * (Vec3::from(*p) - top.location))
            + second.location;
        // The k-d tree answers squared distances.
        let d = second_model
            .nearest(&[q.x, q.y, q.z], 1)
            .next()
            .map(|(_, d_squared)| d_squared.sqrt())?;
        if best.is_none_or(|(_, b)| d > b) {
            best = Some((i, d));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::PoseVectors;
    use learning_module::FeatureObservation;

    fn model(id: &str, points: &[[f64; 3]]) -> ObjectModel {
        let observations: Vec<FeatureObservation> = points
            .iter()
            .map(|p| FeatureObservation {
                location: Vec3::from(*p),
                pose_vectors: PoseVectors::new(Vec3::z(), Vec3::x(), Vec3::y()),
                pose_fully_defined: true,
                hsv: None,
                principal_curvatures_log: None,
            })
            .collect();
        ObjectModel::from_points(id, Vec3::zeros(), &observations)
    }

    fn hypothesis(object: usize, model_from_body: Mat3, location: [f64; 3]) -> HypothesisRef {
        HypothesisRef {
            object,
            model_from_body,
            location: Vec3::from(location),
        }
    }

    /// A "mug" (a ring of body points plus a handle point) against a "cup" (the ring
    /// only): the handle is the point the cup cannot explain, 3 cm from its ring.
    #[test]
    fn the_most_distinguishing_point_is_the_one_the_second_model_lacks() {
        let ring: Vec<[f64; 3]> = (0..16)
            .map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 16.0;
                [0.04 * a.cos(), 0.0, 0.04 * a.sin()]
            })
            .collect();
        let mut with_handle = ring.clone();
        with_handle.insert(5, [0.07, 0.0, 0.0]);
        let (mug, cup) = (model("mug", &with_handle), model("cup", &ring));
        let identity = Mat3::identity();
        let top = hypothesis(0, identity, ring[0]);
        let second = hypothesis(1, identity, ring[0]);
        let (index, distance) = most_distinguishing_point(&mug, &top, &cup, &second).unwrap();
        assert_eq!(index, 5);
        assert!((distance - 0.03).abs() < 1e-12, "distance {distance}");
        // The alignment goes through the body frame: a second hypothesis rotated by 90
        // degrees about y at the same sensed location maps the ring onto itself only if
        // its location is rotated too.
        let quarter = *cmp_messages::geometry::rot_y(std::f64::consts::FRAC_PI_2).matrix();
        let rotated = hypothesis(1, quarter, (quarter * Vec3::from(ring[0])).into());
        let (index, _) = most_distinguishing_point(&mug, &top, &cup, &rotated).unwrap();
        assert_eq!(index, 5);
    }
}
