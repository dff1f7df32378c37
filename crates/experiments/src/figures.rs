//! SVG figures drawn with plotters (no system libraries): line charts, grouped bar charts and
//! the inferred-graph picture. Every figure is rendered into a string and written atomically.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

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
        // Whole-number x (prediction steps): label ticks 1, 2, … instead of 1.0, 1.5, ….
        let whole = series
            .iter()
            .flat_map(|s| &s.points)
            .all(|p| p.0.fract() == 0.0);
        let x_ticks = if whole {
            ((x1 - x0) as usize + 1).min(13)
        } else {
            10
        };
        chart
            .configure_mesh()
            .x_desc(x_label)
            .x_labels(x_ticks)
            .x_label_formatter(&|v| x_tick(*v, whole))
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

/// Bars spanning more than this factor (largest over smallest positive value) get a log10
/// value axis: on a linear one the small bars would flatten to nothing.
pub const LOG_AXIS_SPAN: f64 = 100.0;

/// The value axis of a bar chart: linear from 0, or log10 (bars drawn in `log10(value)` from
/// the bottom decade) when the values span more than [`LOG_AXIS_SPAN`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BarAxis {
    /// Linear from 0 to `top`.
    Linear {
        /// Upper end of the axis.
        top: f64,
    },
    /// log10 axis from `10^bottom` to `10^top` (whole decades at the bottom).
    Log10 {
        /// log10 of the lower end (a whole number).
        bottom: f64,
        /// log10 of the upper end.
        top: f64,
    },
}

impl BarAxis {
    /// The axis for `values` (non-finite ones ignored; `None` if none is left). A log axis
    /// only counts positive values, and leaves headroom above the largest bar for the legend.
    pub fn for_values(values: impl Iterator<Item = f64> + Clone) -> Option<Self> {
        let (_, hi) = range_of(values.clone())?;
        let positive = range_of(values.filter(|v| *v > 0.0));
        match positive {
            Some((lo, hi)) if hi / lo > LOG_AXIS_SPAN => {
                let (b, t) = (lo.log10().floor(), hi.log10());
                Some(BarAxis::Log10 {
                    bottom: b,
                    top: t + 0.25 * (t - b).max(1.0),
                })
            }
            _ => Some(BarAxis::Linear {
                top: if hi > 0.0 { hi * 1.1 } else { 1.0 },
            }),
        }
    }

    /// The axis range in drawing units.
    fn range(self) -> std::ops::Range<f64> {
        match self {
            BarAxis::Linear { top } => 0.0..top,
            BarAxis::Log10 { bottom, top } => bottom..top,
        }
    }

    /// A bar's `(base, end)` in drawing units; `None` for a value a log axis cannot show.
    fn bar(self, v: f64) -> Option<(f64, f64)> {
        match self {
            BarAxis::Linear { .. } => Some((0.0, v)),
            BarAxis::Log10 { bottom, .. } => (v > 0.0).then(|| (bottom, v.log10())),
        }
    }

    /// The tick label at `y` (drawing units): the value, or on a log axis `1e-4`-style labels
    /// at whole decades only.
    fn label(self, y: f64) -> String {
        match self {
            BarAxis::Linear { .. } => format!("{y:.1e}"),
            BarAxis::Log10 { .. } => {
                if (y - y.round()).abs() < 1e-9 {
                    format!("1e{}", y.round() as i64)
                } else {
                    String::new()
                }
            }
        }
    }
}

/// A line chart's x tick label: whole numbers without decimals when every x is whole (ticks
/// between them get no label), otherwise the value.
fn x_tick(v: f64, whole: bool) -> String {
    if !whole {
        format!("{v}")
    } else if (v - v.round()).abs() < 1e-9 {
        format!("{}", v.round() as i64)
    } else {
        String::new()
    }
}

