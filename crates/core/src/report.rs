//! Result tables: per-bag rows and a per-method summary, as text and as JSON.

use std::collections::BTreeMap;

use serde_json::{Map, Value, json};

use crate::eval::calibration::{self, Coverage, DriftPair, HORIZONS_S, WindowResidual, YawDrift};
use crate::eval::{EvalConfig, Score};
use crate::perturb::Perturbation;
use crate::velocity::VelocityError;

/// One scored bag under one method.
#[derive(Debug, Clone)]
pub struct Row {
    pub bag: String,
    pub method: String,
    pub metrics: Score,
}

/// A paper-network variant among the methods: its method label and where its first CBAM sits.
/// Two or more get the Table I ablation under each summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    pub method: String,
    pub placement: String,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        (s[n / 2 - 1] + s[n / 2]) / 2.0
    }
}

/// The JSON key of the short-horizon RTE, e.g. `rte_10s`.
fn short_key(config: &EvalConfig) -> String {
    format!("rte_{}s", config.rte_short_horizon)
}

/// The two tables: bags scored against a dense track, and bags scored at waypoint fixes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Dense,
    Waypoints,
}

impl Kind {
    fn of(score: &Score) -> Kind {
        match score {
            Score::Dense(_) => Kind::Dense,
            Score::Waypoints(_) => Kind::Waypoints,
        }
    }

    /// Metric columns in table order: (JSON key, header, label in the improvement table). Lower
    /// is better in every column with a label.
    fn columns(self, short: &str) -> Vec<(String, String, Option<String>)> {
        let col = |k: &str, h: &str, l: Option<&str>| (k.into(), h.into(), l.map(Into::into));
        match self {
            Kind::Dense => vec![
                col("ate", "ATE m", Some("ATE")),
                col("rte", "RTE m", Some("RTE")),
                (short.into(), format!("{short} m"), Some(short.into())),
                col("vel_rmse", "vel RMSE m/s", Some("vel RMSE")),
                col("vel_rmse_window", "window vel m/s", Some("window vel")),
                col("direction_error_deg", "direction deg", Some("direction")),
                col("speed_ratio", "speed ratio", None),
            ],
            Kind::Waypoints => vec![
                col("waypoint_ate", "waypoint ATE m", Some("wp ATE")),
                col("waypoint_ate_walk", "walk-yaw ATE m", Some("walk ATE")),
                col("leg_error", "leg error m", Some("leg error")),
                col("distance_ratio", "distance ratio", None),
            ],
        }
    }

    fn title(self) -> &'static str {
        match self {
            Kind::Dense => "dense ground truth",
            Kind::Waypoints => "waypoint fixes",
        }
    }
}

/// A row's values in its kind's column order.
fn metric_values(m: &Score) -> Vec<f64> {
    match m {
        Score::Dense(m) => vec![
            m.ate,
            m.rte,
            m.rte_short,
            m.vel_rmse,
            m.vel_rmse_window,
            m.direction_error,
            m.speed_ratio,
        ],
        Score::Waypoints(m) => vec![m.ate, m.ate_walk, m.leg_error, m.distance_ratio],
    }
}

/// Methods in first-seen order.
pub fn methods(rows: &[Row]) -> Vec<&str> {
    let mut out: Vec<&str> = Vec::new();
    for r in rows {
        if !out.contains(&r.method.as_str()) {
            out.push(&r.method);
        }
    }
    out
}

/// The method column's width: labels such as `res2net-cbam@runs/p1/res2net-cbam.bpk` widen it.
fn method_width(rows: &[Row]) -> usize {
    rows.iter()
        .map(|r| r.method.len())
        .max()
        .unwrap_or(0)
        .max(12)
}

/// The rows of each kind of ground truth, dense first.
fn by_kind(rows: &[Row]) -> [(Kind, Vec<Row>); 2] {
    [Kind::Dense, Kind::Waypoints].map(|kind| {
        let of_kind = rows
            .iter()
            .filter(|r| Kind::of(&r.metrics) == kind)
            .cloned()
            .collect();
        (kind, of_kind)
    })
}

/// One table per kind of ground truth present, each with its summary.
pub fn text(rows: &[Row], config: &EvalConfig, variants: &[Variant]) -> String {
    let short = short_key(config);
    let mut out = String::new();
    for (kind, rows) in by_kind(rows) {
        if rows.is_empty() {
            continue;
        }
        if !out.is_empty() {
            out.push('\n');
        }
        out.push_str(&table(&rows, kind, &short, config, variants));
    }
    if out.is_empty() {
        out = format!("{:<3}  {:<12}\n", "bag", "method");
    }
    out
}

