//! Evaluation against ground truth, as `method.md` section 5 and RoNIN define it.
//!
//! The estimate is aligned by the RoNIN protocol (start position, and the yaw between the first
//! ground-truth orientation and the first game rotation vector), then scored on the frames where
//! ground truth exists: ATE, RTE over a long and a short horizon (Euclidean norm; RoNIN's
//! short-sequence rule), and the RMSE of each window's velocity against the ground-truth window
//! velocity.
//!
//! [`Scorer`] does it as the estimates and the ground truth stream by, in memory that does not
//! grow with the recording, so an hour-long replay is scored as it is read. Ground truth that is
//! sparse fixes (a surveyor's waypoints) is scored at the fixes instead ([`waypoints`]).

pub mod calibration;
pub mod waypoints;

use std::collections::VecDeque;

use nalgebra::{Rotation2, UnitQuaternion, Vector2, Vector3};
use serde::Serialize;

use crate::align::yaw;
use crate::integrate::Travel;
use crate::pipeline::Estimate;
use crate::uncertainty::{Drift as DriftModel, ErrorModel};
use calibration::{Coverage, DriftPair, HORIZONS_S, WindowResidual, YawDrift};
use waypoints::{WaypointMetrics, Waypoints};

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
    poses: VecDeque<GtPose>,
    max_gap_ns: i64,
}

impl GroundTruth {
    pub fn new(mut poses: Vec<GtPose>, max_gap_s: f64) -> Self {
        poses.sort_by_key(|p| p.stamp_ns);
        poses.dedup_by_key(|p| p.stamp_ns);
        GroundTruth {
            poses: poses.into(),
            max_gap_ns: (max_gap_s * 1e9) as i64,
        }
    }

    /// Adds a pose in stamp order; the first pose of a stamp wins, as in [`GroundTruth::new`].
    pub fn push(&mut self, pose: GtPose) {
        let i = self.poses.partition_point(|p| p.stamp_ns < pose.stamp_ns);
        if self
            .poses
            .get(i)
            .is_none_or(|p| p.stamp_ns != pose.stamp_ns)
        {
            self.poses.insert(i, pose);
        }
    }

    /// Drops the poses no lookup at `t` or later needs.
    fn forget_before(&mut self, t: i64) {
        let i = self.poses.partition_point(|p| p.stamp_ns < t);
        self.poses.drain(..i.saturating_sub(1));
    }

    fn last_stamp(&self) -> Option<i64> {
        self.poses.back().map(|p| p.stamp_ns)
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    pub fn poses(&self) -> impl Iterator<Item = &GtPose> {
        self.poses.iter()
    }

    /// Waypoints rather than a track: poses more than [`waypoints::SPARSE_GAP_S`] apart in the
    /// median.
    pub fn sparse(&self) -> bool {
        let mut gaps: Vec<i64> = self
            .poses
            .iter()
            .zip(self.poses.iter().skip(1))
            .map(|(a, b)| b.stamp_ns - a.stamp_ns)
            .collect();
        gaps.sort_unstable();
        gaps.get(gaps.len() / 2)
            .is_some_and(|&g| g as f64 * 1e-9 > waypoints::SPARSE_GAP_S)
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
}

#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// The RTE horizon, s (1 minute in RoNIN and the paper).
    pub rte_horizon: f64,
    /// The short RTE horizon the mocap room does not cap, s.
    pub rte_short_horizon: f64,
    /// Seconds after the first window's start left unscored; the RoNIN alignment is taken at the
    /// first frame after them. An orientation filter started with the recording (the shared
    /// bags' Fusion AHRS, whose initialisation ramps its gain down over 3 s) swings its yaw
    /// while it settles, by a median 11 and up to 198 degrees over the 63 shared bags (1-2
    /// degrees in the next 3 s), and aligning on that one unsettled frame would turn the whole
    /// scored trajectory by it. 0: RoNIN's protocol on the very first frame.
    pub settle: f64,
    /// Whether the ground truth is a dense track or waypoints.
    pub ground_truth: GroundTruthKind,
    /// Fixes after the first that the waypoint alignment's yaw is fitted to, at least.
    pub fit_legs: usize,
    /// ... and at least up to the first fix this far from the first, m.
    pub fit_distance: f64,
}

/// How a bag's ground truth is scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GroundTruthKind {
    /// Waypoints when its poses lie more than [`waypoints::SPARSE_GAP_S`] apart in the median,
    /// dense otherwise.
    #[default]
    Auto,
    /// A track (mocap): ATE, RTE and velocity errors at every output.
    Dense,
    /// Fixes: the waypoint metrics at each fix.
    Waypoints,
}

