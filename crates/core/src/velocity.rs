//! The velocity source: what turns one window of aligned IMU into one horizontal velocity.
//!
//! PDR, the stand-still floor and the networks (the `nets` crate) all sit behind [`VelocitySource`], so the
//! pipeline, the node and the evaluation treat them alike.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::resample::Window;

pub use crate::uncertainty::VelocityError;

/// The sources without weights have their error measured by `eval --velocity-error`, into this
/// file (see its `command`); a network's is in its weights' `.json`.
const MEASURED: &str = include_str!("../../../models/velocity-error.json");

/// The measured growth of the yaw error variance of the messages' orientation (the game rotation
/// vector), rad^2/s: the same whatever the velocity source.
pub fn measured_yaw_drift() -> Option<f64> {
    table()["orientation"]["yaw_drift"].as_f64()
}

fn table() -> &'static serde_json::Value {
    static TABLE: std::sync::LazyLock<serde_json::Value> =
        std::sync::LazyLock::new(|| serde_json::from_str(MEASURED).unwrap_or_default());
    &TABLE
}

/// The measured error of `method` in [`MEASURED`]. The file is part of the build, so a missing
/// entry is a build mistake that the tests catch, not a user's. A network's twist error comes
/// with its weights; what this file adds for it is the drift, which belongs
/// to the method and the pipeline more than to one set of weights.
pub fn measured(method: Method) -> Option<VelocityError> {
    serde_json::from_value::<VelocityError>(table()["methods"][method.name()].clone()).ok()
}

pub trait VelocitySource: Send {
    /// Mean horizontal world-frame velocity (m/s) over the window. Windows arrive in time order.
    fn velocity(&mut self, window: &Window<'_>) -> Vector2<f64>;

    /// Velocities of consecutive windows, appended to `out` in order. Networks override this to
    /// run one batch; the default takes the windows one by one.
    fn velocities(&mut self, windows: &[Window<'_>], out: &mut Vec<Vector2<f64>>) {
        for w in windows {
            out.push(self.velocity(w));
        }
    }

    /// Consecutive windows whose velocities make one estimate: the pipeline averages the last
    /// `span` of them and stamps the mean at their joint span's centre (a network's cycled yaw
    /// ensemble, `nets::source::YawMode`).
    fn span(&self) -> usize {
        1
    }

    /// The stream restarted after a hole: forget anything carried between windows.
    fn reset(&mut self) {}

    /// Another handle on this source for another stream, when it carries nothing between windows
    /// but what the windows themselves carry ([`Window::index`]): one call of it may then run
    /// several streams' windows together ([`Pipeline::finish_pooled`], a crowd node's batch).
    /// `None` for a source with state of its own (PDR's step detector).
    ///
    /// [`Pipeline::finish_pooled`]: crate::pipeline::Pipeline::finish_pooled
    fn share(&self) -> Option<Box<dyn VelocitySource>> {
        None
    }

    /// This source's error measured on validation bags: what the odometry's covariance is made
    /// from. `None` when never measured.
    fn measured_error(&self) -> Option<VelocityError> {
        None
    }
}

/// Standing still: the floor every method must beat (the mocap room caps ATE/RTE, not this).
#[derive(Debug, Default, Clone)]
pub struct Zero;

impl VelocitySource for Zero {
    fn velocity(&mut self, _window: &Window<'_>) -> Vector2<f64> {
        Vector2::zeros()
    }

    fn share(&self) -> Option<Box<dyn VelocitySource>> {
        Some(Box::new(Zero))
    }

    fn measured_error(&self) -> Option<VelocityError> {
        measured(Method::Zero)
    }
}

/// The methods a user can name on the command line or in the parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Method {
    Zero,
    Pdr,
    /// RoNIN's ResNet18-1D, the paper's strongest baseline.
    RoninResnet,
    /// The paper's network: Res2Net bottlenecks and CBAM on a 1-D ResNet50.
    Res2netCbam,
    /// RoNIN's bilinear-input 3-layer LSTM.
    RoninLstm,
    /// RoNIN's temporal convolutional network.
    RoninTcn,
    /// IONet's bidirectional LSTM regressing speed and heading.
    Ionet,
}

impl Method {
    pub const ALL: [Method; 7] = [
        Method::Zero,
        Method::Pdr,
        Method::RoninResnet,
        Method::Res2netCbam,
        Method::RoninLstm,
        Method::RoninTcn,
        Method::Ionet,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::Zero => "zero",
            Method::Pdr => "pdr",
            Method::RoninResnet => "ronin-resnet",
            Method::Res2netCbam => "res2net-cbam",
            Method::RoninLstm => "ronin-lstm",
            Method::RoninTcn => "ronin-tcn",
            Method::Ionet => "ionet",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unknown method `{0}` (known: {known})", known = Method::ALL.map(Method::name).join(", "))]
pub struct UnknownMethod(pub String);

impl TryFrom<String> for Method {
    type Error = UnknownMethod;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<Method> for &'static str {
    fn from(m: Method) -> Self {
        m.name()
    }
}

impl FromStr for Method {
    type Err = UnknownMethod;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s.trim())
            .ok_or_else(|| UnknownMethod(s.to_string()))
    }
}

/// A method as a command line names it: `METHOD`, or `METHOD@WEIGHTS` for a network run with
/// another weights file than the parameters name, so that weights of one network compare side by
/// side (the CBAM placement ablation). Displays as written: the label of its results.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct MethodSpec {
    pub method: Method,
    pub weights: Option<PathBuf>,
}

