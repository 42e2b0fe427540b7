//! A synthetic pedestrian carrying a phone: the IMU messages the phone would publish and its true
//! pose, as a bag like the shared recordings. Seeded and deterministic, for tests with known truth
//! and for the demo bag.
//!
//! The walker ([`walker`]) and the phone's carry mode ([`carry`]) give the phone's pose on a
//! 1 kHz grid; its acceleration and angular rate are the pose's central differences, read by the
//! phone's sensors ([`sensor`]) at jittered sample stamps.

pub mod carry;
pub mod sensor;
pub mod walker;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

use crate::bag::{BagError, BagWriter};
use crate::imu::ImuSample;
use crate::msgs::{self, RosMessage};
use crate::rng::Rng;
use carry::{Carry, CarryMode};
use sensor::{Sensor, SensorConfig};
use walker::{Walker, WalkerConfig};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    pub seed: u64,
    /// Length of the recording, s.
    pub duration: f64,
    /// IMU sample rate, Hz (the shared phones: ~94, ~107, ~199).
    pub imu_rate: f64,
    /// Largest deviation of an IMU stamp from the uniform grid, s.
    pub jitter: f64,
    /// Ground-truth pose rate, Hz (the shared bags' mocap: 60).
    pub ground_truth_rate: f64,
    pub carry: CarryMode,
    pub walker: WalkerConfig,
    pub sensor: SensorConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            duration: 120.0,
            imu_rate: 200.0,
            jitter: 0.5e-3,
            ground_truth_rate: 60.0,
            carry: CarryMode::Texting,
            walker: WalkerConfig::default(),
            sensor: SensorConfig::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("simulate: {0}")]
    Config(String),
    #[error(transparent)]
    Bag(#[from] BagError),
}

impl SimConfig {
    fn check(&self) -> Result<(), SimError> {
        let bad = |what: &str| Err(SimError::Config(what.to_string()));
        if !(self.duration.is_finite() && self.duration > 0.0 && self.duration <= 86_400.0) {
            return bad("duration must be in (0, 86400] s");
        }
        if !(self.imu_rate.is_finite() && (10.0..=1000.0).contains(&self.imu_rate)) {
            return bad("the IMU rate must be in [10, 1000] Hz");
        }
        if !(self.jitter.is_finite() && self.jitter >= 0.0 && self.jitter < 0.4 / self.imu_rate) {
            return bad("jitter must be >= 0 and under 0.4 sample periods");
        }
        if !(self.ground_truth_rate.is_finite() && (1.0..=1000.0).contains(&self.ground_truth_rate))
        {
            return bad("the ground-truth rate must be in [1, 1000] Hz");
        }
        let w = &self.walker;
        if !(w.speed_min.is_finite() && w.speed_min > 0.0 && w.speed_max >= w.speed_min) {
            return bad("speeds must satisfy 0 < speed_min <= speed_max");
        }
        if w.speed_max > 6.0 {
            return bad("speed_max above 6 m/s is not a pedestrian");
        }
        Ok(())
    }
}

/// What the simulated phone publishes, in stamp order.
#[derive(Debug, Clone)]
#[expect(
    clippy::large_enum_variant,
    reason = "events go straight to the sink, mostly IMU ones: boxing would only add allocations"
)]
pub enum Event {
    Imu(msgs::Imu),
    GroundTruth(msgs::PoseStamped),
}

#[derive(Debug, Clone, Copy, Default)]
pub struct SimSummary {
    pub imu_messages: u64,
    pub ground_truth_messages: u64,
    /// Horizontal distance the walker covered, m.
    pub distance: f64,
}

/// Stamps start here, as in the shared bags (mocap time + 1.7e9 s).
const EPOCH_NS: i64 = 1_700_000_000_000_000_000;
/// The grid the motion is computed on, s.
const TICK: f64 = 1e-3;
/// First sample time: the central differences need a tick of history.
const START: f64 = 0.01;

/// The phone's motion at one instant: pose, world acceleration and body angular rate.
#[derive(Debug, Clone, Copy)]
struct Kinematics {
    t: f64,
    pose: Isometry3<f64>,
    accel: Vector3<f64>,
    rate: Vector3<f64>,
}

