//! The node's [`Params`] as ROS 2 parameters: flattened to dotted names (`pipeline.stride`), as
//! `ros2 param` and launch files spell them, and declared on the node so rclpy's
//! `list_parameters` / `get_parameters` see what the node runs with.

use ros2_client::ParameterValue;
use yaml_serde::Value;

use crate::params::Params;

/// Every parameter with its value, sorted by name; of the `weights.*` paths only the running
/// method's. The others say nothing about this node, and a `get_parameters` reply for all the
/// parameters must stay under the ~1400 bytes RustDDS 0.15.1 sends whole (docs/node.md), which
/// a path per network would pass.
pub fn declared(params: &Params) -> Vec<(String, ParameterValue)> {
    let mut out = Vec::new();
    // Params holds only numbers, strings, booleans, paths and lists of them.
    let tree = yaml_serde::to_value(params).expect("parameters serialise to YAML");
    flatten("", &tree, &mut out);
    let running = format!("weights.{}", params.method.name().replace('-', "_"));
    out.retain(|(name, _)| !name.starts_with("weights.") || *name == running);
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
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
        assert_eq!(get("output.publish_tf"), ParameterValue::Boolean(false));
        assert_eq!(
            get("output.orientation_variance"),
            ParameterValue::DoubleArray(vec![0.01, 0.01, 0.1])
        );
        assert_eq!(
            get("weights.ronin_resnet"),
            ParameterValue::String("models/ronin-resnet.bpk".into())
        );
        // Only the running network's weights: the reply to a get_parameters for all of them
        // stays small enough for RustDDS to send whole.
        assert!(
            declared
                .iter()
                .all(|(n, _)| !n.starts_with("weights.") || n == "weights.ronin_resnet")
        );
        let paper = Params {
            method: crate::velocity::Method::Res2netCbam,
            ..Params::default()
        };
        let names: Vec<String> = super::declared(&paper)
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        assert!(
            names.contains(&"weights.res2net_cbam".to_string()),
            "{names:?}"
        );
        assert!(
            !names.contains(&"weights.ronin_resnet".to_string()),
            "{names:?}"
        );
        assert!(
            declared
                .iter()
                .all(|(_, v)| !matches!(v, ParameterValue::NotSet))
        );
    }
}
