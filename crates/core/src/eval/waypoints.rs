//! Scoring against sparse ground truth: fixes a surveyor tapped on a floor map every few seconds
//! (the ILC bags), with no orientation and no track between them.
//!
//! The map and the odometry frame differ by an unknown offset and yaw, which the metric solves
//! for as a user with a map would: the estimate is moved onto the first fix and turned about it
//! by the yaw that best fits the next `fit_legs` fixes (least squares, closed form), or as many
//! more as it takes to reach a fix `fit_distance` from the first: a heading read off a baseline
//! of a metre or two is noise (some ILC walks start with fixes tapped back and forth 2 m apart,
//! and a 2-leg fit there turns the whole walk at random). The
//! waypoint ATE is the RMS distance over all fixes, the first included (so standing still scores
//! the RMS distance from the first fix, the shared manifest's `zero_motion_ate_m`). The same ATE
//! with the yaw fitted over every fix shows how much of it is the early heading; the leg error
//! and the distance ratio score each leg's displacement and the length walked, which no heading
//! choice changes.

use std::collections::VecDeque;

use nalgebra::{Rotation2, Vector2};
use serde::Serialize;

use super::calibration::{Coverage, DriftPair, HORIZONS_S};
use super::{EvalError, Frame, GtPose};
use crate::integrate::Travel;
use crate::pipeline::Estimate;
use crate::uncertainty::ErrorModel;

/// Ground truth whose poses lie further apart than this (in the median) is waypoints, s.
pub const SPARSE_GAP_S: f64 = 1.0;

/// A fix this far before the first estimate, or after the last, is placed by extrapolating that
/// estimate's velocity (the first fix of an ILC walk comes ~0.6 s before the first window
/// centre); further out it goes unscored, ns.
const EXTRAPOLATE_NS: i64 = 1_000_000_000;

/// Estimates kept for fixes that arrive after the estimates passed them, ns.
const RECENT_NS: i64 = super::GROUND_TRUTH_MAX_LAG_NS;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WaypointMetrics {
    /// RMS distance to the fixes after the first-legs alignment, m.
    pub ate: f64,
    /// The same with the yaw fitted over every fix, m.
    pub ate_walk: f64,
    /// Mean over legs of |estimated - true leg displacement|, with the whole-walk yaw, m.
    pub leg_error: f64,
    /// Fixes after the first that the early yaw was fitted to.
    pub fitted: usize,
    /// The early yaw less the whole-walk yaw, rad in (-pi, pi]: the part of `ate` over
    /// `ate_walk` that comes from the first legs' heading.
    pub yaw_misfit: f64,
    /// Estimated path length between the first and last fix over the true one (the sum of the
    /// straight legs).
    pub distance_ratio: f64,
    pub length: f64,
    pub gt_length: f64,
    /// Fixes scored.
    pub fixes: usize,
    /// Seconds from the first to the last scored fix.
    pub duration: f64,
    /// The drift from fix to fix over each of [`HORIZONS_S`] against the error model's claim
    /// (empty when not given one).
    pub position_coverage: [Coverage; HORIZONS_S.len()],
}

/// A fix beside the estimate at its stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    pub stamp_ns: i64,
    pub truth: Vector2<f64>,
    /// Estimated position (odometry frame), path length and motion integrated so far, at the
    /// fix's stamp.
    pub estimate: Vector2<f64>,
    pub distance: f64,
    pub travel: Travel,
}

/// The yaw that turns each `a` onto its `b` in least squares: atan2(sum a x b, sum a . b).
pub fn fit_yaw(pairs: impl IntoIterator<Item = (Vector2<f64>, Vector2<f64>)>) -> f64 {
    let (mut dot, mut cross) = (0.0, 0.0);
    for (a, b) in pairs {
        dot += a.dot(&b);
        cross += a.perp(&b);
    }
    cross.atan2(dot)
}

/// Which fixes the first-legs yaw is fitted to: the first `fit_legs` after the first, or up to
/// the first that lies `fit_distance` (m) from it if that comes later (all, if none does).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub legs: usize,
    pub distance: f64,
}

/// A fix's drift pairs end at most this many horizons after it: a pause in the fixes must not
/// pass for the horizon.
const HORIZON_SLACK: f64 = 1.5;