impl Kinematics {
    fn lerp(&self, other: &Kinematics, t: f64) -> Kinematics {
        let s = ((t - self.t) / (other.t - self.t)).clamp(0.0, 1.0);
        let orientation = self
            .pose
            .rotation
            .try_slerp(&other.pose.rotation, s, 1e-12)
            .unwrap_or(other.pose.rotation);
        let position = self
            .pose
            .translation
            .vector
            .lerp(&other.pose.translation.vector, s);
        Kinematics {
            t,
            pose: Isometry3::from_parts(position.into(), orientation),
            accel: self.accel.lerp(&other.accel, s),
            rate: self.rate.lerp(&other.rate, s),
        }
    }
}

fn stamp_ns(t: f64) -> i64 {
    EPOCH_NS + (t * 1e9).round() as i64
}

/// Runs the simulation, handing every message to `sink` in stamp order.
pub fn simulate<E>(
    config: &SimConfig,
    mut sink: impl FnMut(Event) -> Result<(), E>,
) -> Result<SimSummary, E>
where
    E: From<SimError>,
{
    config.check()?;
    let seed = config.seed;
    let mut walker = Walker::new(&config.walker, Rng::new(seed, 1, 0));
    let carry = Carry::new(config.carry, &mut Rng::new(seed, 2, 0));
    let mut sensor = Sensor::new(&config.sensor, Rng::new(seed, 3, 0));
    let mut stamps = Rng::new(seed, 4, 0);
    let imu_time = |k: u64, rng: &mut Rng| {
        START + k as f64 / config.imu_rate + rng.uniform(-config.jitter, config.jitter)
    };
    let (mut imu_k, mut gt_k) = (0u64, 0u64);
    let mut next_imu = imu_time(0, &mut stamps);
    let mut next_gt = START;
    let mut summary = SimSummary::default();
    let mut poses: Vec<Isometry3<f64>> = Vec::with_capacity(3);
    let mut previous: Option<Kinematics> = None;
    let mut last_xy = walker.position();
    let end = START + config.duration;
    let imu_count = (config.duration * config.imu_rate).round() as u64;
    let gt_count = (config.duration * config.ground_truth_rate).round() as u64;
    for tick in 0u64.. {
        let t = tick as f64 * TICK;
        let trunk = walker.trunk();
        let trunk_pose = Isometry3::from_parts(trunk.position.into(), trunk.orientation);
        if poses.len() == 3 {
            poses.remove(0);
        }
        poses.push(trunk_pose * carry.phone_in_trunk(t, &trunk.gait));
        walker.step(TICK);
        summary.distance += (walker.position() - last_xy).norm();
        last_xy = walker.position();
        let [before, at, after] = poses.as_slice() else {
            continue;
        };
        let p = |i: &Isometry3<f64>| i.translation.vector;
        let current = Kinematics {
            t: t - TICK,
            pose: *at,
            accel: (p(after) - 2.0 * p(at) + p(before)) / (TICK * TICK),
            rate: (before.rotation.inverse() * after.rotation).scaled_axis() / (2.0 * TICK),
        };
        if let Some(prev) = previous {
            // Every sample stamped in (prev.t, current.t], IMU and ground truth merged by time.
            loop {
                let imu_due = next_imu <= current.t && imu_k < imu_count;
                let gt_due = next_gt <= current.t && gt_k < gt_count;
                if imu_due && (!gt_due || next_imu <= next_gt) {
                    let k = prev.lerp(&current, next_imu);
                    let reading =
                        sensor.read(k.t, config.imu_rate, &k.rate, &k.accel, &k.pose.rotation);
                    let sample = ImuSample {
                        stamp_ns: stamp_ns(k.t),
                        gyro: reading.gyro,
                        accel: reading.accel,
                        orientation: Some(reading.orientation),
                    };
                    sink(Event::Imu(sample.to_message("imu_link")))?;
                    summary.imu_messages += 1;
                    imu_k += 1;
                    next_imu = imu_time(imu_k, &mut stamps);
                } else if gt_due {
                    let k = prev.lerp(&current, next_gt);
                    sink(Event::GroundTruth(msgs::PoseStamped::new(
                        stamp_ns(k.t),
                        "map",
                        &k.pose.translation.vector,
                        &k.pose.rotation,
                    )))?;
                    summary.ground_truth_messages += 1;
                    gt_k += 1;
                    next_gt = START + gt_k as f64 / config.ground_truth_rate;
                } else {
                    break;
                }
            }
        }
        previous = Some(current);
        if current.t > end + TICK {
            break;
        }
    }
    Ok(summary)
}

