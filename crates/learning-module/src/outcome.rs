//! How an episode is scored (ALGORITHM.md 8.9): one set of performance classes and one
//! rule, used by the evaluation episodes, the stream writer, the replay and the reports,
//! so that one episode gets one class wherever it is written.
//!
//! Per LM: `patch_off_object` if it never received an on-object observation, else by its
//! terminal state: `match` is `correct` or `confused` by the detected object, `no_match`
//! is `no_match`, and a `time_out` is scored by the LM's current MLH object (no evidence
//! threshold; Monty's `get_graph_lm_episode_stats`): `correct_mlh` if it is the target,
//! else `confused_mlh` (also when there is no MLH at all). With several LMs the episode
//! takes the strongest LM class in the order of Monty's `performance_options`, the first
//! LM on ties.

use cmp_messages::geometry::geodesic_angle;
use cmp_messages::Rot3;
use serde::{Deserialize, Serialize};

use crate::lm::{Detection, TerminalState};

/// An episode's or one LM's performance class, weakest first: the derived order is
/// Monty's `performance_options` ranking (`patch_off_object < ... < confused_mlh <
/// correct_mlh < no_match < confused < correct`; the classes an evidence LM never gets,
/// such as `no_label` or an unconverted `time_out`, are left out).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Performance {
    /// The LM never received an on-object observation.
    PatchOffObject,
    /// Time-out; the MLH object is not the target (or there is none).
    ConfusedMlh,
    /// Time-out; the MLH object is the target.
    CorrectMlh,
    /// No object was possible.
    NoMatch,
    /// `match` on another object.
    Confused,
    /// `match` on the target.
    Correct,
}

impl Performance {
    /// One LM's class for an episode showing `target` (the module rule).
    pub fn of(detection: &Detection, target: &str) -> Self {
        if !detection.saw_object {
            return Self::PatchOffObject;
        }
        match detection.terminal_state {
            TerminalState::Match if detection.object.as_deref() == Some(target) => Self::Correct,
            TerminalState::Match => Self::Confused,
            TerminalState::NoMatch => Self::NoMatch,
            TerminalState::TimeOut if detection.mlh_object.as_deref() == Some(target) => {
                Self::CorrectMlh
            }
            TerminalState::TimeOut => Self::ConfusedMlh,
        }
    }

    /// Counts towards "% Correct" (correct + correct_mlh).
    pub fn is_correct(self) -> bool {
        matches!(self, Self::Correct | Self::CorrectMlh)
    }

    /// Counts towards "% Used MLH" (correct_mlh + confused_mlh).
    pub fn used_mlh(self) -> bool {
        matches!(self, Self::CorrectMlh | Self::ConfusedMlh)
    }

    /// The report and stream name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Correct => "correct",
            Self::Confused => "confused",
            Self::CorrectMlh => "correct_mlh",
            Self::ConfusedMlh => "confused_mlh",
            Self::NoMatch => "no_match",
            Self::PatchOffObject => "patch_off_object",
        }
    }
}

/// The object an LM reports for its class: the match for `correct` and `confused`, the
/// MLH object for a time-out, none otherwise.
pub fn reported_object(detection: &Detection, performance: Performance) -> Option<&str> {
    match performance {
        Performance::Correct | Performance::Confused => detection.object.as_deref(),
        Performance::CorrectMlh | Performance::ConfusedMlh => detection.mlh_object.as_deref(),
        Performance::NoMatch | Performance::PatchOffObject => None,
    }
}

/// The pose an LM reports: the detected pose on a match, the MLH pose on a time-out.
pub fn reported_pose(detection: &Detection, performance: Performance) -> Option<Rot3> {
    match performance {
        Performance::Correct | Performance::Confused => detection.body_from_model,
        Performance::CorrectMlh | Performance::ConfusedMlh => detection.mlh_body_from_model,
        Performance::NoMatch | Performance::PatchOffObject => None,
    }
}

/// One LM's rotation error (8.9), radians: for `correct` the smallest angle to the
/// reported symmetric poses or the detected pose, for `correct_mlh` the MLH pose's;
/// none otherwise.
pub fn rotation_error(
    detection: &Detection,
    performance: Performance,
    true_body_from_model: &Rot3,
) -> Option<f64> {
    match performance {
        Performance::Correct => detection.rotation_error(true_body_from_model),
        Performance::CorrectMlh => detection
            .mlh_body_from_model
            .map(|r| geodesic_angle(&r, true_body_from_model)),
        _ => None,
    }
}

