//! The paper report (`cargo xtask paper-report`): every `paper_*` experiment's finished
//! episodes beside the paper's numbers (ALGORITHM.md 9.2), one section per figure, with
//! its plots. Runs are read from `RUNS/NAME/` (`run-benchmark NAME --out RUNS/NAME`),
//! partial ones too; a missing run is named with the command that makes it.

mod continual;
mod flops;

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::config::ExperimentConfig;
use crate::report::figures::{plot_curves, plot_distributions, plot_panels, Curve, Panel};
use crate::report::{confusion_counts, ReportError};
use crate::results::{median, EpisodeResult, ExperimentSummary};
use crate::setup::{episode_specs, RunError};

/// Why the paper report could not be written.
#[derive(Debug, Error)]
pub enum PaperError {
    /// A run's folder could not be read.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A file of the report could not be written.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// A run's config record is not a config.
    #[error("{path}: not a config record: {message}")]
    Record {
        /// The record.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
}

/// The paper's experiments, in report order.
pub const PAPER_EXPERIMENTS: [&str; 7] = [
    "paper_fig3",
    "paper_fig4_similar",
    "paper_fig5_policies",
    "paper_fig6_voting",
    "paper_fig7_fewshot",
    "paper_fig7_continual",
    "paper_fig8_flops",
];

/// One experiment's results folder, as far as it got.
#[derive(Debug, Clone)]
pub struct PaperRun {
    /// The folder.
    pub folder: PathBuf,
    /// The config the run recorded.
    pub config: ExperimentConfig,
    /// Its finished episodes, per condition name, in episode order.
    pub episodes: BTreeMap<String, Vec<EpisodeResult>>,
    /// The run's own summaries (`summary.json`) when it finished, else none.
    pub finished: Vec<ExperimentSummary>,
    /// For a sharded run not merged yet, its number of shards (its episodes are then
    /// the shards' finished ones).
    pub shards: Option<usize>,
}

impl PaperRun {
    /// The run of experiment `name` in `folder`, or `None` when it has not started (no
    /// config record there).
    pub fn load(folder: &Path, name: &str) -> Result<Option<Self>, PaperError> {
        let record = folder.join(format!("{name}.config.json"));
        let (config, episodes, shards) = match std::fs::read_to_string(&record) {
            Ok(text) => {
                let config = parse_record(&record, &text)?;
                let (_, episodes) = crate::results_folder::interim_summaries(&config, folder)?;
                (config, episodes, None)
            }
            Err(_) => match Self::load_shards(folder, name)? {
                Some(found) => found,
                None => return Ok(None),
            },
        };
        let mut by_condition: BTreeMap<String, Vec<EpisodeResult>> = BTreeMap::new();
        for e in episodes {
            by_condition.entry(e.condition.clone()).or_default().push(e);
        }
        let finished = std::fs::read_to_string(folder.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<Vec<ExperimentSummary>>(&t).ok())
            .unwrap_or_default();
        Ok(Some(Self {
            folder: folder.to_owned(),
            config,
            episodes: by_condition,
            finished,
            shards,
        }))
    }

    /// A sharded run not merged yet: the config its shards recorded (all the same) and
    /// every shard's finished episodes; `None` without shard records.
    #[allow(clippy::type_complexity)]
    fn load_shards(
        folder: &Path,
        name: &str,
    ) -> Result<Option<(ExperimentConfig, Vec<EpisodeResult>, Option<usize>)>, PaperError> {
        let records = crate::shard::shard_records(folder, name).unwrap_or_default();
        let Some((first, path)) = records.first() else {
            return Ok(None);
        };
        let read = |path: &Path| {
            std::fs::read_to_string(path).map_err(|e| PaperError::Record {
                path: path.to_owned(),
                message: e.to_string(),
            })
        };
        let text = read(path)?;
        if let Some((_, other)) = records
            .iter()
            .find(|(_, p)| read(p).ok() != Some(text.clone()))
        {
            return Err(PaperError::Record {
                path: other.clone(),
                message: format!("records another config than {}", path.display()),
            });
        }
        let config = parse_record(path, &text)?;
        let count = first.count();
        let mut episodes = Vec::new();
        for i in 0..count {
            let shard = crate::shard::Shard::new(i, count).expect("i < count");
            let results = shard.results_path(folder);
            episodes.extend(crate::results_folder::finished_episodes(&results, name)?);
        }
        episodes.sort_by_key(|e| (e.condition.clone(), e.episode));
        Ok(Some((config, episodes, Some(count))))
    }

