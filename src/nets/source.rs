//! A network as a velocity source: one window in, one velocity out, on the inference device.

use std::path::Path;

use burn::prelude::*;
use nalgebra::Vector2;

use super::weights::{self, WeightsError, WeightsInfo};
use super::{VelocityNet, inference_device};
use crate::resample::Window;
use crate::velocity::VelocitySource;

pub struct NetworkSource {
    net: VelocityNet,
    info: WeightsInfo,
    device: Device,
    input: Vec<f32>,
}

impl NetworkSource {
    /// Loads `path` (which must hold the `expected` network) and folds it for inference.
    pub fn load(path: &Path, expected: &str) -> Result<Self, WeightsError> {
        let device = inference_device();
        let (net, info) = weights::load(path, expected, &device)?;
        Ok(NetworkSource {
            net: net.fold(),
            info,
            device,
            input: Vec::new(),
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
        self.input.clear();
        for w in windows {
            for ch in 0..6 {
                self.input
                    .extend(w.samples.iter().map(|s| s.channels()[ch] as f32));
            }
        }
        let x = Tensor::<3>::from_data(
            TensorData::new(self.input.clone(), [windows.len(), 6, n]),
            &self.device,
        );
        let v = self.net.forward(x).into_data().try_to_vec::<f32>();
        // The head is Linear(.., 2) in f32: anything else is a programming error.
        let v = v.expect("network output is f32");
        out.extend(v.chunks(2).map(|p| Vector2::new(p[0] as f64, p[1] as f64)));
    }

    fn measured_rmse(&self) -> Option<f64> {
        self.info.velocity_error.map(|e| e.rmse)
    }
}
