//! The odometry's error model: what its covariances are made from.
//!
//! The 20 Hz estimates come from 1 s windows that overlap by 95 %, so their errors are far from
//! independent, and a walker's speed error lasts: a straight walk read 10 % slow stays 10 %
//! slow. So the position error is modelled where it is measured, over 30 and 60 s of validation
//! walks (`eval --velocity-error`): its variance per axis grows at `rate + speed * |v|^2`
//! (m^2/s) while walking at `|v|` ([`Drift`]). An EKF integrating the twist takes each message as
//! independent and adds `variance * dt^2` per message, `dt` apart; for it to reach the modelled
//! position variance, each message carries its share, `(rate + speed * |v|^2) / dt`. The yaw of
//! a 6-axis orientation drifts the same way, as a random walk of `yaw_drift` rad^2/s, and the
//! angular twist carries its share of that.
//!
//! One window's own error is another matter ([`WindowError`]): it is what a consumer taking a
//! single estimate needs (to gate it, or to fuse one a second), and it is larger when the
//! network's cycled yaw turns disagree on it. That disagreement averages out within seconds, so
//! it adds nothing to the drift (measured: `docs/evaluation.md`, Covariance calibration), and the
//! odometry's twist keeps the drift share while `velocity` publishes the window's own.

use serde::{Deserialize, Serialize};

use crate::integrate::Travel;

/// A source's error measured on validation bags: what the odometry's covariance is made from
/// ([`ErrorModel`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VelocityError {
    /// Window velocity error, m/s: its RMS over both axes and along each.
    pub rmse: f64,
    pub std_x: f64,
    pub std_y: f64,
    pub windows: usize,
    /// How fast the integrated position error grows, measured over 30 and 60 s; `None` in
    /// weights written before it was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub drift: Option<Drift>,
    /// One window's error deviation by how it reads, fitted on validation windows; `None` in
    /// weights written before it was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<WindowError>,
}

/// One estimate's velocity error deviation per axis: `sqrt(floor^2 + (speed |v|)^2 + (spread
/// s)^2)` m/s, where `s` is how far the windows the estimate averages lie apart
/// ([`crate::pipeline::Estimate::spread`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowError {
    /// m/s: the error of a window read well, standing.
    pub floor: f64,
    /// The relative speed error.
    pub speed: f64,
    /// How much of the windows' disagreement is error.
    pub spread: f64,
}

impl WindowError {
    /// The variance per axis of an estimate at `speed` whose windows lie `spread` apart, (m/s)^2.
    pub fn variance(&self, speed: f64, spread: f64) -> f64 {
        self.floor.powi(2) + (self.speed * speed).powi(2) + (self.spread * spread).powi(2)
    }

    /// Its deviation, m/s.
    pub fn std(&self, speed: f64, spread: f64) -> f64 {
        self.variance(speed, spread).sqrt()
    }

    fn valid(self) -> bool {
        [self.floor, self.speed, self.spread]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            && self.floor > 0.0
    }
}

/// How fast the position error variance grows per axis: `rate + speed * |v|^2`, m^2/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drift {
    /// m^2/s: the part that walking speed does not change.
    pub rate: f64,
    /// s: the part that grows with the squared speed (a relative speed error times the time it
    /// lasts).
    pub speed: f64,
}

impl Drift {
    /// Position variance per axis gathered over `travel`, m^2.
    pub fn variance(&self, travel: Travel) -> f64 {
        self.rate * travel.seconds + self.speed * travel.speed_sq
    }