fn table(
    rows: &[Row],
    kind: Kind,
    short: &str,
    config: &EvalConfig,
    variants: &[Variant],
) -> String {
    let columns = kind.columns(short);
    let width = rows.iter().map(|r| r.bag.len()).max().unwrap_or(3).max(3);
    let mw = method_width(rows);
    let mut out = format!("{:<width$}  {:<mw$}", "bag", "method");
    for (_, h, _) in &columns {
        out.push_str(&format!("  {h:>14}"));
    }
    out.push('\n');
    for r in rows {
        out.push_str(&format!("{:<width$}  {:<mw$}", r.bag, r.method));
        for v in metric_values(&r.metrics) {
            out.push_str(&format!("  {:>14}", figure(v, 3)));
        }
        out.push('\n');
    }
    let bags = rows
        .iter()
        .map(|r| r.bag.as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    let horizon = match kind {
        Kind::Dense => format!("RTE horizon {} s; ", config.rte_horizon),
        Kind::Waypoints => format!(
            "yaw fitted to the first {} legs or {} m; ",
            config.fit_legs, config.fit_distance
        ),
    };
    out.push_str(&format!(
        "\nsummary over {bags} bags, {} ({horizon}mean / median)\n{:<mw$}",
        kind.title(),
        "method"
    ));
    for (_, h, _) in &columns {
        out.push_str(&format!("  {h:>17}"));
    }
    out.push('\n');
    for method in methods(rows) {
        out.push_str(&format!("{method:<mw$}"));
        for i in 0..columns.len() {
            let (mean, median) = mean_median(rows, method, |s| Some(metric_values(s)[i]))
                .unwrap_or((f64::NAN, f64::NAN));
            out.push_str(&format!(
                "  {:>17}",
                format!("{} / {}", figure(mean, 3), figure(median, 3))
            ));
        }
        out.push('\n');
    }
    out.push_str(&improvement(rows, &columns));
    out.push_str(&ablation(rows, &columns, variants));
    out.push_str(&calibration(rows, kind));
    out
}

/// A method's window velocity errors pooled over its dense bags' windows: what a source's twist
/// covariance is made from, and how well the reported one covered them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pooled {
    pub rmse: f64,
    pub std_x: f64,
    pub std_y: f64,
    pub windows: usize,
    /// The window errors against the reported twist deviation (empty if not reported).
    pub twist: Coverage,
}

impl From<Pooled> for VelocityError {
    fn from(p: Pooled) -> Self {
        VelocityError {
            rmse: p.rmse,
            std_x: p.std_x,
            std_y: p.std_y,
            windows: p.windows,
            drift: None,
            window: None,
        }
    }
}

pub fn pooled(rows: &[Row], method: &str) -> Option<Pooled> {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    let mut twist = Coverage::default();
    for m in rows
        .iter()
        .filter(|r| r.method == method)
        .filter_map(|r| r.metrics.dense())
        .filter(|m| m.windows > 0)
    {
        let w = m.windows as f64;
        sx += m.vel_window_x.powi(2) * w;
        sy += m.vel_window_y.powi(2) * w;
        n += m.windows;
        twist.merge(&m.twist_coverage);
    }
    (n > 0).then(|| {
        let n_f = n as f64;
        Pooled {
            rmse: ((sx + sy) / n_f).sqrt(),
            std_x: (sx / n_f).sqrt(),
            std_y: (sy / n_f).sqrt(),
            windows: n,
            twist,
        }
    })
}

/// A method's drift over each of [`HORIZONS_S`] against its error model, pooled over its bags
/// of either kind; `None` where none was scored.
pub fn pooled_position(rows: &[Row], method: &str) -> Option<[Coverage; HORIZONS_S.len()]> {
    let mut position = [Coverage::default(); HORIZONS_S.len()];
    for r in rows.iter().filter(|r| r.method == method) {
        let scored = match &r.metrics {
            Score::Dense(m) => &m.position_coverage,
            Score::Waypoints(m) => &m.position_coverage,
        };
        for (p, c) in position.iter_mut().zip(scored) {
            p.merge(c);
        }
    }
    position.iter().any(|c| c.errors > 0).then_some(position)
}

