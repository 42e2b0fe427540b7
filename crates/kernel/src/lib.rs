//! The inference engine's matrix product (`sgemm`), the helper threads it shares products out
//! over (`team`) and the CPU's measured FMA limit the benchmarks compare with (`limit`). SIMD
//! intrinsics, inline assembly and the team's borrowed job pointer need `unsafe`; they live
//! here, apart, so that the main crate can forbid it.

pub mod limit;
pub mod sgemm;
mod team;
