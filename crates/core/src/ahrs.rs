//! A 6-axis AHRS (Mahony-class complementary filter: gyro integration, tilt corrected towards the
//! accelerometer's gravity, no magnetometer) for IMUs that publish no orientation. It plays the
//! game rotation vector's part: roll and pitch held by gravity, yaw free to start anywhere and
//! drift, as the shared bags' own orientation (x-io Fusion, gain 0.5) does.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::imu::GRAVITY;

/// The filter's tuning (parameters `pipeline.ahrs.*`); the defaults hold for phones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AhrsConfig {
    /// Proportional gain pulling the tilt towards gravity, 1/s.
    pub gain: f64,
    /// Gain while the filter settles (the first `settle_time` s, and after a reset), 1/s.
    pub settle_gain: f64,
    pub settle_time: f64,
    /// Corrections are skipped while the specific force is further than this from gravity's
    /// direction as the filter sees it (the walker is accelerating), degrees.
    pub rejection_deg: f64,
}

impl Default for AhrsConfig {
    fn default() -> Self {
        AhrsConfig {
            gain: 0.5,
            settle_gain: 10.0,
            settle_time: 2.0,
            rejection_deg: 10.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Ahrs {
    config: AhrsConfig,
    /// Longer steps than this are holes in the stream: not integrated, the tilt settles again.
    max_step_ns: i64,
    orientation: Option<UnitQuaternion<f64>>,
    last_ns: i64,
    settled_ns: i64,
}

impl Ahrs {
    pub fn new(config: &AhrsConfig, max_step_s: f64) -> Self {
        Ahrs {
            config: config.clone(),
            max_step_ns: (max_step_s * 1e9) as i64,
            orientation: None,
            last_ns: 0,
            settled_ns: 0,
        }
    }

    /// Body -> world after this sample (gyro rad/s, specific force m/s^2, both body frame).
    /// `None` until a sample's specific force can say where gravity is. A stamp slightly before
    /// the last one (out of order) changes nothing.
    pub fn update(
        &mut self,
        stamp_ns: i64,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
    ) -> Option<UnitQuaternion<f64>> {
        let measured_up = accel
            .try_normalize(1e-9)
            .filter(|_| (0.3..3.0).contains(&(accel.norm() / GRAVITY)));
        let Some(q) = self.orientation else {
            // Start level with the measured gravity, yaw zero.
            let up = measured_up?;
            let q = UnitQuaternion::rotation_between(&up, &Vector3::z()).unwrap_or_else(|| {
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
            });
            self.orientation = Some(q);
            self.last_ns = stamp_ns;
            self.settled_ns = stamp_ns + (self.config.settle_time * 1e9) as i64;
            return self.orientation;
        };
        let step = stamp_ns - self.last_ns;
        if step <= 0 && -step <= self.max_step_ns {
            return self.orientation;
        }
        self.last_ns = stamp_ns;
        let mut rate = *gyro;
        if step.abs() > self.max_step_ns {
            // Across a hole (or a clock jump back) the yaw is kept as it was; gravity sets the
            // tilt again.
            rate = Vector3::zeros();
            self.settled_ns = stamp_ns + (self.config.settle_time * 1e9) as i64;
        }
        let settling = stamp_ns < self.settled_ns;
        if let Some(up) = measured_up {
            // Gravity's direction (up) in the body frame as the filter has it.
            let estimated = q.inverse() * Vector3::z();
            let angle = up.dot(&estimated).clamp(-1.0, 1.0).acos().to_degrees();
            if settling || angle <= self.config.rejection_deg {
                let gain = if settling {
                    self.config.settle_gain
                } else {
                    self.config.gain
                };
                // Turning the body about up x estimated moves the estimate towards the measurement.
                rate += gain * up.cross(&estimated);
            }
        }
        let dt = step.clamp(0, self.max_step_ns) as f64 * 1e-9;
        let q = q * UnitQuaternion::from_scaled_axis(rate * dt);
        self.orientation = Some(q);
        Some(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tilt(q: &UnitQuaternion<f64>, truth: &UnitQuaternion<f64>) -> f64 {
        let up = |q: &UnitQuaternion<f64>| q.inverse() * Vector3::z();
        up(q).angle(&up(truth)).to_degrees()
    }

    #[test]
    fn starts_level_with_gravity_and_holds_a_still_phone() {
        let truth = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        let specific_force = truth.inverse() * Vector3::new(0.0, 0.0, GRAVITY);
        let mut ahrs = Ahrs::new(&AhrsConfig::default(), 0.25);
        let mut q = None;
        for i in 0..2000 {
            q = ahrs.update(i * 5_000_000, &Vector3::zeros(), &specific_force);
        }
        assert!(tilt(&q.unwrap(), &truth) < 0.01);
    }

    #[test]
    fn corrects_a_gyro_bias_tilt_and_follows_rotation() {
        // Rotating about the vertical at 0.5 rad/s with a 0.01 rad/s gyro bias on x: the tilt
        // stays within a degree (gravity corrects it); the yaw follows the rotation.
        let mut ahrs = Ahrs::new(&AhrsConfig::default(), 0.25);
        let (dt, rate) = (0.005, 0.5);
        let mut last = None;
        for i in 0..12_000 {
            let t = i as f64 * dt;
            let truth = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rate * t)
                * UnitQuaternion::from_euler_angles(0.2, 0.1, 0.0);
            let gyro =
                truth.inverse() * Vector3::new(0.0, 0.0, rate) + Vector3::new(0.01, 0.0, 0.0);
            let force = truth.inverse() * Vector3::new(0.0, 0.0, GRAVITY);
            last = ahrs
                .update((t * 1e9) as i64, &gyro, &force)
                .map(|q| (q, truth));
        }
        let (q, truth) = last.unwrap();
        assert!(tilt(&q, &truth) < 1.0, "tilt error {}", tilt(&q, &truth));
    }

    #[test]
    fn needs_a_plausible_gravity_to_start_and_keeps_its_yaw_across_a_hole() {
        let mut ahrs = Ahrs::new(&AhrsConfig::default(), 0.25);
        assert!(
            ahrs.update(0, &Vector3::zeros(), &Vector3::zeros())
                .is_none()
        );
        let g = Vector3::new(0.0, 0.0, GRAVITY);
        let yaw_rate = Vector3::new(0.0, 0.0, 1.0);
        ahrs.update(1, &yaw_rate, &g).unwrap();
        let before = ahrs.update(1_000_000_001, &yaw_rate, &g).unwrap();
        // A 10 s hole at 1 rad/s would turn 10 rad if integrated: it is not.
        let after = ahrs.update(11_000_000_001, &yaw_rate, &g).unwrap();
        assert!(
            before.angle_to(&after) < 0.01,
            "{}",
            before.angle_to(&after)
        );
        // Stamps that do not advance change nothing.
        assert_eq!(ahrs.update(5, &yaw_rate, &g).unwrap(), after);
    }
}
