//! Training and validation windows from bags: the replay's alignment and resampling, with
//! ground-truth velocity targets.
//!
//! The target of a window is the ground-truth mean horizontal velocity over it, the same quantity
//! `eval` scores. It is expressed in the window's own game-rotation-vector frame, using the yaw
//! between the mocap orientation and the game rotation vector at the window centre, so the drift
//! of the game rotation vector's yaw does not leak into the targets.
//!
//! A bag whose ground truth is waypoint fixes has no such targets; it gives [`Leg`]s instead:
//! the displacement between two fixes, and the windows that tile the time between them.

use std::path::Path;

use nalgebra::{Rotation2, UnitQuaternion, Vector2, Vector3};

use crate::inputs::Inputs;
use inertial_odometry_core::align::{AlignedSample, yaw};
use inertial_odometry_core::bag::{Bag, BagError, GROUND_TRUTH_MAX_GAP, Sample, Samples, Topics};
use inertial_odometry_core::eval::{GroundTruth, GtPose};
use inertial_odometry_core::imu::GRAVITY;
use inertial_odometry_core::integrate::Integrator;
use inertial_odometry_core::orientation::Orienter;
use inertial_odometry_core::perturb::slow_acceleration;
use inertial_odometry_core::pipeline::{Estimate, PipelineConfig};
use inertial_odometry_core::resample::Resampler;

/// One bag resampled to the model rate, with ground truth where it exists.
pub struct Sequence {
    pub name: String,
    pub samples: Vec<AlignedSample>,
    /// The slow part of each grid sample's world-frame acceleration, which the bounce
    /// augmentation scales around ([`slow_acceleration`]).
    slow: Vec<Vector3<f64>>,
    /// Ground-truth horizontal position at each grid sample.
    gt_position: Vec<Option<Vector2<f64>>>,
    /// Yaw from the game-rotation-vector frame to the mocap frame at each grid sample.
    gt_yaw: Vec<Option<f64>>,
    pub ground_truth: GroundTruth,
    /// Legs between consecutive fixes, when the ground truth is waypoints.
    pub legs: Vec<Leg>,
}

/// The walk between two waypoint fixes: `starts.len()` windows evenly spread over its `duration`,
/// so that their mean velocities times `duration / starts.len()` add up to its displacement (each
/// window covers its share of the leg, give or take half a window where the leg is not a whole
/// number of windows long).
#[derive(Debug, Clone, PartialEq)]
pub struct Leg {
    pub starts: Vec<usize>,
    pub duration: f64,
    /// The true displacement, map frame (an unknown yaw away from the game frame), m.
    pub displacement: Vector2<f64>,
}

impl Leg {
    /// The time each window stands for, s.
    pub fn dt(&self) -> f64 {
        self.duration / self.starts.len() as f64
    }
}

/// A window of a sequence: where it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowRef {
    pub sequence: usize,
    pub start: usize,
}

impl Sequence {
    /// Reads a bag: IMU aligned and resampled as the pipeline does, ground truth interpolated.
    pub fn load(path: &Path, topics: &Topics, config: &PipelineConfig) -> Result<Self, BagError> {
        let bag = Bag::open(path)?;
        let mut resampler = Resampler::new(config.rate_hz, config.max_gap);
        let mut orienter = Orienter::new(config.orientation_source, config.max_gap, &config.ahrs);
        let mut samples = Vec::new();
        let mut poses: Vec<GtPose> = Vec::new();
        let mut stream = Samples::new(&bag, topics)?;
        for item in stream.by_ref() {
            match item? {
                Sample::Imu(s) => {
                    // Non-finite samples are dropped before the AHRS sees them, as in the pipeline.
                    if !s.is_finite() {
                        continue;
                    }
                    let Some(q) = orienter.orient(&s) else {
                        continue;
                    };
                    let aligned = AlignedSample::new(s.stamp_ns, s.gyro, s.accel, q.orientation);
                    // Out-of-order samples are dropped as in the pipeline; windows spanning a
                    // restart after a hole are excluded by their duration (`target`).
                    let _ = resampler.push(aligned, &mut samples);
                }
                Sample::GroundTruth(pose, _) => poses.push(pose),
            }
        }
        stream.finish()?;
        let ground_truth = GroundTruth::new(poses, GROUND_TRUTH_MAX_GAP);
        let gt_position = samples
            .iter()
            .map(|s| ground_truth.position_at(s.stamp_ns))
            .collect();
        let gt_yaw = samples
            .iter()
            .map(|s| {
                let q: UnitQuaternion<f64> = ground_truth.orientation_at(s.stamp_ns)?;
                Some(yaw(&(q * s.orientation.inverse())))
            })
            .collect();
        let legs = if ground_truth.sparse() {
            legs(&samples, &ground_truth, config)
        } else {
            Vec::new()
        };
        Ok(Sequence {
            name: bag.name(),
            slow: slow_of(&samples),
            samples,
            gt_position,
            gt_yaw,
            ground_truth,
            legs,
        })
    }

