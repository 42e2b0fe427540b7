//! Pedestrian dead reckoning, the paper's step-and-heading baseline: steps detected as peaks of
//! the low-passed accelerometer magnitude, a fixed step length, heading from the orientation.
//!
//! It is a velocity source like the networks: a window's velocity is the steps whose peaks fall
//! inside it times the step length, over the window's duration, so integrating the stream of
//! overlapping windows moves the track by exactly one step length per step.

use std::collections::VecDeque;
use std::f64::consts::FRAC_1_SQRT_2;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::align::AlignedSample;
use crate::resample::Window;
use crate::velocity::VelocitySource;

/// Standard gravity, m/s^2.
const GRAVITY: f64 = 9.80665;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PdrConfig {
    /// Metres per detected step (the paper's 0.67 m).
    pub step_length: f64,
    /// A step peak must exceed gravity by this much after filtering, m/s^2.
    pub peak_threshold: f64,
    /// Steps closer than this are one step, s (running cadence stays above it).
    pub min_step_interval: f64,
    /// Low-pass cut-off applied to |accel| before peak search, Hz.
    pub lowpass_hz: f64,
}

impl Default for PdrConfig {
    fn default() -> Self {
        PdrConfig {
            step_length: 0.67,
            peak_threshold: 0.5,
            min_step_interval: 0.3,
            lowpass_hz: 2.0,
        }
    }
}

/// Second-order Butterworth low-pass (RBJ biquad), causal so the node can run it live.
#[derive(Debug, Clone)]
struct LowPass {
    b: [f64; 3],
    a: [f64; 2],
    x: [f64; 2],
    y: [f64; 2],
    primed: bool,
}

impl LowPass {
    fn new(cutoff_hz: f64, rate_hz: f64) -> Self {
        let w0 = 2.0 * std::f64::consts::PI * cutoff_hz / rate_hz;
        let alpha = w0.sin() / (2.0 * FRAC_1_SQRT_2);
        let c = w0.cos();
        let a0 = 1.0 + alpha;
        LowPass {
            b: [(1.0 - c) / 2.0 / a0, (1.0 - c) / a0, (1.0 - c) / 2.0 / a0],
            a: [-2.0 * c / a0, (1.0 - alpha) / a0],
            x: [0.0; 2],
            y: [0.0; 2],
            primed: false,
        }
    }

    fn step(&mut self, x: f64) -> f64 {
        if !self.primed {
            // Start in steady state so the first samples do not ring.
            self.x = [x; 2];
            self.y = [x; 2];
            self.primed = true;
        }
        let y = self.b[0] * x + self.b[1] * self.x[0] + self.b[2] * self.x[1]
            - self.a[0] * self.y[0]
            - self.a[1] * self.y[1];
        self.x = [x, self.x[0]];
        self.y = [y, self.y[0]];
        y
    }
}

#[derive(Debug, Clone)]
pub struct Pdr {
    config: PdrConfig,
    rate_hz: f64,
    filter: LowPass,
    /// Stamp of the newest grid sample already processed (windows overlap).
    seen_ns: Option<i64>,
    /// The last two filtered values and the sample at the middle candidate peak.
    history: Option<(f64, f64)>,
    candidate: Option<AlignedSample>,
    last_step_ns: Option<i64>,
    /// Detected steps (stamp, unit walking direction) still inside the current window.
    steps: VecDeque<(i64, Vector2<f64>)>,
}

impl Pdr {
    pub fn new(config: PdrConfig, rate_hz: f64) -> Self {
        Pdr {
            filter: LowPass::new(config.lowpass_hz, rate_hz),
            config,
            rate_hz,
            seen_ns: None,
            history: None,
            candidate: None,
            last_step_ns: None,
            steps: VecDeque::new(),
        }
    }

