//! How well the odometry's covariance matches its errors: the twist's, window by window; the
//! position's, as the drift over 10 s to a minute against what the error model
//! ([`crate::uncertainty`]) claims for the motion integrated over it (which is what an EKF
//! integrating the twist messages gets); and the yaw's. Also the fit of that drift model.

use nalgebra::Vector2;
use serde::Serialize;

use crate::integrate::Travel;
use crate::uncertainty::Drift;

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

    /// A position drift against the deviation claimed over its horizon: adds its NEES. A
    /// horizon over which nothing was integrated (a hole in the stream) claims nothing and is
    /// not scored.
    pub fn add_position(&mut self, drift: Vector2<f64>, std: f64) {
        if std > 0.0 {
            self.sum += self.count(drift, std);
        }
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

/// The drift over one of [`HORIZONS_S`] (index `horizon`), with the motion integrated over it:
/// what the drift model is fitted to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftPair {
    pub horizon: usize,
    pub travel: Travel,
    pub drift: Vector2<f64>,
}

/// The horizons the drift model is fitted over: those a filter fusing fixes every half minute
/// or minute leans on (10 s is shorter than the overlap effects settle).
const FITTED_HORIZONS: [usize; 2] = [1, 2];

/// The drift model under which the pairs are most likely, each set (a kind of ground truth, say)
/// and fitted horizon weighing the same whatever its number of pairs; `None` without pairs.
/// Gaussian per axis with variance `drift.variance(travel)`, fitted in log space by Nelder-Mead.
pub fn fit_drift(sets: &[&[DriftPair]]) -> Option<Drift> {
    let groups: Vec<Vec<&DriftPair>> = sets
        .iter()
        .flat_map(|set| {
            FITTED_HORIZONS.map(|h| {
                set.iter()
                    .filter(|p| p.horizon == h && p.travel.seconds > 0.0)
                    .collect::<Vec<_>>()
            })
        })
        .filter(|g| !g.is_empty())
        .collect();
    if groups.is_empty() {
        return None;
    }
    let drift = |x: [f64; 2]| Drift {
        rate: x[0].exp(),
        speed: x[1].exp(),
    };
    let cost = |x: [f64; 2]| -> f64 {
        let d = drift(x);
        groups
            .iter()
            .map(|g| {
                g.iter()
                    .map(|p| {
                        let v = d.variance(p.travel);
                        2.0 * v.ln() + p.drift.norm_squared() / v
                    })
                    .sum::<f64>()
                    / g.len() as f64
            })
            .sum()
    };
    Some(drift(nelder_mead(cost, [(0.02f64).ln(), (0.05f64).ln()])))
}

/// Minimises `f` from `start` (a 2-D simplex of unit steps; 400 iterations are far more than a
/// smooth 2-parameter likelihood needs).
fn nelder_mead(f: impl Fn([f64; 2]) -> f64, start: [f64; 2]) -> [f64; 2] {
    let mut simplex: Vec<([f64; 2], f64)> = [
        start,
        [start[0] + 1.0, start[1]],
        [start[0], start[1] + 1.0],
    ]
    .into_iter()
    .map(|x| (x, f(x)))
    .collect();
    let at =
        |a: [f64; 2], b: [f64; 2], t: f64| [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
    for _ in 0..400 {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (best, worst) = (simplex[0], simplex[2]);
        let centre = at(simplex[0].0, simplex[1].0, 0.5);
        let reflected = at(centre, worst.0, -1.0);
        let fr = f(reflected);
        simplex[2] = if fr < best.1 {
            let expanded = at(centre, worst.0, -2.0);
            let fe = f(expanded);
            if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            }
        } else if fr < simplex[1].1 {
            (reflected, fr)
        } else {
            let contracted = at(centre, worst.0, 0.5);
            let fc = f(contracted);
            if fc < worst.1 {
                (contracted, fc)
            } else {
                for v in &mut simplex[1..] {
                    v.0 = at(best.0, v.0, 0.5);
                    v.1 = f(v.0);
                }
                simplex[2]
            }
        };
    }
    simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
    simplex[0].0
}