impl std::str::FromStr for GroundTruthKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(GroundTruthKind::Auto),
            "dense" => Ok(GroundTruthKind::Dense),
            "waypoints" => Ok(GroundTruthKind::Waypoints),
            _ => Err(format!(
                "unknown ground-truth kind {s:?} (auto, dense or waypoints)"
            )),
        }
    }
}

impl GroundTruthKind {
    /// Whether ground truth is scored at its fixes: the one place that decides it. `looks_sparse`
    /// says what the poses' spacing shows, and is asked only under `Auto`.
    pub fn scores_waypoints(self, looks_sparse: impl FnOnce() -> bool) -> bool {
        match self {
            GroundTruthKind::Dense => false,
            GroundTruthKind::Waypoints => true,
            GroundTruthKind::Auto => looks_sparse(),
        }
    }
}

impl EvalConfig {
    pub fn fit(&self) -> waypoints::Fit {
        waypoints::Fit {
            legs: self.fit_legs,
            distance: self.fit_distance,
        }
    }

    /// The settling time in stream nanoseconds: outputs stamped before the first window's start
    /// plus this go unscored.
    pub fn settle_ns(&self) -> i64 {
        (self.settle * 1e9) as i64
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            rte_horizon: 60.0,
            rte_short_horizon: 10.0,
            settle: 3.0,
            ground_truth: GroundTruthKind::Auto,
            fit_legs: 2,
            fit_distance: 10.0,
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
    /// The window-frame error's RMS along each axis of the odometry frame, m/s: what the
    /// twist's per-axis standard deviation claims to be.
    pub vel_window_x: f64,
    pub vel_window_y: f64,
    /// Over the walking windows, in each window's own frame ([`Walking`]): the mean absolute
    /// angle between the estimated and the true velocity, degrees, and the distance covered
    /// along the true direction over the true distance.
    pub direction_error: f64,
    pub speed_ratio: f64,
    /// Windows with ground truth at both ends (the velocity terms).
    pub windows: usize,
    /// The window velocity errors against the deviation the odometry reports for each
    /// ([`ErrorModel::window_std`]; empty when the scorer was not told the model).
    pub twist_coverage: Coverage,
    /// The drift over each of [`HORIZONS_S`] against the error model's claim for the motion
    /// integrated over it, which an EKF integrating the twist gets (empty when not told the
    /// model, or shorter runs).
    pub position_coverage: [Coverage; HORIZONS_S.len()],
    /// The heading error's change over each of [`HORIZONS_S`].
    pub yaw_drift: [YawDrift; HORIZONS_S.len()],
    /// Horizontal path length of the scored estimate and of the ground truth at the same
    /// frames, m (their ratio shows a scale error).
    pub length: f64,
    pub gt_length: f64,
    /// Frames scored (outputs with ground truth).
    pub frames: usize,
    /// Seconds from the first to the last scored frame.
    pub duration: f64,
}

impl Metrics {
    /// Share of the windows' velocity components (x and y) whose error lies within the twist
    /// standard deviation the odometry reports (about 68 % for a calibrated Gaussian; `NaN`
    /// when the scorer was not told it).
    pub fn within_std(&self) -> f64 {
        self.twist_coverage.share(1)
    }
}

/// One scored frame: aligned estimate beside ground truth (what the TUM export writes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    pub stamp_ns: i64,
    pub estimate: Vector2<f64>,
    pub truth: Vector2<f64>,
    /// The motion integrated up to this frame.
    pub travel: Travel,
    /// The odometry's heading error since the alignment, rad (NaN without a true orientation).
    pub heading: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub metrics: Metrics,
    pub frames: Vec<Frame>,
    pub pairs: Vec<DriftPair>,
    pub windows: Vec<WindowResidual>,
}

/// A bag's metrics, by the kind of its ground truth.
#[allow(clippy::large_enum_variant)] // one per bag and method, never in a hot loop
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Score {
    Dense(Metrics),
    Waypoints(WaypointMetrics),
}

impl Score {
    pub fn dense(&self) -> Option<Metrics> {
        match self {
            Score::Dense(m) => Some(*m),
            Score::Waypoints(_) => None,
        }
    }

    pub fn waypoints(&self) -> Option<WaypointMetrics> {
        match self {
            Score::Waypoints(m) => Some(*m),
            Score::Dense(_) => None,
        }
    }

    /// The estimate's path length over the truth's: the horizontal lengths at the scored
    /// frames, or between the fixes (NaN where the truth did not move).
    pub fn distance_ratio(&self) -> f64 {
        match self {
            Score::Dense(m) if m.gt_length > 0.0 => m.length / m.gt_length,
            Score::Dense(_) => f64::NAN,
            Score::Waypoints(m) => m.distance_ratio,
        }
    }

