//! The FLOPs section of the paper report (the paper's Fig. 8; ALGORITHM.md 8.8, 8.10):
//! the training's counts beside the ViT-B/16 trainings the paper compares them with,
//! each condition's inference counts per episode against Fig. 8b's axis, the counts by
//! module, and a plot of the per-episode counts.

use std::fmt::Write as _;
use std::path::Path;

use cmp_messages::flops::Flops;

use super::{Figures, PaperError, PaperRun};
use crate::flops::TrainingFlops;
use crate::report::figures::plot_log_distributions;
use crate::results::{median, EpisodeResult};

/// FLOPs of one ViT-B/16 forward pass at 224 x 224 (8.10's assumption).
pub const VIT_FORWARD: f64 = 35e9;
/// A ViT-B/16 trained from scratch on our 1078 training images (77 objects x 14
/// rotations) for 75 epochs, 3 forward passes' worth per image (forward and backward).
pub const VIT_FROM_SCRATCH: f64 = 75.0 * 1078.0 * 3.0 * VIT_FORWARD;
/// A ViT-B/16's ImageNet-21k pre-training: 14 M images x 90 epochs x 3 forward passes.
pub const VIT_PRE_TRAINING: f64 = 14e6 * 90.0 * 3.0 * VIT_FORWARD;
/// The paper's ratios of those to Monty's training FLOPs.
const PAPER_RATIOS: [f64; 2] = [34_000.0, 528_000_000.0];
/// Monty's training FLOPs as the paper's ratios put them (8.10's estimate).
const PAPER_TRAINING_ESTIMATE: f64 = 2.5e11;
/// Fig. 8b's y axis: the range of its per-episode inference FLOPs.
pub const FIG8B_RANGE: (f64, f64) = (4e9, 5e11);

fn sci(v: f64) -> String {
    if v == 0.0 {
        "0".to_owned()
    } else {
        format!("{v:.3e}")
    }
}