/// The drift from each fix to the first fix a horizon or more later, with the whole-walk yaw
/// (the heading's error is the yaw model's, not the drift's).
fn drift_pairs(fixes: &[Fix], walk: Rotation2<f64>) -> Vec<DriftPair> {
    let seconds = |a: &Fix, b: &Fix| (b.stamp_ns - a.stamp_ns) as f64 * 1e-9;
    let mut pairs = Vec::new();
    for (horizon, &h) in HORIZONS_S.iter().enumerate() {
        for (i, a) in fixes.iter().enumerate() {
            let Some(b) = fixes[i + 1..].iter().find(|b| seconds(a, b) >= h) else {
                break;
            };
            if seconds(a, b) <= HORIZON_SLACK * h {
                pairs.push(DriftPair {
                    horizon,
                    travel: b.travel - a.travel,
                    drift: walk * (b.estimate - a.estimate) - (b.truth - a.truth),
                });
            }
        }
    }
    pairs
}

/// A walk's scores at its fixes, the fixes as frames (with the first-legs alignment) and the
/// drift pairs between them.
pub type Scored = (WaypointMetrics, Vec<Frame>, Vec<DriftPair>);

/// Scores fixes in stamp order; `model`, when given, is what the position drift is scored
/// against.
pub fn score(fixes: &[Fix], fit: Fit, model: Option<&ErrorModel>) -> Result<Scored, EvalError> {
    let (Some(first), Some(last)) = (fixes.first(), fixes.last()) else {
        return Err(EvalError::FewFixes(0));
    };
    if fixes.len() < 2 {
        return Err(EvalError::FewFixes(fixes.len()));
    }
    // Both tracks relative to the first fix.
    let relative = |f: &Fix| (f.estimate - first.estimate, f.truth - first.truth);
    let far = fixes
        .iter()
        .position(|f| (f.truth - first.truth).norm() >= fit.distance)
        .unwrap_or(fixes.len() - 1);
    let fitted = fit.legs.max(1).max(far).min(fixes.len() - 1);
    let early = Rotation2::new(fit_yaw(fixes[1..=fitted].iter().map(relative)));
    let walk = Rotation2::new(fit_yaw(fixes.iter().map(relative)));
    let yaw_misfit = (early * walk.inverse()).angle();
    let rms = |r: &Rotation2<f64>| {
        let sum: f64 = fixes
            .iter()
            .map(relative)
            .map(|(e, t)| (r * e - t).norm_squared())
            .sum();
        (sum / fixes.len() as f64).sqrt()
    };
    let legs = fixes.len() - 1;
    let leg_error = fixes
        .windows(2)
        .map(|w| (walk * (w[1].estimate - w[0].estimate) - (w[1].truth - w[0].truth)).norm())
        .sum::<f64>()
        / legs as f64;
    let gt_length: f64 = fixes
        .windows(2)
        .map(|w| (w[1].truth - w[0].truth).norm())
        .sum();
    let length = last.distance - first.distance;
    let pairs = drift_pairs(fixes, walk);
    let mut position_coverage = [Coverage::default(); HORIZONS_S.len()];
    if let Some(m) = model {
        for p in &pairs {
            position_coverage[p.horizon].add_position(p.drift, m.drift.variance(p.travel).sqrt());
        }
    }
    let frames = fixes
        .iter()
        .map(|f| {
            let (e, _) = relative(f);
            Frame {
                stamp_ns: f.stamp_ns,
                estimate: early * e + first.truth,
                truth: f.truth,
                travel: f.travel,
                heading: f64::NAN,
            }
        })
        .collect();
    Ok((
        WaypointMetrics {
            ate: rms(&early),
            ate_walk: rms(&walk),
            leg_error,
            fitted,
            yaw_misfit,
            distance_ratio: length / gt_length,
            length,
            gt_length,
            fixes: fixes.len(),
            duration: (last.stamp_ns - first.stamp_ns) as f64 * 1e-9,
            position_coverage,
        },
        frames,
        pairs,
    ))
}

/// Where the estimate stands at a fix.
type Place = (Vector2<f64>, f64, Travel);

