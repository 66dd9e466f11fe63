//! The plots of the paper report (`cargo xtask paper-report`): values beside the paper's
//! per condition, distributions per condition (on a linear or a log-10 axis), curves
//! against a log-2 axis, and a heat map.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::plot::{
    draw_header, font, input_error, render_png, shorten, Canvas, DrawResult, GREY, HEADER_PX,
};
use super::ReportError;

const OURS: RGBColor = RGBColor(31, 119, 180);
const PAPER: RGBColor = RGBColor(255, 127, 14);
const THIRD: RGBColor = RGBColor(44, 160, 44);

/// One panel of [`plot_panels`]: per category our value and the paper's (if any).
#[derive(Debug, Clone)]
pub struct Panel {
    /// The y axis.
    pub y_desc: String,
    /// Per category, ours.
    pub ours: Vec<f64>,
    /// Per category, the paper's, where it gives one.
    pub paper: Vec<Option<f64>>,
    /// A third series drawn as a thinner bar (e.g. the share of time-outs), if any.
    pub third: Option<(String, Vec<f64>)>,
}

/// Width of a plot with `n` categories side by side: 130 px each beside the axes, at
/// least 700.
fn category_plot_width(n: usize) -> u32 {
    (180 + 130 * n as u32).max(700)
}

/// The categories' axis labels on a plot `width` wide: each as long as its share of the
/// width holds (about 7 px per character of the 13 px axis font), at least 22 characters.
fn category_names(categories: &[String], width: u32) -> Vec<String> {
    let share = f64::from(width.saturating_sub(180)) / categories.len().max(1) as f64;
    let chars = ((share / 7.0) as usize).max(22);
    categories.iter().map(|c| shorten(c, chars)).collect()
}

/// Bars of ours (blue) and the paper's (orange) per category, one panel per entry of
/// `panels`, stacked.
pub fn plot_panels(
    path: &Path,
    title: &str,
    categories: &[String],
    panels: &[Panel],
) -> Result<(), ReportError> {
    if categories.is_empty() || panels.is_empty() {
        return Err(input_error(path, "no conditions to plot"));
    }
    if panels
        .iter()
        .any(|p| p.ours.len() != categories.len() || p.paper.len() != categories.len())
    {
        return Err(input_error(
            path,
            "a panel's values do not match the conditions",
        ));
    }
    let height = HEADER_PX + 300 * panels.len() as u32;
    let width = category_plot_width(categories.len());
    let names = category_names(categories, width);
    render_png(path, (width, height), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        let mut subtitle = "blue bars: ours; orange bars: the paper's".to_owned();
        for (label, _) in panels.iter().filter_map(|p| p.third.as_ref()) {
            subtitle.push_str(&format!("; thin green bars: {label}"));
        }
        draw_header(&header, title, &subtitle)?;
        let areas = body.split_evenly((panels.len(), 1));
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, &names, panel)?;
        }
        Ok(())
    })
}

fn draw_panel(area: &Canvas<'_>, names: &[String], panel: &Panel) -> DrawResult {
    let n = names.len();
    let top = (panel.ours.iter().copied())
        .chain(panel.paper.iter().flatten().copied())
        .chain(panel.third.iter().flat_map(|t| t.1.iter().copied()))
        .fold(1.0, f64::max)
        * 1.15;
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..top)?;
    let label = |x: &f64| category_label(names, *x);
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n.max(2) * 2 + 1)
        .x_label_formatter(&label)
        .y_desc(panel.y_desc.as_str())
        .label_style(font(13))
        .axis_desc_style(font(15))
        .draw()?;
    let bar = |i: usize, offset: f64, w: f64, v: f64, c: RGBColor| {
        let x = i as f64 + offset;
        Rectangle::new([(x - w / 2.0, 0.0), (x + w / 2.0, v)], c.filled())
    };
    chart.draw_series((0..n).map(|i| bar(i, -0.17, 0.3, panel.ours[i], OURS)))?;
    chart
        .draw_series((0..n).filter_map(|i| panel.paper[i].map(|v| bar(i, 0.17, 0.3, v, PAPER))))?;
    if let Some((_, third)) = &panel.third {
        chart.draw_series((0..n).map(|i| bar(i, 0.0, 0.08, third[i], THIRD)))?;
    }
    let value = |i: usize, offset: f64, v: f64| {
        Text::new(
            format!("{v:.1}"),
            (i as f64 + offset, v + top * 0.02),
            font(12).pos(Pos::new(HPos::Center, VPos::Bottom)),
        )
    };
    chart.draw_series((0..n).map(|i| value(i, -0.17, panel.ours[i])))?;
    chart.draw_series((0..n).filter_map(|i| panel.paper[i].map(|v| value(i, 0.17, v))))?;
    Ok(())
}

