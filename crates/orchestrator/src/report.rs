//! Reports of an evaluation: the benchmark table in Monty's style (ALGORITHM.md 9.1),
//! `summary.json`, and PNG plots of accuracy, evidence traces and confusions.
//!
//! Every file is written atomically (a temporary file in the target's folder, then a
//! rename), so a killed run leaves the previous report or none, never half a file. Plots
//! are drawn with an embedded DejaVu Sans font, so they need no system fonts; a drawing
//! failure is returned as [`ReportError::Plot`], never a panic.

mod confusion;
pub mod figures;
mod plot;

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::results::ExperimentSummary;

pub use confusion::{confusion_counts, plot_confusion, NO_DETECTION_LABEL};
pub use plot::{plot_accuracy, plot_evidence, plot_path, plot_steps};

/// Why a report file could not be written.
#[derive(Debug, Error)]
pub enum ReportError {
    /// The file system failed.
    #[error("report file {path}: {source}")]
    Io {
        /// The file (or folder) involved.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The summaries could not be serialised.
    #[error("report file {path}: cannot serialise the summaries: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The serialiser's error.
        source: serde_json::Error,
    },
    /// The input holds nothing to plot, or is inconsistent.
    #[error("plot {path}: {message}")]
    Input {
        /// The plot file that was not written.
        path: PathBuf,
        /// What is missing or wrong in the input.
        message: String,
    },
    /// Drawing failed (font, backend).
    #[error("plot {path}: drawing failed: {message}")]
    Plot {
        /// The plot file that was not written.
        path: PathBuf,
        /// The drawing library's error.
        message: String,
    },
    /// The drawn picture could not be encoded as PNG.
    #[error("plot {path}: PNG encoding failed: {source}")]
    Encode {
        /// The plot file that was not written.
        path: PathBuf,
        /// The encoder's error.
        source: image::ImageError,
    },
}

/// The columns of [`markdown_table`], in order.
const TABLE_COLUMNS: [&str; 17] = [
    "Experiment",
    "% Correct",
    "% Used MLH",
    "Match Steps (mean)",
    "Match Steps (median)",
    "LM Steps (mean)",
    "LM Steps (median)",
    "Rot. Err mean (deg)",
    "Rot. Err median (deg)",
    "Run Time (min)",
    "Ep. Time (s)",
    "Episodes",
    "LM step (ms)",
    "Render step (ms)",
    "SM step (ms)",
    "Policy step (ms)",
    "Peak RSS (MiB)",
];

/// A Markdown benchmark table in the style of Monty's `benchmarks/*.csv` tables
/// (ALGORITHM.md 9.1), one row per summary, then, for the summaries whose runs counted
/// FLOPs, their mean FLOPs per episode in a small table, then one line per experiment
/// listing its options.
///
/// Every steps and rotation-error figure comes as a mean (Monty's `benchmarks/*.csv`
/// columns are means) and a median (the paper's figures). Percentages and rotation
/// errors have 2 decimals, mean steps 1, median steps are rounded to an integer, run time is in minutes with 1 decimal; a rotation error is `n/a` when no
/// episode was scored correct, and the run time when it is not known (0, an interim
/// report).
pub fn markdown_table(summaries: &[ExperimentSummary]) -> String {
    // Writing to a String cannot fail, so the `fmt::Result`s below are ignored.
    let mut text = String::new();
    let _ = writeln!(text, "| {} |", TABLE_COLUMNS.join(" | "));
    let _ = writeln!(text, "|{}", "---|".repeat(TABLE_COLUMNS.len()));
    for summary in summaries {
        let _ = writeln!(text, "| {} |", table_row(summary).join(" | "));
    }
    flops_table(summaries, &mut text);
    if !summaries.is_empty() {
        let _ = write!(text, "\nOptions:\n\n");
    }
    for summary in summaries {
        let options = match summary.options.trim() {
            "" => "(none recorded)",
            options => options,
        };
        let _ = writeln!(text, "- `{}`: {options}", summary.experiment);
    }
    text
}

