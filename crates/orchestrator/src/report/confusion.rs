//! The confusion matrix: true object x detected object counts and their PNG plot.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::plot::{
    bold_font, draw_header, font, input_error, render_png, shorten, text_width, Canvas, DrawResult,
    GREY, HEADER_PX,
};
use super::ReportError;
use crate::results::EpisodeResult;

/// The label of the last column of [`confusion_counts`]: episodes with no detected object.
pub const NO_DETECTION_LABEL: &str = "none";

/// Up to this many objects the matrix shows names and counts.
const MAX_COUNTED_OBJECTS: usize = 20;
/// Up to this many objects (the 77 YCB objects) the axes carry names in a small font,
/// without counts in the cells; above it, indices.
const MAX_NAMED_OBJECTS: usize = 80;
/// Longest object name shown on a named matrix.
const MAX_LABEL_CHARS: usize = 24;
/// Lightest and darkest shade of a non-zero cell.
const LIGHT: RGBColor = RGBColor(198, 219, 239);
const DARK: RGBColor = RGBColor(8, 48, 107);

/// Counts episodes by true object (rows) and detected object (columns).
///
/// Returns `(true_labels, detected_labels, counts)`: `true_labels` are the episodes'
/// objects, sorted; `detected_labels` are the same objects in the same order (so the
/// diagonal holds the right detections), then detected objects that were never a target,
/// sorted, then [`NO_DETECTION_LABEL`] for episodes without a detected object.
/// `counts[row][column]` is the number of episodes of `true_labels[row]` detected as
/// `detected_labels[column]`. No episodes give three empty vectors.
pub fn confusion_counts(episodes: &[EpisodeResult]) -> (Vec<String>, Vec<String>, Vec<Vec<usize>>) {
    if episodes.is_empty() {
        return (Vec::new(), Vec::new(), Vec::new());
    }
    let true_labels: Vec<String> = episodes
        .iter()
        .map(|e| e.object.clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let row_of: HashMap<&str, usize> = true_labels
        .iter()
        .enumerate()
        .map(|(i, l)| (l.as_str(), i))
        .collect();
    let extra: BTreeSet<&str> = episodes
        .iter()
        .filter_map(|e| e.detected_object.as_deref())
        .filter(|d| !row_of.contains_key(d))
        .collect();
    let mut detected_labels = true_labels.clone();
    detected_labels.extend(extra.into_iter().map(str::to_owned));
    let column_of: HashMap<&str, usize> = detected_labels
        .iter()
        .enumerate()
        .map(|(i, l)| (l.as_str(), i))
        .collect();
    let none_column = detected_labels.len();
    let mut counts = vec![vec![0; none_column + 1]; true_labels.len()];
    for episode in episodes {
        let row = row_of[episode.object.as_str()];
        let column = episode
            .detected_object
            .as_deref()
            .map_or(none_column, |d| column_of[d]);
        counts[row][column] += 1;
    }
    detected_labels.push(NO_DETECTION_LABEL.to_owned());
    (true_labels, detected_labels, counts)
}

/// The fill of a cell holding `count` out of a maximum `max_count`: white for 0, then
/// from light to dark blue, so a single confusion is visible next to a full diagonal.
fn shade(count: usize, max_count: usize) -> RGBColor {
    if count == 0 {
        return WHITE;
    }
    let t = if max_count > 1 {
        (count - 1) as f64 / (max_count - 1) as f64
    } else {
        1.0
    };
    let mix = |a: u8, b: u8| (a as f64 + t.clamp(0.0, 1.0) * (b as f64 - a as f64)).round() as u8;
    RGBColor(
        mix(LIGHT.0, DARK.0),
        mix(LIGHT.1, DARK.1),
        mix(LIGHT.2, DARK.2),
    )
}

/// Pixel layout of the matrix plot.
#[derive(Debug, Clone, Copy)]
struct Layout {
    /// Whether the axes carry names (else indices).
    named: bool,
    /// Whether the cells carry their counts (small matrices).
    counts: bool,
    cell_px: i32,
    /// Top-left corner of the matrix.
    left: i32,
    top: i32,
    rows: i32,
    columns: i32,
    /// Every `tick_step`-th row and column is labelled (1 when named).
    tick_step: usize,
    /// Width of the widest row label.
    row_label_px: i32,
    /// Length of the longest (vertical) column label.
    column_label_px: i32,
    width: u32,
    height: u32,
}

impl Layout {
    fn new(
        path: &Path,
        true_labels: &[String],
        detected_labels: &[String],
    ) -> Result<Self, ReportError> {
        let within = |max: usize| true_labels.len() <= max && detected_labels.len() <= max + 1;
        let (named, counts) = (within(MAX_NAMED_OBJECTS), within(MAX_COUNTED_OBJECTS));
        let longest = true_labels.len().max(detected_labels.len()).max(1) as i32;
        let cell_px = match (counts, named) {
            (true, _) => 40,
            (false, true) => 14,
            (false, false) => (1000 / longest).clamp(4, 14),
        };
        let tick_step = if named {
            1
        } else {
            5 * (30 / (5 * cell_px as usize)).max(1)
        };
        let label_style = label_style(named, counts);
        let mut row_label_px = 0;
        let mut column_label_px = text_width(path, NO_DETECTION_LABEL, &label_style)?;
        for (index, label) in true_labels.iter().enumerate() {
            row_label_px = row_label_px.max(text_width(
                path,
                &axis_label(label, index, named),
                &label_style,
            )?);
        }
        if named {
            for label in detected_labels {
                column_label_px = column_label_px.max(text_width(
                    path,
                    &axis_label(label, 0, true),
                    &label_style,
                )?);
            }
        }
        let (rows, columns) = (true_labels.len() as i32, detected_labels.len() as i32);
        let left = 20 + 24 + row_label_px as i32 + 10;
        let right = 30 + 22 + 60;
        let needed = left + columns * cell_px + right;
        let width = needed.max(760);
        let left = left + (width - needed) / 2;
        let top = HEADER_PX as i32 + 20;
        let height = top + rows * cell_px + 10 + column_label_px as i32 + 12 + 24 + 16;
        Ok(Self {
            named,
            counts,
            cell_px,
            left,
            top,
            rows,
            columns,
            tick_step,
            row_label_px: row_label_px as i32,
            column_label_px: column_label_px as i32,
            width: width as u32,
            height: height as u32,
        })
    }

    fn right(&self) -> i32 {
        self.left + self.columns * self.cell_px
    }

    fn bottom(&self) -> i32 {
        self.top + self.rows * self.cell_px
    }

    /// The top-left corner of cell (`row`, `column`).
    fn cell(&self, row: usize, column: usize) -> (i32, i32) {
        (
            self.left + column as i32 * self.cell_px,
            self.top + row as i32 * self.cell_px,
        )
    }
}

fn label_style(named: bool, counts: bool) -> TextStyle<'static> {
    font(match (counts, named) {
        (true, _) => 14,
        (false, true) => 10,
        (false, false) => 11,
    })
}

