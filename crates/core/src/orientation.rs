//! Where each sample's orientation comes from: the message's game rotation vector, the built-in
//! AHRS, and the hand-over between them. The pipeline and the training data both orient through
//! here, so the networks learn in the frame they run in.

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::ahrs::{Ahrs, AhrsConfig};
use crate::imu::ImuSample;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OrientationSource {
    /// The message's orientation; samples without one are dropped.
    Message,
    /// Always the built-in 6-axis AHRS (gyro + accelerometer).
    Ahrs,
    /// The AHRS for the stream's first [`MESSAGE_SETTLE_S`], then the message's orientation,
    /// turned about the vertical to go on in the AHRS's yaw, until a message says it has none
    /// (`orientation_covariance[0] == -1`, or a zero quaternion); from then on the AHRS, which
    /// runs all along so it has settled by then.
    Auto,
}

/// Seconds the message's orientation is not trusted at a stream's start. A fusion filter started
/// with the recording (x-io Fusion, which made the shared bags' orientation, starts from identity
/// and settles its tilt with a raised gain for 3 s) turns its yaw while it settles: on the ILC
/// walks by 7 degrees on average, up to 129. The built-in AHRS starts level with the measured
/// gravity, so its first seconds are sound; a phone's own game rotation vector, long settled,
/// loses nothing.
pub const MESSAGE_SETTLE_S: f64 = 3.0;

/// One sample's orientation, and whether the AHRS gave it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Oriented {
    pub orientation: UnitQuaternion<f64>,
    pub by_ahrs: bool,
}

pub struct Orienter {
    source: OrientationSource,
    ahrs: Ahrs,
    /// `auto` has met a message without orientation: the AHRS orients everything from then on.
    ahrs_only: bool,
    /// End of the settling time, from the first sample on.
    settled_ns: Option<i64>,
    /// Applied to the message's orientation after the hand-over: AHRS yaw less message yaw.
    turn: Option<UnitQuaternion<f64>>,
}

impl Orienter {
    /// `max_gap`: a longer hole in the stamps is a hole for the AHRS too (it settles its tilt
    /// again across it).
    pub fn new(source: OrientationSource, max_gap: f64, ahrs: &AhrsConfig) -> Self {
        Orienter {
            source,
            ahrs: Ahrs::new(ahrs, max_gap),
            ahrs_only: source == OrientationSource::Ahrs,
            settled_ns: None,
            turn: None,
        }
    }

    /// The orientation of a finite sample; `None` drops it (no orientation to be had).
    pub fn orient(&mut self, sample: &ImuSample) -> Option<Oriented> {
        let estimated = match self.source {
            OrientationSource::Message => {
                return sample.orientation.map(|orientation| Oriented {
                    orientation,
                    by_ahrs: false,
                });
            }
            _ => self
                .ahrs
                .update(sample.stamp_ns, &sample.gyro, &sample.accel),
        };
        if sample.orientation.is_none() && !self.ahrs_only {
            log::warn!("IMU messages carry no orientation: using the built-in AHRS from now on");
            self.ahrs_only = true;
        }
        let settled_ns = *self
            .settled_ns
            .get_or_insert(sample.stamp_ns + (MESSAGE_SETTLE_S * 1e9) as i64);
        let by_ahrs = |orientation| Oriented {
            orientation,
            by_ahrs: true,
        };
        let message = match sample.orientation {
            Some(message) if !self.ahrs_only => message,
            _ => return estimated.map(by_ahrs),
        };
        let settling = sample.stamp_ns < settled_ns;
        let turn = match (self.turn, estimated) {
            (Some(turn), _) => turn,
            (None, Some(estimated)) if settling => return Some(by_ahrs(estimated)),
            // Until a plausible gravity starts the AHRS, the message as it is.
            (None, None) if settling => UnitQuaternion::identity(),
            (None, estimated) => *self.turn.insert(
                estimated.map_or_else(UnitQuaternion::identity, |e| yaw_between(&message, &e)),
            ),
        };
        Some(Oriented {
            orientation: turn * message,
            by_ahrs: false,
        })
    }
}

