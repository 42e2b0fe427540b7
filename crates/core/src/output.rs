//! Pipeline estimates as ROS messages: nav_msgs/Odometry and a bounded nav_msgs/Path.
//!
//! REP-105 and robot_localization: the pose is in the `odom` frame, the twist in the child
//! (`base_link`, the phone body) frame, so the world-frame velocity is rotated into the body.

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::msgs;
use crate::pipeline::Estimate;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutputConfig {
    /// Frame of the pose (`header.frame_id`).
    pub odom_frame: String,
    /// Frame of the twist (`child_frame_id`): the IMU body.
    pub base_frame: String,
    /// Poses kept in the published path (oldest dropped first).
    pub path_max_poses: usize,
    /// Seconds of stream time between two published paths.
    pub path_publish_period: f64,
    /// Standard deviation of each velocity component, m/s. 0 takes the velocity source's own
    /// measured error (a network's is in its weights' `.json`).
    pub velocity_std: f64,
    /// Horizontal position variance added per metre travelled, m^2/m.
    pub position_variance_per_metre: f64,
    /// Orientation variance (roll, pitch, yaw), rad^2, as the game rotation vector is trusted.
    pub orientation_variance: [f64; 3],
    /// Also broadcast odom -> base_link on `/tf` (off: robot_localization publishes it).
    pub publish_tf: bool,
}

impl Default for OutputConfig {
    fn default() -> Self {
        OutputConfig {
            odom_frame: "odom".into(),
            base_frame: "base_link".into(),
            path_max_poses: 1000,
            path_publish_period: 1.0,
            velocity_std: 0.0,
            position_variance_per_metre: 0.05,
            orientation_variance: [0.01, 0.01, 0.1],
            publish_tf: false,
        }
    }
}

/// Variance for a variable we do not estimate (vertical motion, angular rate): "ignore this".
const UNKNOWN_VARIANCE: f64 = 1e6;

fn diagonal(d: [f64; 6]) -> [f64; 36] {
    let mut m = [0.0; 36];
    for (i, v) in d.into_iter().enumerate() {
        m[i * 7] = v;
    }
    m
}

fn pose(e: &Estimate) -> msgs::Pose {
    msgs::Pose {
        position: msgs::Point {
            x: e.position.x,
            y: e.position.y,
            z: 0.0,
        },
        orientation: msgs::Quaternion::from(&e.orientation),
    }
}

/// The twist's standard deviation per component: `velocity_std`, or the source's measured
/// velocity RMSE spread over the two horizontal components. The same variance on every axis
/// keeps it unchanged by the rotation into the body frame (vertical velocity is taken as zero,
/// which holds for walking about as well as the horizontal estimate does).
pub fn velocity_std(
    config: &OutputConfig,
    measured_rmse: Option<f64>,
) -> Result<f64, NoMeasuredError> {
    if config.velocity_std > 0.0 {
        return Ok(config.velocity_std);
    }
    match measured_rmse {
        Some(rmse) if rmse > 0.0 => Ok(rmse * std::f64::consts::FRAC_1_SQRT_2),
        _ => Err(NoMeasuredError),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "output.velocity_std is 0 (use the measured error) but the velocity source carries no \
     measured error: set output.velocity_std"
)]
pub struct NoMeasuredError;

/// `velocity_std` is the resolved one (see [`velocity_std`]).
pub fn odometry(e: &Estimate, config: &OutputConfig, velocity_std: f64) -> msgs::Odometry {
    let v_body = e.orientation.inverse() * Vector3::new(e.velocity.x, e.velocity.y, 0.0);
    let position_var = 1e-6 + config.position_variance_per_metre * e.distance;
    let [roll, pitch, yaw] = config.orientation_variance;
    let v_var = velocity_std * velocity_std;
    msgs::Odometry {
        header: msgs::Header::new(e.stamp_ns, &config.odom_frame),
        child_frame_id: config.base_frame.clone(),
        pose: msgs::PoseWithCovariance {
            pose: pose(e),
            covariance: diagonal([
                position_var,
                position_var,
                UNKNOWN_VARIANCE,
                roll,
                pitch,
                yaw,
            ]),
        },
        twist: msgs::TwistWithCovariance {
            twist: msgs::Twist {
                linear: msgs::Vector3 {
                    x: v_body.x,
                    y: v_body.y,
                    z: v_body.z,
                },
                angular: msgs::Vector3::default(),
            },
            covariance: diagonal([
                v_var,
                v_var,
                v_var,
                UNKNOWN_VARIANCE,
                UNKNOWN_VARIANCE,
                UNKNOWN_VARIANCE,
            ]),
        },
    }
}