/// Simulates into a bag (rosbag2 directory, or bare MCAP when `out` ends in `.mcap`) with
/// `/imu` and `/ground_truth/pose`, the shared recordings' topics.
pub fn write_bag(
    config: &SimConfig,
    out: &Path,
    overwrite: bool,
) -> Result<(PathBuf, SimSummary), SimError> {
    config.check()?;
    let mut writer = BagWriter::create(out, overwrite)?;
    let imu = writer.add_topic("/imu", msgs::Imu::TYPE_NAME)?;
    let gt = writer.add_topic("/ground_truth/pose", msgs::PoseStamped::TYPE_NAME)?;
    let result = simulate(config, |event| -> Result<(), SimError> {
        match event {
            Event::Imu(m) => writer.write(imu, m.header.stamp.to_nanos() as u64, &m)?,
            Event::GroundTruth(m) => writer.write(gt, m.header.stamp.to_nanos() as u64, &m)?,
        }
        Ok(())
    });
    match result {
        Ok(summary) => Ok((writer.finish()?, summary)),
        Err(e) => {
            writer.abandon();
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn collect(config: &SimConfig) -> Vec<Event> {
        let mut events = Vec::new();
        simulate::<SimError>(config, |e| {
            events.push(e);
            Ok(())
        })
        .unwrap();
        events
    }

    fn short() -> SimConfig {
        SimConfig {
            duration: 5.0,
            ..SimConfig::default()
        }
    }

    #[test]
    fn stamps_increase_and_rates_match_the_configuration() {
        let events = collect(&short());
        let imu: Vec<i64> = events
            .iter()
            .filter_map(|e| match e {
                Event::Imu(m) => Some(m.header.stamp.to_nanos()),
                _ => None,
            })
            .collect();
        let gt = events.len() - imu.len();
        assert_eq!(imu.len(), 1000);
        assert_eq!(gt, 300);
        assert!(imu.windows(2).all(|w| w[1] > w[0]));
        let stamps: Vec<i64> = events
            .iter()
            .map(|e| match e {
                Event::Imu(m) => m.header.stamp.to_nanos(),
                Event::GroundTruth(m) => m.header.stamp.to_nanos(),
            })
            .collect();
        assert!(
            stamps.windows(2).all(|w| w[1] >= w[0]),
            "events out of order"
        );
    }

    #[test]
    fn the_same_seed_gives_the_same_recording_and_another_seed_does_not() {
        let a = collect(&short());
        let b = collect(&short());
        let c = collect(&SimConfig { seed: 2, ..short() });
        let imu = |events: &[Event]| -> Vec<msgs::Imu> {
            events
                .iter()
                .filter_map(|e| match e {
                    Event::Imu(m) => Some(m.clone()),
                    _ => None,
                })
                .collect()
        };
        assert_eq!(imu(&a), imu(&b));
        assert_ne!(imu(&a), imu(&c));
    }

    #[test]
    fn the_integrated_gyro_follows_the_true_orientation() {
        // Ground truth and IMU of the same run must agree: the gyro integrated over the run
        // reproduces the true rotation, to the noise and bias of the sensor.
        let config = SimConfig {
            duration: 20.0,
            sensor: SensorConfig {
                gyro_noise_density: 0.0,
                gyro_bias: 0.0,
                gyro_bias_walk: 0.0,
                ..SensorConfig::default()
            },
            ..SimConfig::default()
        };
        let events = collect(&config);
        let mut q = None::<UnitQuaternion<f64>>;
        let mut last_truth = None;
        let mut last_t = 0i64;
        for e in &events {
            match e {
                Event::Imu(m) => {
                    let t = m.header.stamp.to_nanos();
                    if let Some(q) = q.as_mut() {
                        let w = &m.angular_velocity;
                        let dt = (t - last_t) as f64 * 1e-9;
                        *q *= UnitQuaternion::from_scaled_axis(Vector3::new(w.x, w.y, w.z) * dt);
                    }
                    last_t = t;
                }
                Event::GroundTruth(m) => {
                    let o = &m.pose.orientation;
                    let truth = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        o.w, o.x, o.y, o.z,
                    ));
                    if q.is_none() {
                        q = Some(truth);
                    }
                    last_truth = Some(truth);
                }
            }
        }
        let error = q.unwrap().angle_to(&last_truth.unwrap()).to_degrees();
        assert!(
            error < 2.0,
            "integrated gyro is {error} degrees off the truth"
        );
    }
}
