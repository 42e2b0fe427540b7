//! Inference speed of both networks: the engine the velocity sources run (`nets::engine`) and
//! burn's CPU backends; batch-1 latency (median, p99) and batch-64 throughput. Thread count is the
//! environment's (`RAYON_NUM_THREADS=1` for one core).
//!
//! `cargo bench --bench networks [-- --quick] [-- engine] [-- ndarray] [-- train] [-- limit]`:
//! burn-ndarray is slow enough (about 0.3 s per paper-net window) that it only runs when asked;
//! `train` times one training step per network instead (batch 128, MSE, Adam: what `train` does
//! per batch) on `nets::training_device()`; `limit` prints the measured FMA limit of the threads
//! alone (GFLOP/s), for `benches/reference.py --limit`. Each row's windows/s are also given as a
//! share of that limit: windows/s x the engine's FLOP count of a window / the limit.

use std::time::Instant;

use burn::nn::loss::{MseLoss, Reduction};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use inertial_odometry::nets::engine::{Act, FastNet};
use inertial_odometry::nets::limit;
use inertial_odometry::nets::sgemm::{Kernel, Options, Precision};
use inertial_odometry::nets::{Res2NetCbamConfig, RoninResNetConfig, VelocityNet, training_device};

fn time<F: FnMut()>(mut f: F, runs: usize) -> Vec<f64> {
    f(); // warm-up: allocations, gemm dispatch
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn threads() -> String {
    std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into())
}

fn thread_count() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// What the rows are compared with: the network's FLOP a window and the threads' FMA limit,
/// GFLOP/s.
struct Limit {
    flops: f64,
    gflops: Option<f64>,
}

impl Limit {
    fn share(&self, windows_per_s: f64) -> String {
        self.gflops.map_or("-".into(), |l| {
            format!("{:.0} %", 100.0 * windows_per_s * self.flops / 1e9 / l)
        })
    }
}

/// Times `forward(batch)`'s closure at batch 1 and 64 and prints the table row.
fn bench<F: FnMut()>(
    name: &str,
    runtime: &str,
    forward: impl Fn(usize) -> F,
    limit: &Limit,
    quick: bool,
) {
    let runs = if quick { 10 } else { 50 };
    let single = time(forward(1), runs);
    let batch = time(forward(64), if quick { 3 } else { 10 });
    let (one, many) = (
        1.0 / percentile(&single, 0.5),
        64.0 / percentile(&batch, 0.5),
    );
    println!(
        "| {name} | {runtime} | {} | {:.2} ms | {:.2} ms | {many:.0} windows/s | {} | {} |",
        threads(),
        percentile(&single, 0.5) * 1e3,
        percentile(&single, 0.99) * 1e3,
        limit.share(one),
        limit.share(many),
    );
}

/// One call of the burn module on a random batch.
fn burn_forward<'a>(net: &'a VelocityNet, device: &Device, batch: usize) -> impl FnMut() + 'a {
    let x = Tensor::<3>::random([batch, 6, 200], Distribution::Normal(0.0, 1.0), device);
    move || {
        let _ = net.forward(x.clone()).into_data();
    }
}

/// One call of the engine on a random batch.
fn engine_forward(net: &FastNet, batch: usize) -> impl FnMut() + '_ {
    let mut x = Act::zeros(6, batch, 200);
    let mut rng = inertial_odometry::rng::Rng::new(1, 2, 3);
    x.data.iter_mut().for_each(|v| *v = rng.normal() as f32);
    move || {
        let _ = net.forward(&x);
    }
}

