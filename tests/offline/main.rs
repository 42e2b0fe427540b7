//! The integration tests that need no network: one binary, so burn and the rest link once.
//!
//! Tests marked `#[ignore = "full tier: ..."]` need what plain `cargo test` must not: the shared
//! recordings in `../shared/data`, the Python peers in `.venv`, or minutes of fuzzing.
//! `bash scripts/test.sh` runs them too (`--include-ignored`).

#[path = "../common/mod.rs"]
mod common;

mod bad_input;
mod cdr_roundtrip;
mod dataset;
mod fuzz;
mod import;
mod networks;
mod orientation;
mod python_peers;
mod replay;
mod robustness;
mod simulate;
mod train_resume;
