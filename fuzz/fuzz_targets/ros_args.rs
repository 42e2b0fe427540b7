#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| inertial_odometry_fuzz::ros_args(data));