/// odom -> base_link for `/tf`, from the same pose as the odometry.
pub fn transform(e: &Estimate, config: &OutputConfig) -> msgs::TfMessage {
    let p = pose(e);
    msgs::TfMessage {
        transforms: vec![msgs::TransformStamped {
            header: msgs::Header::new(e.stamp_ns, &config.odom_frame),
            child_frame_id: config.base_frame.clone(),
            transform: msgs::Transform {
                translation: msgs::Vector3 {
                    x: p.position.x,
                    y: p.position.y,
                    z: p.position.z,
                },
                rotation: p.orientation,
            },
        }],
    }
}

/// What one estimate publishes.
#[derive(Debug, Clone)]
pub struct Published {
    pub odometry: msgs::Odometry,
    /// When the path is due.
    pub path: Option<msgs::Path>,
    /// When `publish_tf` is on.
    pub tf: Option<msgs::TfMessage>,
}

/// Turns estimates into messages. The node and the replay both publish through this, so the bag
/// replay writes holds what the node sends.
#[derive(Debug, Clone)]
pub struct Outputs {
    config: OutputConfig,
    velocity_std: f64,
    path: PathBuilder,
}

impl Outputs {
    /// `measured_rmse`: the velocity source's measured error, used when `velocity_std` is 0.
    pub fn new(config: &OutputConfig, measured_rmse: Option<f64>) -> Result<Self, NoMeasuredError> {
        Ok(Outputs {
            config: config.clone(),
            velocity_std: velocity_std(config, measured_rmse)?,
            path: PathBuilder::new(config),
        })
    }

    pub fn velocity_std(&self) -> f64 {
        self.velocity_std
    }

    pub fn publishes_tf(&self) -> bool {
        self.config.publish_tf
    }

    pub fn push(&mut self, e: &Estimate) -> Published {
        Published {
            odometry: odometry(e, &self.config, self.velocity_std),
            path: self.path.push(e),
            tf: self.config.publish_tf.then(|| transform(e, &self.config)),
        }
    }

    /// The path with the poses not yet published, if any (end of stream, or input paused).
    pub fn flush_path(&mut self) -> Option<msgs::Path> {
        self.path.flush()
    }
}

/// The recent trajectory, published every `path_publish_period` and bounded in length
/// (subscribers such as rclpy take ~95 ms to decode a 400 KB path).
#[derive(Debug, Clone)]
pub struct PathBuilder {
    frame: String,
    max_poses: usize,
    period_ns: i64,
    poses: VecDeque<msgs::PoseStamped>,
    last_published_ns: Option<i64>,
}

impl PathBuilder {
    pub fn new(config: &OutputConfig) -> Self {
        PathBuilder {
            frame: config.odom_frame.clone(),
            max_poses: config.path_max_poses.max(1),
            period_ns: (config.path_publish_period * 1e9) as i64,
            poses: VecDeque::new(),
            last_published_ns: None,
        }
    }

    /// Adds the estimate's pose; returns the path when one is due. After a clock jump back the
    /// path starts again (a path's poses are in time order).
    pub fn push(&mut self, e: &Estimate) -> Option<msgs::Path> {
        if self
            .poses
            .back()
            .is_some_and(|p| p.header.stamp.to_nanos() > e.stamp_ns)
        {
            self.poses.clear();
            self.last_published_ns = None;
        }
        self.poses.push_back(msgs::PoseStamped {
            header: msgs::Header::new(e.stamp_ns, &self.frame),
            pose: pose(e),
        });
        if self.poses.len() > self.max_poses {
            self.poses.pop_front();
        }
        let due = self
            .last_published_ns
            .is_none_or(|t| e.stamp_ns - t >= self.period_ns);
        due.then(|| {
            self.last_published_ns = Some(e.stamp_ns);
            self.path()
        })
    }

