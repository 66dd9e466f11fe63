//! The PNG canvas (embedded font, in-memory bitmap, PNG encoding, atomic write) and the
//! accuracy and evidence plots.

use std::error::Error;
use std::ops::Range;
use std::panic::{self, AssertUnwindSafe};
use std::path::Path;
use std::sync::OnceLock;

use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use plotters::backend::RGBPixel;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::register_font;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::{write_atomic, ReportError};
use crate::results::{EpisodeResult, ExperimentSummary};

/// The font family every plot uses; registered from the embedded DejaVu Sans.
pub(super) const FONT_FAMILY: &str = "sans-serif";
/// No side of a plot may exceed this, so a huge input fails instead of exhausting memory.
const MAX_SIDE_PX: u32 = 8192;

/// The drawing surface handed to the plot functions.
pub(super) type Canvas<'a> = DrawingArea<BitMapBackend<'a, RGBPixel>, Shift>;
/// What drawing on a [`Canvas`] returns; any error becomes [`ReportError::Plot`].
pub(super) type DrawResult = Result<(), Box<dyn Error>>;

/// Colours of the non-highlighted series (Tableau 10 without its red, which marks the
/// target object).
const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
/// The target object's line.
const TARGET_RED: RGBColor = RGBColor(214, 39, 40);
/// Secondary text (subtitles).
pub(super) const GREY: RGBColor = RGBColor(90, 90, 90);

/// Registers the embedded fonts with plotters once per process.
fn ensure_fonts() -> Result<(), &'static str> {
    static REGISTERED: OnceLock<Result<(), &'static str>> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let invalid = |_| "the embedded DejaVu Sans font could not be parsed";
        register_font(FONT_FAMILY, FontStyle::Normal, dejavu::sans::regular()).map_err(invalid)?;
        register_font(FONT_FAMILY, FontStyle::Bold, dejavu::sans::bold()).map_err(invalid)
    })
}

/// A text style of the plot font.
pub(super) fn font(size_px: u32) -> TextStyle<'static> {
    // A `FontDesc` looks its font up when it is made, so register first. A failed
    // registration surfaces from `render_png` and `text_width` with its own message.
    let _ = ensure_fonts();
    TextStyle::from((FONT_FAMILY, size_px).into_font())
}

/// A bold text style of the plot font.
pub(super) fn bold_font(size_px: u32) -> TextStyle<'static> {
    let _ = ensure_fonts();
    TextStyle::from((FONT_FAMILY, size_px, FontStyle::Bold).into_font())
}

/// The rendered width of `text` in `style`, in pixels, for laying out the plot `path`.
pub(super) fn text_width(
    path: &Path,
    text: &str,
    style: &TextStyle<'_>,
) -> Result<u32, ReportError> {
    ensure_fonts().map_err(|message| plot_error(path, message))?;
    style
        .font
        .box_size(text)
        .map(|(width, _)| width)
        .map_err(|e| plot_error(path, e))
}

pub(super) fn plot_error(path: &Path, error: impl std::fmt::Display) -> ReportError {
    ReportError::Plot {
        path: path.to_path_buf(),
        message: error.to_string(),
    }
}

