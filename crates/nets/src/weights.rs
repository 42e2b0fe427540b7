//! Weights files: burnpack tensors (`NAME.bpk`, stored as f16 to stay small) beside a JSON
//! description (`NAME.json`) of the architecture, how it was trained and its measured error.

use std::path::{Path, PathBuf};

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::store::{DTypePolicy, ModuleRecord};
use burn::tensor::DType;
use serde::{Deserialize, Serialize};

use super::inputs::Inputs;
use super::{
    IoNetConfig, Res2NetCbamConfig, RoninLstmConfig, RoninResNetConfig, RoninTcnConfig, VelocityNet,
};

/// The architecture a weights file was trained for.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "network", content = "config", rename_all = "kebab-case")]
pub enum Architecture {
    RoninResnet(RoninResNetConfig),
    Res2netCbam(Res2NetCbamConfig),
    RoninLstm(RoninLstmConfig),
    RoninTcn(RoninTcnConfig),
    Ionet(IoNetConfig),
}

/// Configs compare by their serialised form (burn's `Config` derives no `PartialEq`).
impl PartialEq for Architecture {
    fn eq(&self, other: &Self) -> bool {
        serde_json::to_value(self).ok() == serde_json::to_value(other).ok()
    }
}

impl Architecture {
    pub fn name(&self) -> &'static str {
        match self {
            Architecture::RoninResnet(_) => "ronin-resnet",
            Architecture::Res2netCbam(_) => "res2net-cbam",
            Architecture::RoninLstm(_) => "ronin-lstm",
            Architecture::RoninTcn(_) => "ronin-tcn",
            Architecture::Ionet(_) => "ionet",
        }
    }

    /// The same network with its dropout at `p`; `None` for those without dropout.
    pub fn with_dropout(&self, p: f64) -> Option<Architecture> {
        match self {
            Architecture::RoninResnet(c) => {
                Some(Architecture::RoninResnet(c.clone().with_dropout(p)))
            }
            Architecture::Res2netCbam(c) => {
                Some(Architecture::Res2netCbam(c.clone().with_dropout(p)))
            }
            Architecture::RoninTcn(c) => Some(Architecture::RoninTcn(c.clone().with_dropout(p))),
            Architecture::RoninLstm(_) | Architecture::Ionet(_) => None,
        }
    }

    /// Input channels a sample: [`Inputs::channels`] of the inputs the weights take.
    pub fn channels_in(&self) -> usize {
        match self {
            Architecture::RoninResnet(c) => c.channels_in,
            Architecture::Res2netCbam(c) => c.channels_in,
            Architecture::RoninLstm(c) => c.channels_in,
            Architecture::RoninTcn(c) => c.channels_in,
            Architecture::Ionet(c) => c.channels_in,
        }
    }

    /// The same network taking `channels` input channels.
    pub fn with_channels_in(&self, channels: usize) -> Architecture {
        match self {
            Architecture::RoninResnet(c) => {
                Architecture::RoninResnet(c.clone().with_channels_in(channels))
            }
            Architecture::Res2netCbam(c) => {
                Architecture::Res2netCbam(c.clone().with_channels_in(channels))
            }
            Architecture::RoninLstm(c) => {
                Architecture::RoninLstm(c.clone().with_channels_in(channels))
            }
            Architecture::RoninTcn(c) => {
                Architecture::RoninTcn(c.clone().with_channels_in(channels))
            }
            Architecture::Ionet(c) => Architecture::Ionet(c.clone().with_channels_in(channels)),
        }
    }

    /// Whether weights of `other` load into this network: dropout holds no tensor, so a
    /// fine-tune may change it.
    fn same_tensors(&self, other: &Architecture) -> bool {
        let bare = |a: &Architecture| a.with_dropout(0.0).unwrap_or_else(|| a.clone());
        bare(self) == bare(other)
    }

    /// Each network by its name, at its default configuration.
    pub fn defaults() -> [Architecture; 5] {
        [
            Architecture::RoninResnet(RoninResNetConfig::new()),
            Architecture::Res2netCbam(Res2NetCbamConfig::new()),
            Architecture::RoninLstm(RoninLstmConfig::new()),
            Architecture::RoninTcn(RoninTcnConfig::new()),
            Architecture::Ionet(IoNetConfig::new()),
        ]
    }

    pub fn init(&self, device: &Device) -> VelocityNet {
        match self {
            Architecture::RoninResnet(c) => VelocityNet::RoninResNet(c.init(device)),
            Architecture::Res2netCbam(c) => VelocityNet::Res2NetCbam(c.init(device)),
            Architecture::RoninLstm(c) => VelocityNet::RoninLstm(c.init(device)),
            Architecture::RoninTcn(c) => VelocityNet::RoninTcn(c.init(device)),
            Architecture::Ionet(c) => VelocityNet::IoNet(c.init(device)),
        }
    }
}

