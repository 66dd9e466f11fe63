//! Voting between learning modules (ALGORITHM.md section 5): votes built from an LM's
//! post-update evidence (5.1), moved into each receiver's frame by the displacement
//! between the two sensors (5.2), added to the receiver's evidence where a vote lies
//! within `max_match_distance` of a hypothesis (5.3), and the multi-LM terminal rule
//! with the episode outcome of 5.4.
//!
//! One step of [`VotingLms::step`] runs, in this order: every LM's evidence update
//! (in parallel, rayon), then every vote is built, then all are delivered, then the
//! terminal checks. Each phase reads only the results of the previous one, so the
//! parallel and serial paths give bit-identical evidence.
//!
//! After the votes, every LM's possible matches, MLH and `no_match` are refreshed, with
//! or without votes received (Monty's `update_stats_after_vote`), so `no_match` clears
//! as soon as something is possible again (5.3). Once the episode ends every LM's
//! detection is frozen.

use cmp_messages::flops;
use std::collections::BTreeMap;
use std::num::NonZeroUsize;

use crate::par::*;
use cmp_messages::{Rot3, State, Vec3, Vote, VoteHypothesis};
use kiddo::SquaredEuclidean;
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;
use crate::hypotheses::to_matrix;
use crate::lm::{Detection, LearningModule, StepResult, TerminalState};
use crate::LmError;

/// How a vote's location is moved by the displacement `d_B` between the receiver's and
/// the sender's sensed locations (ALGORITHM.md 5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VoteDisplacement {
    /// `x_k + R_k d_B` with `R_k = model_from_body`: the same rotation path
    /// integration applies (4.2), so a correct hypothesis of the sender lands on the
    /// receiver's correct hypothesis.
    #[default]
    Consistent,
    /// Monty HEAD's `x_k + R_k^T d_B` (`_combine_votes`), for parity with its numbers.
    MontyTranspose,
}

/// The multi-LM parameters of section 5 (the per-LM `vote_evidence_threshold`,
/// `vote_weight` and `max_match_distance` are in each LM's [`crate::LmConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VotingConfig {
    /// The displacement transform of 5.2.
    pub vote_displacement: VoteDisplacement,
    /// Row `r` lists the LMs whose votes LM `r` receives (Monty's
    /// `lm_to_lm_vote_matrix`). `None`: all-to-all (every other LM).
    pub lm_to_lm_vote_matrix: Option<Vec<Vec<usize>>>,
    /// The episode ends once this many LMs have matched (paper 2, Monty HEAD 5-LM
    /// benchmarks 3); capped at the number of LMs (one LM: 1).
    pub min_lms_match: usize,
}

impl Default for VotingConfig {
    fn default() -> Self {
        Self {
            vote_displacement: VoteDisplacement::Consistent,
            lm_to_lm_vote_matrix: None,
            min_lms_match: 2,
        }
    }
}

impl VotingConfig {
    /// No votes at all (each LM infers alone; the terminal rule still applies).
    pub fn no_votes(n_lms: usize) -> Self {
        Self {
            lm_to_lm_vote_matrix: Some(vec![Vec::new(); n_lms]),
            ..Self::default()
        }
    }

