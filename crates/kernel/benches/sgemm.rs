//! GFLOP/s of each matrix kernel this CPU has, on the shapes the networks multiply, against
//! the CPU's FMA limit: `cargo bench -p inertial_odometry_kernel --bench sgemm [-- --quick]`.
//! `RAYON_NUM_THREADS` sets the threads a shared product uses.

use std::time::Instant;

use inertial_odometry_kernel::limit;
use inertial_odometry_kernel::sgemm::{Kernel, Left, Options, Packed, Precision, matmul_acc};

/// (rows of weights, depth, columns): a deep paper-network 1x1 convolution over a batch of 64
/// windows of 7 steps, a k3 convolution of RoNIN-ResNet's third stage over 64 windows of 25
/// steps, and the same two for a single window (narrow products, run transposed).
const SHAPES: [(usize, usize, usize); 4] = [
    (512, 1024, 448),
    (256, 768, 1600),
    (512, 1024, 7),
    (256, 768, 25),
];

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let threads = std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(1usize);
    let limit = limit::measure(threads);
    match limit {
        Some(l) => println!(
            "FMA limit, measured: clock {:.2} GHz; one thread {:.1} GFLOP/s ({:.2} 8-lane FMAs a \
             cycle), {} threads {:.1} GFLOP/s\n",
            l.ghz,
            l.one_thread,
            l.fma_units(),
            l.threads,
            l.all_threads
        ),
        None => println!("FMA limit: not measured (no AVX2 and FMA)\n"),
    }
    let peak = limit.map(|l| {
        if threads > 1 {
            l.all_threads
        } else {
            l.one_thread
        }
    });
    println!("| kernel | shape m x k x n | threads | GFLOP/s | of the FMA limit |");
    println!("| --- | --- | --- | --- | --- |");
    for kernel in Kernel::ALL.into_iter().filter(|k| k.available()) {
        for (m, k, n) in SHAPES {
            let a: Vec<f32> = (0..m * k).map(|i| (i % 17) as f32 / 8.0 - 1.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| (i % 13) as f32 / 8.0 - 0.75).collect();
            let mut c = vec![0.0f32; m * n];
            let packed = Packed::new(
                &a,
                m,
                k,
                Options {
                    kernel,
                    precision: Precision::F32,
                },
            );
            let flops = 2.0 * (m * k * n) as f64;
            // At least 0.3 s (1 s unless quick) of products, after one warm-up.
            let budget = if quick { 0.3 } else { 1.0 };
            let run = |c: &mut Vec<f32>| {
                matmul_acc(c, Left::Packed(&packed), &b, m, k, n, kernel, threads > 1)
            };
            run(&mut c);
            let (start, mut reps) = (Instant::now(), 0u32);
            while start.elapsed().as_secs_f64() < budget {
                run(&mut c);
                reps += 1;
            }
            let gflops = flops * reps as f64 / start.elapsed().as_secs_f64() / 1e9;
            let share = peak.map_or("-".into(), |p| format!("{:.0} %", 100.0 * gflops / p));
            println!("| {kernel} | {m} x {k} x {n} | {threads} | {gflops:.1} | {share} |");
        }
    }
}