/// The x label at `x` of a category axis (category `i` at `x = i`): its name at whole
/// positions, else none.
fn category_label(names: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
        names[i as usize].clone()
    } else {
        String::new()
    }
}

/// Box plots of `values` per category (box: quartiles; line: median; whiskers: 5th and
/// 95th percentiles; dots beyond), with the paper's median as an orange tick where given.
pub fn plot_distributions(
    path: &Path,
    title: &str,
    y_desc: &str,
    categories: &[String],
    values: &[Vec<f64>],
    paper_medians: &[Option<f64>],
) -> Result<(), ReportError> {
    let sorted = sorted_finite(values, |v| v);
    let top = sorted
        .iter()
        .filter_map(|v| v.last().copied())
        .fold(1.0, f64::max)
        * 1.05;
    let axis = BoxAxis {
        y_desc,
        y: 0.0..top,
        log10: false,
        band: None,
    };
    let subtitle = "box: quartiles, white line: median, whiskers: 5th-95th percentile; orange tick: the paper's median";
    draw_boxes(
        path,
        (title, subtitle),
        categories,
        &sorted,
        paper_medians,
        &axis,
    )
}

/// Box plots as [`plot_distributions`] on a log-10 y axis (ticks at the powers of ten,
/// labelled `1e9`, `1e10`, ...), with the range `band` (`lo`, `hi`, unlogged) shaded
/// orange across the plot; non-positive values are left out.
pub fn plot_log_distributions(
    path: &Path,
    (title, subtitle): (&str, &str),
    y_desc: &str,
    categories: &[String],
    values: &[Vec<f64>],
    band: Option<(f64, f64)>,
) -> Result<(), ReportError> {
    let sorted = sorted_finite(values, f64::log10);
    if sorted.iter().all(Vec::is_empty) {
        return Err(input_error(
            path,
            "no positive values to plot on a log axis",
        ));
    }
    let band = band
        .filter(|&(lo, hi)| lo > 0.0 && hi > lo)
        .map(|(lo, hi)| (lo.log10(), hi.log10()));
    let (lo, hi) = (sorted.iter().flatten().copied())
        .chain(band.into_iter().flat_map(|(lo, hi)| [lo, hi]))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let axis = BoxAxis {
        y_desc,
        y: (lo - 0.1).floor()..(hi + 0.1).ceil(),
        log10: true,
        band,
    };
    draw_boxes(path, (title, subtitle), categories, &sorted, &[], &axis)
}

/// Each category's values mapped by `f`, the finite ones sorted.
fn sorted_finite(values: &[Vec<f64>], f: impl Fn(f64) -> f64) -> Vec<Vec<f64>> {
    (values.iter())
        .map(|v| {
            let mut v: Vec<f64> = v.iter().map(|&x| f(x)).filter(|x| x.is_finite()).collect();
            v.sort_by(f64::total_cmp);
            v
        })
        .collect()
}

/// The y axis of [`draw_boxes`]: its range (in log 10 when `log10`) and a shaded band.
struct BoxAxis<'a> {
    y_desc: &'a str,
    y: std::ops::Range<f64>,
    log10: bool,
    band: Option<(f64, f64)>,
}

