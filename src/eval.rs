//! Evaluation against ground truth, as `method.md` section 5 and RoNIN define it.
//!
//! The estimate is aligned by the RoNIN protocol (start position, and the yaw between the first
//! ground-truth orientation and the first game rotation vector), then scored on the frames where
//! ground truth exists: ATE, RTE over a long and a short horizon (Euclidean norm; RoNIN's
//! short-sequence rule), and the RMSE of each window's velocity against the ground-truth window
//! velocity.

use nalgebra::{Rotation2, UnitQuaternion, Vector2, Vector3};
use serde::Serialize;

use crate::align::yaw;
use crate::pipeline::Estimate;

/// One ground-truth pose (mocap), world frame of the recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtPose {
    pub stamp_ns: i64,
    pub position: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
}

/// Ground-truth track, interpolated between samples no further apart than `max_gap`.
#[derive(Debug, Clone)]
pub struct GroundTruth {
    poses: Vec<GtPose>,
    max_gap_ns: i64,
}

impl GroundTruth {
    pub fn new(mut poses: Vec<GtPose>, max_gap_s: f64) -> Self {
        poses.sort_by_key(|p| p.stamp_ns);
        poses.dedup_by_key(|p| p.stamp_ns);
        GroundTruth {
            poses,
            max_gap_ns: (max_gap_s * 1e9) as i64,
        }
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The two poses around `t` and the fraction between them, if ground truth covers `t`.
    fn bracket(&self, t: i64) -> Option<(&GtPose, &GtPose, f64)> {
        let i = self.poses.partition_point(|p| p.stamp_ns < t);
        let b = self.poses.get(i)?;
        if b.stamp_ns == t {
            return Some((b, b, 0.0));
        }
        let a = self.poses.get(i.checked_sub(1)?)?;
        let span = b.stamp_ns - a.stamp_ns;
        (span <= self.max_gap_ns).then(|| (a, b, (t - a.stamp_ns) as f64 / span as f64))
    }

    pub fn position_at(&self, t: i64) -> Option<Vector2<f64>> {
        self.bracket(t).map(|(a, b, f)| {
            let p = a.position.lerp(&b.position, f);
            Vector2::new(p.x, p.y)
        })
    }

    pub fn orientation_at(&self, t: i64) -> Option<UnitQuaternion<f64>> {
        self.bracket(t).map(|(a, b, f)| {
            a.orientation
                .try_slerp(&b.orientation, f, 1e-12)
                .unwrap_or(b.orientation)
        })
    }

    /// Horizontal path length of the track, m.
    pub fn length(&self) -> f64 {
        self.poses
            .windows(2)
            .filter(|w| w[1].stamp_ns - w[0].stamp_ns <= self.max_gap_ns)
            .map(|w| (w[1].position - w[0].position).xy().norm())
            .sum()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// The RTE horizon, s (1 minute in RoNIN and the paper).
    pub rte_horizon: f64,
    /// The short RTE horizon the mocap room does not cap, s.
    pub rte_short_horizon: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            rte_horizon: 60.0,
            rte_short_horizon: 10.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Absolute trajectory error, m.
    pub ate: f64,
    /// Relative trajectory error over `rte_horizon`, m.
    pub rte: f64,
    /// Relative trajectory error over `rte_short_horizon`, m.
    pub rte_short: f64,
    /// RMSE of window velocities against ground truth, m/s, after the RoNIN alignment (`NaN` if
    /// no window has ground truth at both ends).
    pub vel_rmse: f64,
    /// The same in each window's own frame: the ground-truth velocity turned by the yaw between
    /// the mocap and the window's orientation at its centre. This is the networks' training
    /// target and the heading the published twist is in, so the orientation source's yaw drift
    /// since the alignment does not count (`NaN` where no window has ground truth).
    pub vel_rmse_window: f64,
    /// Horizontal path length of the scored estimate and of the ground truth at the same
    /// frames, m (their ratio shows a scale error).
    pub length: f64,
    pub gt_length: f64,
    /// Frames scored (outputs with ground truth).
    pub frames: usize,
    /// Seconds from the first to the last scored frame.
    pub duration: f64,
}

/// One scored frame: aligned estimate beside ground truth (what the TUM export writes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub stamp_ns: i64,
    pub estimate: Vector2<f64>,
    pub truth: Vector2<f64>,
}

#[derive(Debug, Clone)]
pub struct Evaluation {
    pub metrics: Metrics,
    pub frames: Vec<Frame>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EvalError {
    #[error("no output overlaps the ground truth")]
    NoOverlap,
    #[error("fewer than two outputs have ground truth")]
    TooShort,
}

/// RoNIN's alignment: rotation (yaw of gt_ori * grv^-1) and translation taking the estimate's
/// first frame with ground truth onto it.
fn ronin_alignment(
    estimates: &[Estimate],
    gt: &GroundTruth,
) -> Option<(Rotation2<f64>, Vector2<f64>)> {
    estimates.iter().find_map(|e| {
        let p = gt.position_at(e.stamp_ns)?;
        let q = gt.orientation_at(e.stamp_ns)?;
        let r = Rotation2::new(yaw(&(q * e.orientation.inverse())));
        Some((r, p - r * e.position))
    })
}

/// RMS of endpoint drift over `delta` frames, RoNIN's RTE with the Euclidean norm. Shorter
/// sequences use the whole length, scaled by `delta / n` as RoNIN does.
pub fn relative_error(est: &[Vector2<f64>], gt: &[Vector2<f64>], delta: usize) -> f64 {
    let n = est.len();
    let (d, scale) = if n > delta {
        (delta, 1.0)
    } else {
        (n - 1, delta as f64 / n as f64)
    };
    let sum: f64 = (0..n - d)
        .map(|i| ((est[i + d] - est[i]) - (gt[i + d] - gt[i])).norm_squared())
        .sum();
    (sum / (n - d) as f64).sqrt() * scale
}

fn path_length(p: &[Vector2<f64>]) -> f64 {
    p.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

pub fn evaluate(
    estimates: &[Estimate],
    gt: &GroundTruth,
    config: &EvalConfig,
) -> Result<Evaluation, EvalError> {
    let (r, t) = ronin_alignment(estimates, gt).ok_or(EvalError::NoOverlap)?;
    let frames: Vec<Frame> = estimates
        .iter()
        .filter_map(|e| {
            Some(Frame {
                stamp_ns: e.stamp_ns,
                estimate: r * e.position + t,
                truth: gt.position_at(e.stamp_ns)?,
            })
        })
        .collect();
    if frames.len() < 2 {
        return Err(EvalError::TooShort);
    }
    let n = frames.len();
    let duration = (frames[n - 1].stamp_ns - frames[0].stamp_ns) as f64 * 1e-9;
    // Output rate from the typical spacing, so frames skipped in ground-truth holes do not
    // shorten the horizon (evo counts its delta in frames too).
    let mut spacing: Vec<i64> = frames
        .windows(2)
        .map(|w| w[1].stamp_ns - w[0].stamp_ns)
        .collect();
    spacing.sort_unstable();
    let rate = 1e9 / spacing[spacing.len() / 2] as f64;
    let est: Vec<Vector2<f64>> = frames.iter().map(|f| f.estimate).collect();
    let truth: Vec<Vector2<f64>> = frames.iter().map(|f| f.truth).collect();
    let ate = (frames
        .iter()
        .map(|f| (f.estimate - f.truth).norm_squared())
        .sum::<f64>()
        / n as f64)
        .sqrt();
    let frames_for = |seconds: f64| ((seconds * rate).round() as usize).max(1);
    let rms = |errors: &[f64]| {
        if errors.is_empty() {
            f64::NAN
        } else {
            (errors.iter().sum::<f64>() / errors.len() as f64).sqrt()
        }
    };
    let (aligned, own): (Vec<f64>, Vec<f64>) = estimates
        .iter()
        .filter_map(|e| {
            let a = gt.position_at(e.window_first_ns)?;
            let b = gt.position_at(e.window_last_ns)?;
            let q = gt.orientation_at(e.stamp_ns)?;
            let dt = (e.window_last_ns - e.window_first_ns) as f64 * 1e-9;
            let truth = (b - a) / dt;
            let to_window = Rotation2::new(-yaw(&(q * e.orientation.inverse())));
            Some((
                (r * e.velocity - truth).norm_squared(),
                (e.velocity - to_window * truth).norm_squared(),
            ))
        })
        .unzip();
    Ok(Evaluation {
        metrics: Metrics {
            ate,
            rte: relative_error(&est, &truth, frames_for(config.rte_horizon)),
            rte_short: relative_error(&est, &truth, frames_for(config.rte_short_horizon)),
            vel_rmse: rms(&aligned),
            vel_rmse_window: rms(&own),
            length: path_length(&est),
            gt_length: path_length(&truth),
            frames: n,
            duration,
        },
        frames,
    })
}

/// TUM trajectory text (`stamp x y z qx qy qz qw`), identity orientation: our metrics are
/// translational, and with equal orientations evo's RPE translation equals our RTE.
pub fn tum(frames: &[Frame], truth: bool) -> String {
    let mut out = String::with_capacity(frames.len() * 64);
    for f in frames {
        let p = if truth { f.truth } else { f.estimate };
        out.push_str(&format!(
            "{}.{:09} {:.9} {:.9} 0 0 0 0 1\n",
            f.stamp_ns / 1_000_000_000,
            f.stamp_ns % 1_000_000_000,
            p.x,
            p.y
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight_gt(seconds: f64, speed: f64) -> GroundTruth {
        let poses = (0..=(seconds * 60.0) as i64)
            .map(|i| GtPose {
                stamp_ns: i * 1_000_000_000 / 60,
                position: Vector3::new(i as f64 / 60.0 * speed, 5.0, 1.0),
                orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
            })
            .collect();
        GroundTruth::new(poses, 0.25)
    }

    /// Estimates walking along the game frame's own x axis, whose yaw is off by -0.5 rad.
    fn estimates(seconds: f64, speed: f64) -> Vec<Estimate> {
        let yaw_game = 0.3 - 0.5;
        let dir = Rotation2::new(0.5).inverse() * Vector2::x();
        (10..(seconds * 20.0) as i64)
            .map(|k| {
                let t = k as f64 / 20.0;
                Estimate {
                    stamp_ns: k * 50_000_000,
                    window_first_ns: k * 50_000_000 - 497_500_000,
                    window_last_ns: k * 50_000_000 + 497_500_000,
                    velocity: dir * speed,
                    position: dir * speed * (t - 0.5),
                    orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_game),
                    distance: 0.0,
                }
            })
            .collect()
    }

    #[test]
    fn perfect_estimate_scores_zero_after_ronin_alignment() {
        let gt = straight_gt(120.0, 1.0);
        let e = evaluate(&estimates(119.0, 1.0), &gt, &EvalConfig::default()).unwrap();
        assert!(e.metrics.ate < 1e-9, "{:?}", e.metrics);
        assert!(e.metrics.rte < 1e-9 && e.metrics.rte_short < 1e-9);
        assert!(e.metrics.vel_rmse < 1e-9 && e.metrics.vel_rmse_window < 1e-9);
    }

    #[test]
    fn standing_still_scores_the_distance_walked() {
        let gt = straight_gt(120.0, 1.0);
        let e = evaluate(&estimates(119.0, 0.0), &gt, &EvalConfig::default()).unwrap();
        // Drift over exactly 60 s at 1 m/s is 60 m; 10 s gives 10 m; velocity error 1 m/s.
        assert!((e.metrics.rte - 60.0).abs() < 1e-6, "{:?}", e.metrics);
        assert!((e.metrics.rte_short - 10.0).abs() < 1e-6);
        assert!((e.metrics.vel_rmse - 1.0).abs() < 1e-9);
        assert!((e.metrics.vel_rmse_window - 1.0).abs() < 1e-9);
    }

    #[test]
    fn short_sequences_scale_the_whole_length_drift() {
        // 30 frames vs a 60-frame horizon: the 29-frame drift scaled by 60/30.
        let est: Vec<Vector2<f64>> = (0..30).map(|_| Vector2::zeros()).collect();
        let gt: Vec<Vector2<f64>> = (0..30).map(|i| Vector2::new(i as f64, 0.0)).collect();
        assert!((relative_error(&est, &gt, 60) - 29.0 * 2.0).abs() < 1e-12);
    }

    #[test]
    fn frames_in_ground_truth_holes_are_skipped() {
        let gt = straight_gt(20.0, 1.0);
        let mut poses = gt.poses.clone();
        poses.retain(|p| !(5_000_000_000..6_000_000_000).contains(&p.stamp_ns));
        let holed = GroundTruth::new(poses, 0.25);
        assert!(holed.position_at(5_500_000_000).is_none());
        assert!(holed.position_at(4_000_000_000).is_some());
        let e = evaluate(&estimates(19.0, 1.0), &holed, &EvalConfig::default()).unwrap();
        assert_eq!(e.metrics.frames, estimates(19.0, 1.0).len() - 20);
    }

    #[test]
    fn no_overlap_is_an_error() {
        let gt = GroundTruth::new(Vec::new(), 0.25);
        assert_eq!(
            evaluate(&estimates(10.0, 1.0), &gt, &EvalConfig::default()).unwrap_err(),
            EvalError::NoOverlap
        );
    }
}
