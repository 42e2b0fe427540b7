//! The inference engine's matrix product (`sgemm`) and the helper threads it shares products
//! out over (`team`). SIMD intrinsics and the team's borrowed job pointer need `unsafe`; they
//! live here, apart, so that the main crate can forbid it.

pub mod sgemm;
mod team;