/// One box per category of the `sorted` values on `axis`, with the paper's medians.
fn draw_boxes(
    path: &Path,
    (title, subtitle): (&str, &str),
    categories: &[String],
    sorted: &[Vec<f64>],
    paper_medians: &[Option<f64>],
    axis: &BoxAxis<'_>,
) -> Result<(), ReportError> {
    if categories.is_empty() || sorted.len() != categories.len() {
        return Err(input_error(path, "no distributions to plot"));
    }
    let n = categories.len();
    let width = category_plot_width(n);
    let names = category_names(categories, width);
    render_png(path, (width, HEADER_PX + 420), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(&header, title, subtitle)?;
        let mut chart = ChartBuilder::on(&body)
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), axis.y.clone())?;
        let label = |x: &f64| category_label(&names, *x);
        let y_label = |y: &f64| power_of_ten_label(*y);
        let mut mesh = chart.configure_mesh();
        mesh.disable_x_mesh()
            .x_labels(n.max(2) * 2 + 1)
            .x_label_formatter(&label)
            .y_desc(axis.y_desc)
            .label_style(font(13))
            .axis_desc_style(font(15));
        if axis.log10 {
            mesh.y_label_formatter(&y_label).light_line_style(WHITE);
        }
        mesh.draw()?;
        if let Some((lo, hi)) = axis.band {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(-0.5, lo), (n as f64 - 0.5, hi)],
                PAPER.mix(0.18).filled(),
            )))?;
        }
        for (i, v) in sorted.iter().enumerate() {
            let paper = paper_medians.get(i).copied().flatten();
            draw_box(&mut chart, i as f64, v, paper)?;
        }
        Ok(())
    })
}

/// The label of a log-10 axis tick at `v`: `1eV` where `v` is whole, else none.
fn power_of_ten_label(v: f64) -> String {
    let whole = v.round();
    match (v - whole).abs() < 1e-6 {
        true => format!("1e{whole:.0}"),
        false => String::new(),
    }
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b, plotters::backend::RGBPixel>,
    Cartesian2d<RangedCoordf64, RangedCoordf64>,
>;

/// One box of [`plot_distributions`] at `x`: `v` sorted; `paper` the paper's median.
fn draw_box(chart: &mut Chart<'_, '_>, x: f64, v: &[f64], paper: Option<f64>) -> DrawResult {
    if v.is_empty() {
        return Ok(());
    }
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let (lo, hi) = (q(0.05), q(0.95));
    chart.draw_series(std::iter::once(PathElement::new(
        vec![(x, lo), (x, hi)],
        BLACK.stroke_width(1),
    )))?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x - 0.2, q(0.25)), (x + 0.2, q(0.75))],
        OURS.filled(),
    )))?;
    // A box of no height (all values alike) shows as its median line, in the box colour.
    let median = match q(0.25) == q(0.75) {
        true => OURS.stroke_width(3),
        false => WHITE.stroke_width(2),
    };
    chart.draw_series(std::iter::once(PathElement::new(
        vec![(x - 0.2, q(0.5)), (x + 0.2, q(0.5))],
        median,
    )))?;
    chart.draw_series(
        v.iter()
            .filter(|&&y| y < lo || y > hi)
            .map(|&y| Circle::new((x, y), 2, GREY.filled())),
    )?;
    if let Some(m) = paper {
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(x + 0.22, m), (x + 0.34, m)],
            PAPER.stroke_width(3),
        )))?;
    }
    Ok(())
}

/// One line of [`plot_curves`].
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
    /// Drawn as separate orange markers (the paper's values) instead of a blue line.
    pub paper: bool,
}