/// The turn about the world's vertical that best takes `from` onto `to`: the twist about z of
/// `to * from^-1` (its swing, the tilt difference, is left out).
fn yaw_between(from: &UnitQuaternion<f64>, to: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let d = to * from.inverse();
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.0 * d.k.atan2(d.w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ahrs::AhrsConfig;
    use crate::align::yaw;
    use crate::imu::GRAVITY;

    fn sample(stamp_ns: i64, orientation: Option<UnitQuaternion<f64>>) -> ImuSample {
        // A still phone tilted 0.3 rad about x: the accelerometer sees gravity in the body frame.
        let body = UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0);
        ImuSample {
            stamp_ns,
            gyro: Vector3::zeros(),
            accel: body.inverse() * Vector3::new(0.0, 0.0, GRAVITY),
            orientation,
        }
    }

    #[test]
    fn auto_takes_the_ahrs_while_the_message_settles_then_the_message_in_the_ahrs_yaw() {
        let mut o = Orienter::new(OrientationSource::Auto, 0.25, &AhrsConfig::default());
        let ms = 1_000_000;
        // The message's filter starts from identity, then jumps to the true tilt with a yaw of 1
        // rad at 1 s, and turns on about the vertical at 0.1 rad/s from 4 s.
        let message = |t: i64| {
            if t < 1000 * ms {
                return UnitQuaternion::identity();
            }
            let yaw = 1.0 + 0.1 * ((t - 4000 * ms).max(0) as f64 * 1e-9);
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)
                * UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0)
        };
        let mut first = None;
        for i in 0..1200 {
            let t = i * 5 * ms;
            let got = o.orient(&sample(t, Some(message(t)))).unwrap();
            assert_eq!(got.by_ahrs, t < 3000 * ms, "at {t}");
            // Level with gravity from the first sample, yaw zero (the AHRS's start).
            let tilt = got.orientation.inverse() * Vector3::z();
            assert!(
                (tilt - sample(t, None).accel.normalize()).norm() < 1e-6,
                "at {t}"
            );
            let expected_yaw = 0.1 * ((t - 4000 * ms).max(0) as f64 * 1e-9);
            assert!(
                (yaw(&got.orientation) - expected_yaw).abs() < 1e-9,
                "at {t}"
            );
            first.get_or_insert(got);
        }
        assert!(first.unwrap().by_ahrs);
    }

    #[test]
    fn message_passes_the_orientation_through_and_ahrs_ignores_it() {
        let q = UnitQuaternion::from_euler_angles(0.3, 0.0, 2.0);
        let mut message = Orienter::new(OrientationSource::Message, 0.25, &AhrsConfig::default());
        let got = message.orient(&sample(0, Some(q))).unwrap();
        assert_eq!((got.orientation, got.by_ahrs), (q, false));
        assert_eq!(message.orient(&sample(5, None)), None);
        let mut ahrs = Orienter::new(OrientationSource::Ahrs, 0.25, &AhrsConfig::default());
        for i in 0..1000 {
            let got = ahrs.orient(&sample(i * 5_000_000, Some(q))).unwrap();
            assert!(got.by_ahrs);
            assert!(yaw(&got.orientation).abs() < 1e-9);
        }
    }

    #[test]
    fn auto_turns_to_the_ahrs_for_good_at_the_first_message_without_orientation() {
        let mut o = Orienter::new(OrientationSource::Auto, 0.25, &AhrsConfig::default());
        let q = UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0);
        let late = 4_000_000_000;
        assert!(o.orient(&sample(0, Some(q))).unwrap().by_ahrs);
        assert!(!o.orient(&sample(late, Some(q))).unwrap().by_ahrs);
        assert!(o.orient(&sample(late + 5, None)).unwrap().by_ahrs);
        assert!(o.orient(&sample(late + 10, Some(q))).unwrap().by_ahrs);
    }
}
