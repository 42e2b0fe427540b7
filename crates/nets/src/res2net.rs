//! The paper's velocity network: a 1-D ResNet50 layout of Res2Net bottlenecks (Gao et al.,
//! TPAMI 2021, 26w4s) with CBAM after one layer and before the head.
//!
//! Bottlenecks follow the official Res2Net-50 26w4s code: the first block of each layer is the
//! "stage" type (each split convolved on its own, the last split average-pooled), the others add
//! hierarchically (`Y_i = K_i(X_i + Y_{i-1})`); the last split passes unconvolved (the official
//! choice; the paper's figure text suggests every split passes a conv).

use burn::nn::pool::{AvgPool1d, AvgPool1dConfig, MaxPool1d, MaxPool1dConfig};
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::prelude::*;
use burn::tensor::activation::relu;
use serde::{Deserialize, Serialize};

use super::blocks::ConvBn;
use super::cbam::{Cbam, CbamConfig};

/// Where the first CBAM sits (the paper's Table I ablation); the second is always before the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CbamPlacement {
    /// Before Layer1.
    P1,
    /// After Layer1.
    P2,
    /// After Layer2.
    P3,
    /// Between Layer3 and Layer4 (best in the paper).
    P4,
}

impl std::str::FromStr for CbamPlacement {
    type Err = String;

    /// `p1` to `p4`, as the command line's `--cbam` names them.
    fn from_str(name: &str) -> Result<Self, String> {
        [
            CbamPlacement::P1,
            CbamPlacement::P2,
            CbamPlacement::P3,
            CbamPlacement::P4,
        ]
        .into_iter()
        .find(|p| p.to_string() == name)
        .ok_or_else(|| format!("{name}: use p1, p2, p3 or p4"))
    }
}

impl std::fmt::Display for CbamPlacement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            CbamPlacement::P1 => "p1",
            CbamPlacement::P2 => "p2",
            CbamPlacement::P3 => "p3",
            CbamPlacement::P4 => "p4",
        })
    }
}

impl CbamPlacement {
    /// Index of the layer the CBAM precedes (0-based: P1 precedes Layer1).
    fn before_layer(self) -> usize {
        match self {
            CbamPlacement::P1 => 0,
            CbamPlacement::P2 => 1,
            CbamPlacement::P3 => 2,
            CbamPlacement::P4 => 3,
        }
    }
}

#[derive(Config, Debug)]
pub struct Res2NetCbamConfig {
    #[config(default = 6)]
    pub channels_in: usize,
    #[config(default = 2)]
    pub outputs: usize,
    /// Bottlenecks per layer (ResNet50).
    #[config(default = "[3, 4, 6, 3]")]
    pub layers: [usize; 4],
    #[config(default = 26)]
    pub base_width: usize,
    #[config(default = 4)]
    pub scale: usize,
    #[config(default = "CbamPlacement::P4")]
    pub cbam: CbamPlacement,
    #[config(default = 0.5)]
    pub dropout: f64,
}

const EXPANSION: usize = 4;
const PLANES: [usize; 4] = [64, 128, 256, 512];

#[derive(Module, Debug)]
pub struct Bottle2neck {
    pub(super) reduce: ConvBn,
    pub(super) splits: Vec<ConvBn>,
    /// Only in the first ("stage") block of a layer: pools the split that is not convolved.
    pub(super) pool: Option<AvgPool1d>,
    pub(super) expand: ConvBn,
    pub(super) downsample: Option<ConvBn>,
    pub(super) width: usize,
}

