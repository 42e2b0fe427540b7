//! Building blocks shared by both networks: convolution + BatchNorm, foldable for inference.

use burn::module::Param;
use burn::nn::conv::{Conv1d, Conv1dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig1d};
use burn::prelude::*;

/// Conv1d (no bias) followed by BatchNorm1d, as every conv in ResNet and Res2Net is used.
/// [`fold`](ConvBn::fold) merges the BatchNorm into the convolution for inference.
#[derive(Module, Debug)]
pub struct ConvBn {
    pub conv: Conv1d,
    pub bn: Option<BatchNorm>,
}

impl ConvBn {
    /// `kernel` wide, `stride`, padding `kernel / 2` (the "same" padding of odd kernels).
    pub fn new(
        channels_in: usize,
        channels_out: usize,
        kernel: usize,
        stride: usize,
        device: &Device,
    ) -> Self {
        let conv = Conv1dConfig::new(channels_in, channels_out, kernel)
            .with_stride(stride)
            .with_padding(PaddingConfig1d::Explicit(kernel / 2, kernel / 2))
            .with_bias(false)
            .with_initializer(kaiming_normal())
            .init(device);
        ConvBn {
            conv,
            bn: Some(BatchNormConfig::new(channels_out).init(device)),
        }
    }

    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let y = self.conv.forward(x);
        match &self.bn {
            Some(bn) => bn.forward(y),
            None => y,
        }
    }

    /// The same function with the BatchNorm (running statistics) folded into the weights.
    pub fn fold(self) -> Self {
        let Some(bn) = self.bn else {
            return self;
        };
        let mut conv = self.conv;
        let scale = bn.gamma.val() / (bn.running_var.value() + bn.epsilon).sqrt();
        let [out] = scale.dims();
        let bias = match &conv.bias {
            Some(b) => b.val(),
            None => Tensor::zeros([out], &scale.device()),
        };
        let bias = bn.beta.val() + (bias - bn.running_mean.value()) * scale.clone();
        conv.weight = Param::from_tensor(conv.weight.val() * scale.reshape([out, 1, 1]));
        conv.bias = Some(Param::from_tensor(bias));
        ConvBn { conv, bn: None }
    }
}

/// PyTorch's `kaiming_normal_(mode="fan_out", nonlinearity="relu")`, as ResNet and RoNIN init
/// their convolutions.
pub fn kaiming_normal() -> burn::nn::Initializer {
    burn::nn::Initializer::KaimingNormal {
        gain: std::f64::consts::SQRT_2,
        fan_out_only: true,
    }
}

/// Parameters an optimiser trains: burn's `num_params` also counts BatchNorm running statistics.
pub fn trainable_params<M: Module>(module: &M) -> usize {
    struct Count(usize);
    impl burn::module::ModuleVisitor for Count {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if param.is_require_grad() {
                self.0 += param.shape().num_elements();
            }
        }
    }
    let mut c = Count(0);
    module.visit(&mut c);
    c.0
}
