//! The report's figures, drawn as SVG with plotters (SVG backend only, so the report needs no fonts,
//! images or network): curves with a band of one standard deviation, small multiples per dimension, the
//! action-category bars and the win-rate heatmap.

use crate::error::EvalError;
use crate::metrics::Point;
use plotters::coord::Shift;
use plotters::prelude::*;

/// Width of a figure in pixels.
pub const WIDTH: u32 = 760;
/// Height of a single-panel figure in pixels.
pub const HEIGHT: u32 = 380;

fn fail(figure: &str) -> impl Fn(String) -> EvalError + '_ {
    move |message| EvalError::Figure { figure: figure.to_owned(), message }
}

fn colour(i: usize) -> RGBColor {
    // Colour-blind-safe (Okabe-Ito), then plotters' palette.
    const OKABE_ITO: [RGBColor; 7] = [
        RGBColor(0, 114, 178),
        RGBColor(213, 94, 0),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(230, 159, 0),
        RGBColor(86, 180, 233),
        RGBColor(120, 120, 120),
    ];
    OKABE_ITO.get(i).copied().unwrap_or_else(|| {
        let c = Palette99::pick(i).to_rgba();
        RGBColor(c.0, c.1, c.2)
    })
}

/// `count` segments on an axis (plotters' segmented `0..m` has `m + 1` segments, the last one empty here).
fn segments(count: usize) -> plotters::coord::ranged1d::SegmentedCoord<plotters::coord::types::RangedCoordusize> {
    (0..count.saturating_sub(1)).into_segmented()
}

/// One line of a chart: its label and its points.
pub struct Line<'a> {
    /// Legend text.
    pub label: String,
    /// The curve (mean and spread per step).
    pub points: &'a [Point],
}

fn bounds(lines: &[Line], reference: Option<f64>) -> (u32, f64) {
    let max_step = lines.iter().flat_map(|l| l.points.iter().map(|p| p.step)).max().unwrap_or(1).max(1);
    let max_y =
        lines.iter().flat_map(|l| l.points.iter().map(|p| p.mean + p.std)).chain(reference).fold(1.0_f64, f64::max);
    (max_step, max_y * 1.1)
}

/// How a chart shows the spread (one standard deviation across trials) around each mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Spread {
    /// A shaded band (a large chart, where the bands stay readable).
    Band,
    /// A whisker per step, each line set a little aside (small multiples, where bands would cover each other).
    Whiskers,
}

/// The x-axis: the steps, with room either side for lines set aside ([`Spread::Whiskers`]).
fn x_range(max_step: u32, spread: Spread) -> std::ops::Range<f64> {
    match spread {
        Spread::Band => 0.0..f64::from(max_step),
        Spread::Whiskers => -0.25..f64::from(max_step) + 0.25,
    }
}

/// A step's label on the x-axis: whole steps from 0 only.
fn step_label(v: f64) -> String {
    if v < -1e-9 || (v - v.round()).abs() > 1e-6 {
        return String::new();
    }
    (v.round() as i64).to_string()
}