/// The estimate's position, path length and motion integrated at `t`, between two estimates.
fn interpolate(a: &Estimate, b: &Estimate, t: i64) -> Place {
    let span = (b.stamp_ns - a.stamp_ns) as f64;
    let f = if span > 0.0 {
        (t - a.stamp_ns) as f64 / span
    } else {
        0.0
    };
    let more = b.travel - a.travel;
    (
        a.position.lerp(&b.position, f),
        a.distance + (b.distance - a.distance) * f,
        Travel {
            seconds: a.travel.seconds + more.seconds * f,
            speed_sq: a.travel.speed_sq + more.speed_sq * f,
        },
    )
}

/// `e` carried to `t` at its own velocity.
fn extrapolate(e: &Estimate, t: i64) -> Place {
    let dt = (t - e.stamp_ns) as f64 * 1e-9;
    (
        e.position + e.velocity * dt,
        e.distance + e.velocity.norm() * dt,
        Travel {
            seconds: e.travel.seconds + dt,
            speed_sq: e.travel.speed_sq + e.velocity.norm_squared() * dt,
        },
    )
}

/// Pairs fixes with the estimates as both stream by, in memory that grows with the fixes only
/// (plus the last [`RECENT_NS`] of estimates). It also tells sparse ground truth from dense by
/// the spacing of the poses it is given.
#[derive(Debug, Clone, Default)]
pub struct Waypoints {
    /// Fixes the estimates have not reached yet, in stamp order.
    waiting: VecDeque<(i64, Vector2<f64>)>,
    fixes: Vec<Fix>,
    recent: VecDeque<Estimate>,
    first_estimate_ns: Option<i64>,
    last_pose_ns: Option<i64>,
    /// Pose spacings under and over [`SPARSE_GAP_S`].
    close: usize,
    far: usize,
}

impl Waypoints {
    /// Whether the poses so far look like waypoints (spacing over [`SPARSE_GAP_S`] in the
    /// median). With fewer than two poses there is nothing dense about them.
    pub fn sparse(&self) -> bool {
        self.far >= self.close
    }

    /// Close pairs enough to call the ground truth dense (a mocap second): the caller may stop
    /// feeding it.
    pub fn surely_dense(&self) -> bool {
        self.close >= 64 && self.close > self.far
    }

    pub fn ground_truth(&mut self, pose: &GtPose) {
        let t = pose.stamp_ns;
        if let Some(last) = self.last_pose_ns {
            if (t - last).abs() as f64 * 1e-9 > SPARSE_GAP_S {
                self.far += 1;
            } else {
                self.close += 1;
            }
        }
        self.last_pose_ns = Some(t);
        let truth = pose.position.xy();
        // Already passed by the estimates: look it up in the recent ones.
        if self.recent.back().is_some_and(|e| e.stamp_ns >= t) {
            let placed = match (1..self.recent.len()).find(|&i| self.recent[i].stamp_ns >= t) {
                Some(i) if self.recent[i - 1].stamp_ns <= t => {
                    Some(interpolate(&self.recent[i - 1], &self.recent[i], t))
                }
                _ => self
                    .recent
                    .front()
                    .filter(|e| {
                        self.first_estimate_ns == Some(e.stamp_ns)
                            && e.stamp_ns - t <= EXTRAPOLATE_NS
                    })
                    .map(|e| extrapolate(e, t)),
            };
            if let Some(place) = placed {
                self.insert(t, truth, place);
            }
            return;
        }
        let i = self.waiting.partition_point(|(s, _)| *s <= t);
        self.waiting.insert(i, (t, truth));
    }

    pub fn estimate(&mut self, e: &Estimate) {
        let first = *self.first_estimate_ns.get_or_insert(e.stamp_ns);
        let previous = self.recent.back().copied();
        while let Some(&(t, truth)) = self.waiting.front()
            && t <= e.stamp_ns
        {
            self.waiting.pop_front();
            let placed = match &previous {
                Some(p) if p.stamp_ns <= t => Some(interpolate(p, e, t)),
                _ if e.stamp_ns == first && e.stamp_ns - t <= EXTRAPOLATE_NS => {
                    Some(extrapolate(e, t))
                }
                _ => None,
            };
            if let Some(place) = placed {
                self.insert(t, truth, place);
            }
        }
        self.recent.push_back(*e);
        while self
            .recent
            .front()
            .is_some_and(|f| e.stamp_ns - f.stamp_ns > RECENT_NS)
        {
            self.recent.pop_front();
        }
    }