    /// Range checks that do not depend on the number of LMs.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.min_lms_match == 0 {
            return Err(ConfigError {
                key: "voting.min_lms_match".into(),
                value: "0".into(),
                expected: "an integer >= 1",
            });
        }
        Ok(())
    }

    /// [`Self::validate`] plus the shape of the vote matrix for `n_lms` LMs: one row per
    /// LM, indices below `n_lms`, no self-votes, no repeats.
    pub fn validate_for(&self, n_lms: usize) -> Result<(), ConfigError> {
        self.validate()?;
        let Some(matrix) = &self.lm_to_lm_vote_matrix else {
            return Ok(());
        };
        let key = "voting.lm_to_lm_vote_matrix";
        if matrix.len() != n_lms {
            return Err(ConfigError {
                key: key.into(),
                value: format!("{} rows", matrix.len()),
                expected: "one row per learning module",
            });
        }
        for (r, row) in matrix.iter().enumerate() {
            for (i, &s) in row.iter().enumerate() {
                if s >= n_lms || s == r || row[..i].contains(&s) {
                    return Err(ConfigError {
                        key: format!("{key}[{r}][{i}]"),
                        value: s.to_string(),
                        expected: "the index of another learning module, listed once",
                    });
                }
            }
        }
        Ok(())
    }

    /// The senders of receiver `r` among `n_lms` LMs, in index order for all-to-all.
    pub fn senders(&self, r: usize, n_lms: usize) -> Vec<usize> {
        match &self.lm_to_lm_vote_matrix {
            Some(matrix) => matrix[r].clone(),
            None => (0..n_lms).filter(|&s| s != r).collect(),
        }
    }
}

/// ALGORITHM.md 5.1 `get_scaled_evidences` (`per_object=False`): evidence `e` scaled
/// with the global minimum `lo` and maximum `hi` of all objects. When all evidence is
/// equal and `hi >= 1` Monty divides 0 by 0 and sends nothing; this returns 0 then.
pub fn scaled_evidence(e: f64, lo: f64, hi: f64) -> f64 {
    if hi >= 1.0 {
        if hi > lo {
            2.0 * (e - lo) / (hi - lo) - 1.0
        } else {
            0.0
        }
    } else {
        e.clamp(-1.0, 1.0)
    }
}

/// ALGORITHM.md 5.1: the vote of `lm` after its evidence update on `state`, or `None`
/// when it did not process features this step (`step.processed`) or has no on-object
/// observation yet. Hypotheses with scaled evidence strictly above the LM's
/// `vote_evidence_threshold` are sent, per object; objects without any are left out.
pub fn build_vote(
    lm: &LearningModule,
    sender_id: &str,
    state: &State,
    step: &StepResult,
) -> Option<Vote> {
    if !step.processed || lm.lm_steps() == 0 {
        return None;
    }
    let sensed_location = state.location?;
    let sensed_pose_vectors = state.morphological_features.pose_vectors?;
    let n = lm.store().len();
    let (lo, hi) = (0..n)
        .flat_map(|m| lm.hypotheses(m).evidence().iter().copied())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), e| {
            (lo.min(e), hi.max(e))
        });
    let threshold = lm.config().vote_evidence_threshold;
    let mut possible_states = BTreeMap::new();
    for (m, model) in lm.store().models().iter().enumerate() {
        let h = lm.hypotheses(m);
        let votes: Vec<VoteHypothesis> = (0..h.len())
            .filter_map(|k| {
                let confidence = scaled_evidence(h.evidence()[k], lo, hi);
                (confidence > threshold).then(|| VoteHypothesis {
                    location: h.locations()[k].into(),
                    body_from_model: Rot3::from_matrix_unchecked(
                        to_matrix(&h.rotations()[k]).transpose(),
                    ),
                    confidence,
                })
            })
            .collect();
        if !votes.is_empty() {
            possible_states.insert(model.id().to_owned(), votes);
        }
    }
    Some(Vote {
        sender_id: sender_id.to_owned(),
        possible_states,
        sensed_location,
        sensed_pose_vectors,
    })
}

/// ALGORITHM.md 5.2: where a vote hypothesis of a sender at `sender_location` says the
/// receiver at `receiver_location` is, in the model frame.
pub fn displaced_vote_location(
    vote: &VoteHypothesis,
    sender_location: &Vec3,
    receiver_location: &Vec3,
    mode: VoteDisplacement,
) -> Vec3 {
    let d_body = receiver_location - sender_location;
    match mode {
        // R_k = model_from_body = body_from_model^T.
        VoteDisplacement::Consistent => vote.location + vote.body_from_model.inverse() * d_body,
        VoteDisplacement::MontyTranspose => vote.location + vote.body_from_model * d_body,
    }
}