pub(super) fn input_error(path: &Path, message: impl Into<String>) -> ReportError {
    ReportError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Draws a `width` x `height` picture with `draw` on a white canvas and writes it to
/// `path` as PNG, atomically.
pub(super) fn render_png(
    path: &Path,
    (width, height): (u32, u32),
    draw: impl FnOnce(&Canvas<'_>) -> DrawResult,
) -> Result<(), ReportError> {
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
        let message = format!(
            "the plot would be {width} x {height} px; each side must be 1 to {MAX_SIDE_PX} px \
             (too many rows or columns)"
        );
        return Err(input_error(path, message));
    }
    ensure_fonts().map_err(|message| plot_error(path, message))?;
    let mut pixels = vec![0u8; width as usize * height as usize * 3];
    let drawn = panic::catch_unwind(AssertUnwindSafe(|| -> DrawResult {
        let backend =
            BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut pixels, (width, height))?;
        let root = backend.into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
        Ok(())
    }));
    // A report must not take down the run that produced it: a panic inside the drawing
    // library becomes an error too (the buffer it was drawing into is dropped).
    match drawn {
        Ok(result) => result.map_err(|e| plot_error(path, e))?,
        Err(payload) => {
            let what = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown cause".to_owned());
            return Err(plot_error(
                path,
                format!("the drawing library panicked: {what}"),
            ));
        }
    }
    let mut png = Vec::new();
    PngEncoder::new(&mut png)
        .write_image(&pixels, width, height, ExtendedColorType::Rgb8)
        .map_err(|source| ReportError::Encode {
            path: path.to_path_buf(),
            source,
        })?;
    write_atomic(path, &png)
}

/// Height of the band [`draw_header`] fills.
pub(super) const HEADER_PX: u32 = 64;

/// Draws a bold title and a grey subtitle centred at the top of `area`.
pub(super) fn draw_header(area: &Canvas<'_>, title: &str, subtitle: &str) -> DrawResult {
    let centre = area.dim_in_pixel().0 as i32 / 2;
    let top = Pos::new(HPos::Center, VPos::Top);
    let size = fitting_size(area, title, 12..=22, bold_font);
    area.draw_text(title, &bold_font(size).pos(top), (centre, 10))?;
    if !subtitle.is_empty() {
        let size = fitting_size(area, subtitle, 10..=15, font);
        area.draw_text(subtitle, &font(size).color(&GREY).pos(top), (centre, 40))?;
    }
    Ok(())
}

/// The largest of `sizes` at which `text` fits across `area` with a margin (a long
/// title, such as a config's description, gets a smaller font); the smallest if none.
fn fitting_size(
    area: &Canvas<'_>,
    text: &str,
    sizes: std::ops::RangeInclusive<u32>,
    style: impl Fn(u32) -> TextStyle<'static>,
) -> u32 {
    let width = area.dim_in_pixel().0;
    let smallest = *sizes.start();
    sizes
        .rev()
        .find(|&s| {
            area.estimate_text_size(text, &style(s))
                .map_or(true, |(w, _)| w + 20 <= width)
        })
        .unwrap_or(smallest)
}

/// `text` cut to at most `max_chars` characters with an ellipsis in the middle, which
/// keeps both the prefix and the suffix that tell experiment names apart.
pub(super) fn shorten(text: &str, max_chars: usize) -> String {
    let count = text.chars().count();
    if count <= max_chars || max_chars < 3 {
        return text.to_owned();
    }
    let head = (max_chars - 1) / 2;
    let tail = max_chars - 1 - head;
    let start: String = text.chars().take(head).collect();
    let end: String = text.chars().skip(count - tail).collect();
    format!("{start}…{end}")
}

/// Longest experiment name shown on the accuracy plot's axis.
const MAX_LABEL_CHARS: usize = 56;
/// Height of one experiment's band on the accuracy plot.
const BAND_PX: u32 = 56;
const ACCURACY_BLUE: RGBColor = PALETTE[0];
const MLH_ORANGE: RGBColor = PALETTE[1];

