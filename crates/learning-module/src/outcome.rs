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
//!
//! The classes and the outcome record are the stream's types ([`stream::Performance`],
//! [`stream::Outcome`]); the rule that makes them from detections is here:
//! [`performance_of`], and the outcome of one LM ([`outcome_of`]) or of an episode of
//! several ([`episode_outcome`]).

use cmp_messages::geometry::{geodesic_angle, quat_to_wxyz, to_euler_xyz_deg};
use cmp_messages::{Quat, Rot3};
use stream::Outcome;

use crate::lm::{Detection, TerminalState};

/// An episode's or one LM's performance class: the stream's type, made by
/// [`performance_of`].
pub use stream::Performance;

/// One LM's class for an episode showing `target` (the module rule).
pub fn performance_of(detection: &Detection, target: &str) -> Performance {
    if !detection.saw_object {
        return Performance::PatchOffObject;
    }
    match detection.terminal_state {
        TerminalState::Match if detection.object.as_deref() == Some(target) => Performance::Correct,
        TerminalState::Match => Performance::Confused,
        TerminalState::NoMatch => Performance::NoMatch,
        TerminalState::TimeOut if detection.mlh_object.as_deref() == Some(target) => {
            Performance::CorrectMlh
        }
        TerminalState::TimeOut => Performance::ConfusedMlh,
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
        .map(|(i, d)| (i, performance_of(d, target)))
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
        .filter_map(|d| rotation_error(d, performance_of(d, target), true_body_from_model))
        .collect();
    (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
}

fn wxyz(r: &Rot3) -> [f64; 4] {
    quat_to_wxyz(&Quat::from_rotation_matrix(r))
}

/// ALGORITHM.md 4.4: Euler degrees rounded to 3 decimals, mod 360.
fn rounded_euler_xyz_deg(r: &Rot3) -> [f64; 3] {
    to_euler_xyz_deg(r).map(|a| ((a.rem_euclid(360.0)) * 1000.0).round() / 1000.0)
}

/// The outcome of `detection` for an episode showing `object` at `true_rotation`,
/// scored by [`performance_of`]: the reported object and pose are the match's, or on a
/// time-out the MLH's.
pub fn outcome_of(
    detection: &Detection,
    object: &str,
    true_rotation: Option<&Rot3>,
    env_steps: usize,
) -> Outcome {
    let performance = performance_of(detection, object);
    let pose = reported_pose(detection, performance);
    Outcome {
        terminal_state: detection.terminal_state,
        detected_object: reported_object(detection, performance).map(str::to_owned),
        performance,
        rotation_quat_wxyz: pose.as_ref().map(wxyz),
        rotation_euler_xyz_deg: pose.as_ref().map(rounded_euler_xyz_deg),
        symmetric_rotations_quat_wxyz: (performance == Performance::Correct
            || performance == Performance::Confused)
            .then_some(&detection.symmetric_rotations)
            .filter(|s| !s.is_empty())
            .map(|s| s.iter().map(wxyz).collect()),
        rotation_error_deg: true_rotation
            .and_then(|t| rotation_error(detection, performance, t))
            .map(f64::to_degrees),
        lm_steps: detection.lm_steps,
        env_steps,
    }
}

/// The combined outcome of several LMs' detections (ALGORITHM.md 5.4, 8.9), as the
/// multi-LM evaluation episode reports it: the strongest LM class
/// ([`episode_performance`], first LM on ties) with that LM's terminal state, object and
/// pose (`time_out` and `confused_mlh` without detections); the rotation error is the
/// mean over the LMs that have one ([`episode_rotation_error`]). `lm_steps` is the
/// episode's matching steps: the env steps at which at least one LM processed features.
pub fn episode_outcome(
    detections: &[&Detection],
    object: &str,
    true_rotation: Option<&Rot3>,
    lm_steps: usize,
    env_steps: usize,
) -> Outcome {
    let Some((index, performance)) = episode_performance(detections, object) else {
        return Outcome {
            terminal_state: TerminalState::TimeOut,
            detected_object: None,
            performance: Performance::ConfusedMlh,
            rotation_quat_wxyz: None,
            rotation_euler_xyz_deg: None,
            symmetric_rotations_quat_wxyz: None,
            rotation_error_deg: None,
            lm_steps,
            env_steps,
        };
    };
    let one = outcome_of(detections[index], object, None, env_steps);
    Outcome {
        rotation_error_deg: if performance.is_correct() {
            true_rotation
                .and_then(|t| episode_rotation_error(detections, object, t))
                .map(f64::to_degrees)
        } else {
            None
        },
        lm_steps,
        ..one
    }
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
        let of = |d: Detection| performance_of(&d, "mug");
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