/// The change of the heading error over one horizon's pairs: its variance rate `sum / pairs`
/// (rad^2/s) is the most likely `q` of a random walk whose variance grows as `q * t`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct YawDrift {
    /// Sum over pairs of the squared heading change over the seconds integrated.
    pub sum: f64,
    pub pairs: usize,
}

impl YawDrift {
    pub fn add(&mut self, change: f64, seconds: f64) {
        if change.is_finite() && seconds > 0.0 {
            self.sum += change * change / seconds;
            self.pairs += 1;
        }
    }

    pub fn merge(&mut self, other: &YawDrift) {
        self.sum += other.sum;
        self.pairs += other.pairs;
    }

    /// rad^2/s; NaN when none was scored.
    pub fn rate(&self) -> f64 {
        if self.pairs == 0 {
            return f64::NAN;
        }
        self.sum / self.pairs as f64
    }
}

/// The measured yaw drift rate over the fitted horizons, each weighing the same; `None` without
/// pairs.
pub fn fit_yaw_drift(horizons: &[YawDrift; HORIZONS_S.len()]) -> Option<f64> {
    let rates: Vec<f64> = FITTED_HORIZONS
        .iter()
        .map(|&h| horizons[h].rate())
        .filter(|r| r.is_finite())
        .collect();
    (!rates.is_empty()).then(|| rates.iter().sum::<f64>() / rates.len() as f64)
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
        let mut nothing = Coverage::default();
        nothing.add_position(Vector2::new(1.0, 0.0), 0.0);
        assert_eq!(nothing, Coverage::default());
        let mut pooled = Coverage::default();
        pooled.merge(&twist);
        pooled.merge(&twist);
        assert_eq!(pooled.share(1), twist.share(1));
        assert_eq!(pooled.errors, 2 * twist.errors);
        assert!(Coverage::default().share(1).is_nan() && Coverage::default().mean().is_nan());
    }

    #[test]
    fn the_drift_fit_recovers_the_model_that_made_the_drifts() {
        let truth = Drift {
            rate: 0.02,
            speed: 0.1,
        };
        let mut rng = Rng::new(11, 0, 0);
        // Slow walks in one set and brisk ones in the other, 30 and 60 s, 10 s ones ignored.
        let mut sets = [Vec::new(), Vec::new()];
        for (set, speed) in sets.iter_mut().zip([0.4, 1.3]) {
            for k in 0..3000 {
                let horizon = k % 3;
                let travel = Travel {
                    seconds: HORIZONS_S[horizon],
                    speed_sq: (speed * rng.uniform(0.5, 1.5)).powi(2) * HORIZONS_S[horizon],
                };
                let std = if horizon == 0 {
                    10.0
                } else {
                    truth.variance(travel).sqrt()
                };
                set.push(DriftPair {
                    horizon,
                    travel,
                    drift: Vector2::new(rng.normal(), rng.normal()) * std,
                });
            }
        }
        let fitted = fit_drift(&[&sets[0], &sets[1]]).unwrap();
        assert!((fitted.rate / truth.rate - 1.0).abs() < 0.15, "{fitted:?}");
        assert!((fitted.speed / truth.speed - 1.0).abs() < 0.1, "{fitted:?}");
        assert_eq!(fit_drift(&[&[]]), None);
    }

    #[test]
    fn the_yaw_drift_is_the_heading_variance_rate() {
        let mut rng = Rng::new(5, 0, 0);
        let mut horizons = [YawDrift::default(); HORIZONS_S.len()];
        for (y, h) in horizons.iter_mut().zip(HORIZONS_S) {
            for _ in 0..5000 {
                y.add(rng.normal() * (1e-3 * h).sqrt(), h);
            }
            y.add(f64::NAN, h);
        }
        assert_eq!(horizons[0].pairs, 5000);
        let q = fit_yaw_drift(&horizons).unwrap();
        assert!((q / 1e-3 - 1.0).abs() < 0.05, "{q}");
        assert_eq!(
            fit_yaw_drift(&[YawDrift::default(); HORIZONS_S.len()]),
            None
        );
    }
}
