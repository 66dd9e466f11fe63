//! The `outcome` of an eval `episode_end` (STREAM.md "episode_end") and the two classes
//! it carries: how an episode ended ([`TerminalState`], ALGORITHM.md 4.4) and its
//! performance class ([`Performance`], 8.9). How a learning module's detection is
//! scored into them is the learning module's rule (`learning_module::outcome`), not
//! the format's.

use serde::{Deserialize, Serialize};

/// How an LM's episode ended (ALGORITHM.md 4.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerminalState {
    /// One possible object with a resolved (or symmetric) pose.
    Match,
    /// No object is possible.
    NoMatch,
    /// The step limit was reached first.
    TimeOut,
}

impl TerminalState {
    /// The stream and report name: `match`, `no_match`, `time_out`.
    pub fn as_str(self) -> &'static str {
        match self {
            TerminalState::Match => "match",
            TerminalState::NoMatch => "no_match",
            TerminalState::TimeOut => "time_out",
        }
    }
}

/// An episode's or one LM's performance class (ALGORITHM.md 8.9), the value of
/// `outcome.performance`: besides STREAM.md's five values, an eval episode whose LMs
/// never saw the object is written as `patch_off_object`. Weakest first: the derived
/// order is Monty's `performance_options` ranking (`patch_off_object < ... <
/// confused_mlh < correct_mlh < no_match < confused < correct`; the classes an evidence
/// LM never gets, such as `no_label` or an unconverted `time_out`, are left out).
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

/// The `outcome` of an eval `episode_end`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// How the episode ended.
    pub terminal_state: TerminalState,
    /// The detected object.
    pub detected_object: Option<String>,
    /// The label.
    pub performance: Performance,
    /// Detected `body_from_model`, wxyz.
    #[serde(default)]
    pub rotation_quat_wxyz: Option<[f64; 4]>,
    /// Detected `body_from_model`, SciPy "xyz" Euler degrees.
    #[serde(default)]
    pub rotation_euler_xyz_deg: Option<[f64; 3]>,
    /// The symmetric pose set, wxyz.
    #[serde(default)]
    pub symmetric_rotations_quat_wxyz: Option<Vec<[f64; 4]>>,
    /// Rotation error in degrees (correct and correct_mlh only).
    #[serde(default)]
    pub rotation_error_deg: Option<f64>,
    /// LM processed steps.
    pub lm_steps: usize,
    /// Env steps.
    pub env_steps: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_written_names_are_the_report_names() {
        use Performance::*;
        for p in [
            PatchOffObject,
            ConfusedMlh,
            CorrectMlh,
            NoMatch,
            Confused,
            Correct,
        ] {
            assert_eq!(serde_json::to_value(p).unwrap(), p.as_str());
        }
        for t in [
            TerminalState::Match,
            TerminalState::NoMatch,
            TerminalState::TimeOut,
        ] {
            assert_eq!(serde_json::to_value(t).unwrap(), t.as_str());
        }
    }
}
