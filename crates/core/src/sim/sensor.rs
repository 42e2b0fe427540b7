//! The phone's sensors: gyro and accelerometer noise, bias and range of a smartphone MEMS IMU
//! (InvenSense MPU-6500 datasheet class, as in the Nexus 5), and a game-rotation-vector-like
//! orientation: right in tilt to a degree or so, with a yaw that starts anywhere and drifts.

use std::f64::consts::{PI, TAU};

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

use crate::imu::GRAVITY;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// Gyro white noise, rad/s/sqrt(Hz) (MPU-6500: 0.01 deg/s/sqrt(Hz)).
    pub gyro_noise_density: f64,
    /// Residual gyro bias left by the OS calibration, per axis (1 sigma), rad/s.
    pub gyro_bias: f64,
    /// Gyro bias random walk, rad/s/sqrt(s).
    pub gyro_bias_walk: f64,
    /// Accelerometer white noise, m/s^2/sqrt(Hz) (MPU-6500: 300 ug/sqrt(Hz)).
    pub accel_noise_density: f64,
    /// Accelerometer bias per axis (1 sigma), m/s^2.
    pub accel_bias: f64,
    /// Accelerometer scale error per axis (1 sigma), fraction.
    pub accel_scale: f64,
    /// Accelerometer range: readings clip at +-range, m/s^2 (the Nexus 5 clips at 2 g).
    pub accel_range: f64,
    /// Slow tilt error of the orientation (amplitude), degrees.
    pub tilt_error_deg: f64,
    /// Yaw drift of the orientation (1 sigma of a constant rate), degrees per minute.
    pub yaw_drift_deg_per_min: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            gyro_noise_density: 0.01f64.to_radians(),
            gyro_bias: 0.003,
            gyro_bias_walk: 2e-5,
            accel_noise_density: 300e-6 * GRAVITY,
            accel_bias: 0.05,
            accel_scale: 0.005,
            accel_range: 4.0 * GRAVITY,
            tilt_error_deg: 1.0,
            yaw_drift_deg_per_min: 6.0,
        }
    }
}

/// One reading, in the phone frame.
#[derive(Debug, Clone, Copy)]
pub struct Reading {
    pub gyro: Vector3<f64>,
    pub accel: Vector3<f64>,
    /// Phone -> game world (z up, yaw arbitrary).
    pub orientation: UnitQuaternion<f64>,
}

pub struct Sensor {
    config: SensorConfig,
    rng: Rng,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    accel_scale: Vector3<f64>,
    yaw0: f64,
    yaw_rate: f64,
    /// Tilt error: about a fixed horizontal axis, (frequency Hz, phase) of two slow sinusoids.
    tilt_axis: Vector3<f64>,
    tilt: [(f64, f64); 2],
    last_t: Option<f64>,
}

fn normal3(rng: &mut Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma
}

impl Sensor {
    pub fn new(config: &SensorConfig, mut rng: Rng) -> Self {
        let gyro_bias = normal3(&mut rng, config.gyro_bias);
        let accel_bias = normal3(&mut rng, config.accel_bias);
        let accel_scale = Vector3::repeat(1.0) + normal3(&mut rng, config.accel_scale);
        let yaw0 = rng.uniform(-PI, PI);
        let yaw_rate = rng.normal() * config.yaw_drift_deg_per_min.to_radians() / 60.0;
        let axis = rng.uniform(-PI, PI);
        let tilt_axis = Vector3::new(axis.cos(), axis.sin(), 0.0);
        let mut tilt = [(0.0, 0.0); 2];
        for t in &mut tilt {
            *t = (rng.uniform(1.0 / 60.0, 1.0 / 15.0), rng.uniform(0.0, TAU));
        }
        Sensor {
            config: config.clone(),
            rng,
            gyro_bias,
            accel_bias,
            accel_scale,
            yaw0,
            yaw_rate,
            tilt_axis,
            tilt,
            last_t: None,
        }
    }

    /// Reads the truth at time `t` (s): `rate` is the phone's angular velocity in its own frame,
    /// `accel` its acceleration in the world, `orientation` phone -> world. `rate_hz` sets the
    /// white noise's bandwidth (half the sample rate).
    pub fn read(
        &mut self,
        t: f64,
        rate_hz: f64,
        rate: &Vector3<f64>,
        accel: &Vector3<f64>,
        orientation: &UnitQuaternion<f64>,
    ) -> Reading {
        let dt = self.last_t.map_or(0.0, |last| (t - last).max(0.0));
        self.last_t = Some(t);
        let c = &self.config;
        self.gyro_bias += normal3(&mut self.rng, c.gyro_bias_walk * dt.sqrt());
        let bandwidth = (rate_hz / 2.0).sqrt();
        let gyro = rate + self.gyro_bias + normal3(&mut self.rng, c.gyro_noise_density * bandwidth);
        let specific_force = orientation.inverse() * (accel + Vector3::new(0.0, 0.0, GRAVITY));
        let accel = (specific_force.component_mul(&self.accel_scale)
            + self.accel_bias
            + normal3(&mut self.rng, c.accel_noise_density * bandwidth))
        .map(|v| v.clamp(-c.accel_range, c.accel_range));
        let tilt: f64 = self
            .tilt
            .iter()
            .map(|(f, p)| (TAU * f * t + p).sin())
            .sum::<f64>()
            * c.tilt_error_deg.to_radians()
            / 2.0;
        let error =
            UnitQuaternion::from_scaled_axis(Vector3::z() * (self.yaw0 + self.yaw_rate * t))
                * UnitQuaternion::from_scaled_axis(self.tilt_axis * tilt);
        // Phones deliver float32: keep the readings float32-exact as the shared bags are.
        let f32_exact = |v: Vector3<f64>| v.map(|x| x as f32 as f64);
        Reading {
            gyro: f32_exact(gyro),
            accel: f32_exact(accel),
            orientation: error * orientation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_phone_lying_face_up_reads_plus_g_on_z_and_no_rotation() {
        let config = SensorConfig {
            gyro_noise_density: 0.0,
            gyro_bias: 0.0,
            gyro_bias_walk: 0.0,
            accel_noise_density: 0.0,
            accel_bias: 0.0,
            accel_scale: 0.0,
            ..SensorConfig::default()
        };
        let mut s = Sensor::new(&config, Rng::new(1, 0, 0));
        let r = s.read(
            0.0,
            200.0,
            &Vector3::zeros(),
            &Vector3::zeros(),
            &UnitQuaternion::identity(),
        );
        assert!((r.accel - Vector3::new(0.0, 0.0, GRAVITY)).norm() < 1e-5);
        assert_eq!(r.gyro, Vector3::zeros());
        // The orientation differs from the truth by a yaw (and a small tilt), never more tilt
        // than configured.
        let up = r.orientation * Vector3::z();
        assert!(up.z > (config.tilt_error_deg.to_radians()).cos() - 1e-9);
    }

    #[test]
    fn accelerometer_clips_at_its_range() {
        let mut s = Sensor::new(&SensorConfig::default(), Rng::new(1, 0, 0));
        let r = s.read(
            0.0,
            200.0,
            &Vector3::zeros(),
            &Vector3::new(0.0, 0.0, 100.0),
            &UnitQuaternion::identity(),
        );
        assert!((r.accel.z - 4.0 * GRAVITY).abs() < 1e-4, "{}", r.accel.z);
    }
}