    fn valid(self) -> bool {
        [self.rate, self.speed]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            && self.rate + self.speed > 0.0
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorModel {
    /// One window's velocity error per axis, m/s, where no [`WindowError`] was measured.
    pub twist_std: f64,
    /// One window's error by how it reads; `None` where not measured, or overridden.
    pub window: Option<WindowError>,
    /// Without a measurement, the messages are taken as independent (`rate = twist_std^2 * dt`),
    /// which an EKF finds overconfident.
    pub drift: Drift,
    /// Yaw error variance growth, rad^2/s; `None` where not measured.
    pub yaw_drift: Option<f64>,
    /// The spacing of the estimates, s.
    pub interval_s: f64,
}

impl ErrorModel {
    /// From a source's measurement and the orientation's yaw drift; `twist_std` overrides the
    /// window error, with the messages taken as independent, when positive.
    pub fn new(
        measured: Option<VelocityError>,
        twist_std: f64,
        interval_s: f64,
        yaw_drift: Option<f64>,
    ) -> Result<Self, NoMeasuredError> {
        let (twist_std, drift, window) = match measured {
            _ if twist_std > 0.0 => (twist_std, None, None),
            Some(e) if e.rmse > 0.0 => {
                (e.rmse * std::f64::consts::FRAC_1_SQRT_2, e.drift, e.window)
            }
            _ => return Err(NoMeasuredError),
        };
        Ok(ErrorModel {
            twist_std,
            window: window.filter(|w| w.valid()),
            drift: drift.filter(|d| d.valid()).unwrap_or(Drift {
                rate: twist_std * twist_std * interval_s,
                speed: 0.0,
            }),
            yaw_drift: yaw_drift.filter(|q| q.is_finite() && *q > 0.0),
            interval_s,
        })
    }

    /// One estimate's own velocity error deviation per axis ([`WindowError`]), m/s.
    pub fn window_std(&self, speed: f64, spread: f64) -> f64 {
        self.window.map_or(self.twist_std, |w| w.std(speed, spread))
    }

    /// The linear twist variance per axis a message at `speed` carries (module doc), (m/s)^2.
    pub fn message_twist_variance(&self, speed: f64) -> f64 {
        (self.drift.rate + self.drift.speed * speed * speed) / self.interval_s
    }

    /// Yaw variance gathered over `seconds`, rad^2.
    pub fn yaw_variance(&self, seconds: f64) -> Option<f64> {
        self.yaw_drift.map(|q| q * seconds)
    }

    /// The angular twist variance per axis one message carries, (rad/s)^2.
    pub fn message_angular_variance(&self) -> Option<f64> {
        self.yaw_drift.map(|q| q / self.interval_s)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "output.velocity_std is 0 (use the measured error) but the velocity source carries no \
     measured error: set output.velocity_std"
)]
pub struct NoMeasuredError;

#[cfg(test)]
mod tests {
    use super::*;

    fn measured(drift: Option<Drift>) -> VelocityError {
        VelocityError {
            rmse: 0.5,
            std_x: 0.35,
            std_y: 0.35,
            windows: 100,
            drift,
            window: None,
        }
    }

    #[test]
    fn an_ekf_integrating_the_messages_reaches_the_modelled_position_variance() {
        let drift = Drift {
            rate: 0.02,
            speed: 0.1,
        };
        let m = ErrorModel::new(Some(measured(Some(drift))), 0.0, 0.05, Some(1e-4)).unwrap();
        assert!((m.twist_std - 0.5 / 2f64.sqrt()).abs() < 1e-12);
        // 30 s at 1.2 m/s in messages 50 ms apart, each adding variance * dt^2.
        let integrated = 600.0 * m.message_twist_variance(1.2) * 0.05 * 0.05;
        let travel = Travel {
            seconds: 30.0,
            speed_sq: 1.44 * 30.0,
        };
        assert!((integrated - m.drift.variance(travel)).abs() < 1e-12);
        assert!((m.drift.variance(travel) - (0.6 + 4.32)).abs() < 1e-12);
        let yaw = 600.0 * m.message_angular_variance().unwrap() * 0.05 * 0.05;
        assert!((yaw - m.yaw_variance(30.0).unwrap()).abs() < 1e-15);
    }

    #[test]
    fn without_a_measured_drift_the_messages_are_independent() {
        let m = ErrorModel::new(Some(measured(None)), 0.3, 0.05, None).unwrap();
        assert_eq!((m.twist_std, m.drift.speed, m.yaw_drift), (0.3, 0.0, None));
        assert!((m.message_twist_variance(2.0) - 0.09).abs() < 1e-12);
        assert_eq!(m.message_angular_variance(), None);
        assert_eq!(
            ErrorModel::new(None, 0.0, 0.05, Some(1e-4)),
            Err(NoMeasuredError)
        );
        let broken = Drift {
            rate: f64::NAN,
            speed: -1.0,
        };
        let m = ErrorModel::new(Some(measured(Some(broken))), 0.0, 0.05, Some(-1.0)).unwrap();
        assert_eq!((m.drift.speed, m.yaw_drift), (0.0, None));
    }

    #[test]
    fn a_window_read_poorly_claims_a_larger_error() {
        let window = WindowError {
            floor: 0.2,
            speed: 0.1,
            spread: 2.0,
        };
        let e = VelocityError {
            window: Some(window),
            ..measured(None)
        };
        let m = ErrorModel::new(Some(e), 0.0, 0.05, None).unwrap();
        assert!((m.window_std(0.0, 0.0) - 0.2).abs() < 1e-12);
        assert!((m.window_std(1.5, 0.0) - (0.04f64 + 0.0225).sqrt()).abs() < 1e-12);
        assert!((m.window_std(0.0, 0.1) - (0.04f64 + 0.04).sqrt()).abs() < 1e-12);
        // An override, or a broken measurement, falls back to the one deviation.
        let overridden = ErrorModel::new(Some(e), 0.3, 0.05, None).unwrap();
        assert_eq!(overridden.window_std(1.5, 0.1), 0.3);
        let broken = VelocityError {
            window: Some(WindowError {
                floor: 0.0,
                ..window
            }),
            ..e
        };
        let m = ErrorModel::new(Some(broken), 0.0, 0.05, None).unwrap();
        assert_eq!(m.window_std(1.5, 0.1), m.twist_std);
    }
}
