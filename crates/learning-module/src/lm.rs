//! The evidence learning module (ALGORITHM.md section 4): one episode of inference over
//! a shared, read-only [`ModelStore`].
//!
//! Inference is a pure function of (models, config, the sequence of States): the same
//! inputs give bit-identical evidence whatever the number of rayon threads, because
//! every object and every hypothesis is computed independently and the only reductions
//! (min, max, argmax with first-index ties) do not depend on the order of evaluation.

use std::sync::Arc;

use crate::par::*;
use cmp_messages::geometry::{orthonormalised_like_scipy, Mat3};
use cmp_messages::{Rot3, State, Vec3};
use serde::{Deserialize, Serialize};

use crate::config::{EvidenceThreshold, HypothesesUpdater, LmConfig};
use crate::evidence::{relevant_curvature, FeatureEvidence, QueryFeatures};
use crate::hypotheses::{
    burst_sample_points, candidate_frames, feature_evidence_in_slots, feature_evidence_of,
    point_order, rotation_angle_between, row_major, to_matrix, Hypotheses, Query, RowMajor3,
    UpdateFlops,
};
use crate::observation::FeatureObservation;
use crate::store::ModelStore;
use crate::LmError;

mod flops;
mod terminal;

/// How an LM's episode ended (ALGORITHM.md 4.4): the stream's class.
pub use stream::TerminalState;

/// The most likely hypothesis (ALGORITHM.md 4.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Mlh {
    /// Object id.
    pub object: String,
    /// Index of the object in memory order.
    pub object_index: usize,
    /// Index of the hypothesis within the object.
    pub hypothesis: usize,
    /// Its evidence.
    pub evidence: f64,
    /// `clip(evidence / processed steps, 0, 1)`.
    pub confidence: f64,
    /// Hypothesis location in the model frame.
    pub location: Vec3,
    /// The hypothesised object pose `body_from_model = R_k^T`, with `R_k` made a
    /// rotation as Monty's `Rotation.from_matrix` makes it (ALGORITHM.md 4.4): the pose
    /// the pose test compares against, the reported pose and the one the goal-state
    /// generator uses.
    pub body_from_model: Rot3,
}

/// The LM's answer at the end of an episode (ALGORITHM.md 4.4 "What is reported").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// How the episode ended.
    pub terminal_state: TerminalState,
    /// The detected object: the match, or on time-out the MLH object if its evidence
    /// exceeds `object_evidence_threshold`.
    pub object: Option<String>,
    /// The MLH pose `body_from_model`, when an object is detected.
    pub body_from_model: Option<Rot3>,
    /// The MLH location in the model frame.
    pub location: Option<Vec3>,
    /// With symmetry (4.5): the `body_from_model` of every possible pose; else empty.
    pub symmetric_rotations: Vec<Rot3>,
    /// The locations of the symmetric poses, in M.
    pub symmetric_locations: Vec<Vec3>,
    /// Processed steps at termination.
    pub lm_steps: usize,
    /// Whether the LM received an on-object observation this episode (else the episode
    /// is `patch_off_object` for it, ALGORITHM.md 8.9).
    #[serde(default = "yes")]
    pub saw_object: bool,
    /// The MLH object at termination, whatever its evidence: a time-out is scored by it
    /// (8.9).
    #[serde(default)]
    pub mlh_object: Option<String>,
    /// The MLH pose `body_from_model` at termination.
    #[serde(default)]
    pub mlh_body_from_model: Option<Rot3>,
}

fn yes() -> bool {
    true
}

impl Detection {
    /// The rotation error of 4.5: the smallest geodesic angle between the ground truth
    /// and the reported set (the symmetric poses, or the MLH alone), radians.
    pub fn rotation_error(&self, true_body_from_model: &Rot3) -> Option<f64> {
        if !self.symmetric_rotations.is_empty() {
            return cmp_messages::geometry::min_geodesic_angle(
                true_body_from_model,
                &self.symmetric_rotations,
            );
        }
        self.body_from_model
            .map(|r| cmp_messages::geometry::geodesic_angle(&r, true_body_from_model))
    }
}

