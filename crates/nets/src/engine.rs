//! The inference engine: the folded networks run on plain `f32` buffers, laid out so that a
//! batch is one matrix product per convolution (`sgemm`).
//!
//! burn-flex lays activations out `[batch, channels, time]` and multiplies per window: deep in the
//! networks a window has 7 time steps, so each GEMM is 7 columns wide and most of the machine
//! idles. Here activations are `[channels, batch, time]` ([`Act`]): every window's columns sit
//! side by side, a convolution is one GEMM `weights x im2col(input)` over the whole batch, a
//! Res2Net channel split is a row range, and bias, residual and ReLU are folded into the same pass.
//! The burn modules stay the definition (training, the weights file); `tests` pin this engine to
//! their `forward` on random and trained-like weights.

use burn::nn::Linear as BurnLinear;
use burn::nn::conv::Conv1d;
use burn::prelude::*;
use rayon::prelude::*;

use super::blocks::ConvBn;
use super::cbam::Cbam as BurnCbam;
use super::res2net::{Bottle2neck as BurnBottle2neck, Res2NetCbam};
use super::resnet::{BasicBlock as BurnBasicBlock, RoninResNet};
use super::sgemm::{KERNEL_VARIABLE, Kernel, Left, Options, Packed, Precision, matmul_acc};

/// Activations `[channels][batch][time]`, row-major: row `c` holds every window's time series of
/// channel `c`, one after the other.
#[derive(Debug, Clone, PartialEq)]
pub struct Act {
    pub channels: usize,
    pub batch: usize,
    pub len: usize,
    pub data: Vec<f32>,
}

impl Act {
    pub fn zeros(channels: usize, batch: usize, len: usize) -> Act {
        Act {
            channels,
            batch,
            len,
            data: vec![0.0; channels * batch * len],
        }
    }

    /// Writes window `w`, given channel-major (`channels` series of `len` values), into its
    /// place in the layout.
    pub fn set_window(&mut self, w: usize, channel_major: &[f32]) {
        let (batch, len) = (self.batch, self.len);
        for (ch, series) in channel_major.chunks_exact(len).enumerate() {
            let at = (ch * batch + w) * len;
            self.data[at..at + len].copy_from_slice(series);
        }
    }

    fn row_len(&self) -> usize {
        self.batch * self.len
    }

    /// Channels `from..from + n`, a contiguous block.
    fn rows(&self, from: usize, n: usize) -> View<'_> {
        let w = self.row_len();
        View {
            channels: n,
            batch: self.batch,
            len: self.len,
            data: &self.data[from * w..(from + n) * w],
        }
    }

    fn view(&self) -> View<'_> {
        self.rows(0, self.channels)
    }

    /// Windows `from..from + n` (fewer at the end of the batch), copied out.
    fn windows(&self, from: usize, n: usize) -> Act {
        let n = n.min(self.batch - from);
        let mut data = Vec::with_capacity(self.channels * n * self.len);
        for row in self.data.chunks_exact(self.row_len()) {
            data.extend_from_slice(&row[from * self.len..(from + n) * self.len]);
        }
        Act {
            channels: self.channels,
            batch: n,
            len: self.len,
            data,
        }
    }
}

/// A borrowed block of channels of an [`Act`].
#[derive(Clone, Copy)]
struct View<'a> {
    channels: usize,
    batch: usize,
    len: usize,
    data: &'a [f32],
}

fn tensor_data<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    // The networks are f32 throughout: anything else is a programming error.
    t.into_data().try_to_vec::<f32>().expect("f32 weights")
}