    /// Window starts (every `stride`) whose span is unbroken and has ground truth at both ends
    /// and a yaw at the centre.
    pub fn window_starts(&self, window: usize, stride: usize, period_ns: i64) -> Vec<usize> {
        (0..self.samples.len().saturating_sub(window - 1))
            .step_by(stride)
            .filter(|&i| self.target(i, window, period_ns).is_some())
            .collect()
    }

    /// Mean velocity over the window starting at `start`, in the window's game frame.
    pub fn target(&self, start: usize, window: usize, period_ns: i64) -> Option<Vector2<f64>> {
        let last = start + window - 1;
        let (a, b) = (self.samples.get(start)?, self.samples.get(last)?);
        if b.stamp_ns - a.stamp_ns != (window as i64 - 1) * period_ns {
            return None;
        }
        let (pa, pb) = (self.gt_position[start]?, self.gt_position[last]?);
        let to_game = Rotation2::new(-self.gt_yaw[start + window / 2]?);
        let dt = (b.stamp_ns - a.stamp_ns) as f64 * 1e-9;
        Some(to_game * ((pb - pa) / dt))
    }

    /// Velocities of the windows starting at `starts`, integrated and stamped as the pipeline
    /// does (window centres), for scoring with `eval`.
    pub fn estimates(
        &self,
        starts: &[usize],
        velocities: &[Vector2<f64>],
        window: usize,
    ) -> Vec<Estimate> {
        let mut integrator = Integrator::default();
        starts
            .iter()
            .zip(velocities)
            .map(|(&start, &velocity)| {
                let first = self.samples[start].stamp_ns;
                let last = self.samples[start + window - 1].stamp_ns;
                let stamp_ns = first + (last - first) / 2;
                Estimate {
                    stamp_ns,
                    span_first_ns: first,
                    span_last_ns: last,
                    velocity,
                    position: integrator.step(stamp_ns, velocity),
                    orientation: self.samples[start + window / 2].orientation,
                    distance: integrator.distance(),
                    travel: integrator.travel(),
                    angular_velocity: Vector3::zeros(),
                    spread: 0.0,
                }
            })
            .collect()
    }

