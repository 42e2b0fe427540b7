//! How well the odometry's covariance matches its errors: the twist's, window by window, and
//! the position an EKF gets by integrating that twist. An EKF that takes each message as
//! independent adds `std^2 dt^2` of position variance per axis a message, `dt` apart:
//! `std^2 dt h` after `h` seconds. If the window errors are correlated from one message to the
//! next, the real drift over `h` exceeds that, and the coverage here shows by how much.

use nalgebra::Vector2;
use serde::Serialize;

/// The horizons position coverage is scored over, s: what a filter fusing fixes every 10 s to a
/// minute relies on between them.
pub const HORIZONS_S: [f64; 3] = [10.0, 30.0, 60.0];

/// Errors scored against the standard deviation claimed for them, the same on x and y.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Coverage {
    /// Error components (x and y) within 1, 2 and 3 claimed standard deviations.
    pub within: [usize; 3],
    pub components: usize,
    /// The sum over errors of the 2-D Gaussian negative log-likelihood (twist) or the NEES
    /// (position), and the errors summed.
    pub sum: f64,
    pub errors: usize,
}

impl Coverage {
    /// Counts one error's components against `std`; returns its normalised squared norm
    /// `|e|^2 / std^2` (the NEES of a 2-D error with covariance `std^2 I`).
    fn count(&mut self, error: Vector2<f64>, std: f64) -> f64 {
        for c in error.iter() {
            for (k, within) in self.within.iter_mut().enumerate() {
                if c.abs() <= (k + 1) as f64 * std {
                    *within += 1;
                }
            }
        }
        self.components += 2;
        self.errors += 1;
        error.norm_squared() / (std * std)
    }

    /// A window velocity error against the twist deviation: adds its NLL.
    pub fn add_twist(&mut self, error: Vector2<f64>, std: f64) {
        let nees = self.count(error, std);
        self.sum += (2.0 * std::f64::consts::PI * std * std).ln() + 0.5 * nees;
    }

    /// A position drift against the deviation integrated over its horizon: adds its NEES.
    pub fn add_position(&mut self, drift: Vector2<f64>, std: f64) {
        self.sum += self.count(drift, std);
    }

    /// Share of components within `k` (1, 2 or 3) deviations; NaN when none was scored.
    pub fn share(&self, k: usize) -> f64 {
        if self.components == 0 {
            return f64::NAN;
        }
        self.within[k - 1] as f64 / self.components as f64
    }

    /// Mean NLL (twist) or NEES (position, 2 when calibrated); NaN when none was scored.
    pub fn mean(&self) -> f64 {
        if self.errors == 0 {
            return f64::NAN;
        }
        self.sum / self.errors as f64
    }

    /// Pools another run's errors with these.
    pub fn merge(&mut self, other: &Coverage) {
        for (a, b) in self.within.iter_mut().zip(other.within) {
            *a += b;
        }
        self.components += other.components;
        self.sum += other.sum;
        self.errors += other.errors;
    }
}

/// The position deviation per axis after `horizon_s` of twist messages `interval_s` apart,
/// each with deviation `twist_std`, integrated as independent.
pub fn integrated_std(twist_std: f64, interval_s: f64, horizon_s: f64) -> f64 {
    twist_std * (interval_s * horizon_s).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn gaussian_errors_cover_as_a_gaussian_does() {
        let std = 0.3;
        let mut rng = Rng::new(7, 0, 0);
        let (mut twist, mut position) = (Coverage::default(), Coverage::default());
        for _ in 0..20_000 {
            let e = Vector2::new(rng.normal(), rng.normal()) * std;
            twist.add_twist(e, std);
            position.add_position(e, std);
        }
        for (k, want) in [(1, 0.6827), (2, 0.9545), (3, 0.9973)] {
            assert!(
                (twist.share(k) - want).abs() < 0.01,
                "{k}: {}",
                twist.share(k)
            );
        }
        // E[NEES] = 2; E[NLL] = ln(2 pi std^2) + 1.
        assert!((position.mean() - 2.0).abs() < 0.05, "{}", position.mean());
        let nll = (2.0 * std::f64::consts::PI * std * std).ln() + 1.0;
        assert!((twist.mean() - nll).abs() < 0.03, "{}", twist.mean());
        let mut pooled = Coverage::default();
        pooled.merge(&twist);
        pooled.merge(&twist);
        assert_eq!(pooled.share(1), twist.share(1));
        assert_eq!(pooled.errors, 2 * twist.errors);
        assert!(Coverage::default().share(1).is_nan() && Coverage::default().mean().is_nan());
    }
}
