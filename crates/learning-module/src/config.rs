//! Every number the learner and the evidence LM use, with the ALGORITHM.md value as the
//! default (paper configs where the paper and Monty HEAD differ, ALGORITHM.md "How to read
//! it" point 1).
//!
//! Units follow Monty's config keys so that a stream header's `config` reads directly:
//! lengths in metres, angle thresholds (`pose_vectors`, `pose_similarity_threshold`) in
//! radians.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A configuration value outside its valid range, naming the key a user can fix.
#[derive(Debug, Error, PartialEq)]
#[error("config key '{key}' = {value} is invalid: expected {expected}")]
pub struct ConfigError {
    /// Dotted key path, e.g. `lm.max_nneighbors`.
    pub key: String,
    /// The offending value, formatted.
    pub value: String,
    /// The valid range.
    pub expected: &'static str,
}

fn check(
    ok: bool,
    key: &str,
    value: impl std::fmt::Debug,
    expected: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError {
            key: key.to_owned(),
            value: format!("{value:?}"),
            expected,
        })
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    check(v.is_finite() && v > 0.0, key, v, "a finite number > 0")
}

fn non_negative(key: &str, v: f64) -> Result<(), ConfigError> {
    check(v.is_finite() && v >= 0.0, key, v, "a finite number >= 0")
}

/// De-duplication thresholds of one input channel (ALGORITHM.md 3.4,
/// `graph_delta_thresholds`). A criterion counts only when its key is present.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphDeltaThresholds {
    /// Points closer than this (strict) to an accepted point may be redundant, metres.
    pub distance: f64,
    /// `[normal angle, unused, unused]`, radians; only the normal is compared.
    /// Absent means `[pi/2, 2 pi, 2 pi]` (3.4).
    #[serde(default)]
    pub pose_vectors: Option<[f64; 3]>,
    /// `[hue, 1, 1]`: circular hue difference; s and v are ignored (Monty asserts 1).
    #[serde(default)]
    pub hsv: Option<[f64; 3]>,
    /// Per-component absolute difference of the log curvatures.
    #[serde(default)]
    pub principal_curvatures_log: Option<[f64; 2]>,
}

impl GraphDeltaThresholds {
    /// The paper's distant-agent pretraining thresholds (ALGORITHM.md 3.1):
    /// 1 mm, normal pi/8, hue 0.1, log curvature [1, 1].
    pub fn distant_agent() -> Self {
        Self {
            distance: 0.001,
            pose_vectors: Some([
                std::f64::consts::PI / 8.0,
                std::f64::consts::TAU,
                std::f64::consts::TAU,
            ]),
            hsv: Some([0.1, 1.0, 1.0]),
            principal_curvatures_log: Some([1.0, 1.0]),
        }
    }

    /// The surface-agent thresholds of the benchmark models (ALGORITHM.md 3.1): as
    /// [`Self::distant_agent`] with a 1 cm distance.
    pub fn surface_agent() -> Self {
        Self {
            distance: 0.01,
            ..Self::distant_agent()
        }
    }

    /// The normal threshold in effect: `pose_vectors[0]`, or pi/2 when absent (3.4).
    pub fn normal_threshold_rad(&self) -> f64 {
        self.pose_vectors
            .map_or(std::f64::consts::FRAC_PI_2, |p| p[0])
    }

    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        non_negative(&format!("{key}.distance"), self.distance)?;
        if let Some(p) = self.pose_vectors {
            non_negative(&format!("{key}.pose_vectors[0]"), p[0])?;
        }
        if let Some(h) = self.hsv {
            non_negative(&format!("{key}.hsv[0]"), h[0])?;
            // ALGORITHM.md 3.4: Monty asserts hsv[1:] == 1.
            check(
                h[1] == 1.0 && h[2] == 1.0,
                &format!("{key}.hsv"),
                h,
                "[hue, 1, 1]",
            )?;
        }
        if let Some(c) = self.principal_curvatures_log {
            for (i, v) in c.iter().enumerate() {
                non_negative(&format!("{key}.principal_curvatures_log[{i}]"), *v)?;
            }
        }
        Ok(())
    }
}

impl Default for GraphDeltaThresholds {
    fn default() -> Self {
        Self::distant_agent()
    }
}