/// A method's heading error change over each of [`HORIZONS_S`], pooled over its dense bags.
pub fn pooled_yaw(rows: &[Row], method: &str) -> [YawDrift; HORIZONS_S.len()] {
    let mut yaw = [YawDrift::default(); HORIZONS_S.len()];
    for m in rows
        .iter()
        .filter(|r| r.method == method)
        .filter_map(|r| r.metrics.dense())
    {
        for (y, c) in yaw.iter_mut().zip(&m.yaw_drift) {
            y.merge(c);
        }
    }
    yaw
}

/// How well each method's reported twist deviation matches its window velocity errors (dense
/// bags), and its modelled position drift the drift (either kind).
fn calibration(rows: &[Row], kind: Kind) -> String {
    let mw = method_width(rows);
    let mut out = String::new();
    if kind == Kind::Dense {
        out.push_str(&format!(
            "\ntwist calibration (window velocity error pooled over windows; within k std: share of x and y errors under k reported std, 68 / 95 / 99.7 % when calibrated; NLL: mean 2-D Gaussian negative log-likelihood)\n{:<mw$}  {:>8}  {:>10}  {:>10}  {:>10}  {:>10}  {:>10}  {:>10}  {:>8}\n",
            "method", "windows", "RMSE m/s", "x m/s", "y m/s", "within std", "2 std", "3 std", "NLL"
        ));
        for method in methods(rows) {
            if let Some(p) = pooled(rows, method) {
                let share = |k: usize| percent(p.twist.share(k));
                out.push_str(&format!(
                    "{method:<mw$}  {:>8}  {:>10.3}  {:>10.3}  {:>10.3}  {:>10}  {:>10}  {:>10}  {:>8}\n",
                    p.windows,
                    p.rmse,
                    p.std_x,
                    p.std_y,
                    share(1),
                    share(2),
                    share(3),
                    figure(p.twist.mean(), 3),
                ));
            }
        }
    }
    let mut position = format!(
        "\nposition calibration (drift over each horizon against the error model's std for the motion integrated over it, which an EKF integrating the twist gets: within std, 68 % when calibrated / mean NEES, 2 when calibrated)\n{:<mw$}",
        "method"
    );
    for h in HORIZONS_S {
        position.push_str(&format!("  {:>16}", format!("{h:.0} s")));
    }
    position.push('\n');
    let mut any = false;
    for method in methods(rows) {
        if let Some(p) = pooled_position(rows, method) {
            any = true;
            position.push_str(&format!("{method:<mw$}"));
            for c in &p {
                // A horizon longer than every walk scores nothing.
                let cell = match c.errors {
                    0 => "-".to_string(),
                    _ => format!("{} / {}", percent(c.share(1)), figure(c.mean(), 2)),
                };
                position.push_str(&format!("  {cell:>16}"));
            }
            position.push('\n');
        }
    }
    if any {
        out.push_str(&position);
    }
    out
}

/// What one method's error model is fitted to: its drift pairs, by the kind of ground truth
/// they come from (each kind weighing the same), and its window residuals (dense bags).
#[derive(Debug, Clone, Default)]
pub struct MethodPairs {
    pub dense: Vec<DriftPair>,
    pub waypoints: Vec<DriftPair>,
    pub windows: Vec<WindowResidual>,
}

/// Each method's measured error as `models/velocity-error.json` keeps it (`eval
/// --velocity-error`): the window velocity error pooled over the dense bags with the window
/// error model fitted to them, and the drift model fitted to the drift pairs of either kind; and
/// the orientation's yaw drift.
pub fn velocity_errors(
    rows: &[Row],
    pairs: &BTreeMap<String, MethodPairs>,
    command: &str,
) -> Value {
    let mut methods_out = Map::new();
    let mut yaw = None;
    for method in methods(rows) {
        let Some(p) = pooled(rows, method) else {
            continue;
        };
        let mut o = json!({
            "rmse": p.rmse,
            "std_x": p.std_x,
            "std_y": p.std_y,
            "windows": p.windows,
            "within_std_when_measured": number(p.twist.share(1)),
        });
        let fitted = pairs.get(method);
        if let Some(d) = fitted
            .and_then(|m| calibration::fit_drift(&[m.dense.as_slice(), m.waypoints.as_slice()]))
        {
            o["drift"] = json!(d);
        }
        if let Some(w) = fitted.and_then(|m| calibration::fit_window(&m.windows)) {
            o["window"] = json!(w);
        }
        methods_out.insert(method.to_string(), o);
        yaw = yaw.or_else(|| calibration::fit_yaw_drift(&pooled_yaw(rows, method)));
    }
    json!({
        "what": "per method: the window velocity error (window frame) pooled over every window with ground truth, m/s (the twist std per axis is rmse / sqrt(2)); window: one estimate's deviation per axis is sqrt(floor^2 + (speed |v|)^2 + (spread s)^2) m/s, s the spread of the windows it averages, its shape fitted by likelihood and its scale so that 1 and 2 std hold a Gaussian's shares; drift: the position error variance per axis grows at rate + speed * |v|^2 m^2/s, fitted over 30 and 60 s; orientation.yaw_drift: the heading error variance growth of the messages' orientation, rad^2/s (docs/node.md, Odometry covariance)",
        "command": command,
        "methods": methods_out,
        "orientation": {"yaw_drift": yaw.map_or(Value::Null, number)},
    })
}