/// An axis label: the shortened name on a named matrix, else the index.
fn axis_label(label: &str, index: usize, named: bool) -> String {
    if named {
        shorten(label, MAX_LABEL_CHARS)
    } else {
        index.to_string()
    }
}

/// Writes a PNG confusion matrix of `episodes` to `path`: true objects as rows, detected
/// objects as columns plus a [`NO_DETECTION_LABEL`] column, cells shaded by count. Up to
/// 20 objects the axes carry (shortened) names and the cells their counts; up to 80 (the
/// 77 YCB objects) names in a small font; above that the indices of the sorted names
/// (see [`confusion_counts`]).
pub fn plot_confusion(path: &Path, episodes: &[EpisodeResult]) -> Result<(), ReportError> {
    if episodes.is_empty() {
        return Err(input_error(path, "no episodes for a confusion matrix"));
    }
    let (true_labels, detected_labels, counts) = confusion_counts(episodes);
    let layout = Layout::new(path, &true_labels, &detected_labels)?;
    let diagonal: usize = counts
        .iter()
        .enumerate()
        .map(|(row, counts)| counts[row])
        .sum();
    let scopes: BTreeSet<String> = episodes
        .iter()
        .map(|e| format!("{}/{}", e.experiment, e.condition))
        .collect();
    let scope = match scopes.len() {
        1 => scopes.into_iter().next().unwrap_or_default(),
        n => format!("{n} conditions"),
    };
    let subtitle = format!(
        "{scope}: {} episodes, {diagonal} ({:.1} %) detected as their true object",
        episodes.len(),
        100.0 * diagonal as f64 / episodes.len() as f64
    );
    render_png(path, (layout.width, layout.height), |root| {
        draw_header(root, "Confusion matrix", &subtitle)?;
        draw_cells(root, &layout, &counts)?;
        draw_axis_labels(root, &layout, &true_labels, &detected_labels)?;
        draw_colour_bar(
            root,
            &layout,
            counts.iter().flatten().copied().max().unwrap_or(0),
        )
    })
}

