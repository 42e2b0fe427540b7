//! Pedestrian inertial odometry from a smartphone-class IMU.
//!
//! The pure pipeline ([`pipeline`]) turns IMU samples into velocities and poses; [`replay`] drives
//! it from MCAP bags, [`node`] from a live ROS 2 topic, and [`eval`] scores it against ground
//! truth.

pub mod ahrs;
pub mod align;
pub mod bag;
pub mod cli;
pub mod dataset;
pub mod eval;
pub mod import;
pub mod imu;
pub mod integrate;
pub mod msgs;
pub mod nets;
pub mod node;
pub mod output;
pub mod params;
pub mod pdr;
pub mod pipeline;
pub mod plot;
pub mod replay;
pub mod report;
pub mod resample;
pub mod rng;
pub mod ros_args;
pub mod sim;
pub mod train;
pub mod velocity;
