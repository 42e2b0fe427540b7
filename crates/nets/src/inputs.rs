//! What a network reads of each sample: world-frame 3-vectors, one channel per component,
//! channel-major over the window.
//!
//! Every channel triple is a vector of the gravity-aligned frame, so a turn about the vertical
//! (the yaw augmentation, the yaw ensemble, the canonical heading) turns the x, y channels of
//! every triple alike.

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
}

impl Inputs {
    /// World-frame vectors a sample.
    fn vectors(self) -> usize {
        match self {
            Inputs::Imu => 2,
            Inputs::ImuAxes => 5,
        }
    }

    pub fn channels(self) -> usize {
        3 * self.vectors()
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
        let axes = orientation.to_rotation_matrix();
        let vectors = [
            gyro,
            accel,
            axes.matrix().column(0).into_owned(),
            axes.matrix().column(1).into_owned(),
            axes.matrix().column(2).into_owned(),
        ];
        for (v, vector) in vectors.iter().take(self.vectors()).enumerate() {
            for (c, value) in vector.iter().enumerate() {
                x[(3 * v + c) * n + t] = *value as f32;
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
            _ => Err(format!("unknown inputs {s:?} (imu or imu-axes)")),
        }
    }
}

impl std::fmt::Display for Inputs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Inputs::Imu => "imu",
            Inputs::ImuAxes => "imu-axes",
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

    #[test]
    fn names_round_trip() {
        for inputs in [Inputs::Imu, Inputs::ImuAxes] {
            assert_eq!(inputs.to_string().parse::<Inputs>(), Ok(inputs));
        }
        assert!("axes".parse::<Inputs>().unwrap_err().contains("imu-axes"));
    }
}