/// Writes a PNG horizontal bar chart of "% Correct" and "% Used MLH" per summary
/// (experiment or condition), in the order given, to `path`.
pub fn plot_accuracy(path: &Path, summaries: &[ExperimentSummary]) -> Result<(), ReportError> {
    if summaries.is_empty() {
        return Err(input_error(path, "no experiment summaries to plot"));
    }
    let names: Vec<String> = summaries
        .iter()
        .map(|s| shorten(&s.experiment, MAX_LABEL_CHARS))
        .collect();
    let label_style = font(15);
    let mut label_px = 0;
    for name in &names {
        label_px = label_px.max(text_width(path, name, &label_style)?);
    }
    let rows = u32::try_from(summaries.len()).unwrap_or(u32::MAX);
    let width = label_px.saturating_add(40 + 760);
    let height = rows
        .saturating_mul(BAND_PX)
        .saturating_add(HEADER_PX + 40 + 60 + 30);
    let episodes: usize = summaries.iter().map(|s| s.episodes).sum();
    let subtitle = format!(
        "{} experiment(s), {episodes} episodes; ■ % Correct (correct + correct_mlh)   ■ % Used MLH (time-outs scored by the MLH)",
        summaries.len()
    );
    render_png(path, (width, height), |root| {
        let (header, body) = root.split_vertically(HEADER_PX + 40);
        draw_header(&header, "Accuracy per experiment", "")?;
        draw_accuracy_legend(&header, &subtitle)?;
        draw_accuracy_bars(&body, summaries, &names, label_px + 20)
    })
}

/// The legend line of the accuracy plot: the subtitle with coloured squares.
fn draw_accuracy_legend(header: &Canvas<'_>, subtitle: &str) -> DrawResult {
    let style = font(15).pos(Pos::new(HPos::Left, VPos::Top));
    let width = header.dim_in_pixel().0 as i32;
    let ((_, _), (text_px, _)) = style.font.layout_box(subtitle)?;
    let mut x = (width - text_px).max(0) / 2;
    let y = 44;
    // Draw the text piece by piece so the two squares can take the bar colours.
    for (piece, colour) in
        subtitle
            .split_inclusive('■')
            .zip([Some(ACCURACY_BLUE), Some(MLH_ORANGE), None])
    {
        let (text, square) = match piece.strip_suffix('■') {
            Some(text) => (text, colour),
            None => (piece, None),
        };
        header.draw_text(text, &style.color(&BLACK), (x, y))?;
        x += style.font.layout_box(text)?.1 .0;
        if let Some(colour) = square {
            header.draw(&Rectangle::new(
                [(x, y + 2), (x + 13, y + 15)],
                colour.filled(),
            ))?;
            x += 16;
        }
    }
    Ok(())
}

