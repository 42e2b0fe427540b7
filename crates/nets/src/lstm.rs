//! RoNIN-LSTM: the bilinear-input LSTM of RoNIN's public code (`BilinearLSTMSeqNetwork`): a
//! bilinear layer mixes the 6 input channels into 24 more, a 3-layer LSTM of 100 units reads
//! the 30, and two linear layers map the 30 + 100 features of each sample to its velocity.
//!
//! RoNIN trains it sequence to sequence against every sample's velocity. Here the per-sample
//! velocities of a window are averaged, the window's mean velocity that the other networks
//! regress. The head is linear (RoNIN puts no activation between its two layers), so the
//! average is taken over the features before the head: the same function, one head pass.

use burn::nn::{Initializer, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{sigmoid, tanh};

#[derive(Config, Debug)]
pub struct RoninLstmConfig {
    #[config(default = 6)]
    pub channels_in: usize,
    #[config(default = 2)]
    pub outputs: usize,
    /// Bilinear features per input channel (RoNIN: 4).
    #[config(default = 4)]
    pub mix: usize,
    #[config(default = 100)]
    pub hidden: usize,
    #[config(default = 3)]
    pub layers: usize,
}

/// One LSTM layer, PyTorch's gate order (input, forget, cell, output) and parameters (`W_ih`,
/// `W_hh`, both biases). Written out rather than burn's `Lstm` because that one's output is a
/// tensor written step by step (`slice_assign`), whose backward pass clears the whole sequence's
/// gradient at every step: quadratic in the window. Here each step's state is its own tensor.
#[derive(Module, Debug)]
pub struct LstmLayer {
    pub(super) input: Linear,
    pub(super) hidden: Linear,
}

impl LstmLayer {
    pub fn new(d_input: usize, d_hidden: usize, device: &Device) -> Self {
        // PyTorch's LSTM init: U(-1/sqrt(H), 1/sqrt(H)) for every weight and bias.
        let bound = 1.0 / (d_hidden as f64).sqrt();
        let init = Initializer::Uniform {
            min: -bound,
            max: bound,
        };
        LstmLayer {
            input: LinearConfig::new(d_input, 4 * d_hidden)
                .with_initializer(init.clone())
                .init(device),
            hidden: LinearConfig::new(d_hidden, 4 * d_hidden)
                .with_initializer(init)
                .init(device),
        }
    }

    /// The hidden state after each of `xs` (`[batch, d_input]` each), read backwards when
    /// `reverse` (the outputs stay in the inputs' order).
    pub fn run(&self, xs: &[Tensor<2>], reverse: bool) -> Vec<Tensor<2>> {
        let Some(first) = xs.first() else {
            return Vec::new();
        };
        let [batch, _] = first.dims();
        let [_, four_h] = self.hidden.weight.dims();
        let d_hidden = four_h / 4;
        let device = first.device();
        let mut h = Tensor::<2>::zeros([batch, d_hidden], &device);
        let mut c = h.clone();
        let mut out = Vec::with_capacity(xs.len());
        let order: Box<dyn Iterator<Item = &Tensor<2>>> = if reverse {
            Box::new(xs.iter().rev())
        } else {
            Box::new(xs.iter())
        };
        for x in order {
            let gates = self.input.forward(x.clone()) + self.hidden.forward(h);
            let [i, f, g, o]: [Tensor<2>; 4] = gates
                .chunk(4, 1)
                .try_into()
                .unwrap_or_else(|_| unreachable!("4 * d_hidden columns split in 4"));
            c = sigmoid(f) * c + sigmoid(i) * tanh(g);
            h = sigmoid(o) * tanh(c.clone());
            out.push(h.clone());
        }
        if reverse {
            out.reverse();
        }
        out
    }
}

/// `[batch, 6, window]` -> the window's samples, `[batch, 6]` each. The input is data, never
/// a tracked tensor, so these slices cost no gradient bookkeeping.
pub fn samples(x: Tensor<3>) -> Vec<Tensor<2>> {
    let [batch, channels, _] = x.dims();
    x.swap_dims(1, 2)
        .iter_dim(1)
        .map(|s| s.reshape([batch, channels]))
        .collect()
}

#[derive(Module, Debug)]
pub struct RoninLstm {
    /// `torch.nn.Bilinear(6, 6, 24)` as a linear map of the outer product `x x^T` (the same
    /// weights, flattened).
    pub(super) bilinear: Linear,
    pub(super) layers: Vec<LstmLayer>,
    pub(super) linear1: Linear,
    pub(super) linear2: Linear,
}

impl RoninLstmConfig {
    pub fn init(&self, device: &Device) -> RoninLstm {
        let c = self.channels_in;
        let features = c * (1 + self.mix);
        let bound = 1.0 / (c as f64).sqrt();
        let bilinear = LinearConfig::new(c * c, c * self.mix)
            .with_initializer(Initializer::Uniform {
                min: -bound,
                max: bound,
            })
            .init(device);
        let layers = (0..self.layers)
            .map(|l| {
                LstmLayer::new(
                    if l == 0 { features } else { self.hidden },
                    self.hidden,
                    device,
                )
            })
            .collect();
        RoninLstm {
            bilinear,
            layers,
            linear1: LinearConfig::new(features + self.hidden, 5 * self.outputs).init(device),
            linear2: LinearConfig::new(5 * self.outputs, self.outputs).init(device),
        }
    }
}

impl RoninLstm {
    /// `[batch, 6, window]` -> `[batch, 2]`: the mean of the per-sample velocities.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let mixed: Vec<Tensor<2>> = samples(x)
            .into_iter()
            .map(|s| {
                let [batch, c] = s.dims();
                let outer = s.clone().reshape([batch, c, 1]) * s.clone().reshape([batch, 1, c]);
                let mix = self.bilinear.forward(outer.reshape([batch, c * c]));
                Tensor::cat(vec![s, mix], 1)
            })
            .collect();
        let mut h = mixed.clone();
        for layer in &self.layers {
            h = layer.run(&h, false);
        }
        let n = mixed.len().max(1) as f64;
        let features: Vec<Tensor<2>> = mixed
            .into_iter()
            .zip(h)
            .map(|(m, h)| Tensor::cat(vec![m, h], 1))
            .collect();
        let mean = features.into_iter().reduce(|a, b| a + b).map(|sum| sum / n);
        match mean {
            Some(mean) => self.linear2.forward(self.linear1.forward(mean)),
            None => Tensor::zeros([0, 2], &self.linear2.weight.device()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tolerance};

    /// The written-out layer against burn's own LSTM given the same weights.
    #[test]
    fn lstm_layer_matches_burns_lstm() {
        let device = crate::inference_device();
        device.seed(5);
        let ours = LstmLayer::new(7, 5, &device);
        let mut theirs = burn::nn::LstmConfig::new(7, 5, true).init(&device);
        let w_in = ours.input.weight.val();
        let w_h = ours.hidden.weight.val();
        let (b_in, b_h) = (
            ours.input.bias.as_ref().map(|b| b.val()),
            ours.hidden.bias.as_ref().map(|b| b.val()),
        );
        let (Some(b_in), Some(b_h)) = (b_in, b_h) else {
            panic!("LSTM layers have biases");
        };
        // burn's Linear weights are [d_in, d_out]; gate k owns columns 5k..5k+5.
        let linear = |w: Tensor<2>, b: Tensor<1>| Linear {
            weight: burn::module::Param::from_tensor(w),
            bias: Some(burn::module::Param::from_tensor(b)),
        };
        let gate = |k: usize| {
            let cols = 5 * k..5 * k + 5;
            burn::nn::GateController {
                input_transform: linear(
                    w_in.clone().slice([0..7, cols.clone()]),
                    b_in.clone().slice([cols.clone()]),
                ),
                hidden_transform: linear(
                    w_h.clone().slice([0..5, cols.clone()]),
                    b_h.clone().slice([cols]),
                ),
            }
        };
        theirs.input_gate = gate(0);
        theirs.forget_gate = Some(gate(1));
        theirs.cell_gate = gate(2);
        theirs.output_gate = gate(3);
        let x = Tensor::<3>::random([3, 9, 7], Distribution::Normal(0.0, 1.0), &device);
        let (want, _) = theirs.forward(x.clone(), None);
        let steps: Vec<Tensor<2>> = x.iter_dim(1).map(|s| s.reshape([3, 7])).collect();
        let got = Tensor::stack::<3>(ours.run(&steps, false), 1);
        got.into_data()
            .assert_approx_eq::<f32>(&want.into_data(), Tolerance::rel_abs(1e-5, 1e-6));
    }
}