/// Configuration of the supervised learner (ALGORITHM.md section 3).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// De-duplication thresholds (3.4).
    pub graph_delta_thresholds: GraphDeltaThresholds,
    /// Optional cap on the points of one model. ALGORITHM.md 3.7: Monty's benchmark
    /// models have no cap (issue 4 says 2000), so the default is `None`. When set, points
    /// beyond the cap are not accepted: old points are never removed (3.5). Monty's and
    /// the specification's `max_nodes_per_graph`; `max_nodes` is read too.
    #[serde(alias = "max_nodes")]
    pub max_nodes_per_graph: Option<usize>,
}

impl LearnerConfig {
    /// Checks every value, naming the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.graph_delta_thresholds
            .validate("learning.graph_delta_thresholds")?;
        if let Some(n) = self.max_nodes_per_graph {
            check(
                n > 0,
                "learning.max_nodes_per_graph",
                n,
                "null or an integer > 0",
            )?;
        }
        Ok(())
    }
}

/// Feature tolerances (ALGORITHM.md 4.3 step 5): the features used for matching.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tolerances {
    /// `[h, s, v]`; hue is compared circularly.
    #[serde(default)]
    pub hsv: Option<[f64; 3]>,
    /// `[pcl_1, pcl_2]`.
    #[serde(default)]
    pub principal_curvatures_log: Option<[f64; 2]>,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            hsv: Some([0.1, 0.2, 0.2]),
            principal_curvatures_log: Some([1.0, 1.0]),
        }
    }
}

/// Feature weights (ALGORITHM.md 4.3 steps 4 and 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeatureWeights {
    /// `[h, s, v]`. Paper configs: `[1, 0.5, 0.5]`; Monty HEAD benchmarks `[2, 0.5, 0.5]`.
    pub hsv: [f64; 3],
    /// `[normal, d1, d2]`; d2 is never compared.
    pub pose_vectors: [f64; 3],
    /// `[pcl_1, pcl_2]`.
    pub principal_curvatures_log: [f64; 2],
}

impl Default for FeatureWeights {
    fn default() -> Self {
        Self {
            hsv: [1.0, 0.5, 0.5],
            pose_vectors: [1.0, 1.0, 1.0],
            principal_curvatures_log: [1.0, 1.0],
        }
    }
}

/// Which hypotheses the evidence update tests (ALGORITHM.md 4.3 step 1,
/// `evidence_threshold_config`). In JSON: `"all"`, `"80%"` (any `"P%"`),
/// `"x_percent_threshold"`, `"mean"`, `"median"` or a number.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ThresholdRepr", into = "ThresholdRepr")]
pub enum EvidenceThreshold {
    /// Every hypothesis (Monty HEAD, required by burst sampling).
    All,
    /// `e_max - e_max * P / 100` with `e_max` the previous global MLH evidence (paper: 80).
    Percent(f64),
    /// `e_max * (1 - x_percent_threshold / 100)`.
    XPercentThreshold,
    /// The mean evidence of the object's hypotheses.
    Mean,
    /// The median evidence of the object's hypotheses.
    Median,
    /// A fixed value.
    Value(f64),
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum ThresholdRepr {
    Number(f64),
    Text(String),
}

impl TryFrom<ThresholdRepr> for EvidenceThreshold {
    type Error = String;
    fn try_from(r: ThresholdRepr) -> Result<Self, String> {
        match r {
            ThresholdRepr::Number(v) => Ok(Self::Value(v)),
            ThresholdRepr::Text(s) => match s.as_str() {
                "all" => Ok(Self::All),
                "x_percent_threshold" => Ok(Self::XPercentThreshold),
                "mean" => Ok(Self::Mean),
                "median" => Ok(Self::Median),
                other => other
                    .strip_suffix('%')
                    .and_then(|p| p.trim().parse::<f64>().ok())
                    .map(Self::Percent)
                    .ok_or_else(|| {
                        format!("unknown evidence_threshold_config '{other}' (expected all, P%, x_percent_threshold, mean, median or a number)")
                    }),
            },
        }
    }
}

impl From<EvidenceThreshold> for ThresholdRepr {
    fn from(t: EvidenceThreshold) -> Self {
        match t {
            EvidenceThreshold::All => Self::Text("all".into()),
            EvidenceThreshold::Percent(p) => Self::Text(format!("{p}%")),
            EvidenceThreshold::XPercentThreshold => Self::Text("x_percent_threshold".into()),
            EvidenceThreshold::Mean => Self::Text("mean".into()),
            EvidenceThreshold::Median => Self::Text("median".into()),
            EvidenceThreshold::Value(v) => Self::Number(v),
        }
    }
}

/// Which hypotheses updater runs (ALGORITHM.md 4.1, 4.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HypothesesUpdater {
    /// The paper's updater: every stored point times every candidate frame, once (4.1).
    Default,
    /// Monty HEAD's `BurstSamplingHypothesesUpdater` (4.6): sampling bursts and
    /// slope-based deletion. Requires `evidence_threshold_config = "all"`.
    BurstSampling,
}