    /// The episodes of condition `name` finished so far.
    pub fn condition(&self, name: &str) -> &[EpisodeResult] {
        self.episodes.get(name).map_or(&[], Vec::as_slice)
    }

    /// How many episodes condition `name` has in all.
    pub fn expected(&self, name: &str) -> usize {
        let objects = self.config.object_names(&[]);
        (self.config.evaluation.iter().position(|e| e.name == name))
            .map_or(0, |i| episode_specs(&self.config, i, &objects).len())
    }

    /// How many of condition `name`'s objects its finished episodes cover, as
    /// `" (N of M objects)"`, or nothing when they cover all: a partial run's figures
    /// may come from a few objects only (a shard of `N` dividing the object count
    /// evaluates whole objects).
    pub fn coverage(&self, name: &str) -> String {
        let objects = self.config.object_names(&[]);
        let Some(i) = self.config.evaluation.iter().position(|e| e.name == name) else {
            return String::new();
        };
        let all: BTreeSet<String> = (episode_specs(&self.config, i, &objects).into_iter())
            .map(|s| s.object)
            .collect();
        let seen: BTreeSet<&str> = self
            .condition(name)
            .iter()
            .map(|e| e.object.as_str())
            .collect();
        match seen.len() < all.len() {
            true => format!(" ({} of {} objects)", seen.len(), all.len()),
            false => String::new(),
        }
    }

    /// The condition's run time in minutes, when the run finished it: the wall time of
    /// the process that wrote its summary (a resumed run's last part only).
    fn minutes(&self, name: &str) -> Option<f64> {
        let label = format!("{}/{name}", self.config.name);
        (self.finished.iter())
            .find(|s| s.experiment == label || s.experiment == self.config.name)
            .map(|s| s.wall_secs / 60.0)
    }

    /// The sum of the condition's finished episodes' times in minutes (core-minutes
    /// with one thread per episode): known for partial, sharded and resumed runs alike.
    fn episode_minutes(&self, name: &str) -> f64 {
        self.condition(name)
            .iter()
            .map(|e| e.episode_secs)
            .sum::<f64>()
            / 60.0
    }

