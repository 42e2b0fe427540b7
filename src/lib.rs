//! Pedestrian inertial odometry from a smartphone-class IMU.
//!
//! The pure pipeline ([`pipeline`]) turns IMU samples into velocities and poses; [`replay`] drives
//! it from MCAP bags, [`node`] from a live ROS 2 topic, and [`eval`] scores it against ground
//! truth.

// Every unsafe block is in the kernel crate (`crates/kernel`).
#![deny(unsafe_code)]

pub mod cli;
pub mod import;
pub mod node;
pub mod params;
pub mod plot;
pub mod ros_args;
pub mod sources;

// The library's modules keep their paths (`inertial_odometry::replay`, `::nets`, ...) whichever
// crate of the workspace holds them.
pub use inertial_odometry_core::{
    ahrs, align, bag, eval, imu, integrate, msgs, output, pdr, perturb, pipeline, replay, report,
    resample, rng, sim, uncertainty, velocity,
};
pub use inertial_odometry_nets as nets;
pub use inertial_odometry_nets::{dataset, train};