/// A network by name, at its default configuration.
impl std::str::FromStr for Architecture {
    type Err = String;

    fn from_str(name: &str) -> Result<Self, String> {
        Architecture::defaults()
            .into_iter()
            .find(|a| a.name() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = Architecture::defaults().iter().map(|a| a.name()).collect();
                format!("{name}: use {}", names.join(", "))
            })
    }
}

pub use inertial_odometry_core::velocity::VelocityError;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WeightsInfo {
    pub architecture: Architecture,
    /// Free-form record of the training run (epochs, time, machine, validation figures).
    #[serde(default)]
    pub training: serde_json::Value,
    #[serde(default)]
    pub velocity_error: Option<VelocityError>,
    /// Trained on windows turned onto their canonical heading (`train --canonical-yaw`): run
    /// so, in one pass, never through the yaw ensemble.
    #[serde(default)]
    pub canonical_yaw: bool,
    /// What the network reads of each sample (weights from before it read the IMU alone).
    #[serde(default)]
    pub inputs: Inputs,
}

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{0}: weights file not found (train one with `inertial_odometry train`)")]
    Missing(PathBuf),
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: the weights are for {found}, not {expected}")]
    WrongNetwork {
        path: PathBuf,
        found: String,
        expected: String,
    },
}

/// `NAME.bpk` -> `NAME.json`.
pub fn info_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// Casts every float parameter (f16 storage; f16 rounding in the engine's tests).
pub(crate) struct Cast(pub(crate) DType);

impl ModuleMapper for Cast {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.map(|t| t.cast(self.0))
    }
}

/// Makes every parameter a gradient-tracked leaf again (running statistics stay buffers).
struct Trainable;

impl ModuleMapper for Trainable {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.set_require_grad(true)
    }
}

fn invalid(path: &Path, message: impl ToString) -> WeightsError {
    WeightsError::Invalid {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

pub fn save(net: &VelocityNet, info: &WeightsInfo, path: &Path) -> Result<(), WeightsError> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| invalid(dir, e))?;
    }
    net.clone()
        .valid()
        .map(&mut Cast(DType::F16))
        .save_file(path)
        .map_err(|e| invalid(path, e))?;
    let json = serde_json::to_string_pretty(info).map_err(|e| invalid(path, e))?;
    std::fs::write(info_path(path), json).map_err(|e| invalid(&info_path(path), e))
}

pub fn load_info(path: &Path) -> Result<WeightsInfo, WeightsError> {
    let info = info_path(path);
    if !path.is_file() {
        return Err(WeightsError::Missing(path.to_path_buf()));
    }
    let text = std::fs::read_to_string(&info).map_err(|e| invalid(&info, e))?;
    serde_json::from_str(&text).map_err(|e| invalid(&info, e))
}

/// The record of weights for the `expected` network (by name).
fn info_of(path: &Path, expected: &str) -> Result<WeightsInfo, WeightsError> {
    let info = load_info(path)?;
    let channels = info.architecture.channels_in();
    if channels != info.inputs.channels() {
        return Err(invalid(
            path,
            format!(
                "the network takes {channels} input channels, but its inputs ({}) are {}",
                info.inputs,
                info.inputs.channels()
            ),
        ));
    }
    if info.architecture.name() != expected {
        return Err(WeightsError::WrongNetwork {
            path: path.to_path_buf(),
            found: info.architecture.name().into(),
            expected: expected.into(),
        });
    }
    Ok(info)
}

/// Loads weights for the `expected` network (by name) onto `device`, in f32.
pub fn load(
    path: &Path,
    expected: &str,
    device: &Device,
) -> Result<(VelocityNet, WeightsInfo), WeightsError> {
    let info = info_of(path, expected)?;
    let net = build(path, &info.architecture, device)?;
    Ok((net, info))
}

/// `architecture` with the tensors of `path`, in f32.
fn build(
    path: &Path,
    architecture: &Architecture,
    device: &Device,
) -> Result<VelocityNet, WeightsError> {
    // Loaded as stored (f16), then cast: `DTypePolicy::CastToModule` reads each parameter's
    // dtype by materialising it, so the network was first initialised at random, 40 % of a
    // paper-net replay's start-up.
    let record = ModuleRecord::load(path)
        .map_err(|e| invalid(path, e))?
        .with_dtype_policy(DTypePolicy::FromRecord);
    let net = architecture
        .init(device)
        .try_load_record(record)
        .map_err(|e| invalid(path, format!("does not match its architecture: {e}")))?;
    Ok(net.map(&mut Cast(DType::F32)))
}

