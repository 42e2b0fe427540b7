//! The velocity networks (burn modules built from configs), the engine and velocity source that
//! run them on windows, and their training.

#![deny(unsafe_code)]

pub mod blocks;
pub mod canonical;
pub mod cbam;
pub mod dataset;
pub mod engine;
pub mod inputs;
pub mod ionet;
pub mod lstm;
pub mod res2net;
pub mod resnet;
pub mod source;
pub mod tcn;
pub mod train;
pub mod weights;

use burn::prelude::*;
pub use inertial_odometry_kernel::{limit, sgemm};

pub use ionet::{IoNet, IoNetConfig};
pub use lstm::{RoninLstm, RoninLstmConfig};
pub use res2net::{CbamPlacement, Res2NetCbam, Res2NetCbamConfig};
pub use resnet::{RoninResNet, RoninResNetConfig};
pub use tcn::{RoninTcn, RoninTcnConfig};

/// The CPU device inference runs on: burn-flex (im2col + gemm), chosen by benchmark over
/// burn-ndarray (see docs/performance.md). The one place to change the backend.
pub fn inference_device() -> Device {
    Device::flex()
}

/// The device training runs on: the inference backend with autodiff.
pub fn training_device() -> Device {
    inference_device().autodiff()
}

/// Where training runs. Inference, validation included, always runs on the CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrainDevice {
    /// burn-flex with autodiff, [`training_device`].
    #[default]
    Cpu,
    /// The first NVIDIA GPU, through burn's CUDA backend (the `cuda` cargo feature).
    Cuda,
}

impl std::str::FromStr for TrainDevice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "cpu" => Ok(TrainDevice::Cpu),
            "cuda" => Ok(TrainDevice::Cuda),
            _ => Err(format!("{s}: use cpu or cuda")),
        }
    }
}

impl TrainDevice {
    /// The device the training steps run on, before autodiff wraps it.
    pub fn device(self) -> Result<Device, String> {
        match self {
            TrainDevice::Cpu => Ok(inference_device()),
            #[cfg(feature = "cuda")]
            TrainDevice::Cuda => Ok(Device::cuda(0)),
            #[cfg(not(feature = "cuda"))]
            TrainDevice::Cuda => Err(
                "--device cuda: this build has no CUDA backend (build with `--features cuda`)"
                    .into(),
            ),
        }
    }
}

/// Every network, so the pipeline, training and weights handle them alike. (One lives per
/// source, so the variants' size difference costs nothing worth a box.)
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum VelocityNet {
    RoninResNet(RoninResNet),
    Res2NetCbam(Res2NetCbam),
    RoninLstm(RoninLstm),
    RoninTcn(RoninTcn),
    IoNet(IoNet),
}