    /// Writes the window's input, channel-major (`[inputs.channels(), window]`), as `augment`
    /// changes it. The phone's axes turn with the yaw, tilt, spin and grip; the gain, bounce,
    /// clip and stretch leave them be.
    pub fn write_input(
        &self,
        start: usize,
        window: usize,
        augment: &Augment,
        inputs: Inputs,
        out: &mut Vec<f32>,
    ) {
        let turn = augment.rotation();
        let grip = UnitQuaternion::from_scaled_axis(augment.grip);
        let span = augment.span(window);
        let pace = augment.pace(window);
        let t0 = self.samples[start].stamp_ns;
        let bounce = augment.bounce.map(|f| match augment.bounce_floor {
            Some(floor) if f < 1.0 => f.max((floor / self.vertical_bounce(start, span)).min(1.0)),
            _ => f,
        });
        let from = out.len();
        out.resize(from + inputs.channels() * window, 0.0);
        let x = &mut out[from..];
        for k in 0..window {
            let (p, slow) = self.sample_at(start, span, k as f64 * pace);
            let accel = match bounce {
                Some(factor) => slow + (p.accel - slow) * factor,
                None => p.accel,
            };
            // The stretched walk: rates scale by the pace, accelerations beside gravity by its
            // square.
            let accel = match augment.span {
                Some(_) => {
                    let gravity = Vector3::z() * GRAVITY;
                    (accel - gravity) * (pace * pace) + gravity
                }
                None => accel,
            };
            let accel = accel * augment.gain.unwrap_or(1.0);
            let accel = match augment.clip {
                Some(range) => {
                    let body = p.orientation.inverse() * accel;
                    p.orientation * body.map(|v| v.clamp(-range, range))
                }
                None => accel,
            };
            let t = (p.stamp_ns - t0) as f64 * 1e-9 / pace;
            let spin = augment.spin.map_or(0.0, |s| s.rate(t));
            let spun = augment.spin.map_or(0.0, |s| s.angle(t));
            let orientation = turn
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), spun)
                * p.orientation
                * grip;
            let gyro = turn * (p.gyro * pace) + Vector3::z() * spin;
            inputs.write(x, window, k, gyro, turn * accel, &orientation);
        }
        inputs.finish(x, window);
    }

    /// The RMS of the dynamic vertical acceleration over `span` samples from `start`, m/s^2.
    fn vertical_bounce(&self, start: usize, span: usize) -> f64 {
        let range = start..start + span;
        let sum: f64 = self.samples[range.clone()]
            .iter()
            .zip(&self.slow[range])
            .map(|(s, slow)| (s.accel.z - slow.z).powi(2))
            .sum();
        (sum / span as f64).sqrt()
    }

    /// The sample `x` grid steps (fractional) into the `span` samples from `start`, with its
    /// slow acceleration: rates and accelerations interpolated linearly, the orientation of the
    /// nearer sample (it only places the clipping axes). Whole `x` returns the grid sample itself.
    fn sample_at(&self, start: usize, span: usize, x: f64) -> (AlignedSample, Vector3<f64>) {
        let i = (x.floor() as usize).min(span.saturating_sub(2));
        let f = x - i as f64;
        let (ia, ib) = (start + i, start + (i + 1).min(span - 1));
        let (a, b) = (&self.samples[ia], &self.samples[ib]);
        let lerp = |u: Vector3<f64>, v: Vector3<f64>| u * (1.0 - f) + v * f;
        let sample = AlignedSample {
            stamp_ns: a.stamp_ns + ((b.stamp_ns - a.stamp_ns) as f64 * f).round() as i64,
            gyro: lerp(a.gyro, b.gyro),
            accel: lerp(a.accel, b.accel),
            orientation: if f < 0.5 {
                a.orientation
            } else {
                b.orientation
            },
        };
        (sample, lerp(self.slow[ia], self.slow[ib]))
    }
}

fn slow_of(samples: &[AlignedSample]) -> Vec<Vector3<f64>> {
    let stamps: Vec<i64> = samples.iter().map(|s| s.stamp_ns).collect();
    let world: Vec<Vector3<f64>> = samples.iter().map(|s| s.accel).collect();
    slow_acceleration(&stamps, &world)
}

