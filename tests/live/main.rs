//! The integration tests over loopback DDS: the node against rclpy, Cyclone DDS and
//! ros2-client peers, its errors, SROS2, and the soak. All are in the full tier (`bash scripts/test.sh`): they need the
//! Python peers in `.venv`, and each takes a domain id of its own.

#[path = "../common/mod.rs"]
mod common;

mod node;
mod player;
mod soak;
mod sros2;

/// The soak measures delivery and memory, which other nodes on the same cores disturb: it
/// holds this for writing and runs alone, the node tests hold it for reading, side by side.
static CORES: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn cores_shared() -> std::sync::RwLockReadGuard<'static, ()> {
    CORES
        .read()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn cores_alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    CORES
        .write()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}
