//! Weights files: burnpack tensors (`NAME.bpk`, stored as f16 to stay small) beside a JSON
//! description (`NAME.json`) of the architecture, how it was trained and its measured error.

use std::path::{Path, PathBuf};

use burn::module::{ModuleMapper, Param};
use burn::prelude::*;
use burn::store::{DTypePolicy, ModuleRecord};
use burn::tensor::DType;
use serde::{Deserialize, Serialize};

use super::{Res2NetCbamConfig, RoninResNetConfig, VelocityNet};

/// The architecture a weights file was trained for.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "network", content = "config", rename_all = "kebab-case")]
pub enum Architecture {
    RoninResnet(RoninResNetConfig),
    Res2netCbam(Res2NetCbamConfig),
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
        }
    }

    pub fn init(&self, device: &Device) -> VelocityNet {
        match self {
            Architecture::RoninResnet(c) => VelocityNet::RoninResNet(c.init(device)),
            Architecture::Res2netCbam(c) => VelocityNet::Res2NetCbam(c.init(device)),
        }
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

/// Loads weights for the `expected` network (by name) onto `device`, in f32.
pub fn load(
    path: &Path,
    expected: &str,
    device: &Device,
) -> Result<(VelocityNet, WeightsInfo), WeightsError> {
    let info = load_info(path)?;
    if info.architecture.name() != expected {
        return Err(WeightsError::WrongNetwork {
            path: path.to_path_buf(),
            found: info.architecture.name().into(),
            expected: expected.into(),
        });
    }
    // Loaded as stored (f16), then cast: `DTypePolicy::CastToModule` reads each parameter's
    // dtype by materialising it, so the network was first initialised at random, 40 % of a
    // paper-net replay's start-up.
    let record = ModuleRecord::load(path)
        .map_err(|e| invalid(path, e))?
        .with_dtype_policy(DTypePolicy::FromRecord);
    let net = info
        .architecture
        .init(device)
        .try_load_record(record)
        .map_err(|e| invalid(path, format!("does not match its architecture: {e}")))?;
    Ok((net.map(&mut Cast(DType::F32)), info))
}

/// Loads weights of exactly `architecture` for training on from them (fine-tuning): loaded and
/// cast on the inference device, then moved to the training device with every parameter tracked.
pub fn load_trainable(
    path: &Path,
    architecture: &Architecture,
) -> Result<VelocityNet, WeightsError> {
    let (net, info) = load(path, architecture.name(), &super::inference_device())?;
    if info.architecture != *architecture {
        return Err(invalid(
            path,
            format!(
                "a {} of another configuration than the one asked for",
                architecture.name()
            ),
        ));
    }
    Ok(net.train().map(&mut Trainable))
}
