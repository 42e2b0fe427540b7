//! How well the odometry's covariance matches its errors: the twist's, window by window; the
//! position's, as the drift over 10 s to a minute against what the error model
//! ([`crate::uncertainty`]) claims for the motion integrated over it (which is what an EKF
//! integrating the twist messages gets); and the yaw's. Also the fits of the window error and
//! drift models.

use nalgebra::Vector2;
use serde::Serialize;

use crate::integrate::Travel;
use crate::uncertainty::{Drift, WindowError};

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

/// One estimate's velocity error (window frame) beside how it read: what the window error model
/// is fitted to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowResidual {
    pub error: Vector2<f64>,
    /// The estimate's speed and [`crate::pipeline::Estimate::spread`], m/s.
    pub speed: f64,
    pub spread: f64,
}

/// The window error model: its shape (how the deviation grows with speed and spread) the one
/// under which the residuals are most likely (Gaussian, the same on both axes, fitted in log
/// space by Nelder-Mead), its scale [`coverage_scale`]'s; `None` without residuals. A source
/// whose estimates never spread (one window each) gets no spread term.
pub fn fit_window(residuals: &[WindowResidual]) -> Option<WindowError> {
    if residuals.is_empty() {
        return None;
    }
    let spreads = residuals.iter().any(|r| r.spread > 0.0);
    let model = |x: [f64; 3]| WindowError {
        floor: x[0].exp(),
        speed: x[1].exp(),
        spread: if spreads { x[2].exp() } else { 0.0 },
    };
    let cost = |x: [f64; 3]| -> f64 {
        let m = model(x);
        residuals
            .iter()
            .map(|r| {
                let v = m.variance(r.speed, r.spread);
                v.ln() + r.error.norm_squared() / (2.0 * v)
            })
            .sum::<f64>()
            / residuals.len() as f64
    };
    let shape = model(nelder_mead(cost, [(0.2f64).ln(), (0.1f64).ln(), 0.0]));
    let mut z: Vec<f64> = residuals
        .iter()
        .flat_map(|r| {
            let std = shape.std(r.speed, r.spread);
            [r.error.x.abs() / std, r.error.y.abs() / std]
        })
        .collect();
    let c = coverage_scale(&mut z);
    Some(WindowError {
        floor: shape.floor * c,
        speed: shape.speed * c,
        spread: shape.spread * c,
    })
}

/// The factor on the deviations that brings the shares of error components `z` (in deviations)
/// within 1 and 2 of them nearest a Gaussian's, 68.3 and 95.4 %. Window errors are
/// heavier-tailed than a Gaussian, whose likelihood then claims too large a deviation for 1 std
/// (74 % of the networks' errors within it, measured), and a filter gating or weighing by the
/// deviation relies on those shares, not on the likelihood.
fn coverage_scale(z: &mut [f64]) -> f64 {
    z.sort_by(f64::total_cmp);
    let share = |x: f64| z.partition_point(|&v| v <= x) as f64 / z.len() as f64;
    let miss = |c: f64| (share(c) - 0.6827).powi(2) + (share(2.0 * c) - 0.9545).powi(2);
    (0..=3000)
        .map(|i| 0.5 + i as f64 * 5e-4)
        .min_by(|a, b| miss(*a).total_cmp(&miss(*b)))
        .unwrap_or(1.0)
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

/// Minimises `f` from `start` (a simplex of unit steps; 400 iterations a dimension are far more
/// than a smooth likelihood of a few parameters needs).
fn nelder_mead<const N: usize>(f: impl Fn([f64; N]) -> f64, start: [f64; N]) -> [f64; N] {
    let mut simplex: Vec<([f64; N], f64)> = (0..=N)
        .map(|i| {
            let mut x = start;
            if i > 0 {
                x[i - 1] += 1.0;
            }
            (x, f(x))
        })
        .collect();
    let at = |a: [f64; N], b: [f64; N], t: f64| -> [f64; N] {
        std::array::from_fn(|i| a[i] + t * (b[i] - a[i]))
    };
    for _ in 0..400 * N {
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (best, worst) = (simplex[0], simplex[N]);
        // The centroid of all but the worst.
        let centre: [f64; N] =
            std::array::from_fn(|i| simplex[..N].iter().map(|v| v.0[i]).sum::<f64>() / N as f64);
        let reflected = at(centre, worst.0, -1.0);
        let fr = f(reflected);
        simplex[N] = if fr < best.1 {
            let expanded = at(centre, worst.0, -2.0);
            let fe = f(expanded);
            if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            }
        } else if fr < simplex[N - 1].1 {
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
                simplex[N]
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
    fn the_window_fit_recovers_the_model_that_made_the_errors() {
        let truth = WindowError {
            floor: 0.15,
            speed: 0.2,
            spread: 1.5,
        };
        let mut rng = Rng::new(13, 0, 0);
        let residuals: Vec<WindowResidual> = (0..20_000)
            .map(|_| {
                let (speed, spread) = (rng.uniform(0.0, 2.0), rng.uniform(0.0, 0.3));
                let std = truth.std(speed, spread);
                WindowResidual {
                    error: Vector2::new(rng.normal(), rng.normal()) * std,
                    speed,
                    spread,
                }
            })
            .collect();
        let fitted = fit_window(&residuals).unwrap();
        for (got, want) in [
            (fitted.floor, truth.floor),
            (fitted.speed, truth.speed),
            (fitted.spread, truth.spread),
        ] {
            assert!((got / want - 1.0).abs() < 0.1, "{fitted:?}");
        }
        let mut coverage = Coverage::default();
        for r in &residuals {
            coverage.add_twist(r.error, fitted.std(r.speed, r.spread));
        }
        assert!((coverage.share(1) - 0.6827).abs() < 0.01);
        // Heavier tails (one error in ten three times as large): the likelihood's deviation
        // alone would hold 77 % within 1 std; the scale brings both shares near a Gaussian's.
        let heavy: Vec<WindowResidual> = residuals
            .iter()
            .enumerate()
            .map(|(i, r)| WindowResidual {
                error: r.error * if i % 10 == 0 { 3.0 } else { 1.0 },
                ..*r
            })
            .collect();
        let fitted = fit_window(&heavy).unwrap();
        let mut coverage = Coverage::default();
        for r in &heavy {
            coverage.add_twist(r.error, fitted.std(r.speed, r.spread));
        }
        assert!((0.66..0.72).contains(&coverage.share(1)), "{coverage:?}");
        assert!((0.92..0.96).contains(&coverage.share(2)), "{coverage:?}");
        // One window an estimate: no spread to weigh.
        let single: Vec<WindowResidual> = residuals
            .iter()
            .map(|r| WindowResidual { spread: 0.0, ..*r })
            .collect();
        assert_eq!(fit_window(&single).unwrap().spread, 0.0);
        assert_eq!(fit_window(&[]), None);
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