    /// Records the fix at `t` with the estimate's position and path length there; the first of
    /// a stamp wins.
    fn insert(&mut self, t: i64, truth: Vector2<f64>, (estimate, distance, travel): Place) {
        let i = self.fixes.partition_point(|f| f.stamp_ns < t);
        if self.fixes.get(i).is_none_or(|f| f.stamp_ns != t) {
            self.fixes.insert(
                i,
                Fix {
                    stamp_ns: t,
                    truth,
                    estimate,
                    distance,
                    travel,
                },
            );
        }
    }

    /// The fixes scored: those waiting just past the last estimate are placed by extrapolation.
    pub fn finish(mut self) -> Vec<Fix> {
        if let Some(last) = self.recent.back().copied() {
            for (t, truth) in std::mem::take(&mut self.waiting) {
                if t - last.stamp_ns <= EXTRAPOLATE_NS {
                    self.insert(t, truth, extrapolate(&last, t));
                }
            }
        }
        self.fixes
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{UnitQuaternion, Vector3};

    use super::*;

    /// A walk of four straight legs at 1.25 m/s: east 10 m, north 5 m, east 10 m, south 5 m.
    fn truth_at(t: f64) -> Vector2<f64> {
        let corners = [
            (0.0, 0.0),
            (10.0, 0.0),
            (10.0, 5.0),
            (20.0, 5.0),
            (20.0, 0.0),
        ];
        let times = [0.0, 8.0, 12.0, 20.0, 24.0];
        let k = (1..times.len())
            .find(|&k| t <= times[k])
            .unwrap_or(times.len() - 1);
        let f = ((t - times[k - 1]) / (times[k] - times[k - 1])).clamp(0.0, 1.0);
        let (a, b) = (corners[k - 1], corners[k]);
        Vector2::new(a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f)
    }

    const FIX_TIMES: [f64; 6] = [0.0, 4.0, 8.0, 12.0, 20.0, 24.0];

    /// Two legs, or up to 10 m out: fixes 1 and 2 (5 and 10 m along the first leg) here.
    const FIT: Fit = Fit {
        legs: 2,
        distance: 10.0,
    };

    /// The walk as odometry sees it: turned by `yaw`, moved by `offset`, its distances scaled by
    /// `scale`, at 20 Hz from 0.5 s (a window centre) to 23.5 s.
    fn estimates(yaw: f64, offset: Vector2<f64>, scale: f64) -> Vec<Estimate> {
        let r = Rotation2::new(yaw);
        let mut distance = 0.0;
        let mut travel = Travel::default();
        let mut last: Option<Vector2<f64>> = None;
        (10..=470)
            .map(|k| {
                let t = k as f64 * 0.05;
                let p = r * (truth_at(t) * scale) + offset;
                let v = r * (truth_at(t + 0.05) - truth_at(t - 0.05)) * (scale / 0.1);
                if let Some(l) = last {
                    distance += (p - l).norm();
                    travel.seconds += 0.05;
                    travel.speed_sq += v.norm_squared() * 0.05;
                }
                last = Some(p);
                Estimate {
                    stamp_ns: k * 50_000_000,
                    span_first_ns: k * 50_000_000 - 500_000_000,
                    span_last_ns: k * 50_000_000 + 500_000_000,
                    velocity: v,
                    position: p,
                    orientation: UnitQuaternion::identity(),
                    distance,
                    travel,
                    angular_velocity: Vector3::zeros(),
                    spread: 0.0,
                }
            })
            .collect()
    }

    fn fix(t: f64) -> GtPose {
        let p = truth_at(t) + Vector2::new(100.0, -40.0);
        GtPose {
            stamp_ns: (t * 1e9) as i64,
            position: Vector3::new(p.x, p.y, 0.0),
            orientation: UnitQuaternion::identity(),
        }
    }

    /// Fixes streamed before the estimates reach them, as a bag delivers them.
    fn streamed(run: &[Estimate]) -> Vec<Fix> {
        let mut w = Waypoints::default();
        let mut fixes = FIX_TIMES.iter().map(|&t| fix(t)).peekable();
        for e in run {
            while let Some(f) = fixes.next_if(|f| f.stamp_ns <= e.stamp_ns + 500_000_000) {
                w.ground_truth(&f);
            }
            w.estimate(e);
        }
        for f in fixes {
            w.ground_truth(&f);
        }
        assert!(w.sparse());
        w.finish()
    }

    #[test]
    fn an_offset_turned_walk_scores_zero() {
        let run = estimates(2.0, Vector2::new(-3.0, 7.0), 1.0);
        let fixes = streamed(&run);
        // The first fix 0.5 s before the first estimate and the last 0.5 s after the last one
        // are placed by extrapolation.
        assert_eq!(fixes.len(), FIX_TIMES.len());
        let (m, frames, _) = score(&fixes, FIT, None).unwrap();
        assert!(
            m.ate < 1e-9 && m.ate_walk < 1e-9 && m.leg_error < 1e-9,
            "{m:?}"
        );
        assert!((m.distance_ratio - 1.0).abs() < 1e-9, "{m:?}");
        assert!(m.yaw_misfit.abs() < 1e-9, "{m:?}");
        assert!((m.gt_length - 30.0).abs() < 1e-12);
        assert_eq!(m.fixes, 6);
        assert!((m.duration - 24.0).abs() < 1e-12);
        assert!((frames[3].estimate - frames[3].truth).norm() < 1e-9);
    }

    #[test]
    fn a_short_walk_covers_its_share_of_the_distance() {
        // At 0.8 of the true scale every relative vector is 0.8 times the truth, whatever the
        // yaw: leg i misses 0.2 of its length, and fix i 0.2 of its distance from the first.
        let run = estimates(-1.0, Vector2::new(5.0, 5.0), 0.8);
        let (m, _, _) = score(&streamed(&run), FIT, None).unwrap();
        assert!((m.distance_ratio - 0.8).abs() < 1e-9, "{m:?}");
        let rel: Vec<f64> = FIX_TIMES.iter().map(|&t| truth_at(t).norm()).collect();
        let ate = (rel.iter().map(|d| (0.2 * d).powi(2)).sum::<f64>() / 6.0).sqrt();
        assert!((m.ate - ate).abs() < 1e-9 && (m.ate_walk - ate).abs() < 1e-9);
        // Legs of 5, 5, 5, 10 and 5 m.
        assert!((m.leg_error - 0.2 * 30.0 / 5.0).abs() < 1e-9, "{m:?}");
    }

    #[test]
    fn the_drift_between_fixes_a_horizon_apart_is_scored_against_the_model() {
        let fixes = streamed(&estimates(-1.0, Vector2::new(5.0, 5.0), 0.8));
        let model = ErrorModel {
            twist_std: 0.3,
            window: None,
            drift: crate::uncertainty::Drift {
                rate: 0.01,
                speed: 0.05,
            },
            yaw_drift: None,
            interval_s: 0.05,
        };
        let (m, _, pairs) = score(&fixes, FIT, Some(&model)).unwrap();
        // 10 s on: 0 -> 12, 8 -> 20 and 12 -> 24 s (4 -> 20 s is over 1.5 horizons); the walk
        // lasts 24 s, so nothing 30 s on.
        assert_eq!(pairs.len(), 3, "{pairs:?}");
        assert!(pairs.iter().all(|p| p.horizon == 0));
        // At 0.8 of the scale, the drift is a fifth of the true displacement, backwards.
        let (a, b) = (&fixes[0], &fixes[3]);
        let want = -0.2 * (b.truth - a.truth);
        assert!((pairs[0].drift - want).norm() < 1e-6, "{:?}", pairs[0]);
        assert!(
            (pairs[0].travel.seconds - 12.0).abs() < 1e-9,
            "{:?}",
            pairs[0]
        );
        assert_eq!(m.position_coverage[0].errors, 3);
        assert_eq!(m.position_coverage[1].errors, 0);
    }

    #[test]
    fn a_heading_error_on_the_first_legs_is_the_early_alignment_only() {
        // The first two fixes (both along the first leg) turned 0.1 rad off: the early yaw fits
        // them exactly and turns the rest of the walk; the whole-walk yaw shares the error out.
        let mut fixes = streamed(&estimates(0.0, Vector2::zeros(), 1.0));
        let origin = fixes[0].estimate;
        for f in &mut fixes[1..3] {
            f.estimate = Rotation2::new(0.1) * (f.estimate - origin) + origin;
        }
        let (m, frames, _) = score(&fixes, FIT, None).unwrap();
        // After turning back 0.1 rad, the later fixes sit 2 sin(0.05) |p| from the truth.
        let expected: f64 = fixes[3..]
            .iter()
            .map(|f| (2.0 * 0.05f64.sin() * (f.truth - fixes[0].truth).norm()).powi(2))
            .sum::<f64>();
        assert!((m.ate - (expected / 6.0).sqrt()).abs() < 1e-9, "{m:?}");
        assert!(m.ate_walk < m.ate, "{m:?}");
        // The early yaw turns back the full 0.1 rad, the walk's only part of it.
        assert!(-0.1 < m.yaw_misfit && m.yaw_misfit < -0.01, "{m:?}");
        assert!((frames[2].estimate - frames[2].truth).norm() < 1e-9);
        // The legs' lengths are unchanged, so the path length is too.
        assert!((m.distance_ratio - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_start_tapped_back_and_forth_is_fitted_further_out() {
        // Fixes 1 and 2 a metre from the start, with a 0.5 m heading-free error each: fitted to
        // them alone the yaw is anyone's guess; with the 10 m rule it is fitted up to fix 4.
        let run = estimates(0.4, Vector2::zeros(), 1.0);
        let mut fixes = streamed(&run);
        let origin = (fixes[0].truth, fixes[0].estimate);
        let turn = Rotation2::new(0.4);
        for (f, wrong) in fixes[1..3]
            .iter_mut()
            .zip([Vector2::new(0.5, 0.5), Vector2::new(-0.5, 0.5)])
        {
            f.truth = origin.0 + Vector2::new(1.0, 0.0);
            f.estimate = origin.1 + turn * (Vector2::new(1.0, 0.0) + wrong);
        }
        let (m, _, _) = score(&fixes, FIT, None).unwrap();
        // Fix 3 (10, 5) is 11.2 m out; fix 2 is 1 m out.
        assert_eq!(m.fitted, 3);
        let (strict, _, _) = score(
            &fixes,
            Fit {
                legs: 2,
                distance: 0.0,
            },
            None,
        )
        .unwrap();
        assert_eq!(strict.fitted, 2);
        assert!(m.ate < 0.5 && strict.ate > 1.0, "{m:?} {strict:?}");
    }

    #[test]
    fn standing_still_scores_the_distance_from_the_first_fix() {
        let run = estimates(0.0, Vector2::new(1.0, 1.0), 0.0);
        let (m, _, _) = score(&streamed(&run), FIT, None).unwrap();
        let rel: Vec<f64> = FIX_TIMES.iter().map(|&t| truth_at(t).norm()).collect();
        let ate = (rel.iter().map(|d| d * d).sum::<f64>() / 6.0).sqrt();
        assert!(
            (m.ate - ate).abs() < 1e-9 && m.distance_ratio == 0.0,
            "{m:?}"
        );
    }

    #[test]
    fn late_fixes_and_dense_poses() {
        // Fixes arriving after the estimates passed them are placed all the same.
        let run = estimates(0.3, Vector2::zeros(), 1.0);
        let mut w = Waypoints::default();
        for e in &run {
            w.estimate(e);
        }
        for &t in &FIX_TIMES[1..5] {
            w.ground_truth(&fix(t));
        }
        let fixes = w.finish();
        assert_eq!(fixes.len(), 4);
        assert!(score(&fixes, FIT, None).unwrap().0.ate < 1e-9);
        // A 60 Hz track is dense.
        let mut dense = Waypoints::default();
        for k in 0..100 {
            dense.ground_truth(&fix(k as f64 / 60.0));
        }
        assert!(!dense.sparse() && dense.surely_dense());
        assert_eq!(score(&[], FIT, None).unwrap_err(), EvalError::FewFixes(0));
    }
}