fn relu_in_place(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// A 1-D convolution with its BatchNorm folded in: `weights [out][in x kernel]`, bias per output.
#[derive(Debug, Clone)]
struct Conv {
    channels_out: usize,
    channels_in: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    /// The weights, packed once for the matrix kernel.
    packed: Packed,
    bias: Vec<f32>,
}

impl Conv {
    fn from_burn(conv: &Conv1d, options: Options) -> Conv {
        let [channels_out, channels_in, kernel] = conv.weight.dims();
        assert_eq!(conv.groups, 1, "grouped convolutions are not used");
        let weight = tensor_data(conv.weight.val());
        Conv {
            channels_out,
            channels_in,
            kernel,
            stride: conv.stride,
            // ConvBn pads kernel / 2 on both sides ("same" for odd kernels).
            padding: kernel / 2,
            packed: Packed::new(&weight, channels_out, channels_in * kernel, options),
            bias: conv
                .bias
                .as_ref()
                .map_or_else(|| vec![0.0; channels_out], |b| tensor_data(b.val())),
        }
    }

    /// From a folded [`ConvBn`].
    fn folded(c: &ConvBn, options: Options) -> Conv {
        assert!(c.bn.is_none(), "fold the network before compiling it");
        Conv::from_burn(&c.conv, options)
    }

    fn out_len(&self, len: usize) -> usize {
        (len + 2 * self.padding - self.kernel) / self.stride + 1
    }

    /// `out = relu?(W * im2col(x) + bias + residual?)`, `out` being `channels_out` rows of
    /// `batch x out_len`.
    fn forward_into(
        &self,
        x: View<'_>,
        out: &mut [f32],
        residual: Option<&[f32]>,
        relu: bool,
        pass: &mut ForwardPass,
    ) {
        debug_assert_eq!(x.channels, self.channels_in);
        let lout = self.out_len(x.len);
        let n = x.batch * lout;
        for (o, row) in out.chunks_exact_mut(n).enumerate() {
            row.fill(self.bias[o]);
        }
        if let Some(r) = residual {
            for (d, r) in out.iter_mut().zip(r) {
                *d += r;
            }
        }
        let k = self.channels_in * self.kernel;
        pass.count(self.channels_out * k * n);
        if self.kernel == 1 && self.stride == 1 {
            matmul_acc(
                out,
                Left::Packed(&self.packed),
                x.data,
                self.channels_out,
                k,
                n,
                self.packed.kernel(),
                pass.threads,
            );
        } else {
            self.im2col(x, lout, &mut pass.col);
            let col = &pass.col;
            matmul_acc(
                out,
                Left::Packed(&self.packed),
                col,
                self.channels_out,
                k,
                n,
                self.packed.kernel(),
                pass.threads,
            );
        }
        if relu {
            relu_in_place(out);
        }
    }

    /// `col[(c, j)][b, t] = x[c][b][t * stride + j - padding]` (zero outside the window).
    fn im2col(&self, x: View<'_>, lout: usize, col: &mut Vec<f32>) {
        let n = x.batch * lout;
        col.clear();
        col.resize(self.channels_in * self.kernel * n, 0.0);
        for c in 0..x.channels {
            let src = &x.data[c * x.batch * x.len..(c + 1) * x.batch * x.len];
            for j in 0..self.kernel {
                let row = &mut col[(c * self.kernel + j) * n..(c * self.kernel + j + 1) * n];
                for b in 0..x.batch {
                    let s = &src[b * x.len..(b + 1) * x.len];
                    let d = &mut row[b * lout..(b + 1) * lout];
                    for (t, v) in d.iter_mut().enumerate() {
                        let i = (t * self.stride + j) as isize - self.padding as isize;
                        *v = if i >= 0 && (i as usize) < x.len {
                            s[i as usize]
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
    }

    fn forward(&self, x: View<'_>, relu: bool, pass: &mut ForwardPass) -> Act {
        let mut out = Act::zeros(self.channels_out, x.batch, self.out_len(x.len));
        self.forward_into(x, &mut out.data, None, relu, pass);
        out
    }

    /// A residual block's last convolution: `relu(conv(x) + residual)`.
    fn forward_residual(&self, x: View<'_>, residual: &[f32], pass: &mut ForwardPass) -> Act {
        let mut out = Act::zeros(self.channels_out, x.batch, self.out_len(x.len));
        self.forward_into(x, &mut out.data, Some(residual), true, pass);
        out
    }
}

/// `y[b][out] = x[b][in] * W[in][out] + bias` (burn's layout of a Linear's weight).
#[derive(Debug, Clone)]
struct Dense {
    inputs: usize,
    outputs: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
    kernel: Kernel,
}

impl Dense {
    fn from_burn(l: &BurnLinear, kernel: Kernel) -> Dense {
        let [inputs, outputs] = l.weight.dims();
        Dense {
            inputs,
            outputs,
            weight: tensor_data(l.weight.val()),
            bias: l
                .bias
                .as_ref()
                .map_or_else(|| vec![0.0; outputs], |b| tensor_data(b.val())),
            kernel,
        }
    }

    /// `x` is `[batch][inputs]`.
    fn forward(&self, x: &[f32], relu: bool, pass: &ForwardPass) -> Vec<f32> {
        let batch = x.len() / self.inputs;
        pass.count(batch * self.inputs * self.outputs);
        let mut y: Vec<f32> = (0..batch).flat_map(|_| self.bias.iter().copied()).collect();
        matmul_acc(
            &mut y,
            Left::Plain(x),
            &self.weight,
            batch,
            self.inputs,
            self.outputs,
            self.kernel,
            pass.threads,
        );
        if relu {
            relu_in_place(&mut y);
        }
        y
    }
}

/// Max (k3, s2, p1) over time, per channel and window; padding never wins.
fn max_pool(x: &Act) -> Act {
    pool(x, 2, |w| {
        w.iter().copied().fold(f32::NEG_INFINITY, f32::max)
    })
}

/// Average (k3, p1, padding counted as zeros, as burn's and PyTorch's default).
fn avg_pool(x: View<'_>, stride: usize, out: &mut [f32]) {
    pool_into(x, stride, out, |w| w.iter().sum::<f32>() / 3.0);
}

fn pool(x: &Act, stride: usize, f: impl Fn(&[f32]) -> f32) -> Act {
    let lout = (x.len - 1) / stride + 1;
    let mut out = Act::zeros(x.channels, x.batch, lout);
    pool_into(x.view(), stride, &mut out.data, f);
    out
}

/// A kernel-3, padding-1 pooling: `f` sees the in-window part of each neighbourhood.
fn pool_into(x: View<'_>, stride: usize, out: &mut [f32], f: impl Fn(&[f32]) -> f32) {
    let lout = (x.len - 1) / stride + 1;
    for (src, dst) in x.data.chunks_exact(x.len).zip(out.chunks_exact_mut(lout)) {
        for (t, d) in dst.iter_mut().enumerate() {
            let centre = t * stride;
            let (lo, hi) = (centre.saturating_sub(1), (centre + 2).min(x.len));
            *d = f(&src[lo..hi]);
        }
    }
}

#[derive(Debug, Clone)]
struct Cbam {
    channels: usize,
    mlp_in: Dense,
    mlp_out: Dense,
    spatial: Conv,
}

impl Cbam {
    fn new(c: &BurnCbam, options: Options) -> Cbam {
        let mlp_in = Dense::from_burn(&c.mlp_in, options.kernel);
        Cbam {
            channels: mlp_in.inputs,
            mlp_in,
            mlp_out: Dense::from_burn(&c.mlp_out, options.kernel),
            spatial: Conv::folded(&c.spatial, options),
        }
    }

    /// Channel attention from time-pooled descriptors, then temporal attention from the
    /// channel-wise max and mean, both applied in place.
    fn forward(&self, x: &mut Act, pass: &mut ForwardPass) {
        let (c, b, l) = (self.channels, x.batch, x.len);
        let mut avg = vec![0.0; b * c];
        let mut max = vec![0.0; b * c];
        for (ch, row) in x.data.chunks_exact(b * l).enumerate() {
            for (w, s) in row.chunks_exact(l).enumerate() {
                avg[w * c + ch] = s.iter().sum::<f32>() / l as f32;
                max[w * c + ch] = s.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            }
        }
        let mlp = |d: &[f32]| {
            self.mlp_out
                .forward(&self.mlp_in.forward(d, true, pass), false, pass)
        };
        let (ga, gm) = (mlp(&avg), mlp(&max));
        for (ch, row) in x.data.chunks_exact_mut(b * l).enumerate() {
            for (w, s) in row.chunks_exact_mut(l).enumerate() {
                let gate = sigmoid(ga[w * c + ch] + gm[w * c + ch]);
                s.iter_mut().for_each(|v| *v *= gate);
            }
        }
        let mut pooled = Act::zeros(2, b, l);
        let (pmax, pmean) = pooled.data.split_at_mut(b * l);
        pmax.fill(f32::NEG_INFINITY);
        for row in x.data.chunks_exact(b * l) {
            for ((m, s), v) in pmax.iter_mut().zip(pmean.iter_mut()).zip(row) {
                *m = m.max(*v);
                *s += v;
            }
        }
        pmean.iter_mut().for_each(|v| *v /= c as f32);
        let mut temporal = self.spatial.forward(pooled.view(), false, pass).data;
        temporal.iter_mut().for_each(|v| *v = sigmoid(*v));
        for row in x.data.chunks_exact_mut(b * l) {
            for (v, t) in row.iter_mut().zip(&temporal) {
                *v *= t;
            }
        }
    }
}

#[derive(Debug, Clone)]
struct Bottle2neck {
    reduce: Conv,
    splits: Vec<Conv>,
    /// The "stage" block of a layer pools its last split instead of passing it.
    pool_stride: Option<usize>,
    expand: Conv,
    downsample: Option<Conv>,
    width: usize,
}

impl Bottle2neck {
    fn new(b: &BurnBottle2neck, options: Options) -> Bottle2neck {
        let fold = |c: &ConvBn| Conv::folded(c, options);
        Bottle2neck {
            reduce: fold(&b.reduce),
            splits: b.splits.iter().map(fold).collect(),
            pool_stride: b.pool.as_ref().map(|p| p.stride),
            expand: fold(&b.expand),
            downsample: b.downsample.as_ref().map(fold),
            width: b.width,
        }
    }

    fn forward(&self, x: &Act, pass: &mut ForwardPass) -> Act {
        let identity = self
            .downsample
            .as_ref()
            .map(|d| d.forward(x.view(), false, pass));
        let reduced = self.reduce.forward(x.view(), true, pass);
        let scale = self.splits.len() + 1;
        let lout = self.splits[0].out_len(x.len);
        let mut cat = Act::zeros(self.width * scale, x.batch, lout);
        let w = self.width * x.batch * lout;
        let mut sum = Vec::new();
        for (i, conv) in self.splits.iter().enumerate() {
            let part = reduced.rows(i * self.width, self.width);
            let (done, rest) = cat.data.split_at_mut(i * w);
            let input = match (self.pool_stride, i) {
                (None, i) if i > 0 => {
                    // Y_i = K_i(X_i + Y_{i-1}); normal blocks keep the length, so shapes match.
                    sum.clear();
                    sum.extend(
                        part.data
                            .iter()
                            .zip(&done[(i - 1) * w..])
                            .map(|(a, b)| a + b),
                    );
                    View { data: &sum, ..part }
                }
                _ => part,
            };
            conv.forward_into(input, &mut rest[..w], None, true, pass);
        }
        let last = reduced.rows((scale - 1) * self.width, self.width);
        let tail = &mut cat.data[(scale - 1) * w..];
        match self.pool_stride {
            Some(stride) => avg_pool(last, stride, tail),
            None => tail.copy_from_slice(last.data),
        }
        let residual = identity.as_ref().map_or(&x.data, |a| &a.data);
        self.expand.forward_residual(cat.view(), residual, pass)
    }
}

/// The paper's network, compiled.
#[derive(Debug, Clone)]
pub struct FastRes2NetCbam {
    stem: Conv,
    layers: Vec<Vec<Bottle2neck>>,
    cbam: Cbam,
    cbam_before: usize,
    cbam_head: Cbam,
    fc: Dense,
}

impl FastRes2NetCbam {
    pub fn new(net: &Res2NetCbam, options: Options) -> FastRes2NetCbam {
        FastRes2NetCbam {
            stem: Conv::folded(&net.stem, options),
            // Casting, folding and packing 20 M weights is most of a replay's start-up: in parallel.
            layers: net
                .layers
                .par_iter()
                .map(|l| l.par_iter().map(|b| Bottle2neck::new(b, options)).collect())
                .collect(),
            cbam: Cbam::new(&net.cbam, options),
            cbam_before: net.cbam_before,
            cbam_head: Cbam::new(&net.cbam_head, options),
            fc: Dense::from_burn(&net.fc, options.kernel),
        }
    }

    fn forward(&self, x: &Act, pass: &mut ForwardPass) -> Vec<f32> {
        let mut x = max_pool(&self.stem.forward(x.view(), true, pass));
        for (i, layer) in self.layers.iter().enumerate() {
            if i == self.cbam_before {
                self.cbam.forward(&mut x, pass);
            }
            for block in layer {
                x = block.forward(&x, pass);
            }
        }
        self.cbam_head.forward(&mut x, pass);
        let (c, b, l) = (x.channels, x.batch, x.len);
        let mut pooled = vec![0.0; b * c];
        for (ch, row) in x.data.chunks_exact(b * l).enumerate() {
            for (w, s) in row.chunks_exact(l).enumerate() {
                pooled[w * c + ch] = s.iter().sum::<f32>() / l as f32;
            }
        }
        self.fc.forward(&pooled, false, pass)
    }
}

#[derive(Debug, Clone)]
struct BasicBlock {
    conv1: Conv,
    conv2: Conv,
    downsample: Option<Conv>,
}

impl BasicBlock {
    fn forward(&self, x: &Act, pass: &mut ForwardPass) -> Act {
        let identity = self
            .downsample
            .as_ref()
            .map(|d| d.forward(x.view(), false, pass));
        let y = self.conv1.forward(x.view(), true, pass);
        let residual = identity.as_ref().map_or(&x.data, |a| &a.data);
        self.conv2.forward_residual(y.view(), residual, pass)
    }
}

/// RoNIN-ResNet, compiled.
#[derive(Debug, Clone)]
pub struct FastRoninResNet {
    stem: Conv,
    blocks: Vec<BasicBlock>,
    transform: Conv,
    fc: [Dense; 3],
}

impl FastRoninResNet {
    pub fn new(net: &RoninResNet, options: Options) -> FastRoninResNet {
        let fold = |c: &ConvBn| Conv::folded(c, options);
        let block = |b: &BurnBasicBlock| BasicBlock {
            conv1: fold(&b.conv1),
            conv2: fold(&b.conv2),
            downsample: b.downsample.as_ref().map(fold),
        };
        FastRoninResNet {
            stem: fold(&net.stem),
            blocks: net.blocks.iter().map(block).collect(),
            transform: fold(&net.transform),
            fc: [&net.fc1, &net.fc2, &net.fc3].map(|l| Dense::from_burn(l, options.kernel)),
        }
    }

    fn forward(&self, x: &Act, pass: &mut ForwardPass) -> Vec<f32> {
        let mut x = max_pool(&self.stem.forward(x.view(), true, pass));
        for block in &self.blocks {
            x = block.forward(&x, pass);
        }
        let x = self.transform.forward(x.view(), false, pass);
        // Flatten per window as burn's reshape does: channel-major, then time.
        let (c, b, l) = (x.channels, x.batch, x.len);
        let mut flat = vec![0.0; b * c * l];
        for (ch, row) in x.data.chunks_exact(b * l).enumerate() {
            for (w, s) in row.chunks_exact(l).enumerate() {
                flat[w * c * l + ch * l..w * c * l + (ch + 1) * l].copy_from_slice(s);
            }
        }
        let h = self.fc[0].forward(&flat, true, pass);
        let h = self.fc[1].forward(&h, true, pass);
        self.fc[2].forward(&h, false, pass)
    }
}

/// What runs the networks: the engine on one of its matrix kernels, or burn's own modules on
/// the inference backend, the reference the engine is tested against (and what the sequence
/// networks always run on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Runner {
    Engine(Kernel),
    Burn,
}

impl Runner {
    /// `auto` (the engine on the fastest kernel here), a kernel's name, or `burn`; a kernel this
    /// CPU lacks is an error.
    pub fn choose(name: &str) -> Result<Runner, String> {
        if name == "burn" {
            return Ok(Runner::Burn);
        }
        if name != "auto" && !Kernel::ALL.iter().any(|k| k.name() == name) {
            return Err(format!(
                "unknown kernel {name:?} (auto, avx512, avx2, portable or burn)"
            ));
        }
        Kernel::choose(name).map(Runner::Engine)
    }

    /// The runner a user names: as [`Runner::choose`], except that `auto` defers to
    /// `INERTIAL_ODOMETRY_KERNEL` where it is set.
    pub fn requested(name: &str) -> Result<Runner, String> {
        match name.trim() {
            "auto" => Runner::from_env(),
            name => Runner::choose(name),
        }
    }

    /// The runner `INERTIAL_ODOMETRY_KERNEL` names (unset: auto).
    pub fn from_env() -> Result<Runner, String> {
        let name = std::env::var(KERNEL_VARIABLE).unwrap_or_else(|_| "auto".into());
        Runner::choose(name.trim())
    }

    /// Every runner this CPU has.
    pub fn available() -> impl Iterator<Item = Runner> {
        Kernel::ALL
            .into_iter()
            .filter(|k| k.available())
            .map(Runner::Engine)
            .chain([Runner::Burn])
    }
}

impl std::fmt::Display for Runner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Runner::Engine(k) => write!(f, "{k}"),
            Runner::Burn => f.write_str("burn"),
        }
    }
}

/// A network compiled from its folded burn module, or the burn module itself for the sequence
/// networks, which the engine has no layout for. (One lives per source, so the variants' size
/// difference costs nothing worth a box.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum FastNet {
    RoninResNet(FastRoninResNet),
    Res2NetCbam(FastRes2NetCbam),
    Burn(super::VelocityNet),
}

impl FastNet {
    /// `x` is `[6][batch][window]`; returns `[batch][2]` velocities, flattened.
    ///
    /// A batch of several windows per thread is split across rayon's threads, each running the
    /// network on its share alone: measured here, that scaled better than sharing out each
    /// matrix product (the other layers then ran on one thread). A smaller batch shares out its
    /// products instead.
    pub fn forward(&self, x: &Act) -> Vec<f32> {
        let threads = rayon::current_num_threads();
        if threads < 2 || x.batch < 2 * threads || matches!(self, FastNet::Burn(_)) {
            return self.run(x, &mut ForwardPass::new(true));
        }
        let per = x.batch.div_ceil(threads);
        let shares: Vec<Act> = (0..x.batch)
            .step_by(per)
            .map(|b0| x.windows(b0, per))
            .collect();
        let outs: Vec<Vec<f32>> = shares
            .par_iter()
            .map(|share| self.run(share, &mut ForwardPass::new(false)))
            .collect();
        outs.concat()
    }

    /// [`forward`](FastNet::forward) as one velocity per window.
    pub fn velocities(&self, x: &Act) -> impl Iterator<Item = nalgebra::Vector2<f64>> + use<> {
        let v = self.forward(x);
        (0..v.len() / 2).map(move |i| nalgebra::Vector2::new(v[2 * i] as f64, v[2 * i + 1] as f64))
    }

    /// FLOP of one window of `len` samples (2 a multiply-add of the convolutions and linear
    /// layers, as PyTorch's `FlopCounterMode` counts), the figure windows/s are compared with
    /// the CPU's FMA limit by; `None` for a network burn runs.
    pub fn flops_per_window(&self, len: usize) -> Option<usize> {
        if matches!(self, FastNet::Burn(_)) {
            return None;
        }
        let mut pass = ForwardPass::new(false);
        self.run(&Act::zeros(6, 1, len), &mut pass);
        Some(2 * pass.multiply_adds.get())
    }

    fn run(&self, x: &Act, pass: &mut ForwardPass) -> Vec<f32> {
        match self {
            FastNet::RoninResNet(n) => n.forward(x, pass),
            FastNet::Res2NetCbam(n) => n.forward(x, pass),
            FastNet::Burn(n) => burn_forward(n, x),
        }
    }
}

/// `[channels][batch][time]` -> burn's `[batch, channels, time]`, forward, flattened.
fn burn_forward(net: &super::VelocityNet, x: &Act) -> Vec<f32> {
    let device = super::inference_device();
    let input = Tensor::<3>::from_data(
        burn::tensor::TensorData::new(x.data.clone(), [x.channels, x.batch, x.len]),
        &device,
    )
    .swap_dims(0, 1);
    tensor_data(net.forward(input))
}

/// Working state of one forward pass: the im2col buffer, whether its matrix products may be
/// shared out over threads (not when the batch already is), and the multiply-adds they did.
struct ForwardPass {
    col: Vec<f32>,
    threads: bool,
    multiply_adds: std::cell::Cell<usize>,
}

impl ForwardPass {
    fn new(threads: bool) -> ForwardPass {
        ForwardPass {
            col: Vec::new(),
            threads,
            multiply_adds: std::cell::Cell::new(0),
        }
    }

    fn count(&self, multiply_adds: usize) {
        self.multiply_adds
            .set(self.multiply_adds.get() + multiply_adds);
    }
}

impl FastNet {
    /// Compiles a folded network, its products run as `options` say.
    pub fn new(net: &super::VelocityNet, options: Options) -> FastNet {
        match net {
            super::VelocityNet::RoninResNet(n) => {
                FastNet::RoninResNet(FastRoninResNet::new(n, options))
            }
            super::VelocityNet::Res2NetCbam(n) => {
                FastNet::Res2NetCbam(FastRes2NetCbam::new(n, options))
            }
            other => FastNet::Burn(other.clone()),
        }
    }

    /// A folded network as `runner` runs it: compiled for the engine's kernel, or kept as the
    /// burn module.
    pub fn for_runner(net: super::VelocityNet, runner: Runner, precision: Precision) -> FastNet {
        match runner {
            Runner::Engine(kernel) => FastNet::new(&net, Options { kernel, precision }),
            Runner::Burn => FastNet::Burn(net),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{
        CbamPlacement, Res2NetCbamConfig, RoninResNetConfig, VelocityNet, inference_device,
        training_device,
    };
    use super::*;
    use crate::weights::Cast;
    use burn::tensor::{DType, Distribution};

    /// Training-mode passes move BatchNorm's running statistics off 0/1, so folding matters.
    /// The folded weights are rounded to f16, which the engine's narrow products read them back
    /// as, so both sides compute with the same weights.
    fn trained_like(net: VelocityNet) -> VelocityNet {
        for _ in 0..2 {
            let x = Tensor::<3>::random(
                [8, 6, 200],
                Distribution::Normal(0.3, 2.0),
                &training_device(),
            );
            let _ = net.forward(x);
        }
        net.valid()
            .fold()
            .map(&mut Cast(DType::F16))
            .map(&mut Cast(DType::F32))
    }

    fn assert_same(net: &VelocityNet, batch: usize) {
        let device = inference_device();
        let x = Tensor::<3>::random([batch, 6, 200], Distribution::Normal(0.3, 2.0), &device);
        let want = tensor_data(net.forward(x.clone()));
        // [batch][6][200] -> [6][batch][200]
        let v = tensor_data(x);
        let mut act = Act::zeros(6, batch, 200);
        for b in 0..batch {
            for c in 0..6 {
                act.data[(c * batch + b) * 200..(c * batch + b + 1) * 200]
                    .copy_from_slice(&v[(b * 6 + c) * 200..(b * 6 + c + 1) * 200]);
            }
        }
        let scale = want
            .iter()
            .map(|v| v.abs())
            .fold(0.0f32, f32::max)
            .max(1e-3);
        for runner in Runner::available() {
            // The burn runner checks its own layout conversion, `[6][batch][time]` in and out.
            let got = FastNet::for_runner(net.clone(), runner, Precision::F32).forward(&act);
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    (g - w).abs() <= 1e-4 * scale,
                    "engine ({runner}) {g} vs burn {w} (scale {scale})"
                );
            }
            assert_eq!(got.len(), want.len());
        }
    }

    #[test]
    fn the_engine_computes_what_the_burn_modules_compute() {
        let device = training_device();
        device.seed(11);
        let ronin = trained_like(VelocityNet::RoninResNet(
            RoninResNetConfig::new().init(&device),
        ));
        let paper = trained_like(VelocityNet::Res2NetCbam(
            Res2NetCbamConfig::new().init(&device),
        ));
        for batch in [1, 5] {
            assert_same(&ronin, batch);
            assert_same(&paper, batch);
        }
        for placement in [CbamPlacement::P1, CbamPlacement::P2, CbamPlacement::P3] {
            let net = Res2NetCbamConfig::new()
                .with_cbam(placement)
                .with_layers([1, 2, 1, 1])
                .init(&device);
            assert_same(&trained_like(VelocityNet::Res2NetCbam(net)), 3);
        }
    }

    /// The engine's own count of a window's FLOP is PyTorch 2.15's `FlopCounterMode` count of
    /// `benches/reference.py`'s modules (75,938,816 and 423,066,976), the figure the benchmarks'
    /// fraction of the FMA limit divides by.
    #[test]
    fn the_engine_counts_a_windows_flop_as_pytorch_does() {
        let device = inference_device();
        let ronin = VelocityNet::RoninResNet(RoninResNetConfig::new().init(&device)).fold();
        let paper = VelocityNet::Res2NetCbam(Res2NetCbamConfig::new().init(&device)).fold();
        let count = |net: VelocityNet| FastNet::new(&net, Options::default()).flops_per_window(200);
        assert_eq!(count(ronin.clone()), Some(75_938_816));
        assert_eq!(count(paper), Some(423_066_976));
        assert_eq!(
            FastNet::for_runner(ronin, Runner::Burn, Precision::F32).flops_per_window(200),
            None
        );
    }
}
