//! CBAM (Woo et al., ECCV 2018) in 1-D, as the official code: channel attention from average-
//! and max-pooled descriptors through a shared MLP (reduction 16, with bias), then temporal
//! attention from the channel-wise max and mean through a k7 convolution + BatchNorm.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};

use super::blocks::ConvBn;

#[derive(Config, Debug)]
pub struct CbamConfig {
    pub channels: usize,
    #[config(default = 16)]
    pub reduction: usize,
    #[config(default = 7)]
    pub spatial_kernel: usize,
}

#[derive(Module, Debug)]
pub struct Cbam {
    pub(super) mlp_in: Linear,
    pub(super) mlp_out: Linear,
    pub(super) spatial: ConvBn,
}

impl CbamConfig {
    pub fn init(&self, device: &Device) -> Cbam {
        let hidden = self.channels / self.reduction;
        Cbam {
            mlp_in: LinearConfig::new(self.channels, hidden).init(device),
            mlp_out: LinearConfig::new(hidden, self.channels).init(device),
            spatial: ConvBn::new(2, 1, self.spatial_kernel, 1, device),
        }
    }
}

impl Cbam {
    fn mlp(&self, x: Tensor<2>) -> Tensor<2> {
        self.mlp_out.forward(relu(self.mlp_in.forward(x)))
    }

    /// `[batch, channels, time]` in and out.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, c, _] = x.dims();
        let avg = x.clone().mean_dim(2).reshape([b, c]);
        let max = x.clone().max_dim(2).reshape([b, c]);
        let channel = sigmoid(self.mlp(avg) + self.mlp(max)).reshape([b, c, 1]);
        let x = x * channel;
        let pooled = Tensor::cat(vec![x.clone().max_dim(1), x.clone().mean_dim(1)], 1);
        let temporal = sigmoid(self.spatial.forward(pooled));
        x * temporal
    }

    pub fn fold(self) -> Self {
        Cbam {
            spatial: self.spatial.fold(),
            ..self
        }
    }
}
