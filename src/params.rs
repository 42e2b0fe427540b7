//! Parameters, read from a ROS 2 parameter file (`node: {ros__parameters: {...}}`, or `/**`).
//!
//! One struct serves the node and the replay, so a bag replayed with a parameter file behaves as
//! the node started with it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::nets::source::Inference;
use crate::nets::weights::WeightsError;
use crate::output::OutputConfig;
use crate::pdr::PdrConfig;
use crate::pipeline::PipelineConfig;
use crate::replay::Setup;
use crate::sources::{self, WeightsPaths};
use crate::velocity::{Method, MethodSpec, VelocitySource};

pub const DEFAULT_NODE_NAME: &str = "inertial_odometry";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Velocity source: `zero`, `pdr`, `ronin-resnet` or `res2net-cbam`.
    pub method: Method,
    pub pipeline: PipelineConfig,
    pub pdr: PdrConfig,
    pub output: OutputConfig,
    pub weights: WeightsPaths,
    /// The live node's queues and watchdog (replay ignores them).
    pub node: NodeConfig,
    /// How the networks run (section `inference:`, spelt by name: `kernel: auto`).
    #[serde(with = "inference_section")]
    pub inference: Inference,
}

/// The live node's own parameters (section `node:`): its queues and watchdog (replay ignores
/// them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NodeConfig {
    /// Depth of the best-effort `imu` subscription (sensor-data QoS), messages.
    pub imu_queue_depth: usize,
    /// Depth of the reliable `odom` publisher, messages.
    pub odom_queue_depth: usize,
    /// Wall-clock seconds without IMU before a warning, and between repeated warnings; also
    /// when `/diagnostics` turns ERROR.
    pub no_imu_warning_period: f64,
    /// Wall-clock seconds between two `/diagnostics` reports.
    pub diagnostics_period: f64,
    /// An input rate under this (messages a second), and `/diagnostics` warns.
    pub min_input_rate: f64,
    /// Threads the network runs on (the process's rayon pool, over which a window's matrix
    /// products are shared); 0: one per core. One keeps a window from waiting on a thread that
    /// another process has taken the core of (docs/node.md, Latency).
    pub threads: usize,
    /// The input streams, one per phone, each a namespace of its own: `alice` reads
    /// `alice/imu/data` and publishes `alice/odom`, `alice/velocity`, `alice/path` and the
    /// frames `alice/odom` -> `alice/base_link`. Empty: one stream, today's names.
    pub inputs: Vec<String>,
    /// Seconds a stream's due window may wait for other streams' to run in the same batch
    /// (docs/node.md, Crowds); a batch runs sooner once every live stream has one waiting, so
    /// a single stream never waits.
    pub gather_time: f64,
}

impl Default for NodeConfig {
    fn default() -> Self {
        NodeConfig {
            imu_queue_depth: 200,
            odom_queue_depth: 100,
            no_imu_warning_period: 5.0,
            diagnostics_period: 1.0,
            min_input_rate: 45.0,
            threads: 1,
            inputs: Vec::new(),
            gather_time: 0.01,
        }
    }
}

/// [`Inference`] as the parameter file and the ROS parameters spell it: each choice by name.
mod inference_section {
    use serde::{Deserialize, Deserializer, Serialize, Serializer, de::Error};

    use crate::nets::source::{Inference, Runner};