fn draw_cells(root: &Canvas<'_>, layout: &Layout, counts: &[Vec<usize>]) -> DrawResult {
    let max_count = counts.iter().flatten().copied().max().unwrap_or(0);
    let size = layout.cell_px;
    if !layout.named {
        draw_index_grid(root, layout)?;
    }
    for (row, row_counts) in counts.iter().enumerate() {
        for (column, &count) in row_counts.iter().enumerate() {
            if count == 0 && !layout.named {
                // Leave the index grid visible; the canvas is white already.
                continue;
            }
            let (x, y) = layout.cell(row, column);
            root.draw(&Rectangle::new(
                [(x, y), (x + size, y + size)],
                shade(count, max_count).filled(),
            ))?;
            if layout.named {
                root.draw(&Rectangle::new(
                    [(x, y), (x + size, y + size)],
                    RGBColor(220, 220, 220),
                ))?;
            }
            if layout.counts && count > 0 {
                // White on the darker half of the scale.
                let colour = if count as f64 > 0.45 * max_count as f64 {
                    WHITE
                } else {
                    BLACK
                };
                let style = bold_font(14)
                    .color(&colour)
                    .pos(Pos::new(HPos::Center, VPos::Center));
                root.draw_text(&count.to_string(), &style, (x + size / 2, y + size / 2))?;
            }
        }
    }
    // Frame the matrix and set the "none" column apart.
    let frame = BLACK.stroke_width(1);
    root.draw(&Rectangle::new(
        [(layout.left, layout.top), (layout.right(), layout.bottom())],
        frame,
    ))?;
    let none_x = layout.right() - size;
    root.draw(&PathElement::new(
        [(none_x, layout.top), (none_x, layout.bottom())],
        BLACK.stroke_width(2),
    ))?;
    Ok(())
}

/// Faint lines at every labelled index, so an off-diagonal cell of a large matrix can be
/// traced to its row and column.
fn draw_index_grid(root: &Canvas<'_>, layout: &Layout) -> DrawResult {
    let line = RGBColor(232, 232, 232);
    for row in (0..layout.rows as usize).step_by(layout.tick_step) {
        let y = layout.cell(row, 0).1 + layout.cell_px / 2;
        root.draw(&PathElement::new(
            [(layout.left, y), (layout.right(), y)],
            line,
        ))?;
    }
    for column in (0..layout.columns as usize).step_by(layout.tick_step) {
        let x = layout.cell(0, column).0 + layout.cell_px / 2;
        root.draw(&PathElement::new(
            [(x, layout.top), (x, layout.bottom())],
            line,
        ))?;
    }
    Ok(())
}

