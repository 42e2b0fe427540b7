//! The node's [`Params`] as ROS 2 parameters: flattened to dotted names (`pipeline.stride`), as
//! `ros2 param` and launch files spell them, and declared on the node so rclpy's
//! `list_parameters` / `get_parameters` see what the node runs with.
//!
//! All of them: a reply of several KB travels as DDS fragments, which the RustDDS fix in
//! `vendor/` makes readable to Fast DDS (docs/node.md).

use ros2_client::ParameterValue;
use yaml_serde::Value;

use crate::params::Params;

/// Every parameter with its value, sorted by name.
pub fn declared(params: &Params) -> Vec<(String, ParameterValue)> {
    let mut out = Vec::new();
    // Params holds only numbers, strings, booleans, paths and lists of them.
    let tree = yaml_serde::to_value(params).expect("parameters serialise to YAML");
    flatten("", &tree, &mut out);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// Why setting `name` to `value` on a running node is refused: the reason the node would not
/// start with it, or else how to restart it with it.
pub fn refusal(running: &Params, name: &str, value: &ParameterValue) -> String {
    let yaml = yaml(value);
    match running.with(name, yaml.clone()) {
        Err(reason) => format!("{name}: {reason}"),
        Ok(_) => format!(
            "{name} is read-only while the node runs: restart it with -p {name}:={}",
            yaml_serde::to_string(&yaml).unwrap_or_default().trim()
        ),
    }
}

/// The inverse of [`value`]: a parameter as the YAML of a parameter file.
fn yaml(v: &ParameterValue) -> Value {
    let list = |items: Vec<Value>| Value::Sequence(items);
    match v {
        ParameterValue::NotSet => Value::Null,
        ParameterValue::Boolean(b) => Value::Bool(*b),
        ParameterValue::Integer(i) => Value::from(*i),
        ParameterValue::Double(d) => Value::from(*d),
        ParameterValue::String(s) => Value::String(s.clone()),
        ParameterValue::ByteArray(b) => list(b.iter().map(|x| Value::from(*x)).collect()),
        ParameterValue::BooleanArray(b) => list(b.iter().map(|x| Value::Bool(*x)).collect()),
        ParameterValue::IntegerArray(i) => list(i.iter().map(|x| Value::from(*x)).collect()),
        ParameterValue::DoubleArray(d) => list(d.iter().map(|x| Value::from(*x)).collect()),
        ParameterValue::StringArray(s) => list(
            s.iter()
                .map(|x| yaml_serde::from_str(x).unwrap_or_else(|_| Value::String(x.clone())))
                .collect(),
        ),
    }
}

fn flatten(prefix: &str, v: &Value, out: &mut Vec<(String, ParameterValue)>) {
    match v {
        Value::Mapping(m) => {
            for (k, v) in m {
                let key = k.as_str().unwrap_or_default();
                let name = if prefix.is_empty() {
                    key.to_string()
                } else {
                    format!("{prefix}.{key}")
                };
                flatten(&name, v, out);
            }
        }
        other => out.push((prefix.to_string(), value(other))),
    }
}

fn value(v: &Value) -> ParameterValue {
    match v {
        Value::Bool(b) => ParameterValue::Boolean(*b),
        Value::Number(n) if n.is_f64() => ParameterValue::Double(n.as_f64().unwrap_or_default()),
        Value::Number(n) => ParameterValue::Integer(n.as_i64().unwrap_or_default()),
        Value::String(s) => ParameterValue::String(s.clone()),
        // An empty list (`node.inputs` by default) is a list of names.
        Value::Sequence(items) if items.is_empty() => ParameterValue::StringArray(Vec::new()),
        Value::Sequence(items) if items.iter().all(|i| i.is_bool()) => {
            ParameterValue::BooleanArray(items.iter().filter_map(Value::as_bool).collect())
        }
        Value::Sequence(items) if items.iter().all(|i| i.is_i64()) => {
            ParameterValue::IntegerArray(items.iter().filter_map(Value::as_i64).collect())
        }
        Value::Sequence(items) if items.iter().all(|i| i.is_number()) => {
            ParameterValue::DoubleArray(items.iter().filter_map(Value::as_f64).collect())
        }
        Value::Sequence(items) => ParameterValue::StringArray(
            items
                .iter()
                .map(|i| {
                    yaml_serde::to_string(i)
                        .unwrap_or_default()
                        .trim()
                        .to_string()
                })
                .collect(),
        ),
        Value::Null | Value::Mapping(_) | Value::Tagged(_) => ParameterValue::NotSet,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_flatten_to_typed_dotted_names() {
        let declared = declared(&Params::default());
        let get = |name: &str| {
            declared
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.clone())
                .unwrap_or_else(|| panic!("{name} not declared"))
        };
        assert_eq!(get("method"), ParameterValue::String("ronin-resnet".into()));
        assert_eq!(get("pipeline.stride"), ParameterValue::Integer(10));
        assert_eq!(get("pipeline.rate_hz"), ParameterValue::Double(200.0));
        assert_eq!(get("pipeline.ahrs.gain"), ParameterValue::Double(0.5));
        assert_eq!(get("output.publish_tf"), ParameterValue::Boolean(false));
        assert_eq!(
            get("output.orientation_variance"),
            ParameterValue::DoubleArray(vec![0.01, 0.01, 0.0])
        );
        assert_eq!(get("inference.yaw_ensemble"), ParameterValue::Integer(4));
        assert_eq!(
            get("inference.yaw_mode"),
            ParameterValue::String("cycle".into())
        );
        assert_eq!(
            get("node.no_imu_warning_period"),
            ParameterValue::Double(5.0)
        );
        // Every network's weights, not only the running one's.
        for network in [
            "ronin_resnet",
            "res2net_cbam",
            "ronin_lstm",
            "ronin_tcn",
            "ionet",
        ] {
            assert!(matches!(
                get(&format!("weights.{network}")),
                ParameterValue::String(_)
            ));
        }
        assert!(declared.len() > 24, "{}", declared.len());
        assert!(
            declared
                .iter()
                .all(|(_, v)| !matches!(v, ParameterValue::NotSet))
        );
    }

    #[test]
    fn a_set_is_refused_with_the_reason_a_restart_would_give() {
        let running = Params::default();
        let good = refusal(&running, "pipeline.stride", &ParameterValue::Integer(5));
        assert!(good.contains("read-only"), "{good}");
        assert!(good.contains("-p pipeline.stride:=5"), "{good}");
        let bad = refusal(&running, "pipeline.stride", &ParameterValue::Integer(0));
        assert!(bad.contains("pipeline.stride >= 1"), "{bad}");
        let typed = refusal(
            &running,
            "pipeline.stride",
            &ParameterValue::String("fast".into()),
        );
        assert!(
            typed.starts_with("pipeline.stride: ") && !typed.contains("read-only"),
            "{typed}"
        );
        let kernel = refusal(
            &running,
            "inference.kernel",
            &ParameterValue::String("gpu".into()),
        );
        assert!(kernel.contains("unknown kernel"), "{kernel}");
        let gain = refusal(
            &running,
            "pipeline.ahrs.gain",
            &ParameterValue::Double(-1.0),
        );
        assert!(gain.contains("gain must be > 0"), "{gain}");
        // Every declared value, set as it is, would run.
        for (name, value) in declared(&running) {
            let reason = refusal(&running, &name, &value);
            assert!(reason.contains("read-only"), "{name}: {reason}");
        }
    }
}
