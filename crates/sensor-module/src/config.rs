//! The sensor module's configuration (ALGORITHM.md 2.2-2.7), its presets and its range
//! checks.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A feature the sensor module can compute (ALGORITHM.md 2.5). The serialised names are
/// Monty's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureName {
    /// Rows `n`, `d1`, `d2` (morphological).
    PoseVectors,
    /// `|k1 - k2| >= pc1_is_pc2_threshold` (morphological).
    PoseFullyDefined,
    /// Whether the centre pixel is on the object (morphological; always sent).
    OnObject,
    /// Fraction of the patch on the object mask.
    ObjectCoverage,
    /// Minimum on-mask depth.
    MinDepth,
    /// Mean on-mask depth.
    MeanDepth,
    /// RGBA of the centre pixel.
    Rgba,
    /// HSV of the centre pixel.
    Hsv,
    /// `(k1, k2)`, sent only when both fits are valid.
    PrincipalCurvatures,
    /// `sign(k) ln(1 + |k|)` per component.
    PrincipalCurvaturesLog,
    /// `k1 k2`, sent only when both fits are valid.
    GaussianCurvature,
    /// `(k1 + k2) / 2`, sent only when both fits are valid.
    MeanCurvature,
    /// Scaled and clipped Gaussian curvature, sent only when both fits are valid.
    GaussianCurvatureSc,
    /// Scaled and clipped mean curvature, sent only when both fits are valid.
    MeanCurvatureSc,
}

impl FeatureName {
    /// The name as Monty's configs spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            FeatureName::PoseVectors => "pose_vectors",
            FeatureName::PoseFullyDefined => "pose_fully_defined",
            FeatureName::OnObject => "on_object",
            FeatureName::ObjectCoverage => "object_coverage",
            FeatureName::MinDepth => "min_depth",
            FeatureName::MeanDepth => "mean_depth",
            FeatureName::Rgba => "rgba",
            FeatureName::Hsv => "hsv",
            FeatureName::PrincipalCurvatures => "principal_curvatures",
            FeatureName::PrincipalCurvaturesLog => "principal_curvatures_log",
            FeatureName::GaussianCurvature => "gaussian_curvature",
            FeatureName::MeanCurvature => "mean_curvature",
            FeatureName::GaussianCurvatureSc => "gaussian_curvature_sc",
            FeatureName::MeanCurvatureSc => "mean_curvature_sc",
        }
    }
}

/// One entry of `delta_thresholds` (ALGORITHM.md 2.6). The filter tries the entries in
/// list order and stops at the first that fires. Serialised as a one-key map, e.g.
/// `{"distance": 0.01}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DeltaThreshold {
    /// Fires when this many unchanged percepts have passed since the reference.
    NSteps(u32),
    /// Fires when the location moved more than this many metres from the reference.
    Distance(f64),
    /// `(tau_h, tau_s, tau_v)`; hue is compared on the circle.
    Hsv([f64; 3]),
    /// `(tau_0, _, _)` radians; only the normal is compared, with `>=`.
    PoseVectors([f64; 3]),
    /// Per-component threshold on `principal_curvatures_log`.
    PrincipalCurvaturesLog([f64; 2]),
    /// Threshold on the `on_object` value (Monty's configs use 0, which never fires).
    OnObject(f64),
}

impl DeltaThreshold {
    /// The config key.
    pub fn key(&self) -> &'static str {
        match self {
            DeltaThreshold::NSteps(_) => "n_steps",
            DeltaThreshold::Distance(_) => "distance",
            DeltaThreshold::Hsv(_) => "hsv",
            DeltaThreshold::PoseVectors(_) => "pose_vectors",
            DeltaThreshold::PrincipalCurvaturesLog(_) => "principal_curvatures_log",
            DeltaThreshold::OnObject(_) => "on_object",
        }
    }

    /// The feature this threshold reads, if it reads one that must be configured.
    fn feature(&self) -> Option<FeatureName> {
        match self {
            DeltaThreshold::Hsv(_) => Some(FeatureName::Hsv),
            DeltaThreshold::PoseVectors(_) => Some(FeatureName::PoseVectors),
            DeltaThreshold::PrincipalCurvaturesLog(_) => Some(FeatureName::PrincipalCurvaturesLog),
            DeltaThreshold::NSteps(_)
            | DeltaThreshold::Distance(_)
            | DeltaThreshold::OnObject(_) => None,
        }
    }

    fn values(&self) -> Vec<f64> {
        match *self {
            DeltaThreshold::NSteps(n) => vec![f64::from(n)],
            DeltaThreshold::Distance(x) | DeltaThreshold::OnObject(x) => vec![x],
            DeltaThreshold::Hsv(v) | DeltaThreshold::PoseVectors(v) => v.to_vec(),
            DeltaThreshold::PrincipalCurvaturesLog(v) => v.to_vec(),
        }
    }
}