/// What applying votes changed in a receiver.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VoteGain {
    /// Hypotheses whose evidence increased.
    pub hypotheses: usize,
    /// Per object in memory order, the evidence added to each hypothesis (empty
    /// without votes for the object).
    pub added: Vec<Vec<f64>>,
}

/// ALGORITHM.md 5.3: adds to every hypothesis of `receiver` (sensed at
/// `receiver_location`) `vote_weight` times the highest confidence among the
/// `min(3, votes)` nearest pooled votes of its object that lie closer than
/// `max_match_distance`, then refreshes the MLH and the possible matches. Rotations are
/// not compared (Monty).
pub fn apply_votes(
    receiver: &mut LearningModule,
    receiver_location: &Vec3,
    votes: &[&Vote],
    mode: VoteDisplacement,
) -> VoteGain {
    let max_match_distance = receiver.config().max_match_distance;
    let vote_weight = receiver.config().vote_weight;
    let ids: Vec<String> = receiver.store().object_ids().map(str::to_owned).collect();
    let mut gain = VoteGain {
        hypotheses: 0,
        added: vec![Vec::new(); ids.len()],
    };
    for (m, id) in ids.iter().enumerate() {
        // Pool this object's votes of all senders, in sender order.
        let (locations, confidences): (Vec<[f64; 3]>, Vec<f64>) = votes
            .iter()
            .flat_map(|vote| {
                vote.possible_states
                    .get(id)
                    .into_iter()
                    .flatten()
                    .map(move |v| (vote, v))
            })
            .map(|(vote, v)| {
                let x = displaced_vote_location(v, &vote.sensed_location, receiver_location, mode);
                ([x.x, x.y, x.z], v.confidence)
            })
            .unzip();
        let Some(k_v) = NonZeroUsize::new(locations.len().min(3)) else {
            continue;
        };
        let tree = kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(&locations);
        let radius_sq = max_match_distance * max_match_distance;
        if receiver.flops().is_some() {
            // 5.2 per vote: the sensor offset (3), its rotation (15), the sum (3); the
            // per-step vote tree, built and queried (a k-d tree: the formula is its
            // count); per hypothesis the weight's product and the sum.
            let (v, s) = (locations.len() as u64, receiver.hypotheses(m).len() as u64);
            let n = 21 * v
                + flops::kd_tree_build(v)
                + flops::kd_tree_query(s, v, k_v.get() as u64)
                + 2 * s
                + 1;
            receiver.add_voting_flops(n);
        }
        let hypotheses = receiver.hypotheses_mut(m);
        let added: Vec<f64> = hypotheses
            .locations()
            .par_iter()
            .map(|x| {
                tree.nearest_n::<SquaredEuclidean>(x, k_v)
                    .into_iter()
                    .filter(|n| n.distance < radius_sq)
                    .map(|n| confidences[n.item as usize])
                    .reduce(f64::max)
                    .map_or(0.0, |c| vote_weight * c)
            })
            .collect();
        for (e, a) in hypotheses.evidence_mut().iter_mut().zip(&added) {
            *e += a;
        }
        gain.hypotheses += added.iter().filter(|a| **a > 0.0).count();
        gain.added[m] = added;
    }
    receiver.refresh_after_votes();
    gain
}

/// What one multi-LM step did.
#[derive(Debug, Clone, PartialEq)]
pub struct VotingStep {
    /// Each LM's update result (before votes), with its terminal state after the step.
    pub results: Vec<StepResult>,
    /// Hypotheses sent per LM (0 when it sent no vote).
    pub votes_sent: Vec<usize>,
    /// What votes added to each LM (default when it received none).
    pub gains: Vec<VoteGain>,
    /// True once the episode has ended (all LMs then have a detection).
    pub done: bool,
}

/// Several LMs that vote (ALGORITHM.md section 5); LM `i` is fed by State `i`.
#[derive(Debug, Clone)]
pub struct VotingLms {
    lms: Vec<LearningModule>,
    config: VotingConfig,
    parallel: bool,
    /// Steps on which at least one LM processed features (Monty's `matching_steps`).
    matching_steps: usize,
}

