//! Validation: the training loss on the validation bags, and their integrated predictions scored
//! by the core's metrics.

use burn::prelude::*;
use nalgebra::Vector2;

use super::WaypointValidation;
use super::batch::Layout;
use super::loss::leg_loss_of;
use crate::dataset::{Augment, Sequence};
use crate::engine::{Act, FastNet};
use crate::sgemm::Options;
use crate::weights::VelocityError;
use crate::{VelocityNet, inference_device};
use inertial_odometry_core::eval::{EvalConfig, Metrics, Walking, score_run};
use inertial_odometry_core::pipeline::PipelineConfig;
use inertial_odometry_core::report::{Row, mean_median, pooled};

/// Runs a network over every `stride`-th window of each sequence, in batches, through the
/// inference engine replay uses: predicted velocities per sequence (window order).
pub(super) fn predict(
    net: &FastNet,
    sequences: &[Sequence],
    windows: &[Vec<usize>],
    config: &PipelineConfig,
    layout: Layout,
) -> Vec<Vec<Vector2<f64>>> {
    const BATCH: usize = 256;
    let n = config.window;
    let channels = layout.inputs.channels();
    let mut one = Vec::with_capacity(channels * n);
    sequences
        .iter()
        .zip(windows)
        .map(|(s, starts)| {
            let mut out = Vec::with_capacity(starts.len());
            for chunk in starts.chunks(BATCH) {
                let mut x = Act::zeros(channels, chunk.len(), n);
                let mut headings = Vec::with_capacity(chunk.len());
                for (w, &start) in chunk.iter().enumerate() {
                    one.clear();
                    let h = layout.write(s, start, n, &Augment::default(), &mut one);
                    headings.push(h);
                    x.set_window(w, &one);
                }
                out.extend(net.velocities(&x).zip(headings).map(|(v, h)| h * v));
            }
            out
        })
        .collect()
}

/// Validation: the training loss on the validation bags, and the integrated predictions scored
/// by the core's metrics, as `eval` scores a run.
pub(super) struct Validation {
    /// The dense MSE plus `leg_weight` times the leg loss, as in training.
    pub(super) loss: f64,
    /// Means over the dense bags.
    pub(super) ate: f64,
    pub(super) vel_rmse: f64,
    /// The dense windows' predicted speed along their true direction over their true speed,
    /// pooled over the walking windows ([`Walking`]); `None` without one.
    pub(super) speed_ratio: Option<f64>,
    /// Window velocity error pooled over the dense bags: the twist covariance's.
    pub(super) error: VelocityError,
    pub(super) waypoints: Option<WaypointValidation>,
}

/// The method name of validation's scored rows.
const VALIDATED: &str = "validation";

pub(super) fn validate(
    net: &VelocityNet,
    sequences: &[Sequence],
    windows: &[Vec<usize>],
    pipeline: &PipelineConfig,
    leg_weight: f64,
    layout: Layout,
) -> Validation {
    let net = net.valid().to_device(&inference_device()).fold();
    let net = FastNet::new(&net, Options::default());
    let predictions = predict(&net, sequences, windows, pipeline, layout);
    let leg_windows: Vec<Vec<usize>> = sequences
        .iter()
        .map(|s| s.legs.iter().flat_map(|l| l.starts.clone()).collect())
        .collect();
    let leg_predictions = predict(&net, sequences, &leg_windows, pipeline, layout);
    let mut rows = Vec::new();
    let (mut target_sq, mut target_windows) = (0.0, 0usize);
    let mut walking = Walking::default();
    let (mut leg_sum, mut legs) = (0.0, 0usize);
    for (((s, starts), v), lv) in sequences
        .iter()
        .zip(windows)
        .zip(&predictions)
        .zip(&leg_predictions)
    {
        let estimates = s.estimates(starts, v, pipeline.window);
        if let Ok(metrics) = score_run(&estimates, &s.ground_truth, &EvalConfig::default()) {
            rows.push(Row {
                bag: s.name.clone(),
                method: VALIDATED.into(),
                metrics,
            });
        }
        if s.legs.is_empty() {
            let pairs = targeted(s, starts, v, pipeline);
            let (sq, n) = target_error(&pairs);
            target_sq += sq;
            target_windows += n;
            for (v, t) in &pairs {
                walking.add(*v, *t);
            }
        } else {
            leg_sum += leg_loss_of(&leg_displacements(s, lv));
            legs += s.legs.len();
        }
    }
    let dense_mean = |metric: fn(&Metrics) -> f64| {
        mean_median(&rows, VALIDATED, |s| s.dense().map(|m| metric(&m))).map_or(0.0, |(m, _)| m)
    };
    let waypoints = (legs > 0).then(|| WaypointValidation {
        leg_loss: leg_sum / (2.0 * legs as f64),
        ate: mean_median(&rows, VALIDATED, |s| s.waypoints().map(|m| m.ate))
            .map_or(f64::NAN, |(mean, _)| mean),
        distance_ratio: mean_median(&rows, VALIDATED, |s| {
            s.waypoints().map(|m| m.distance_ratio)
        })
        .map_or(f64::NAN, |(_, median)| median),
    });
    // No dense window scored (blend refuses that): a zero error, as JSON keeps it.
    let error = pooled(&rows, VALIDATED).map_or(
        VelocityError {
            rmse: 0.0,
            std_x: 0.0,
            std_y: 0.0,
            windows: 0,
            drift: None,
            window: None,
        },
        VelocityError::from,
    );
    Validation {
        // MSE over both components, as the training loss.
        loss: target_sq / (2.0 * target_windows.max(1) as f64)
            + waypoints.map_or(0.0, |w| leg_weight * w.leg_loss),
        ate: dense_mean(|m| m.ate),
        vel_rmse: dense_mean(|m| m.vel_rmse),
        speed_ratio: Some(walking.speed_ratio()).filter(|r| !r.is_nan()),
        error,
        waypoints,
    }
}

/// Each window's predicted velocity beside its training target, for the windows that have one.
fn targeted(
    s: &Sequence,
    starts: &[usize],
    velocities: &[Vector2<f64>],
    pipeline: &PipelineConfig,
) -> Vec<(Vector2<f64>, Vector2<f64>)> {
    let period = pipeline.period_ns();
    starts
        .iter()
        .zip(velocities)
        .filter_map(|(&start, &v)| s.target(start, pipeline.window, period).map(|t| (v, t)))
        .collect()
}

/// The squared error of predicted velocities against their targets, summed, and the windows.
fn target_error(pairs: &[(Vector2<f64>, Vector2<f64>)]) -> (f64, usize) {
    let sq = pairs.iter().map(|(v, t)| (v - t).norm_squared()).sum();
    (sq, pairs.len())
}

/// Each leg's predicted displacement beside its true one and its duration, from the velocities
/// of its windows (in leg order).
fn leg_displacements(
    s: &Sequence,
    velocities: &[Vector2<f64>],
) -> Vec<(Vector2<f64>, Vector2<f64>, f64)> {
    let mut velocities = velocities.iter();
    s.legs
        .iter()
        .map(|leg| {
            let d: Vector2<f64> = velocities.by_ref().take(leg.starts.len()).sum();
            (d * leg.dt(), leg.displacement, leg.duration)
        })
        .collect()
}
