//! What a network reads of each sample: world-frame 3-vectors, one channel per component,
//! channel-major over the window, then at most two scalars of the whole window.
//!
//! Every channel triple is a vector of the gravity-aligned frame, so a turn about the vertical
//! (the yaw augmentation, the yaw ensemble, the canonical heading) turns the x, y channels of
//! every whole triple alike; the scalars after them, fewer than three, turn with nothing.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The input layout a weights file was trained on (`inputs` in its JSON; weights without it
/// read `imu`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Inputs {
    /// Gyro, then accelerometer: 6 channels, as in the paper and RoNIN.
    #[default]
    Imu,
    /// Gyro, accelerometer, then the phone's x, y and z axes (the columns of its body -> world
    /// rotation): 15 channels. The axes tell where the phone points, which the random yaw of
    /// the gravity-aligned frame otherwise leaves only in how the phone moves.
    ImuAxes,
    /// `imu-axes`, then the window's step rhythm ([`rhythm`]): its cadence in steps a window
    /// and how periodic the window is, each constant over the window: 17 channels. A cadence
    /// does not depend on the phone or on how hard it bounces, and stride length grows with it.
    ImuAxesRhythm,
}

/// Step periods the rhythm looks for, as shares of the window: 0.3-0.75 s in a 1-s window
/// (1.3-3.3 steps/s, walking to running).
const PERIODS: std::ops::RangeInclusive<f64> = 0.3..=0.75;

/// The step rhythm of a window's vertical acceleration `az`: the lag of the highest normalised
/// autocorrelation among the step periods, as steps a window (`n / lag`), and that
/// autocorrelation (-1 to 1: near 1 for a steady walk, near 0 for no steps). Both are free of
/// the acceleration's scale.
pub fn rhythm(az: &[f32]) -> (f32, f32) {
    let n = az.len();
    let mean = az.iter().map(|&v| v as f64).sum::<f64>() / n.max(1) as f64;
    let d: Vec<f64> = az.iter().map(|&v| v as f64 - mean).collect();
    let lags = (PERIODS.start() * n as f64).ceil() as usize..=(PERIODS.end() * n as f64) as usize;
    let (mut best_lag, mut best) = (*lags.start(), f64::NEG_INFINITY);
    for lag in lags {
        let (a, b) = (&d[..n - lag], &d[lag..]);
        let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        let norm =
            (a.iter().map(|x| x * x).sum::<f64>() * b.iter().map(|y| y * y).sum::<f64>()).sqrt();
        let r = if norm > 0.0 { dot / norm } else { 0.0 };
        if r > best {
            (best_lag, best) = (lag, r);
        }
    }
    (n as f32 / best_lag as f32, best.max(0.0) as f32)
}

impl Inputs {
    /// World-frame vectors a sample.
    fn vectors(self) -> usize {
        match self {
            Inputs::Imu => 2,
            Inputs::ImuAxes | Inputs::ImuAxesRhythm => 5,
        }
    }

    /// Scalars of the whole window, after the vectors.
    fn scalars(self) -> usize {
        match self {
            Inputs::Imu | Inputs::ImuAxes => 0,
            Inputs::ImuAxesRhythm => 2,
        }
    }

    pub fn channels(self) -> usize {
        3 * self.vectors() + self.scalars()
    }

    /// Writes the window's scalars into the channel-major `x` of `n` samples, once every sample
    /// is [`written`](Inputs::write).
    pub fn finish(self, x: &mut [f32], n: usize) {
        if self.scalars() == 0 {
            return;
        }
        const AZ: usize = 5;
        let (cadence, periodic) = rhythm(&x[AZ * n..(AZ + 1) * n]);
        let at = 3 * self.vectors() * n;
        x[at..at + n].fill(cadence);
        x[at + n..at + 2 * n].fill(periodic);
    }