    /// The path as it stands, stamped with its newest pose.
    pub fn path(&self) -> msgs::Path {
        let stamp = self
            .poses
            .back()
            .map_or_else(msgs::Time::default, |p| p.header.stamp);
        msgs::Path {
            header: msgs::Header {
                stamp,
                frame_id: self.frame.clone(),
            },
            poses: self.poses.iter().cloned().collect(),
        }
    }

    /// The path, if poses were added since the last one published; counts as published.
    pub fn flush(&mut self) -> Option<msgs::Path> {
        let newest = self.poses.back()?.header.stamp.to_nanos();
        (Some(newest) != self.last_published_ns).then(|| {
            self.last_published_ns = Some(newest);
            self.path()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector2};
    use std::f64::consts::FRAC_PI_2;

    fn estimate(stamp_ns: i64, yaw: f64) -> Estimate {
        Estimate {
            stamp_ns,
            span_first_ns: stamp_ns - 500_000_000,
            span_last_ns: stamp_ns + 500_000_000,
            velocity: Vector2::new(0.0, 1.2),
            position: Vector2::new(3.0, 4.0),
            orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            distance: 10.0,
        }
    }

    #[test]
    fn twist_is_expressed_in_the_body_frame() {
        // The phone faces world +y (yaw 90 degrees) and walks along +y: body x forward.
        let o = odometry(&estimate(7, FRAC_PI_2), &OutputConfig::default(), 0.4);
        assert!((o.twist.twist.linear.x - 1.2).abs() < 1e-12);
        assert!(o.twist.twist.linear.y.abs() < 1e-12);
        assert_eq!(o.header.frame_id, "odom");
        assert_eq!(o.child_frame_id, "base_link");
        assert_eq!(o.pose.pose.position.x, 3.0);
        assert!((o.pose.covariance[0] - (1e-6 + 0.5)).abs() < 1e-12);
        assert!((o.twist.covariance[0] - 0.16).abs() < 1e-12 && o.twist.covariance[7] > 0.0);
    }

    #[test]
    fn path_is_bounded_and_published_at_its_period() {
        let config = OutputConfig {
            path_max_poses: 5,
            ..Default::default()
        };
        let mut p = PathBuilder::new(&config);
        let published: Vec<usize> = (0..60)
            .filter_map(|i| {
                p.push(&estimate(i * 50_000_000, 0.0))
                    .map(|m| m.poses.len())
            })
            .collect();
        // Due at 0 s, 1 s and 2 s of stream time.
        assert_eq!(published, vec![1, 5, 5]);
        let last = p.flush().expect("poses since 2 s are unpublished");
        assert_eq!(last.header.stamp.to_nanos(), 59 * 50_000_000);
        assert!(p.flush().is_none(), "flushed once");
    }

    #[test]
    fn path_starts_again_after_a_clock_jump_back() {
        let mut p = PathBuilder::new(&OutputConfig::default());
        for i in 0..30 {
            p.push(&estimate(100_000_000_000 + i * 50_000_000, 0.0));
        }
        let path = p
            .push(&estimate(0, 0.0))
            .expect("published at once after the jump");
        assert_eq!(path.poses.len(), 1);
        assert!(p.push(&estimate(50_000_000, 0.0)).is_none());
    }

    #[test]
    fn twist_deviation_comes_from_the_parameter_or_the_measured_error() {
        let mut config = OutputConfig::default();
        assert_eq!(config.velocity_std, 0.0, "measured by default");
        let std = velocity_std(&config, Some(0.6)).unwrap();
        assert!((std - 0.6 / 2f64.sqrt()).abs() < 1e-12);
        assert!(
            velocity_std(&config, None)
                .unwrap_err()
                .to_string()
                .contains("set output.velocity_std")
        );
        config.velocity_std = 0.3;
        assert_eq!(velocity_std(&config, None).unwrap(), 0.3);
        config.publish_tf = true;
        let mut outputs = Outputs::new(&config, None).unwrap();
        let p = outputs.push(&estimate(5, 0.0));
        let tf = p.tf.expect("tf on");
        assert_eq!(tf.transforms[0].child_frame_id, "base_link");
        assert_eq!(
            tf.transforms[0].transform.translation.x,
            p.odometry.pose.pose.position.x
        );
        assert!(p.path.is_some(), "the first path is due at once");
    }
}