    fn process(&mut self, s: &AlignedSample) {
        let y = self.filter.step(s.accel.norm() - GRAVITY);
        if let Some((y2, y1)) = self.history
            && let Some(peak) = self.candidate
        {
            let min_gap = (self.config.min_step_interval * 1e9) as i64;
            let is_peak = y1 > y2 && y1 >= y && y1 > self.config.peak_threshold;
            let spaced = self
                .last_step_ns
                .is_none_or(|t| peak.stamp_ns - t >= min_gap);
            if is_peak && spaced {
                self.last_step_ns = Some(peak.stamp_ns);
                self.steps
                    .push_back((peak.stamp_ns, walking_direction(&peak)));
            }
        }
        self.history = Some(match self.history {
            Some((_, y1)) => (y1, y),
            None => (y, y),
        });
        self.candidate = Some(*s);
    }
}

/// The phone's forward axis on the horizontal plane: its top edge (device y) when held flat-ish,
/// the back camera's direction (device -z) when held upright.
fn walking_direction(s: &AlignedSample) -> Vector2<f64> {
    let top = s.orientation * Vector3::y();
    let forward = if top.z.abs() > FRAC_1_SQRT_2 {
        s.orientation * -Vector3::z()
    } else {
        top
    };
    let h = Vector2::new(forward.x, forward.y);
    let n = h.norm();
    if n > 1e-6 { h / n } else { Vector2::zeros() }
}

impl VelocitySource for Pdr {
    fn velocity(&mut self, window: &Window<'_>) -> Vector2<f64> {
        for s in window.samples {
            if self.seen_ns.is_none_or(|t| s.stamp_ns > t) {
                self.process(s);
                self.seen_ns = Some(s.stamp_ns);
            }
        }
        let span_s = window.samples.len() as f64 / self.rate_hz;
        let since = window.last_ns() - (span_s * 1e9).round() as i64;
        while self.steps.front().is_some_and(|(t, _)| *t <= since) {
            self.steps.pop_front();
        }
        let sum: Vector2<f64> = self.steps.iter().map(|(_, d)| d).sum();
        sum * self.config.step_length / span_s
    }

    fn reset(&mut self) {
        *self = Pdr::new(self.config.clone(), self.rate_hz);
    }

    fn measured_error(&self) -> Option<crate::velocity::VelocityError> {
        crate::velocity::measured(crate::velocity::Method::Pdr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::resample::Windower;
    use nalgebra::UnitQuaternion;

    /// Walking at `cadence` steps/s with the phone held flat, top edge pointing along world +y.
    fn walk(seconds: f64, cadence: f64) -> Vec<AlignedSample> {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0);
        (0..(seconds * 200.0) as i64)
            .map(|i| {
                let t = i as f64 / 200.0;
                let bounce = 2.5 * (2.0 * std::f64::consts::PI * cadence * t).sin();
                AlignedSample {
                    stamp_ns: i * 5_000_000,
                    gyro: Vector3::zeros(),
                    accel: Vector3::new(0.0, 0.0, GRAVITY + bounce),
                    orientation: q,
                }
            })
            .collect()
    }

    fn integrate(samples: &[AlignedSample]) -> Vector2<f64> {
        let mut pdr = Pdr::new(PdrConfig::default(), 200.0);
        let mut windows = Windower::new(200, 10);
        let mut p = Vector2::zeros();
        for s in samples {
            if let Some(w) = windows.push(*s) {
                p += pdr.velocity(&w) * 0.05;
            }
        }
        p
    }

    #[test]
    fn each_step_moves_one_step_length_along_the_heading() {
        // 2 steps/s for 20 s: 40 peaks, the last second's steps not yet fully integrated.
        let p = integrate(&walk(20.0, 2.0));
        assert!(p.x.abs() < 1e-9);
        let steps = p.y / 0.67;
        assert!((37.0..=40.0).contains(&steps), "{steps} steps");
    }

    #[test]
    fn standing_still_detects_no_step() {
        let p = integrate(&walk(10.0, 0.0));
        assert_eq!(p, Vector2::zeros());
    }
}