/// The episode's class with several LMs: the strongest LM class and the first LM that
/// has it (whose object and pose the episode reports); `None` without LMs.
pub fn episode_performance(
    detections: &[&Detection],
    target: &str,
) -> Option<(usize, Performance)> {
    detections
        .iter()
        .enumerate()
        .map(|(i, d)| (i, Performance::of(d, target)))
        .max_by_key(|&(i, p)| (p, std::cmp::Reverse(i)))
}

/// The episode's rotation error with several LMs (8.9), radians: the mean over the LMs
/// that have one (those scored `correct` or `correct_mlh`).
pub fn episode_rotation_error(
    detections: &[&Detection],
    target: &str,
    true_body_from_model: &Rot3,
) -> Option<f64> {
    let errors: Vec<f64> = detections
        .iter()
        .filter_map(|d| rotation_error(d, Performance::of(d, target), true_body_from_model))
        .collect();
    (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn detection(state: TerminalState, object: Option<&str>, mlh: Option<&str>) -> Detection {
        Detection {
            terminal_state: state,
            object: object.map(str::to_owned),
            body_from_model: object.map(|_| Rot3::identity()),
            location: None,
            symmetric_rotations: Vec::new(),
            symmetric_locations: Vec::new(),
            lm_steps: 5,
            saw_object: true,
            mlh_object: mlh.map(str::to_owned),
            mlh_body_from_model: mlh.map(|_| Rot3::identity()),
        }
    }

    #[test]
    fn one_rule_per_terminal_state() {
        use TerminalState::*;
        let of = |d: Detection| Performance::of(&d, "mug");
        assert_eq!(
            of(detection(Match, Some("mug"), Some("mug"))),
            Performance::Correct
        );
        assert_eq!(
            of(detection(Match, Some("cup"), Some("cup"))),
            Performance::Confused
        );
        assert_eq!(of(detection(NoMatch, None, None)), Performance::NoMatch);
        // A time-out is scored by the MLH, whatever the evidence threshold let through.
        assert_eq!(
            of(detection(TimeOut, None, Some("mug"))),
            Performance::CorrectMlh
        );
        assert_eq!(
            of(detection(TimeOut, None, Some("cup"))),
            Performance::ConfusedMlh
        );
        assert_eq!(of(detection(TimeOut, None, None)), Performance::ConfusedMlh);
        let mut off = detection(TimeOut, None, Some("mug"));
        off.saw_object = false;
        assert_eq!(of(off), Performance::PatchOffObject);
    }

    #[test]
    fn the_order_is_performance_options_and_ties_go_to_the_first_lm() {
        use Performance::*;
        let ranked = [
            PatchOffObject,
            ConfusedMlh,
            CorrectMlh,
            NoMatch,
            Confused,
            Correct,
        ];
        assert!(ranked.windows(2).all(|w| w[0] < w[1]));
        let a = detection(TerminalState::TimeOut, None, Some("mug"));
        let b = detection(TerminalState::NoMatch, None, None);
        let c = detection(TerminalState::NoMatch, None, None);
        assert_eq!(
            episode_performance(&[&a, &b, &c], "mug"),
            Some((1, NoMatch))
        );
        let mut off = a.clone();
        off.saw_object = false;
        assert_eq!(
            episode_performance(&[&off, &a], "mug"),
            Some((1, CorrectMlh))
        );
        assert_eq!(
            episode_performance(&[&off], "mug"),
            Some((0, PatchOffObject))
        );
        assert_eq!(episode_performance(&[], "mug"), None);
    }

    #[test]
    fn the_episode_error_is_the_mean_over_lms_that_have_one() {
        let turned = cmp_messages::geometry::rot_x(0.2);
        let mut correct = detection(TerminalState::Match, Some("mug"), Some("mug"));
        correct.body_from_model = Some(turned);
        let mut mlh = detection(TerminalState::TimeOut, None, Some("mug"));
        mlh.mlh_body_from_model = Some(cmp_messages::geometry::rot_x(0.4));
        let confused = detection(TerminalState::Match, Some("cup"), Some("cup"));
        let error =
            episode_rotation_error(&[&correct, &mlh, &confused], "mug", &Rot3::identity()).unwrap();
        assert!((error - 0.3).abs() < 1e-12, "{error}");
        assert_eq!(
            episode_rotation_error(&[&confused], "mug", &Rot3::identity()),
            None
        );
    }
}
