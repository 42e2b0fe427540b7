//! The pure pipeline of inertial_odometry: IMU samples in, velocities and poses out
//! ([`pipeline`]), bags read and written ([`bag`]), replayed ([`replay`]) and scored ([`eval`]).
//! It knows nothing of DDS, burn or the command line; the velocity networks come in through
//! [`velocity::VelocitySource`].

#![deny(unsafe_code)]

pub mod ahrs;
pub mod align;
pub mod bag;
pub mod eval;
pub mod imu;
pub mod integrate;
pub mod msgs;
pub mod orientation;
pub mod output;
pub mod pdr;
pub mod perturb;
pub mod pipeline;
pub mod replay;
pub mod report;
pub mod resample;
pub mod rng;
pub mod sim;
pub mod uncertainty;
pub mod velocity;