/// `v` rounded, with thousands separators: `34,000`.
fn grouped(v: f64) -> String {
    let digits = format!("{:.0}", v.round());
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// How to get the training counted: train afresh, into an empty models folder.
pub(crate) fn how_to_count_training(folder: &Path) -> String {
    format!(
        "the training is counted only when the run trains its model, so give it an empty models \
         folder: `cargo xtask run-benchmark paper_fig8_flops --models-dir EMPTY_DIR --out {}`",
        folder.display()
    )
}

/// Writes the section of `run` into `md`, with its plot in `out`.
pub(crate) fn fig8(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    let _ = writeln!(
        md,
        "Counting walks every neighbour query a second time, so this run's step times are \
         not comparable with uncounted runs'.\n"
    );
    if !run.config.flops.count {
        let _ = writeln!(
            md,
            "This run did not count FLOPs (its config lacks `[flops] count = true`).\n"
        );
    }
    let training = training_flops(run)?;
    let total = training.as_ref().map(|t| {
        let mut sum = Flops::default();
        t.iter().for_each(|t| sum.add(&t.flops));
        sum
    });
    match &training {
        Some(t) => training_table(t, md),
        None => {
            let _ = writeln!(
                md,
                "Training not counted (no `{}`): {}.\n",
                crate::flops::in_results(&run.folder, &run.config.name).display(),
                how_to_count_training(&run.folder)
            );
        }
    }
    vit_comparison(total.as_ref(), md);
    inference_table(run, md);
    breakdown(run, total.as_ref(), md);
    plot(run, out, md)
}

/// The run's training counts, `None` when it wrote none (a file that is there but cannot
/// be read, or is not such a list, is an error naming it).
fn training_flops(run: &PaperRun) -> Result<Option<Vec<TrainingFlops>>, PaperError> {
    let path = crate::flops::in_results(&run.folder, &run.config.name);
    let training = crate::flops::read_training(&path)?;
    Ok((!training.is_empty()).then_some(training))
}

/// One row per trained model file, and their sum when there are several.
fn training_table(training: &[TrainingFlops], md: &mut String) {
    let _ = writeln!(
        md,
        "Training (the sum over its episodes, 8.8):\n\n\
         | model | objects | episodes | FLOPs (ours) | FLOPs (k-d tree formula) | per episode (ours) | per episode (k-d tree formula) |\n\
         |---|---|---|---|---|---|---|"
    );
    let row = |md: &mut String, model: &str, objects: String, episodes: usize, f: &Flops| {
        let per = |v: u64| sci(v as f64 / episodes.max(1) as f64);
        let _ = writeln!(
            md,
            "| {model} | {objects} | {episodes} | {} | {} | {} | {} |",
            sci(f.total() as f64),
            sci(f.total_kd_tree() as f64),
            per(f.total()),
            per(f.total_kd_tree())
        );
    };
    let mut sum = Flops::default();
    for t in training {
        row(md, &t.model, t.objects.to_string(), t.episodes, &t.flops);
        sum.add(&t.flops);
    }
    if training.len() > 1 {
        let episodes = training.iter().map(|t| t.episodes).sum();
        row(md, "all", String::new(), episodes, &sum);
    }
    md.push('\n');
}

/// The ViT-B/16 trainings the paper compares with, their ratios to our training (when
/// counted) beside the paper's, and 8.10's estimate of Monty's training.
fn vit_comparison(training: Option<&Flops>, md: &mut String) {
    let _ = writeln!(
        md,
        "Beside a ViT-B/16, assuming (8.10) about 35 GFLOPs ({}) per forward pass at 224 x 224 \
         and 3 forward passes' worth per training image (forward and backward):\n\n\
         | ViT-B/16 training | FLOPs | ViT / ours | ViT / ours (k-d tree formula) | paper: ViT / Monty |\n\
         |---|---|---|---|---|",
        sci(VIT_FORWARD)
    );
    let vits = [
        (
            "from scratch: 75 epochs x 1078 images x 3 x forward",
            VIT_FROM_SCRATCH,
        ),
        (
            "pre-trained: ImageNet-21k, 14 M images x 90 epochs x 3 x forward",
            VIT_PRE_TRAINING,
        ),
    ];
    let ratio = |vit: f64, ours: Option<u64>| match ours {
        Some(o) if o > 0 => format!("{}x", grouped(vit / o as f64)),
        _ => "n/a".to_owned(),
    };
    for ((what, vit), paper) in vits.into_iter().zip(PAPER_RATIOS) {
        let _ = writeln!(
            md,
            "| {what} | {} | {} | {} | {}x |",
            sci(vit),
            ratio(vit, training.map(Flops::total)),
            ratio(vit, training.map(Flops::total_kd_tree)),
            grouped(paper)
        );
    }
    let _ = write!(
        md,
        "\nThe paper's ratios put Monty's training at roughly {} FLOPs ({} / {} = {}, {} / {} = {}; \
         an estimate, not a published figure)",
        sci(PAPER_TRAINING_ESTIMATE),
        sci(VIT_FROM_SCRATCH),
        grouped(PAPER_RATIOS[0]),
        sci(VIT_FROM_SCRATCH / PAPER_RATIOS[0]),
        sci(VIT_PRE_TRAINING),
        grouped(PAPER_RATIOS[1]),
        sci(VIT_PRE_TRAINING / PAPER_RATIOS[1]),
    );
    match training {
        Some(t) => {
            let _ = writeln!(
                md,
                "; ours is {:.2}x that ({:.2}x by the k-d tree formula).\n",
                t.total() as f64 / PAPER_TRAINING_ESTIMATE,
                t.total_kd_tree() as f64 / PAPER_TRAINING_ESTIMATE
            );
        }
        None => md.push_str(".\n\n"),
    }
}

/// The episodes of `name` that carry counts, with their counts.
fn counted(run: &PaperRun, name: &str) -> Vec<Flops> {
    run.condition(name).iter().filter_map(|e| e.flops).collect()
}

/// Where a per-episode count falls against Fig. 8b's axis.
fn in_range(v: f64) -> &'static str {
    match v {
        v if v < FIG8B_RANGE.0 => "below",
        v if v > FIG8B_RANGE.1 => "above",
        _ => "yes",
    }
}

