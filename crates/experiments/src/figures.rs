//! SVG figures drawn with plotters (no system libraries): line charts, grouped bar charts and
//! the inferred-graph picture. Every figure is rendered into a string and written atomically.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{ExpError, Result};
use crate::eval::GraphExample;
use crate::store;

/// Series colours (colour-blind friendly Okabe–Ito palette).
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
    RGBColor(240, 228, 66),
];

/// Edge-type colours of the graph picture: type 0 (no link) yellow, 1 red, 2 green, 3 blue
/// (thesis Fig. 6.5 / 6.7).
const EDGE_COLOURS: [RGBColor; 4] = [
    RGBColor(230, 190, 0),
    RGBColor(210, 30, 30),
    RGBColor(0, 150, 60),
    RGBColor(30, 80, 200),
];

fn plot_err(path: &Path) -> impl Fn(String) -> ExpError + '_ {
    move |message| ExpError::Plot {
        path: path.to_path_buf(),
        message,
    }
}

/// A named series of points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
}

fn range_of(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// A line chart with one line per series (linear axes).
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    let err = plot_err(path);
    let (x0, x1) = range_of(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)))
        .ok_or_else(|| err("no points to draw".into()))?;
    let (_, y1) = range_of(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)))
        .ok_or_else(|| err("no points to draw".into()))?;
    let y1 = if y1 > 0.0 { y1 * 1.08 } else { 1.0 };
    let x1 = if x1 > x0 { x1 } else { x0 + 1.0 };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (820, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(84)
            .build_cartesian_2d(x0..x1, 0.0..y1)
            .map_err(|e| err(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .y_label_formatter(&|v| format!("{v:.1e}"))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        for (i, s) in series.iter().enumerate() {
            let c = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), c.stroke_width(2)))
                .map_err(|e| err(e.to_string()))?
                .label(s.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(|e| err(e.to_string()))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    store::write_atomic(path, svg.as_bytes())
}

/// A grouped bar chart: one group per entry of `groups`, one bar per series (missing values
/// leave a gap).
pub fn bar_chart(
    path: &Path,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<Option<f64>>)],
) -> Result<()> {
    let err = plot_err(path);
    let (_, y1) = range_of(series.iter().flat_map(|s| s.1.iter().flatten().copied()))
        .ok_or_else(|| err("no values to draw".into()))?;
    let y1 = if y1 > 0.0 { y1 * 1.1 } else { 1.0 };
    let ns = series.len().max(1) as f64;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (860, 520)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(84)
            .build_cartesian_2d(0.0..groups.len() as f64, 0.0..y1)
            .map_err(|e| err(e.to_string()))?;
        let names: Vec<String> = groups.to_vec();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len() * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - x.floor() - 0.5).abs() < 1e-6 {
                    names.get(i).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(y_label)
            .y_label_formatter(&|v| format!("{v:.1e}"))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        for (si, (label, values)) in series.iter().enumerate() {
            let c = PALETTE[si % PALETTE.len()];
            let bars = values.iter().enumerate().filter_map(|(g, v)| {
                v.map(|v| {
                    let x0 = g as f64 + 0.1 + 0.8 * si as f64 / ns;
                    let x1 = x0 + 0.8 / ns * 0.9;
                    Rectangle::new([(x0, 0.0), (x1, v)], c.filled())
                })
            });
            chart
                .draw_series(bars)
                .map_err(|e| err(e.to_string()))?
                .label(label.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    store::write_atomic(path, svg.as_bytes())
}

/// Panels of graphs over the hand's points (projected on the x–y plane, the palm seen from
/// above): present nodes as dots, every directed edge `(i ← j)` of a type ≠ 0 as a line
/// coloured by type; type-0 ("no link") edges faint yellow. Each panel is `(title, graph)`.
pub fn graph_panels(path: &Path, title: &str, panels: &[(String, GraphExample)]) -> Result<()> {
    let err = plot_err(path);
    if panels.is_empty() {
        return Err(err("no graphs to draw".into()));
    }
    let w = 380 * panels.len() as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, 440)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 20))
            .map_err(|e| err(e.to_string()))?;
        let areas = root.split_evenly((1, panels.len()));
        for (area, (name, g)) in areas.iter().zip(panels) {
            let present: Vec<usize> = (0..g.nodes).filter(|&n| g.present[n]).collect();
            let (x0, x1) = range_of(present.iter().map(|&n| f64::from(g.positions[n][0])))
                .unwrap_or((0.0, 1.0));
            let (y0, y1) = range_of(present.iter().map(|&n| f64::from(g.positions[n][1])))
                .unwrap_or((0.0, 1.0));
            let span = (x1 - x0).max(y1 - y0).max(1e-3);
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            let h = span * 0.6;
            let mut chart = ChartBuilder::on(area)
                .caption(name, ("sans-serif", 15))
                .margin(12)
                .build_cartesian_2d(cx - h..cx + h, cy - h..cy + h)
                .map_err(|e| err(e.to_string()))?;
            let e = g.nodes * g.nodes.saturating_sub(1);
            let p = |n: usize| (f64::from(g.positions[n][0]), f64::from(g.positions[n][1]));
            for pass in [0u8, 1] {
                for id in 0..e.min(g.predicted.len()) {
                    let Some((i, j)) = smg_metrics::edge_endpoints(g.nodes, id) else {
                        continue;
                    };
                    if !(g.present[i] && g.present[j]) {
                        continue;
                    }
                    let t = g.predicted[id];
                    if (t == 0) != (pass == 0) {
                        continue;
                    }
                    let c = EDGE_COLOURS[usize::from(t) % EDGE_COLOURS.len()];
                    let style = if t == 0 {
                        c.mix(0.18).stroke_width(1)
                    } else {
                        c.stroke_width(2)
                    };
                    chart
                        .draw_series(std::iter::once(PathElement::new(vec![p(j), p(i)], style)))
                        .map_err(|e| err(e.to_string()))?;
                }
            }
            chart
                .draw_series(
                    present
                        .iter()
                        .map(|&n| Circle::new(p(n), 5, BLACK.filled())),
                )
                .map_err(|e| err(e.to_string()))?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    store::write_atomic(path, svg.as_bytes())
}