fn draw_axis_labels(
    root: &Canvas<'_>,
    layout: &Layout,
    true_labels: &[String],
    detected_labels: &[String],
) -> DrawResult {
    let style = label_style(layout.named, layout.counts);
    let half = layout.cell_px / 2;
    for (row, label) in true_labels.iter().enumerate().step_by(layout.tick_step) {
        let (_, y) = layout.cell(row, 0);
        let anchor = Pos::new(HPos::Right, VPos::Center);
        root.draw_text(
            &axis_label(label, row, layout.named),
            &style.pos(anchor),
            (layout.left - 6, y + half),
        )?;
    }
    let below = layout.bottom() + 6;
    let last = detected_labels.len().saturating_sub(1);
    for (column, label) in detected_labels.iter().enumerate() {
        let (x, _) = layout.cell(0, column);
        if layout.named || column == last {
            let text = axis_label(label, column, true);
            // Rotated a quarter turn anticlockwise: the name reads upwards and ends at the matrix.
            let vertical = style
                .transform(FontTransform::Rotate270)
                .pos(Pos::new(HPos::Right, VPos::Center));
            root.draw_text(&text, &vertical, (x + half, below))?;
        } else if column % layout.tick_step == 0 {
            let horizontal = style.pos(Pos::new(HPos::Center, VPos::Top));
            root.draw_text(&column.to_string(), &horizontal, (x + half, below))?;
        }
    }
    let (rows_title, columns_title) = if layout.named {
        ("true object", "detected object".to_owned())
    } else {
        (
            "true object (index in sorted order)",
            format!("detected object (index; last column: {NO_DETECTION_LABEL})"),
        )
    };
    let title_style = font(17);
    let middle_y = (layout.top + layout.bottom()) / 2;
    let vertical = title_style
        .transform(FontTransform::Rotate270)
        .pos(Pos::new(HPos::Center, VPos::Top));
    root.draw_text(
        rows_title,
        &vertical,
        (layout.left - 10 - layout.row_label_px - 24, middle_y),
    )?;
    let middle_x = (layout.left + layout.right()) / 2;
    root.draw_text(
        &columns_title,
        &title_style.pos(Pos::new(HPos::Center, VPos::Top)),
        (middle_x, below + layout.column_label_px + 12),
    )?;
    Ok(())
}