/// Parameters of burst sampling (ALGORITHM.md 4.6; Monty's class defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BurstConfig {
    /// Fraction of the stored points (times frames) sampled per burst step.
    pub sampling_multiplier: f64,
    /// Hypotheses whose slope falls below this (and are old enough) are deleted.
    pub deletion_trigger_slope: f64,
    /// Steps of one burst.
    pub sampling_burst_duration: usize,
    /// A burst starts when the best slope anywhere is at most this.
    pub burst_trigger_slope: f64,
    /// Evidence values kept per hypothesis for its slope.
    pub window_size: usize,
    /// Hypotheses younger than this are never deleted.
    pub min_age: usize,
}

impl Default for BurstConfig {
    fn default() -> Self {
        Self {
            sampling_multiplier: 0.4,
            deletion_trigger_slope: 0.5,
            sampling_burst_duration: 5,
            burst_trigger_slope: 1.0,
            window_size: 10,
            min_age: 5,
        }
    }
}

/// Episode end conditions (ALGORITHM.md 4.4 "Episode end").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TerminalConfig {
    /// Terminal checks start once more than this many processed steps were taken.
    pub min_eval_steps: usize,
    /// Time out after this many processed steps.
    pub max_eval_steps: usize,
    /// Time out after this many env steps (the replay counts them; paper 10000, HEAD 6000).
    pub max_total_steps: usize,
}

impl Default for TerminalConfig {
    fn default() -> Self {
        Self {
            min_eval_steps: 20,
            max_eval_steps: 500,
            max_total_steps: 10_000,
        }
    }
}

/// Configuration of the evidence LM (ALGORITHM.md section 4 table). Defaults are the
/// paper configs' values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LmConfig {
    /// k of the nearest-neighbour query (4.3 step 3).
    pub max_nneighbors: usize,
    /// Neighbours with a custom distance `< max_match_distance` are in radius, metres.
    pub max_match_distance: f64,
    /// Feature tolerances (4.3 step 5).
    pub tolerances: Tolerances,
    /// Feature and pose weights (4.3 steps 4, 5).
    pub feature_weights: FeatureWeights,
    /// Multiplier of the feature evidence (4.1, 4.3).
    pub feature_evidence_increment: f64,
    /// Which hypotheses are tested each step (paper: "80%").
    pub evidence_threshold_config: EvidenceThreshold,
    /// The x of possible matches and possible poses (4.4): 20 percent.
    pub x_percent_threshold: f64,
    /// Possible poses are computed only for objects above this evidence (4.4).
    pub object_evidence_threshold: f64,
    /// Consecutive stable checks needed to declare symmetry (4.5, theta_sym).
    pub required_symmetry_evidence: usize,
    /// Possible-pose locations must lie within this of their mean, metres (4.4).
    pub path_similarity_threshold: f64,
    /// Possible rotations must lie within this of the MLH rotation, radians (4.4).
    pub pose_similarity_threshold: f64,
    /// Candidate frames when the pose is not fully defined (4.1).
    pub umbilical_num_poses: usize,
    /// Weight of the previous evidence (4.3 step 7).
    pub past_weight: f64,
    /// Weight of this step's evidence (4.3 step 7).
    pub present_weight: f64,
    /// Minimum scaled evidence of a hypothesis sent in a vote (5.1).
    pub vote_evidence_threshold: f64,
    /// Weight of a received vote (5.3).
    pub vote_weight: f64,
    /// Episode end conditions.
    pub terminal: TerminalConfig,
    /// The hypotheses updater (paper: `default`; HEAD benchmarks: `burst_sampling`);
    /// Monty's `hypotheses_updater_class`, the specification's `hypotheses_updater`;
    /// `updater` is read too.
    #[serde(alias = "updater")]
    pub hypotheses_updater: HypothesesUpdater,
    /// Burst-sampling parameters (used with `hypotheses_updater = "burst_sampling"`).
    pub burst: BurstConfig,
}