/// The columns where lower is better, with their index and short label.
fn labelled(columns: &[(String, String, Option<String>)]) -> Vec<(usize, &str)> {
    columns
        .iter()
        .enumerate()
        .filter_map(|(i, (_, _, l))| l.as_deref().map(|l| (i, l)))
        .collect()
}

/// The paper's Table II comparison: how much lower the paper network's mean errors are than
/// each other method's, in percent (positive = better).
fn improvement(rows: &[Row], columns: &[(String, String, Option<String>)]) -> String {
    const PAPER: &str = "res2net-cbam";
    let all = methods(rows);
    if !all.contains(&PAPER) || all.len() < 2 {
        return String::new();
    }
    let labelled = labelled(columns);
    let mw = method_width(rows);
    let mut out = format!("\n{PAPER} improvement over (mean, %)\n{:<mw$}", "baseline");
    for (_, h) in &labelled {
        out.push_str(&format!("  {h:>10}"));
    }
    out.push('\n');
    for method in all.into_iter().filter(|m| *m != PAPER) {
        out.push_str(&format!("{method:<mw$}"));
        for &(i, _) in &labelled {
            let base = mean(&values(rows, method, i));
            let ours = mean(&values(rows, PAPER, i));
            out.push_str(&format!("  {:>10}", percent((base - ours) / base)));
        }
        out.push('\n');
    }
    out
}

/// The paper's Table I: each placement's mean errors, ranked per column (1 = lowest), for the
/// variants scored on these rows.
fn ablation(
    rows: &[Row],
    columns: &[(String, String, Option<String>)],
    variants: &[Variant],
) -> String {
    let present = methods(rows);
    let scored: Vec<&Variant> = variants
        .iter()
        .filter(|v| present.contains(&v.method.as_str()))
        .collect();
    if scored.len() < 2 {
        return String::new();
    }
    let labelled = labelled(columns);
    let means: Vec<Vec<f64>> = scored
        .iter()
        .map(|v| {
            labelled
                .iter()
                .map(|&(i, _)| mean(&values(rows, &v.method, i)))
                .collect()
        })
        .collect();
    let mw = method_width(rows);
    let mut out = format!(
        "
CBAM placement (Table I; mean, rank 1 = lowest)
{:<9}  {:<mw$}",
        "placement", "method"
    );
    for (_, h) in &labelled {
        out.push_str(&format!("  {h:>14}"));
    }
    out.push('\n');
    for (v, m) in scored.iter().zip(&means) {
        out.push_str(&format!("{:<9}  {:<mw$}", v.placement, v.method));
        for (c, x) in m.iter().enumerate() {
            let rank = 1 + means.iter().filter(|o| o[c] < *x).count();
            out.push_str(&format!("  {:>14}", format!("{x:.3} ({rank})")));
        }
        out.push('\n');
    }
    out
}

/// Joins a method's (or a bag's) label and the perturbation its IMU went through:
/// `ronin-resnet+bounce=0.5`; the label alone when there is none.
pub fn perturbed(label: &str, perturbation: Option<&Perturbation>) -> String {
    match perturbation {
        Some(p) => format!("{label}+{p}"),
        None => label.to_string(),
    }
}

/// Whether `label` names a run under one of `perturbations` (as [`perturbed`] writes it).
pub fn under_perturbation(label: &str, perturbations: &[Perturbation]) -> bool {
    perturbations
        .iter()
        .any(|p| label.ends_with(&format!("+{p}")))
}