/// Legs between consecutive fixes whose windows lie on the grid without a hole. A window may
/// reach past the recording by up to half a window (the first fix comes before the first
/// sample); it is moved inside.
fn legs(samples: &[AlignedSample], gt: &GroundTruth, config: &PipelineConfig) -> Vec<Leg> {
    let window = config.window;
    let period_ns = config.period_ns();
    let half_ns = (window as i64 - 1) * period_ns / 2;
    let Some(last_start) = samples.len().checked_sub(window) else {
        return Vec::new();
    };
    let start_for = |centre: i64| -> Option<usize> {
        let i = samples.partition_point(|s| s.stamp_ns < centre - half_ns);
        let i = i.min(last_start);
        let (a, b) = (&samples[i], &samples[i + window - 1]);
        let unbroken = b.stamp_ns - a.stamp_ns == (window as i64 - 1) * period_ns;
        let near = (a.stamp_ns + half_ns - centre).abs() <= half_ns;
        (unbroken && near).then_some(i)
    };
    let fixes: Vec<&GtPose> = gt.poses().collect();
    fixes
        .windows(2)
        .filter_map(|w| {
            let (a, b) = (w[0], w[1]);
            let duration = (b.stamp_ns - a.stamp_ns) as f64 * 1e-9;
            let window_s = window as f64 * period_ns as f64 * 1e-9;
            let n = ((duration / window_s).round() as usize).max(1);
            let starts = (0..n)
                .map(|j| {
                    let centre = a.stamp_ns
                        + ((j as f64 + 0.5) / n as f64 * (b.stamp_ns - a.stamp_ns) as f64) as i64;
                    start_for(centre)
                })
                .collect::<Option<Vec<usize>>>()?;
            Some(Leg {
                starts,
                duration,
                displacement: (b.position - a.position).xy(),
            })
        })
        .collect()
}

/// What training does to a window's input. The yaw turns the target too (the heading is
/// arbitrary), and the stretch scales it; the tilt, the clipping, the spin, the bounce and the
/// gain do not (they imitate sensor faults, carry motions and holds the target does not see).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Augment {
    /// About the vertical, rad.
    pub yaw: f64,
    /// A small rotation about a horizontal axis (axis angle, world frame): the orientation
    /// source's tilt error, which leaks gravity into the horizontal channels.
    pub tilt: Vector2<f64>,
    /// Each body-frame accelerometer axis clamped to this range, m/s^2: a phone whose
    /// accelerometer saturates (the Nexus 5 at 2 g) in the running and swinging windows.
    pub clip: Option<f64>,
    /// An extra rotation of the phone about the vertical through its accelerometer, which
    /// changes the gyro but not the specific force: a phone turning in a loose pocket.
    pub spin: Option<Spin>,
    /// The window drawn from this many samples of the recording instead of `window`, and
    /// resampled to `window`: the same walk faster (a longer span) or slower. Rates and the
    /// target scale by the span ratio, accelerations beside gravity by its square.
    pub span: Option<usize>,
    /// The dynamic part of the acceleration (world frame, less its slow part) scaled by this: the
    /// same walk with the phone held more gently (< 1) or more loosely (> 1), as
    /// `eval --perturb bounce=K` replays it.
    pub bounce: Option<f64>,
    /// A bounce below 1 scales the window no further down than to this vertical bounce (the RMS
    /// of its dynamic vertical acceleration, m/s^2), and not at all one already below it: a
    /// brisk walk held gently, without making a slow, gentle hold look like a brisk one.
    pub bounce_floor: Option<f64>,
    /// The whole accelerometer, gravity too, scaled by this (before any clipping, as a sensor
    /// saturates what its gain gives): a phone's uncalibrated scale, as `eval --perturb
    /// accel-gain=G` replays it.
    pub gain: Option<f64>,
    /// The phone's axes turned in its own frame by this rotation (axis angle, body frame), the
    /// IMU channels not: another grip of the same motion, so the axes inputs tell roughly
    /// where a phone points and not how the training phones were held.
    pub grip: Vector3<f64>,
}

/// A rotation rate about the vertical, `amplitude * sin(TAU * hz * t + phase)`, rad/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spin {
    pub amplitude: f64,
    pub hz: f64,
    pub phase: f64,
}

impl Spin {
    fn rate(&self, t: f64) -> f64 {
        self.amplitude * (std::f64::consts::TAU * self.hz * t + self.phase).sin()
    }

