//! Pictures of an evaluation (`eval --plot DIR`), as SVG: per bag, each method's aligned
//! trajectory over the ground truth (the paper's Fig. 2), and box plots of ATE and RTE per method
//! over all bags (Fig. 3). Bags with waypoint ground truth show the fixes, their waypoint ATE
//! and their leg error. And how well the error model covers the drift (`calibration.svg`).

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::eval::calibration::HORIZONS_S;
use crate::eval::{Frame, Score};
use crate::report::{self, Row};

#[derive(Debug, thiserror::Error)]
#[error("{path}: cannot draw the plot: {message}")]
pub struct PlotError {
    pub path: PathBuf,
    pub message: String,
}

fn plot_error(path: &Path) -> impl Fn(&dyn std::fmt::Display) -> PlotError + '_ {
    move |e| PlotError {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// One method's aligned estimate (and the ground truth at the same frames) on one bag.
#[derive(Debug, Clone)]
pub struct Run {
    pub method: String,
    pub frames: Vec<Frame>,
}

/// Distinct, colour-blind-safe colours (Okabe-Ito), one per method in table order.
const COLOURS: [RGBColor; 7] = [
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 158, 115),
    RGBColor(213, 94, 0),
    RGBColor(0, 114, 178),
    RGBColor(204, 121, 167),
    RGBColor(240, 228, 66),
];

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// A square span around every point, so that one metre is as long on both axes.
fn square_bounds<'a>(points: impl Iterator<Item = &'a nalgebra::Vector2<f64>>) -> (f64, f64, f64) {
    let (mut lo, mut hi) = (
        nalgebra::Vector2::repeat(f64::INFINITY),
        nalgebra::Vector2::repeat(f64::NEG_INFINITY),
    );
    for p in points {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let half = ((hi - lo).max() / 2.0 * 1.05).max(0.5);
    let centre = (lo + hi) / 2.0;
    (centre.x, centre.y, half)
}

/// `BAG.trajectory.svg`: ground truth in black from the start dot, each method in its colour to
/// a cross where it ends, equal aspect.
pub fn trajectories(bag: &str, runs: &[Run], path: &Path) -> Result<(), PlotError> {
    let err = plot_error(path);
    let root = SVGBackend::new(path, (820, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let truth: Vec<(f64, f64)> = runs
        .first()
        .map(|r| r.frames.iter().map(|f| (f.truth.x, f.truth.y)).collect())
        .unwrap_or_default();
    let all = runs
        .iter()
        .flat_map(|r| r.frames.iter().flat_map(|f| [&f.truth, &f.estimate]));
    let (cx, cy, half) = square_bounds(all);
    // Label areas of equal size on the x and y side keep the plotting area square.
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{bag}: trajectories, aligned as scored"),
            ("sans-serif", 20),
        )
        .margin(15)
        .margin_right(35)
        .x_label_area_size(50)
        .y_label_area_size(50)
        .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new(truth, BLACK.stroke_width(2)))
        .map_err(|e| err(&e))?
        .label("ground truth")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    if let Some(start) = runs.first().and_then(|r| r.frames.first()) {
        chart
            .draw_series([Circle::new(
                (start.truth.x, start.truth.y),
                5,
                BLACK.filled(),
            )])
            .map_err(|e| err(&e))?;
    }
    for (i, run) in runs.iter().enumerate() {
        let c = colour(i);
        let points = run.frames.iter().map(|f| (f.estimate.x, f.estimate.y));
        chart
            .draw_series(LineSeries::new(points, c.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(run.method.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        // Where each method ends (a method that never moves ends at the start).
        if let Some(end) = run.frames.last() {
            chart
                .draw_series([Cross::new(
                    (end.estimate.x, end.estimate.y),
                    7,
                    c.stroke_width(3),
                )])
                .map_err(|e| err(&e))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

fn box_panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    rows: &[Row],
    methods: &[&str],
    title: &str,
    value: fn(&Row) -> f64,
    path: &Path,
) -> Result<(), PlotError> {
    let err = plot_error(path);
    let per_method: Vec<Vec<f64>> = methods
        .iter()
        .map(|m| {
            rows.iter()
                .filter(|r| r.method == *m)
                .map(value)
                .filter(|v| v.is_finite())
                .collect()
        })
        .collect();
    let top = per_method
        .iter()
        .flatten()
        .fold(0.0f64, |a, &b| a.max(b))
        .max(0.1)
        * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(methods.into_segmented(), 0f32..top as f32)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .y_desc(format!("{title} (m)"))
        .x_desc("method")
        .x_label_formatter(&|v| match v {
            SegmentValue::Exact(m) | SegmentValue::CenterOf(m) => m.to_string(),
            SegmentValue::Last => String::new(),
        })
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, (m, values)) in methods.iter().zip(&per_method).enumerate() {
        if values.is_empty() {
            continue;
        }
        let quartiles = Quartiles::new(values);
        chart
            .draw_series(
                [Boxplot::new_vertical(SegmentValue::CenterOf(m), &quartiles)
                    .width(40)
                    .whisker_width(0.6)
                    .style(colour(i).stroke_width(2))],
            )
            .map_err(|e| err(&e))?;
        // Each bag as a dot beside its box.
        chart
            .draw_series(values.iter().map(|v| {
                Circle::new(
                    (SegmentValue::CenterOf(m), *v as f32),
                    3,
                    colour(i).filled(),
                )
            }))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// `boxplots.svg`: ATE and RTE of every bag, one box per method.
pub fn box_plots(rows: &[Row], path: &Path) -> Result<(), PlotError> {
    let err = plot_error(path);
    let methods = report::methods(rows);
    let root = SVGBackend::new(path, (1200, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((1, 2));
    box_panel(&panels[0], rows, &methods, "ATE", |r| r.metrics.ate(), path)?;
    let rte = |r: &Row| match r.metrics {
        Score::Dense(m) => m.rte,
        Score::Waypoints(m) => m.leg_error,
    };
    box_panel(&panels[1], rows, &methods, "RTE / leg error", rte, path)?;
    root.present().map_err(|e| err(&e))
}

/// `calibration.svg`: per kind of ground truth, each method's share of drift components within
/// its modelled deviation over each horizon, against the 68 % a calibrated covariance gives; and
/// the share of window velocity errors (dense bags) within 1, 2 and 3 of the deviations
/// `velocity` publishes, against a Gaussian's.
pub fn calibration(rows: &[Row], path: &Path) -> Result<(), PlotError> {
    let root = SVGBackend::new(path, (1800, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path)(&e))?;
    let panels = root.split_evenly((1, 3));
    let dense = |s: &Score| s.dense().is_some();
    let kinds = [("dense ground truth", true), ("waypoint fixes", false)];
    let (first, last) = (HORIZONS_S[0], HORIZONS_S[HORIZONS_S.len() - 1]);
    for (area, (title, is_dense)) in panels.iter().zip(kinds) {
        let kind: Vec<Row> = rows
            .iter()
            .filter(|r| dense(&r.metrics) == is_dense)
            .cloned()
            .collect();
        let lines = report::methods(&kind)
            .into_iter()
            .map(|method| {
                let points = report::pooled_position(&kind, method).map_or(vec![], |coverage| {
                    HORIZONS_S
                        .iter()
                        .zip(&coverage)
                        .filter(|(_, c)| c.errors > 0)
                        .map(|(&h, c)| (h, c.share(1) * 100.0))
                        .collect()
                });
                (method, points)
            })
            .collect();
        let panel = Panel {
            caption: format!("position within 1 std, {title}"),
            x_desc: "horizon (s)",
            y_desc: "within 1 std (%)",
            x: first * 0.8..last * 1.05,
            y: 0.0..100.0,
            reference: (
                "68 %: calibrated",
                vec![(first * 0.8, 68.27), (last * 1.05, 68.27)],
            ),
        };
        panel.draw(area, lines, path)?;
    }
    let lines = report::methods(rows)
        .into_iter()
        .map(|method| {
            let points = report::pooled(rows, method)
                .filter(|p| p.twist.components > 0)
                .map_or(vec![], |p| {
                    (1..=3)
                        .map(|k| (k as f64, p.twist.share(k) * 100.0))
                        .collect()
                });
            (method, points)
        })
        .collect();
    let panel = Panel {
        caption: "velocity within k std, dense ground truth".into(),
        x_desc: "k (std)",
        y_desc: "within k std (%)",
        x: 0.8..3.2,
        y: 50.0..100.0,
        reference: ("Gaussian", vec![(1.0, 68.27), (2.0, 95.45), (3.0, 99.73)]),
    };
    panel.draw(&panels[2], lines, path)?;
    root.present().map_err(|e| plot_error(path)(&e))
}

/// One coverage chart: a line a method against a calibrated reference.
struct Panel {
    caption: String,
    x_desc: &'static str,
    y_desc: &'static str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    reference: (&'static str, Vec<(f64, f64)>),
}

impl Panel {
    fn draw(
        self,
        area: &DrawingArea<SVGBackend<'_>, Shift>,
        lines: Vec<(&str, Vec<(f64, f64)>)>,
        path: &Path,
    ) -> Result<(), PlotError> {
        let err = plot_error(path);
        let mut chart = ChartBuilder::on(area)
            .caption(self.caption, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(self.x, self.y)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(self.x_desc)
            .y_desc(self.y_desc)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(LineSeries::new(self.reference.1, BLACK.stroke_width(1)))
            .map_err(|e| err(&e))?
            .label(self.reference.0)
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
        for (i, (method, points)) in lines.into_iter().enumerate() {
            if points.is_empty() {
                continue;
            }
            let style = colour(i).stroke_width(2);
            chart
                .draw_series(LineSeries::new(points.clone(), style))
                .map_err(|e| err(&e))?
                .label(method)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], style));
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| Circle::new(p, 4, colour(i).filled())),
                )
                .map_err(|e| err(&e))?;
        }
        // Low, below where shares near a calibrated 68 % and over run.
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(RGBColor(200, 200, 200))
            .draw()
            .map_err(|e| err(&e))?;
        Ok(())
    }
}