/// A grouped bar chart: one group per entry of `groups`, one bar per series (missing values
/// leave a gap). The value axis is linear, or log10 when the bars span more than
/// [`LOG_AXIS_SPAN`] (see [`BarAxis::for_values`]; the axis title then says so). On a log
/// axis a value ≤ 0 has no bar; it is written as text at the axis' floor instead.
pub fn bar_chart(
    path: &Path,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[(String, Vec<Option<f64>>)],
) -> Result<()> {
    let err = plot_err(path);
    let axis = BarAxis::for_values(series.iter().flat_map(|s| s.1.iter().flatten().copied()))
        .ok_or_else(|| err("no values to draw".into()))?;
    let y_desc = match axis {
        BarAxis::Linear { .. } => y_label.to_string(),
        BarAxis::Log10 { .. } => format!("{y_label}, log scale"),
    };
    let decades = match axis {
        BarAxis::Log10 { bottom, top } => (top - bottom).ceil() as usize + 1,
        BarAxis::Linear { .. } => 10,
    };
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
            .build_cartesian_2d(0.0..groups.len() as f64, axis.range())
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
            .y_desc(y_desc)
            .y_labels(decades)
            .y_label_formatter(&|v| axis.label(*v))
            .draw()
            .map_err(|e| err(e.to_string()))?;
        for (si, (label, values)) in series.iter().enumerate() {
            let c = PALETTE[si % PALETTE.len()];
            let slot = |g: usize| {
                let x0 = g as f64 + 0.1 + 0.8 * si as f64 / ns;
                (x0, x0 + 0.8 / ns * 0.9)
            };
            let bars = values.iter().enumerate().filter_map(|(g, v)| {
                let (base, end) = axis.bar((*v)?)?;
                let (x0, x1) = slot(g);
                Some(Rectangle::new([(x0, base), (x1, end)], c.filled()))
            });
            chart
                .draw_series(bars)
                .map_err(|e| err(e.to_string()))?
                .label(label.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.filled()));
            // A value a log axis cannot draw (≤ 0) is written at the floor, so that it does not
            // look like a missing value (which leaves a gap).
            let floor = axis.range().start;
            let unplottable = values.iter().enumerate().filter_map(|(g, v)| {
                let v = (*v).filter(|v| v.is_finite() && axis.bar(*v).is_none())?;
                let (x0, x1) = slot(g);
                let text = if v == 0.0 {
                    "0".to_string()
                } else {
                    format!("{v:.1e}")
                };
                Some(Text::new(
                    text,
                    (0.5 * (x0 + x1), floor),
                    ("sans-serif", 13)
                        .into_font()
                        .color(&c)
                        .pos(Pos::new(HPos::Center, VPos::Bottom)),
                ))
            });
            chart
                .draw_series(unplottable)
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

/// Azimuth of the graph picture's view: the hand turned this far about its axis (world y).
pub const VIEW_AZIMUTH_DEG: f64 = 30.0;
/// Elevation of the graph picture's view: seen this far from above the palm's plane.
pub const VIEW_ELEVATION_DEG: f64 = 25.0;

/// Projects a point of the hand (mm, world frame: y is the hand's axis, the fingers hang along
/// −y and sit around it in the x–z plane) onto the picture plane of an oblique view: turned
/// [`VIEW_AZIMUTH_DEG`] about the hand's axis, then tilted [`VIEW_ELEVATION_DEG`] to be seen
/// from above. A plain x–y side view stacks fingers in front of and behind the palm's centre on
/// top of each other; a view along the axis collapses each finger's points into one.
pub fn oblique(p: [f32; 3]) -> (f64, f64) {
    let (a, e) = (
        VIEW_AZIMUTH_DEG.to_radians(),
        VIEW_ELEVATION_DEG.to_radians(),
    );
    let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    let u = x * a.cos() + z * a.sin();
    let depth = -x * a.sin() + z * a.cos();
    (u, y * e.cos() + depth * e.sin())
}

/// Panels of graphs over the hand's points (in the oblique view of [`oblique`]): present nodes
/// as dots, every directed edge `(i ← j)` of a type ≠ 0 as a line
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
            if g.present.len() != g.nodes || g.positions.len() != g.nodes {
                return Err(err(format!(
                    "panel {name}: the graph has {} nodes but {} presence flags and {} positions",
                    g.nodes,
                    g.present.len(),
                    g.positions.len()
                )));
            }
            let present: Vec<usize> = (0..g.nodes).filter(|&n| g.present[n]).collect();
            let p = |n: usize| oblique(g.positions[n]);
            let (x0, x1) = range_of(present.iter().map(|&n| p(n).0)).unwrap_or((0.0, 1.0));
            let (y0, y1) = range_of(present.iter().map(|&n| p(n).1)).unwrap_or((0.0, 1.0));
            let span = (x1 - x0).max(y1 - y0).max(1e-3);
            let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
            let h = span * 0.6;
            let mut chart = ChartBuilder::on(area)
                .caption(name, ("sans-serif", 15))
                .margin(12)
                .build_cartesian_2d(cx - h..cx + h, cy - h..cy + h)
                .map_err(|e| err(e.to_string()))?;
            let e = g.nodes * g.nodes.saturating_sub(1);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bar_axis_is_linear_unless_the_bars_span_more_than_a_factor_100() {
        let lin = BarAxis::for_values([1e-3, 5e-3, 2e-2].into_iter()).unwrap();
        assert!(matches!(lin, BarAxis::Linear { top } if (top - 2.2e-2).abs() < 1e-12));
        assert_eq!(lin.bar(1e-3), Some((0.0, 1e-3)));
        // Paper size: the MLP's 0.138 on shuffled points against LINEAR's 3.5e-5.
        let log = BarAxis::for_values([3.5e-5, 4.4e-4, 0.138].into_iter()).unwrap();
        let BarAxis::Log10 { bottom, top } = log else {
            panic!("{log:?}")
        };
        assert_eq!(bottom, -5.0);
        assert!(top > 0.138f64.log10());
        assert_eq!(log.bar(1e-3), Some((-5.0, -3.0)));
        assert_eq!(log.bar(0.0), None, "a log axis cannot show 0");
        assert_eq!(log.label(-3.0), "1e-3");
        assert_eq!(log.label(-3.5), "");
        assert!(BarAxis::for_values([f64::NAN].into_iter()).is_none());
        // Zeros with positives: the span is that of the positive values.
        assert!(matches!(
            BarAxis::for_values([0.0, 1.0, 2.0].into_iter()),
            Some(BarAxis::Linear { .. })
        ));
    }

    /// A hand with fingers at ±45° and ±135° about its axis: in the x–y side view the fingers
    /// in front of and behind the axis fall on each other; the oblique view separates them.
    #[test]
    fn the_oblique_view_separates_fingers_a_side_view_stacks() {
        let point = |phi: f64, k: usize| -> [f32; 3] {
            let (r, y) = (20.0 + 3.0 * k as f64, -10.0 * k as f64);
            let phi = phi.to_radians();
            [(r * phi.cos()) as f32, y as f32, (r * phi.sin()) as f32]
        };
        for k in 0..3 {
            let (front, back) = (point(45.0, k), point(-45.0, k));
            assert_eq!((front[0], front[1]), (back[0], back[1]), "side view stacks");
            let (a, b) = (oblique(front), oblique(back));
            let d = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
            assert!(d > 10.0, "finger {k}: {a:?} vs {b:?}");
        }
        // A finger's points stay apart too (a view along the axis would collapse them).
        let (top, tip) = (oblique(point(45.0, 0)), oblique(point(45.0, 2)));
        assert!((top.1 - tip.1).abs() > 10.0);
    }

    #[test]
    fn whole_number_steps_are_labelled_as_such() {
        assert_eq!(x_tick(5.0, true), "5");
        assert_eq!(x_tick(2.5, true), "");
        assert_eq!(x_tick(2.5, false), "2.5");
    }

    fn bars_svg_without_zero(dir: &Path, groups: &[String]) -> String {
        let path = dir.join("bars-no-zero.svg");
        let series = vec![
            ("LINEAR".to_string(), vec![Some(3.5e-5), None]),
            ("MLP".to_string(), vec![Some(4.7e-4), Some(0.138)]),
        ];
        bar_chart(&path, "t", "MSE_25", groups, &series).unwrap();
        std::fs::read_to_string(&path).unwrap()
    }

    #[test]
    fn figures_are_written_as_svg_with_their_axis() {
        let dir = std::env::temp_dir().join(format!("smg-figures-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let groups = vec!["Testset 0".to_string(), "Testset 4".to_string()];
        let path = dir.join("bars.svg");
        let series = vec![
            ("LINEAR".to_string(), vec![Some(3.5e-5), Some(4e-5)]),
            ("MLP".to_string(), vec![Some(4.7e-4), Some(0.138)]),
        ];
        bar_chart(&path, "t", "MSE_25", &groups, &series).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(
            svg.contains("MSE_25, log scale") && svg.contains("1e-5"),
            "log axis"
        );
        // On a log axis, an exact 0 is written at the floor; a missing value leaves a gap.
        let count = |svg: &str, text: &str| {
            svg.split("<text")
                .skip(1)
                .filter(|t| {
                    let inner = t.split_once('>').map_or("", |x| x.1);
                    inner.split("</text>").next().map(str::trim) == Some(text)
                })
                .count()
        };
        let with_zero = vec![
            ("LINEAR".to_string(), vec![Some(0.0), None]),
            ("MLP".to_string(), vec![Some(4.7e-4), Some(0.138)]),
        ];
        bar_chart(&path, "t", "MSE_25", &groups, &with_zero).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.contains("log scale"));
        assert_eq!(count(&svg, "0"), 1, "one zero label: {svg}");
        assert_eq!(count(&bars_svg_without_zero(&dir, &groups), "0"), 0);
        let narrow = vec![("MLP".to_string(), vec![Some(1e-3), Some(2e-3)])];
        bar_chart(&path, "t", "MSE_25", &groups, &narrow).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(!svg.contains("log scale"));
        let g = GraphExample {
            nodes: 3,
            positions: vec![[20.0, 0.0, 0.0], [23.0, -10.0, 0.0], [26.0, -20.0, 0.0]],
            present: vec![true; 3],
            predicted: vec![1, 0, 1, 0, 0, 1],
            confidence: vec![1.0; 6],
            truth: None,
        };
        let path = dir.join("graph.svg");
        graph_panels(&path, "g", &[("(a)".to_string(), g.clone())]).unwrap();
        assert!(std::fs::read_to_string(&path).unwrap().starts_with("<svg"));
        assert!(graph_panels(&path, "g", &[]).is_err());
        // A record whose lengths disagree (edited by hand) is an error, not an index panic.
        let mut short = g.clone();
        short.present.pop();
        let e = graph_panels(&path, "g", &[("(a)".to_string(), short)]).unwrap_err();
        assert!(e.to_string().contains("2 presence flags"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