/// The robustness check (`eval --perturb`): each method's mean trajectory error and median
/// distance ratio on the bags as recorded, beside the same under each perturbation; one table
/// per kind of ground truth.
pub fn robustness(rows: &[Row], perturbations: &[Perturbation]) -> String {
    let mut out = String::new();
    for (kind, rows) in by_kind(rows) {
        let clean: Vec<&str> = methods(&rows)
            .into_iter()
            .filter(|m| !under_perturbation(m, perturbations))
            .collect();
        if clean.is_empty() {
            continue;
        }
        let mw = clean.iter().map(|m| m.len()).max().unwrap_or(0).max(12);
        let error = match kind {
            Kind::Dense => "ATE",
            Kind::Waypoints => "waypoint ATE",
        };
        out.push_str(&format!(
            "\nrobustness, {} (mean {error} m / median distance ratio)\n{:<mw$}  {:>16}",
            kind.title(),
            "method",
            "as recorded"
        ));
        for p in perturbations {
            out.push_str(&format!("  {:>16}", p.to_string()));
        }
        out.push('\n');
        for method in clean {
            out.push_str(&format!("{method:<mw$}"));
            let labels = std::iter::once(None).chain(perturbations.iter().map(Some));
            for label in labels.map(|p| perturbed(method, p)) {
                let ate = mean_median(&rows, &label, |s| Some(s.ate()));
                let ratio = mean_median(&rows, &label, |s| Some(s.distance_ratio()));
                let cell = match (ate, ratio) {
                    (Some((ate, _)), Some((_, ratio))) => format!("{ate:.3} / {ratio:.3}"),
                    _ => "-".into(),
                };
                out.push_str(&format!("  {cell:>16}"));
            }
            out.push('\n');
        }
    }
    out
}

/// Mean and median of one metric over a method's bags, as the summary tables give them; `None`
/// where no bag has it (`metric` gives `None` for a bag, e.g. one of the other kind).
pub fn mean_median(
    rows: &[Row],
    method: &str,
    metric: impl Fn(&Score) -> Option<f64>,
) -> Option<(f64, f64)> {
    let v: Vec<f64> = rows
        .iter()
        .filter(|r| r.method == method)
        .filter_map(|r| metric(&r.metrics))
        .collect();
    (!v.is_empty()).then(|| (mean(&v), median(&v)))
}

fn values(rows: &[Row], method: &str, column: usize) -> Vec<f64> {
    rows.iter()
        .filter(|r| r.method == method)
        .map(|r| metric_values(&r.metrics)[column])
        .collect()
}

/// A figure as the tables print it: `-` where nothing was scored (NaN), as JSON says null.
fn figure(v: f64, decimals: usize) -> String {
    if v.is_nan() {
        "-".into()
    } else {
        format!("{v:.decimals$}")
    }
}

/// A share as a percentage, `-` where nothing was scored.
fn percent(share: f64) -> String {
    if share.is_nan() {
        "-".into()
    } else {
        format!("{:.1}%", share * 100.0)
    }
}