    #[derive(Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Section {
        /// auto (INERTIAL_ODOMETRY_KERNEL if set, else the fastest this CPU has), avx512, avx2,
        /// portable or burn.
        kernel: String,
        precision: String,
        yaw_ensemble: usize,
        yaw_mode: String,
    }

    impl Default for Section {
        fn default() -> Self {
            let d = Inference::default();
            Section {
                kernel: "auto".into(),
                precision: d.precision.to_string(),
                yaw_ensemble: d.yaw_ensemble,
                yaw_mode: d.yaw_mode.to_string(),
            }
        }
    }

    pub fn serialize<S: Serializer>(i: &Inference, s: S) -> Result<S::Ok, S::Error> {
        Section {
            kernel: i.kernel.to_string(),
            precision: i.precision.to_string(),
            yaw_ensemble: i.yaw_ensemble,
            yaw_mode: i.yaw_mode.to_string(),
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Inference, D::Error> {
        let s = Section::deserialize(d)?;
        Ok(Inference {
            kernel: Runner::requested(&s.kernel).map_err(D::Error::custom)?,
            precision: s.precision.parse().map_err(D::Error::custom)?,
            yaw_ensemble: s.yaw_ensemble,
            yaw_mode: s.yaw_mode.parse().map_err(D::Error::custom)?,
        })
    }
}

impl Default for Params {
    fn default() -> Self {
        Params {
            method: Method::RoninResnet,
            pipeline: PipelineConfig::default(),
            pdr: PdrConfig::default(),
            output: OutputConfig::default(),
            weights: WeightsPaths::default(),
            node: NodeConfig::default(),
            inference: Inference::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Yaml {
        path: PathBuf,
        source: yaml_serde::Error,
    },
    #[error("{path}: no `{node}:` or `/**:` section with `ros__parameters`")]
    NoSection { path: PathBuf, node: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

impl Params {
    /// Reads the parameters for `node` from a ROS 2 parameter file. A `/**` section applies to
    /// every node; the node's own section (`node` or `/node`) overrides it key by key.
    pub fn load(path: &Path, node: &str) -> Result<Params, ParamsError> {
        Params::resolve(&[path.to_path_buf()], &[], node)
    }

    /// Parameters from files (later ones win) and `name:=value` overrides (dotted names reach
    /// into sections: `pipeline.stride`), as a ROS 2 node takes them. Defaults fill the rest.
    pub fn resolve(
        files: &[PathBuf],
        overrides: &[(String, yaml_serde::Value)],
        node: &str,
    ) -> Result<Params, ParamsError> {
        let mut merged = yaml_serde::Value::Mapping(Default::default());
        for path in files {
            merge(&mut merged, section(path, node)?);
        }
        for (name, value) in overrides {
            merge(&mut merged, nested(name, value.clone()));
        }
        let origin = files
            .last()
            .cloned()
            .unwrap_or_else(|| PathBuf::from("--ros-args"));
        let params: Params =
            yaml_serde::from_value(merged).map_err(|source| ParamsError::Yaml {
                path: origin.clone(),
                source,
            })?;
        params.validate().map_err(|message| ParamsError::Invalid {
            path: origin,
            message,
        })?;
        Ok(params)
    }

    /// These parameters with `name` (dotted) set to `value`, if they would run; else why not.
    pub fn with(&self, name: &str, value: yaml_serde::Value) -> Result<Params, String> {
        let mut tree = yaml_serde::to_value(self).map_err(|e| e.to_string())?;
        merge(&mut tree, nested(name, value));
        let params: Params = yaml_serde::from_value(tree).map_err(|e| e.to_string())?;
        params.validate()?;
        Ok(params)
    }

    /// A replay of `methods`, each set up as these parameters say.
    pub fn setup(&self, methods: &[MethodSpec]) -> Result<Setup, WeightsError> {
        Ok(Setup {
            sources: methods
                .iter()
                .map(|m| Ok((m.clone(), self.source(m)?)))
                .collect::<Result<_, WeightsError>>()?,
            pipeline: self.pipeline.clone(),
            output: self.output.clone(),
            perturbation: None,
        })
    }

    /// The velocity source `method`, built as these parameters say.
    pub fn source(&self, method: &MethodSpec) -> Result<Box<dyn VelocitySource>, WeightsError> {
        sources::build(
            method,
            &self.pdr,
            self.pipeline.rate_hz,
            &self.weights,
            self.inference,
        )
    }

    /// Rejects values the pipeline cannot run with.
    pub fn validate(&self) -> Result<(), String> {
        let p = &self.pipeline;
        if !(p.rate_hz.is_finite() && p.rate_hz > 0.0) {
            return Err(format!("pipeline.rate_hz must be > 0, got {}", p.rate_hz));
        }
        if p.window < 2 || p.stride == 0 {
            return Err("pipeline.window must be >= 2 and pipeline.stride >= 1".into());
        }
        if !(p.max_gap.is_finite() && p.max_gap > 1.0 / p.rate_hz) {
            return Err("pipeline.max_gap must exceed one sample period".into());
        }
        if !(self.pdr.step_length > 0.0 && self.pdr.lowpass_hz > 0.0) {
            return Err("pdr.step_length and pdr.lowpass_hz must be > 0".into());
        }
        if self.pdr.lowpass_hz >= p.rate_hz / 2.0 {
            return Err("pdr.lowpass_hz must be below half of pipeline.rate_hz".into());
        }
        if self.node.imu_queue_depth == 0 || self.node.odom_queue_depth == 0 {
            return Err("node.imu_queue_depth and node.odom_queue_depth must be >= 1".into());
        }
        let n = &self.node;
        let positive = [n.no_imu_warning_period, n.diagnostics_period]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0);
        if !(positive && n.min_input_rate.is_finite() && n.min_input_rate >= 0.0) {
            return Err(
                "node.no_imu_warning_period and node.diagnostics_period must be > 0, \
                 node.min_input_rate >= 0"
                    .into(),
            );
        }
        if !(n.gather_time.is_finite() && n.gather_time >= 0.0) {
            return Err(format!(
                "node.gather_time must be >= 0 s, got {}",
                n.gather_time
            ));
        }
        for (i, input) in n.inputs.iter().enumerate() {
            if n.inputs[..i].contains(input) {
                return Err(format!("node.inputs lists {input:?} twice"));
            }
            let segment = |c: char| c.is_ascii_alphanumeric() || c == '_';
            let valid = input.split('/').all(|part| {
                part.chars()
                    .next()
                    .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                    && part.chars().all(segment)
            });
            if !valid {
                return Err(format!(
                    "node.inputs: {input:?} is not a relative ROS namespace (letters, digits \
                     and _, not starting with a digit, parts joined by /)"
                ));
            }
        }
        let a = &p.ahrs;
        if ![a.gain, a.settle_gain, a.settle_time, a.rejection_deg]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            || a.gain == 0.0
            || a.rejection_deg > 180.0
        {
            return Err(
                "pipeline.ahrs: gain must be > 0; settle_gain, settle_time >= 0; rejection_deg \
                 within 0-180"
                    .into(),
            );
        }
        if self.inference.yaw_ensemble == 0 {
            return Err("inference.yaw_ensemble must be >= 1".into());
        }
        self.inference
            .check()
            .map_err(|e| format!("inference.precision: {e}"))?;
        if self.output.velocity_std.is_nan() || self.output.velocity_std < 0.0 {
            return Err("output.velocity_std must be >= 0 (0: the source's measured error)".into());
        }
        Ok(())
    }
}

/// The `ros__parameters` of `node` in one file: `/**` first, then the node's own section.
fn section(path: &Path, node: &str) -> Result<yaml_serde::Value, ParamsError> {
    let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let doc: yaml_serde::Value =
        yaml_serde::from_str(&text).map_err(|source| ParamsError::Yaml {
            path: path.to_path_buf(),
            source,
        })?;
    let slash = format!("/{node}");
    let mut merged = yaml_serde::Value::Mapping(Default::default());
    let mut found = false;
    for key in ["/**", node, slash.as_str()] {
        if let Some(p) = doc.get(key).and_then(|s| s.get("ros__parameters")) {
            merge(&mut merged, p.clone());
            found = true;
        }
    }
    if !found {
        return Err(ParamsError::NoSection {
            path: path.to_path_buf(),
            node: node.to_string(),
        });
    }
    Ok(merged)
}

/// `value` under the sections a dotted `name` names: `a.b` -> `{a: {b: value}}`.
fn nested(name: &str, value: yaml_serde::Value) -> yaml_serde::Value {
    name.rsplit('.').fold(value, |over, key| {
        let mut m = yaml_serde::Mapping::new();
        m.insert(key.into(), over);
        yaml_serde::Value::Mapping(m)
    })
}

/// Deep merge of YAML maps: `over` wins key by key.
fn merge(base: &mut yaml_serde::Value, over: yaml_serde::Value) {
    match (base, over) {
        (yaml_serde::Value::Mapping(b), yaml_serde::Value::Mapping(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, over) => *slot = over,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), text).unwrap();
        f
    }

    #[test]
    fn shipped_file_holds_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("params/inertial_odometry.yaml");
        assert_eq!(
            Params::load(&path, DEFAULT_NODE_NAME).unwrap(),
            Params::default()
        );
    }

    #[test]
    fn node_section_overrides_wildcard() {
        let f = write(
            "/**:\n  ros__parameters:\n    method: zero\n    pipeline: {stride: 20}\n\
             my_node:\n  ros__parameters:\n    pipeline: {window: 100}\n",
        );
        let p = Params::load(f.path(), "my_node").unwrap();
        assert_eq!(p.method, Method::Zero);
        assert_eq!(p.pipeline.stride, 20);
        assert_eq!(p.pipeline.window, 100);
        assert_eq!(p.pipeline.rate_hz, 200.0);
    }

    #[test]
    fn unknown_and_ill_typed_parameters_are_errors() {
        let f = write("inertial_odometry:\n  ros__parameters:\n    pipeline: {strid: 3}\n");
        let e = Params::load(f.path(), DEFAULT_NODE_NAME).unwrap_err();
        assert!(e.to_string().contains("unknown field `strid`"), "{e}");
        let f = write("inertial_odometry:\n  ros__parameters:\n    pipeline: {stride: fast}\n");
        assert!(Params::load(f.path(), DEFAULT_NODE_NAME).is_err());
        let f = write("inertial_odometry:\n  ros__parameters:\n    method: magic\n");
        let e = Params::load(f.path(), DEFAULT_NODE_NAME).unwrap_err();
        assert!(e.to_string().contains("unknown method `magic`"), "{e}");
        let f = write("inertial_odometry:\n  ros__parameters:\n    pipeline: {stride: 5}\n");
        let over = [("pipeline.window".to_string(), yaml_serde::Value::from(100))];
        let p = Params::resolve(&[f.path().to_path_buf()], &over, DEFAULT_NODE_NAME).unwrap();
        assert_eq!((p.pipeline.stride, p.pipeline.window), (5, 100));
        let over = [("pipeline.strid".to_string(), yaml_serde::Value::from(1))];
        let e = Params::resolve(&[], &over, DEFAULT_NODE_NAME).unwrap_err();
        assert!(e.to_string().contains("unknown field `strid`"), "{e}");
        let f = write("inertial_odometry:\n  ros__parameters:\n    inference: {kernel: gpu}\n");
        let e = Params::load(f.path(), DEFAULT_NODE_NAME).unwrap_err();
        assert!(e.to_string().contains("unknown kernel \"gpu\""), "{e}");
        let over = [(
            "inference.yaw_ensemble".to_string(),
            yaml_serde::Value::from(0),
        )];
        let e = Params::resolve(&[], &over, DEFAULT_NODE_NAME).unwrap_err();
        assert!(
            e.to_string()
                .contains("inference.yaw_ensemble must be >= 1"),
            "{e}"
        );
        let f = write(
            "inertial_odometry:\n  ros__parameters:\n    inference: {kernel: burn, precision: bf16}\n",
        );
        let e = Params::load(f.path(), DEFAULT_NODE_NAME).unwrap_err();
        assert!(e.to_string().contains("burn multiplies in f32"), "{e}");
        let over = [(
            "inference.yaw_mode".to_string(),
            yaml_serde::Value::from("each"),
        )];
        let p = Params::resolve(&[], &over, DEFAULT_NODE_NAME).unwrap();
        assert_eq!(p.inference.yaw_mode, crate::nets::source::YawMode::Each);
        let f = write("other:\n  ros__parameters: {}\n");
        assert!(matches!(
            Params::load(f.path(), DEFAULT_NODE_NAME),
            Err(ParamsError::NoSection { .. })
        ));
    }
}