impl From<Method> for MethodSpec {
    fn from(method: Method) -> Self {
        MethodSpec {
            method,
            weights: None,
        }
    }
}

impl fmt::Display for MethodSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.weights {
            Some(w) => write!(f, "{}@{}", self.method, w.display()),
            None => f.write_str(self.method.name()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MethodSpecError {
    #[error(transparent)]
    Unknown(#[from] UnknownMethod),
    #[error("`{0}`: only a network takes @WEIGHTS")]
    NotANetwork(String),
    #[error("`{0}`: no weights file after @")]
    NoWeights(String),
}

impl FromStr for MethodSpec {
    type Err = MethodSpecError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        let Some((name, weights)) = s.split_once('@') else {
            return Ok(s.parse::<Method>()?.into());
        };
        let method: Method = name.parse()?;
        if matches!(method, Method::Zero | Method::Pdr) {
            return Err(MethodSpecError::NotANetwork(s.into()));
        }
        if weights.trim().is_empty() {
            return Err(MethodSpecError::NoWeights(s.into()));
        }
        Ok(MethodSpec {
            method,
            weights: Some(weights.trim().into()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_method_has_its_drift_measured() {
        for method in Method::ALL {
            let e = measured(method).unwrap_or_else(|| panic!("{method}: no entry"));
            let d = e.drift.unwrap_or_else(|| panic!("{method}: no drift"));
            assert!(
                e.rmse > 0.0 && d.rate > 0.0 && d.speed >= 0.0,
                "{method}: {e:?}"
            );
        }
        assert!(measured_yaw_drift().is_some_and(|q| q > 0.0 && q < 0.01));
    }

    #[test]
    fn method_specs_name_a_method_and_maybe_its_weights() {
        let plain: MethodSpec = "pdr".parse().unwrap();
        assert_eq!(plain, Method::Pdr.into());
        let p1: MethodSpec = "res2net-cbam@runs/p1/res2net-cbam.bpk".parse().unwrap();
        assert_eq!(p1.method, Method::Res2netCbam);
        assert_eq!(
            p1.weights.as_deref(),
            Some(std::path::Path::new("runs/p1/res2net-cbam.bpk"))
        );
        assert_eq!(p1.to_string(), "res2net-cbam@runs/p1/res2net-cbam.bpk");
        for (bad, says) in [
            ("pdr@x.bpk", "only a network"),
            ("ronin-resnet@", "no weights file"),
            ("resnet@x.bpk", "unknown method"),
        ] {
            let err = bad.parse::<MethodSpec>().unwrap_err().to_string();
            assert!(err.contains(says), "{bad}: {err}");
        }
    }

    #[test]
    fn method_names_round_trip() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>().unwrap(), m);
        }
        let err = "lstm".parse::<Method>().unwrap_err();
        assert!(err.to_string().contains("known: zero, pdr, ronin-resnet"));
    }
}
