//! The CPU's physical limit for the benchmarks' "fraction of the limit": its clock and its
//! peak f32 FMA throughput, both measured, since `lscpu` shows neither a VM's boost clock nor
//! how many FMA units a core has, nor whether two vCPUs share one core.

use std::time::Instant;

/// What one measurement found.
#[derive(Debug, Clone, Copy)]
pub struct Limit {
    /// The core clock while busy, GHz: a chain of dependent integer adds, one a cycle.
    pub ghz: f64,
    /// Peak f32 multiply-adds on one thread, GFLOP/s (2 a multiply-add): independent 8-lane
    /// FMA chains, no memory.
    pub one_thread: f64,
    /// The same on `threads` threads at once.
    pub all_threads: f64,
    pub threads: usize,
}

impl Limit {
    /// FMAs a cycle a thread, in 8-lane instructions: the FMA units a core gives one thread
    /// (2 on Zen 3 and on Intel cores since Haswell).
    pub fn fma_units(&self) -> f64 {
        self.one_thread / (self.ghz * 8.0 * 2.0)
    }
}

/// Measures the limit with `threads` threads (the best of a few tries of each), or `None` on a
/// CPU without AVX2 and FMA.
pub fn measure(threads: usize) -> Option<Limit> {
    if !has_fma() {
        return None;
    }
    let ghz = best_of(clock_ghz_once);
    let one_thread = best_of(fma_gflops_once);
    let threads = threads.max(1);
    let all_threads = best_of(|| {
        std::thread::scope(|s| {
            let runs: Vec<_> = (0..threads).map(|_| s.spawn(fma_gflops_once)).collect();
            runs.into_iter()
                .map(|r| r.join().unwrap_or(0.0))
                .sum::<f64>()
        })
    });
    Some(Limit {
        ghz,
        one_thread,
        all_threads,
        threads,
    })
}

fn best_of(mut f: impl FnMut() -> f64) -> f64 {
    (0..5).map(|_| f()).fold(0.0, f64::max)
}

#[cfg(target_arch = "x86_64")]
fn has_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

#[cfg(not(target_arch = "x86_64"))]
fn has_fma() -> bool {
    false
}

/// 8 dependent adds an iteration: 8 cycles, whatever the loop counter does beside them.
#[cfg(target_arch = "x86_64")]
fn clock_ghz_once() -> f64 {
    const ITERATIONS: u64 = 20_000_000;
    let (mut x, mut n) = (0u64, ITERATIONS);
    let start = Instant::now();
    // SAFETY: register arithmetic only; no memory, no stack.
    unsafe {
        std::arch::asm!(
            "2:",
            "add {x}, 1",
            "add {x}, 1",
            "add {x}, 1",
            "add {x}, 1",
            "add {x}, 1",
            "add {x}, 1",
            "add {x}, 1",
            "add {x}, 1",
            "dec {n}",
            "jnz 2b",
            x = inout(reg) x,
            n = inout(reg) n,
            options(nomem, nostack),
        );
    }
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box((x, n));
    (ITERATIONS * 8) as f64 / seconds / 1e9
}

#[cfg(not(target_arch = "x86_64"))]
fn clock_ghz_once() -> f64 {
    0.0
}

fn fma_gflops_once() -> f64 {
    const ITERATIONS: u64 = 20_000_000;
    let start = Instant::now();
    let sink = fma_chains(ITERATIONS);
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(sink);
    (ITERATIONS * CHAINS as u64 * 8 * 2) as f64 / seconds / 1e9
}

/// Independent accumulators: enough to cover the FMA latency (4-5 cycles) on two units.
const CHAINS: usize = 12;

#[cfg(target_arch = "x86_64")]
fn fma_chains(iterations: u64) -> f32 {
    if !has_fma() {
        return 0.0;
    }
    // SAFETY: AVX2 and FMA were detected just above.
    unsafe { fma_chains_avx2(iterations) }
}

#[cfg(not(target_arch = "x86_64"))]
fn fma_chains(_iterations: u64) -> f32 {
    0.0
}

/// `CHAINS` accumulators (ymm0-11) of FMAs on zeros (ymm12, ymm13), in assembly so that the
/// compiler cannot fold them away.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains_avx2(iterations: u64) -> f32 {
    let mut n = iterations;
    // SAFETY: register arithmetic only on the registers declared clobbered; no memory, no stack.
    unsafe {
        std::arch::asm!(
            "vxorps ymm0, ymm0, ymm0",
            "vxorps ymm1, ymm1, ymm1",
            "vxorps ymm2, ymm2, ymm2",
            "vxorps ymm3, ymm3, ymm3",
            "vxorps ymm4, ymm4, ymm4",
            "vxorps ymm5, ymm5, ymm5",
            "vxorps ymm6, ymm6, ymm6",
            "vxorps ymm7, ymm7, ymm7",
            "vxorps ymm8, ymm8, ymm8",
            "vxorps ymm9, ymm9, ymm9",
            "vxorps ymm10, ymm10, ymm10",
            "vxorps ymm11, ymm11, ymm11",
            "vxorps ymm12, ymm12, ymm12",
            "vxorps ymm13, ymm13, ymm13",
            "2:",
            "vfmadd231ps ymm0, ymm12, ymm13",
            "vfmadd231ps ymm1, ymm12, ymm13",
            "vfmadd231ps ymm2, ymm12, ymm13",
            "vfmadd231ps ymm3, ymm12, ymm13",
            "vfmadd231ps ymm4, ymm12, ymm13",
            "vfmadd231ps ymm5, ymm12, ymm13",
            "vfmadd231ps ymm6, ymm12, ymm13",
            "vfmadd231ps ymm7, ymm12, ymm13",
            "vfmadd231ps ymm8, ymm12, ymm13",
            "vfmadd231ps ymm9, ymm12, ymm13",
            "vfmadd231ps ymm10, ymm12, ymm13",
            "vfmadd231ps ymm11, ymm12, ymm13",
            "dec {n}",
            "jnz 2b",
            n = inout(reg) n,
            out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _,
            out("ymm4") _, out("ymm5") _, out("ymm6") _, out("ymm7") _,
            out("ymm8") _, out("ymm9") _, out("ymm10") _, out("ymm11") _,
            out("ymm12") _, out("ymm13") _,
            options(nomem, nostack),
        );
    }
    n as f32
}