impl Bottle2neck {
    fn new(
        inplanes: usize,
        planes: usize,
        stride: usize,
        stage: bool,
        c: &Res2NetCbamConfig,
        device: &Device,
    ) -> Self {
        let width = planes * c.base_width / 64;
        let out = planes * EXPANSION;
        Bottle2neck {
            reduce: ConvBn::new(inplanes, width * c.scale, 1, 1, device),
            splits: (0..c.scale - 1)
                .map(|_| ConvBn::new(width, width, 3, stride, device))
                .collect(),
            pool: stage.then(|| {
                AvgPool1dConfig::new(3)
                    .with_stride(stride)
                    .with_padding(PaddingConfig1d::Explicit(1, 1))
                    .init()
            }),
            expand: ConvBn::new(width * c.scale, out, 1, 1, device),
            downsample: (stage && (stride != 1 || inplanes != out))
                .then(|| ConvBn::new(inplanes, out, 1, stride, device)),
            width,
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let identity = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let mut parts = relu(self.reduce.forward(x)).split(self.width, 1);
        let last = parts.pop().expect("scale >= 2");
        let mut out = Vec::with_capacity(parts.len() + 1);
        let mut carry: Option<Tensor<3>> = None;
        for (conv, part) in self.splits.iter().zip(parts) {
            let input = match (&self.pool, carry) {
                (None, Some(prev)) => part + prev,
                _ => part,
            };
            let y = relu(conv.forward(input));
            carry = Some(y.clone());
            out.push(y);
        }
        out.push(match &self.pool {
            Some(pool) => pool.forward(last),
            None => last,
        });
        relu(self.expand.forward(Tensor::cat(out, 1)) + identity)
    }

    fn fold(self) -> Self {
        Bottle2neck {
            reduce: self.reduce.fold(),
            splits: self.splits.into_iter().map(ConvBn::fold).collect(),
            expand: self.expand.fold(),
            downsample: self.downsample.map(ConvBn::fold),
            ..self
        }
    }
}

#[derive(Module, Debug)]
pub struct Res2NetCbam {
    pub(super) stem: ConvBn,
    stem_pool: MaxPool1d,
    pub(super) layers: Vec<Vec<Bottle2neck>>,
    pub(super) cbam: Cbam,
    pub(super) cbam_before: usize,
    pub(super) cbam_head: Cbam,
    dropout: Dropout,
    pub(super) fc: Linear,
}

impl Res2NetCbamConfig {
    pub fn init(&self, device: &Device) -> Res2NetCbam {
        let mut inplanes = 64;
        let mut cbam_channels = 64;
        let mut layers = Vec::new();
        for (i, (&planes, &blocks)) in PLANES.iter().zip(&self.layers).enumerate() {
            if i == self.cbam.before_layer() {
                cbam_channels = inplanes;
            }
            let stride = if i == 0 { 1 } else { 2 };
            let mut layer = Vec::with_capacity(blocks);
            for b in 0..blocks {
                let s = if b == 0 { stride } else { 1 };
                layer.push(Bottle2neck::new(inplanes, planes, s, b == 0, self, device));
                inplanes = planes * EXPANSION;
            }
            layers.push(layer);
        }
        Res2NetCbam {
            stem: ConvBn::new(self.channels_in, 64, 7, 2, device),
            stem_pool: MaxPool1dConfig::new(3)
                .with_stride(2)
                .with_padding(PaddingConfig1d::Explicit(1, 1))
                .init(),
            layers,
            cbam: CbamConfig::new(cbam_channels).init(device),
            cbam_before: self.cbam.before_layer(),
            cbam_head: CbamConfig::new(inplanes).init(device),
            dropout: DropoutConfig::new(self.dropout).init(),
            fc: LinearConfig::new(inplanes, self.outputs).init(device),
        }
    }
}

impl Res2NetCbam {
    /// `[batch, 6, 200]` (gyro xyz, accel xyz, world frame) -> `[batch, 2]` velocity.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let mut x = self.stem_pool.forward(relu(self.stem.forward(x)));
        for (i, layer) in self.layers.iter().enumerate() {
            if i == self.cbam_before {
                x = self.cbam.forward(x);
            }
            for block in layer {
                x = block.forward(x);
            }
        }
        let x = self.cbam_head.forward(x);
        let [b, c, _] = x.dims();
        let pooled = x.mean_dim(2).reshape([b, c]);
        self.fc.forward(self.dropout.forward(pooled))
    }

    pub fn fold(self) -> Self {
        Res2NetCbam {
            stem: self.stem.fold(),
            layers: self
                .layers
                .into_iter()
                .map(|l| l.into_iter().map(Bottle2neck::fold).collect())
                .collect(),
            cbam: self.cbam.fold(),
            cbam_head: self.cbam_head.fold(),
            ..self
        }
    }
}