/// Median seconds of one optimiser step at batch 128, from fresh weights on the training device.
fn train_step(mut net: VelocityNet, quick: bool) -> f64 {
    let device = training_device();
    let mut optim = AdamConfig::new().init();
    let x = Tensor::<3>::random([128, 6, 200], Distribution::Normal(0.0, 1.0), &device);
    let y = Tensor::<2>::random([128, 2], Distribution::Normal(0.0, 1.0), &device);
    let mut steps = Vec::new();
    for i in 0..if quick { 3 } else { 6 } {
        let start = Instant::now();
        let loss = MseLoss::new().forward(net.forward(x.clone()), y.clone(), Reduction::Mean);
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(1e-4, net, grads);
        // The first step allocates the optimiser's moments: not timed.
        if i > 0 {
            steps.push(start.elapsed().as_secs_f64());
        }
    }
    steps.sort_by(f64::total_cmp);
    percentile(&steps, 0.5)
}

/// Both networks with seeded random weights.
fn networks(device: &Device) -> [(&'static str, VelocityNet); 2] {
    device.seed(1);
    [
        (
            "RoNIN-ResNet",
            VelocityNet::RoninResNet(RoninResNetConfig::new().init(device)),
        ),
        (
            "Res2Net-CBAM",
            VelocityNet::Res2NetCbam(Res2NetCbamConfig::new().init(device)),
        ),
    ]
}

#[allow(deprecated)]
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let measured = limit::measure(thread_count());
    if args.iter().any(|a| a == "limit") {
        println!("{:.1}", measured.map_or(0.0, |l| l.all_threads));
        return;
    }
    if args.iter().any(|a| a == "train") {
        println!("| network | runtime | threads | training step, batch 128 |");
        println!("| --- | --- | --- | --- |");
        for (name, net) in networks(&training_device()) {
            let step = train_step(net, quick);
            println!(
                "| {name} | burn-flex autodiff | {} | {step:.2} s |",
                threads()
            );
        }
        return;
    }
    // `engine`: the engine's rows only (quick iterations on its kernels).
    let mut backends = if args.iter().any(|a| a == "engine") {
        Vec::new()
    } else {
        vec![("burn-flex", Device::flex())]
    };
    if args.iter().any(|a| a == "ndarray") {
        backends.push(("burn-ndarray", Device::ndarray()));
    }
    match measured {
        Some(l) => println!(
            "FMA limit, measured: {} threads {:.1} GFLOP/s (clock {:.2} GHz, {:.2} 8-lane FMAs a \
             cycle a thread; one thread {:.1})\n",
            l.threads,
            l.all_threads,
            l.ghz,
            l.fma_units(),
            l.one_thread
        ),
        None => println!("FMA limit: not measured (no AVX2 and FMA)\n"),
    }
    println!(
        "| network | runtime | threads | batch 1 median | batch 1 p99 | batch 64 | batch 1 of the \
         FMA limit | batch 64 of the FMA limit |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let nets = networks(&Device::flex()).map(|(name, net)| {
        let net = net.fold();
        let limit = Limit {
            flops: FastNet::new(&net, Options::default())
                .flops_per_window(200)
                .unwrap_or(0) as f64,
            gflops: measured.map(|l| l.all_threads),
        };
        (name, net, limit)
    });
    for (name, net, limit) in &nets {
        // Every kernel this CPU has; bf16 products only exist on the AVX-512 one.
        for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
            for precision in [Precision::Auto, Precision::F32] {
                if precision == Precision::Auto && kernel != Kernel::Avx512 {
                    continue;
                }
                let runtime = match precision {
                    Precision::F32 if kernel == Kernel::Avx512 => format!("engine {kernel} f32"),
                    _ => format!("engine {kernel}"),
                };
                let fast = FastNet::new(net, Options { kernel, precision });
                bench(name, &runtime, |b| engine_forward(&fast, b), limit, quick);
            }
        }
    }
    for (backend, device) in backends {
        for (name, net, limit) in &nets {
            // Weights made on flex move to the backend under test.
            let net = net.clone().to_device(&device);
            bench(
                name,
                backend,
                |b| burn_forward(&net, &device, b),
                limit,
                quick,
            );
        }
    }
}