impl VotingLms {
    /// The LMs with a config checked against their number; parallel updates.
    pub fn new(lms: Vec<LearningModule>, config: VotingConfig) -> Result<Self, ConfigError> {
        config.validate_for(lms.len())?;
        Ok(Self {
            lms,
            config,
            parallel: true,
            matching_steps: 0,
        })
    }

    /// Parallel (rayon) or serial LM updates; the results are identical.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// The LMs.
    pub fn lms(&self) -> &[LearningModule] {
        &self.lms
    }

    /// Starts a new episode in every LM.
    pub fn reset(&mut self) {
        self.lms.iter_mut().for_each(LearningModule::reset);
        self.matching_steps = 0;
    }

    /// Steps so far on which at least one LM processed features (4.4 `matching_steps`).
    pub fn matching_steps(&self) -> usize {
        self.matching_steps
    }

    /// True once every LM has a detection.
    pub fn is_done(&self) -> bool {
        self.lms.iter().all(LearningModule::is_done)
    }

    /// Ends the episode now (Monty's `_set_time_outs`): an LM currently in `match` or
    /// `no_match` keeps it, every other LM times out.
    pub fn time_out(&mut self) -> Vec<Detection> {
        self.lms
            .iter_mut()
            .map(|lm| lm.finish_individual().clone())
            .collect()
    }

    /// The detections (after the episode ended).
    pub fn detections(&self) -> Vec<&Detection> {
        self.lms
            .iter()
            .filter_map(LearningModule::detection)
            .collect()
    }

    /// One step: `states[i]` goes to LM `i`. Order of ALGORITHM.md section 5: all
    /// evidence updates, then all votes built, then delivered, then the terminal checks
    /// and the multi-LM rule of 5.4.
    pub fn step(&mut self, states: &[State]) -> Result<VotingStep, LmError> {
        assert_eq!(states.len(), self.lms.len(), "one State per LM");
        let n = self.lms.len();
        let mut results = self.update_all(states)?;
        let votes: Vec<Option<Vote>> = (0..n)
            .map(|i| build_vote(&self.lms[i], &format!("LM_{i}"), &states[i], &results[i]))
            .collect();
        let votes_sent = votes
            .iter()
            .map(|v| {
                v.as_ref()
                    .map_or(0, |v| v.possible_states.values().map(Vec::len).sum())
            })
            .collect();
        for (lm, vote) in self.lms.iter_mut().zip(&votes) {
            if vote.is_some() && lm.flops().is_some() {
                // 5.1: every hypothesis's scaled evidence (2 differences, a product, a
                // division, a difference).
                let hypotheses: usize = (0..lm.store().len()).map(|m| lm.hypotheses(m).len()).sum();
                lm.add_voting_flops(5 * hypotheses as u64);
            }
        }
        let gains = self.deliver_votes(states, &results, &votes);
        self.check_terminal(&results);
        for (lm, result) in self.lms.iter().zip(&mut results) {
            result.terminal_state = lm.detection().map(|d| d.terminal_state);
        }
        Ok(VotingStep {
            results,
            votes_sent,
            gains,
            done: self.is_done(),
        })
    }

    /// The first phase of [`Self::step`]: every LM's evidence update on its State, in
    /// parallel or not (the same results); the first error in LM order.
    fn update_all(&mut self, states: &[State]) -> Result<Vec<StepResult>, LmError> {
        let update = |(lm, state): (&mut LearningModule, &State)| lm.update(state);
        let updated: Vec<Result<StepResult, LmError>> = if self.parallel {
            self.lms.par_iter_mut().zip(states).map(update).collect()
        } else {
            self.lms.iter_mut().zip(states).map(update).collect()
        };
        updated.into_iter().collect()
    }

