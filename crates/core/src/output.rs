//! Pipeline estimates as ROS messages: nav_msgs/Odometry and a bounded nav_msgs/Path.
//!
//! REP-105 and robot_localization: the pose is in the `odom` frame, the twist in the child
//! (`base_link`, the phone body) frame, so the world-frame velocity is rotated into the body.

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::msgs;
use crate::pipeline::Estimate;
use crate::uncertainty::{ErrorModel, NoMeasuredError};
use crate::velocity::{VelocitySource, measured_yaw_drift};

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
    /// Standard deviation of one window's velocity error per component, m/s. 0 takes the
    /// velocity source's own measured error (a network's is in its weights' `.json`).
    pub velocity_std: f64,
    /// Orientation variance at start-up (roll, pitch, yaw), rad^2, as the game rotation vector
    /// is trusted; the yaw's grows by the measured yaw drift from there.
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
            orientation_variance: [0.01, 0.01, 0.0],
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

/// The error model the odometry of `source` reports, as `config` and the estimates' spacing
/// `interval_s` set it.
pub fn error_model(
    source: &dyn VelocitySource,
    config: &OutputConfig,
    interval_s: f64,
) -> Result<ErrorModel, NoMeasuredError> {
    ErrorModel::new(
        source.measured_error(),
        config.velocity_std,
        interval_s,
        measured_yaw_drift(),
    )
}

/// The covariances come from `model` ([`ErrorModel`]) and the motion integrated so far: the
/// twist carries its share of the drift, so that integrating the messages gives the position
/// covariance.
pub fn odometry(e: &Estimate, config: &OutputConfig, model: &ErrorModel) -> msgs::Odometry {
    let position_var = model.drift.variance(e.travel);
    let [roll, pitch, yaw] = config.orientation_variance;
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
                yaw + model
                    .yaw_variance(e.travel.seconds)
                    .unwrap_or(UNKNOWN_VARIANCE),
            ]),
        },
        twist: twist(e, model.message_twist_variance(e.velocity.norm()), model),
    }
}

/// The same twist in the base frame with one estimate's own error ([`ErrorModel::window_std`]):
/// for taking single estimates (to gate them, or to fuse one a second), not for integrating.
pub fn velocity(
    e: &Estimate,
    config: &OutputConfig,
    model: &ErrorModel,
) -> msgs::TwistWithCovarianceStamped {
    let std = model.window_std(e.velocity.norm(), e.spread);
    msgs::TwistWithCovarianceStamped {
        header: msgs::Header::new(e.stamp_ns, &config.base_frame),
        twist: twist(e, std * std, model),
    }
}

