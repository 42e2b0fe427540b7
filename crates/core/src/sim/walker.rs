//! The walker: a route of walking legs, turns and stops, and the trunk's motion at the step
//! frequency. Speed and heading follow their targets through critically damped second-order
//! filters, so the trajectory is smooth enough to differentiate twice into accelerations.

use std::f64::consts::{PI, TAU};

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WalkerConfig {
    /// Walking speeds are drawn per leg from [speed_min, speed_max], m/s.
    pub speed_min: f64,
    pub speed_max: f64,
    /// Chance that a leg is a stop (1.5-4 s standing) instead of a walk.
    pub stop_probability: f64,
    /// The walker turns back towards the start when farther than this, m (the shared recordings
    /// loop inside a 5 x 6 m room).
    pub area_radius: f64,
}

impl Default for WalkerConfig {
    fn default() -> Self {
        WalkerConfig {
            speed_min: 0.5,
            speed_max: 1.2,
            stop_probability: 0.1,
            area_radius: 3.0,
        }
    }
}

/// Where the gait is: phase in steps (one step per unit) and how developed it is (0 standing,
/// 1 walking), which the carry modes use for arm and leg swing.
#[derive(Debug, Clone, Copy)]
pub struct Gait {
    pub phase: f64,
    pub amplitude: f64,
    pub step_frequency: f64,
    /// The trunk's vertical bounce now, m (a held phone is partly isolated from it).
    pub bounce: f64,
}

/// The trunk's pose: x forward, y left, z up, in the world frame.
#[derive(Debug, Clone, Copy)]
pub struct TrunkPose {
    pub position: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
    pub gait: Gait,
}

/// Step frequency grows with speed (about 1.85 Hz at 1.2 m/s, step length ~0.65 m).
pub fn step_frequency(speed: f64) -> f64 {
    (0.95 + 0.75 * speed).clamp(1.3, 2.8)
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// A critically damped second-order follower: smooth value, rate and acceleration.
#[derive(Debug, Clone, Copy)]
struct Follower {
    value: f64,
    rate: f64,
    omega: f64,
}

impl Follower {
    fn step(&mut self, target: f64, dt: f64) {
        let accel = self.omega * self.omega * (target - self.value) - 2.0 * self.omega * self.rate;
        self.rate += accel * dt;
        self.value += self.rate * dt;
    }
}

pub struct Walker {
    config: WalkerConfig,
    rng: Rng,
    position: Vector2<f64>,
    speed: Follower,
    heading: Follower,
    target_speed: f64,
    target_heading: f64,
    leg_left: f64,
    phase: f64,
}

impl Walker {
    pub fn new(config: &WalkerConfig, rng: Rng) -> Self {
        let mut w = Walker {
            config: config.clone(),
            rng,
            position: Vector2::zeros(),
            speed: Follower {
                value: 0.0,
                rate: 0.0,
                omega: 2.5,
            },
            heading: Follower {
                value: 0.0,
                rate: 0.0,
                omega: 3.0,
            },
            target_speed: 0.0,
            target_heading: 0.0,
            leg_left: 0.0,
            phase: 0.0,
        };
        w.heading.value = w.rng.uniform(-PI, PI);
        w.target_heading = w.heading.value;
        w
    }

    fn next_leg(&mut self) {
        if self.rng.unit() < self.config.stop_probability {
            self.target_speed = 0.0;
            self.leg_left = self.rng.uniform(1.5, 4.0);
            return;
        }
        self.target_speed = self
            .rng
            .uniform(self.config.speed_min, self.config.speed_max);
        self.leg_left = self.rng.uniform(2.0, 6.0);
        let turn = self.rng.uniform(30f64.to_radians(), 150f64.to_radians());
        let sign = if self.rng.unit() < 0.5 { -1.0 } else { 1.0 };
        let mut heading = self.target_heading + sign * turn;
        if self.position.norm() > self.config.area_radius {
            // Head back towards the start, give or take 30 degrees, turning the short way.
            let home = (-self.position.y).atan2(-self.position.x)
                + self.rng.uniform(-30f64.to_radians(), 30f64.to_radians());
            let delta = (home - self.target_heading + PI).rem_euclid(TAU) - PI;
            heading = self.target_heading + delta;
        }
        self.target_heading = heading;
    }

    /// Advances the route by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        self.leg_left -= dt;
        if self.leg_left <= 0.0 {
            self.next_leg();
        }
        self.speed.step(self.target_speed, dt);
        self.heading.step(self.target_heading, dt);
        let v = self.speed.value.max(0.0);
        let h = self.heading.value;
        self.position += v * dt * Vector2::new(h.cos(), h.sin());
        self.phase += step_frequency(v) * dt;
    }

    /// The trunk now: the route's point plus the vertical bounce and fore-aft surge at the step
    /// frequency, the lateral sway and the trunk's yaw and roll at half of it (one stride).
    pub fn trunk(&self) -> TrunkPose {
        let v = self.speed.value.max(0.0);
        let amplitude = smoothstep((v - 0.15) / 0.5);
        let step = TAU * self.phase;
        let stride = PI * self.phase;
        // A second harmonic (a third of the fundamental in acceleration): heel strikes are sharper
        // than push-offs.
        let bounce =
            amplitude * (0.004 + 0.008 * v) * (step.cos() + 0.08 * (2.0 * step + 0.5).cos());
        let surge = -amplitude * 0.012 * step.sin();
        let sway = amplitude * 0.015 * stride.sin();
        let heading = self.heading.value;
        let forward = Vector2::new(heading.cos(), heading.sin());
        let left = Vector2::new(-heading.sin(), heading.cos());
        let xy = self.position + surge * forward + sway * left;
        let yaw = heading + amplitude * 3f64.to_radians() * stride.sin();
        let roll = amplitude * 2f64.to_radians() * stride.cos();
        let pitch = amplitude * 1.5f64.to_radians() * step.sin();
        TrunkPose {
            position: Vector3::new(xy.x, xy.y, 1.0 + bounce),
            orientation: UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            gait: Gait {
                phase: self.phase,
                amplitude,
                step_frequency: step_frequency(v),
                bounce,
            },
        }
    }

    pub fn speed(&self) -> f64 {
        self.speed.value
    }

    pub fn position(&self) -> Vector2<f64> {
        self.position
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walks_at_the_configured_speeds_and_stays_near_the_start() {
        let config = WalkerConfig::default();
        let mut w = Walker::new(&config, Rng::new(3, 0, 0));
        let dt = 1e-3;
        let (mut moving, mut speed_sum, mut farthest) = (0usize, 0.0, 0.0f64);
        for _ in 0..300_000 {
            w.step(dt);
            if w.speed() > 0.5 {
                moving += 1;
                speed_sum += w.speed();
            }
            farthest = farthest.max(w.position().norm());
        }
        let mean = speed_sum / moving as f64;
        assert!(moving > 200_000, "walking {moving} of 300000 ms");
        assert!((0.6..1.1).contains(&mean), "mean walking speed {mean}");
        assert!(
            farthest < 3.0 * config.area_radius,
            "went {farthest} m away"
        );
    }
}