/// Per-step introspection for reports and plots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepResult {
    /// True when the State was processed for features (not location-only).
    pub processed: bool,
    /// Processed steps so far this episode.
    pub lm_steps: usize,
    /// Per object in memory order, the best evidence (`None` without hypotheses).
    pub best_evidence: Vec<Option<f64>>,
    /// The MLH after this step.
    pub mlh: Option<Mlh>,
    /// Indices (memory order) of the possible matches.
    pub possible_matches: Vec<usize>,
    /// Hypotheses whose evidence was tested this step (4.3 step 1).
    pub hypotheses_updated: usize,
    /// All hypotheses of all objects.
    pub hypotheses_total: usize,
    /// Set once the episode has ended.
    pub terminal_state: Option<TerminalState>,
}

/// The evidence LM of ALGORITHM.md section 4, with the default hypotheses updater (4.1)
/// or burst sampling (4.6).
#[derive(Debug, Clone)]
pub struct LearningModule {
    config: LmConfig,
    store: Arc<ModelStore>,
    hypotheses: Vec<Hypotheses>,
    initialised: bool,
    last_location: Option<Vec3>,
    lm_steps: usize,
    mlh: Option<Mlh>,
    possible_matches: Vec<usize>,
    no_match: bool,
    symmetry_evidence: usize,
    /// Whether the last State delivered to this LM was processed for features (Monty's
    /// `buffer.get_last_obs_processed()`): the symmetry counter moves only then (4.5).
    /// A step that delivers nothing (`pass_message = false`) leaves it as it was.
    last_processed: bool,
    detection: Option<Detection>,
    /// In a multi-LM episode, this LM's current terminal state (Monty's
    /// `terminal_state` before the episode ends; a `match` can fall back) and the
    /// symmetric pose set of its last `match`.
    individual: Option<(TerminalState, Vec<usize>)>,
    /// Remaining steps of the current sampling burst (4.6).
    burst_left: usize,
    /// `Hypotheses::best` of every object, refreshed whenever evidence changes.
    best: Vec<Option<(usize, f64)>>,
    /// Whether an on-object State was delivered this episode.
    saw_object: bool,
    /// The operations counted this episode, when counting (8.10).
    flops: Option<cmp_messages::flops::Flops>,
}

impl LearningModule {
    /// An LM over `store`; the config is validated here.
    pub fn new(config: LmConfig, store: Arc<ModelStore>) -> Result<Self, LmError> {
        config.validate()?;
        Ok(Self::fresh(config, store))
    }