    /// The trajectory error, m: the ATE, or the waypoint ATE.
    pub fn ate(&self) -> f64 {
        match self {
            Score::Dense(m) => m.ate,
            Score::Waypoints(m) => m.ate,
        }
    }
}

/// A scored run: its metrics and, when kept, its aligned frames (each fix, for waypoints).
#[derive(Debug, Clone, PartialEq)]
pub struct Scored {
    pub score: Score,
    pub frames: Vec<Frame>,
    /// The drift pairs and window residuals the error model is fitted to (kept with the
    /// frames; no windows for waypoints).
    pub pairs: Vec<DriftPair>,
    pub windows: Vec<WindowResidual>,
}

#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum EvalError {
    #[error("no output overlaps the ground truth")]
    NoOverlap,
    #[error("fewer than two outputs have ground truth")]
    TooShort,
    #[error("no output with ground truth after the first {0} s (--settle)")]
    Settling(f64),
    #[error("{0} waypoint fix(es) within the outputs' span; scoring needs two")]
    FewFixes(usize),
}

/// RoNIN's RTE over `delta` frames (RMS of endpoint drift, Euclidean norm), kept over the last
/// `delta` frames only; over the calibration horizons also the drift's and the heading's
/// calibration.
#[derive(Debug, Clone)]
struct Rte {
    delta: usize,
    recent: VecDeque<Frame>,
    sum: f64,
    pairs: usize,
    /// Each drift scored against the model's claim, when given.
    coverage: Option<(DriftModel, Coverage)>,
    yaw: YawDrift,
    /// The index in [`HORIZONS_S`], and the pairs when kept.
    horizon: usize,
    kept: Option<Vec<DriftPair>>,
}

impl Rte {
    fn new(delta: usize) -> Self {
        Rte {
            delta,
            recent: VecDeque::with_capacity(delta + 1),
            sum: 0.0,
            pairs: 0,
            coverage: None,
            yaw: YawDrift::default(),
            horizon: 0,
            kept: None,
        }
    }

    fn push(&mut self, f: Frame) {
        if self.recent.len() == self.delta
            && let Some(a) = self.recent.pop_front()
        {
            let d = drift(&a, &f);
            self.sum += d.norm_squared();
            self.pairs += 1;
            let travel = f.travel - a.travel;
            if let Some((model, coverage)) = &mut self.coverage {
                coverage.add_position(d, model.variance(travel).sqrt());
            }
            let turn = Rotation2::new(f.heading) * Rotation2::new(a.heading).inverse();
            self.yaw.add(turn.angle(), travel.seconds);
            if let Some(kept) = &mut self.kept {
                kept.push(DriftPair {
                    horizon: self.horizon,
                    travel,
                    drift: d,
                });
            }
        }
        self.recent.push_back(f);
    }

    /// Sequences no longer than the horizon use the whole length, scaled by `delta / n` as
    /// RoNIN does.
    fn value(&self, first: &Frame, last: &Frame, frames: usize) -> f64 {
        if self.pairs > 0 {
            (self.sum / self.pairs as f64).sqrt()
        } else {
            drift(first, last).norm() * self.delta as f64 / frames as f64
        }
    }
}

/// Frames `interval_s` apart in a horizon of `seconds` (at least one).
fn frames_in(seconds: f64, interval_s: f64) -> usize {
    ((seconds / interval_s).round() as usize).max(1)
}

fn drift(a: &Frame, b: &Frame) -> Vector2<f64> {
    (b.estimate - a.estimate) - (b.truth - a.truth)
}

/// Windows slower than this have no walking direction to read speed or heading along, m/s.
pub const WALKING: f64 = 0.2;

/// How velocity estimates read the walking windows (true speed over [`WALKING`]): the distance
/// they cover along each window's true direction, and how far from it they point. Both are free
/// of the sway and corner-cutting a path-length ratio mixes in.
#[derive(Debug, Clone, Copy, Default)]
pub struct Walking {
    along: f64,
    speed: f64,
    /// Absolute angles summed, rad, over the windows whose estimate moves at all.
    angle: f64,
    pointed: usize,
}

impl Walking {
    /// One window's estimated and true velocity, in the same frame.
    pub fn add(&mut self, estimate: Vector2<f64>, truth: Vector2<f64>) {
        let speed = truth.norm();
        if speed <= WALKING {
            return;
        }
        self.along += estimate.dot(&truth) / speed;
        self.speed += speed;
        // Standing still points nowhere: such a window has no direction to be wrong in.
        if estimate.norm() > 1e-9 {
            self.angle += estimate.perp(&truth).atan2(estimate.dot(&truth)).abs();
            self.pointed += 1;
        }
    }

