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
        let y = conv1d_gemm(&self.conv, x);
        match &self.bn {
            Some(bn) => bn.forward(y),
            None => y,
        }
    }

    /// Takes `channels` inputs: the new ones, after the old, get zero weights, so the output is
    /// the same as before whatever they hold.
    pub fn widen_inputs(mut self, channels: usize) -> Self {
        self.conv.weight = self.conv.weight.map(|w| {
            let [out, old, kernel] = w.dims();
            let zeros = Tensor::zeros([out, channels - old, kernel], &w.device());
            Tensor::cat(vec![w, zeros], 1)
        });
        self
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

/// `conv.forward(x)` as one matrix product over the whole batch: `[c_out, c_in * k]` times the
/// im2col matrix `[c_in * k, batch * t_out]`. burn-flex multiplies per window, and deep in the
/// networks a window has 7 to 25 time steps, so its products (and those of the backward pass,
/// which autodiff derives from these ops) are too thin to run fast: measured in docs/performance.md.
/// Only the convolutions the networks build: no groups, no dilation, explicit padding.
pub fn conv1d_gemm(conv: &Conv1d, x: Tensor<3>) -> Tensor<3> {
    let [c_out, c_in, k] = conv.weight.dims();
    let [batch, _, _] = x.dims();
    let PaddingConfig1d::Explicit(left, right) = conv.padding else {
        return conv.forward(x);
    };
    if conv.groups != 1 || conv.dilation != 1 {
        return conv.forward(x);
    }
    let (cols, t_out) = if k == 1 && conv.stride == 1 && left + right == 0 {
        let [_, _, t] = x.dims();
        (x.swap_dims(0, 1).reshape([c_in, batch * t]), t)
    } else {
        let x = if left + right > 0 {
            let device = x.device();
            let zeros = |n| Tensor::<3>::zeros([batch, c_in, n], &device);
            Tensor::cat(vec![zeros(left), x, zeros(right)], 2)
        } else {
            x
        };
        // [batch, c_in, t_out, k] -> [c_in, k, batch, t_out]: rows in the weight's (c_in, k)
        // order.
        let cols: Tensor<4> = x.unfold(2, k, conv.stride);
        let [_, _, t_out, _] = cols.dims();
        let cols = cols
            .permute([1, 3, 0, 2])
            .reshape([c_in * k, batch * t_out]);
        (cols, t_out)
    };
    let y = conv.weight.val().reshape([c_out, c_in * k]).matmul(cols);
    let y = match &conv.bias {
        Some(b) => y + b.val().reshape([c_out, 1]),
        None => y,
    };
    y.reshape([c_out, batch, t_out]).swap_dims(0, 1)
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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tolerance};

    /// Same outputs and the same gradients (input and weight) as burn's own convolution, for
    /// every kernel and stride the networks use.
    #[test]
    fn gemm_convolution_matches_burn_forward_and_backward() {
        let device = super::super::training_device();
        device.seed(11);
        for (c_in, c_out, k, stride, len, bias) in [
            (6, 64, 7, 2, 200, false),
            (26, 26, 3, 1, 50, false),
            (64, 128, 3, 2, 25, false),
            (256, 512, 1, 2, 13, false),
            (104, 256, 1, 1, 25, false),
            (2, 1, 7, 1, 7, true),
        ] {
            let conv = Conv1dConfig::new(c_in, c_out, k)
                .with_stride(stride)
                .with_padding(PaddingConfig1d::Explicit(k / 2, k / 2))
                .with_bias(bias)
                .init(&device);
            let x = Tensor::<3>::random([3, c_in, len], Distribution::Normal(0.0, 1.0), &device)
                .require_grad();
            let reference = conv.forward(x.clone());
            let ours = conv1d_gemm(&conv, x.clone());
            assert_eq!(ours.dims(), reference.dims());
            let tol = Tolerance::<f32>::rel_abs(1e-4, 1e-4);
            ours.clone()
                .into_data()
                .assert_approx_eq::<f32>(&reference.clone().into_data(), tol);
            let r = Tensor::<3>::random(reference.dims(), Distribution::Normal(0.0, 1.0), &device);
            let grads_ref = (reference * r.clone()).sum().backward();
            let grads_ours = (ours * r).sum().backward();
            let grad = |g: &burn::tensor::Gradients, t: &Tensor<3>| t.grad(g).unwrap().into_data();
            grad(&grads_ours, &x).assert_approx_eq::<f32>(&grad(&grads_ref, &x), tol);
            let w = conv.weight.val();
            grad(&grads_ours, &w).assert_approx_eq::<f32>(&grad(&grads_ref, &w), tol);
        }
    }
}
