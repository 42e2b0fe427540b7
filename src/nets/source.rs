//! A network as a velocity source: windows in, velocities out, through the inference engine.

use std::path::Path;

use nalgebra::Vector2;

use super::engine::{Act, FastNet};
use super::inference_device;
use super::sgemm::Precision;
use super::weights::{self, WeightsError, WeightsInfo};
use crate::resample::Window;
use crate::velocity::VelocitySource;

pub struct NetworkSource {
    net: FastNet,
    info: WeightsInfo,
}

impl NetworkSource {
    /// Loads `path` (which must hold the `expected` network), folds it and compiles it for the
    /// engine to multiply in `precision`.
    pub fn load(path: &Path, expected: &str, precision: Precision) -> Result<Self, WeightsError> {
        let (net, info) = weights::load(path, expected, &inference_device())?;
        Ok(NetworkSource {
            net: FastNet::new(&net.fold(), precision),
            info,
        })
    }

    pub fn info(&self) -> &WeightsInfo {
        &self.info
    }
}

impl VelocitySource for NetworkSource {
    fn velocity(&mut self, window: &Window<'_>) -> Vector2<f64> {
        let mut out = Vec::with_capacity(1);
        self.velocities(std::slice::from_ref(window), &mut out);
        out[0]
    }

    fn velocities(&mut self, windows: &[Window<'_>], out: &mut Vec<Vector2<f64>>) {
        let Some(n) = windows.first().map(|w| w.samples.len()) else {
            return;
        };
        let mut x = Act::zeros(6, windows.len(), n);
        let mut one = Vec::with_capacity(6 * n);
        for (w, window) in windows.iter().enumerate() {
            one.clear();
            for ch in 0..6 {
                one.extend(window.samples.iter().map(|s| s.channels()[ch] as f32));
            }
            x.set_window(w, &one);
        }
        out.extend(self.net.velocities(&x));
    }

    fn measured_rmse(&self) -> Option<f64> {
        self.info.velocity_error.map(|e| e.rmse)
    }
}
