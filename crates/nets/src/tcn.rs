//! RoNIN-TCN: the temporal convolutional network of RoNIN's public code (`TCNSeqNetwork`, from
//! locuslab's TCN): six residual blocks of two weight-normalised causal convolutions (kernel 3,
//! dilation 1, 2, ..., 32, channels 32-64-128-256-72-36, PReLU, dropout 0.2) and a 1 x 1 output
//! convolution to a velocity per sample.
//!
//! RoNIN trains it sequence to sequence on 400-sample windows against every sample's velocity.
//! Here the per-sample velocities of a 200-sample window are averaged: the mean velocity over
//! the window, which is what the other networks regress, so all train, run and score alike.
//!
//! The initialisation differs from RoNIN's code, on purpose. There, `weight.data.normal_(0,
//! 0.01)` on a weight-normalised convolution has no effect (the weight is recomputed from `g`
//! and `v`), and the 1 x 1 residual projections of every block, all of which change width, start
//! N(0, 0.01): the signal shrinks ~6x a block and the output's spread at init is ~1e-7, and
//! trained here on the shipped recipe it never left zero's error. So `g` starts at sqrt 2 (He's
//! scale for the PReLU that follows) and the projections at PyTorch's default, which keeps the
//! blocks' spread level; the output convolution keeps RoNIN's N(0, 0.01).
//!
//! The input differs too: the forward subtracts gravity from the vertical specific force. The
//! TCN has no normalisation (RoNIN-ResNet's batch norm absorbs the 9.8 m/s^2): with it left in,
//! a 300-step fit of 16 windows ended at a loss of 0.14-0.22, without it at 0.011
//! (docs/experiments.md, 2026-12-18).

use burn::module::Param;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{Dropout, DropoutConfig, Initializer, PRelu, PReluConfig};
use burn::prelude::*;
use inertial_odometry_core::imu::GRAVITY;

#[derive(Config, Debug)]
pub struct RoninTcnConfig {
    #[config(default = 6)]
    pub channels_in: usize,
    #[config(default = 2)]
    pub outputs: usize,
    #[config(default = 3)]
    pub kernel: usize,
    #[config(default = "vec![32, 64, 128, 256, 72, 36]")]
    pub channels: Vec<usize>,
    #[config(default = 0.2)]
    pub dropout: f64,
}

/// A causal, dilated convolution with weight normalisation (`weight = g v / |v|` per output
/// channel, as `torch.nn.utils.weight_norm`): the left-padded convolution PyTorch's TCN gets by
/// padding both sides and chomping the right.
#[derive(Module, Debug)]
pub struct CausalConv {
    pub(super) v: Param<Tensor<3>>,
    pub(super) g: Param<Tensor<1>>,
    pub(super) bias: Param<Tensor<1>>,
    dilation: usize,
}

impl CausalConv {
    fn new(c_in: usize, c_out: usize, kernel: usize, dilation: usize, device: &Device) -> Self {
        let fan_in = (c_in * kernel) as f64;
        // The direction as PyTorch's Conv1d default; the norm He's (see the module's doc).
        let v = Initializer::KaimingUniform {
            gain: 1.0 / 3f64.sqrt(),
            fan_out_only: false,
        }
        .init_with([c_out, c_in, kernel], Some(c_in * kernel), None, device);
        let g = Initializer::Constant { value: 2f64.sqrt() }.init([c_out], device);
        let bound = 1.0 / fan_in.sqrt();
        let bias = Initializer::Uniform {
            min: -bound,
            max: bound,
        }
        .init([c_out], device);
        CausalConv {
            v,
            g,
            bias,
            dilation,
        }
    }

    /// The normalised weight.
    pub fn weight(&self) -> Tensor<3> {
        let v = self.v.val();
        let [c_out, _, _] = v.dims();
        let scale = self.g.val() / norms(&v);
        v * scale.reshape([c_out, 1, 1])
    }

    /// `[batch, c_in, t]` -> `[batch, c_out, t]`: output `t` sees inputs `t - (k-1) d ..= t`.
    /// One matrix product over the whole batch, as `blocks::conv1d_gemm`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let w = self.weight();
        let [c_out, c_in, k] = w.dims();
        let [batch, _, t] = x.dims();
        let pad = (k - 1) * self.dilation;
        let x = if pad > 0 {
            let zeros = Tensor::<3>::zeros([batch, c_in, pad], &x.device());
            Tensor::cat(vec![zeros, x], 2)
        } else {
            x
        };
        let taps: Vec<Tensor<3>> = (0..k)
            .map(|j| {
                let from = j * self.dilation;
                x.clone().slice([0..batch, 0..c_in, from..from + t])
            })
            .collect();
        // [batch, c_in, k, t] -> [c_in, k, batch, t]: rows in the weight's (c_in, k) order.
        let cols = Tensor::stack::<4>(taps, 2)
            .permute([1, 2, 0, 3])
            .reshape([c_in * k, batch * t]);
        let y = w.reshape([c_out, c_in * k]).matmul(cols) + self.bias.val().reshape([c_out, 1]);
        y.reshape([c_out, batch, t]).swap_dims(0, 1)
    }
}

/// The L2 norm of each output channel's weights, `[c_out]`.
fn norms(v: &Tensor<3>) -> Tensor<1> {
    let [c_out, _, _] = v.dims();
    v.clone()
        .powi_scalar(2)
        .reshape([c_out as i32, -1])
        .sum_dim(1)
        .sqrt()
        .reshape([c_out])
}

/// Two causal convolutions with PReLU and dropout, plus the (1 x 1 projected) input.
#[derive(Module, Debug)]
pub struct TemporalBlock {
    pub(super) conv1: CausalConv,
    pub(super) conv2: CausalConv,
    pub(super) downsample: Option<Conv1d>,
    act1: PRelu,
    act2: PRelu,
    act: PRelu,
    dropout: Dropout,
}