impl VelocityNet {
    /// `[batch, channels, window]` -> `[batch, 2]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        match self {
            VelocityNet::RoninResNet(m) => m.forward(x),
            VelocityNet::Res2NetCbam(m) => m.forward(x),
            VelocityNet::RoninLstm(m) => m.forward(x),
            VelocityNet::RoninTcn(m) => m.forward(x),
            VelocityNet::IoNet(m) => m.forward(x),
        }
    }

    /// What the network regresses, which its training loss compares: a velocity, or IONet's
    /// polar (speed, heading).
    pub fn regress(&self, x: Tensor<3>) -> Tensor<2> {
        match self {
            VelocityNet::IoNet(m) => m.polar(x),
            other => other.forward(x),
        }
    }

    /// [`VelocityNet::regress`]'s output as the velocity [`VelocityNet::forward`] gives.
    pub fn velocity(&self, regressed: Tensor<2>) -> Tensor<2> {
        match self {
            VelocityNet::IoNet(_) => ionet::velocity(regressed),
            _ => regressed,
        }
    }

    /// The same function of more input channels, which it ignores at first (zero weights): a
    /// fine-tune from it starts where these weights are. For the networks with a convolution
    /// stem.
    pub fn widen_inputs(self, channels: usize) -> Result<Self, String> {
        match self {
            VelocityNet::RoninResNet(mut m) => {
                m.stem = m.stem.widen_inputs(channels);
                Ok(VelocityNet::RoninResNet(m))
            }
            VelocityNet::Res2NetCbam(mut m) => {
                m.stem = m.stem.widen_inputs(channels);
                Ok(VelocityNet::Res2NetCbam(m))
            }
            VelocityNet::RoninLstm(_) | VelocityNet::RoninTcn(_) | VelocityNet::IoNet(_) => {
                Err("only ronin-resnet and res2net-cbam weights widen to more inputs".into())
            }
        }
    }

    /// The inference form: BatchNorm folded into the convolutions (dropout is a no-op off the
    /// training device; the sequence networks have no BatchNorm).
    pub fn fold(self) -> Self {
        match self {
            VelocityNet::RoninResNet(m) => VelocityNet::RoninResNet(m.fold()),
            VelocityNet::Res2NetCbam(m) => VelocityNet::Res2NetCbam(m.fold()),
            other @ (VelocityNet::RoninLstm(_)
            | VelocityNet::RoninTcn(_)
            | VelocityNet::IoNet(_)) => other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::blocks::trainable_params;
    use super::*;
    use burn::tensor::Distribution;

    /// Counted independently by a PyTorch build of the same layouts (see docs/networks.md).
    #[test]
    fn trainable_parameter_counts_match_the_pytorch_reference() {
        let device = training_device();
        let ronin = RoninResNetConfig::new().init(&device);
        assert_eq!(trainable_params(&ronin), 4_634_882);
        let paper = Res2NetCbamConfig::new().init(&device);
        assert_eq!(trainable_params(&paper), 20_570_578);
        let lstm = RoninLstmConfig::new().init(&device);
        assert_eq!(trainable_params(&lstm), 216_620);
        let tcn = RoninTcnConfig::new().init(&device);
        assert_eq!(trainable_params(&tcn), 540_488);
        let ionet = IoNetConfig::new().init(&device);
        assert_eq!(trainable_params(&ionet), 535_042);
    }

    #[test]
    fn outputs_two_velocities_per_window() {
        let device = inference_device();
        let x = Tensor::<3>::random([3, 6, 200], Distribution::Normal(0.0, 1.0), &device);
        let ronin = RoninResNetConfig::new().init(&device);
        assert_eq!(ronin.forward(x.clone()).dims(), [3, 2]);
        assert_eq!(
            RoninLstmConfig::new()
                .init(&device)
                .forward(x.clone())
                .dims(),
            [3, 2]
        );
        assert_eq!(
            RoninTcnConfig::new()
                .init(&device)
                .forward(x.clone())
                .dims(),
            [3, 2]
        );
        assert_eq!(
            IoNetConfig::new().init(&device).forward(x.clone()).dims(),
            [3, 2]
        );
        for placement in [
            CbamPlacement::P1,
            CbamPlacement::P2,
            CbamPlacement::P3,
            CbamPlacement::P4,
        ] {
            let paper = Res2NetCbamConfig::new()
                .with_cbam(placement)
                .with_layers([1, 1, 1, 1])
                .init(&device);
            assert_eq!(paper.forward(x.clone()).dims(), [3, 2], "{placement:?}");
        }
    }

    /// Folding BatchNorm into the convolutions leaves the function unchanged.
    #[test]
    fn folded_network_computes_the_same_velocities() {
        let device = training_device();
        device.seed(7);
        let net = VelocityNet::RoninResNet(RoninResNetConfig::new().init(&device));
        // Training-mode passes move the BatchNorm running statistics off their 0/1 start.
        for _ in 0..3 {
            let x = Tensor::<3>::random([8, 6, 200], Distribution::Normal(0.5, 2.0), &device);
            let _ = net.forward(x);
        }
        let net = net.valid();
        let x = Tensor::<3>::random(
            [4, 6, 200],
            Distribution::Normal(0.5, 2.0),
            &inference_device(),
        );
        let before = net.forward(x.clone());
        let after = net.fold().forward(x);
        before.into_data().assert_approx_eq::<f32>(
            &after.into_data(),
            burn::tensor::Tolerance::rel_abs(1e-4, 1e-5),
        );
    }
}
