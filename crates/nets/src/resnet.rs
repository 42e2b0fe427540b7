//! RoNIN-ResNet: RoNIN's ResNet18-1D (BasicBlock [2, 2, 2, 2], 64-512 channels) with its
//! FCOutputModule head (conv1x1 512 -> 128 + BN, flatten 128 x 7, FC 512, FC 512, FC 2).

use burn::nn::pool::{MaxPool1d, MaxPool1dConfig};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::blocks::ConvBn;

#[derive(Config, Debug)]
pub struct RoninResNetConfig {
    #[config(default = 6)]
    pub channels_in: usize,
    #[config(default = 2)]
    pub outputs: usize,
    /// Samples per window: sets the flattened head width (200 -> 7 steps).
    #[config(default = 200)]
    pub window: usize,
    #[config(default = "[2, 2, 2, 2]")]
    pub layers: [usize; 4],
    #[config(default = 128)]
    pub head_planes: usize,
    #[config(default = 512)]
    pub fc_dim: usize,
    #[config(default = 0.5)]
    pub dropout: f64,
}

#[derive(Module, Debug)]
pub struct BasicBlock {
    pub(super) conv1: ConvBn,
    pub(super) conv2: ConvBn,
    pub(super) downsample: Option<ConvBn>,
}

impl BasicBlock {
    fn new(inplanes: usize, planes: usize, stride: usize, device: &Device) -> Self {
        BasicBlock {
            conv1: ConvBn::new(inplanes, planes, 3, stride, device),
            conv2: ConvBn::new(planes, planes, 3, 1, device),
            downsample: (stride != 1 || inplanes != planes)
                .then(|| ConvBn::new(inplanes, planes, 1, stride, device)),
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let y = self.conv2.forward(relu(self.conv1.forward(x)));
        relu(y + identity)
    }

    fn fold(self) -> Self {
        BasicBlock {
            conv1: self.conv1.fold(),
            conv2: self.conv2.fold(),
            downsample: self.downsample.map(ConvBn::fold),
        }
    }
}

#[derive(Module, Debug)]
pub struct RoninResNet {
    pub(super) stem: ConvBn,
    stem_pool: MaxPool1d,
    pub(super) blocks: Vec<BasicBlock>,
    pub(super) transform: ConvBn,
    pub(super) fc1: Linear,
    pub(super) fc2: Linear,
    pub(super) fc3: Linear,
    dropout: Dropout,
}

/// Length after a k3/s2/p1 (or k7/s2/p3) downsampling: ceil(n / 2).
fn halve(n: usize) -> usize {
    n.div_ceil(2)
}

impl RoninResNetConfig {
    pub fn init(&self, device: &Device) -> RoninResNet {
        let mut blocks = Vec::new();
        let mut inplanes = 64;
        // Stem conv and max-pool halve the window, then layers 2-4 halve it again.
        let mut length = halve(halve(self.window));
        for (i, (&planes, &n)) in [64, 128, 256, 512].iter().zip(&self.layers).enumerate() {
            let stride = if i == 0 { 1 } else { 2 };
            if stride == 2 {
                length = halve(length);
            }
            for b in 0..n {
                blocks.push(BasicBlock::new(
                    inplanes,
                    planes,
                    if b == 0 { stride } else { 1 },
                    device,
                ));
                inplanes = planes;
            }
        }
        RoninResNet {
            stem: ConvBn::new(self.channels_in, 64, 7, 2, device),
            stem_pool: MaxPool1dConfig::new(3)
                .with_stride(2)
                .with_padding(PaddingConfig1d::Explicit(1, 1))
                .init(),
            blocks,
            transform: ConvBn::new(inplanes, self.head_planes, 1, 1, device),
            fc1: LinearConfig::new(self.head_planes * length, self.fc_dim).init(device),
            fc2: LinearConfig::new(self.fc_dim, self.fc_dim).init(device),
            fc3: LinearConfig::new(self.fc_dim, self.outputs).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
        }
    }
}

impl RoninResNet {
    /// `[batch, 6, window]` -> `[batch, 2]` velocity.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let mut x = self.stem_pool.forward(relu(self.stem.forward(x)));
        for block in &self.blocks {
            x = block.forward(x);
        }
        let x = self.transform.forward(x);
        let [b, c, t] = x.dims();
        let x = x.reshape([b, c * t]);
        let x = self.dropout.forward(relu(self.fc1.forward(x)));
        let x = self.dropout.forward(relu(self.fc2.forward(x)));
        self.fc3.forward(x)
    }

    pub fn fold(self) -> Self {
        RoninResNet {
            stem: self.stem.fold(),
            blocks: self.blocks.into_iter().map(BasicBlock::fold).collect(),
            transform: self.transform.fold(),
            ..self
        }
    }
}