    /// The votes phase of [`Self::step`] (5.3): each LM receives the `votes` of its
    /// senders, or only refreshes its matches; returns what the votes added to each.
    fn deliver_votes(
        &mut self,
        states: &[State],
        results: &[StepResult],
        votes: &[Option<Vote>],
    ) -> Vec<VoteGain> {
        let n = self.lms.len();
        let mut gains = vec![VoteGain::default(); n];
        for (r, gain) in gains.iter_mut().enumerate() {
            // A receiver that did not process features this step ignores votes (Monty
            // `receive_votes`: last observation processed, one on object).
            let received: Vec<&Vote> = self
                .config
                .senders(r, n)
                .into_iter()
                .filter_map(|s| votes[s].as_ref())
                .collect();
            match states[r].location.filter(|_| results[r].processed) {
                Some(location) if !received.is_empty() => {
                    *gain = apply_votes(
                        &mut self.lms[r],
                        &location,
                        &received,
                        self.config.vote_displacement,
                    );
                }
                // Monty's `update_stats_after_vote` runs for every LM on every step,
                // votes or not: the possible matches and MLH are recomputed, and
                // `no_match` follows them (set when nothing is possible, cleared when
                // something is again; 5.3).
                // Its update has just computed all of them from this evidence.
                Some(_) if !self.lms[r].is_done() => self.lms[r].refresh_no_match(),
                _ if !self.lms[r].is_done() => self.lms[r].refresh_after_votes(),
                _ => {}
            }
        }
        gains
    }