/// The noise model of ALGORITHM.md 2.7. Each term is off when `None`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseParams {
    /// Standard deviation of the isotropic Gaussian location noise, metres.
    pub location_sigma_m: Option<f64>,
    /// Standard deviation of each of the three Euler angles of the rotation applied to
    /// all pose vectors, degrees.
    pub pose_vectors_sigma_deg: Option<f64>,
    /// Standard deviation of the Gaussian added to each of h, s and v.
    pub hsv_sigma: Option<f64>,
    /// Standard deviation of the Gaussian added to each log-curvature.
    pub principal_curvatures_log_sigma: Option<f64>,
    /// Probability of flipping `pose_fully_defined`.
    pub pose_fully_defined_flip_prob: Option<f64>,
}

impl NoiseParams {
    /// The paper's noise table (ALGORITHM.md 2.7): location 2 mm, pose vectors 2 deg,
    /// HSV 0.1, log-curvature 0.1, flip probability 0.01.
    pub fn paper() -> Self {
        Self {
            location_sigma_m: Some(0.002),
            pose_vectors_sigma_deg: Some(2.0),
            hsv_sigma: Some(0.1),
            principal_curvatures_log_sigma: Some(0.1),
            pose_fully_defined_flip_prob: Some(0.01),
        }
    }

    /// True when no term is configured.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }
}

/// The configuration of one sensor module (Monty's `CameraSM` plus the depth transforms of
/// ALGORITHM.md 2.1-2.2). `Default` is the distant-agent pretraining module
/// ([`SensorModuleConfig::training_distant`]): no noise, no filter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorModuleConfig {
    /// The features to compute and send, in config order. Must contain `pose_vectors`
    /// and `pose_fully_defined` (the CMP checks of ALGORITHM.md section 1 need them).
    pub features: Vec<FeatureName>,
    /// `pose_fully_defined = |k1 - k2| >= pc1_is_pc2_threshold`, 1/m (ALGORITHM.md 2.4).
    pub pc1_is_pc2_threshold: f64,
    /// The normal uses pixels within `width / normal_neighbor_patch_frac` of the centre
    /// (ALGORITHM.md 2.3).
    pub normal_neighbor_patch_frac: f64,
    /// The curvature weights have `sigma = width / curvature_neighbor_patch_frac` pixels
    /// (ALGORITHM.md 2.4).
    pub curvature_neighbor_patch_frac: f64,
    /// A surface-agent patch: depth clipped at `clip_value_m`, and features extracted
    /// whenever any pixel is on the object (ALGORITHM.md 2.2).
    pub is_surface_sm: bool,
    /// The surface agent's depth clip, metres (used only when `is_surface_sm`).
    pub clip_value_m: f64,
    /// The feature-change filter (ALGORITHM.md 2.6); `None` lets every percept through.
    pub delta_thresholds: Option<Vec<DeltaThreshold>>,
    /// The noise model (ALGORITHM.md 2.7).
    pub noise_params: NoiseParams,
    /// The paper's "new colour" condition: processed percepts get `hsv = (0.667, 1, 1)`.
    pub new_colour: bool,
}

impl Default for SensorModuleConfig {
    fn default() -> Self {
        Self::training_distant()
    }
}

/// The features of the paper's distant-agent evaluation ([tbs] `get_eval_patch_config`).
const PAPER_EVAL_DISTANT_FEATURES: [FeatureName; 5] = [
    FeatureName::PoseVectors,
    FeatureName::PoseFullyDefined,
    FeatureName::OnObject,
    FeatureName::PrincipalCurvaturesLog,
    FeatureName::Hsv,
];