    /// Writes sample `t` of an `n`-sample window into the channel-major `x`: `gyro` and
    /// `accel` (world frame), and the axes of `orientation` (body -> world) when asked for.
    pub fn write(
        self,
        x: &mut [f32],
        n: usize,
        t: usize,
        gyro: Vector3<f64>,
        accel: Vector3<f64>,
        orientation: &UnitQuaternion<f64>,
    ) {
        let mut put = |v: usize, vector: &Vector3<f64>| {
            for (c, value) in vector.iter().enumerate() {
                x[(3 * v + c) * n + t] = *value as f32;
            }
        };
        put(0, &gyro);
        put(1, &accel);
        // The rotation only where the axes are read: `imu` windows are the node's hot path.
        if self.vectors() > 2 {
            let axes = orientation.to_rotation_matrix();
            for (v, axis) in axes.matrix().column_iter().enumerate() {
                put(2 + v, &axis.into_owned());
            }
        }
    }
}

impl std::str::FromStr for Inputs {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "imu" => Ok(Inputs::Imu),
            "imu-axes" => Ok(Inputs::ImuAxes),
            "imu-axes-rhythm" => Ok(Inputs::ImuAxesRhythm),
            _ => Err(format!(
                "unknown inputs {s:?} (imu, imu-axes or imu-axes-rhythm)"
            )),
        }
    }
}

impl std::fmt::Display for Inputs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Inputs::Imu => "imu",
            Inputs::ImuAxes => "imu-axes",
            Inputs::ImuAxesRhythm => "imu-axes-rhythm",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn axes_follow_the_gyro_and_accelerometer() {
        // Upright, as for a photo: the top edge (y) points up, the back camera (-z) forward
        // along world y.
        let q = UnitQuaternion::from_euler_angles(FRAC_PI_2, 0.0, 0.0);
        let (n, t) = (3, 1);
        let mut x = vec![0.0f32; Inputs::ImuAxes.channels() * n];
        Inputs::ImuAxes.write(&mut x, n, t, Vector3::x(), Vector3::z() * 9.81, &q);
        let at = |ch: usize| x[ch * n + t];
        assert_eq!([at(0), at(1), at(2)], [1.0, 0.0, 0.0]);
        assert!((at(5) - 9.81).abs() < 1e-6);
        let top = Vector3::new(at(9), at(10), at(11));
        let back = -Vector3::new(at(12), at(13), at(14));
        assert!((top - Vector3::<f32>::z()).norm() < 1e-6, "{top}");
        assert!((back - Vector3::<f32>::y()).norm() < 1e-6, "{back}");
        let mut imu = vec![0.0f32; Inputs::Imu.channels() * n];
        Inputs::Imu.write(&mut imu, n, t, Vector3::x(), Vector3::z() * 9.81, &q);
        assert_eq!(&imu[..], &x[..6 * n]);
    }

    /// A 1.8 steps/s bounce reads 1.8 steps a 1-s window whatever its amplitude, strongly
    /// periodic; noise reads weakly periodic.
    #[test]
    fn the_rhythm_is_the_cadence_whatever_the_bounce() {
        let n = 200;
        let walk = |amplitude: f64| -> Vec<f32> {
            (0..n)
                .map(|t| {
                    let s = t as f64 / n as f64;
                    (9.81 + amplitude * (std::f64::consts::TAU * 1.8 * s).sin()) as f32
                })
                .collect()
        };
        for amplitude in [0.3, 1.0, 4.0] {
            let (cadence, periodic) = rhythm(&walk(amplitude));
            assert!((cadence - 1.8).abs() < 0.02, "{cadence}");
            assert!(periodic > 0.95, "{periodic}");
        }
        let mut rng = inertial_odometry_core::rng::Rng::new(3, 0, 0);
        let noise: Vec<f32> = (0..n).map(|_| 9.81 + rng.unit() as f32).collect();
        assert!(rhythm(&noise).1 < 0.4, "{:?}", rhythm(&noise));
        let mut x = vec![0.0f32; Inputs::ImuAxesRhythm.channels() * n];
        x[5 * n..6 * n].copy_from_slice(&walk(1.0));
        Inputs::ImuAxesRhythm.finish(&mut x, n);
        assert!(x[15 * n..16 * n].iter().all(|&c| (c - 1.8).abs() < 0.02));
        assert!(x[16 * n..].iter().all(|&p| p > 0.95));
    }

    #[test]
    fn names_round_trip() {
        for inputs in [Inputs::Imu, Inputs::ImuAxes, Inputs::ImuAxesRhythm] {
            assert_eq!(inputs.to_string().parse::<Inputs>(), Ok(inputs));
        }
        assert!("axes".parse::<Inputs>().unwrap_err().contains("imu-axes"));
    }
}