/// Curves against `x`, one panel per `(y_desc, curves)`; the x axis is log 2 when
/// `log2_x`.
pub fn plot_curves(
    path: &Path,
    title: &str,
    x_desc: &str,
    log2_x: bool,
    panels: &[(String, Vec<Curve>)],
) -> Result<(), ReportError> {
    let xs: Vec<f64> = (panels.iter())
        .flat_map(|(_, c)| c.iter().flat_map(|c| c.points.iter().map(|p| p.0)))
        .collect();
    if xs.is_empty() || (log2_x && xs.iter().any(|&x| x <= 0.0)) {
        return Err(input_error(
            path,
            "no points to plot (or a non-positive x on a log axis)",
        ));
    }
    let tx = |x: f64| if log2_x { x.log2() } else { x };
    let (x_lo, x_hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(tx(x)), b.max(tx(x)))
        });
    let pad = ((x_hi - x_lo) * 0.05).max(0.5);
    render_png(path, (900, HEADER_PX + 330 * panels.len() as u32), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(&header, title, curves_subtitle(panels))?;
        let areas = body.split_evenly((panels.len(), 1));
        for (area, (y_desc, curves)) in areas.iter().zip(panels) {
            draw_curves(
                area,
                (x_desc, y_desc),
                (x_lo - pad)..(x_hi + pad),
                log2_x,
                curves,
            )?;
        }
        Ok(())
    })
}

/// The subtitle of [`plot_curves`]: the paper's markers are named only where a curve
/// has them (Fig. 7b has none).
fn curves_subtitle(panels: &[(String, Vec<Curve>)]) -> &'static str {
    match (panels.iter()).any(|(_, curves)| curves.iter().any(|c| c.paper)) {
        true => "blue: ours; orange markers: the paper's values",
        false => "blue: ours (the paper gives no values to draw)",
    }
}

/// One panel of [`plot_curves`] over the (transformed) x range `x`.
fn draw_curves(
    area: &Canvas<'_>,
    (x_desc, y_desc): (&str, &str),
    x: std::ops::Range<f64>,
    log2_x: bool,
    curves: &[Curve],
) -> DrawResult {
    let tx = |x: f64| if log2_x { x.log2() } else { x };
    let top = (curves.iter())
        .flat_map(|c| c.points.iter().map(|p| p.1))
        .fold(1.0, f64::max)
        * 1.12;
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x, 0.0..top)?;
    let x_label = |x: &f64| match log2_x {
        true => power_of_two_label(*x),
        false => format!("{x:.0}"),
    };
    chart
        .configure_mesh()
        .x_label_formatter(&x_label)
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(font(13))
        .axis_desc_style(font(15))
        .draw()?;
    for curve in curves {
        let points: Vec<(f64, f64)> = curve.points.iter().map(|&(x, y)| (tx(x), y)).collect();
        if curve.paper {
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| TriangleMarker::new(p, 8, PAPER.filled())),
                )?
                .label(curve.label.as_str())
                .legend(|(x, y)| TriangleMarker::new((x + 8, y), 6, PAPER.filled()));
        } else {
            chart
                .draw_series(LineSeries::new(points.clone(), OURS.stroke_width(2)))?
                .label(curve.label.as_str())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], OURS.stroke_width(2)));
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, OURS.filled())))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(GREY)
        .label_font(font(13))
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    Ok(())
}

/// One panel of [`plot_log_log`]: its axes and curves (each its own colour).
#[derive(Debug, Clone)]
pub struct LogLogPanel {
    /// The x axis.
    pub x_desc: String,
    /// The y axis.
    pub y_desc: String,
    /// The curves; `paper` is ignored.
    pub curves: Vec<Curve>,
}

const SERIES: [RGBColor; 4] = [OURS, PAPER, THIRD, RGBColor(148, 103, 189)];