/// The bars, value labels and axes of the accuracy plot. Summary `i` occupies the band
/// `rows - i - 1 ..= rows - i` of the y axis (the first at the top): its upper half holds
/// the accuracy bar, its lower half the used-MLH bar.
fn draw_accuracy_bars(
    body: &Canvas<'_>,
    summaries: &[ExperimentSummary],
    names: &[String],
    label_px: u32,
) -> DrawResult {
    let rows = summaries.len() as f64;
    let mut chart = ChartBuilder::on(body)
        .margin_left(10)
        .margin_right(30)
        .margin_bottom(10)
        .x_label_area_size(60)
        .y_label_area_size(label_px)
        .build_cartesian_2d(0f64..100f64, 0f64..rows)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        // The row names are drawn below, at the band centres.
        .y_labels(0)
        .x_labels(11)
        .x_max_light_lines(2)
        .x_label_formatter(&|pct| format!("{pct:.0}"))
        .x_desc("% of episodes")
        .label_style(font(15))
        .axis_desc_style(font(17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    // `backend_coord` is in whole-picture pixels; `body` draws relative to its corner.
    let (base_x, base_y) = body.get_base_pixel();
    let to_body = |(x, y): (i32, i32)| (x - base_x, y - base_y);
    let name_style = font(15).pos(Pos::new(HPos::Right, VPos::Center));
    for (index, (summary, name)) in summaries.iter().zip(names).enumerate() {
        let top = rows - index as f64;
        let (axis_x, centre_y) = to_body(chart.backend_coord(&(0.0, top - 0.5)));
        body.draw(&PathElement::new(
            [(axis_x - 5, centre_y), (axis_x, centre_y)],
            BLACK,
        ))?;
        body.draw_text(name, &name_style, (axis_x - 9, centre_y))?;
        let bars = [
            (summary.accuracy_pct, ACCURACY_BLUE, top - 0.12),
            (summary.used_mlh_pct, MLH_ORANGE, top - 0.5),
        ];
        for (pct, colour, bar_top) in bars {
            let pct = if pct.is_finite() {
                pct.clamp(0.0, 100.0)
            } else {
                0.0
            };
            let bar_bottom = bar_top - 0.38;
            chart.draw_series(std::iter::once(Rectangle::new(
                [(0.0, bar_top), (pct, bar_bottom)],
                colour.filled(),
            )))?;
            let (end_x, mid_y) = to_body(chart.backend_coord(&(pct, 0.5 * (bar_top + bar_bottom))));
            // Inside the bar end in white when there is room, else just past it in black.
            let (x, colour, h_pos) = if pct >= 12.0 {
                (end_x - 5, WHITE, HPos::Right)
            } else {
                (end_x + 5, BLACK, HPos::Left)
            };
            let style = bold_font(14)
                .color(&colour)
                .pos(Pos::new(h_pos, VPos::Center));
            body.draw_text(&format!("{pct:.2}"), &style, (x, mid_y))?;
        }
    }
    Ok(())
}

/// One line of the evidence plot.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct EvidenceLine {
    /// The object's name.
    pub object: String,
    /// Whether it is the episode's target object.
    pub is_target: bool,
    /// `(lm_step, best evidence)` for the steps with a finite value.
    pub points: Vec<(f64, f64)>,
}

/// The lines of the `top_k` objects by final (last finite) evidence, best first, plus
/// the target object's line if it has evidence but is not among them.
pub(super) fn evidence_lines(
    episode: &EpisodeResult,
    top_k: usize,
) -> Result<Vec<EvidenceLine>, String> {
    let objects = &episode.trace_objects;
    if let Some((index, step)) = episode
        .trace
        .iter()
        .enumerate()
        .find(|(_, s)| s.best_evidence.len() != objects.len())
    {
        return Err(format!(
            "trace step {index} has {} evidence values for {} trace objects",
            step.best_evidence.len(),
            objects.len()
        ));
    }
    let mut lines: Vec<EvidenceLine> = objects
        .iter()
        .enumerate()
        .map(|(column, object)| EvidenceLine {
            object: object.clone(),
            is_target: *object == episode.object,
            points: episode
                .trace
                .iter()
                .filter_map(|step| {
                    Some((
                        step.lm_step as f64,
                        step.best_evidence.get(column).copied()??,
                    ))
                })
                .filter(|(_, e)| e.is_finite())
                .collect(),
        })
        .filter(|line| !line.points.is_empty())
        .collect();
    let final_evidence =
        |line: &EvidenceLine| line.points.last().map_or(f64::NEG_INFINITY, |p| p.1);
    // Stable sort: ties keep the trace order.
    lines.sort_by(|a, b| final_evidence(b).total_cmp(&final_evidence(a)));
    let target = lines
        .iter()
        .skip(top_k)
        .position(|line| line.is_target)
        .map(|i| i + top_k);
    let target_line = target.map(|i| lines[i].clone());
    lines.truncate(top_k);
    lines.extend(target_line);
    Ok(lines)
}

/// Writes a PNG line plot of the best evidence per LM step of the `top_k` objects with the
/// highest final evidence in `episode.trace` (plus the target object, highlighted in red,
/// if it is not among them) to `path`.
///
/// Fails with [`ReportError::Input`] if the episode has no trace (traces are kept only for
/// the first episodes of each condition), if `top_k` is 0, or if the trace is inconsistent
/// with `trace_objects`.
pub fn plot_evidence(
    path: &Path,
    episode: &EpisodeResult,
    top_k: usize,
) -> Result<(), ReportError> {
    let which = format!(
        "episode {} of {}/{} (object '{}')",
        episode.episode, episode.experiment, episode.condition, episode.object
    );
    if episode.trace.is_empty() || episode.trace_objects.is_empty() {
        return Err(input_error(path, format!("{which} has no evidence trace")));
    }
    if top_k == 0 {
        return Err(input_error(path, "top_k must be at least 1"));
    }
    let lines =
        evidence_lines(episode, top_k).map_err(|e| input_error(path, format!("{which}: {e}")))?;
    if lines.is_empty() {
        return Err(input_error(
            path,
            format!("{which} has no finite evidence value in its trace"),
        ));
    }
    let points = || lines.iter().flat_map(|line| line.points.iter());
    let ranges = padded_range(points().map(|p| p.0)).zip(padded_range(points().map(|p| p.1)));
    let ranges = ranges.ok_or_else(|| {
        input_error(
            path,
            format!("{which}: its steps or evidence values are too large to plot"),
        )
    })?;
    let detected = episode.detected_object.as_deref().unwrap_or("nothing");
    let title = format!("Evidence: '{}' detected as '{detected}'", episode.object);
    let subtitle = format!(
        "{}/{} episode {}: {}, {} matching steps, top {} of {} objects",
        episode.experiment,
        episode.condition,
        episode.episode,
        episode.performance.as_str(),
        episode.matching_steps,
        top_k.min(episode.trace_objects.len()),
        episode.trace_objects.len()
    );
    render_png(path, (1100, 700), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(&header, &title, &subtitle)?;
        draw_evidence_lines(&body, &lines, ranges)
    })
}