    /// Distance covered along the true directions over the true distance: below 1 the estimate
    /// reads the walks short (`NaN` without a walking window).
    pub fn speed_ratio(&self) -> f64 {
        if self.speed > 0.0 {
            self.along / self.speed
        } else {
            f64::NAN
        }
    }

    /// The mean absolute angle between estimated and true velocity, degrees (`NaN` where no
    /// estimate moved).
    pub fn direction_error(&self) -> f64 {
        if self.pointed > 0 {
            (self.angle / self.pointed as f64).to_degrees()
        } else {
            f64::NAN
        }
    }
}

/// A root mean square built one term at a time.
#[derive(Debug, Clone, Copy, Default)]
struct MeanSquare {
    sum: f64,
    n: usize,
}

impl MeanSquare {
    fn add(&mut self, square: f64) {
        self.sum += square;
        self.n += 1;
    }

    /// `NaN` when nothing was added.
    fn root(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            (self.sum / self.n as f64).sqrt()
        }
    }
}

/// Ground truth further behind the estimates than this (by stamp) is not waited for: the
/// estimates it would have scored go unscored, so memory stays bounded when ground truth stops.
pub const GROUND_TRUTH_MAX_LAG_NS: i64 = 30_000_000_000;

/// Scores estimates as they come, against ground truth pushed beside them in any interleaving.
/// An estimate is scored once ground truth reaches its window's end (or lags by more than
/// [`GROUND_TRUTH_MAX_LAG_NS`]); ground truth is kept only as far back as the next estimate can
/// reach, and the RTE only needs the last horizon of frames.
#[derive(Debug, Clone)]
pub struct Scorer {
    gt: GroundTruth,
    pending: VecDeque<Estimate>,
    /// RoNIN's alignment, from the first estimate with ground truth after the settling time: the
    /// yaw of gt_orientation * game_rotation^-1 and the translation onto the ground truth there.
    alignment: Option<(Rotation2<f64>, Vector2<f64>)>,
    rte: Rte,
    rte_short: Rte,
    ate: MeanSquare,
    vel: MeanSquare,
    vel_window: MeanSquare,
    vel_window_x: MeanSquare,
    vel_window_y: MeanSquare,
    walking: Walking,
    /// The reported error model, and the window velocity errors against its twist deviation.
    model: Option<ErrorModel>,
    twist: Coverage,
    /// Drift over each of [`HORIZONS_S`], scored against the model's claim.
    horizons: Vec<Rte>,
    first: Option<Frame>,
    last: Option<Frame>,
    length: f64,
    gt_length: f64,
    /// Every scored frame and window residual, when asked for (TUM export, plots, fits).
    kept: Option<Vec<Frame>>,
    kept_windows: Option<Vec<WindowResidual>>,
    settle_ns: i64,
    /// The first estimate's window start, and whether an estimate was left unscored settling.
    start_ns: Option<i64>,
    settling: bool,
    /// Fixes paired with the estimates, while the ground truth may be waypoints.
    waypoints: Option<Waypoints>,
    kind: GroundTruthKind,
    fit: waypoints::Fit,
}

impl Scorer {
    /// `interval_s` is the spacing of the estimates, which turns the RTE horizons into frame
    /// counts (so frames skipped in ground-truth holes do not shorten the horizon; evo counts its
    /// delta in frames too).
    pub fn new(config: &EvalConfig, interval_s: f64, max_gap_s: f64, keep_frames: bool) -> Self {
        Self::with_ground_truth(
            config,
            interval_s,
            GroundTruth::new(Vec::new(), max_gap_s),
            keep_frames,
        )
    }

    fn with_ground_truth(
        config: &EvalConfig,
        interval_s: f64,
        gt: GroundTruth,
        keep_frames: bool,
    ) -> Self {
        let frames_for = |seconds: f64| frames_in(seconds, interval_s);
        Scorer {
            gt,
            pending: VecDeque::new(),
            alignment: None,
            rte: Rte::new(frames_for(config.rte_horizon)),
            rte_short: Rte::new(frames_for(config.rte_short_horizon)),
            ate: MeanSquare::default(),
            vel: MeanSquare::default(),
            vel_window: MeanSquare::default(),
            vel_window_x: MeanSquare::default(),
            vel_window_y: MeanSquare::default(),
            walking: Walking::default(),
            model: None,
            twist: Coverage::default(),
            horizons: HORIZONS_S
                .iter()
                .enumerate()
                .map(|(horizon, &h)| Rte {
                    horizon,
                    kept: keep_frames.then(Vec::new),
                    ..Rte::new(frames_for(h))
                })
                .collect(),
            first: None,
            last: None,
            length: 0.0,
            gt_length: 0.0,
            kept: keep_frames.then(Vec::new),
            kept_windows: keep_frames.then(Vec::new),
            settle_ns: config.settle_ns(),
            start_ns: None,
            settling: false,
            waypoints: config
                .ground_truth
                .scores_waypoints(|| true)
                .then(Waypoints::default),
            kind: config.ground_truth,
            fit: config.fit(),
        }
    }