    /// Where and on what the run was measured (from its finished summaries).
    fn provenance(&self) -> String {
        if let Some(n) = self.shards {
            return format!(
                "a run in {n} shards, not merged yet: interim figures of the episodes its shards \
                 finished so far (`cargo xtask merge {}` once they are all done)",
                self.folder.display()
            );
        }
        match self.finished.first() {
            Some(s) => format!("commit {}, {}, {}", s.commit, s.machine, s.date),
            None => {
                "still running or killed: interim figures of the episodes finished so far".into()
            }
        }
    }
}

/// The config of the record `path` holding `text`.
fn parse_record(path: &Path, text: &str) -> Result<ExperimentConfig, PaperError> {
    serde_json::from_str(text).map_err(|e| PaperError::Record {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// The figures of one condition's episodes.
#[derive(Debug, Clone, Default)]
pub struct Figures {
    /// Episodes finished.
    pub episodes: usize,
    /// % correct (correct + correct_mlh).
    pub accuracy: f64,
    /// % of episodes that ended by convergence (a match), not a time-out.
    pub converged: f64,
    /// Median and mean matching steps.
    pub steps: (f64, f64),
    /// Median matching steps of the episodes that converged (the paper's "steps to
    /// convergence").
    pub steps_converged: Option<f64>,
    /// Median and mean rotation error over correct episodes, degrees.
    pub rotation: (Option<f64>, Option<f64>),
}

impl Figures {
    /// The figures of `episodes`.
    pub fn of(episodes: &[EpisodeResult]) -> Self {
        // The run's own summary figures, and the convergence ones it lacks.
        let summary = ExperimentSummary::from_episodes("", episodes, 0.0, 0.0, "");
        let converged_steps: Vec<f64> = (episodes.iter())
            .filter(|e| e.terminal_state == "match")
            .map(|e| e.matching_steps as f64)
            .collect();
        let converged = match episodes.len() {
            0 => 0.0,
            n => 100.0 * converged_steps.len() as f64 / n as f64,
        };
        Self {
            episodes: summary.episodes,
            accuracy: summary.accuracy_pct,
            converged,
            steps: (summary.median_match_steps, summary.mean_match_steps),
            steps_converged: median(&converged_steps),
            rotation: (
                summary.rotation_error_median_deg,
                summary.rotation_error_mean_deg,
            ),
        }
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("n/a".into(), |v| format!("{v:.digits$}"))
}

fn diff(ours: f64, paper: Option<f64>) -> String {
    paper.map_or("".into(), |p| format!("{:+.1}", ours - p))
}

/// The paper report of the runs in `runs` (`RUNS/NAME/` per experiment), written to
/// `out/PAPER.md` with its plots; `parameters` is the parameter count line of the
/// distant-agent model, when known. Returns the Markdown.
pub fn write_report(
    runs: &Path,
    out: &Path,
    parameters: Option<&str>,
) -> Result<String, PaperError> {
    std::fs::create_dir_all(out).map_err(|source| ReportError::Io {
        path: out.to_owned(),
        source,
    })?;
    let mut md = String::new();
    let _ = writeln!(md, "# The paper's experiments beside ours\n");
    let _ = writeln!(
        md,
        "The paper's numbers are ALGORITHM.md 9.2's (Monty HEAD publishes none of these experiments). \
         Each section reads `{}/NAME/`; a run still going is reported on the episodes it finished.\n",
        runs.display()
    );
    for name in PAPER_EXPERIMENTS {
        let folder = runs.join(name);
        let Some(run) = PaperRun::load(&folder, name)? else {
            let what = format!(
                "Not run yet: `cargo xtask run-benchmark {name} --out {}`",
                folder.display()
            );
            let _ = writeln!(md, "## {name}\n\n{what}\n");
            if name == "paper_fig8_flops" {
                let hint = flops::how_to_count_training(&folder);
                let _ = writeln!(md, "Note: {hint}.\n");
            }
            continue;
        };
        let _ = writeln!(
            md,
            "## {name}\n\n{}\n\nMeasured: {}.\n",
            run.config.description,
            run.provenance()
        );
        match name {
            "paper_fig3" => fig3(&run, out, &mut md)?,
            "paper_fig5_policies" => fig5(&run, out, &mut md)?,
            "paper_fig7_fewshot" => fewshot(&run, out, &mut md)?,
            "paper_fig7_continual" => continual::continual(&run, out, &mut md)?,
            "paper_fig8_flops" => flops::fig8(&run, out, &mut md)?,
            _ => plain(&run, out, &mut md)?,
        }
    }
    let _ = writeln!(md, "## Fig. 8: parameters\n");
    let _ = writeln!(
        md,
        "Parameters (paper: about 4 million): {}\n",
        parameters.unwrap_or("pass `--model FILE` (the paper_fig3 model) to count them")
    );
    crate::report::write_markdown(&out.join("PAPER.md"), &md)?;
    Ok(md)
}

/// The condition names of `run`, in config order.
fn names(run: &PaperRun) -> Vec<String> {
    run.config
        .evaluation
        .iter()
        .map(|e| e.name.clone())
        .collect()
}

/// The plots' category labels: each condition's name, marked when it has no episodes
/// yet (its bars are zeros, not measurements).
fn plot_labels(run: &PaperRun, names: &[String]) -> Vec<String> {
    (names.iter())
        .map(|n| match run.condition(n).is_empty() {
            true => format!("{n} (not run)"),
            false => n.clone(),
        })
        .collect()
}

/// The standard table: one row per condition with the paper's accuracy and median
/// rotation error beside ours where given.
fn table(run: &PaperRun, paper: &[(Option<f64>, Option<f64>, Option<f64>)], md: &mut String) {
    let _ = writeln!(md, "| condition | episodes | paper % | ours % | diff | paper median rot. err (deg) | ours median / mean (deg) | paper median steps to convergence | ours median steps: converged / all | converged % | episode time, sum (min) | run time (min) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (i, name) in names(run).iter().enumerate() {
        let f = Figures::of(run.condition(name));
        let (p_acc, p_rot, p_steps) = paper.get(i).copied().unwrap_or_default();
        if f.episodes == 0 {
            let _ = writeln!(
                md,
                "| {name} | 0 of {} | {} | not run yet | | {} | | {} | | | | |",
                run.expected(name),
                opt(p_acc, 1),
                opt(p_rot, 1),
                opt(p_steps, 0)
            );
            continue;
        }
        let _ = writeln!(
            md,
            "| {name} | {} of {}{} | {} | {:.2} | {} | {} | {} / {} | {} | {} / {:.0} | {:.1} | {:.1} | {} |",
            f.episodes,
            run.expected(name),
            run.coverage(name),
            opt(p_acc, 1),
            f.accuracy,
            diff(f.accuracy, p_acc),
            opt(p_rot, 1),
            opt(f.rotation.0, 2),
            opt(f.rotation.1, 2),
            opt(p_steps, 0),
            opt(f.steps_converged, 0),
            f.steps.0,
            f.converged,
            run.episode_minutes(name),
            opt(run.minutes(name), 1),
        );
    }
    md.push('\n');
}

/// Each condition's confusion matrix (named axes) and its wrong answers by name:
/// "true -> detected (count)".
fn confusions(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    for name in names(run) {
        if run.condition(&name).is_empty() {
            continue;
        }
        let file = format!("confusion-{}-{name}.png", run.config.name);
        crate::report::plot_confusion(&out.join(&file), run.condition(&name))?;
        let _ = writeln!(md, "![confusion of {name}]({file})\n");
        let (rows, columns, counts) = confusion_counts(run.condition(&name));
        let mut cells: Vec<(usize, String)> = Vec::new();
        for (r, row) in counts.iter().enumerate() {
            for (c, &k) in row.iter().enumerate() {
                if k > 0 && rows[r] != columns[c] {
                    cells.push((k, format!("{} -> {} ({k})", rows[r], columns[c])));
                }
            }
        }
        cells.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        let list: Vec<String> = cells.into_iter().map(|c| c.1).collect();
        let _ = writeln!(
            md,
            "Off-diagonal cells of `{name}` (true -> detected, most frequent first): {}\n",
            if list.is_empty() {
                "none".to_owned()
            } else {
                list.join(", ")
            }
        );
    }
    Ok(())
}

fn accuracy_panels(run: &PaperRun, paper_acc: &[Option<f64>]) -> (Vec<String>, Panel) {
    let names = names(run);
    let ours = names
        .iter()
        .map(|n| Figures::of(run.condition(n)).accuracy)
        .collect();
    let paper = (0..names.len())
        .map(|i| paper_acc.get(i).copied().flatten())
        .collect();
    let panel = Panel {
        y_desc: "% correct".into(),
        ours,
        paper,
        third: None,
    };
    (names, panel)
}

/// Fig. 3: accuracy and median rotation error beside the paper's, and the rotation
/// error distributions.
fn fig3(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    let paper = [
        (98.6, 0.0),
        (95.1, 3.0),
        (93.0, 4.5),
        (88.1, 6.0),
        (73.1, 7.0),
    ];
    let rows: Vec<_> = paper
        .iter()
        .map(|&(a, r)| (Some(a), Some(r), None))
        .collect();
    table(run, &rows, md);
    let (names, accuracy) = accuracy_panels(run, &paper.map(|p| Some(p.0)));
    let medians: Vec<Option<f64>> = paper.iter().map(|p| Some(p.1)).collect();
    let errors: Vec<Vec<f64>> = (names.iter())
        .map(|n| {
            run.condition(n)
                .iter()
                .filter_map(|e| e.rotation_error_deg)
                .collect()
        })
        .collect();
    let rotation = Panel {
        y_desc: "median rotation error (deg)".into(),
        ours: names
            .iter()
            .map(|n| Figures::of(run.condition(n)).rotation.0.unwrap_or(0.0))
            .collect(),
        paper: medians.clone(),
        third: None,
    };
    plot_panels(
        &out.join("fig3_accuracy.png"),
        "Fig. 3: accuracy and rotation error per condition",
        &plot_labels(run, &names),
        &[accuracy, rotation],
    )?;
    plot_distributions(
        &out.join("fig3_rotation_errors.png"),
        "Fig. 3: rotation errors of the correct episodes",
        "rotation error (deg)",
        &names,
        &errors,
        &medians,
    )?;
    let _ = writeln!(
        md,
        "![accuracy](fig3_accuracy.png) ![rotation errors](fig3_rotation_errors.png)\n"
    );
    confusions(run, out, md)?;
    Ok(())
}

/// The share of a condition's episodes that did not end by convergence; 0 for a
/// condition with no episodes yet.
fn timed_out_pct(f: &Figures) -> f64 {
    match f.episodes {
        0 => 0.0,
        _ => 100.0 - f.converged,
    }
}

/// Fig. 5: accuracy, steps and the share of time-outs beside the paper's.
fn fig5(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    let paper = |name: &str| match name {
        "surface_nohyp" => (Some(95.6), None, Some(30.0)),
        "surface_hyp" => (Some(96.4), None, Some(28.0)),
        _ => (None, None, None),
    };
    let rows: Vec<_> = names(run).iter().map(|n| paper(n)).collect();
    table(run, &rows, md);
    let names = names(run);
    let (_, accuracy) = accuracy_panels(run, &rows.iter().map(|r| r.0).collect::<Vec<_>>());
    let figures: Vec<Figures> = names
        .iter()
        .map(|n| Figures::of(run.condition(n)))
        .collect();
    let steps = Panel {
        y_desc: "median steps to convergence".into(),
        ours: figures
            .iter()
            .map(|f| f.steps_converged.unwrap_or(0.0))
            .collect(),
        paper: rows.iter().map(|r| r.2).collect(),
        third: None,
    };
    let converged = Panel {
        y_desc: "% ended by convergence".into(),
        ours: figures.iter().map(|f| f.converged).collect(),
        paper: vec![None; names.len()],
        third: Some((
            "% timed out".into(),
            figures.iter().map(timed_out_pct).collect(),
        )),
    };
    plot_panels(
        &out.join("fig5_policies.png"),
        "Fig. 5: model-based policies",
        &plot_labels(run, &names),
        &[accuracy, steps, converged],
    )?;
    let _ = writeln!(md, "![policies](fig5_policies.png)\n");
    confusions(run, out, md)?;
    Ok(())
}

/// Fig. 7a: accuracy and rotation error against the training rotations (log 2).
fn fewshot(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    let paper = |name: &str| match name {
        "rotations_1" => (Some(50.0), None, None),
        "rotations_8" => (Some(88.0), None, None),
        _ => (None, None, None),
    };
    let rows: Vec<_> = names(run).iter().map(|n| paper(n)).collect();
    table(run, &rows, md);
    let _ = writeln!(md, "The paper's rotation error after 8 rotations is a **mean**, 46 deg (the table's \"ours\" column gives median / mean).\n");
    let mut accuracy = Vec::new();
    let mut rotation = Vec::new();
    for eval in &run.config.evaluation {
        let Some(n) = eval.checkpoint else { continue };
        let f = Figures::of(run.condition(&eval.name));
        if f.episodes == 0 {
            continue;
        }
        accuracy.push((n as f64, f.accuracy));
        if let Some(m) = f.rotation.1 {
            rotation.push((n as f64, m));
        }
    }
    if accuracy.is_empty() {
        return Ok(());
    }
    let panels = [
        (
            "% correct".to_owned(),
            vec![
                Curve {
                    label: "ours".into(),
                    points: accuracy,
                    paper: false,
                },
                Curve {
                    label: "paper".into(),
                    points: vec![(1.0, 50.0), (8.0, 88.0)],
                    paper: true,
                },
            ],
        ),
        (
            "mean rotation error (deg)".to_owned(),
            vec![
                Curve {
                    label: "ours".into(),
                    points: rotation,
                    paper: false,
                },
                Curve {
                    label: "paper".into(),
                    points: vec![(8.0, 46.0)],
                    paper: true,
                },
            ],
        ),
    ];
    plot_curves(
        &out.join("fig7a_fewshot.png"),
        "Fig. 7a: few-shot learning",
        "training rotations",
        true,
        &panels,
    )?;
    let _ = writeln!(md, "![few-shot](fig7a_fewshot.png)\n");
    confusions(run, out, md)?;
    Ok(())
}

/// Experiments without numbers in the paper (Figs. 4 and 6): the table and the
/// confusions.
fn plain(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    table(run, &[], md);
    let (names, accuracy) = accuracy_panels(run, &[]);
    let figures: Vec<Figures> = names
        .iter()
        .map(|n| Figures::of(run.condition(n)))
        .collect();
    let steps = Panel {
        y_desc: "median steps".into(),
        ours: figures.iter().map(|f| f.steps.0).collect(),
        paper: vec![None; names.len()],
        third: None,
    };
    let file = format!("{}.png", run.config.name);
    plot_panels(
        &out.join(&file),
        &run.config.description,
        &plot_labels(run, &names),
        &[accuracy, steps],
    )?;
    let _ = writeln!(md, "![{}]({file})\n", run.config.name);
    confusions(run, out, md)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::episode;
    use crate::results::Performance;
    use crate::results_folder::config_json;

    /// A results folder of `config` holding `episodes` (as a run writes them).
    fn folder(root: &Path, config: &ExperimentConfig, episodes: &[EpisodeResult]) {
        let dir = root.join(&config.name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join(format!("{}.config.json", config.name)),
            config_json(config),
        )
        .unwrap();
        let lines: String = episodes
            .iter()
            .map(|e| serde_json::to_string(e).unwrap() + "\n")
            .collect();
        std::fs::write(dir.join("episodes.jsonl"), lines).unwrap();
    }

    fn shipped(name: &str) -> ExperimentConfig {
        let path = format!("{}/../../configs/{name}.toml", env!("CARGO_MANIFEST_DIR"));
        ExperimentConfig::load(Path::new(&path)).unwrap()
    }

    fn of(
        config: &ExperimentConfig,
        condition: &str,
        k: usize,
        object: &str,
        right: bool,
    ) -> EpisodeResult {
        let mut e = if right {
            episode(object, Some(object), Performance::Correct)
        } else {
            episode(object, Some("mug"), Performance::Confused)
        };
        e.experiment = config.name.clone();
        e.condition = condition.into();
        e.episode = k;
        e.rotation_error_deg = right.then_some(10.0 + k as f64);
        e.episode_secs = 30.0;
        e
    }

    #[test]
    fn the_report_sets_partial_runs_beside_the_paper_and_names_missing_ones() {
        let root = tempfile::tempdir().unwrap();
        let fewshot = shipped("paper_fig7_fewshot");
        // After 1 rotation 1 of 2 episodes right, after 8 both.
        let episodes = [
            of(&fewshot, "rotations_1", 0, "bowl", true),
            of(&fewshot, "rotations_1", 1, "banana", false),
            of(&fewshot, "rotations_8", 0, "bowl", true),
            of(&fewshot, "rotations_8", 1, "banana", true),
        ];
        folder(root.path(), &fewshot, &episodes);
        let mut continual = shipped("paper_fig7_continual");
        continual.evaluation[0].continual = Some(crate::config::ContinualConfig { every: 8 });
        let order = crate::config::task_order(&continual.object_names(&[]));
        // Object 0 is right after task 7 and wrong (taken by mug) after tasks 15 and 31;
        // object 1 is right after task 23, a row neither lowest nor last.
        let mut e0 = of(&continual, "after_task", 0, &order[0], true);
        e0.task = Some(7);
        let mut e1 = of(&continual, "after_task", 40, &order[0], false);
        e1.task = Some(15);
        let mut e2 = of(&continual, "after_task", 100, &order[1], true);
        e2.task = Some(23);
        let mut e3 = of(&continual, "after_task", 200, &order[0], false);
        e3.task = Some(31);
        folder(root.path(), &continual, &[e0, e1, e2, e3]);
        fig8_run(root.path());
        let out = root.path().join("report");
        let md = write_report(root.path(), &out, None).unwrap();
        assert!(
            md.contains("| rotations_1 | 2 of 385 (2 of 77 objects) | 50.0 | 50.00 | +0.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| rotations_8 | 2 of 385 (2 of 77 objects) | 88.0 | 100.00 | +12.0 |"),
            "{md}"
        );
        assert!(md.contains("banana -> mug (1)"), "{md}");
        // Two episodes of 30 s: one minute of episode time; no summary, no run time.
        assert!(md.contains("| 1.0 | n/a |"), "{md}");
        assert!(
            md.contains("Not run yet: `cargo xtask run-benchmark paper_fig3 --out"),
            "{md}"
        );
        assert!(md.contains("Lowest point: 0.00 % after task 16"), "{md}");
        // Every row of a short curve.
        assert!(md.contains("| 24 | 1 | 100.00 |"), "{md}");
        assert!(
            md.contains(&format!(
                "- {}: 1/1 after task 8 -> 0/1 after task 32; its wrong answers after task 8 \
                 (every evaluation since): mug (2)",
                order[0]
            )),
            "{md}"
        );
        check_fig8(&md);
        for png in [
            "fig8_inference_flops.png",
            "fig7a_fewshot.png",
            "fig7b_continual.png",
            "fig7b_matrix.png",
        ] {
            assert!(out.join(png).is_file(), "{png}");
        }
        assert_eq!(std::fs::read_to_string(out.join("PAPER.md")).unwrap(), md);
    }

    #[test]
    fn a_condition_not_run_yet_has_no_time_outs() {
        // Before, 100 - 0 % converged: a full bar of time-outs for nothing run.
        assert_eq!(timed_out_pct(&Figures::of(&[])), 0.0);
    }

    /// An unmerged sharded run is reported on its shards' finished episodes.
    #[test]
    fn a_sharded_run_not_merged_is_reported_on_its_shards_episodes() {
        let root = tempfile::tempdir().unwrap();
        let fewshot = shipped("paper_fig7_fewshot");
        let dir = root.path().join(&fewshot.name);
        std::fs::create_dir_all(&dir).unwrap();
        for i in 0..2 {
            let shard = crate::shard::Shard::new(i, 2).unwrap();
            std::fs::write(
                shard.config_path(&dir, &fewshot.name),
                config_json(&fewshot),
            )
            .unwrap();
            // Shard i holds episode i of rotations_1: episode 0 right, 1 wrong.
            let e = of(&fewshot, "rotations_1", i, "bowl", i == 0);
            let line = serde_json::to_string(&e).unwrap() + "\n";
            std::fs::write(shard.results_path(&dir), line).unwrap();
        }
        let md = write_report(root.path(), &root.path().join("report"), None).unwrap();
        assert!(md.contains("a run in 2 shards, not merged yet"), "{md}");
        assert!(
            md.contains("| rotations_1 | 2 of 385 (1 of 77 objects) | 50.0 | 50.00 | +0.0 |"),
            "{md}"
        );
        // Shards that recorded different configs are an error naming the file.
        let mut other = fewshot.clone();
        other.seed += 1;
        let second = crate::shard::Shard::new(1, 2)
            .unwrap()
            .config_path(&dir, &fewshot.name);
        std::fs::write(&second, config_json(&other)).unwrap();
        let err = write_report(root.path(), &root.path().join("report"), None).unwrap_err();
        assert!(err.to_string().contains("records another config"), "{err}");
    }

    /// A `paper_fig8_flops` run: `nohyp` with 2 counted episodes of 3.1e10 and 5.1e10
    /// FLOPs (k-d tree formula 2e10 more each), `hyp` with one counted episode of about
    /// 1.011e12 and one without counts, and a training of 2.1e11 (k-d 2.5e11) over 1078
    /// episodes.
    fn fig8_run(root: &Path) {
        let fig8 = shipped("paper_fig8_flops");
        let counts = |lm: u64| cmp_messages::flops::Flops {
            sensor_module: 1_000_000_000,
            lm,
            lm_search_grid: 10_000_000_000,
            lm_search_kd_tree: 30_000_000_000,
            motor: 1_000_000,
            ..Default::default()
        };
        let mut episodes = vec![
            of(&fig8, "nohyp", 0, "bowl", true),
            of(&fig8, "nohyp", 1, "banana", false),
            of(&fig8, "hyp", 0, "bowl", true),
            of(&fig8, "hyp", 1, "banana", true),
        ];
        episodes[0].flops = Some(counts(20_000_000_000));
        episodes[1].flops = Some(counts(40_000_000_000));
        episodes[2].flops = Some(counts(1_000_000_000_000));
        folder(root, &fig8, &episodes);
        let training = [crate::flops::TrainingFlops {
            model: "dist-77.bin".into(),
            objects: 77,
            episodes: 1078,
            flops: cmp_messages::flops::Flops {
                sensor_module: 10_000_000_000,
                learning: 150_000_000_000,
                learning_search_grid: 50_000_000_000,
                learning_search_kd_tree: 90_000_000_000,
                ..Default::default()
            },
        }];
        let path = crate::flops::in_results(&root.join(&fig8.name), &fig8.name);
        std::fs::write(path, serde_json::to_string(&training).unwrap()).unwrap();
    }

    /// The Fig. 8 tables of [`fig8_run`].
    fn check_fig8(md: &str) {
        let rows = [
            // 2.1e11 / 1078 = 1.948e8, 2.5e11 / 1078 = 2.319e8.
            "| dist-77.bin | 77 | 1078 | 2.100e11 | 2.500e11 | 1.948e8 | 2.319e8 |",
            // 75 x 1078 x 3 x 35e9 = 8.489e15, / 2.1e11 = 40,425, / 2.5e11 = 33,957.
            "| from scratch: 75 epochs x 1078 images x 3 x forward | 8.489e15 | 40,425x | 33,957x | 34,000x |",
            // 14e6 x 90 x 3 x 35e9 = 1.323e20, / 2.1e11 = 630 M, / 2.5e11 = 529.2 M.
            "| pre-trained: ImageNet-21k, 14 M images x 90 epochs x 3 x forward | 1.323e20 | 630,000,000x | 529,200,000x | 528,000,000x |",
            "; ours is 0.84x that (1.00x by the k-d tree formula).",
            // Means 4.1001e10 and 6.1001e10; 1 of 2 right.
            "| nohyp | 2 of 385 (2 of 77 objects) | 2 | 50.00 | 4.100e10 | 6.100e10 | 4.100e10 | 6.100e10 | yes / yes |",
            // One counted episode of 1e9 + 1e12 + 1e10 + 1e6.
            "| hyp | 2 of 385 (2 of 77 objects) | 1 | 100.00 | 1.011e12 | 1.031e12 | 1.011e12 | 1.031e12 | above / above |",
            "| part | training (sum) | nohyp (mean per episode) | hyp (mean per episode) |",
            "| lm | 0 | 3.000e10 | 1.000e12 |",
            "| learning_search_kd_tree | 9.000e10 | 0 | 0 |",
            "| total | 2.100e11 | 4.100e10 | 1.011e12 |",
            "| total (k-d tree formula) | 2.500e11 | 6.100e10 | 1.031e12 |",
        ];
        for row in rows {
            assert!(md.contains(row), "{row} missing from\n{md}");
        }
        assert!(!md.contains("FLOP counters are not built"), "{md}");
    }

    #[test]
    fn a_fig8_run_without_training_counts_says_how_to_get_them() {
        let root = tempfile::tempdir().unwrap();
        let fig8 = shipped("paper_fig8_flops");
        assert!(fig8.flops.count);
        let names: Vec<&str> = fig8.evaluation.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["nohyp", "hyp"]);
        assert_eq!(
            fig8.evaluation
                .iter()
                .map(|e| e.hypothesis_testing)
                .collect::<Vec<_>>(),
            [false, true]
        );
        // The same training as paper_fig3, so the two share its model file.
        assert_eq!(fig8.training, shipped("paper_fig3").training);
        folder(root.path(), &fig8, &[of(&fig8, "nohyp", 0, "bowl", true)]);
        let out = root.path().join("report");
        let md = write_report(root.path(), &out, None).unwrap();
        assert!(md.contains("Training not counted (no `"), "{md}");
        assert!(
            md.contains("paper_fig8_flops.training-flops.json`): the training is counted only when the run trains its model, so give it an empty models folder: `cargo xtask run-benchmark paper_fig8_flops --models-dir EMPTY_DIR --out"),
            "{md}"
        );
        assert!(md.contains("| from scratch: 75 epochs x 1078 images x 3 x forward | 8.489e15 | n/a | n/a | 34,000x |"), "{md}");
        // The episode carries no counts: no breakdown and no plot.
        assert!(
            md.contains("| nohyp | 1 of 385 (1 of 77 objects) | 0 | 100.00 | n/a |"),
            "{md}"
        );
        assert!(!md.contains("| part |"), "{md}");
        assert!(!out.join("fig8_inference_flops.png").exists());
        // A missing run names the command and the empty models folder.
        let md = write_report(&root.path().join("none"), &out, None).unwrap();
        assert!(
            md.contains("Not run yet: `cargo xtask run-benchmark paper_fig8_flops --out"),
            "{md}"
        );
        assert!(
            md.contains("Note: the training is counted only when"),
            "{md}"
        );
    }

    #[test]
    fn a_training_flops_file_that_is_not_one_is_an_error_naming_it() {
        let root = tempfile::tempdir().unwrap();
        let fig8 = shipped("paper_fig8_flops");
        folder(root.path(), &fig8, &[of(&fig8, "nohyp", 0, "bowl", true)]);
        let path = crate::flops::in_results(&root.path().join(&fig8.name), &fig8.name);
        std::fs::write(&path, "{\"model\": 3}").unwrap();
        let err = write_report(root.path(), &root.path().join("report"), None).unwrap_err();
        let message = err.to_string();
        assert!(message.contains(&path.display().to_string()), "{message}");
        assert!(
            message.contains("not a list of trainings' operation counts"),
            "{message}"
        );
    }
}
