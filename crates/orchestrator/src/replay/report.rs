//! The replay report of STREAM.md "Report" (its `--json` shape): per episode, the
//! replay's outcome beside the recording run's, and the totals.

use serde::{Deserialize, Serialize};
use stream::{Performance, TerminalState};

/// The producing run's outcome, for comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// Its detected object.
    pub detected_object: Option<String>,
    /// Its terminal state.
    pub terminal_state: TerminalState,
    /// Its LM steps.
    pub steps: usize,
}

/// One evaluated episode of the replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeReport {
    /// Episode number in the stream.
    pub episode: usize,
    /// The object shown.
    pub object: String,
    /// The replay's detected object.
    pub detected_object: Option<String>,
    /// Detected object equals the episode object (match or time-out MLH).
    pub correct: bool,
    /// The replay's terminal state.
    pub terminal_state: TerminalState,
    /// The replay's performance label.
    pub performance: Performance,
    /// LM processed steps at termination.
    pub steps: usize,
    /// Rotation error for correct episodes, degrees.
    pub rotation_error_deg: Option<f64>,
    /// Median LM wall time per processed env-step group, ms.
    pub lm_step_ms_median: Option<f64>,
    /// Mean LM wall time per processed env-step group, ms.
    pub lm_step_ms_mean: Option<f64>,
    /// The stream's lines ran out before the replay's terminal condition.
    pub stream_exhausted: bool,
    /// The producing run's outcome, if recorded.
    #[serde(rename = "ref")]
    pub reference: Option<Reference>,
}

/// Agreement with the producing run, percent of episodes with a reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Agreement {
    /// Same detected object.
    pub detected_object: Option<f64>,
    /// Same terminal state.
    pub terminal_state: Option<f64>,
    /// Same step count.
    pub steps: Option<f64>,
}

/// The replay report of STREAM.md; serialises to the `--json` shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// The stream file.
    pub stream: String,
    /// Eval episodes.
    pub episodes: usize,
    /// Correct episodes.
    pub correct: usize,
    /// `100 * correct / episodes`.
    pub accuracy_pct: f64,
    /// Median LM steps (the paper's figure).
    pub median_steps: Option<f64>,
    /// Mean LM steps (Monty's "Match Steps" column).
    pub mean_steps: Option<f64>,
    /// Median LM wall time per processed env-step group over all episodes, ms.
    pub lm_step_ms_median: Option<f64>,
    /// Mean of the same, ms.
    pub lm_step_ms_mean: Option<f64>,
    /// Training wall time divided by the number of distinct trained objects, s.
    pub train_secs_per_object: Option<f64>,
    /// Agreement with the producer.
    pub agreement_pct: Agreement,
    /// Per eval episode.
    pub per_episode: Vec<EpisodeReport>,
}

pub(super) fn percent(count: usize, total: usize) -> Option<f64> {
    (total > 0).then(|| 100.0 * count as f64 / total as f64)
}