    /// Also scores the window velocity errors and the drift against `model`, the error model
    /// the odometry reports for this source.
    pub fn with_error_model(mut self, model: Option<ErrorModel>) -> Self {
        self.model = model;
        for h in &mut self.horizons {
            h.coverage = model.map(|m| (m.drift, Coverage::default()));
        }
        self
    }

    pub fn ground_truth(&mut self, pose: GtPose) {
        self.gt.push(pose);
        if let Some(w) = &mut self.waypoints {
            w.ground_truth(&pose);
            // A mocap track: stop pairing, so memory stays bounded.
            if !self.kind.scores_waypoints(|| !w.surely_dense()) {
                self.waypoints = None;
            }
        }
        self.score_ready(false);
    }

    pub fn estimate(&mut self, e: &Estimate) {
        if let Some(w) = &mut self.waypoints {
            w.estimate(e);
        }
        self.pending.push_back(*e);
        self.score_ready(false);
    }

    /// Scores by the kind of ground truth: as configured, or as its spacing says.
    pub fn finish(self) -> Result<Scored, EvalError> {
        let keep = self.kept.is_some();
        match self.waypoints {
            Some(w) if self.kind.scores_waypoints(|| w.sparse()) => {
                let (metrics, frames, pairs) =
                    waypoints::score(&w.finish(), self.fit, self.model.as_ref())?;
                Ok(Scored {
                    score: Score::Waypoints(metrics),
                    frames: if keep { frames } else { Vec::new() },
                    pairs: if keep { pairs } else { Vec::new() },
                    windows: Vec::new(),
                })
            }
            _ => self.finish_dense().map(|e| Scored {
                score: Score::Dense(e.metrics),
                frames: e.frames,
                pairs: e.pairs,
                windows: e.windows,
            }),
        }
    }

    /// Scores the estimates whose ground truth is complete (all of them at the end).
    fn score_ready(&mut self, end: bool) {
        let newest = self.pending.back().map_or(i64::MIN, |e| e.stamp_ns);
        while let Some(e) = self.pending.front().copied() {
            let complete = self.gt.last_stamp().is_some_and(|t| t >= e.span_last_ns);
            if !(end || complete || newest - e.span_last_ns > GROUND_TRUTH_MAX_LAG_NS) {
                break;
            }
            self.pending.pop_front();
            self.score(&e);
            self.gt.forget_before(e.span_first_ns);
        }
    }

    fn score(&mut self, e: &Estimate) {
        let start = *self.start_ns.get_or_insert(e.span_first_ns);
        let Some(truth) = self.gt.position_at(e.stamp_ns) else {
            return;
        };
        let Some(q) = self.gt.orientation_at(e.stamp_ns) else {
            return;
        };
        if e.stamp_ns < start + self.settle_ns {
            self.settling = true;
            return;
        }
        // The yaw of the mocap frame relative to this window's game frame.
        let to_gt = Rotation2::new(yaw(&(q * e.orientation.inverse())));
        let (r, t) = *self
            .alignment
            .get_or_insert_with(|| (to_gt, truth - to_gt * e.position));
        let f = Frame {
            stamp_ns: e.stamp_ns,
            estimate: r * e.position + t,
            truth,
            travel: e.travel,
            heading: (to_gt * r.inverse()).angle(),
        };
        self.ate.add((f.estimate - f.truth).norm_squared());
        if let Some(last) = &self.last {
            self.length += (f.estimate - last.estimate).norm();
            self.gt_length += (f.truth - last.truth).norm();
        }
        self.rte.push(f);
        self.rte_short.push(f);
        for h in &mut self.horizons {
            h.push(f);
        }
        self.first.get_or_insert(f);
        self.last = Some(f);
        if let Some(kept) = &mut self.kept {
            kept.push(f);
        }
        if let (Some(a), Some(b)) = (
            self.gt.position_at(e.span_first_ns),
            self.gt.position_at(e.span_last_ns),
        ) {
            let dt = (e.span_last_ns - e.span_first_ns) as f64 * 1e-9;
            let velocity = (b - a) / dt;
            self.vel.add((r * e.velocity - velocity).norm_squared());
            let in_window = to_gt.inverse() * velocity;
            self.walking.add(e.velocity, in_window);
            let error = e.velocity - in_window;
            self.vel_window.add(error.norm_squared());
            self.vel_window_x.add(error.x * error.x);
            self.vel_window_y.add(error.y * error.y);
            let (speed, spread) = (e.velocity.norm(), e.spread);
            if let Some(m) = &self.model {
                self.twist.add_twist(error, m.window_std(speed, spread));
            }
            if let Some(kept) = &mut self.kept_windows {
                kept.push(WindowResidual {
                    error,
                    speed,
                    spread,
                });
            }
        }
    }

