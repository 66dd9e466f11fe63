//! Writes the end-of-run report: the summary table (stdout and `summary.md`),
//! `summary.json`, and the PNG plots.

use std::path::Path;

use anyhow::{Context, Result};
use orchestrator::report::{
    markdown_table, plot_accuracy, plot_confusion, plot_evidence, plot_steps, write_markdown,
    write_summary_json,
};
use orchestrator::results::{EpisodeResult, ExperimentSummary};

/// Evidence plots are drawn for this many traced episodes per condition.
const EVIDENCE_PLOTS: usize = 3;
/// Objects drawn in an evidence plot.
const EVIDENCE_TOP_K: usize = 5;

/// The source commit of a run, read when it starts: a long run's tree may move on
/// before its report is written, and the figures belong to the code that ran.
pub fn commit_now() -> String {
    // A job submitted by `slurm submit` runs away from the checkout; the commit it was
    // submitted from comes with it.
    if let Ok(commit) = std::env::var(SOURCE_COMMIT_VAR) {
        if !commit.trim().is_empty() {
            return commit.trim().to_owned();
        }
    }
    provenance::commit(&crate::run_benchmark::workspace_root())
}

/// The environment variable that gives [`commit_now`] the source commit.
pub const SOURCE_COMMIT_VAR: &str = "TBS_SOURCE_COMMIT";

/// Writes the report of `summaries` and `episodes`, measured at `commit` (from
/// [`commit_now`] at the start of the run).
pub fn write_all(
    out: &Path,
    summaries: &[ExperimentSummary],
    episodes: &[EpisodeResult],
    commit: &str,
) -> Result<()> {
    // Every figure carries where it was measured (issue 19: provenance).
    let (machine, commit, date) = (
        provenance::machine(),
        commit.to_owned(),
        provenance::utc_date(),
    );
    let summaries: Vec<ExperimentSummary> = summaries
        .iter()
        .map(|s| ExperimentSummary {
            machine: machine.clone(),
            commit: commit.clone(),
            date: date.clone(),
            ..s.clone()
        })
        .collect();
    let summaries = &summaries[..];
    let table = format!(
        "{}\nMeasured {date} at commit {commit} on {machine}.\n",
        markdown_table(summaries)
    );
    println!("{table}");
    write_markdown(&out.join("summary.md"), &table)?;
    write_summary_json(&out.join("summary.json"), summaries)?;
    plot_accuracy(&out.join("accuracy.png"), summaries)?;
    plot_steps(&out.join("steps.png"), summaries)?;
    let mut conditions: Vec<(&str, &str)> = episodes
        .iter()
        .map(|e| (e.experiment.as_str(), e.condition.as_str()))
        .collect();
    conditions.dedup();
    for (experiment, condition) in conditions {
        let stem = if condition == "default" {
            experiment.to_owned()
        } else {
            format!("{experiment}-{condition}")
        };
        let these: Vec<EpisodeResult> = episodes
            .iter()
            .filter(|e| e.experiment == experiment && e.condition == condition)
            .cloned()
            .collect();
        plot_confusion(&out.join(format!("confusion-{stem}.png")), &these)
            .context("confusion matrix")?;
        for episode in these
            .iter()
            .filter(|e| !e.trace.is_empty())
            .take(EVIDENCE_PLOTS)
        {
            let path = out.join(format!("evidence-{stem}-episode{}.png", episode.episode));
            plot_evidence(&path, episode, EVIDENCE_TOP_K)
                .with_context(|| format!("evidence plot {}", path.display()))?;
        }
    }
    eprintln!("results, plots and summaries in {}", out.display());
    Ok(())
}