impl Default for LmConfig {
    fn default() -> Self {
        Self {
            max_nneighbors: 10,
            max_match_distance: 0.01,
            tolerances: Tolerances::default(),
            feature_weights: FeatureWeights::default(),
            feature_evidence_increment: 1.0,
            evidence_threshold_config: EvidenceThreshold::Percent(80.0),
            x_percent_threshold: 20.0,
            object_evidence_threshold: 1.0,
            required_symmetry_evidence: 5,
            path_similarity_threshold: 0.1,
            pose_similarity_threshold: 0.35,
            umbilical_num_poses: 8,
            past_weight: 1.0,
            present_weight: 1.0,
            vote_evidence_threshold: 0.8,
            vote_weight: 1.0,
            terminal: TerminalConfig::default(),
            hypotheses_updater: HypothesesUpdater::Default,
            burst: BurstConfig::default(),
        }
    }
}

impl LmConfig {
    /// Checks every value, naming the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_matching()?;
        self.check_thresholds()?;
        self.check_evidence_and_votes()?;
        self.check_burst()?;
        self.check_terminal()
    }

    /// Neighbours, distances, tolerances and feature weights (4.3).
    fn check_matching(&self) -> Result<(), ConfigError> {
        check(
            self.max_nneighbors > 0,
            "lm.max_nneighbors",
            self.max_nneighbors,
            "an integer > 0",
        )?;
        positive("lm.max_match_distance", self.max_match_distance)?;
        if let Some(t) = self.tolerances.hsv {
            for (i, v) in t.iter().enumerate() {
                positive(&format!("lm.tolerances.hsv[{i}]"), *v)?;
            }
        }
        if let Some(t) = self.tolerances.principal_curvatures_log {
            for (i, v) in t.iter().enumerate() {
                positive(&format!("lm.tolerances.principal_curvatures_log[{i}]"), *v)?;
            }
        }
        let w = &self.feature_weights;
        for (i, v) in w.hsv.iter().enumerate() {
            non_negative(&format!("lm.feature_weights.hsv[{i}]"), *v)?;
        }
        for (i, v) in w.pose_vectors.iter().enumerate() {
            non_negative(&format!("lm.feature_weights.pose_vectors[{i}]"), *v)?;
        }
        for (i, v) in w.principal_curvatures_log.iter().enumerate() {
            non_negative(
                &format!("lm.feature_weights.principal_curvatures_log[{i}]"),
                *v,
            )?;
        }
        non_negative(
            "lm.feature_evidence_increment",
            self.feature_evidence_increment,
        )?;
        Ok(())
    }

    /// The evidence thresholds, symmetry and pose-similarity settings (4.3 to 4.5).
    fn check_thresholds(&self) -> Result<(), ConfigError> {
        match self.evidence_threshold_config {
            EvidenceThreshold::Percent(p) => check(
                p.is_finite() && (0.0..=100.0).contains(&p),
                "lm.evidence_threshold_config",
                p,
                "a percentage in [0, 100]",
            )?,
            EvidenceThreshold::Value(v) => check(
                v.is_finite(),
                "lm.evidence_threshold_config",
                v,
                "a finite number",
            )?,
            _ => {}
        }
        check(
            self.x_percent_threshold.is_finite()
                && (0.0..=100.0).contains(&self.x_percent_threshold),
            "lm.x_percent_threshold",
            self.x_percent_threshold,
            "a percentage in [0, 100]",
        )?;
        check(
            self.object_evidence_threshold.is_finite(),
            "lm.object_evidence_threshold",
            self.object_evidence_threshold,
            "a finite number",
        )?;
        non_negative(
            "lm.path_similarity_threshold",
            self.path_similarity_threshold,
        )?;
        non_negative(
            "lm.pose_similarity_threshold",
            self.pose_similarity_threshold,
        )?;
        check(
            self.umbilical_num_poses > 0,
            "lm.umbilical_num_poses",
            self.umbilical_num_poses,
            "an integer > 0",
        )?;
        Ok(())
    }

    /// The evidence update's weights and the vote settings (4.3, 5.1 to 5.3).
    fn check_evidence_and_votes(&self) -> Result<(), ConfigError> {
        non_negative("lm.past_weight", self.past_weight)?;
        non_negative("lm.present_weight", self.present_weight)?;
        check(
            self.vote_evidence_threshold.is_finite(),
            "lm.vote_evidence_threshold",
            self.vote_evidence_threshold,
            "a finite number",
        )?;
        non_negative("lm.vote_weight", self.vote_weight)?;
        Ok(())
    }

    /// Burst sampling's own settings, when it is the updater (4.6).
    fn check_burst(&self) -> Result<(), ConfigError> {
        if self.hypotheses_updater == HypothesesUpdater::BurstSampling {
            // ALGORITHM.md 4.6: burst sampling requires "all".
            check(
                self.evidence_threshold_config == EvidenceThreshold::All,
                "lm.evidence_threshold_config",
                self.evidence_threshold_config,
                "\"all\" with hypotheses_updater = burst_sampling",
            )?;
            let b = &self.burst;
            check(
                b.sampling_multiplier.is_finite() && b.sampling_multiplier > 0.0,
                "lm.burst.sampling_multiplier",
                b.sampling_multiplier,
                "a finite number > 0",
            )?;
            check(
                b.deletion_trigger_slope.is_finite(),
                "lm.burst.deletion_trigger_slope",
                b.deletion_trigger_slope,
                "a finite number",
            )?;
            check(
                b.burst_trigger_slope.is_finite(),
                "lm.burst.burst_trigger_slope",
                b.burst_trigger_slope,
                "a finite number",
            )?;
            check(
                b.window_size >= 2,
                "lm.burst.window_size",
                b.window_size,
                "an integer >= 2",
            )?;
        }
        Ok(())
    }

    /// The episode's step limits (4.4).
    fn check_terminal(&self) -> Result<(), ConfigError> {
        let t = &self.terminal;
        check(
            t.max_eval_steps > t.min_eval_steps,
            "lm.terminal.max_eval_steps",
            t.max_eval_steps,
            "an integer > terminal.min_eval_steps",
        )?;
        check(
            t.max_total_steps > 0,
            "lm.terminal.max_total_steps",
            t.max_total_steps,
            "an integer > 0",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let lm = LmConfig::default();
        lm.validate().unwrap();
        LearnerConfig::default().validate().unwrap();
        let json = serde_json::to_string(&lm).unwrap();
        assert!(
            json.contains("\"evidence_threshold_config\":\"80%\""),
            "{json}"
        );
        let back: LmConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, lm);
    }

    #[test]
    fn threshold_parses_every_form() {
        let cases = [
            ("\"all\"", EvidenceThreshold::All),
            ("\"80%\"", EvidenceThreshold::Percent(80.0)),
            (
                "\"x_percent_threshold\"",
                EvidenceThreshold::XPercentThreshold,
            ),
            ("\"median\"", EvidenceThreshold::Median),
            ("0.5", EvidenceThreshold::Value(0.5)),
        ];
        for (json, expected) in cases {
            assert_eq!(
                serde_json::from_str::<EvidenceThreshold>(json).unwrap(),
                expected,
                "{json}"
            );
        }
        assert!(serde_json::from_str::<EvidenceThreshold>("\"most\"").is_err());
    }

    #[test]
    fn unknown_keys_are_rejected_and_bad_values_named() {
        assert!(serde_json::from_str::<LmConfig>(r#"{"max_neighbours": 3}"#).is_err());
        let cfg: LmConfig = serde_json::from_str(r#"{"max_match_distance": -1.0}"#).unwrap();
        let err = cfg.validate().unwrap_err();
        assert_eq!(err.key, "lm.max_match_distance");
        let learner = LearnerConfig {
            graph_delta_thresholds: GraphDeltaThresholds {
                hsv: Some([0.1, 0.5, 1.0]),
                ..Default::default()
            },
            max_nodes_per_graph: None,
        };
        assert_eq!(
            learner.validate().unwrap_err().key,
            "learning.graph_delta_thresholds.hsv"
        );
    }
}