/// The features of `camera_dist.yaml` (pretraining).
const TRAINING_DISTANT_FEATURES: [FeatureName; 12] = [
    FeatureName::PoseVectors,
    FeatureName::PoseFullyDefined,
    FeatureName::OnObject,
    FeatureName::ObjectCoverage,
    FeatureName::Rgba,
    FeatureName::Hsv,
    FeatureName::PrincipalCurvatures,
    FeatureName::PrincipalCurvaturesLog,
    FeatureName::GaussianCurvature,
    FeatureName::MeanCurvature,
    FeatureName::GaussianCurvatureSc,
    FeatureName::MeanCurvatureSc,
];

/// The features the surface variants add (surface policy inputs, ALGORITHM.md 2.5).
const SURFACE_EXTRA_FEATURES: [FeatureName; 4] = [
    FeatureName::ObjectCoverage,
    FeatureName::MinDepth,
    FeatureName::MeanDepth,
    FeatureName::PrincipalCurvatures,
];

impl SensorModuleConfig {
    /// The paper's evaluation patch for the distant agent with the Noise condition:
    /// pose_vectors, pose_fully_defined, on_object, principal_curvatures_log, hsv; filter
    /// `{on_object: 0, distance: 0.01}`; the noise of ALGORITHM.md 2.7. Use
    /// [`Self::without_noise`] for the noise-free conditions.
    pub fn paper_eval_distant() -> Self {
        Self {
            features: PAPER_EVAL_DISTANT_FEATURES.to_vec(),
            delta_thresholds: Some(paper_delta_thresholds()),
            noise_params: NoiseParams::paper(),
            ..Self::training_distant()
        }
    }

    /// The paper's evaluation patch for the surface agent: the distant features plus
    /// object_coverage, min_depth, mean_depth, principal_curvatures; depth clipped at
    /// 5 cm; same filter and noise as [`Self::paper_eval_distant`].
    pub fn paper_eval_surface() -> Self {
        let mut features = PAPER_EVAL_DISTANT_FEATURES.to_vec();
        features.extend(SURFACE_EXTRA_FEATURES);
        Self {
            features,
            is_surface_sm: true,
            ..Self::paper_eval_distant()
        }
    }

    /// Distant-agent pretraining (`camera_dist.yaml`): every curvature feature, rgba,
    /// hsv, object_coverage; no noise, no filter.
    pub fn training_distant() -> Self {
        Self {
            features: TRAINING_DISTANT_FEATURES.to_vec(),
            pc1_is_pc2_threshold: 10.0,
            normal_neighbor_patch_frac: 3.2,
            curvature_neighbor_patch_frac: 2.13,
            is_surface_sm: false,
            clip_value_m: 0.05,
            delta_thresholds: None,
            noise_params: NoiseParams::default(),
            new_colour: false,
        }
    }

    /// Surface-agent pretraining (`camera_surf_rgba.yaml`): the distant training features
    /// plus min_depth and mean_depth; depth clipped at 5 cm; no noise, no filter.
    pub fn training_surface() -> Self {
        let mut features = TRAINING_DISTANT_FEATURES.to_vec();
        features.extend([FeatureName::MinDepth, FeatureName::MeanDepth]);
        Self {
            features,
            is_surface_sm: true,
            ..Self::training_distant()
        }
    }

    /// This config with every noise term off.
    pub fn without_noise(self) -> Self {
        Self {
            noise_params: NoiseParams::default(),
            ..self
        }
    }

    /// This config with the paper's "new colour" override on.
    pub fn with_new_colour(self) -> Self {
        Self {
            new_colour: true,
            ..self
        }
    }

    /// Whether `feature` is configured.
    pub fn has(&self, feature: FeatureName) -> bool {
        self.features.contains(&feature)
    }