#[allow(clippy::too_many_arguments)]
fn draw_lines(
    area: &DrawingArea<SVGBackend, Shift>,
    title: &str,
    y_label: &str,
    lines: &[Line],
    reference: Option<(f64, &str)>,
    legend: bool,
    y_max: Option<f64>,
    spread: Spread,
) -> Result<(), String> {
    let (max_step, auto_max) = bounds(lines, reference.map(|r| r.0));
    let y_max = y_max.unwrap_or(auto_max);
    let small = area.dim_in_pixel().1 < 260;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", if small { 14 } else { 18 }))
        .margin(8)
        .x_label_area_size(if small { 22 } else { 34 })
        .y_label_area_size(if small { 30 } else { 48 })
        .build_cartesian_2d(x_range(max_step, spread), 0f64..y_max)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(if small { "" } else { "step" })
        .y_desc(if small { "" } else { y_label })
        .x_labels((max_step as usize + 1).min(13))
        .x_label_formatter(&|v| step_label(*v))
        .y_labels(if small { 4 } else { 8 })
        .draw()
        .map_err(|e| e.to_string())?;
    let n = lines.len().max(1) as f64;
    for (i, line) in lines.iter().enumerate() {
        let c = colour(i);
        // Small multiples set each line a little aside (at most a fifth of a step between neighbours) and
        // draw its spread as whiskers, so no line's spread covers another's.
        let shift = match spread {
            Spread::Band => 0.0,
            Spread::Whiskers => (i as f64 - (n - 1.0) / 2.0) * (0.4 / n).min(0.2),
        };
        let x = |p: &Point| f64::from(p.step) + shift;
        if spread == Spread::Whiskers {
            let whiskers = line.points.iter().filter(|p| p.std > 0.0).map(|p| {
                let (lo, hi) = ((p.mean - p.std).clamp(0.0, y_max), (p.mean + p.std).min(y_max));
                PathElement::new(vec![(x(p), lo), (x(p), hi)], c.mix(0.7).stroke_width(2))
            });
            chart.draw_series(whiskers).map_err(|e| e.to_string())?;
        } else if line.points.iter().any(|p| p.std > 0.0) {
            // Kept inside the axes, so a wide band never spills over the panel's title or a neighbour.
            let upper = line.points.iter().map(|p| (f64::from(p.step), (p.mean + p.std).min(y_max)));
            let lower = line.points.iter().rev().map(|p| (f64::from(p.step), (p.mean - p.std).clamp(0.0, y_max)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    c.mix(0.18).filled(),
                )))
                .map_err(|e| e.to_string())?;
        }
        let series = chart
            .draw_series(LineSeries::new(line.points.iter().map(|p| (x(p), p.mean)), c.stroke_width(2)))
            .map_err(|e| e.to_string())?;
        if legend {
            series
                .label(line.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
        }
    }
    if let Some((value, label)) = reference {
        let dashes = (0..max_step * 4).map(|k| {
            let x0 = f64::from(k) / 4.0;
            PathElement::new(vec![(x0, value), (x0 + 0.125, value)], BLACK.stroke_width(1))
        });
        let series = chart.draw_series(dashes).map_err(|e| e.to_string())?;
        if legend {
            series
                .label(label.to_owned())
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 6, y)], BLACK.stroke_width(1)));
        }
    }
    if legend {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// One chart of curves, each with a band of one standard deviation.
pub fn curves(title: &str, y_label: &str, lines: &[Line]) -> Result<String, EvalError> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(title)(e.to_string()))?;
        draw_lines(&root, title, y_label, lines, None, true, None, Spread::Band).map_err(fail(title))?;
        root.present().map_err(|e| fail(title)(e.to_string()))?;
    }
    Ok(svg)
}

/// One panel of small multiples.
pub struct Panel<'a> {
    /// The panel's title (a dimension).
    pub title: String,
    /// Its lines.
    pub lines: Vec<Line<'a>>,
    /// A dashed reference value (the expected value), if any.
    pub reference: Option<f64>,
}

/// Small multiples, one panel per dimension, three per row; the first panel carries the legend. Every
/// panel has the same y-scale (`y_max`, else the largest any panel needs), so panels compare at a glance.
pub fn panels(title: &str, panels: &[Panel], y_max: Option<f64>) -> Result<String, EvalError> {
    let shared = panels.iter().map(|p| bounds(&p.lines, p.reference).1).fold(1.0_f64, f64::max);
    let y_max = Some(y_max.unwrap_or(shared));
    let cols = 3usize;
    let rows = panels.len().div_ceil(cols).max(1);
    let height = 40 + 220 * rows as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(title)(e.to_string()))?;
        let root = root.titled(title, ("sans-serif", 18)).map_err(|e| fail(title)(e.to_string()))?;
        let cells = root.split_evenly((rows, cols));
        for (i, (panel, cell)) in panels.iter().zip(cells.iter()).enumerate() {
            let reference = panel.reference.map(|r| (r, "expected"));
            draw_lines(cell, &panel.title, "", &panel.lines, reference, i == 0, y_max, Spread::Whiskers)
                .map_err(fail(title))?;
        }
        root.present().map_err(|e| fail(title)(e.to_string()))?;
    }
    Ok(svg)
}

/// Grouped bars: per category (x), one bar per series.
pub fn bars(title: &str, categories: &[&str], series: &[(String, Vec<f64>)]) -> Result<String, EvalError> {
    let max = series.iter().flat_map(|(_, vs)| vs.iter().copied()).fold(1.0_f64, f64::max) * 1.15;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT + 40)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(title)(e.to_string()))?;
        // Axis labels short enough to sit side by side: "Creative and Artistic Expression" -> "Creative & Artistic".
        let names: Vec<String> = categories
            .iter()
            .map(|c| c.replace(" and ", " & ").split(' ').take(3).collect::<Vec<_>>().join(" "))
            .collect();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(56)
            .y_label_area_size(48)
            .build_cartesian_2d(segments(categories.len()), 0f64..max)
            .map_err(|e| fail(title)(e.to_string()))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .y_desc("share of actions (%)")
            .x_label_style(("sans-serif", 11))
            .x_label_formatter(&|v| match v {
                SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
                _ => String::new(),
            })
            .draw()
            .map_err(|e| fail(title)(e.to_string()))?;
        let m = series.len().max(1) as i32;
        for (s, (label, values)) in series.iter().enumerate() {
            let c = colour(s);
            for (i, v) in values.iter().enumerate() {
                let (left, base) = chart.backend_coord(&(SegmentValue::Exact(i), 0.0));
                let (right, top) = chart.backend_coord(&(SegmentValue::Exact(i + 1), *v));
                let width = right - left;
                let pad = width / 10;
                let each = (width - 2 * pad) / m;
                let x0 = left + pad + each * s as i32;
                root.draw(&Rectangle::new([(x0, top), (x0 + each - 1, base)], c.filled()))
                    .map_err(|e| fail(title)(e.to_string()))?;
            }
            let (lx, ly) = (WIDTH as i32 - 170, 40 + 18 * s as i32);
            root.draw(&Rectangle::new([(lx, ly), (lx + 12, ly + 12)], c.filled()))
                .map_err(|e| fail(title)(e.to_string()))?;
            root.draw(&Text::new(label.clone(), (lx + 18, ly), ("sans-serif", 13)))
                .map_err(|e| fail(title)(e.to_string()))?;
        }
        root.present().map_err(|e| fail(title)(e.to_string()))?;
    }
    Ok(svg)
}

