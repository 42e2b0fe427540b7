//! Where the phone is on the walker: its pose relative to the trunk for each carry mode of the
//! shared recordings, moving with the arm or thigh at the stride frequency.
//!
//! Phone axes as Android and iOS define them: x to the right of the screen, y to the top of the
//! device, z out of the screen. Trunk axes: x forward, y left, z up.

use std::f64::consts::{PI, TAU};
use std::fmt;
use std::str::FromStr;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::walker::Gait;
use crate::rng::Rng;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CarryMode {
    /// Held in front of the chest, screen up, as when typing.
    Texting,
    /// Against the right ear.
    Phoning,
    /// Held up in front of the face, screen towards the walker.
    Ar,
    /// In the right hand of the swinging arm.
    Swinging,
    /// Upright in the right front trouser pocket.
    FrontPocket,
    /// Upright in the right back trouser pocket.
    BackPocket,
}

impl CarryMode {
    pub const ALL: [CarryMode; 6] = [
        CarryMode::Texting,
        CarryMode::Phoning,
        CarryMode::Ar,
        CarryMode::Swinging,
        CarryMode::FrontPocket,
        CarryMode::BackPocket,
    ];

    pub fn name(self) -> &'static str {
        match self {
            CarryMode::Texting => "texting",
            CarryMode::Phoning => "phoning",
            CarryMode::Ar => "ar",
            CarryMode::Swinging => "swinging",
            CarryMode::FrontPocket => "front-pocket",
            CarryMode::BackPocket => "back-pocket",
        }
    }

    fn in_hand(self) -> bool {
        matches!(
            self,
            CarryMode::Texting | CarryMode::Phoning | CarryMode::Ar
        )
    }
}

impl fmt::Display for CarryMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, thiserror::Error)]
#[error(
    "unknown carry mode {0:?}: use texting, phoning, ar, swinging, front-pocket or back-pocket"
)]
pub struct UnknownCarryMode(String);

impl FromStr for CarryMode {
    type Err = UnknownCarryMode;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        CarryMode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownCarryMode(s.to_string()))
    }
}

/// The phone's axes written in trunk axes (columns x, y, z of the phone).
fn axes(x: Vector3<f64>, y: Vector3<f64>, z: Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(
        &[x, y, z],
    )))
}

/// A smooth wobble (sum of sinusoids in a frequency band), radians or metres: the hand is never
/// still, and a tremor spreads the spectrum beyond the step frequency as in real recordings.
#[derive(Debug, Clone)]
struct Wobble {
    terms: Vec<(Vector3<f64>, f64, f64)>,
}

impl Wobble {
    fn new(rng: &mut Rng, amplitude: f64, band_hz: (f64, f64), terms: usize) -> Self {
        let terms = (0..terms)
            .map(|_| {
                let a = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * amplitude
                    / terms as f64;
                (a, rng.uniform(band_hz.0, band_hz.1), rng.uniform(0.0, TAU))
            })
            .collect();
        Wobble { terms }
    }

    fn at(&self, t: f64) -> Vector3<f64> {
        self.terms
            .iter()
            .map(|(a, f, p)| a * (TAU * f * t + p).sin())
            .sum()
    }
}

pub struct Carry {
    mode: CarryMode,
    tilt: Wobble,
    shake: Wobble,
    tremor: Wobble,
}

impl Carry {
    pub fn new(mode: CarryMode, rng: &mut Rng) -> Self {
        let (tilt, shake, tremor) = if mode.in_hand() {
            (3f64.to_radians(), 0.01, 0.0015)
        } else {
            (0.5f64.to_radians(), 0.002, 0.0003)
        };
        Carry {
            mode,
            tilt: Wobble::new(rng, tilt, (0.2, 1.5), 3),
            shake: Wobble::new(rng, shake, (0.2, 1.5), 3),
            tremor: Wobble::new(rng, tremor, (2.5, 8.0), 8),
        }
    }

    /// The phone's pose in the trunk frame at time `t` (s) and gait state `gait`.
    pub fn phone_in_trunk(&self, t: f64, gait: &Gait) -> Isometry3<f64> {
        let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
        let stride = PI * gait.phase;
        // Thigh and arm swing about the trunk's left axis; legs and arms move in antiphase.
        let thigh = gait.amplitude * 20f64.to_radians() * stride.sin();
        let arm = -gait.amplitude * 20f64.to_radians() * stride.sin();
        let about_left = |angle: f64| UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle);
        let about_phone_x =
            |angle: f64| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), angle.to_radians());
        let (position, orientation) = match self.mode {
            CarryMode::Texting => (
                Vector3::new(0.3, -0.05, 0.35),
                axes(-y, x, z) * about_phone_x(35.0),
            ),
            CarryMode::Phoning => (
                Vector3::new(0.02, -0.08, 0.65),
                axes(-x, z, y) * about_phone_x(-20.0),
            ),
            CarryMode::Ar => (
                Vector3::new(0.35, 0.0, 0.55),
                axes(-y, z, -x) * about_phone_x(-10.0),
            ),
            CarryMode::Swinging => {
                let shoulder = Vector3::new(0.0, -0.2, 0.45);
                (
                    shoulder + about_left(arm) * Vector3::new(0.05, 0.0, -0.62),
                    about_left(arm) * axes(z, x, y),
                )
            }
            CarryMode::FrontPocket => {
                let hip = Vector3::new(0.0, -0.1, -0.05);
                (
                    hip + about_left(thigh) * Vector3::new(0.07, 0.0, -0.2),
                    about_left(thigh) * axes(y, z, x),
                )
            }
            CarryMode::BackPocket => {
                let hip = Vector3::new(0.0, -0.1, -0.05);
                (
                    hip + about_left(thigh) * Vector3::new(-0.08, 0.0, -0.1),
                    about_left(thigh) * axes(-y, z, -x),
                )
            }
        };
        // The arm absorbs part of the trunk's bounce when the phone is held.
        let position = if self.mode.in_hand() {
            position - Vector3::z() * 0.4 * gait.bounce
        } else {
            position
        };
        let wobble = UnitQuaternion::from_scaled_axis(self.tilt.at(t));
        Isometry3::from_parts(
            Translation3::from(position + self.shake.at(t) + self.tremor.at(t)),
            orientation * wobble,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phone_axes_point_where_each_carry_mode_says() {
        let gait = Gait {
            phase: 0.0,
            amplitude: 0.0,
            step_frequency: 1.8,
            bounce: 0.0,
        };
        let mut rng = Rng::new(1, 0, 0);
        let mut screen = |mode| {
            let pose = Carry::new(mode, &mut rng).phone_in_trunk(0.0, &gait);
            (pose.rotation * Vector3::y(), pose.rotation * Vector3::z())
        };
        let (top, out) = screen(CarryMode::Texting);
        assert!(
            top.x > 0.7 && out.z > 0.7,
            "texting: top {top:?} screen {out:?}"
        );
        let (top, out) = screen(CarryMode::FrontPocket);
        assert!(
            top.z > 0.95 && out.x > 0.95,
            "pocket: top {top:?} screen {out:?}"
        );
        let (top, out) = screen(CarryMode::Ar);
        assert!(
            top.z > 0.9 && out.x < -0.9,
            "ar: top {top:?} screen {out:?}"
        );
    }

    #[test]
    fn carry_modes_parse_by_name() {
        for m in CarryMode::ALL {
            assert_eq!(m.name().parse::<CarryMode>().unwrap(), m);
        }
        assert!("pocket".parse::<CarryMode>().is_err());
    }
}