    /// Checks every number against its range and the cross-field rules. The error names
    /// the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_features()?;
        self.validate_extraction()?;
        self.validate_filter()?;
        self.validate_noise()
    }

    /// `features`: no feature twice, the pose features present, and `new_colour` only
    /// with `hsv`.
    fn validate_features(&self) -> Result<(), ConfigError> {
        for (i, feature) in self.features.iter().enumerate() {
            if self.features[..i].contains(feature) {
                return Err(ConfigError::Invalid {
                    key: "features".into(),
                    reason: format!("'{}' is listed twice", feature.as_str()),
                });
            }
        }
        for required in [FeatureName::PoseVectors, FeatureName::PoseFullyDefined] {
            if !self.has(required) {
                return Err(ConfigError::Invalid {
                    key: "features".into(),
                    reason: format!("must contain '{}'", required.as_str()),
                });
            }
        }
        if self.new_colour && !self.has(FeatureName::Hsv) {
            return Err(ConfigError::Invalid {
                key: "new_colour".into(),
                reason: "needs 'hsv' in `features`".into(),
            });
        }
        Ok(())
    }

    /// The feature extraction's parameters (2.3, 2.4) and the depth clip.
    fn validate_extraction(&self) -> Result<(), ConfigError> {
        check_range(
            "pc1_is_pc2_threshold",
            self.pc1_is_pc2_threshold,
            0.0,
            f64::MAX,
        )?;
        check_positive(
            "normal_neighbor_patch_frac",
            self.normal_neighbor_patch_frac,
        )?;
        check_positive(
            "curvature_neighbor_patch_frac",
            self.curvature_neighbor_patch_frac,
        )?;
        check_positive("clip_value_m", self.clip_value_m)
    }

    /// The feature-change filter (2.6): non-negative thresholds, each on a configured
    /// feature.
    fn validate_filter(&self) -> Result<(), ConfigError> {
        for (i, threshold) in self.delta_thresholds.iter().flatten().enumerate() {
            let key = format!("delta_thresholds[{i}].{}", threshold.key());
            for value in threshold.values() {
                check_range(&key, value, 0.0, f64::MAX)?;
            }
            if let Some(feature) = threshold.feature() {
                if !self.has(feature) {
                    return Err(ConfigError::Invalid {
                        key,
                        reason: format!("feature '{}' is not in `features`", feature.as_str()),
                    });
                }
            }
        }
        Ok(())
    }

    /// The noise (2.7): non-negative sigmas, a flip probability in [0, 1].
    fn validate_noise(&self) -> Result<(), ConfigError> {
        let noise = &self.noise_params;
        let sigmas = [
            ("noise_params.location_sigma_m", noise.location_sigma_m),
            (
                "noise_params.pose_vectors_sigma_deg",
                noise.pose_vectors_sigma_deg,
            ),
            ("noise_params.hsv_sigma", noise.hsv_sigma),
            (
                "noise_params.principal_curvatures_log_sigma",
                noise.principal_curvatures_log_sigma,
            ),
        ];
        for (key, sigma) in sigmas {
            if let Some(sigma) = sigma {
                check_range(key, sigma, 0.0, f64::MAX)?;
            }
        }
        if let Some(p) = noise.pose_fully_defined_flip_prob {
            check_range("noise_params.pose_fully_defined_flip_prob", p, 0.0, 1.0)?;
        }
        Ok(())
    }
}

/// The paper's (and HEAD's noisy) filter: `{on_object: 0, distance: 0.01}`
/// (ALGORITHM.md 2.6).
pub fn paper_delta_thresholds() -> Vec<DeltaThreshold> {
    vec![
        DeltaThreshold::OnObject(0.0),
        DeltaThreshold::Distance(0.01),
    ]
}

/// HEAD's noise-free base filter (`camera_dist_delta.yaml`, ALGORITHM.md 2.6).
pub fn head_base_delta_thresholds() -> Vec<DeltaThreshold> {
    use std::f64::consts::{FRAC_PI_4, TAU};
    vec![
        DeltaThreshold::OnObject(0.0),
        DeltaThreshold::NSteps(20),
        DeltaThreshold::Hsv([0.1, 0.1, 0.1]),
        DeltaThreshold::PoseVectors([FRAC_PI_4, TAU, TAU]),
        DeltaThreshold::PrincipalCurvaturesLog([2.0, 2.0]),
        DeltaThreshold::Distance(0.01),
    ]
}