    /// The angle turned by `t`, rad: the rate's integral from the window's start.
    fn angle(&self, t: f64) -> f64 {
        let w = std::f64::consts::TAU * self.hz;
        self.amplitude / w * (self.phase.cos() - (w * t + self.phase).cos())
    }
}

impl Augment {
    /// Samples of the recording the window is drawn from.
    pub fn span(&self, window: usize) -> usize {
        self.span.unwrap_or(window)
    }

    /// How much faster the stretched walk is than the recorded one.
    pub fn pace(&self, window: usize) -> f64 {
        self.span
            .map_or(1.0, |span| (span - 1) as f64 / (window - 1) as f64)
    }

    /// Tilt first (in the recording's own frame), then the yaw.
    fn rotation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw)
            * UnitQuaternion::from_scaled_axis(Vector3::new(self.tilt.x, self.tilt.y, 0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// A phone whose game frame is yawed 0.4 rad from the mocap frame, walking along mocap +x.
    fn sequence() -> Sequence {
        let offset = 0.4;
        let samples: Vec<AlignedSample> = (0..400)
            .map(|i| AlignedSample {
                stamp_ns: i * 5_000_000,
                gyro: Vector3::new(1.0, 0.0, 0.0),
                accel: Vector3::new(0.0, 1.0, 9.8),
                orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1),
            })
            .collect();
        let poses = (0..150)
            .map(|i| GtPose {
                stamp_ns: i * 1_000_000_000 / 60,
                position: Vector3::new(i as f64 / 60.0 * 1.5, 0.0, 0.0),
                orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1 + offset),
            })
            .collect();
        let ground_truth = GroundTruth::new(poses, 0.25);
        Sequence {
            name: "synthetic".into(),
            gt_position: samples
                .iter()
                .map(|s| ground_truth.position_at(s.stamp_ns))
                .collect(),
            gt_yaw: samples.iter().map(|_| Some(offset)).collect(),
            slow: slow_of(&samples),
            samples,
            ground_truth,
            legs: Vec::new(),
        }
    }

    #[test]
    fn legs_tile_the_time_between_fixes() {
        // 20 s of a 200 Hz grid from 0.1 s, fixes at 0, 5.2, 9.0 and 20.3 s.
        let samples: Vec<AlignedSample> = (0..4000)
            .map(|i| AlignedSample {
                stamp_ns: 100_000_000 + i * 5_000_000,
                gyro: Vector3::zeros(),
                accel: Vector3::new(0.0, 0.0, 9.8),
                orientation: UnitQuaternion::identity(),
            })
            .collect();
        let fix = |t: f64, x: f64| GtPose {
            stamp_ns: (t * 1e9) as i64,
            position: Vector3::new(x, 2.0 * x, 0.0),
            orientation: UnitQuaternion::identity(),
        };
        let gt = GroundTruth::new(
            vec![fix(0.0, 0.0), fix(5.2, 1.0), fix(9.0, 3.0), fix(20.3, 4.0)],
            0.25,
        );
        assert!(gt.sparse());
        let legs = legs(&samples, &gt, &PipelineConfig::default());
        assert_eq!(legs.len(), 3);
        // 5.2 s: five windows of 1.04 s; the first centred at 0.52 s starts on the first sample.
        assert_eq!(legs[0].starts.len(), 5);
        assert!((legs[0].dt() - 1.04).abs() < 1e-12);
        assert_eq!(legs[0].starts[0], 0);
        assert_eq!(legs[1].displacement, Vector2::new(2.0, 4.0));
        // Centred at 5.2 + 3.8 / 8 s: its start (0.4975 s earlier) is grid sample 1016.
        assert_eq!(legs[1].starts.len(), 4);
        assert_eq!(legs[1].starts[0], 1016);
        // The last window, centred at 19.786 s, would end after the grid: moved inside.
        assert_eq!(*legs[2].starts.last().unwrap(), 4000 - 200);
        for leg in &legs {
            for &s in &leg.starts {
                assert!(s + 200 <= samples.len());
            }
        }
    }

    #[test]
    fn targets_are_in_the_game_frame() {
        let s = sequence();
        let v = s.target(0, 200, 5_000_000).unwrap();
        // 1.5 m/s along mocap x is 1.5 m/s at -0.4 rad in the game frame.
        assert!((v - Rotation2::new(-0.4) * Vector2::new(1.5, 0.0)).norm() < 1e-9);
        // Ground truth ends at 2.48 s: later windows have no target.
        let starts = s.window_starts(200, 10, 5_000_000);
        assert_eq!(starts.first(), Some(&0));
        assert!(
            starts
                .iter()
                .all(|&i| s.samples[i + 199].stamp_ns <= 2_483_333_333)
        );
    }

    #[test]
    fn inputs_are_channel_major_and_rotated() {
        let s = sequence();
        let mut x = Vec::new();
        let yaw = Augment {
            yaw: std::f64::consts::FRAC_PI_2,
            ..Augment::default()
        };
        s.write_input(0, 200, &yaw, Inputs::Imu, &mut x);
        assert_eq!(x.len(), 1200);
        // Gyro (1, 0, 0) rotated 90 degrees is (0, 1, 0); accel (0, 1) becomes (-1, 0).
        assert!((x[0]).abs() < 1e-6 && (x[200] - 1.0).abs() < 1e-6);
        assert!((x[600] + 1.0).abs() < 1e-6 && (x[1000] - 9.8).abs() < 1e-5);
    }

    /// The phone's axes turn with the yaw and the spin, as the gyro and accelerometer do, and
    /// keep their length whatever the gain and bounce do to the accelerometer.
    #[test]
    fn axes_turn_with_the_window() {
        let s = stepping();
        let axes = |augment: &Augment| {
            let mut x = Vec::new();
            s.write_input(0, 200, augment, Inputs::ImuAxes, &mut x);
            assert_eq!(x.len(), 15 * 200);
            x
        };
        let plain = axes(&Augment::default());
        // The fixture's phone lies flat, yawed 0.1 rad: its x axis points at 0.1 rad.
        let x_axis = |x: &[f32], k: usize| Vector2::new(x[6 * 200 + k], x[7 * 200 + k]);
        assert!((x_axis(&plain, 0) - Vector2::new(0.1f32.cos(), 0.1f32.sin())).norm() < 1e-6);
        assert!((plain[14 * 200] - 1.0).abs() < 1e-6);
        let turned = axes(&Augment {
            yaw: 0.5,
            ..Augment::default()
        });
        let heading = |v: Vector2<f32>| v.y.atan2(v.x);
        assert!((heading(x_axis(&turned, 0)) - 0.6).abs() < 1e-6);
        // 3 sin(TAU 2 t + 0.5) rad/s about the vertical has turned the phone by its integral.
        let spin = Spin {
            amplitude: 3.0,
            hz: 2.0,
            phase: 0.5,
        };
        let spun = axes(&Augment {
            spin: Some(spin),
            ..Augment::default()
        });
        for k in [0, 40, 130] {
            let steps = 10 * k;
            let turned: f64 = (0..steps)
                .map(|i| spin.rate((i as f64 + 0.5) * 5e-4) * 5e-4)
                .sum();
            let d = (heading(x_axis(&spun, k)) as f64 - 0.1 - turned).rem_euclid(TAU);
            assert!(d.min(TAU - d) < 1e-5, "sample {k}");
        }
        let gentle = axes(&Augment {
            bounce: Some(0.3),
            gain: Some(0.9),
            ..Augment::default()
        });
        assert_eq!(gentle[6 * 200..], plain[6 * 200..]);
        // A grip a quarter turn about the phone's own z: its x axis points where y did, and the
        // IMU channels are as they were.
        let gripped = axes(&Augment {
            grip: Vector3::z() * std::f64::consts::FRAC_PI_2,
            ..Augment::default()
        });
        assert_eq!(gripped[..6 * 200], plain[..6 * 200]);
        for k in [0, 99] {
            assert!((gripped[6 * 200 + k] - plain[9 * 200 + k]).abs() < 1e-6);
            assert!((gripped[7 * 200 + k] - plain[10 * 200 + k]).abs() < 1e-6);
            assert!((gripped[14 * 200 + k] - plain[14 * 200 + k]).abs() < 1e-6);
        }
    }

    #[test]
    fn tilt_leaks_gravity_and_clipping_saturates_the_body_axes() {
        let s = sequence();
        let mut x = Vec::new();
        // Tilted 0.1 rad about world x: accel (0, 1, 9.8) turns to (0, c - 9.8 s, s + 9.8 c).
        let tilt = Augment {
            tilt: Vector2::new(0.1, 0.0),
            ..Augment::default()
        };
        s.write_input(0, 200, &tilt, Inputs::Imu, &mut x);
        let (sin, cos) = 0.1f64.sin_cos();
        assert!(
            (x[800] as f64 - (cos - 9.8 * sin)).abs() < 1e-5,
            "{}",
            x[800]
        );
        assert!((x[1000] as f64 - (sin + 9.8 * cos)).abs() < 1e-5);
        // The fixture's phone is yawed about the vertical, so its body z carries gravity: a
        // 5 m/s^2 range clips it there, and leaves the 1 m/s^2 horizontal channel alone.
        x.clear();
        let clip = Augment {
            clip: Some(5.0),
            ..Augment::default()
        };
        s.write_input(0, 200, &clip, Inputs::Imu, &mut x);
        assert!((x[1000] - 5.0).abs() < 1e-5, "{}", x[1000]);
        assert!((x[800] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn spin_turns_the_vertical_gyro_only() {
        let s = sequence();
        let (mut plain, mut spun) = (Vec::new(), Vec::new());
        s.write_input(0, 200, &Augment::default(), Inputs::Imu, &mut plain);
        let spin = Augment {
            spin: Some(Spin {
                amplitude: 3.0,
                hz: 2.0,
                phase: 0.5,
            }),
            ..Augment::default()
        };
        s.write_input(0, 200, &spin, Inputs::Imu, &mut spun);
        // Sample 40 is 0.2 s into the window (5 ms apart): 3 sin(0.8 pi + 0.5) on gyro z.
        let expected = 3.0 * (0.8 * std::f64::consts::PI + 0.5).sin();
        assert!(((spun[400 + 40] - plain[400 + 40]) as f64 - expected).abs() < 1e-5);
        for ch in [0, 1, 3, 4, 5] {
            assert_eq!(spun[ch * 200..][..200], plain[ch * 200..][..200]);
        }
    }

    /// The synthetic walk with a vertical 2 Hz step of amplitude 2 m/s^2 (RMS sqrt 2).
    fn stepping() -> Sequence {
        let mut s = sequence();
        for p in s.samples.iter_mut() {
            let t = p.stamp_ns as f64 * 1e-9;
            p.accel.z = 9.8 + 2.0 * (std::f64::consts::TAU * 2.0 * t).sin();
        }
        s.slow = slow_of(&s.samples);
        s
    }

    /// The bounce scales the vertical 2 Hz step around the walk's slow part and leaves the
    /// horizontal acceleration (steady here) and the gyro as they are.
    #[test]
    fn bounce_scales_the_steps_only() {
        let s = stepping();
        let (mut plain, mut gentle) = (Vec::new(), Vec::new());
        s.write_input(100, 200, &Augment::default(), Inputs::Imu, &mut plain);
        let bounce = Augment {
            bounce: Some(0.3),
            ..Augment::default()
        };
        s.write_input(100, 200, &bounce, Inputs::Imu, &mut gentle);
        for k in 0..200 {
            let slow = s.slow[100 + k].z;
            let expected = slow + (plain[1000 + k] as f64 - slow) * 0.3;
            assert!(
                (gentle[1000 + k] as f64 - expected).abs() < 1e-5,
                "sample {k}"
            );
        }
        // Samples 100..300 hold the whole 2 s around each centre: the slow part is 9.8 there.
        assert!((s.slow[200].z - 9.8).abs() < 1e-9);
        assert_eq!(gentle[..1000], plain[..1000]);
    }

    /// A floor stops the scaling where the window's vertical bounce reaches it, and leaves a
    /// window already below it, or one scaled up, as drawn.
    #[test]
    fn the_bounce_floor_keeps_gentle_windows_gentle() {
        let s = stepping();
        let bounce_rms = |augment: &Augment| {
            let mut x = Vec::new();
            s.write_input(100, 200, augment, Inputs::Imu, &mut x);
            let sq: f64 = (0..200)
                .map(|k| (x[1000 + k] as f64 - s.slow[100 + k].z).powi(2))
                .sum();
            (sq / 200.0).sqrt()
        };
        let plain = bounce_rms(&Augment::default());
        assert!((plain - std::f64::consts::SQRT_2).abs() < 5e-3, "{plain}");
        let floored = |factor, floor| Augment {
            bounce: Some(factor),
            bounce_floor: Some(floor),
            ..Augment::default()
        };
        assert!((bounce_rms(&floored(0.3, 1.0)) - 1.0).abs() < 1e-3);
        assert!((bounce_rms(&floored(0.3, 0.2)) - 0.3 * plain).abs() < 1e-3);
        assert!((bounce_rms(&floored(0.3, 2.0)) - plain).abs() < 1e-3);
        assert!((bounce_rms(&floored(1.5, 2.0)) - 1.5 * plain).abs() < 1e-3);
    }

    #[test]
    fn gain_scales_the_whole_accelerometer_only() {
        let s = sequence();
        let (mut plain, mut scaled) = (Vec::new(), Vec::new());
        s.write_input(0, 200, &Augment::default(), Inputs::Imu, &mut plain);
        let gain = Augment {
            gain: Some(0.9),
            ..Augment::default()
        };
        s.write_input(0, 200, &gain, Inputs::Imu, &mut scaled);
        assert_eq!(scaled[..600], plain[..600]);
        for (a, b) in plain[600..].iter().zip(&scaled[600..]) {
            assert!((b - a * 0.9).abs() < 1e-5, "{a} {b}");
        }
        // Gravity scales with it: 9.8 reads 8.82.
        assert!((scaled[1000] - 8.82).abs() < 1e-5);
    }

    #[test]
    fn a_stretch_is_the_same_walk_faster() {
        let mut s = sequence();
        for (i, p) in s.samples.iter_mut().enumerate() {
            p.gyro.y = i as f64;
        }
        // 201 window samples from 301 recorded ones: 1.5 times as fast.
        let faster = Augment {
            span: Some(301),
            ..Augment::default()
        };
        assert_eq!(faster.pace(201), 1.5);
        let mut x = Vec::new();
        s.write_input(0, 201, &faster, Inputs::Imu, &mut x);
        let at = |ch: usize, k: usize| x[ch * 201 + k] as f64;
        // Window sample 3 is recording sample 4.5 (interpolated); rates scale by 1.5 ...
        assert!((at(1, 3) - 4.5 * 1.5).abs() < 1e-5, "{}", at(1, 3));
        assert!((at(0, 3) - 1.5).abs() < 1e-6);
        // ... accelerations beside gravity by 2.25, and the window ends on the span's last sample.
        assert!((at(4, 3) - 2.25).abs() < 1e-5);
        assert!((at(5, 3) - ((9.8 - GRAVITY) * 2.25 + GRAVITY)).abs() < 1e-5);
        assert!((at(1, 200) - 300.0 * 1.5).abs() < 1e-3);
        // Unstretched, the input is the recording's own samples.
        x.clear();
        s.write_input(7, 200, &Augment::default(), Inputs::Imu, &mut x);
        assert_eq!(
            x[200..400],
            (7..207).map(|i| i as f32).collect::<Vec<_>>()[..]
        );
    }
}
