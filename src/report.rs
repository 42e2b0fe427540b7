//! Result tables: per-bag rows and a per-method summary, as text and as JSON.

use serde_json::{Map, Value, json};

use crate::eval::{EvalConfig, Metrics};

/// One scored bag under one method.
#[derive(Debug, Clone)]
pub struct Row {
    pub bag: String,
    pub method: String,
    pub metrics: Metrics,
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

/// Metric columns in table order: (JSON key, header).
fn columns(short: &str) -> [(String, String); COLUMNS] {
    [
        ("ate".into(), "ATE m".into()),
        ("rte".into(), "RTE m".into()),
        (short.to_string(), format!("{short} m")),
        ("vel_rmse".into(), "vel RMSE m/s".into()),
        ("vel_rmse_window".into(), "window vel m/s".into()),
    ]
}

const COLUMNS: usize = 5;

/// A row's values in column order.
fn metric_values(m: &Metrics) -> [f64; COLUMNS] {
    [m.ate, m.rte, m.rte_short, m.vel_rmse, m.vel_rmse_window]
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

pub fn text(rows: &[Row], config: &EvalConfig) -> String {
    let short = short_key(config);
    let width = rows.iter().map(|r| r.bag.len()).max().unwrap_or(3).max(3);
    let mut out = format!("{:<width$}  {:<12}", "bag", "method");
    for (_, h) in columns(&short) {
        out.push_str(&format!("  {h:>14}"));
    }
    out.push('\n');
    for r in rows {
        out.push_str(&format!("{:<width$}  {:<12}", r.bag, r.method));
        for v in metric_values(&r.metrics) {
            out.push_str(&format!("  {v:>14.3}"));
        }
        out.push('\n');
    }
    if rows.is_empty() {
        return out;
    }
    let bags = rows
        .iter()
        .map(|r| r.bag.as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    out.push_str(&format!(
        "\nsummary over {bags} bags (RTE horizon {} s; mean / median)\n{:<12}",
        config.rte_horizon, "method"
    ));
    for (_, h) in columns(&short) {
        out.push_str(&format!("  {h:>17}"));
    }
    out.push('\n');
    for method in methods(rows) {
        out.push_str(&format!("{method:<12}"));
        for i in 0..COLUMNS {
            let v = values(rows, method, i);
            out.push_str(&format!(
                "  {:>17}",
                format!("{:.3} / {:.3}", mean(&v), median(&v))
            ));
        }
        out.push('\n');
    }
    out.push_str(&improvement(rows, &short));
    out
}

/// The paper's Table II comparison: how much lower the paper network's mean errors are than
/// each other method's, in percent (positive = better).
fn improvement(rows: &[Row], short: &str) -> String {
    const PAPER: &str = "res2net-cbam";
    let all = methods(rows);
    if !all.contains(&PAPER) || all.len() < 2 {
        return String::new();
    }
    let mut out = format!("\n{PAPER} improvement over (mean, %)\n{:<12}", "baseline");
    for h in ["ATE", "RTE", short, "vel RMSE", "window vel"] {
        out.push_str(&format!("  {h:>10}"));
    }
    out.push('\n');
    for method in all.into_iter().filter(|m| *m != PAPER) {
        out.push_str(&format!("{method:<12}"));
        for i in 0..COLUMNS {
            let base = mean(&values(rows, method, i));
            let ours = mean(&values(rows, PAPER, i));
            out.push_str(&format!("  {:>9.1}%", (base - ours) / base * 100.0));
        }
        out.push('\n');
    }
    out
}

fn values(rows: &[Row], method: &str, column: usize) -> Vec<f64> {
    rows.iter()
        .filter(|r| r.method == method)
        .map(|r| metric_values(&r.metrics)[column])
        .collect()
}

/// NaN (no velocity window had ground truth) becomes JSON null.
fn number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

pub fn json(rows: &[Row], config: &EvalConfig) -> Value {
    let short = short_key(config);
    let bags: Vec<Value> = rows
        .iter()
        .map(|r| {
            let mut o = Map::new();
            o.insert("bag".into(), json!(r.bag));
            o.insert("method".into(), json!(r.method));
            for ((key, _), v) in columns(&short).into_iter().zip(metric_values(&r.metrics)) {
                o.insert(key, number(v));
            }
            o.insert("length_m".into(), number(r.metrics.length));
            o.insert("gt_length_m".into(), number(r.metrics.gt_length));
            o.insert("frames".into(), json!(r.metrics.frames));
            o.insert("duration_s".into(), number(r.metrics.duration));
            Value::Object(o)
        })
        .collect();
    let summary: Vec<Value> = methods(rows)
        .into_iter()
        .map(|method| {
            let mut o = Map::new();
            o.insert("method".into(), json!(method));
            let n = rows.iter().filter(|r| r.method == method).count();
            o.insert("bags".into(), json!(n));
            for (i, (key, _)) in columns(&short).iter().enumerate() {
                let v = values(rows, method, i);
                o.insert(format!("{key}_mean"), number(mean(&v)));
                o.insert(format!("{key}_median"), number(median(&v)));
            }
            Value::Object(o)
        })
        .collect();
    json!({
        "units": "metres, metres per second",
        "rte_horizon_s": config.rte_horizon,
        "rte_short_horizon_s": config.rte_short_horizon,
        "bags": bags,
        "summary": summary,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(bag: &str, method: &str, ate: f64) -> Row {
        Row {
            bag: bag.into(),
            method: method.into(),
            metrics: Metrics {
                ate,
                rte: 2.0 * ate,
                rte_short: 0.5,
                vel_rmse: f64::NAN,
                vel_rmse_window: 0.25,
                length: 3.0,
                gt_length: 4.0,
                frames: 10,
                duration: 1.0,
            },
        }
    }

    #[test]
    fn summary_has_mean_and_median_per_method() {
        let rows = [
            row("a", "pdr", 1.0),
            row("b", "pdr", 2.0),
            row("c", "pdr", 6.0),
        ];
        let j = json(&rows, &EvalConfig::default());
        let s = &j["summary"][0];
        assert_eq!(s["method"], "pdr");
        assert_eq!(s["ate_mean"], 3.0);
        assert_eq!(s["ate_median"], 2.0);
        assert_eq!(s["rte_10s_mean"], 0.5);
        assert!(s["vel_rmse_mean"].is_null());
        assert_eq!(s["vel_rmse_window_median"], 0.25);
        assert_eq!(j["bags"][2]["rte"], 12.0);
        let t = text(&rows, &EvalConfig::default());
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
        let t = text(&rows, &EvalConfig::default());
        // Mean ATE 5.0 against 1.5: 70 % lower.
        assert!(t.contains("res2net-cbam improvement over"), "{t}");
        assert!(
            t.lines()
                .any(|l| l.starts_with("pdr") && l.contains("70.0%")),
            "{t}"
        );
    }
}