/// Curves on log-log axes (log 2 both ways, ticks labelled with the values), one panel
/// each: how a cost grows with a size.
pub fn plot_log_log(
    path: &Path,
    title: &str,
    subtitle: &str,
    panels: &[LogLogPanel],
) -> Result<(), ReportError> {
    let all = || {
        panels
            .iter()
            .flat_map(|p| p.curves.iter().flat_map(|c| c.points.iter()))
    };
    if all().next().is_none() || all().any(|&(x, y)| !(x > 0.0 && y > 0.0)) {
        return Err(input_error(
            path,
            "no points to plot (or a non-positive value on a log axis)",
        ));
    }
    render_png(path, (900, HEADER_PX + 330 * panels.len() as u32), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(&header, title, subtitle)?;
        let areas = body.split_evenly((panels.len(), 1));
        for (area, panel) in areas.iter().zip(panels) {
            let points = || panel.curves.iter().flat_map(|c| c.points.iter());
            let range = |v: &dyn Fn(&(f64, f64)) -> f64| {
                let (lo, hi) = points().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(v(p).log2()), b.max(v(p).log2()))
                });
                let pad = ((hi - lo) * 0.08).max(0.3);
                (lo - pad)..(hi + pad)
            };
            let mut chart = ChartBuilder::on(area)
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(range(&|p| p.0), range(&|p| p.1))?;
            let tick = |v: &f64| power_of_two_label(*v);
            chart
                .configure_mesh()
                .x_label_formatter(&tick)
                .y_label_formatter(&tick)
                .x_desc(panel.x_desc.as_str())
                .y_desc(panel.y_desc.as_str())
                .label_style(font(13))
                .axis_desc_style(font(15))
                .draw()?;
            for (i, curve) in panel.curves.iter().enumerate() {
                let colour = SERIES[i % SERIES.len()];
                let logged: Vec<(f64, f64)> = curve
                    .points
                    .iter()
                    .map(|&(x, y)| (x.log2(), y.log2()))
                    .collect();
                chart
                    .draw_series(LineSeries::new(logged.clone(), colour.stroke_width(2)))?
                    .label(curve.label.as_str())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
                    });
                chart.draw_series(logged.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(GREY)
                .label_font(font(13))
                .position(SeriesLabelPosition::UpperLeft)
                .draw()?;
        }
        Ok(())
    })
}

/// The label of a log-2 axis tick at `v`: `2^v` where `v` is whole (a power of two), else
/// none, so that the ticks read 1, 2, 4, 8, ...
fn power_of_two_label(v: f64) -> String {
    let whole = v.round();
    if (v - whole).abs() > 1e-6 {
        return String::new();
    }
    let value = 2f64.powf(whole);
    if value >= 1.0 {
        format!("{value:.0}")
    } else {
        format!("{value}")
    }
}