    fn finish_dense(mut self) -> Result<Evaluation, EvalError> {
        self.score_ready(true);
        let (Some(first), Some(last)) = (self.first, self.last) else {
            return Err(if self.settling {
                EvalError::Settling(self.settle_ns as f64 * 1e-9)
            } else {
                EvalError::NoOverlap
            });
        };
        // One ATE term a scored frame.
        let n = self.ate.n;
        if n < 2 {
            return Err(EvalError::TooShort);
        }
        Ok(Evaluation {
            metrics: Metrics {
                ate: self.ate.root(),
                rte: self.rte.value(&first, &last, n),
                rte_short: self.rte_short.value(&first, &last, n),
                vel_rmse: self.vel.root(),
                vel_rmse_window: self.vel_window.root(),
                vel_window_x: self.vel_window_x.root(),
                vel_window_y: self.vel_window_y.root(),
                direction_error: self.walking.direction_error(),
                speed_ratio: self.walking.speed_ratio(),
                windows: self.vel_window.n,
                twist_coverage: self.twist,
                position_coverage: std::array::from_fn(|i| {
                    self.horizons[i]
                        .coverage
                        .map_or_else(Coverage::default, |(_, c)| c)
                }),
                yaw_drift: std::array::from_fn(|i| self.horizons[i].yaw),
                length: self.length,
                gt_length: self.gt_length,
                frames: n,
                duration: (last.stamp_ns - first.stamp_ns) as f64 * 1e-9,
            },
            frames: self.kept.unwrap_or_default(),
            windows: self.kept_windows.unwrap_or_default(),
            pairs: self
                .horizons
                .into_iter()
                .flat_map(|h| h.kept.unwrap_or_default())
                .collect(),
        })
    }
}

/// Scores a whole run at once. The RTE horizons count frames at the run's typical output
/// spacing.
pub fn evaluate(
    estimates: &[Estimate],
    gt: &GroundTruth,
    config: &EvalConfig,
) -> Result<Evaluation, EvalError> {
    let stamps: Vec<i64> = estimates
        .iter()
        .filter(|e| gt.position_at(e.stamp_ns).is_some())
        .map(|e| e.stamp_ns)
        .collect();
    let mut spacing: Vec<i64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    spacing.sort_unstable();
    let interval_s = match (stamps.len(), spacing.get(spacing.len() / 2)) {
        (0, _) => return Err(EvalError::NoOverlap),
        (_, Some(&s)) if s > 0 => s as f64 * 1e-9,
        _ => return Err(EvalError::TooShort),
    };
    let dense = EvalConfig {
        ground_truth: GroundTruthKind::Dense,
        ..config.clone()
    };
    let mut scorer = Scorer::with_ground_truth(&dense, interval_s, gt.clone(), true);
    for e in estimates {
        scorer.estimate(e);
    }
    scorer.finish_dense()
}

