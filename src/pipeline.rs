//! The pure pipeline: IMU samples in, velocities and poses out. It knows nothing of DDS or MCAP;
//! the node and the bag replay both drive it, so what replay measures is what the node publishes.

use nalgebra::{UnitQuaternion, Vector2};
use serde::{Deserialize, Serialize};

use crate::align::AlignedSample;
use crate::imu::ImuSample;
use crate::integrate::Integrator;
use crate::resample::{Continuity, Resampler, Windower};
use crate::velocity::VelocitySource;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Model rate the input is resampled to, Hz.
    pub rate_hz: f64,
    /// Samples per window (1 s at 200 Hz).
    pub window: usize,
    /// Samples between windows: one velocity every `stride / rate_hz` s.
    pub stride: usize,
    /// A hole in the IMU stamps longer than this ends the window; the stream restarts after it, s.
    pub max_gap: f64,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            rate_hz: 200.0,
            window: 200,
            stride: 10,
            max_gap: 0.25,
        }
    }
}

/// One output of the pipeline: the state at the centre of one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The window's centre, the time this output describes (its ROS stamp).
    pub stamp_ns: i64,
    pub window_first_ns: i64,
    pub window_last_ns: i64,
    /// Mean horizontal velocity over the window, world (`odom`) frame, m/s.
    pub velocity: Vector2<f64>,
    /// Integrated horizontal position, `odom` frame, m.
    pub position: Vector2<f64>,
    /// Body -> world at the window centre (the game rotation vector).
    pub orientation: UnitQuaternion<f64>,
    /// Path length integrated so far, m.
    pub distance: f64,
}

/// What happened to one pushed sample; drivers log these and count them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    Accepted,
    /// NaN or infinite value in any field.
    DroppedNonFinite,
    /// The message carries no orientation (covariance[0] == -1 or a zero quaternion).
    DroppedNoOrientation,
    /// Stamp not after the previous accepted sample (duplicate or out of order).
    DroppedOutOfOrder,
    /// Accepted after a hole of this many seconds: the window restarted, position held.
    AcceptedAfterGap(f64),
}

/// Counts of [`Outcome`]s, for the logs and the replay summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    pub accepted: u64,
    pub non_finite: u64,
    pub no_orientation: u64,
    pub out_of_order: u64,
    pub gaps: u64,
}

impl Counters {
    fn count(&mut self, o: Outcome) {
        match o {
            Outcome::Accepted => self.accepted += 1,
            Outcome::AcceptedAfterGap(_) => {
                self.accepted += 1;
                self.gaps += 1;
            }
            Outcome::DroppedNonFinite => self.non_finite += 1,
            Outcome::DroppedNoOrientation => self.no_orientation += 1,
            Outcome::DroppedOutOfOrder => self.out_of_order += 1,
        }
    }

    pub fn dropped(&self) -> u64 {
        self.non_finite + self.no_orientation + self.out_of_order
    }
}

pub struct Pipeline {
    resampler: Resampler,
    windower: Windower,
    source: Box<dyn VelocitySource>,
    integrator: Integrator,
    counters: Counters,
    grid: Vec<AlignedSample>,
}

impl Pipeline {
    pub fn new(config: &PipelineConfig, source: Box<dyn VelocitySource>) -> Self {
        Pipeline {
            resampler: Resampler::new(config.rate_hz, config.max_gap),
            windower: Windower::new(config.window, config.stride),
            source,
            integrator: Integrator::default(),
            counters: Counters::default(),
            grid: Vec::new(),
        }
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Feeds one IMU sample; appends the estimates it completes to `out`.
    pub fn push(&mut self, sample: &ImuSample, out: &mut Vec<Estimate>) -> Outcome {
        self.grid.clear();
        let outcome = self.accept(sample);
        self.counters.count(outcome);
        for s in self.grid.drain(..) {
            let Some(window) = self.windower.push(s) else {
                continue;
            };
            let velocity = self.source.velocity(&window);
            let stamp_ns = window.centre_ns();
            let position = self.integrator.step(stamp_ns, velocity);
            out.push(Estimate {
                stamp_ns,
                window_first_ns: window.first_ns(),
                window_last_ns: window.last_ns(),
                velocity,
                position,
                orientation: window.samples[window.samples.len() / 2].orientation,
                distance: self.integrator.distance(),
            });
        }
        outcome
    }

    fn accept(&mut self, sample: &ImuSample) -> Outcome {
        if !sample.is_finite() {
            return Outcome::DroppedNonFinite;
        }
        let Some(orientation) = sample.orientation else {
            return Outcome::DroppedNoOrientation;
        };
        let aligned = AlignedSample::new(sample.stamp_ns, sample.gyro, sample.accel, orientation);
        match self.resampler.push(aligned, &mut self.grid) {
            Err(_) => Outcome::DroppedOutOfOrder,
            Ok(Continuity::Continuous) => Outcome::Accepted,
            Ok(Continuity::Gap { seconds }) => {
                self.windower.reset();
                self.source.reset();
                self.integrator.hold();
                Outcome::AcceptedAfterGap(seconds)
            }
        }
    }
}
