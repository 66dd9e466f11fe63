//! The motor system: policies that turn percepts, proprioception and goal states into
//! CMP Actions (ALGORITHM.md section 7).
//!
//! - [`policy`]: [`policy::MotorPolicy`], the one interface of the policies that run
//!   between jumps, with their input and decision;
//! - [`positioning`]: the episode-start `GetGoodView` procedure of the distant agent (7.3);
//! - [`distant`]: the distant agent's inference policy (7.4: the informed 5-degree random
//!   walk of 7.4a, or saccades with the walk as fallback) and the spiral scan (7.5);
//! - [`salience`]: Monty HEAD's salience saccades with inhibition of return (7.4b);
//! - [`surface`]: the surface agent's policy, a move/orient cycle with curvature-informed
//!   headings and revisit avoidance (7.6);
//! - [`jump`]: executing a goal state as an absolute jump, and its undo (7.7).
//!
//! Invariant: pure computation over percepts and agent states; it never touches the
//! renderer (the caller renders what a policy asks for). Every random choice draws from
//! a seeded generator the caller passes in.

pub mod distant;
pub mod jump;
pub mod policy;
pub mod positioning;
pub mod salience;
pub mod surface;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors from the motor system.
#[derive(Debug, Error, PartialEq)]
pub enum MotorError {
    /// Positioning found no on-object pixel to aim at.
    #[error("positioning failed: {0}")]
    Positioning(String),
    /// A goal to look at lies at the sensor itself.
    #[error("cannot look at the goal: {0}")]
    LookAt(String),
    /// A bad configuration value.
    #[error("invalid motor config: {key}: {message}")]
    Config {
        /// The key.
        key: &'static str,
        /// What was expected.
        message: String,
    },
}

/// The distant agent's policy between jumps during inference (ALGORITHM.md 7.4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistantPolicy {
    /// The paper's informed 5-degree random walk (7.4a).
    #[default]
    RandomWalk,
    /// Monty HEAD's salience saccades (7.4b), with the random walk when the view finder
    /// sees no object.
    SalienceSaccades,
}

impl DistantPolicy {
    /// True for the default (serialised configs leave it out).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// Motor-system parameters, named as in ALGORITHM.md section 7 with its values as
/// defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorConfig {
    /// Step of the random walk and the spiral scan, degrees.
    pub rotation_degrees: f64,
    /// Pitch bound of look_up / look_down, degrees.
    pub constraint_degrees: f64,
    /// Surface agent tangential step, metres.
    pub translation_distance: f64,
    /// Distance the surface agent keeps from the surface, metres.
    pub desired_object_distance: f64,
    /// `GOOD_VIEW_PERCENTAGE_DEFAULT`: stop approaching once this fraction of the view
    /// finder is on the object.
    pub good_view_percentage: f64,
    /// `GOOD_VIEW_DISTANCE_DEFAULT`: stop approaching once the nearest point is closer.
    pub good_view_distance: f64,
    /// Approach step of the positioning procedure, metres.
    pub positioning_step: f64,
    /// Orientation attempts of the positioning procedure on the view finder.
    pub max_orientations_view_finder: usize,
    /// Orientation attempts of the positioning procedure on the patch.
    pub max_orientations_patch: usize,
    /// Heading smoothing of the surface agent's random heading.
    pub alpha: f64,
    /// Smoothing of the curvature-following heading.
    pub pc_alpha: f64,
    /// Curvature-guided steps before switching between min and max curvature.
    pub max_pc_bias_steps: usize,
    /// Plain steps required after leaving curvature following.
    pub min_general_steps: usize,
    /// Plain steps between revisit checks.
    pub min_heading_steps: usize,
    /// Coverage below which the surface agent searches for the object.
    pub min_object_coverage: f64,
    /// Salience saccades (7.4b), used by evaluations with
    /// `distant_policy = "salience_saccades"`. Left out of the serialised config while
    /// at its defaults, so cached models keep their keys.
    #[serde(skip_serializing_if = "salience::SalienceConfig::is_default")]
    pub salience: salience::SalienceConfig,
}

impl Default for MotorConfig {
    fn default() -> Self {
        Self {
            rotation_degrees: 5.0,
            constraint_degrees: 90.0,
            translation_distance: 0.004,
            desired_object_distance: 0.025,
            good_view_percentage: 0.5,
            good_view_distance: 0.03,
            positioning_step: 0.01,
            max_orientations_view_finder: 1,
            max_orientations_patch: 3,
            alpha: 0.1,
            pc_alpha: 0.5,
            max_pc_bias_steps: 32,
            min_general_steps: 8,
            min_heading_steps: 12,
            min_object_coverage: 0.1,
            salience: salience::SalienceConfig::default(),
        }
    }
}

/// Checks that every `(key, value)` satisfies `ok`; the error names the first key that
/// does not and says it expected `expected`.
pub(crate) fn require(
    values: &[(&'static str, f64)],
    expected: &str,
    ok: impl Fn(f64) -> bool,
) -> Result<(), MotorError> {
    match values.iter().find(|(_, v)| !ok(*v)) {
        Some(&(key, value)) => Err(MotorError::Config {
            key,
            message: format!("expected {expected}, got {value}"),
        }),
        None => Ok(()),
    }
}

impl MotorConfig {
    /// Checks ranges; the error names the key.
    pub fn validate(&self) -> Result<(), MotorError> {
        let positive = [
            ("rotation_degrees", self.rotation_degrees),
            ("constraint_degrees", self.constraint_degrees),
            ("translation_distance", self.translation_distance),
            ("desired_object_distance", self.desired_object_distance),
            ("good_view_distance", self.good_view_distance),
            ("positioning_step", self.positioning_step),
        ];
        require(&positive, "a positive number", |v| v.is_finite() && v > 0.0)?;
        let unit = [
            ("good_view_percentage", self.good_view_percentage),
            ("alpha", self.alpha),
            ("pc_alpha", self.pc_alpha),
            ("min_object_coverage", self.min_object_coverage),
        ];
        require(&unit, "a value in [0, 1]", |v| (0.0..=1.0).contains(&v))?;
        self.salience.validate()?;
        if self.max_pc_bias_steps == 0 {
            return Err(MotorError::Config {
                key: "max_pc_bias_steps",
                message: "expected at least 1".into(),
            });
        }
        Ok(())
    }
}
