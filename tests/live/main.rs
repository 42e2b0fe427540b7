//! The integration tests over loopback DDS: the node against rclpy and Cyclone DDS peers, its
//! errors, and the soak. All are in the full tier (`bash scripts/test.sh`): they need the
//! Python peers in `.venv`, and each takes a domain id of its own.

#[path = "../common/mod.rs"]
mod common;

mod node;
mod soak;
