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
    let tree = provenance::commit(&crate::run_benchmark::workspace_root());
    described_commit(env!("TBS_BUILD_COMMIT"), &tree)
}

/// The commit the binary was built from (`build`, from `build.rs`), and the checkout it
/// runs in (`tree`) when that differs: the figures belong to the binary's code.
fn described_commit(build: &str, tree: &str) -> String {
    match (build, tree) {
        ("unknown", tree) => tree.to_owned(),
        (build, tree) if tree == build || tree == "unknown" => build.to_owned(),
        (build, tree) => format!("{build} (run in a checkout at {tree})"),
    }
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

#[cfg(test)]
mod tests {
    use super::described_commit;

    #[test]
    fn the_commit_is_the_binarys_and_a_checkout_that_moved_on_is_named_beside_it() {
        assert_eq!(
            described_commit("7a01825aaaaa", "7a01825aaaaa"),
            "7a01825aaaaa"
        );
        assert_eq!(
            described_commit("7a01825aaaaa", "0831942bbbbb"),
            "7a01825aaaaa (run in a checkout at 0831942bbbbb)"
        );
        assert_eq!(described_commit("7a01825aaaaa", "unknown"), "7a01825aaaaa");
        assert_eq!(described_commit("unknown", "0831942bbbbb"), "0831942bbbbb");
        // The binary built at this checkout reports it.
        let here = provenance::commit(&crate::run_benchmark::workspace_root());
        if here != "unknown" && !here.ends_with("-dirty") {
            assert_eq!(env!("TBS_BUILD_COMMIT").trim_end_matches("-dirty"), here);
        }
    }
}
