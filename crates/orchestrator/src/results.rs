//! Per-episode results and per-experiment summaries (ALGORITHM.md 8.9), as written to
//! `OUT/episodes.jsonl` and `OUT/summary.json`.

use serde::{Deserialize, Serialize};

/// Outcome class of an episode (ALGORITHM.md 8.9): the one type and rule of
/// `learning_module::outcome`.
pub use learning_module::outcome::Performance;

/// One step of an episode's evidence trace (for the evidence plots).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// LM processed steps so far.
    pub lm_step: usize,
    /// Best evidence per object, in `EpisodeResult::trace_objects` order.
    pub best_evidence: Vec<Option<f64>>,
    /// The agent's patch location in B.
    pub location: [f64; 3],
}

/// The result of one evaluation episode: one line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Experiment name (the config's `name`).
    pub experiment: String,
    /// Evaluation condition name (one summary row each).
    pub condition: String,
    /// Episode index within the condition (`epoch * n_objects + object_index`).
    pub episode: usize,
    /// Evaluation epoch (rotation index).
    pub epoch: usize,
    /// In a continual condition, the task after which the episode evaluated the memory
    /// (0-based; the memory held the objects of tasks 0 to `task`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<usize>,
    /// The object placed.
    pub object: String,
    /// Its `body_from_model` as Euler "xyz" degrees.
    pub rotation_euler_xyz_deg: [f64; 3],
    /// `match`, `no_match` or `time_out`.
    pub terminal_state: String,
    /// The outcome class.
    pub performance: Performance,
    /// The detected (or MLH) object.
    pub detected_object: Option<String>,
    /// Detected `body_from_model` as a quaternion `[w, x, y, z]`.
    pub detected_rotation_quat_wxyz: Option<[f64; 4]>,
    /// Number of symmetric poses reported (0 without symmetry).
    pub symmetric_poses: usize,
    /// Geodesic rotation error in degrees, for correct and correct_mlh episodes.
    pub rotation_error_deg: Option<f64>,
    /// LM processed (feature) steps: Monty's `matching_steps` (with several LMs, the
    /// steps on which at least one LM processed features).
    pub matching_steps: usize,
    /// Each LM's own processed steps (Monty's per-LM `num_steps`, which the paper's
    /// Fig. 6 plots); one entry for one LM.
    #[serde(default)]
    pub lm_steps: Vec<usize>,
    /// All environment steps after positioning: Monty's `monty_steps`.
    pub env_steps: usize,
    /// Jumps proposed by the goal-state generator and executed.
    pub jumps: usize,
    /// Jumps that landed on the object.
    pub jumps_succeeded: usize,
    /// Mean number of hypotheses tested per processed step.
    pub hypotheses_per_step: f64,
    /// Wall time of the episode, seconds.
    pub episode_secs: f64,
    /// Median learning-module time per processed step, milliseconds.
    pub lm_step_ms_median: f64,
    /// Mean learning-module time per processed step, milliseconds.
    pub lm_step_ms_mean: f64,
    /// Median environment time per step (its moves and renders, all sensors),
    /// milliseconds.
    pub render_step_ms_median: f64,
    /// Median sensor-module time per step, milliseconds (all patches' SMs of a step).
    pub sm_step_ms_median: f64,
    /// Median motor-policy and goal-state-generator time per step, milliseconds (the
    /// step's time outside the environment, the SMs and the LMs). 0 in files written
    /// before it was measured.
    #[serde(default)]
    pub policy_step_ms_median: f64,
    /// The episode's floating-point operations by module (ALGORITHM.md 8.10), when the
    /// run counts them (`[flops] count = true`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flops: Option<cmp_messages::flops::Flops>,
    /// Object names of the evidence trace columns (empty when no trace was kept).
    #[serde(default)]
    pub trace_objects: Vec<String>,
    /// Evidence per processed step, kept for the first episodes of each condition.
    #[serde(default)]
    pub trace: Vec<TraceStep>,
}