    /// An LM at the start of an episode (no hypotheses, counters zero).
    fn fresh(config: LmConfig, store: Arc<ModelStore>) -> Self {
        let n = store.len();
        Self {
            config,
            store,
            hypotheses: vec![Hypotheses::default(); n],
            initialised: false,
            last_location: None,
            lm_steps: 0,
            mlh: None,
            possible_matches: Vec::new(),
            no_match: false,
            symmetry_evidence: 0,
            last_processed: false,
            detection: None,
            individual: None,
            burst_left: 0,
            best: vec![None; n],
            saw_object: false,
            flops: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &LmConfig {
        &self.config
    }

    /// The models.
    pub fn store(&self) -> &Arc<ModelStore> {
        &self.store
    }

    /// Starts a new episode: clears hypotheses, counters and the terminal state.
    pub fn reset(&mut self) {
        let counting = self.flops.is_some();
        *self = Self::fresh(self.config.clone(), self.store.clone());
        if counting {
            self.count_flops();
        }
    }

    /// The hypotheses of the object at `object_index` (memory order).
    pub fn hypotheses(&self, object_index: usize) -> &Hypotheses {
        &self.hypotheses[object_index]
    }

    /// Processed steps this episode.
    pub fn lm_steps(&self) -> usize {
        self.lm_steps
    }

    /// The current MLH.
    pub fn mlh(&self) -> Option<&Mlh> {
        self.mlh.as_ref()
    }

    /// The possible matches (indices in memory order) after the last update or votes.
    pub fn possible_matches(&self) -> &[usize] {
        &self.possible_matches
    }

    /// The symmetry counter of 4.5: consecutive checks whose possible poses overlapped
    /// the previous check's by more than 90 %.
    pub fn symmetry_evidence(&self) -> usize {
        self.symmetry_evidence
    }

    /// In a multi-LM episode, this LM's current terminal state before the episode ends
    /// (ALGORITHM.md 5.4; `None` while undecided).
    pub fn individual_state(&self) -> Option<TerminalState> {
        self.individual.as_ref().map(|(t, _)| *t)
    }

    /// The episode's result once it has ended.
    pub fn detection(&self) -> Option<&Detection> {
        self.detection.as_ref()
    }

    /// True once a terminal state is set.
    pub fn is_done(&self) -> bool {
        self.detection.is_some()
    }

    /// One LM step for a single-LM setup: [`Self::update`] followed, on processed steps,
    /// by the terminal checks of 4.4 ([`Self::check_terminal`]).
    pub fn step(&mut self, state: &State) -> Result<StepResult, LmError> {
        let mut result = self.update(state)?;
        if result.processed && !self.is_done() {
            result.terminal_state = self.check_terminal();
        }
        Ok(result)
    }

    /// ALGORITHM.md 4.2 to 4.4 without the terminal check (so that several LMs can
    /// exchange votes in between): path integration on every delivered State; on a
    /// processed State the evidence update, the MLH and the possible matches.
    pub fn update(&mut self, state: &State) -> Result<StepResult, LmError> {
        if !state.pass_message || self.is_done() {
            return Ok(self.result(false, 0));
        }
        self.saw_object |= state.on_object();
        let location = state.location.ok_or_else(|| LmError::MissingLocation {
            sender: state.sender_id.clone(),
        })?;
        let observation = FeatureObservation::from_state(state)?;
        // 4.2: displace by the movement since the last received State. On a processed
        // step the displacement is fused into the evidence pass (same arithmetic).
        let displacement = self
            .last_location
            .replace(location)
            .filter(|_| self.initialised)
            .map(|last| location - last);
        self.last_processed = observation.is_some();
        let Some(observation) = observation else {
            if let Some(d) = displacement {
                self.hypotheses.iter_mut().for_each(|h| h.displace(&d));
                self.count_displacement();
            }
            return Ok(self.result(false, 0));
        };
        self.lm_steps += 1;
        let updated = match self.config.hypotheses_updater {
            HypothesesUpdater::BurstSampling => {
                self.burst_step(&observation, displacement.as_ref())
            }
            HypothesesUpdater::Default if self.initialised => {
                self.update_evidence(&observation, displacement.as_ref())
            }
            HypothesesUpdater::Default => {
                self.initialise(&observation);
                self.hypotheses.iter().map(Hypotheses::len).sum()
            }
        };
        self.best = self.hypotheses.par_iter().map(Hypotheses::best).collect();
        self.refresh_mlh();
        self.refresh_possible_matches();
        if self.flops.is_some() {
            self.count_step_end();
        }
        if self.possible_matches.is_empty() {
            self.no_match = true;
        }
        Ok(self.result(true, updated))
    }

    fn query(&self, observation: &FeatureObservation) -> Query {
        let c = &self.config;
        let features = FeatureEvidence::new(
            &QueryFeatures {
                hsv: observation.hsv,
                principal_curvatures_log: observation.principal_curvatures_log,
            },
            &c.tolerances,
            &c.feature_weights,
            c.feature_evidence_increment,
        );
        Query {
            normal: observation.pose_vectors.normal.into(),
            dir1: observation.pose_vectors.dir1.into(),
            pose_fully_defined: observation.pose_fully_defined,
            curvature: relevant_curvature(observation.principal_curvatures_log),
            features,
        }
    }

    /// ALGORITHM.md 4.1: hypotheses at every stored point times every candidate frame.
    fn initialise(&mut self, observation: &FeatureObservation) {
        let query = self.query(observation);
        let candidates: Vec<Mat3> = candidate_frames(observation, self.config.umbilical_num_poses);
        self.count_initialise(&query, candidates.len(), !observation.pose_fully_defined);
        let store = &self.store;
        self.hypotheses = store
            .models()
            .par_iter()
            .map(|model| {
                let f = feature_evidence_of(model, &query.features);
                Hypotheses::initialise(model, &candidates, &f)
            })
            .collect();
        self.initialised = true;
    }

    /// ALGORITHM.md 4.6, one processed step of burst sampling: start a burst when the
    /// best slope anywhere is at most `burst_trigger_slope`; per object delete
    /// hypotheses with a low slope, test all the others (4.3 with "all"), append this
    /// step's samples during a burst, and record the evidence in the slope trackers.
    /// The first processed step always starts a burst (no slopes yet).
    fn burst_step(
        &mut self,
        observation: &FeatureObservation,
        displacement: Option<&Vec3>,
    ) -> usize {
        let b = self.config.burst.clone();
        let best_slope = self
            .hypotheses
            .iter()
            .filter_map(Hypotheses::max_slope)
            .reduce(f64::max);
        if best_slope.unwrap_or(f64::NEG_INFINITY) <= b.burst_trigger_slope && self.burst_left == 0
        {
            self.burst_left = b.sampling_burst_duration;
        }
        let sampling = self.burst_left > 0;
        let query = self.query(observation);
        let candidates = candidate_frames(observation, self.config.umbilical_num_poses);
        let config = &self.config;
        let counting = self.flops.is_some();
        let (tested, count, added) = self
            .hypotheses
            .par_iter_mut()
            .zip(self.store.models().par_iter())
            .map(|(h, model)| {
                // Selection uses the slopes before this step. Deleting before the
                // displacement (fused into the evidence pass) gives the same result.
                h.retain_by_slope(b.deletion_trigger_slope, b.min_age);
                let f_slots = sampling.then(|| feature_evidence_in_slots(model, &query.features));
                let new = match &f_slots {
                    Some(f_slots) => {
                        let f = point_order(model, f_slots);
                        let points =
                            burst_sample_points(&f, candidates.len(), b.sampling_multiplier);
                        Hypotheses::at_points(model, &points, &candidates, &f, b.window_size)
                    }
                    None => Hypotheses::default(),
                };
                let (tested, count) = if h.is_empty() {
                    (0, UpdateFlops::default())
                } else {
                    let (f, all) = (f_slots.as_deref(), f64::NEG_INFINITY);
                    let count = if counting {
                        h.update_flops(model, &query, f.is_some(), all, config, displacement)
                    } else {
                        UpdateFlops::default()
                    };
                    (
                        h.update_evidence(model, &query, f, all, config, displacement),
                        count,
                    )
                };
                let added = new.len();
                h.append(new);
                h.record();
                (tested, count, added)
            })
            // Integer sums: the same in any order.
            .reduce(
                || (0, UpdateFlops::default(), 0),
                |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2),
            );
        if counting {
            self.add_update_flops(count);
            self.count_burst(&query, sampling, added);
        }
        self.burst_left = self.burst_left.saturating_sub(1);
        self.initialised = true;
        tested
    }

    /// ALGORITHM.md 4.3 for every object; returns the number of hypotheses tested.
    fn update_evidence(
        &mut self,
        observation: &FeatureObservation,
        displacement: Option<&Vec3>,
    ) -> usize {
        let query = self.query(observation);
        let config = &self.config;
        let e_max = self.mlh.as_ref().map(|m| m.evidence);
        let counting = self.flops.is_some();
        let (tested, count) = self
            .hypotheses
            .par_iter_mut()
            .zip(self.store.models().par_iter())
            .map(|(h, model)| {
                if h.is_empty() {
                    return (0, UpdateFlops::default());
                }
                let threshold = evidence_threshold(config, e_max, h.evidence());
                let count = if counting {
                    h.update_flops(model, &query, false, threshold, config, displacement)
                } else {
                    UpdateFlops::default()
                };
                let tested =
                    h.update_evidence(model, &query, None, threshold, config, displacement);
                (tested, count)
            })
            .reduce(
                || (0, UpdateFlops::default()),
                |a, b| (a.0 + b.0, a.1 + b.1),
            );
        self.add_update_flops(count);
        tested
    }

    /// ALGORITHM.md 4.4 MLH: per object the first argmax; globally the first object with
    /// the strictly greatest value, skipping objects without hypotheses.
    fn refresh_mlh(&mut self) {
        let mut best: Option<(usize, usize, f64)> = None;
        for (m, b) in self.best.iter().enumerate() {
            if let Some((k, e)) = *b {
                if best.is_none_or(|(_, _, b)| e > b) {
                    best = Some((m, k, e));
                }
            }
        }
        self.mlh = best.map(|(m, k, e)| {
            let h = &self.hypotheses[m];
            Mlh {
                object: self.store.models()[m].id().to_owned(),
                object_index: m,
                hypothesis: k,
                evidence: e,
                confidence: (e / self.lm_steps.max(1) as f64).clamp(0.0, 1.0),
                location: h.locations()[k].into(),
                body_from_model: orthonormalised_like_scipy(&to_matrix(&h.rotations()[k]))
                    .inverse(),
            }
        });
    }

    /// ALGORITHM.md 4.4 possible matches (`_threshold_possible_matches`).
    fn refresh_possible_matches(&mut self) {
        let g: Vec<(usize, f64)> = self
            .best
            .iter()
            .enumerate()
            .filter_map(|(m, b)| b.map(|(_, e)| (m, e)))
            .collect();
        self.possible_matches = possible_matches(&g, self.config.x_percent_threshold);
    }

    fn result(&self, processed: bool, hypotheses_updated: usize) -> StepResult {
        StepResult {
            processed,
            lm_steps: self.lm_steps,
            best_evidence: self.best.iter().map(|b| b.map(|(_, e)| e)).collect(),
            mlh: self.mlh.clone(),
            possible_matches: self.possible_matches.clone(),
            hypotheses_updated,
            hypotheses_total: self.hypotheses.iter().map(Hypotheses::len).sum(),
            terminal_state: self.detection.as_ref().map(|d| d.terminal_state),
        }
    }

    // Voting hooks (ALGORITHM.md 5.3), used by `crate::voting`.

    /// Mutable hypotheses of one object, for votes (5.3 adds to `e_k`). Call
    /// [`Self::refresh_after_votes`] after changing evidence: the per-object best
    /// evidence behind the MLH, the possible matches and [`StepResult::best_evidence`]
    /// is cached between updates.
    pub fn hypotheses_mut(&mut self, object_index: usize) -> &mut Hypotheses {
        &mut self.hypotheses[object_index]
    }

    /// ALGORITHM.md 5.3 after votes: recompute the MLH and the possible matches; the LM
    /// is `no_match` exactly when nothing is possible (votes can clear it). Before its
    /// first processed observation it is never `no_match`: Monty starts every episode
    /// with every object possible (`EvidenceGraphMemory.get_initial_hypotheses`).
    pub fn refresh_after_votes(&mut self) {
        self.best = self.hypotheses.par_iter().map(Hypotheses::best).collect();
        self.refresh_mlh();
        self.refresh_possible_matches();
        self.refresh_no_match();
    }

    /// [`Self::refresh_after_votes`] for an LM whose possible matches are current (it
    /// processed this step and received no votes): only `no_match` follows them.
    pub fn refresh_no_match(&mut self) {
        self.no_match = self.lm_steps > 0 && self.possible_matches.is_empty();
    }
}

/// `body_from_model = R_k^T` of a stored `model_from_body`, as stored (not
/// re-orthonormalised, ALGORITHM.md 4.1): the symmetric pose set of a detection.
fn body_from_model(model_from_body: &RowMajor3) -> Rot3 {
    Rot3::from_matrix_unchecked(to_matrix(model_from_body).transpose())
}

/// ALGORITHM.md 4.3 step 1: the evidence a hypothesis needs to be tested. `e_max` is the
/// global MLH evidence of the previous step; without one, everything is tested.
pub fn evidence_threshold(config: &LmConfig, e_max: Option<f64>, evidence: &[f64]) -> f64 {
    let all = f64::NEG_INFINITY;
    match config.evidence_threshold_config {
        EvidenceThreshold::All => all,
        EvidenceThreshold::Percent(p) => e_max.map_or(all, |e| e - e * p / 100.0),
        EvidenceThreshold::XPercentThreshold => {
            e_max.map_or(all, |e| e * (1.0 - config.x_percent_threshold / 100.0))
        }
        EvidenceThreshold::Mean => evidence.iter().sum::<f64>() / evidence.len().max(1) as f64,
        EvidenceThreshold::Median => {
            let mut v = evidence.to_vec();
            v.sort_by(f64::total_cmp);
            match v.len() {
                0 => all,
                n if n % 2 == 1 => v[n / 2],
                n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
            }
        }
        EvidenceThreshold::Value(v) => v,
    }
}

/// ALGORITHM.md 4.4 possible matches from each object's best evidence `g` (object index,
/// `g_m`), in memory order.
pub fn possible_matches(g: &[(usize, f64)], x_percent_threshold: f64) -> Vec<usize> {
    if g.is_empty() {
        return Vec::new();
    }
    let big_g = g.iter().map(|(_, e)| *e).fold(f64::NEG_INFINITY, f64::max);
    let mean = g.iter().map(|(_, e)| e).sum::<f64>() / g.len() as f64;
    let std = (g.iter().map(|(_, e)| (e - mean).powi(2)).sum::<f64>() / g.len() as f64).sqrt();
    if std > 0.1 || big_g < 0.0 {
        let th = if big_g > 0.0 {
            big_g - big_g * x_percent_threshold / 100.0
        } else {
            0.0
        };
        g.iter().filter(|(_, e)| *e > th).map(|(m, _)| *m).collect()
    } else if g.len() == 1 {
        g.iter()
            .filter(|(_, e)| *e >= 0.0)
            .map(|(m, _)| *m)
            .collect()
    } else {
        g.iter().map(|(m, _)| *m).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Monty's `_check_for_symmetry` returns false while there is no previous possible
    /// set (first check, or flags cleared since), and leaves the counter alone.
    #[test]
    fn no_symmetry_without_a_previous_possible_set() {
        let mut lm = LearningModule::new(LmConfig::default(), Arc::new(ModelStore::new())).unwrap();
        lm.hypotheses = vec![Hypotheses::default()];
        lm.symmetry_evidence = 7;
        lm.last_processed = true;
        assert!(7 >= lm.config.required_symmetry_evidence);
        assert!(!lm.update_symmetry(0, &[]));
        assert_eq!(lm.symmetry_evidence, 7);
    }

    #[test]
    fn eighty_percent_threshold_is_a_fifth_of_the_mlh() {
        let config = LmConfig::default();
        assert_eq!(evidence_threshold(&config, Some(10.0), &[]), 2.0);
        // Negative MLH: the threshold exceeds it and nothing is tested.
        let th = evidence_threshold(&config, Some(-5.0), &[]);
        assert_eq!(th, -1.0);
        assert!(-5.0 < th);
        // No MLH yet: everything is tested.
        assert_eq!(evidence_threshold(&config, None, &[]), f64::NEG_INFINITY);
        let all = LmConfig {
            evidence_threshold_config: EvidenceThreshold::All,
            ..LmConfig::default()
        };
        assert_eq!(
            evidence_threshold(&all, Some(10.0), &[1.0]),
            f64::NEG_INFINITY
        );
        let median = LmConfig {
            evidence_threshold_config: EvidenceThreshold::Median,
            ..LmConfig::default()
        };
        assert_eq!(
            evidence_threshold(&median, None, &[3.0, 1.0, 2.0, 10.0]),
            2.5
        );
        let x = LmConfig {
            evidence_threshold_config: EvidenceThreshold::XPercentThreshold,
            ..LmConfig::default()
        };
        assert_eq!(evidence_threshold(&x, Some(10.0), &[]), 8.0);
    }

    #[test]
    fn possible_matches_follow_the_three_cases() {
        // Spread out: above 80 % of the best.
        assert_eq!(
            possible_matches(&[(0, 10.0), (1, 8.5), (2, 7.9)], 20.0),
            vec![0, 1]
        );
        // All negative: nothing.
        assert!(possible_matches(&[(0, -1.0), (1, -2.0)], 20.0).is_empty());
        // Nearly equal: all.
        assert_eq!(possible_matches(&[(0, 0.5), (1, 0.45)], 20.0), vec![0, 1]);
        // One object: possible iff >= 0.
        assert_eq!(possible_matches(&[(0, 0.0)], 20.0), vec![0]);
        assert!(possible_matches(&[(0, -0.05)], 20.0).is_empty());
    }
}
