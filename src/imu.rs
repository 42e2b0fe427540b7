//! IMU samples as the pipeline sees them: body-frame gyro and specific force plus the 6-axis
//! orientation, stamped in nanoseconds from the message header (never the wall clock).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::msgs;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Header stamp, nanoseconds since the epoch.
    pub stamp_ns: i64,
    /// Angular velocity in the body (IMU) frame, rad/s.
    pub gyro: Vector3<f64>,
    /// Specific force in the body frame, m/s^2, gravity included.
    pub accel: Vector3<f64>,
    /// Body -> world rotation (game rotation vector). `None` when the message says it has none
    /// (`orientation_covariance[0] == -1`).
    pub orientation: Option<UnitQuaternion<f64>>,
}

impl From<&msgs::Imu> for ImuSample {
    fn from(m: &msgs::Imu) -> Self {
        let v = |v: &msgs::Vector3| Vector3::new(v.x, v.y, v.z);
        let q = &m.orientation;
        // ROS stores x, y, z, w; nalgebra's constructor takes w first.
        let raw = Quaternion::new(q.w, q.x, q.y, q.z);
        let orientation = (m.orientation_covariance[0] != -1.0)
            .then(|| UnitQuaternion::try_new(raw, 1e-9))
            .flatten();
        ImuSample {
            stamp_ns: m.header.stamp.to_nanos(),
            gyro: v(&m.angular_velocity),
            accel: v(&m.linear_acceleration),
            orientation,
        }
    }
}

impl ImuSample {
    /// True when every value is finite (drivers do send NaN).
    pub fn is_finite(&self) -> bool {
        self.gyro
            .iter()
            .chain(self.accel.iter())
            .all(|v| v.is_finite())
            && self
                .orientation
                .is_none_or(|q| q.coords.iter().all(|v| v.is_finite()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message() -> msgs::Imu {
        msgs::Imu {
            header: msgs::Header {
                stamp: msgs::Time {
                    sec: 1_700_000_001,
                    nanosec: 5,
                },
                frame_id: "imu_link".into(),
            },
            orientation: msgs::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 2f64.sqrt() / 2.0,
                w: 2f64.sqrt() / 2.0,
            },
            angular_velocity: msgs::Vector3 {
                x: 0.1,
                y: 0.2,
                z: 0.3,
            },
            linear_acceleration: msgs::Vector3 {
                x: 0.0,
                y: 0.0,
                z: 9.81,
            },
            ..Default::default()
        }
    }

    #[test]
    fn converts_ros_field_order() {
        let s = ImuSample::from(&message());
        assert_eq!(s.stamp_ns, 1_700_000_001_000_000_005);
        let q = s.orientation.unwrap();
        assert!((q.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((q.axis().unwrap().z - 1.0).abs() < 1e-12);
        assert_eq!(s.gyro, Vector3::new(0.1, 0.2, 0.3));
    }

    #[test]
    fn missing_orientation_is_none() {
        let mut m = message();
        m.orientation_covariance[0] = -1.0;
        assert!(ImuSample::from(&m).orientation.is_none());
        let mut m = message();
        m.orientation = msgs::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(ImuSample::from(&m).orientation.is_none());
    }
}