/// The mean FLOPs per episode of the summaries that carry counts (ALGORITHM.md 8.10), as
/// a small table of their own after the main one; nothing when none does, so the tables
/// of runs that did not count are as they were.
fn flops_table(summaries: &[ExperimentSummary], text: &mut String) {
    let counted: Vec<_> = (summaries.iter())
        .filter(|s| s.flops_mean.is_some() || s.flops_kd_tree_mean.is_some())
        .collect();
    if counted.is_empty() {
        return;
    }
    let _ = writeln!(
        text,
        "\nFLOPs per episode (mean; ALGORITHM.md 8.10):\n\n\
         | Experiment | FLOPs (ours) | FLOPs (k-d tree formula) |\n|---|---|---|"
    );
    let flops = |v: Option<f64>| v.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3e}"));
    for summary in counted {
        let _ = writeln!(
            text,
            "| {} | {} | {} |",
            summary.experiment.replace('|', "\\|"),
            flops(summary.flops_mean),
            flops(summary.flops_kd_tree_mean)
        );
    }
}

/// The cells of one table row, in [`TABLE_COLUMNS`] order.
fn table_row(summary: &ExperimentSummary) -> [String; 17] {
    let rotation = |deg: Option<f64>| deg.map_or_else(|| "n/a".to_owned(), |d| format!("{d:.2}"));
    [
        summary.experiment.replace('|', "\\|"),
        format!("{:.2}", summary.accuracy_pct),
        format!("{:.2}", summary.used_mlh_pct),
        format!("{:.1}", summary.mean_match_steps),
        format!("{:.0}", summary.median_match_steps.round()),
        format!("{:.1}", summary.mean_lm_steps),
        format!("{:.0}", summary.median_lm_steps.round()),
        rotation(summary.rotation_error_mean_deg),
        rotation(summary.rotation_error_median_deg),
        // An interim report does not know the run time (recorded as 0).
        if summary.wall_secs > 0.0 {
            format!("{:.1}", summary.wall_secs / 60.0)
        } else {
            "n/a".to_owned()
        },
        format!("{:.2}", summary.episode_secs_mean),
        summary.episodes.to_string(),
        format!("{:.2}", summary.lm_step_ms_median),
        format!("{:.2}", summary.render_step_ms_median),
        format!("{:.2}", summary.sm_step_ms_median),
        format!("{:.2}", summary.policy_step_ms_median),
        summary
            .peak_rss_mib
            .map_or_else(|| "n/a".to_owned(), |m| format!("{m:.0}")),
    ]
}