/// Per condition the mean and median inference FLOPs per episode (ours and by the k-d
/// tree formula), the accuracy, and whether the mean is within Fig. 8b's axis.
fn inference_table(run: &PaperRun, md: &mut String) {
    let _ = writeln!(
        md,
        "Inference (per episode, 8.8; Fig. 8b's axis spans {} to {}; one ViT-B/16 forward pass \
         is {}):\n\n\
         | condition | episodes | counted | % correct | mean FLOPs (ours) | mean FLOPs (k-d tree formula) | median (ours) | median (k-d tree formula) | mean within Fig. 8b's axis (ours / k-d) |\n\
         |---|---|---|---|---|---|---|---|---|",
        sci(FIG8B_RANGE.0),
        sci(FIG8B_RANGE.1),
        sci(VIT_FORWARD)
    );
    for name in super::names(run) {
        let episodes: &[EpisodeResult] = run.condition(&name);
        let flops = counted(run, &name);
        let ours: Vec<f64> = flops.iter().map(|f| f.total() as f64).collect();
        let kd: Vec<f64> = flops.iter().map(|f| f.total_kd_tree() as f64).collect();
        let cell = |v: Option<f64>| v.map_or_else(|| "n/a".to_owned(), sci);
        let (mean_ours, mean_kd) = (crate::results::mean(&ours), crate::results::mean(&kd));
        let within = match (mean_ours, mean_kd) {
            (Some(o), Some(k)) => format!("{} / {}", in_range(o), in_range(k)),
            _ => "n/a".to_owned(),
        };
        let accuracy = match episodes.is_empty() {
            true => "n/a".to_owned(),
            false => format!("{:.2}", Figures::of(episodes).accuracy),
        };
        let _ = writeln!(
            md,
            "| {name} | {} of {}{} | {} | {accuracy} | {} | {} | {} | {} | {within} |",
            episodes.len(),
            run.expected(&name),
            run.coverage(&name),
            flops.len(),
            cell(mean_ours),
            cell(mean_kd),
            cell(median(&ours)),
            cell(median(&kd)),
        );
    }
    md.push('\n');
}

/// The counts by module (`Flops::parts`): the training's sum, and each condition's mean
/// per counted episode.
fn breakdown(run: &PaperRun, training: Option<&Flops>, md: &mut String) {
    let mut columns: Vec<(String, Vec<f64>)> = Vec::new();
    if let Some(t) = training {
        columns.push(("training (sum)".into(), values(t, 1.0)));
    }
    for name in super::names(run) {
        let flops = counted(run, &name);
        if flops.is_empty() {
            continue;
        }
        let mut sum = Flops::default();
        flops.iter().for_each(|f| sum.add(f));
        columns.push((
            format!("{name} (mean per episode)"),
            values(&sum, flops.len() as f64),
        ));
    }
    if columns.is_empty() {
        return;
    }
    let header: Vec<&str> = columns.iter().map(|c| c.0.as_str()).collect();
    let _ = writeln!(
        md,
        "By module (`Flops`; `*_grid` is our own search, `*_kd_tree` the k-d tree formula for \
         the same queries; each total takes one of the two):\n\n| part | {} |\n|---|{}",
        header.join(" | "),
        "---|".repeat(columns.len())
    );
    let labels = Flops::default().parts().map(|p| p.0);
    let rows = labels
        .iter()
        .copied()
        .chain(["total", "total (k-d tree formula)"]);
    for (i, label) in rows.enumerate() {
        let cells: Vec<String> = columns.iter().map(|c| sci(c.1[i])).collect();
        let _ = writeln!(md, "| {label} | {} |", cells.join(" | "));
    }
    md.push('\n');
}

/// The parts of `f`, then its two totals, each divided by `n`.
fn values(f: &Flops, n: f64) -> Vec<f64> {
    (f.parts().iter().map(|p| p.1))
        .chain([f.total(), f.total_kd_tree()])
        .map(|v| v as f64 / n)
        .collect()
}

/// The per-episode inference FLOPs of each counted condition, both counts, on a log axis
/// with Fig. 8b's range shaded.
fn plot(run: &PaperRun, out: &Path, md: &mut String) -> Result<(), PaperError> {
    let mut categories = Vec::new();
    let mut values = Vec::new();
    for name in super::names(run) {
        let flops = counted(run, &name);
        if flops.is_empty() {
            continue;
        }
        categories.push(format!("{name}: ours"));
        values.push(flops.iter().map(|f| f.total() as f64).collect());
        categories.push(format!("{name}: k-d tree"));
        values.push(flops.iter().map(|f| f.total_kd_tree() as f64).collect());
    }
    if categories.is_empty() {
        return Ok(());
    }
    let file = "fig8_inference_flops.png";
    plot_log_distributions(
        &out.join(file),
        (
            "Fig. 8b: inference FLOPs per episode",
            "box: quartiles, line: median, whiskers: 5-95 %; shaded: Fig. 8b's axis, 4e9 to 5e11",
        ),
        "FLOPs per episode",
        &categories,
        &values,
        Some(FIG8B_RANGE),
    )?;
    let _ = writeln!(md, "![inference FLOPs]({file})\n");
    Ok(())
}