/// NaN (no velocity window had ground truth) becomes JSON null.
fn number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// Every bag with its kind's columns, and a summary per method and kind of ground truth.
pub fn json(rows: &[Row], config: &EvalConfig, variants: &[Variant]) -> Value {
    let short = short_key(config);
    let bags: Vec<Value> = rows
        .iter()
        .map(|r| {
            let kind = Kind::of(&r.metrics);
            let mut o = Map::new();
            o.insert("bag".into(), json!(r.bag));
            o.insert("method".into(), json!(r.method));
            o.insert("ground_truth".into(), json!(kind_key(kind)));
            for ((key, _, _), v) in kind
                .columns(&short)
                .into_iter()
                .zip(metric_values(&r.metrics))
            {
                o.insert(key, number(v));
            }
            let (length, gt_length, duration) = match &r.metrics {
                Score::Dense(m) => {
                    o.insert("frames".into(), json!(m.frames));
                    o.insert("vel_window_x".into(), number(m.vel_window_x));
                    o.insert("vel_window_y".into(), number(m.vel_window_y));
                    o.insert("windows".into(), json!(m.windows));
                    o.insert("within_std".into(), number(m.within_std()));
                    (m.length, m.gt_length, m.duration)
                }
                Score::Waypoints(m) => {
                    o.insert("fixes".into(), json!(m.fixes));
                    o.insert("fitted_fixes".into(), json!(m.fitted));
                    o.insert("yaw_misfit_deg".into(), number(m.yaw_misfit.to_degrees()));
                    (m.length, m.gt_length, m.duration)
                }
            };
            o.insert("length_m".into(), number(length));
            o.insert("gt_length_m".into(), number(gt_length));
            o.insert("duration_s".into(), number(duration));
            Value::Object(o)
        })
        .collect();
    let mut summary = Vec::new();
    for (kind, rows) in by_kind(rows) {
        for method in methods(&rows) {
            let mut o = Map::new();
            o.insert("method".into(), json!(method));
            o.insert("ground_truth".into(), json!(kind_key(kind)));
            let n = rows.iter().filter(|r| r.method == method).count();
            o.insert("bags".into(), json!(n));
            if let Some(v) = variants.iter().find(|v| v.method == method) {
                o.insert("cbam_placement".into(), json!(v.placement));
            }
            for (i, (key, _, _)) in kind.columns(&short).iter().enumerate() {
                let v = values(&rows, method, i);
                o.insert(format!("{key}_mean"), number(mean(&v)));
                o.insert(format!("{key}_median"), number(median(&v)));
            }
            if let Some(p) = pooled(&rows, method) {
                o.insert(
                    "velocity_error".into(),
                    json!({"rmse": p.rmse, "std_x": p.std_x, "std_y": p.std_y,
                           "windows": p.windows, "within_std": number(p.twist.share(1)),
                           "within_2_std": number(p.twist.share(2)),
                           "within_3_std": number(p.twist.share(3)),
                           "nll": number(p.twist.mean())}),
                );
            }
            if let Some(p) = pooled_position(&rows, method) {
                let position: Vec<Value> = HORIZONS_S
                    .iter()
                    .zip(&p)
                    .map(|(h, c)| {
                        json!({"horizon_s": h, "drifts": c.errors,
                               "within_std": number(c.share(1)),
                               "within_2_std": number(c.share(2)), "nees": number(c.mean())})
                    })
                    .collect();
                o.insert("position_calibration".into(), json!(position));
            }
            summary.push(Value::Object(o));
        }
    }
    json!({
        "units": "metres, metres per second",
        "rte_horizon_s": config.rte_horizon,
        "rte_short_horizon_s": config.rte_short_horizon,
        "waypoint_fit_legs": config.fit_legs,
        "waypoint_fit_distance_m": config.fit_distance,
        "bags": bags,
        "summary": summary,
    })
}

