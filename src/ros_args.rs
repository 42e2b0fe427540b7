//! The standard ROS 2 command-line arguments a launch file passes to a node:
//! `--ros-args [--params-file F] [-p name:=value] [-r from:=to] [-r __node:=N] [-r __ns:=/NS]
//! [-e /ENCLAVE] [--log-level L] [--]`. ros2-client parses none of them, so the node does.

use std::path::PathBuf;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    pub params_files: Vec<PathBuf>,
    /// `-p name:=value`, in order; the value is YAML (`3`, `0.5`, `true`, `pdr`, `[1, 2]`).
    pub params: Vec<(String, yaml_serde::Value)>,
    /// `-r from:=to` topic remaps (node-specific `node:from:=to` ones included, prefix removed
    /// when it names this node).
    pub remaps: Vec<(String, String)>,
    pub node_name: Option<String>,
    pub namespace: Option<String>,
    pub log_level: Option<String>,
    /// `-e /NAME`: the SROS2 enclave (`ROS_SECURITY_ENCLAVE_OVERRIDE` wins over it).
    pub enclave: Option<String>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RosArgsError {
    #[error("{0} needs a value")]
    MissingValue(String),
    #[error("`{0}` is not of the form name:=value")]
    NotAssignment(String),
    #[error("unknown ROS argument `{0}`")]
    Unknown(String),
    #[error("namespace `{0}` must start with /")]
    Namespace(String),
}

fn assignment(arg: &str) -> Result<(String, String), RosArgsError> {
    arg.split_once(":=")
        .filter(|(k, _)| !k.is_empty())
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .ok_or_else(|| RosArgsError::NotAssignment(arg.to_string()))
}

impl RosArgs {
    /// Splits `args` (without the program name) into the node's own arguments and the ROS
    /// arguments. Several `--ros-args` sections may appear, each ended by `--` or the end.
    pub fn split(args: &[String]) -> Result<(Vec<String>, RosArgs), RosArgsError> {
        let mut own = Vec::new();
        let mut ros = RosArgs::default();
        let mut it = args.iter();
        while let Some(a) = it.next() {
            if a != "--ros-args" {
                own.push(a.clone());
                continue;
            }
            while let Some(flag) = it.next() {
                let mut value = || {
                    it.next()
                        .cloned()
                        .ok_or_else(|| RosArgsError::MissingValue(flag.clone()))
                };
                match flag.as_str() {
                    "--" => break,
                    "--params-file" => ros.params_files.push(value()?.into()),
                    "-p" | "--param" => {
                        let (k, v) = assignment(&value()?)?;
                        // ROS parses parameter values as YAML, as we do.
                        let v = yaml_serde::from_str(&v).unwrap_or(yaml_serde::Value::String(v));
                        ros.params.push((k, v));
                    }
                    "-r" | "--remap" => {
                        let (k, v) = assignment(&value()?)?;
                        match k.as_str() {
                            "__node" | "__name" => ros.node_name = Some(v),
                            "__ns" => {
                                if !v.starts_with('/') {
                                    return Err(RosArgsError::Namespace(v));
                                }
                                ros.namespace = Some(v);
                            }
                            _ => ros.remaps.push((k, v)),
                        }
                    }
                    "--log-level" => ros.log_level = Some(value()?),
                    "-e" | "--enclave" => ros.enclave = Some(value()?),
                    other => return Err(RosArgsError::Unknown(other.to_string())),
                }
            }
        }
        Ok((own, ros))
    }

    /// The topic `name` resolves to after remapping, for the node called `node`.
    pub fn remap<'a>(&'a self, node: &str, name: &'a str) -> &'a str {
        self.remaps
            .iter()
            .rev()
            .find_map(|(from, to)| {
                let from = match from.split_once(':') {
                    Some((n, f)) if n == node => f,
                    Some(_) => return None,
                    None => from.as_str(),
                };
                (from == name || from.trim_start_matches('/') == name).then_some(to.as_str())
            })
            .unwrap_or(name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    #[test]
    fn launch_file_arguments_are_understood() {
        let (own, ros) = RosArgs::split(&args(
            "run --verbose --ros-args --params-file a.yaml -p pipeline.stride:=20 \
             -p method:=pdr -p output.velocity_std:=0.3 -r __node:=pdr_odom -r __ns:=/robot \
             -r imu:=/phone/imu -r pdr_odom:odom:=/io/odom --log-level debug -e /io/node -- --extra",
        ))
        .unwrap();
        assert_eq!(own, args("run --verbose --extra"));
        assert_eq!(ros.params_files, vec![PathBuf::from("a.yaml")]);
        assert_eq!(
            ros.params[0],
            ("pipeline.stride".into(), yaml_serde::Value::from(20))
        );
        assert_eq!(ros.params[1].1, yaml_serde::Value::from("pdr"));
        assert_eq!(ros.params[2].1, yaml_serde::Value::from(0.3));
        assert_eq!(ros.node_name.as_deref(), Some("pdr_odom"));
        assert_eq!(ros.namespace.as_deref(), Some("/robot"));
        assert_eq!(ros.log_level.as_deref(), Some("debug"));
        assert_eq!(ros.enclave.as_deref(), Some("/io/node"));
        assert_eq!(ros.remap("pdr_odom", "imu"), "/phone/imu");
        assert_eq!(ros.remap("pdr_odom", "odom"), "/io/odom");
        assert_eq!(ros.remap("other_node", "odom"), "odom");
        assert_eq!(ros.remap("pdr_odom", "path"), "path");
    }

    #[test]
    fn malformed_arguments_are_errors() {
        assert_eq!(
            RosArgs::split(&args("--ros-args -p stride=3")).unwrap_err(),
            RosArgsError::NotAssignment("stride=3".into())
        );
        assert_eq!(
            RosArgs::split(&args("--ros-args --params-file")).unwrap_err(),
            RosArgsError::MissingValue("--params-file".into())
        );
        assert_eq!(
            RosArgs::split(&args("--ros-args --frobnicate")).unwrap_err(),
            RosArgsError::Unknown("--frobnicate".into())
        );
        assert_eq!(
            RosArgs::split(&args("--ros-args -r __ns:=robot")).unwrap_err(),
            RosArgsError::Namespace("robot".into())
        );
    }
}