/// A heatmap of `rates[row][col]` in 0..=1 (None where no comparison was made): the row's win rate against
/// the column.
pub fn heatmap(title: &str, names: &[String], rates: &[Vec<Option<f64>>]) -> Result<String, EvalError> {
    let n = names.len().max(1);
    let size = (WIDTH.min(140 + 110 * n as u32)).max(360);
    // The colour key's strip, right of the cells.
    const KEY: u32 = 80;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (size + KEY, size)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(title)(e.to_string()))?;
        let (cells, key) = root.split_horizontally(size);
        draw_key(&key, size).map_err(fail(title))?;
        let root = cells;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(90)
            .build_cartesian_2d(segments(n), segments(n))
            .map_err(|e| fail(title)(e.to_string()))?;
        let label = |v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) => names.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        // Rows are drawn from the top: segment y holds row n - 1 - y.
        let row_label = |v: &SegmentValue<usize>| match v {
            SegmentValue::CenterOf(i) if *i < n => names.get(n - 1 - i).cloned().unwrap_or_default(),
            _ => String::new(),
        };
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("opponent")
            .y_desc("win rate of")
            .x_label_formatter(&label)
            .y_label_formatter(&row_label)
            .draw()
            .map_err(|e| fail(title)(e.to_string()))?;
        for (r, row) in rates.iter().enumerate() {
            for (c, rate) in row.iter().enumerate() {
                // Row r is drawn from the top.
                let y = n - 1 - r;
                let fill = rate.map_or(RGBColor(230, 230, 230), rate_colour);
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [
                            (SegmentValue::Exact(c), SegmentValue::Exact(y)),
                            (SegmentValue::Exact(c + 1), SegmentValue::Exact(y + 1)),
                        ],
                        fill.filled(),
                    )))
                    .map_err(|e| fail(title)(e.to_string()))?;
                let text = rate.map_or("-".to_owned(), |v| format!("{:.0}%", v * 100.0));
                let (px, py) = chart.backend_coord(&(SegmentValue::CenterOf(c), SegmentValue::CenterOf(y)));
                root.draw(&Text::new(text, (px - 14, py - 7), ("sans-serif", 14)))
                    .map_err(|e| fail(title)(e.to_string()))?;
            }
        }
        root.present().map_err(|e| fail(title)(e.to_string()))?;
    }
    Ok(svg)
}

/// The heatmap's colour of a win rate in 0..=1: white for 0, deep blue for 1.
fn rate_colour(v: f64) -> RGBColor {
    let v = v.clamp(0.0, 1.0);
    RGBColor(255 - (v * 200.0) as u8, 255 - (v * 120.0) as u8, 255)
}

