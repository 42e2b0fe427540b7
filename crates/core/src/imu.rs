//! IMU samples as the pipeline sees them: body-frame gyro and specific force plus the 6-axis
//! orientation, stamped in nanoseconds from the message header (never the wall clock).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::msgs;

/// The largest stamp magnitude a `builtin_interfaces/Time` holds, ns.
const MAX_STAMP_NS: i64 = (i32::MAX as i64 + 1) * 1_000_000_000;

/// Standard gravity, m/s^2 (iOS reports accelerations in these units of g).
pub const GRAVITY: f64 = 9.80665;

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

/// The shared bags' nominal covariances (diagonal; orientation yaw uncertain), which the
/// simulator and the importers publish too: they are not calibrated noise figures.
const ORIENTATION_VARIANCE: [f64; 3] = [0.01, 0.01, 0.1];
const GYRO_VARIANCE: f64 = 1e-4;
const ACCEL_VARIANCE: f64 = 1e-2;

fn diagonal([a, b, c]: [f64; 3]) -> [f64; 9] {
    [a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0, c]
}

impl ImuSample {
    /// The `sensor_msgs/Imu` a phone driver would publish for this sample (no orientation:
    /// `orientation_covariance[0] = -1`, as ROS defines it).
    pub fn to_message(&self, frame_id: &str) -> msgs::Imu {
        let (orientation, orientation_covariance) = match &self.orientation {
            Some(q) => (msgs::Quaternion::from(q), diagonal(ORIENTATION_VARIANCE)),
            None => (msgs::Quaternion::default(), diagonal([-1.0, 0.0, 0.0])),
        };
        msgs::Imu {
            header: msgs::Header::new(self.stamp_ns, frame_id),
            orientation,
            orientation_covariance,
            angular_velocity: msgs::Vector3::from(&self.gyro),
            angular_velocity_covariance: diagonal([GYRO_VARIANCE; 3]),
            linear_acceleration: msgs::Vector3::from(&self.accel),
            linear_acceleration_covariance: diagonal([ACCEL_VARIANCE; 3]),
        }
    }

    /// True when every value is finite (drivers do send NaN) and the stamp is one a ROS header
    /// can carry (`builtin_interfaces/Time`: signed 32-bit seconds), so stamp arithmetic cannot
    /// overflow.
    pub fn is_finite(&self) -> bool {
        self.stamp_ns.unsigned_abs() <= MAX_STAMP_NS.unsigned_abs()
            && self
                .gyro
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
    fn a_sample_survives_the_trip_through_a_message() {
        let s = ImuSample::from(&message());
        assert_eq!(ImuSample::from(&s.to_message("imu_link")), s);
        let none = ImuSample {
            orientation: None,
            ..s
        };
        let m = none.to_message("imu_link");
        assert_eq!(m.orientation_covariance[0], -1.0);
        assert_eq!(ImuSample::from(&m), none);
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