/// One row of the summary table and of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExperimentSummary {
    /// `experiment` or `experiment/condition` when a config has several conditions.
    pub experiment: String,
    /// Evaluation episodes.
    pub episodes: usize,
    /// (correct + correct_mlh) / episodes x 100.
    pub accuracy_pct: f64,
    /// (correct_mlh + confused_mlh) / episodes x 100.
    pub used_mlh_pct: f64,
    /// Median matching steps over all episodes.
    pub median_match_steps: f64,
    /// Mean matching steps over all episodes (Monty's "Match Steps").
    pub mean_match_steps: f64,
    /// Median over every LM of every episode of its own processed steps (the paper's
    /// Fig. 6 steps; equal to `median_match_steps` for one LM).
    #[serde(default)]
    pub median_lm_steps: f64,
    /// Mean over every LM of every episode of its own processed steps (equal to
    /// `mean_match_steps` for one LM).
    #[serde(default)]
    pub mean_lm_steps: f64,
    /// Median rotation error over correct episodes, degrees.
    pub rotation_error_median_deg: Option<f64>,
    /// Mean rotation error over correct episodes, degrees (Monty's CSV column).
    pub rotation_error_mean_deg: Option<f64>,
    /// Wall time of the whole experiment including training and set-up, seconds.
    pub wall_secs: f64,
    /// Training wall time (0 when the models came from the cache), seconds.
    pub train_secs: f64,
    /// Mean episode wall time, seconds.
    pub episode_secs_mean: f64,
    /// Median LM time per processed step over all episodes, milliseconds.
    pub lm_step_ms_median: f64,
    /// Median environment step time, milliseconds.
    pub render_step_ms_median: f64,
    /// Median sensor-module time per step, milliseconds.
    #[serde(default)]
    pub sm_step_ms_median: f64,
    /// Median motor-policy and goal-state-generator time per step, milliseconds.
    #[serde(default)]
    pub policy_step_ms_median: f64,
    /// Options the run used (agent, policy, noise, hypothesis testing, ...).
    pub options: String,
    /// Where the figures were measured: the machine line (CPU, logical CPUs,
    /// last-level cache), filled in by the tool that writes the summary.
    #[serde(default)]
    pub machine: String,
    /// The source commit of that tool ("-dirty" with uncommitted changes).
    #[serde(default)]
    pub commit: String,
    /// The UTC date the summary was written, `YYYY-MM-DD`.
    #[serde(default)]
    pub date: String,
    /// The run's peak resident memory while this experiment ran, MiB (the OS's high-water
    /// mark, reset when the experiment starts), filled in by the tool that runs it; `None`
    /// where the OS does not report it, and for interim reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_rss_mib: Option<f64>,
    /// Mean floating-point operations per episode with our own neighbour-search counts
    /// (`Flops::total`, ALGORITHM.md 8.10), over the episodes that carry counts; `None`
    /// when none does (the run did not count).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flops_mean: Option<f64>,
    /// The same with the k-d tree formula for the searches (`Flops::total_kd_tree`, the
    /// paper's way).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flops_kd_tree_mean: Option<f64>,
}

/// The mean and median of every summary: the learning module's, so that the run and
/// replay reports agree.
pub use learning_module::stats::{mean, median};

