//! Inference speed of both networks on burn's CPU backends: batch-1 latency (median, p99) and
//! batch-64 throughput. Thread count is the environment's (`RAYON_NUM_THREADS=1` for one core).
//!
//! `cargo bench --bench networks [-- --quick] [-- ndarray]`: burn-ndarray is slow enough
//! (about 0.3 s per paper-net window) that it only runs when asked.

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use inertial_odometry::nets::{Res2NetCbamConfig, RoninResNetConfig, VelocityNet};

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

fn bench(name: &str, backend: &str, net: &VelocityNet, device: &Device, quick: bool) {
    let run = |batch: usize| {
        let x = Tensor::<3>::random([batch, 6, 200], Distribution::Normal(0.0, 1.0), device);
        move || {
            let y = net.forward(x.clone());
            let _ = y.into_data();
        }
    };
    let runs = if quick { 10 } else { 50 };
    let single = time(run(1), runs);
    let batch = time(run(64), if quick { 3 } else { 10 });
    println!(
        "| {name} | {backend} | {:.2} ms | {:.2} ms | {:.0} windows/s |",
        percentile(&single, 0.5) * 1e3,
        percentile(&single, 0.99) * 1e3,
        64.0 / percentile(&batch, 0.5),
    );
}

#[allow(deprecated)]
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let mut backends = vec![("burn-flex", Device::flex())];
    if args.iter().any(|a| a == "ndarray") {
        backends.push(("burn-ndarray", Device::ndarray()));
    }
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into());
    println!("threads: {threads}");
    println!("| network | backend | batch 1 median | batch 1 p99 | batch 64 |");
    println!("| --- | --- | --- | --- | --- |");
    for (backend, device) in backends {
        device.seed(1);
        let ronin = VelocityNet::RoninResNet(RoninResNetConfig::new().init(&device)).fold();
        bench("RoNIN-ResNet", backend, &ronin, &device, quick);
        let paper = VelocityNet::Res2NetCbam(Res2NetCbamConfig::new().init(&device)).fold();
        bench("Res2Net-CBAM", backend, &paper, &device, quick);
    }
}