/// The velocity rotated into the body frame and the gyro, the linear part with `linear_var` on
/// every axis (which the rotation leaves as it is).
fn twist(e: &Estimate, linear_var: f64, model: &ErrorModel) -> msgs::TwistWithCovariance {
    let v = e.orientation.inverse() * Vector3::new(e.velocity.x, e.velocity.y, 0.0);
    let w_var = model.message_angular_variance().unwrap_or(UNKNOWN_VARIANCE);
    msgs::TwistWithCovariance {
        twist: msgs::Twist {
            linear: msgs::Vector3::from(&v),
            angular: msgs::Vector3::from(&e.angular_velocity),
        },
        covariance: diagonal([linear_var, linear_var, linear_var, w_var, w_var, w_var]),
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
    pub velocity: msgs::TwistWithCovarianceStamped,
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
    model: ErrorModel,
    path: PathBuilder,
}

impl Outputs {
    pub fn new(config: &OutputConfig, model: ErrorModel) -> Self {
        Outputs {
            config: config.clone(),
            model,
            path: PathBuilder::new(config),
        }
    }

    pub fn model(&self) -> &ErrorModel {
        &self.model
    }

    pub fn publishes_tf(&self) -> bool {
        self.config.publish_tf
    }

    pub fn push(&mut self, e: &Estimate) -> Published {
        Published {
            odometry: odometry(e, &self.config, &self.model),
            velocity: velocity(e, &self.config, &self.model),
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
    use crate::integrate::Travel;
    use crate::uncertainty::Drift;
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
            travel: Travel {
                seconds: 20.0,
                speed_sq: 28.8,
            },
            angular_velocity: Vector3::new(0.0, 0.0, 0.3),
            spread: 0.1,
        }
    }

    fn model(yaw_drift: Option<f64>) -> ErrorModel {
        ErrorModel {
            twist_std: 0.4,
            window: None,
            drift: Drift {
                rate: 0.02,
                speed: 0.1,
            },
            yaw_drift,
            interval_s: 0.05,
        }
    }

    #[test]
    fn twist_is_expressed_in_the_body_frame() {
        // The phone faces world +y (yaw 90 degrees) and walks along +y: body x forward.
        let config = OutputConfig::default();
        let o = odometry(&estimate(7, FRAC_PI_2), &config, &model(Some(1e-4)));
        assert!((o.twist.twist.linear.x - 1.2).abs() < 1e-12);
        assert!(o.twist.twist.linear.y.abs() < 1e-12);
        assert_eq!(o.twist.twist.angular.z, 0.3);
        assert_eq!(o.header.frame_id, "odom");
        assert_eq!(o.child_frame_id, "base_link");
        assert_eq!(o.pose.pose.position.x, 3.0);
    }

    #[test]
    fn covariances_grow_as_the_error_model_says() {
        let config = OutputConfig::default();
        let o = odometry(&estimate(7, 0.0), &config, &model(Some(1e-4)));
        // 20 s at 1.2 m/s: 0.02 * 20 + 0.1 * 28.8; yaw 1e-4 * 20; the twist's share of
        // 0.02 + 0.1 * 1.44 per 50 ms.
        assert!((o.pose.covariance[0] - 3.28).abs() < 1e-12);
        assert_eq!(o.pose.covariance[0], o.pose.covariance[7]);
        assert!((o.pose.covariance[35] - 2e-3).abs() < 1e-15);
        assert!((o.twist.covariance[0] - 3.28).abs() < 1e-12);
        assert_eq!(o.twist.covariance[14], o.twist.covariance[0]);
        assert!((o.twist.covariance[35] - 2e-3).abs() < 1e-15);
        let unmeasured = odometry(&estimate(7, 0.0), &config, &model(None));
        assert_eq!(unmeasured.twist.covariance[35], UNKNOWN_VARIANCE);
        assert_eq!(unmeasured.pose.covariance[35], UNKNOWN_VARIANCE);
    }

    #[test]
    fn the_velocity_carries_one_estimates_own_error() {
        let config = OutputConfig::default();
        let e = estimate(7, FRAC_PI_2);
        let mut m = model(Some(1e-4));
        let v = velocity(&e, &config, &m);
        assert_eq!(v.header.frame_id, "base_link");
        assert_eq!(v.twist.twist, odometry(&e, &config, &m).twist.twist);
        assert!((v.twist.covariance[0] - 0.16).abs() < 1e-12, "the constant");
        // At 1.2 m/s, its windows 0.1 m/s apart.
        m.window = Some(crate::uncertainty::WindowError {
            floor: 0.2,
            speed: 0.1,
            spread: 2.0,
        });
        let v = velocity(&e, &config, &m);
        assert!((v.twist.covariance[0] - 0.0944).abs() < 1e-12);
        assert_eq!(v.twist.covariance[7], v.twist.covariance[0]);
        assert!((v.twist.covariance[35] - 2e-3).abs() < 1e-15);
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
    fn outputs_publish_the_pose_and_its_transform() {
        let config = OutputConfig {
            publish_tf: true,
            ..Default::default()
        };
        assert_eq!(config.velocity_std, 0.0, "measured by default");
        let mut outputs = Outputs::new(&config, model(Some(1e-4)));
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