/// A vertical scale from 1 (bottom) to `max_count` (top) beside the matrix, and a white
/// box for 0 below it.
fn draw_colour_bar(root: &Canvas<'_>, layout: &Layout, max_count: usize) -> DrawResult {
    let x = layout.right() + 30;
    let bar_width = 22;
    let height = (layout.bottom() - layout.top - 30).max(40);
    let top = layout.top;
    for offset in 0..height {
        let t = 1.0 - offset as f64 / (height - 1).max(1) as f64;
        let count = 1 + (t * max_count.saturating_sub(1) as f64).round() as usize;
        let colour = shade(count, max_count.max(1));
        root.draw(&PathElement::new(
            [(x, top + offset), (x + bar_width, top + offset)],
            colour,
        ))?;
    }
    root.draw(&Rectangle::new(
        [(x, top), (x + bar_width, top + height)],
        GREY,
    ))?;
    let zero_top = top + height + 8;
    root.draw(&Rectangle::new(
        [(x, zero_top), (x + bar_width, zero_top + 16)],
        GREY,
    ))?;
    let style = font(13).pos(Pos::new(HPos::Left, VPos::Center));
    root.draw_text(
        &max_count.max(1).to_string(),
        &style,
        (x + bar_width + 6, top + 6),
    )?;
    if max_count > 1 {
        root.draw_text("1", &style, (x + bar_width + 6, top + height - 6))?;
    }
    root.draw_text("0", &style, (x + bar_width + 6, zero_top + 8))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::plot::tests::inspect_png;
    use crate::report::tests::episode;
    use crate::results::Performance;

    fn episodes(pairs: &[(&str, Option<&str>)]) -> Vec<EpisodeResult> {
        pairs
            .iter()
            .map(|&(object, detected)| {
                let performance = match detected {
                    Some(d) if d == object => Performance::Correct,
                    Some(_) => Performance::Confused,
                    None => Performance::NoMatch,
                };
                episode(object, detected, performance)
            })
            .collect()
    }

    #[test]
    fn counts_put_targets_first_then_other_detections_then_none() {
        let set = episodes(&[
            ("b", Some("b")),
            ("a", Some("a")),
            ("a", Some("b")),
            ("b", None),
            ("c", Some("d")),
            ("a", Some("a")),
        ]);
        let (true_labels, detected_labels, counts) = confusion_counts(&set);
        assert_eq!(true_labels, ["a", "b", "c"]);
        assert_eq!(detected_labels, ["a", "b", "c", "d", NO_DETECTION_LABEL]);
        assert_eq!(
            counts,
            vec![
                vec![2, 1, 0, 0, 0],
                vec![0, 1, 0, 0, 1],
                vec![0, 0, 0, 1, 0]
            ]
        );
        let total: usize = counts.iter().flatten().sum();
        assert_eq!(total, set.len());
        assert_eq!(confusion_counts(&[]), (Vec::new(), Vec::new(), Vec::new()));
    }

    #[test]
    fn shade_is_white_for_zero_and_darkest_at_the_maximum() {
        assert_eq!(shade(0, 5), WHITE);
        assert_eq!(shade(1, 5), LIGHT);
        assert_eq!(shade(5, 5), DARK);
        assert_eq!(shade(1, 1), DARK);
    }

    #[test]
    fn named_confusion_plot_is_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("confusion.png");
        let names = [
            "mug",
            "bowl",
            "a_very_long_object_name_from_ycb_065-j_cups",
            "banana",
            "spoon",
        ];
        let mut pairs: Vec<(&str, Option<&str>)> =
            names.iter().flat_map(|&n| [(n, Some(n)); 3]).collect();
        pairs.extend([
            ("mug", Some("bowl")),
            ("banana", None),
            ("spoon", Some("knife")),
        ]);
        plot_confusion(&path, &episodes(&pairs)).unwrap();
        let (width, height, share) = inspect_png(&path);
        // 5 rows x 7 columns of 40 px cells plus labels.
        assert!(
            width >= 760 && height > 5 * 40 + HEADER_PX,
            "{width} x {height}"
        );
        assert!((0.03..0.4).contains(&share), "ink share {share}");
    }

    #[test]
    fn a_77_object_plot_names_them_and_a_larger_one_uses_indices() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("confusion77.png");
        let names: Vec<String> = (0..77).map(|i| format!("{i:03}_object")).collect();
        let set: Vec<EpisodeResult> = (names.iter())
            .map(|n| episode(n, Some(n), Performance::Correct))
            .collect();
        plot_confusion(&path, &set).unwrap();
        let (true_labels, detected_labels, _) = confusion_counts(&set);
        let layout = Layout::new(&path, &true_labels, &detected_labels).unwrap();
        assert!(layout.named && !layout.counts);
        assert_eq!(layout.cell_px, 14);
        let names: Vec<String> = (0..90).map(|i| format!("{i:03}_object")).collect();
        let mut set: Vec<EpisodeResult> = names
            .iter()
            .flat_map(|n| (0..3).map(move |_| episode(n, Some(n), Performance::Correct)))
            .collect();
        set.push(episode(&names[3], Some(&names[40]), Performance::Confused));
        set.push(episode(&names[5], None, Performance::NoMatch));
        plot_confusion(&path, &set).unwrap();
        let layout = {
            let (true_labels, detected_labels, _) = confusion_counts(&set);
            Layout::new(&path, &true_labels, &detected_labels).unwrap()
        };
        assert!(!layout.named);
        assert_eq!(layout.cell_px, 10);
        let (width, height, share) = inspect_png(&path);
        assert_eq!((width, height), (layout.width, layout.height));
        // 90 x 91 cells of 10 px: the 90 diagonal cells (about 1 % of the matrix) plus
        // labels and the colour bar.
        assert!((0.01..0.2).contains(&share), "ink share {share}");
    }

    #[test]
    fn confusion_plot_rejects_no_episodes() {
        let dir = tempfile::tempdir().unwrap();
        let err = plot_confusion(&dir.path().join("c.png"), &[]).unwrap_err();
        assert!(matches!(err, ReportError::Input { .. }), "{err}");
    }
}