/// The heatmap's colour key: the colour of each win rate from 0 % (bottom) to 100 % (top), labelled.
fn draw_key(area: &DrawingArea<SVGBackend, Shift>, height: u32) -> Result<(), String> {
    let (top, bottom) = (50i32, height as i32 - 60);
    let steps = 20;
    let each = (bottom - top) / steps;
    for k in 0..steps {
        let v = 1.0 - (f64::from(k) + 0.5) / f64::from(steps);
        let y = top + each * k;
        area.draw(&Rectangle::new([(10, y), (28, y + each)], rate_colour(v).filled())).map_err(|e| e.to_string())?;
    }
    area.draw(&Rectangle::new([(10, top), (28, top + each * steps)], BLACK.mix(0.4))).map_err(|e| e.to_string())?;
    let style = ("sans-serif", 12);
    for (label, v) in [("100%", 1.0), ("50%", 0.5), ("0%", 0.0)] {
        let y = top + (f64::from(each * steps) * (1.0 - v)) as i32 - 6;
        area.draw(&Text::new(label, (33, y), style)).map_err(|e| e.to_string())?;
    }
    area.draw(&Text::new("win rate", (4, top - 22), style)).map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(step: u32, mean: f64, std: f64) -> Point {
        Point { step, mean, std, trials: 2 }
    }

    #[test]
    fn figures_are_svg_documents_with_their_labels() {
        let pts = [p(0, 10.0, 0.0), p(1, 8.0, 1.0), p(2, 5.0, 1.5)];
        let svg = curves("Dissatisfaction", "dissatisfaction", &[Line { label: "d2a".into(), points: &pts }]).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("d2a") && svg.contains("Dissatisfaction"), "{svg}");
        assert!(svg.contains("<polygon"), "a band for the spread");
        let bars =
            bars("Categories", &["Socializing", "Eating and Drinking"], &[("d2a".into(), vec![50.0, 50.0])]).unwrap();
        assert!(bars.contains("Socializing") && bars.matches("<rect").count() >= 3);
        let heat =
            heatmap("Win rate", &["d2a".into(), "react".into()], &[vec![None, Some(0.75)], vec![Some(0.25), None]])
                .unwrap();
        assert!(heat.contains("75%") && heat.contains("25%"));
        assert!(heat.contains("win rate") && heat.contains("100%") && heat.contains("50%"), "a colour key: {heat}");
    }

    /// (x, y, text) of every `<text>` element.
    fn texts(svg: &str) -> Vec<(f64, f64, String)> {
        let attr = |tag: &str, name: &str| -> f64 {
            let key = format!(" {name}=\"");
            tag.find(&key).and_then(|i| tag[i + key.len()..].split('"').next()?.parse().ok()).unwrap_or(f64::NAN)
        };
        svg.split("<text")
            .skip(1)
            .filter_map(|t| {
                let (tag, rest) = t.split_once('>')?;
                Some((attr(tag, "x"), attr(tag, "y"), rest.split('<').next()?.trim().to_owned()))
            })
            .collect()
    }

    #[test]
    fn small_multiples_share_one_y_scale() {
        let low = [p(0, 1.0, 0.0), p(1, 2.0, 0.5)];
        let high = [p(0, 6.0, 0.0), p(1, 8.0, 1.0)];
        let panel = |title: &str, points| Panel {
            title: title.into(),
            lines: vec![Line { label: "d2a".into(), points }],
            reference: None,
        };
        let svg = panels("Per dimension", &[panel("low", &low[..]), panel("high", &high[..])], None).unwrap();
        // The y labels (numbers left of each panel's plot) of the first and the second panel.
        let labels = |from: f64, to: f64| {
            let mut ys: Vec<String> = texts(&svg)
                .into_iter()
                .filter(|(x, _, t)| *x >= from && *x < to && t.contains('.') && t.parse::<f64>().is_ok())
                .map(|(_, _, t)| t)
                .collect();
            ys.sort();
            ys
        };
        let third = f64::from(WIDTH) / 3.0;
        let (first, second) = (labels(0.0, third), labels(third, 2.0 * third));
        assert!(!first.is_empty() && first == second, "{first:?} vs {second:?}");
        assert!(
            first.iter().any(|t| t.parse::<f64>().unwrap() >= 5.0),
            "the low panel is drawn on the high one's scale"
        );
    }

    #[test]
    fn heatmap_cells_sit_in_the_row_and_column_their_labels_name() {
        let names = ["d2a".to_owned(), "react".to_owned(), "llmob".to_owned()];
        let rates = vec![
            vec![None, Some(0.71), Some(0.72)],
            vec![Some(0.21), None, Some(0.23)],
            vec![Some(0.11), Some(0.12), None],
        ];
        let t = texts(&heatmap("Win rate", &names, &rates).unwrap());
        let find = |s: &str| t.iter().filter(|x| x.2 == s).cloned().collect::<Vec<_>>();
        // Each name is a column label (below the plot) and a row label (left of it).
        let row_y = |n: &str| find(n).into_iter().min_by(|a, b| a.0.total_cmp(&b.0)).unwrap().1;
        let col_x = |n: &str| find(n).into_iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap().0;
        for (r, row) in rates.iter().enumerate() {
            for (c, rate) in row.iter().enumerate() {
                let Some(v) = rate else { continue };
                let cell = &find(&format!("{:.0}%", v * 100.0))[0];
                assert!((cell.1 - row_y(&names[r])).abs() < 30.0, "{v} not in row {}: {cell:?}", names[r]);
                assert!((cell.0 - col_x(&names[c])).abs() < 40.0, "{v} not in column {}: {cell:?}", names[c]);
            }
        }
        assert!(find("-").len() == 3, "the diagonal is empty");
    }
}
