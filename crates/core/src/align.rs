//! Frame alignment: body-frame vectors rotated into the gravity-aligned world frame of the game
//! rotation vector (z up, yaw arbitrary), the frame the velocity is learned and published in.

use nalgebra::{UnitQuaternion, Vector3};

/// One IMU sample expressed in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignedSample {
    pub stamp_ns: i64,
    pub gyro: Vector3<f64>,
    pub accel: Vector3<f64>,
    /// Body -> world, kept to express outputs in the body frame and for headings.
    pub orientation: UnitQuaternion<f64>,
}

impl AlignedSample {
    /// Rotates body-frame gyro and specific force by the body -> world orientation: v_w = q v_b q^-1.
    pub fn new(
        stamp_ns: i64,
        gyro_body: Vector3<f64>,
        accel_body: Vector3<f64>,
        orientation: UnitQuaternion<f64>,
    ) -> Self {
        AlignedSample {
            stamp_ns,
            gyro: orientation * gyro_body,
            accel: orientation * accel_body,
            orientation,
        }
    }

    /// The window input layout: gyro x, y, z then accel x, y, z.
    pub fn channels(&self) -> [f64; 6] {
        [
            self.gyro.x,
            self.gyro.y,
            self.gyro.z,
            self.accel.x,
            self.accel.y,
            self.accel.z,
        ]
    }
}

/// Yaw of a rotation: the heading of its image of the x axis in the horizontal plane.
pub fn yaw(q: &UnitQuaternion<f64>) -> f64 {
    let x = q * Vector3::x();
    x.y.atan2(x.x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn phone_face_up_sees_gravity_on_world_z() {
        // Phone lying face up, rotated 90 degrees about z: gravity stays on z, x goes to y.
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2);
        let s = AlignedSample::new(0, Vector3::x(), Vector3::new(0.0, 0.0, 9.81), q);
        assert!((s.accel - Vector3::new(0.0, 0.0, 9.81)).norm() < 1e-12);
        assert!((s.gyro - Vector3::y()).norm() < 1e-12);
        assert!((yaw(&q) - FRAC_PI_2).abs() < 1e-12);
    }

    #[test]
    fn upright_phone_maps_its_y_axis_to_world_up() {
        // Pitched up 90 degrees about x (held upright, as for a photo): device y points up,
        // so the accelerometer's +9.81 on y becomes +9.81 on world z.
        let q = UnitQuaternion::from_euler_angles(FRAC_PI_2, 0.0, 0.0);
        let s = AlignedSample::new(0, Vector3::zeros(), Vector3::new(0.0, 9.81, 0.0), q);
        assert!((s.accel - Vector3::new(0.0, 0.0, 9.81)).norm() < 1e-12);
    }
}