/// A heat map of `values[row][column]` in [0, 1] (`None`: blank), rows and columns
/// labelled (every `label_every`-th).
pub fn plot_heat_map(
    path: &Path,
    title: &str,
    subtitle: &str,
    (rows, columns): (&[String], &[String]),
    values: &[Vec<Option<f64>>],
) -> Result<(), ReportError> {
    if rows.is_empty() || columns.is_empty() || values.len() != rows.len() {
        return Err(input_error(path, "no cells to plot"));
    }
    let cell = (720 / columns.len().max(rows.len()) as u32).clamp(6, 40);
    let label_px = 170;
    let width = label_px + cell * columns.len() as u32 + 40;
    let height = HEADER_PX + label_px + cell * rows.len() as u32 + 20;
    let every = (12 / cell as usize).max(1);
    render_png(path, (width, height), |root| {
        let (header, body) = root.split_vertically(HEADER_PX);
        draw_header(&header, title, subtitle)?;
        let (x0, y0) = (label_px as i32, label_px as i32);
        let c = cell as i32;
        for (r, row) in values.iter().enumerate() {
            for (k, v) in row.iter().enumerate() {
                let Some(v) = v else { continue };
                let v = v.clamp(0.0, 1.0);
                // White (0) to dark blue (1).
                let shade = |a: u8, b: u8| (f64::from(a) + (f64::from(b) - f64::from(a)) * v) as u8;
                let colour = RGBColor(shade(255, 8), shade(255, 48), shade(255, 107));
                let (x, y) = (x0 + k as i32 * c, y0 + r as i32 * c);
                body.draw(&Rectangle::new(
                    [(x, y), (x + c - 1, y + c - 1)],
                    colour.filled(),
                ))?;
            }
        }
        let style = font(11);
        for (r, name) in rows.iter().enumerate().filter(|(r, _)| r % every == 0) {
            let pos = Pos::new(HPos::Right, VPos::Center);
            body.draw_text(
                &shorten(name, 24),
                &style.pos(pos),
                (x0 - 4, y0 + r as i32 * c + c / 2),
            )?;
        }
        for (k, name) in columns.iter().enumerate().filter(|(k, _)| k % every == 0) {
            let pos = Pos::new(HPos::Left, VPos::Center);
            let style = style.transform(FontTransform::Rotate270).pos(pos);
            body.draw_text(
                &shorten(name, 24),
                &style,
                (x0 + k as i32 * c + c / 2, y0 - 4),
            )?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::plot::tests::inspect_png;

    #[test]
    fn category_labels_take_their_share_of_the_width() {
        let names = |n: usize, label: &str| {
            let categories = vec![label.to_owned(); n];
            category_names(&categories, category_plot_width(n))
        };
        // Fig. 5's three conditions: a condition not run yet keeps its whole name.
        assert_eq!(
            names(3, "surface_nohyp (not run)")[0],
            "surface_nohyp (not run)"
        );
        // Many conditions: 130 px each, the 22-character floor.
        let long = "randrot_noise_77obj_surf_agent";
        let short = &names(10, long)[0];
        assert_eq!(short.chars().count(), 22);
        assert!(short.starts_with("randrot_no") && short.ends_with("f_agent"));
    }

    #[test]
    fn every_figure_draws_something_and_refuses_empty_input() {
        let dir = tempfile::tempdir().unwrap();
        let cats: Vec<String> = ["a", "b"].map(String::from).to_vec();
        let panel = Panel {
            y_desc: "% correct".into(),
            ours: vec![90.0, 80.0],
            paper: vec![Some(95.0), None],
            third: Some(("time-outs".into(), vec![5.0, 10.0])),
        };
        let p = dir.path().join("bars.png");
        plot_panels(&p, "t", &cats, &[panel]).unwrap();
        assert!(inspect_png(&p).2 > 0.01);
        let p = dir.path().join("box.png");
        plot_distributions(
            &p,
            "t",
            "deg",
            &cats,
            &[vec![1.0, 2.0, 30.0], vec![]],
            &[Some(3.0), None],
        )
        .unwrap();
        assert!(inspect_png(&p).2 > 0.01);
        let p = dir.path().join("log_box.png");
        plot_log_distributions(
            &p,
            ("t", "s"),
            "FLOPs",
            &cats,
            &[vec![1e9, 2e10, 3e10], vec![0.0, 5e12]],
            Some((4e9, 5e11)),
        )
        .unwrap();
        assert!(inspect_png(&p).2 > 0.01);
        assert!(
            plot_log_distributions(&p, ("t", "s"), "y", &cats, &[vec![0.0], vec![]], None).is_err()
        );
        assert_eq!(power_of_ten_label(10.0), "1e10");
        assert_eq!(power_of_ten_label(9.5), "");
        let p = dir.path().join("curve.png");
        let curves = vec![
            Curve {
                label: "ours".into(),
                points: vec![(1.0, 50.0), (8.0, 90.0)],
                paper: false,
            },
            Curve {
                label: "paper".into(),
                points: vec![(1.0, 50.0)],
                paper: true,
            },
        ];
        let panels = [("% correct".to_owned(), curves)];
        plot_curves(&p, "t", "rotations", true, &panels).unwrap();
        assert!(inspect_png(&p).2 > 0.01);
        assert!(curves_subtitle(&panels).contains("orange markers"));
        let ours_only = [("% correct".to_owned(), panels[0].1[..1].to_vec())];
        assert!(!curves_subtitle(&ours_only).contains("orange"));
        let p = dir.path().join("heat.png");
        plot_heat_map(
            &p,
            "t",
            "s",
            (&cats, &cats),
            &[vec![Some(1.0), None], vec![Some(0.5), Some(0.0)]],
        )
        .unwrap();
        assert!(inspect_png(&p).2 > 0.01);
        assert!(plot_panels(&p, "t", &[], &[]).is_err());
        assert!(plot_curves(&p, "t", "x", true, &[]).is_err());
        assert!(plot_heat_map(&p, "t", "s", (&[], &[]), &[]).is_err());
    }
}