    /// The terminal checks that end [`Self::step`], after the votes of the step with
    /// these `results`. 4.4 / 5.4 (Monty `_set_step_type_and_check_if_done`): only steps
    /// on which an LM processed features count and are checked; once they exceed
    /// `min_eval_steps`, every LM's current state is updated (also LMs that did not
    /// process this step), and the episode ends when `min_lms_match` LMs are in `match`
    /// at once or every LM is in `no_match`.
    fn check_terminal(&mut self, results: &[StepResult]) {
        if !results.iter().any(|r| r.processed) || self.is_done() {
            return;
        }
        self.matching_steps += 1;
        let min_steps = self.lms[0].config().terminal.min_eval_steps;
        if self.matching_steps <= min_steps {
            return;
        }
        let states: Vec<Option<TerminalState>> = self
            .lms
            .iter_mut()
            .map(LearningModule::update_individual_terminal)
            .collect();
        let matched = states
            .iter()
            .filter(|s| **s == Some(TerminalState::Match))
            .count();
        let all_no_match = states.iter().all(|s| *s == Some(TerminalState::NoMatch));
        if matched >= self.config.min_lms_match.min(self.lms.len()) || all_no_match {
            self.time_out();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::geometry::{from_euler_xyz_deg, rot_y};

    #[test]
    fn scaled_evidence_follows_monty() {
        // (e, lo, hi, expected): hi >= 1 rescales to [-1, 1]; hi < 1 clamps.
        let cases = [
            (5.0, 1.0, 5.0, 1.0),
            (1.0, 1.0, 5.0, -1.0),
            (3.0, 1.0, 5.0, 0.0),
            (4.6, 1.0, 5.0, 0.8),
            (-2.0, -2.0, 2.0, -1.0),
            (0.5, -3.0, 0.9, 0.5),
            (-3.0, -3.0, 0.9, -1.0),
            (2.0, 2.0, 2.0, 0.0),
        ];
        for (e, lo, hi, expected) in cases {
            let s = scaled_evidence(e, lo, hi);
            assert!((s - expected).abs() < 1e-12, "{e} {lo} {hi}: {s}");
        }
    }

    fn vote_at(location: Vec3, body_from_model: Rot3) -> VoteHypothesis {
        VoteHypothesis {
            location,
            body_from_model,
            confidence: 1.0,
        }
    }

    #[test]
    fn consistent_displacement_lands_on_the_receivers_point() {
        // An object at pose R_BM, position p: sender sees model point a, receiver
        // model point b. The sender's correct hypothesis, displaced, must give b.
        let body_from_model = from_euler_xyz_deg([30.0, 45.0, 60.0]);
        let p = Vec3::new(0.0, 1.5, 0.0);
        let (a, b) = (Vec3::new(0.01, 0.02, -0.03), Vec3::new(-0.02, 0.01, 0.04));
        let (xa, xb) = (body_from_model * a + p, body_from_model * b + p);
        let vote = vote_at(a, body_from_model);
        let got = displaced_vote_location(&vote, &xa, &xb, VoteDisplacement::Consistent);
        assert!((got - b).norm() < 1e-12, "{got:?}");
        // Monty's transpose agrees only for symmetric rotations (5.2): not this one ...
        let monty = displaced_vote_location(&vote, &xa, &xb, VoteDisplacement::MontyTranspose);
        assert!((monty - b).norm() > 0.01, "{monty:?}");
        // ... but a 180-degree rotation is symmetric, and there both agree.
        let half_turn = rot_y(std::f64::consts::PI);
        let (xa, xb) = (half_turn * a + p, half_turn * b + p);
        let vote = vote_at(a, half_turn);
        let monty = displaced_vote_location(&vote, &xa, &xb, VoteDisplacement::MontyTranspose);
        assert!((monty - b).norm() < 1e-12);
    }

    proptest::proptest! {
        // A fixed seed: every run (and CI) checks the same cases.
        #![proptest_config(proptest::test_runner::Config {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x0007_0735),
            failure_persistence: None,
            ..proptest::test_runner::Config::default()
        })]
        /// Rotating the whole scene (object pose, both sensed locations) by any rotation
        /// leaves the consistent vote location in the model frame unchanged, so the set
        /// of vote-matched hypotheses is unchanged too.
        #[test]
        fn consistent_votes_are_invariant_to_rotating_the_scene(
            scene in proptest::array::uniform3(-180.0f64..180.0),
            pose in proptest::array::uniform3(-180.0f64..180.0),
            a in proptest::array::uniform3(-0.05f64..0.05),
            b in proptest::array::uniform3(-0.05f64..0.05),
        ) {
            let (q, r) = (from_euler_xyz_deg(scene), from_euler_xyz_deg(pose));
            let p = Vec3::new(0.0, 1.5, 0.0);
            let (a, b) = (Vec3::from(a), Vec3::from(b));
            let place = |body_from_model: &Rot3, x: &Vec3| body_from_model * x + p;
            let before = displaced_vote_location(
                &vote_at(a, r), &place(&r, &a), &place(&r, &b), VoteDisplacement::Consistent);
            let qr = q * r;
            let (xa, xb) = (q * place(&r, &a), q * place(&r, &b));
            let after = displaced_vote_location(
                &vote_at(a, qr), &xa, &xb, VoteDisplacement::Consistent);
            proptest::prop_assert!((before - after).norm() < 1e-12);
            proptest::prop_assert!((after - b).norm() < 1e-12);
        }
    }

    #[test]
    fn config_errors_name_the_key() {
        let mut c = VotingConfig {
            min_lms_match: 0,
            ..VotingConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "voting.min_lms_match");
        c.min_lms_match = 2;
        c.lm_to_lm_vote_matrix = Some(vec![vec![1], vec![1]]);
        assert_eq!(
            c.validate_for(2).unwrap_err().key,
            "voting.lm_to_lm_vote_matrix[1][0]"
        );
        assert_eq!(
            c.validate_for(3).unwrap_err().key,
            "voting.lm_to_lm_vote_matrix"
        );
        c.lm_to_lm_vote_matrix = Some(vec![vec![1], vec![0]]);
        assert!(c.validate_for(2).is_ok());
        assert_eq!(VotingConfig::default().senders(1, 3), vec![0, 2]);
        let parsed: VotingConfig =
            serde_json::from_str(r#"{"vote_displacement": "monty_transpose"}"#).unwrap();
        assert_eq!(parsed.vote_displacement, VoteDisplacement::MontyTranspose);
        assert_eq!(parsed.min_lms_match, 2);
    }
}