/// Loads weights of `architecture` (its dropout may differ) for training on from them
/// (fine-tuning): loaded and cast on the inference device, moved to `device` (before autodiff: a
/// move on the autodiff device would be a tracked operation, the parameters no longer leaves),
/// then tracked. Weights of fewer input channels are widened with zero weights for the rest
/// ([`VelocityNet::widen_inputs`]): the fine-tune starts from exactly their function.
pub fn load_trainable(
    path: &Path,
    architecture: &Architecture,
    device: &Device,
) -> Result<VelocityNet, WeightsError> {
    let info = info_of(path, architecture.name())?;
    let (stored, wanted) = (info.architecture.channels_in(), architecture.channels_in());
    if stored > wanted {
        return Err(invalid(
            path,
            format!("the weights take {stored} input channels, more than the {wanted} asked for"),
        ));
    }
    if !info
        .architecture
        .with_channels_in(wanted)
        .same_tensors(architecture)
    {
        return Err(invalid(
            path,
            format!(
                "a {} of another configuration than the one asked for",
                architecture.name()
            ),
        ));
    }
    // Built as this run's architecture: its dropout, where it differs from the file's.
    let net = build(
        path,
        &architecture.with_channels_in(stored),
        &super::inference_device(),
    )?;
    let net = if stored < wanted {
        net.widen_inputs(wanted).map_err(|e| invalid(path, e))?
    } else {
        net
    };
    let net = if *device == super::inference_device() {
        net
    } else {
        net.to_device(device)
    };
    Ok(net.train().map(&mut Trainable))
}

/// The first 12 hex digits of a file's SHA-256, as docs/experiments.md names weights: a path
/// alone stops naming the parent once a blend replaces it.
fn sha256_prefix(path: &Path) -> Result<String, WeightsError> {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path).map_err(|e| invalid(path, e))?;
    let digest = Sha256::digest(&bytes);
    Ok(digest.iter().take(6).map(|b| format!("{b:02x}")).collect())
}

/// Every float tensor of a network, running statistics included, flattened in visiting order.
struct Flatten(Vec<Tensor<1>>);

impl ModuleVisitor for Flatten {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.val().reshape([-1]));
    }
}

/// Moves each tensor the share `t` of the way toward the same tensor of another network.
struct Blend {
    toward: std::vec::IntoIter<Tensor<1>>,
    t: f32,
    mismatched: usize,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let t = self.t;
        match self.toward.next() {
            Some(b) if b.shape().num_elements() == param.shape().num_elements() => param.map(|a| {
                let shape = a.shape();
                a * (1.0 - t) + b.reshape(shape) * t
            }),
            _ => {
                self.mismatched += 1;
                param
            }
        }
    }
}