impl ExperimentSummary {
    /// Summarises the episodes of one condition.
    pub fn from_episodes(
        experiment: &str,
        episodes: &[EpisodeResult],
        wall_secs: f64,
        train_secs: f64,
        options: &str,
    ) -> Self {
        let n = episodes.len();
        let pct = |count: usize| {
            if n == 0 {
                0.0
            } else {
                100.0 * count as f64 / n as f64
            }
        };
        let steps: Vec<f64> = episodes.iter().map(|e| e.matching_steps as f64).collect();
        // Results written before per-LM steps were kept count as one LM.
        let lm_steps: Vec<f64> = episodes
            .iter()
            .flat_map(|e| {
                if e.lm_steps.is_empty() {
                    vec![e.matching_steps as f64]
                } else {
                    e.lm_steps.iter().map(|&s| s as f64).collect()
                }
            })
            .collect();
        let errors: Vec<f64> = episodes
            .iter()
            .filter(|e| e.performance.is_correct())
            .filter_map(|e| e.rotation_error_deg)
            .collect();
        let secs: Vec<f64> = episodes.iter().map(|e| e.episode_secs).collect();
        let lm: Vec<f64> = episodes.iter().map(|e| e.lm_step_ms_median).collect();
        let render: Vec<f64> = episodes.iter().map(|e| e.render_step_ms_median).collect();
        let sm: Vec<f64> = episodes.iter().map(|e| e.sm_step_ms_median).collect();
        let policy: Vec<f64> = (episodes.iter()).map(|e| e.policy_step_ms_median).collect();
        let counted = || episodes.iter().filter_map(|e| e.flops.as_ref());
        let flops: Vec<f64> = counted().map(|f| f.total() as f64).collect();
        let flops_kd_tree: Vec<f64> = counted().map(|f| f.total_kd_tree() as f64).collect();
        Self {
            experiment: experiment.to_owned(),
            episodes: n,
            accuracy_pct: pct(episodes
                .iter()
                .filter(|e| e.performance.is_correct())
                .count()),
            used_mlh_pct: pct(episodes.iter().filter(|e| e.performance.used_mlh()).count()),
            median_match_steps: median(&steps).unwrap_or(0.0),
            mean_match_steps: mean(&steps).unwrap_or(0.0),
            median_lm_steps: median(&lm_steps).unwrap_or(0.0),
            mean_lm_steps: mean(&lm_steps).unwrap_or(0.0),
            rotation_error_median_deg: median(&errors),
            rotation_error_mean_deg: mean(&errors),
            wall_secs,
            train_secs,
            episode_secs_mean: mean(&secs).unwrap_or(0.0),
            lm_step_ms_median: median(&lm).unwrap_or(0.0),
            render_step_ms_median: median(&render).unwrap_or(0.0),
            sm_step_ms_median: median(&sm).unwrap_or(0.0),
            policy_step_ms_median: median(&policy).unwrap_or(0.0),
            options: options.to_owned(),
            machine: String::new(),
            commit: String::new(),
            date: String::new(),
            peak_rss_mib: None,
            flops_mean: mean(&flops),
            flops_kd_tree_mean: mean(&flops_kd_tree),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_mean() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
        assert_eq!(mean(&[1.0, 2.0, 6.0]), Some(3.0));
    }

    #[test]
    fn flops_means_are_over_the_episodes_that_counted() {
        use crate::report::tests::episode;
        use cmp_messages::flops::Flops;
        let mut episodes = vec![episode("mug", Some("mug"), Performance::Correct); 3];
        let summary = |e: &[EpisodeResult]| ExperimentSummary::from_episodes("x", e, 0.0, 0.0, "");
        assert_eq!(summary(&episodes).flops_mean, None);
        assert_eq!(summary(&episodes).flops_kd_tree_mean, None);
        // Totals 110 + 10 (ours) and 110 + 1000 (k-d), then 210 + 20 and 210 + 2000; the
        // third episode carries no counts and is left out of the means.
        for (e, k) in episodes.iter_mut().zip([1, 2]) {
            e.flops = Some(Flops {
                sensor_module: 100 * k,
                motor: 10,
                lm_search_grid: 10 * k,
                lm_search_kd_tree: 1000 * k,
                ..Flops::default()
            });
        }
        let s = summary(&episodes);
        assert_eq!(s.flops_mean, Some((120.0 + 230.0) / 2.0));
        assert_eq!(s.flops_kd_tree_mean, Some((1110.0 + 2210.0) / 2.0));
    }
}