impl TemporalBlock {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let y = self
            .dropout
            .forward(self.act1.forward(self.conv1.forward(x.clone())));
        let y = self
            .dropout
            .forward(self.act2.forward(self.conv2.forward(y)));
        let residual = match &self.downsample {
            Some(d) => d.forward(x),
            None => x,
        };
        self.act.forward(y + residual)
    }
}

#[derive(Module, Debug)]
pub struct RoninTcn {
    pub(super) blocks: Vec<TemporalBlock>,
    pub(super) output: Conv1d,
    dropout: Dropout,
}

impl RoninTcnConfig {
    pub fn init(&self, device: &Device) -> RoninTcn {
        let mut c_in = self.channels_in;
        let blocks = self
            .channels
            .iter()
            .enumerate()
            .map(|(i, &c_out)| {
                let block = TemporalBlock {
                    conv1: CausalConv::new(c_in, c_out, self.kernel, 1 << i, device),
                    conv2: CausalConv::new(c_out, c_out, self.kernel, 1 << i, device),
                    downsample: (c_in != c_out)
                        .then(|| Conv1dConfig::new(c_in, c_out, 1).init(device)),
                    act1: PReluConfig::new().init(device),
                    act2: PReluConfig::new().init(device),
                    act: PReluConfig::new().init(device),
                    dropout: DropoutConfig::new(self.dropout).init(),
                };
                c_in = c_out;
                block
            })
            .collect();
        RoninTcn {
            blocks,
            output: Conv1dConfig::new(c_in, self.outputs, 1)
                .with_initializer(Initializer::Normal {
                    mean: 0.0,
                    std: 0.01,
                })
                .init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
        }
    }

    /// Samples an output sees: 1 + 2 (k - 1) (2^layers - 1).
    pub fn receptive_field(&self) -> usize {
        1 + 2 * (self.kernel - 1) * ((1 << self.channels.len()) - 1)
    }
}

impl RoninTcn {
    /// `[batch, 6, window]` -> `[batch, 2]`: the mean of the per-sample velocities. The last
    /// channel, the world-frame vertical specific force, goes in less gravity.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let [batch, channels, t] = x.dims();
        let up = x.clone().narrow(1, channels - 1, 1).sub_scalar(GRAVITY);
        let mut x = x.slice_assign([0..batch, channels - 1..channels, 0..t], up);
        for block in &self.blocks {
            x = block.forward(x);
        }
        let y = self.output.forward(self.dropout.forward(x));
        y.mean_dim(2).squeeze_dim(2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tolerance};

    /// Against burn's own dilated convolution, padded on both sides and cut on the right as
    /// PyTorch's TCN does.
    #[test]
    fn causal_convolution_is_the_chomped_symmetric_one() {
        let device = crate::inference_device();
        device.seed(3);
        for (c_in, c_out, dilation) in [(6, 32, 1), (64, 128, 4), (72, 36, 32)] {
            let conv = CausalConv::new(c_in, c_out, 3, dilation, &device);
            let x = Tensor::<3>::random([2, c_in, 50], Distribution::Normal(0.0, 1.0), &device);
            let pad = 2 * dilation;
            let reference = burn::tensor::module::conv1d(
                x.clone(),
                conv.weight(),
                Some(conv.bias.val()),
                burn::tensor::ops::ConvOptions::new([1], [pad], [dilation], 1),
            )
            .slice([0..2, 0..c_out, 0..50]);
            conv.forward(x)
                .into_data()
                .assert_approx_eq::<f32>(&reference.into_data(), Tolerance::rel_abs(1e-4, 1e-5));
        }
    }

    /// An output does not depend on later inputs.
    #[test]
    fn outputs_depend_only_on_the_past() {
        let device = crate::inference_device();
        let net = RoninTcnConfig::new().init(&device);
        let x = Tensor::<3>::random([1, 6, 60], Distribution::Normal(0.0, 1.0), &device);
        let later = x.clone().slice_assign(
            [0..1, 0..6, 40..60],
            Tensor::random([1, 6, 20], Distribution::Normal(0.0, 1.0), &device),
        );
        let mut a = x;
        let mut b = later;
        for block in &net.blocks {
            a = block.forward(a);
            b = block.forward(b);
        }
        a.slice([0..1, 0..36, 0..40])
            .into_data()
            .assert_approx_eq::<f32>(
                &b.slice([0..1, 0..36, 0..40]).into_data(),
                Tolerance::rel_abs(1e-5, 1e-6),
            );
        assert_eq!(RoninTcnConfig::new().receptive_field(), 253);
    }

    /// At init, windows that differ still differ after the last block: with RoNIN's own init
    /// the spread of the window means across a batch fell ~10^4 times over the six blocks.
    #[test]
    fn the_input_reaches_the_last_block_at_init() {
        let device = crate::inference_device();
        device.seed(5);
        let net = RoninTcnConfig::new().init(&device);
        let spread = |x: &Tensor<3>| {
            let [_, c, _] = x.dims();
            let means = x.clone().mean_dim(2).reshape([-1, c as i32]);
            means.var(0).sqrt().mean().into_scalar::<f32>()
        };
        let mut x = Tensor::<3>::random([32, 6, 200], Distribution::Normal(0.0, 1.0), &device);
        let mut spreads: Vec<f32> = Vec::new();
        for block in &net.blocks {
            x = block.forward(x);
            spreads.push(spread(&x));
        }
        let (first, last) = (spreads[0], spreads[spreads.len() - 1]);
        assert!(last > 0.3 * first, "block spreads {spreads:?}");
    }
}
