//! The continual-learning section of the paper report (the paper's Fig. 7b): accuracy
//! on the objects learned so far against the task, the task x object accuracy matrix,
//! and the objects that lose episodes as later tasks arrive, with the objects that took
//! them.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use super::{PaperError, PaperRun};
use crate::config::task_order;
use crate::report::figures::{plot_curves, plot_heat_map as heat_map, Curve};
use crate::results::EpisodeResult;

fn correct(e: &EpisodeResult) -> bool {
    e.performance.is_correct()
}

/// An object's accuracy at one evaluated task: (correct, episodes).
type Tally = (usize, usize);

/// Writes the section of `run` (its first continual condition) into `md`, with its
/// plots in `out`.
pub(crate) fn continual(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    let Some(eval) = run.config.evaluation.iter().find(|e| e.continual.is_some()) else {
        let _ = writeln!(md, "No continual condition in this run.\n");
        return Ok(());
    };
    let episodes = run.condition(&eval.name);
    let order = task_order(&run.config.object_names(&[]));
    let every = eval.continual.map_or(1, |c| c.every);
    let cells = tally(episodes);
    let _ = writeln!(
        md,
        "{} of {} episodes finished; evaluated after every {}{} task and the last.\n",
        episodes.len(),
        run.expected(&eval.name),
        every,
        match every {
            1 => "",
            2 => "nd",
            3 => "rd",
            _ => "th",
        }
    );
    if cells.is_empty() {
        return Ok(());
    }
    let curve = curve_table(&cells, md);
    let points: Vec<(f64, f64)> = curve.iter().map(|&(t, a, _)| ((t + 1) as f64, a)).collect();
    plot_curves(
        &out.join("fig7b_continual.png"),
        "Fig. 7b: accuracy on the objects learned so far",
        "tasks learned (objects)",
        false,
        &[(
            "% correct".into(),
            vec![Curve {
                label: "ours".into(),
                points,
                paper: false,
            }],
        )],
    )?;
    let tasks: Vec<usize> = cells.keys().copied().collect();
    let rows: Vec<String> = tasks.iter().map(|t| format!("after {}", t + 1)).collect();
    let values: Vec<Vec<Option<f64>>> = (tasks.iter())
        .map(|t| {
            order
                .iter()
                .map(|o| {
                    cells[t]
                        .get(o.as_str())
                        .map(|&(c, n)| c as f64 / n.max(1) as f64)
                })
                .collect()
        })
        .collect();
    heat_map(
        &out.join("fig7b_matrix.png"),
        "Fig. 7b: accuracy per task (rows) and object (columns, task order)",
        "white 0 %, dark blue 100 %; blank: not learned yet",
        (&rows, &order),
        &values,
    )?;
    let _ = writeln!(
        md,
        "![curve](fig7b_continual.png) ![matrix](fig7b_matrix.png)\n"
    );
    losses(episodes, &cells, md);
    Ok(())
}

/// task -> object -> (correct, episodes).
fn tally(episodes: &[EpisodeResult]) -> BTreeMap<usize, BTreeMap<&str, Tally>> {
    let mut cells: BTreeMap<usize, BTreeMap<&str, Tally>> = BTreeMap::new();
    for e in episodes {
        let Some(task) = e.task else { continue };
        let t = cells
            .entry(task)
            .or_default()
            .entry(e.object.as_str())
            .or_default();
        t.0 += usize::from(correct(e));
        t.1 += 1;
    }
    cells
}

/// Per evaluated task (task, % correct, episodes); writes them as a table (beyond
/// [`ALL_ROWS`] evaluations every 8th, the lowest and the last), and the lowest point.
fn curve_table(
    cells: &BTreeMap<usize, BTreeMap<&str, Tally>>,
    md: &mut String,
) -> Vec<(usize, f64, usize)> {
    let curve: Vec<(usize, f64, usize)> = (cells.iter())
        .map(|(&t, objects)| {
            let (c, n) = objects.values().fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
            (t, 100.0 * c as f64 / n.max(1) as f64, n)
        })
        .collect();
    let _ = writeln!(
        md,
        "| after task (objects learned) | episodes | % correct |\n|---|---|---|"
    );
    let lowest = curve.iter().min_by(|a, b| a.1.total_cmp(&b.1)).copied();
    for (i, &(t, acc, n)) in curve.iter().enumerate() {
        let shown = curve.len() <= ALL_ROWS
            || i % 8 == 0
            || i + 1 == curve.len()
            || Some((t, acc, n)) == lowest;
        if shown {
            let _ = writeln!(md, "| {} | {n} | {acc:.2} |", t + 1);
        }
    }
    if let Some((t, acc, _)) = lowest {
        let _ = writeln!(
            md,
            "\nLowest point: {acc:.2} % after task {} ({} objects).\n",
            t + 1,
            t + 1
        );
    }
    curve
}

/// Evaluations up to which the curve's table has a row for each.
const ALL_ROWS: usize = 16;

/// The objects whose accuracy at the last evaluated task is below their first, with the
/// objects their wrong answers named at every evaluation after their first.
fn losses(
    episodes: &[EpisodeResult],
    cells: &BTreeMap<usize, BTreeMap<&str, Tally>>,
    md: &mut String,
) {
    let Some((&last, final_cells)) = cells.iter().next_back() else {
        return;
    };
    let mut lines = Vec::new();
    for (&object, &(c_last, n_last)) in final_cells {
        let Some((&first, first_cells)) = cells.iter().find(|(_, o)| o.contains_key(object)) else {
            continue;
        };
        let (c0, n0) = first_cells[object];
        let (a0, a1) = (
            c0 as f64 / n0.max(1) as f64,
            c_last as f64 / n_last.max(1) as f64,
        );
        if a1 >= a0 || first == last {
            continue;
        }
        let mut takers: BTreeMap<&str, usize> = BTreeMap::new();
        for e in episodes {
            if e.object == object && e.task.is_some_and(|t| t > first) && !correct(e) {
                *takers
                    .entry(e.detected_object.as_deref().unwrap_or("none"))
                    .or_default() += 1;
            }
        }
        let takers: Vec<String> = takers.iter().map(|(o, k)| format!("{o} ({k})")).collect();
        lines.push(format!(
            "- {object}: {c0}/{n0} after task {} -> {c_last}/{n_last} after task {}; its wrong \
             answers after task {} (every evaluation since): {}",
            first + 1,
            last + 1,
            first + 1,
            takers.join(", ")
        ));
    }
    let _ = writeln!(
        md,
        "Objects that lose episodes as later tasks arrive ({}):\n{}\n",
        lines.len(),
        if lines.is_empty() {
            "none".to_owned()
        } else {
            lines.join("\n")
        }
    );
}