/// A non-empty range covering `values` with 5 % padding; `None` without values or when
/// the padded range does not fit in `f64`.
fn padded_range(values: impl Iterator<Item = f64>) -> Option<Range<f64>> {
    let (min, max) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    let pad = if max > min { 0.05 * (max - min) } else { 1.0 };
    let range = (min - pad)..(max + pad);
    (range.start.is_finite() && range.end.is_finite()).then_some(range)
}

fn draw_evidence_lines(
    body: &Canvas<'_>,
    lines: &[EvidenceLine],
    (x_range, y_range): (Range<f64>, Range<f64>),
) -> DrawResult {
    let mut chart = ChartBuilder::on(body)
        .margin(20)
        .x_label_area_size(55)
        .y_label_area_size(75)
        .build_cartesian_2d(x_range, y_range)?;
    chart
        .configure_mesh()
        .x_desc("LM step (matching steps)")
        .x_label_formatter(&|step| {
            if step.fract() == 0.0 {
                format!("{step:.0}")
            } else {
                format!("{step:.1}")
            }
        })
        .y_desc("best evidence")
        .max_light_lines(2)
        .label_style(font(15))
        .axis_desc_style(font(17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    let mut colours = PALETTE.iter().cycle();
    // Draw the target last so it lies on top of the others.
    let order = lines
        .iter()
        .filter(|l| !l.is_target)
        .chain(lines.iter().filter(|l| l.is_target));
    for line in order {
        let (colour, width, label) = if line.is_target {
            (
                TARGET_RED,
                4,
                format!("{} (target)", shorten(&line.object, 40)),
            )
        } else {
            (
                *colours.next().unwrap_or(&BLACK),
                2,
                shorten(&line.object, 40),
            )
        };
        chart
            .draw_series(LineSeries::new(
                line.points.iter().copied(),
                colour.stroke_width(width),
            ))?
            .label(label)
            .legend(move |(x, y)| {
                PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(width))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(font(15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .draw()?;
    Ok(())
}

/// PNG of the sensed locations of an episode's processed steps, seen from the agent's
/// start position (body-frame x right, y up), from the evidence trace.
pub fn plot_path(path: &Path, episode: &EpisodeResult) -> Result<(), ReportError> {
    if episode.trace.is_empty() {
        return Err(input_error(
            path,
            format!(
                "episode {} has no trace to draw a path from",
                episode.episode
            ),
        ));
    }
    let points: Vec<(f64, f64)> = episode
        .trace
        .iter()
        .map(|s| (s.location[0] * 100.0, s.location[1] * 100.0))
        .collect();
    let ranges = padded_range(points.iter().map(|p| p.0))
        .zip(padded_range(points.iter().map(|p| p.1)))
        .ok_or_else(|| input_error(path, "the path's coordinates are not finite"))?;
    let title = format!("Sensor path on '{}'", episode.object);
    let subtitle = format!(
        "{}/{} episode {}: {} processed steps, {} jumps ({} landed)",
        episode.experiment,
        episode.condition,
        episode.episode,
        points.len(),
        episode.jumps,
        episode.jumps_succeeded
    );
    render_png(path, (800, 800), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(&header, &title, &subtitle)?;
        let mut chart = ChartBuilder::on(&body)
            .margin(20)
            .x_label_area_size(50)
            .y_label_area_size(60)
            .build_cartesian_2d(ranges.0, ranges.1)?;
        chart
            .configure_mesh()
            .x_desc("body x (cm)")
            .y_desc("body y (cm)")
            .label_style(font(14))
            .axis_desc_style(font(16))
            .draw()?;
        chart.draw_series(LineSeries::new(
            points.iter().copied(),
            PALETTE[0].stroke_width(2),
        ))?;
        chart.draw_series(
            points
                .iter()
                .map(|p| Circle::new(*p, 3, PALETTE[0].filled())),
        )?;
        if let (Some(first), Some(last)) = (points.first(), points.last()) {
            chart.draw_series([Circle::new(*first, 7, PALETTE[2].filled())])?;
            chart.draw_series([Circle::new(*last, 7, TARGET_RED.filled())])?;
        }
        Ok(())
    })
}

/// An x-axis label formatter that names the whole-numbered positions `0..names.len()`.
fn index_label(names: Vec<String>) -> impl Fn(&f64) -> String {
    move |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 1e-9 && i >= 0.0 && (i as usize) < names.len() {
            names[i as usize].clone()
        } else {
            String::new()
        }
    }
}

/// PNG of median matching steps (top) and % correct (bottom) per summary, in the order
/// given: for sweeps such as the number of voting LMs (paper Fig. 6).
pub fn plot_steps(path: &Path, summaries: &[ExperimentSummary]) -> Result<(), ReportError> {
    if summaries.is_empty() {
        return Err(input_error(path, "no experiment summaries to plot"));
    }
    let names: Vec<String> = summaries
        .iter()
        .map(|s| shorten(&s.experiment, 24))
        .collect();
    let n = summaries.len();
    let indexed = |value: fn(&ExperimentSummary) -> f64| -> Vec<(f64, f64)> {
        summaries
            .iter()
            .enumerate()
            .map(|(i, s)| (i as f64, value(s)))
            .collect()
    };
    let steps = indexed(|s| s.median_match_steps);
    let lm_steps = indexed(|s| s.median_lm_steps);
    let accuracy = indexed(|s| s.accuracy_pct);
    let max_steps = steps
        .iter()
        .chain(&lm_steps)
        .map(|p| p.1)
        .fold(1.0, f64::max)
        * 1.15;
    let x_range = -0.5..(n as f64 - 0.5);
    let label = index_label(names);
    render_png(path, (900, 800), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(
            &header,
            "Steps and accuracy per condition",
            "top: median matching steps (circles) and each LM's own steps (triangles, \
             the paper's Fig. 6); bottom: % correct",
        )?;
        let (top, bottom) = body.split_vertically(360);
        for (area, points, y_max, y_desc, colour, is_steps) in [
            (&top, &steps, max_steps, "median steps", PALETTE[0], true),
            (&bottom, &accuracy, 105.0, "% correct", PALETTE[2], false),
        ] {
            let mut chart = ChartBuilder::on(area)
                .margin(20)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(x_range.clone(), 0.0..y_max)?;
            chart
                .configure_mesh()
                .x_labels(n.max(2))
                .x_label_formatter(&label)
                .y_desc(y_desc)
                .label_style(font(13))
                .axis_desc_style(font(15))
                .draw()?;
            chart.draw_series(LineSeries::new(
                points.iter().copied(),
                colour.stroke_width(2),
            ))?;
            chart.draw_series(points.iter().map(|p| Circle::new(*p, 5, colour.filled())))?;
            if is_steps {
                let c = PALETTE[1];
                chart.draw_series(LineSeries::new(lm_steps.iter().copied(), c.stroke_width(2)))?;
                chart.draw_series(
                    lm_steps
                        .iter()
                        .map(|p| TriangleMarker::new(*p, 6, c.filled())),
                )?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::report::tests::{summaries, traced_episode};

    /// Decodes the PNG at `path`, checks the signature and returns (width, height, share
    /// of non-white pixels).
    pub(crate) fn inspect_png(path: &Path) -> (u32, u32, f64) {
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            &bytes[..8],
            b"\x89PNG\r\n\x1a\n",
            "{} is not a PNG",
            path.display()
        );
        let picture = image::load_from_memory(&bytes).unwrap().to_rgb8();
        let inked = picture.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        let share = inked as f64 / (picture.width() * picture.height()) as f64;
        (picture.width(), picture.height(), share)
    }

    #[test]
    fn embedded_font_draws_text() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("text.png");
        render_png(&path, (200, 40), |root| {
            root.draw_text("Accuracy 98.57", &font(20), (5, 5))?;
            Ok(())
        })
        .unwrap();
        let (_, _, share) = inspect_png(&path);
        // 14 glyphs of about 12 x 15 px, counting their anti-aliased edges as ink, cover
        // roughly 5-12 % of 200 x 40 px; a missing font would leave 0 %.
        assert!((0.02..0.15).contains(&share), "text ink share {share}");
        assert!(text_width(&path, "Accuracy", &font(20)).unwrap() > 60);
    }

    #[test]
    fn accuracy_plot_is_a_png_with_bars() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plots/accuracy.png");
        plot_accuracy(&path, &summaries()).unwrap();
        let (width, height, share) = inspect_png(&path);
        assert!(
            width > 800 && height == 2 * BAND_PX + HEADER_PX + 130,
            "{width} x {height}"
        );
        // Two rows with 98.6 %, 100 % (blue) and 2 % (orange) bars: the blue bars are
        // about 3/8 of the plot height over the full width, so roughly 10-30 % ink.
        assert!((0.08..0.4).contains(&share), "ink share {share}");
        let bytes = std::fs::metadata(&path).unwrap().len();
        assert!(bytes > 5_000, "{bytes} bytes");
    }

    #[test]
    fn steps_plot_is_a_png_and_rejects_no_summaries() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("steps.png");
        plot_steps(&path, &summaries()).unwrap();
        let (width, height, share) = inspect_png(&path);
        assert_eq!((width, height), (900, 800));
        // Axes, two polylines with markers and labels: a few percent of ink, never none.
        assert!((0.01..0.3).contains(&share), "ink share {share}");
        let empty = dir.path().join("empty.png");
        assert!(matches!(
            plot_steps(&empty, &[]),
            Err(ReportError::Input { .. })
        ));
    }

    #[test]
    fn accuracy_plot_rejects_no_summaries() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("accuracy.png");
        let err = plot_accuracy(&path, &[]).unwrap_err();
        assert!(matches!(err, ReportError::Input { .. }), "{err}");
        assert!(!path.exists());
    }

    #[test]
    fn evidence_lines_pick_top_k_by_final_evidence_and_keep_the_target() {
        let episode = traced_episode(6, 30);
        let objects = |k| -> Vec<(String, bool)> {
            evidence_lines(&episode, k)
                .unwrap()
                .into_iter()
                .map(|l| (l.object, l.is_target))
                .collect()
        };
        // Final evidence: mug 34.8, bowl 29, cup 26.1, plate 20.3, fork 14.5; spoon has
        // no value after step 10, so its last finite one (6.0 at step 11) counts.
        let owned = |v: &[(&str, bool)]| {
            v.iter()
                .map(|(o, t)| (o.to_string(), *t))
                .collect::<Vec<_>>()
        };
        assert_eq!(objects(2), owned(&[("mug", true), ("bowl", false)]));
        assert_eq!(objects(10).len(), 6);
        assert_eq!(objects(10)[5], ("spoon".to_owned(), false));

        let mut weak_target = episode.clone();
        weak_target.object = "fork".to_owned();
        let lines = evidence_lines(&weak_target, 2).unwrap();
        let names: Vec<&str> = lines.iter().map(|l| l.object.as_str()).collect();
        assert_eq!(names, ["mug", "bowl", "fork"]);
        assert!(lines[2].is_target && !lines[0].is_target);
    }

    #[test]
    fn evidence_plot_is_a_png_with_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evidence.png");
        plot_evidence(&path, &traced_episode(6, 30), 4).unwrap();
        let (width, height, share) = inspect_png(&path);
        assert_eq!((width, height), (1100, 700));
        // Axes, grid, five lines and a legend: a few percent of the picture, far from
        // empty and far from filled.
        assert!((0.01..0.3).contains(&share), "ink share {share}");
    }

    #[test]
    fn evidence_plot_rejects_bad_traces() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("evidence.png");
        let check = |episode: &EpisodeResult, top_k: usize, needle: &str| {
            let err = plot_evidence(&path, episode, top_k).unwrap_err();
            assert!(matches!(err, ReportError::Input { .. }), "{err}");
            assert!(err.to_string().contains(needle), "{err}");
            assert!(
                err.to_string().contains(&path.display().to_string()),
                "{err}"
            );
        };
        check(&traced_episode(3, 0), 3, "has no evidence trace");
        check(&traced_episode(3, 5), 0, "top_k must be at least 1");
        let mut ragged = traced_episode(3, 5);
        ragged.trace[2].best_evidence.pop();
        check(
            &ragged,
            3,
            "trace step 2 has 2 evidence values for 3 trace objects",
        );
        let mut empty = traced_episode(3, 5);
        empty
            .trace
            .iter_mut()
            .for_each(|s| s.best_evidence = vec![None, Some(f64::NAN), None]);
        check(&empty, 3, "no finite evidence");
        let mut huge = traced_episode(3, 5);
        huge.trace[0].best_evidence[0] = Some(-f64::MAX);
        huge.trace[1].best_evidence[0] = Some(f64::MAX);
        check(&huge, 3, "too large to plot");
        assert!(!path.exists());
    }

    #[test]
    fn shorten_keeps_both_ends() {
        assert_eq!(shorten("abcdef", 10), "abcdef");
        assert_eq!(shorten("randrot_noise_77obj_surf_agent", 11), "randr…agent");
        assert_eq!(
            shorten("randrot_noise_77obj_surf_agent", 11)
                .chars()
                .count(),
            11
        );
    }

    #[test]
    fn drawing_failures_and_panics_become_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("failing.png");
        let err = render_png(&path, (10, 10), |_| Err("no ink".into())).unwrap_err();
        assert!(matches!(err, ReportError::Plot { .. }) && err.to_string().contains("no ink"));
        let err = render_png(&path, (10, 10), |_| panic!("bad layout")).unwrap_err();
        assert!(err.to_string().contains("panicked: bad layout"), "{err}");
        assert!(!path.exists());
    }

    #[test]
    fn oversized_plots_fail_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("huge.png");
        let err = render_png(&path, (MAX_SIDE_PX + 1, 10), |_| Ok(())).unwrap_err();
        assert!(matches!(err, ReportError::Input { .. }), "{err}");
    }
}