/// `(1 - t) a + t b`, tensor by tensor, for two weights files of one architecture: a fine-tune
/// blended back toward the weights it started from keeps more of what they did well (WiSE-FT,
/// Wortsman et al., CVPR 2022). Batch-norm running statistics are blended the same way.
pub fn interpolate(
    a: (&Path, &str),
    b: &Path,
    t: f64,
) -> Result<(VelocityNet, WeightsInfo), WeightsError> {
    let (a_path, expected) = a;
    let device = super::inference_device();
    let (net_a, info_a) = load(a_path, expected, &device)?;
    let (net_b, info_b) = load(b, expected, &device)?;
    if !info_a.architecture.same_tensors(&info_b.architecture) {
        return Err(invalid(
            b,
            format!(
                "a {expected} of another configuration than {}",
                a_path.display()
            ),
        ));
    }
    if info_a.inputs != info_b.inputs {
        return Err(invalid(
            b,
            format!(
                "takes the inputs {}, unlike {} ({})",
                info_b.inputs,
                a_path.display(),
                info_a.inputs
            ),
        ));
    }
    if info_a.canonical_yaw != info_b.canonical_yaw {
        return Err(invalid(
            b,
            format!(
                "trained {} canonical headings, unlike {}",
                if info_b.canonical_yaw {
                    "on"
                } else {
                    "without"
                },
                a_path.display()
            ),
        ));
    }
    let mut flat = Flatten(Vec::new());
    net_b.visit(&mut flat);
    let count = flat.0.len();
    let mut blend = Blend {
        toward: flat.0.into_iter(),
        t: t as f32,
        mismatched: 0,
    };
    let net = net_a.map(&mut blend);
    if blend.mismatched > 0 || blend.toward.next().is_some() {
        return Err(invalid(
            b,
            format!(
                "its {count} tensors do not pair with those of {}",
                a_path.display()
            ),
        ));
    }
    let info = WeightsInfo {
        architecture: info_a.architecture,
        canonical_yaw: info_a.canonical_yaw,
        inputs: info_a.inputs,
        training: serde_json::json!({
            "interpolated": {
                "from": a_path,
                "from_sha256": sha256_prefix(a_path)?,
                "toward": b,
                "toward_sha256": sha256_prefix(b)?,
                "t": t,
            },
            "from": info_a.training,
            "toward": info_b.training,
        }),
        velocity_error: None,
    };
    Ok((net, info))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RoninTcnConfig;

    /// `train --network NAME` takes every network by the name its weights record.
    #[test]
    fn architectures_parse_by_name() {
        for a in Architecture::defaults() {
            assert_eq!(a.name().parse::<Architecture>(), Ok(a.clone()));
        }
        let e = "resnet".parse::<Architecture>().unwrap_err();
        assert!(e.contains("ronin-resnet") && e.contains("ionet"), "{e}");
    }

    fn saved(dir: &Path, name: &str, config: &RoninTcnConfig, seed: u64) -> PathBuf {
        let device = crate::inference_device();
        device.seed(seed);
        let architecture = Architecture::RoninTcn(config.clone());
        let net = architecture.init(&device);
        let info = WeightsInfo {
            architecture,
            training: serde_json::json!({ "seed": seed }),
            velocity_error: None,
            canonical_yaw: false,
            inputs: Inputs::Imu,
        };
        let path = dir.join(name);
        save(&net, &info, &path).unwrap();
        path
    }

    fn flat(net: &VelocityNet) -> Vec<f32> {
        let mut f = Flatten(Vec::new());
        net.visit(&mut f);
        f.0.into_iter()
            .flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap())
            .collect()
    }

    /// Each stored (f16) tensor moves the asked share of the way; t = 0 and 1 give back the ends;
    /// weights of another configuration or input convention are refused, of another dropout
    /// not.
    #[test]
    fn interpolation_moves_every_tensor_the_asked_share() {
        let dir = tempfile::tempdir().unwrap();
        let config = RoninTcnConfig::new().with_channels(vec![4, 3]);
        let a = saved(dir.path(), "a.bpk", &config, 1);
        let b = saved(dir.path(), "b.bpk", &config, 2);
        let device = crate::inference_device();
        let (fa, fb) = (
            flat(&load(&a, "ronin-tcn", &device).unwrap().0),
            flat(&load(&b, "ronin-tcn", &device).unwrap().0),
        );
        for t in [0.0f32, 0.25, 1.0] {
            let recorded = f64::from(t);
            let (net, info) = interpolate((&a, "ronin-tcn"), &b, recorded).unwrap();
            assert_eq!(
                info.training["interpolated"]["t"],
                serde_json::json!(recorded)
            );
            for ((m, x), y) in flat(&net).iter().zip(&fa).zip(&fb) {
                let want = (1.0 - t) * x + t * y;
                assert!(
                    (m - want).abs() <= 1e-6 * (1.0 + want.abs()),
                    "{m} vs {want} at t {t}"
                );
            }
        }
        let other = saved(
            dir.path(),
            "c.bpk",
            &config.clone().with_channels(vec![5, 3]),
            3,
        );
        let err = interpolate((&a, "ronin-tcn"), &other, 0.5)
            .unwrap_err()
            .to_string();
        assert!(err.contains("another configuration"), "{err}");
        // Dropout holds no tensor: weights fine-tuned with another blend and train on.
        let undropped = saved(dir.path(), "d.bpk", &config.clone().with_dropout(0.0), 4);
        assert!(interpolate((&a, "ronin-tcn"), &undropped, 0.5).is_ok());
        let device = crate::inference_device();
        let architecture = Architecture::RoninTcn(config.clone().with_dropout(0.0));
        assert!(load_trainable(&a, &architecture, &device).is_ok());
        let err = load_trainable(
            &a,
            &Architecture::RoninTcn(config.clone().with_channels(vec![5, 3])),
            &device,
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("another configuration"), "{err}");
        assert!(
            Architecture::RoninLstm(crate::RoninLstmConfig::new())
                .with_dropout(0.0)
                .is_none()
        );
        let mut info = load_info(&b).unwrap();
        info.canonical_yaw = true;
        std::fs::write(info_path(&b), serde_json::to_string(&info).unwrap()).unwrap();
        let err = interpolate((&a, "ronin-tcn"), &b, 0.5)
            .unwrap_err()
            .to_string();
        assert!(err.contains("trained on canonical headings"), "{err}");
    }
}