/// Scores a whole run by the kind of its ground truth, as a replay would.
pub fn score_run(
    estimates: &[Estimate],
    gt: &GroundTruth,
    config: &EvalConfig,
) -> Result<Score, EvalError> {
    if !config.ground_truth.scores_waypoints(|| gt.sparse()) {
        return evaluate(estimates, gt, config).map(|e| Score::Dense(e.metrics));
    }
    let mut w = Waypoints::default();
    let mut poses = gt.poses.iter().peekable();
    for e in estimates {
        while let Some(p) = poses.next_if(|p| p.stamp_ns <= e.stamp_ns) {
            w.ground_truth(p);
        }
        w.estimate(e);
    }
    poses.for_each(|p| w.ground_truth(p));
    waypoints::score(&w.finish(), config.fit(), None).map(|(m, _, _)| Score::Waypoints(m))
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

    #[test]
    fn walking_windows_give_the_distance_covered_along_them_and_the_angle_off_them() {
        let walk = Vector2::new(0.6, 0.8);
        let turned = Rotation2::new(std::f64::consts::FRAC_PI_3) * walk;
        let mut w = Walking::default();
        assert!(w.speed_ratio().is_nan() && w.direction_error().is_nan());
        // Half the speed on course, and the full speed 60 degrees off, each cover half the
        // walk; the standing window is left out.
        w.add(walk * 0.5, walk);
        w.add(turned, walk);
        w.add(Vector2::new(0.3, 0.0), Vector2::new(0.1, 0.0));
        assert!((w.speed_ratio() - 0.5).abs() < 1e-12, "{}", w.speed_ratio());
        assert!(
            (w.direction_error() - 30.0).abs() < 1e-9,
            "{}",
            w.direction_error()
        );
        // Standing still covers nothing and points nowhere.
        let mut still = Walking::default();
        still.add(Vector2::zeros(), walk);
        assert_eq!(still.speed_ratio(), 0.0);
        assert!(still.direction_error().is_nan());
    }

    /// `--ground-truth` forces a kind; `auto` goes by the spacing, asked only then.
    #[test]
    fn the_kind_decides_waypoints_and_auto_asks_the_spacing() {
        let never = || -> bool { panic!("asked the spacing") };
        assert!(!GroundTruthKind::Dense.scores_waypoints(never));
        assert!(GroundTruthKind::Waypoints.scores_waypoints(never));
        assert!(GroundTruthKind::Auto.scores_waypoints(|| true));
        assert!(!GroundTruthKind::Auto.scores_waypoints(|| false));
    }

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
                    span_first_ns: k * 50_000_000 - 497_500_000,
                    span_last_ns: k * 50_000_000 + 497_500_000,
                    velocity: dir * speed,
                    position: dir * speed * (t - 0.5),
                    orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_game),
                    distance: 0.0,
                    travel: Travel {
                        seconds: t - 0.5,
                        speed_sq: speed * speed * (t - 0.5),
                    },
                    angular_velocity: Vector3::zeros(),
                    spread: 0.0,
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
    fn the_alignment_waits_for_the_orientation_to_settle() {
        let gt = straight_gt(120.0, 1.0);
        // The orientation's yaw is 0.8 rad off in the first 2 s, as a filter started with the
        // recording does; the velocities are right in the settled frame throughout.
        let mut settling = estimates(119.0, 1.0);
        for e in settling.iter_mut().filter(|e| e.stamp_ns < 2_000_000_000) {
            e.orientation = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.8) * e.orientation;
        }
        let settled = evaluate(&settling, &gt, &EvalConfig::default()).unwrap();
        assert!(settled.metrics.ate < 1e-9, "{:?}", settled.metrics);
        assert!(settled.frames[0].stamp_ns >= 3_000_000_000);
        let first_frame = EvalConfig {
            settle: 0.0,
            ..EvalConfig::default()
        };
        let turned = evaluate(&settling, &gt, &first_frame).unwrap();
        assert!(turned.metrics.ate > 10.0, "{:?}", turned.metrics);
        // Every later velocity turned by the 0.8 rad of the first frame: 2 sin(0.4) m/s off.
        assert!(turned.metrics.vel_rmse > 0.7, "{:?}", turned.metrics);
        // A run no longer than the settling time has nothing to score, and says so.
        let long = EvalConfig {
            settle: 200.0,
            ..EvalConfig::default()
        };
        assert_eq!(
            evaluate(&settling, &gt, &long).unwrap_err(),
            EvalError::Settling(200.0)
        );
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
    fn the_twist_calibration_counts_components_within_the_reported_std() {
        // Standing still beside a 1 m/s walk along the mocap x axis, whose game frame is 0.5 rad
        // behind: the error in the window frame is (cos 0.5, -sin 0.5) = (0.878, -0.479) m/s.
        let mut scorer =
            Scorer::with_ground_truth(&EvalConfig::default(), 0.05, straight_gt(120.0, 1.0), false)
                .with_error_model(Some(ErrorModel {
                    twist_std: 0.5,
                    window: None,
                    drift: DriftModel {
                        rate: 0.5 * 0.5 * 0.05,
                        speed: 0.0,
                    },
                    yaw_drift: None,
                    interval_s: 0.05,
                }));
        for e in &estimates(119.0, 0.0) {
            scorer.estimate(e);
        }
        let m = scorer.finish_dense().unwrap().metrics;
        assert!((m.vel_window_x - 0.5f64.cos()).abs() < 1e-9, "{m:?}");
        assert!((m.vel_window_y - 0.5f64.sin()).abs() < 1e-9, "{m:?}");
        // Only the y component lies within 0.5 m/s; both within 1 m/s.
        assert_eq!(m.within_std(), 0.5);
        assert_eq!(m.twist_coverage.share(2), 1.0);
        assert!(m.windows > 2000);
        // Over h seconds the estimate drifts h m along x, against a modelled deviation of
        // 0.5 sqrt(0.05 h) per axis (the messages as independent): y within it, x not; NEES
        // h^2 / (0.0125 h) = 80 h. The heading never changes.
        for ((c, y), h) in m.position_coverage.iter().zip(&m.yaw_drift).zip(HORIZONS_S) {
            assert!(c.errors > 1000, "{h} s: {c:?}");
            assert!(
                y.pairs == c.errors && y.rate().abs() < 1e-12,
                "{h} s: {y:?}"
            );
            assert_eq!(c.share(1), 0.5);
            assert!(
                (c.mean() / (80.0 * h) - 1.0).abs() < 1e-6,
                "{h} s: {}",
                c.mean()
            );
        }
        let unknown = evaluate(
            &estimates(119.0, 0.0),
            &straight_gt(120.0, 1.0),
            &EvalConfig::default(),
        );
        let unknown = unknown.unwrap().metrics;
        assert!(unknown.within_std().is_nan() && unknown.position_coverage[0].errors == 0);
    }

    #[test]
    fn short_sequences_scale_the_whole_length_drift() {
        // 30 frames at 20 Hz against a 60-frame horizon: the 29-frame drift (1.45 m standing
        // still beside a 1 m/s walk) scaled by 60/30.
        let config = EvalConfig {
            rte_horizon: 3.0,
            rte_short_horizon: 1.0,
            settle: 0.0,
            ..EvalConfig::default()
        };
        let run = estimates(2.0, 0.0);
        assert_eq!(run.len(), 30);
        let m = evaluate(&run, &straight_gt(10.0, 1.0), &config)
            .unwrap()
            .metrics;
        assert!((m.rte - 1.45 * 2.0).abs() < 1e-9, "{m:?}");
        assert!((m.rte_short - 1.0).abs() < 1e-9, "20-frame drift: {m:?}");
    }

    /// Ground truth and estimates interleaved as a bag delivers them (estimates half a window and
    /// a batch behind) score as the whole run at once does, with the ground truth kept short.
    #[test]
    fn streaming_scores_as_the_whole_run_with_bounded_ground_truth() {
        let gt = straight_gt(300.0, 1.0);
        let mut run = estimates(299.0, 1.0);
        for (k, e) in run.iter_mut().enumerate() {
            e.velocity *= 1.0 + 0.2 * (k as f64 * 0.1).sin();
            e.position += Vector2::new((k as f64 * 0.01).cos(), 0.0);
        }
        let config = EvalConfig::default();
        let whole = evaluate(&run, &gt, &config).unwrap();
        let mut scorer = Scorer::new(&config, 0.05, 0.25, false);
        let mut poses = gt.poses.iter().peekable();
        let mut longest = 0;
        for batch in run.chunks(64) {
            let behind = batch[batch.len() - 1].span_last_ns;
            while let Some(p) = poses.next_if(|p| p.stamp_ns <= behind + 200_000_000) {
                scorer.ground_truth(*p);
            }
            for e in batch {
                scorer.estimate(e);
            }
            longest = longest.max(scorer.gt.len());
        }
        for p in poses {
            scorer.ground_truth(*p);
        }
        let streamed = scorer.finish_dense().unwrap();
        for (a, b) in [
            (streamed.metrics.ate, whole.metrics.ate),
            (streamed.metrics.rte, whole.metrics.rte),
            (streamed.metrics.rte_short, whole.metrics.rte_short),
            (streamed.metrics.vel_rmse, whole.metrics.vel_rmse),
            (
                streamed.metrics.vel_rmse_window,
                whole.metrics.vel_rmse_window,
            ),
            (streamed.metrics.length, whole.metrics.length),
        ] {
            assert!(
                (a - b).abs() < 1e-9,
                "{:?} vs {:?}",
                streamed.metrics,
                whole.metrics
            );
        }
        assert_eq!(streamed.metrics.frames, whole.metrics.frames);
        assert!(streamed.frames.is_empty());
        // A batch of 3.2 s plus a window at 60 Hz, not the 18,000 poses of the run.
        assert!(longest < 60 * 5, "{longest} poses held");
    }

    #[test]
    fn estimates_whose_ground_truth_never_comes_are_not_held() {
        let mut scorer = Scorer::new(&EvalConfig::default(), 0.05, 0.25, false);
        for e in &estimates(600.0, 1.0) {
            scorer.estimate(e);
            assert!(scorer.pending.len() <= 31 * 20, "{}", scorer.pending.len());
        }
        assert_eq!(scorer.finish_dense().unwrap_err(), EvalError::NoOverlap);
    }

    #[test]
    fn frames_in_ground_truth_holes_are_skipped() {
        let gt = straight_gt(20.0, 1.0);
        let mut poses = gt.poses.clone();
        poses.retain(|p| !(5_000_000_000..6_000_000_000).contains(&p.stamp_ns));
        let holed = GroundTruth::new(poses.into(), 0.25);
        assert!(holed.position_at(5_500_000_000).is_none());
        assert!(holed.position_at(4_000_000_000).is_some());
        let first_frame = EvalConfig {
            settle: 0.0,
            ..EvalConfig::default()
        };
        let e = evaluate(&estimates(19.0, 1.0), &holed, &first_frame).unwrap();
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