fn kind_key(kind: Kind) -> &'static str {
    match kind {
        Kind::Dense => "dense",
        Kind::Waypoints => "waypoints",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Metrics;
    use crate::eval::waypoints::WaypointMetrics;

    fn row(bag: &str, method: &str, ate: f64) -> Row {
        Row {
            bag: bag.into(),
            method: method.into(),
            metrics: Score::Dense(Metrics {
                ate,
                rte: 2.0 * ate,
                rte_short: 0.5,
                vel_rmse: f64::NAN,
                vel_rmse_window: 0.25,
                vel_window_x: 0.2,
                vel_window_y: 0.15,
                direction_error: 12.0,
                speed_ratio: 0.9,
                windows: 4,
                twist_coverage: Default::default(),
                position_coverage: Default::default(),
                yaw_drift: Default::default(),
                length: 3.0,
                gt_length: 4.0,
                frames: 10,
                duration: 1.0,
            }),
        }
    }

    fn waypoint_row(bag: &str, method: &str, ate: f64, ratio: f64) -> Row {
        Row {
            bag: bag.into(),
            method: method.into(),
            metrics: Score::Waypoints(WaypointMetrics {
                ate,
                ate_walk: ate / 2.0,
                leg_error: 1.0,
                fitted: 2,
                yaw_misfit: 0.05,
                distance_ratio: ratio,
                length: 10.0 * ratio,
                gt_length: 10.0,
                fixes: 6,
                duration: 30.0,
                position_coverage: Default::default(),
            }),
        }
    }

    #[test]
    fn waypoint_bags_get_their_own_table() {
        let rows = [
            row("room", "pdr", 1.0),
            waypoint_row("mall1", "pdr", 4.0, 1.1),
            waypoint_row("mall2", "pdr", 6.0, 0.9),
            waypoint_row("mall1", "res2net-cbam", 2.0, 0.5),
            waypoint_row("mall2", "res2net-cbam", 2.0, 0.6),
        ];
        let t = text(&rows, &EvalConfig::default(), &[]);
        assert!(t.contains("summary over 1 bags, dense ground truth"), "{t}");
        assert!(t.contains("summary over 2 bags, waypoint fixes"), "{t}");
        assert!(t.contains("waypoint ATE m"), "{t}");
        // Mean waypoint ATE 5.0 against 2.0: 60 % lower; the distance ratio is not a gain.
        assert!(
            t.lines()
                .any(|l| l.starts_with("pdr") && l.trim_end().ends_with("0.0%")),
            "{t}"
        );
        assert!(t.lines().any(|l| l.contains("60.0%")), "{t}");
        let j = json(&rows, &EvalConfig::default(), &[]);
        assert_eq!(j["bags"][1]["ground_truth"], "waypoints");
        assert_eq!(j["bags"][1]["waypoint_ate"], 4.0);
        assert_eq!(j["bags"][1]["fixes"], 6);
        let misfit = j["bags"][1]["yaw_misfit_deg"].as_f64().unwrap();
        assert!((misfit - 0.05f64.to_degrees()).abs() < 1e-3, "{misfit}");
        let s = &j["summary"][1];
        assert_eq!(s["ground_truth"], "waypoints");
        assert_eq!(s["distance_ratio_median"], 1.0);
        assert_eq!(s["waypoint_ate_walk_mean"], 2.5);
    }

    #[test]
    fn coverage_is_pooled_over_the_bags_and_printed_per_horizon() {
        let mut twist = Coverage::default();
        // Two windows: (0.1, 0.1) inside 1 std of 0.2, (0.5, 0.3) within 3 and 2 std.
        twist.add_twist(nalgebra::Vector2::new(0.1, 0.1), 0.2);
        let mut other = Coverage::default();
        other.add_twist(nalgebra::Vector2::new(0.5, 0.3), 0.2);
        let mut drift = Coverage::default();
        drift.add_position(nalgebra::Vector2::new(1.0, 0.0), 1.0);
        let scored = |bag: &str, twist: Coverage| {
            let mut r = row(bag, "pdr", 1.0);
            if let Score::Dense(m) = &mut r.metrics {
                m.twist_coverage = twist;
                m.position_coverage = [drift, Coverage::default(), Coverage::default()];
            }
            r
        };
        let rows = [scored("a", twist), scored("b", other)];
        let p = pooled(&rows, "pdr").unwrap();
        assert_eq!(
            (p.twist.share(1), p.twist.share(2), p.twist.share(3)),
            (0.5, 0.75, 1.0)
        );
        let position = pooled_position(&rows, "pdr").unwrap();
        assert_eq!((position[0].errors, position[0].mean()), (2, 1.0));
        assert_eq!(pooled_position(&rows, "zero"), None);
        let t = text(&rows, &EvalConfig::default(), &[]);
        let line = t
            .lines()
            .skip_while(|l| !l.starts_with("position calibration"))
            .find(|l| l.starts_with("pdr"))
            .unwrap_or_else(|| panic!("{t}"));
        // 10 s: both components within 1 std (|1.0| <= 1), NEES 1; nothing at 30 and 60 s,
        // which the table shows as `-` and the JSON as null.
        let cells: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(cells, ["pdr", "100.0%", "/", "1.00", "-", "-"], "{t}");
        assert!(!t.contains("NaN"), "{t}");
        let j = json(&rows, &EvalConfig::default(), &[]);
        let h = &j["summary"][0]["position_calibration"];
        assert_eq!(
            (h[0]["horizon_s"].as_f64(), h[0]["nees"].as_f64()),
            (Some(10.0), Some(1.0))
        );
        assert!(
            h[2]["nees"].is_null() && h[2]["within_std"].is_null(),
            "{h}"
        );
    }

    #[test]
    fn the_measured_errors_carry_the_fitted_window_error_drift_and_yaw_drift() {
        let mut r = row("a", "pdr", 1.0);
        if let Score::Dense(m) = &mut r.metrics {
            m.twist_coverage
                .add_twist(nalgebra::Vector2::new(0.1, 0.1), 0.2);
            m.yaw_drift[1].add(0.1, 10.0);
            m.yaw_drift[2].add(0.3, 30.0);
        }
        let pair = |horizon: usize, seconds: f64, drift: f64| DriftPair {
            horizon,
            travel: crate::integrate::Travel {
                seconds,
                speed_sq: seconds,
            },
            drift: nalgebra::Vector2::new(drift, -drift),
        };
        let pairs = BTreeMap::from([(
            "pdr".to_string(),
            MethodPairs {
                dense: vec![pair(1, 30.0, 1.0), pair(2, 60.0, 1.5)],
                waypoints: vec![pair(1, 30.0, 2.0), pair(2, 60.0, 2.5)],
                windows: [0.1, -0.3, 0.2]
                    .map(|x| WindowResidual {
                        error: nalgebra::Vector2::new(x, 0.1),
                        speed: 1.0,
                        spread: 0.05,
                    })
                    .to_vec(),
            },
        )]);
        let j = velocity_errors(&[r], &pairs, "inertial_odometry eval x");
        // Heading variance rates 1e-3 and 3e-3 rad^2/s, at 30 and 60 s.
        let q = j["orientation"]["yaw_drift"].as_f64().unwrap();
        assert!((q - 2e-3).abs() < 1e-12, "{q}");
        let e: VelocityError = serde_json::from_value(j["methods"]["pdr"].clone()).unwrap();
        let drift = e.drift.expect("fitted");
        assert!(drift.rate > 0.0 && drift.speed > 0.0, "{drift:?}");
        let window = e.window.expect("fitted");
        assert!(window.std(1.0, 0.05) > 0.1, "{window:?}");
        assert_eq!(j["command"], "inertial_odometry eval x");
    }

    #[test]
    fn summary_has_mean_and_median_per_method() {
        let rows = [
            row("a", "pdr", 1.0),
            row("b", "pdr", 2.0),
            row("c", "pdr", 6.0),
        ];
        let j = json(&rows, &EvalConfig::default(), &[]);
        let s = &j["summary"][0];
        assert_eq!(s["method"], "pdr");
        assert_eq!(s["ate_mean"], 3.0);
        assert_eq!(s["ate_median"], 2.0);
        assert_eq!(s["rte_10s_mean"], 0.5);
        assert!(s["vel_rmse_mean"].is_null());
        assert_eq!(s["vel_rmse_window_median"], 0.25);
        assert_eq!(j["bags"][2]["rte"], 12.0);
        let t = text(&rows, &EvalConfig::default(), &[]);
        assert!(t.contains("summary over 3 bags"), "{t}");
        assert!(t.contains("3.000 / 2.000"), "{t}");
        assert!(!t.contains("improvement"), "{t}");
    }

    #[test]
    fn paper_network_improvement_is_relative_to_each_baseline() {
        let rows = [
            row("a", "pdr", 4.0),
            row("a", "res2net-cbam", 1.0),
            row("b", "pdr", 6.0),
            row("b", "res2net-cbam", 2.0),
        ];
        let t = text(&rows, &EvalConfig::default(), &[]);
        // Mean ATE 5.0 against 1.5: 70 % lower.
        assert!(t.contains("res2net-cbam improvement over"), "{t}");
        assert!(
            t.lines()
                .any(|l| l.starts_with("pdr") && l.contains("70.0%")),
            "{t}"
        );
    }

    #[test]
    fn placements_are_ranked_per_column() {
        let rows = [
            row("a", "pdr", 9.0),
            row("a", "res2net-cbam@p1.bpk", 3.0),
            row("a", "res2net-cbam@p4.bpk", 2.0),
            row("b", "res2net-cbam@p1.bpk", 1.0),
            row("b", "res2net-cbam@p4.bpk", 4.0),
        ];
        let variants = [
            Variant {
                method: "res2net-cbam@p1.bpk".into(),
                placement: "p1".into(),
            },
            Variant {
                method: "res2net-cbam@p4.bpk".into(),
                placement: "p4".into(),
            },
        ];
        let t = text(&rows, &EvalConfig::default(), &variants);
        assert!(t.contains("CBAM placement (Table I"), "{t}");
        // p1: ATE mean 2.0, RTE 4.0; p4: 3.0 and 6.0.
        let line = |p: &str| t.lines().find(|l| l.starts_with(p)).unwrap().to_string();
        assert!(
            line("p1 ").contains("2.000 (1)") && line("p1 ").contains("4.000 (1)"),
            "{t}"
        );
        assert!(
            line("p4 ").contains("3.000 (2)") && line("p4 ").contains("6.000 (2)"),
            "{t}"
        );
        assert!(!line("p1 ").contains("pdr"), "{t}");
        let j = json(&rows, &EvalConfig::default(), &variants);
        assert_eq!(j["summary"][1]["cbam_placement"], "p1");
        assert!(j["summary"][0].get("cbam_placement").is_none());
        let one = text(&rows, &EvalConfig::default(), &variants[..1]);
        assert!(!one.contains("CBAM placement"), "{one}");
    }
}