/// A configuration value a user must fix.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// A number outside its documented range (or not finite).
    #[error("sensor-module config: {key} = {value} is out of range (expected {expected})")]
    OutOfRange {
        /// The key path, e.g. `noise_params.hsv_sigma`.
        key: String,
        /// The value found.
        value: f64,
        /// The accepted range.
        expected: String,
    },
    /// A rule between fields is broken.
    #[error("sensor-module config: {key}: {reason}")]
    Invalid {
        /// The key path.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

fn check_range(key: &str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
    if value.is_finite() && (min..=max).contains(&value) {
        return Ok(());
    }
    let expected = if max == f64::MAX {
        format!(">= {min}, finite")
    } else {
        format!("[{min}, {max}]")
    };
    Err(ConfigError::OutOfRange {
        key: key.into(),
        value,
        expected,
    })
}

fn check_positive(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        return Ok(());
    }
    Err(ConfigError::OutOfRange {
        key: key.into(),
        value,
        expected: "> 0, finite".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate() {
        for config in [
            SensorModuleConfig::default(),
            SensorModuleConfig::paper_eval_distant(),
            SensorModuleConfig::paper_eval_distant().without_noise(),
            SensorModuleConfig::paper_eval_distant().with_new_colour(),
            SensorModuleConfig::paper_eval_surface(),
            SensorModuleConfig::training_distant(),
            SensorModuleConfig::training_surface(),
            SensorModuleConfig {
                delta_thresholds: Some(head_base_delta_thresholds()),
                ..SensorModuleConfig::paper_eval_distant()
            },
        ] {
            assert_eq!(config.validate(), Ok(()), "{config:?}");
        }
    }

    fn check_rejected(config: SensorModuleConfig, key: &str) {
        match config.validate() {
            Err(ConfigError::OutOfRange { key: k, .. })
            | Err(ConfigError::Invalid { key: k, .. }) => {
                assert_eq!(k, key)
            }
            Ok(()) => panic!("accepted a config with a bad {key}"),
        }
    }

    #[test]
    fn validate_names_the_bad_key() {
        let base = SensorModuleConfig::paper_eval_distant;
        check_rejected(
            SensorModuleConfig {
                pc1_is_pc2_threshold: -1.0,
                ..base()
            },
            "pc1_is_pc2_threshold",
        );
        check_rejected(
            SensorModuleConfig {
                normal_neighbor_patch_frac: 0.0,
                ..base()
            },
            "normal_neighbor_patch_frac",
        );
        check_rejected(
            SensorModuleConfig {
                curvature_neighbor_patch_frac: f64::NAN,
                ..base()
            },
            "curvature_neighbor_patch_frac",
        );
        check_rejected(
            SensorModuleConfig {
                clip_value_m: -0.05,
                ..base()
            },
            "clip_value_m",
        );
        check_rejected(
            SensorModuleConfig {
                delta_thresholds: Some(vec![
                    DeltaThreshold::OnObject(0.0),
                    DeltaThreshold::Distance(-0.01),
                ]),
                ..base()
            },
            "delta_thresholds[1].distance",
        );
        check_rejected(
            SensorModuleConfig {
                delta_thresholds: Some(vec![DeltaThreshold::PrincipalCurvaturesLog([2.0, 2.0])]),
                features: vec![FeatureName::PoseVectors, FeatureName::PoseFullyDefined],
                ..base()
            },
            "delta_thresholds[0].principal_curvatures_log",
        );
        let mut noisy = base();
        noisy.noise_params.pose_fully_defined_flip_prob = Some(1.5);
        check_rejected(noisy, "noise_params.pose_fully_defined_flip_prob");
        let mut noisy = base();
        noisy.noise_params.hsv_sigma = Some(f64::INFINITY);
        check_rejected(noisy, "noise_params.hsv_sigma");
        check_rejected(
            SensorModuleConfig {
                features: vec![FeatureName::PoseVectors],
                ..base()
            },
            "features",
        );
        let mut twice = base();
        twice.features.push(FeatureName::Hsv);
        check_rejected(twice, "features");
        check_rejected(
            SensorModuleConfig {
                features: vec![FeatureName::PoseVectors, FeatureName::PoseFullyDefined],
                delta_thresholds: None,
                new_colour: true,
                ..base()
            },
            "new_colour",
        );
    }

    #[test]
    fn config_round_trips_and_rejects_unknown_keys() {
        let config = SensorModuleConfig::paper_eval_surface();
        let json = serde_json::to_string(&config).unwrap();
        assert!(
            json.contains(r#""delta_thresholds":[{"on_object":0.0},{"distance":0.01}]"#),
            "{json}"
        );
        let back: SensorModuleConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, config);
        let partial: SensorModuleConfig =
            serde_json::from_str(r#"{"is_surface_sm": true}"#).unwrap();
        assert_eq!(partial.pc1_is_pc2_threshold, 10.0);
        assert!(serde_json::from_str::<SensorModuleConfig>(r#"{"pc1_is_pc2": 3}"#).is_err());
        assert!(serde_json::from_str::<NoiseParams>(r#"{"location": 0.002}"#).is_err());
    }
}