/// Writes `summaries` to `path` as a pretty-printed JSON array of [`ExperimentSummary`]
/// objects (`summary.json`), atomically.
pub fn write_summary_json(path: &Path, summaries: &[ExperimentSummary]) -> Result<(), ReportError> {
    let mut bytes = serde_json::to_vec_pretty(summaries).map_err(|source| ReportError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Writes `text` (a Markdown report) to `path` atomically.
pub fn write_markdown(path: &Path, text: &str) -> Result<(), ReportError> {
    write_atomic(path, text.as_bytes())
}

/// Writes `bytes` to `path` atomically: a uniquely named temporary file in the same
/// folder (created if missing), synced, then renamed over `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReportError::Io { path, source }
    };
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    };
    fs::create_dir_all(dir).map_err(io(dir))?;
    safe_write::write_atomic(path, bytes).map_err(io(path))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::results::{EpisodeResult, Performance, TraceStep};

    /// An episode of `object` detected as `detected`, with plausible timings.
    pub(crate) fn episode(
        object: &str,
        detected: Option<&str>,
        performance: Performance,
    ) -> EpisodeResult {
        EpisodeResult {
            experiment: "synthetic".to_owned(),
            condition: "base".to_owned(),
            episode: 0,
            epoch: 0,
            task: None,
            object: object.to_owned(),
            rotation_euler_xyz_deg: [0.0, 90.0, 0.0],
            terminal_state: "match".to_owned(),
            performance,
            detected_object: detected.map(str::to_owned),
            detected_rotation_quat_wxyz: Some([1.0, 0.0, 0.0, 0.0]),
            symmetric_poses: 0,
            rotation_error_deg: performance.is_correct().then_some(4.0),
            matching_steps: 30,
            lm_steps: vec![30],
            env_steps: 40,
            jumps: 1,
            jumps_succeeded: 1,
            hypotheses_per_step: 1000.0,
            episode_secs: 2.5,
            lm_step_ms_median: 12.0,
            lm_step_ms_mean: 13.0,
            render_step_ms_median: 3.0,
            sm_step_ms_median: 0.5,
            policy_step_ms_median: 0.25,
            flops: None,
            trace_objects: Vec::new(),
            trace: Vec::new(),
        }
    }

    /// An episode of `mug` (detected as `mug`) with an evidence trace of `steps` steps over
    /// `objects` objects: object `j` has evidence `t * (1 - 0.1 j)`; `mug` is object 2, and
    /// object 4 is eliminated (`None`) after step 10.
    pub(crate) fn traced_episode(objects: usize, steps: usize) -> EpisodeResult {
        let mut result = episode("mug", Some("mug"), Performance::Correct);
        let names = ["bowl", "cup", "mug", "plate", "spoon", "fork", "knife"];
        result.trace_objects = (0..objects)
            .map(|j| names[j % names.len()].to_owned())
            .collect();
        result.trace = (0..steps)
            .map(|t| TraceStep {
                lm_step: t + 1,
                best_evidence: (0..objects)
                    .map(|j| match j {
                        2 => Some(1.2 * t as f64),
                        4 if t > 10 => None,
                        _ => Some(t as f64 * (1.0 - 0.1 * j as f64)),
                    })
                    .collect(),
                location: [0.0, 0.0, 0.0],
            })
            .collect();
        result
    }

    fn summary(experiment: &str, accuracy_pct: f64, rotation: Option<f64>) -> ExperimentSummary {
        ExperimentSummary {
            experiment: experiment.to_owned(),
            episodes: 140,
            accuracy_pct,
            used_mlh_pct: 2.142857,
            median_match_steps: 28.5,
            mean_match_steps: 31.25,
            median_lm_steps: 24.0,
            mean_lm_steps: 25.5,
            rotation_error_median_deg: rotation,
            rotation_error_mean_deg: rotation.map(|r| r + 1.0),
            wall_secs: 754.0,
            train_secs: 100.0,
            episode_secs_mean: 5.126,
            lm_step_ms_median: 12.3456,
            render_step_ms_median: 2.5,
            sm_step_ms_median: 0.75,
            policy_step_ms_median: 0.5,
            options: "agent=dist, noise=none".to_owned(),
            machine: "test CPU, 2 logical CPUs".to_owned(),
            commit: "0123456789ab".to_owned(),
            date: "2026-12-23".to_owned(),
            peak_rss_mib: (accuracy_pct > 99.0).then_some(812.4),
            flops_mean: None,
            flops_kd_tree_mean: None,
        }
    }

    pub(crate) fn summaries() -> Vec<ExperimentSummary> {
        vec![
            summary(
                "base_config_10distinctobj_dist_agent",
                98.5714,
                Some(10.294),
            ),
            summary("randrot_noise_10simobj_surf_agent", 100.0, None),
        ]
    }

    #[test]
    fn markdown_table_has_header_and_one_row_per_summary() {
        let text = markdown_table(&summaries());
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "| Experiment | % Correct | % Used MLH | Match Steps (mean) | Match Steps (median) \
             | LM Steps (mean) | LM Steps (median) | Rot. Err mean (deg) | Rot. Err median (deg) \
             | Run Time (min) | Ep. Time (s) | Episodes | LM step (ms) | Render step (ms) \
             | SM step (ms) | Policy step (ms) | Peak RSS (MiB) |"
        );
        assert_eq!(lines[1], format!("|{}", "---|".repeat(17)));
        assert_eq!(
            lines[2],
            "| base_config_10distinctobj_dist_agent | 98.57 | 2.14 | 31.2 | 29 | 25.5 | 24 | 11.29 \
             | 10.29 | 12.6 | 5.13 | 140 | 12.35 | 2.50 | 0.75 | 0.50 | n/a |"
        );
        assert_eq!(
            lines[3],
            "| randrot_noise_10simobj_surf_agent | 100.00 | 2.14 | 31.2 | 29 | 25.5 | 24 | n/a | n/a \
             | 12.6 | 5.13 | 140 | 12.35 | 2.50 | 0.75 | 0.50 | 812 |"
        );
        let table_rows = lines.iter().filter(|l| l.starts_with('|')).count();
        assert_eq!(table_rows, 2 + 2);
        assert!(text.contains("- `base_config_10distinctobj_dist_agent`: agent=dist, noise=none\n"));
        assert!(text.contains("- `randrot_noise_10simobj_surf_agent`: agent=dist, noise=none\n"));
    }

    #[test]
    fn markdown_table_escapes_pipes_and_handles_no_summaries() {
        let mut odd = summaries().remove(0);
        odd.experiment = "a|b".to_owned();
        odd.options = "  ".to_owned();
        let text = markdown_table(&[odd]);
        assert!(text
            .lines()
            .nth(2)
            .is_some_and(|row| row.starts_with("| a\\|b | 98.57 |")));
        assert!(text.contains("- `a|b`: (none recorded)"));
        assert_eq!(markdown_table(&[]).lines().count(), 2);
        // An interim summary has no run time.
        let mut interim = summaries().remove(0);
        interim.wall_secs = 0.0;
        let text = markdown_table(&[interim]);
        assert!(text.contains("| 10.29 | n/a | 5.13 |"), "{text}");
    }

    #[test]
    fn the_flops_table_lists_the_summaries_that_counted_and_only_then() {
        let plain = markdown_table(&summaries());
        assert!(!plain.contains("FLOPs"), "{plain}");
        let mut counted = summaries();
        counted[1].flops_mean = Some(1.5e10);
        counted[1].flops_kd_tree_mean = Some(2.25e11);
        let text = markdown_table(&counted);
        // The main table is unchanged; the FLOPs table follows it with one row.
        assert!(text.starts_with(&plain[..plain.find("\nOptions:").unwrap()]));
        assert!(text.contains(
            "| Experiment | FLOPs (ours) | FLOPs (k-d tree formula) |\n|---|---|---|\n\
             | randrot_noise_10simobj_surf_agent | 1.500e10 | 2.250e11 |\n"
        ));
        assert!(!text.contains("| base_config_10distinctobj_dist_agent | 1."));
        assert!(text.contains("\nOptions:\n"));
        // Kept in summary.json only when counted.
        let json = serde_json::to_string(&counted).unwrap();
        assert_eq!(
            json.matches("\"flops_mean\":15000000000.0").count(),
            1,
            "{json}"
        );
        assert_eq!(json.matches("flops_kd_tree_mean").count(), 1);
    }

    #[test]
    fn summary_json_round_trips_with_the_required_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out/summary.json");
        let written = summaries();
        write_summary_json(&path, &written).unwrap();
        let text = fs::read_to_string(&path).unwrap();
        let read: Vec<ExperimentSummary> = serde_json::from_str(&text).unwrap();
        assert_eq!(read, written);
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        let objects = value.as_array().unwrap();
        assert_eq!(objects.len(), 2);
        for key in [
            "experiment",
            "episodes",
            "accuracy_pct",
            "used_mlh_pct",
            "median_match_steps",
            "mean_match_steps",
            "median_lm_steps",
            "mean_lm_steps",
            "rotation_error_median_deg",
            "rotation_error_mean_deg",
            "wall_secs",
            "episode_secs_mean",
            "lm_step_ms_median",
            "render_step_ms_median",
            "machine",
            "commit",
            "date",
        ] {
            assert!(
                objects.iter().all(|o| o.get(key).is_some()),
                "missing key {key}"
            );
        }
        assert_eq!(
            objects[1]["rotation_error_median_deg"],
            serde_json::Value::Null
        );
    }

    #[test]
    fn writes_replace_atomically_and_leave_no_temporary_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.md");
        write_markdown(&path, "first").unwrap();
        write_markdown(&path, "second").unwrap();
        assert_eq!(fs::read_to_string(&path).unwrap(), "second");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            // A plain `fs::write` creates 0o666 less the umask; a report is 0o644 less it.
            let reference = dir.path().join("reference");
            fs::write(&reference, "x").unwrap();
            let mode_of = |p: &Path| fs::metadata(p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode_of(&path), mode_of(&reference) & 0o644);
            fs::remove_file(&reference).unwrap();
        }
        let entries: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(entries.len(), 1);
    }

    #[test]
    fn write_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let blocker = dir.path().join("file");
        fs::write(&blocker, "x").unwrap();
        let path = blocker.join("summary.json");
        let err = write_summary_json(&path, &summaries()).unwrap_err();
        assert!(matches!(err, ReportError::Io { .. }));
        assert!(
            err.to_string().contains(&blocker.display().to_string()),
            "{err}"
        );
    }
}
