//! What an epoch trains on: random windows, jittered and augmented, and groups of consecutive
//! waypoint legs, all derived from the seed, the epoch and the batch.

use nalgebra::{Vector2, Vector3};

use super::TrainConfig;
use crate::dataset::{Augment, Sequence, Spin, WindowRef};
use inertial_odometry_core::imu::GRAVITY;
use inertial_odometry_core::rng::Rng;

/// One training example: a window, jittered and augmented.
#[derive(Debug, Clone, Copy)]
pub(super) struct Draw {
    pub(super) window: WindowRef,
    pub(super) augment: Augment,
}

/// Legs of one bag in a batch, sharing one unknown yaw to the map.
#[derive(Debug, Clone)]
pub(super) struct LegGroup {
    /// Into the sequences, and into that sequence's legs.
    pub(super) sequence: usize,
    pub(super) legs: Vec<usize>,
    pub(super) yaw: f64,
}

/// The epoch's leg groups, `leg_groups` a batch: a random bag with legs, and up to
/// `legs_per_group` consecutive legs from a random one of them.
pub(super) fn draw_leg_groups(
    sequences: &[Sequence],
    config: &TrainConfig,
    epoch: usize,
) -> Vec<LegGroup> {
    let with_legs: Vec<usize> = (0..sequences.len())
        .filter(|&i| !sequences[i].legs.is_empty())
        .collect();
    if with_legs.is_empty() || config.leg_weight == 0.0 {
        return Vec::new();
    }
    // Its own stream, so that adding legs leaves the dense draws as they were.
    let mut rng = Rng::new(config.seed, epoch as u64, u64::MAX - 1);
    let count = config.batches() * config.leg_groups;
    (0..count)
        .map(|_| {
            let sequence = with_legs[rng.below(with_legs.len())];
            let n = sequences[sequence].legs.len();
            let first = rng.below(n);
            LegGroup {
                sequence,
                legs: (first..n.min(first + config.legs_per_group.max(1))).collect(),
                yaw: rng.unit() * std::f64::consts::TAU,
            }
        })
        .collect()
}

/// Frequencies of the augmentation's spin, Hz: from half the walking stride rate to the running
/// step rate.
const SPIN_HZ: std::ops::Range<f64> = 0.5..3.5;

/// The epoch's draws: `count` windows, start jittered by up to +-stride/2, random yaw, and the
/// tilt, clipping, spin and stretch asked for.
pub(super) fn draw_epoch(
    sequences: &[Sequence],
    windows: &[WindowRef],
    config: &TrainConfig,
    epoch: usize,
) -> Vec<Draw> {
    let mut rng = Rng::new(config.seed, epoch as u64, u64::MAX);
    let period = config.pipeline.period_ns();
    let half = config.stride / 2;
    let window = config.pipeline.window;
    (0..config.epoch_windows)
        .map(|_| {
            let base = windows[rng.below(windows.len())];
            let offset = rng.below(2 * half + 1) as i64 - half as i64;
            let jittered = WindowRef {
                start: (base.start as i64 + offset).max(0) as usize,
                ..base
            };
            let fits = |start: usize, span: usize| {
                sequences[base.sequence]
                    .target(start, span, period)
                    .is_some()
            };
            let start = if fits(jittered.start, window) {
                jittered
            } else {
                base
            };
            let yaw = rng.unit() * std::f64::consts::TAU;
            let augment = window_augment(config, &mut rng);
            // A stretch running past the recording's end or into a hole is left out.
            let span = (config.augment_stretch > 0.0)
                .then(|| {
                    let most = (1.0 + config.augment_stretch).ln();
                    let factor = rng.uniform(-most, most).exp();
                    ((window - 1) as f64 * factor).round() as usize + 1
                })
                .filter(|&span| fits(start.start, span));
            Draw {
                window: start,
                augment: Augment {
                    yaw,
                    span,
                    ..augment
                },
            }
        })
        .collect()
}

/// A window's tilt, clipping, spin, bounce, gain and grip, as asked for (no yaw, no stretch).
pub(super) fn window_augment(config: &TrainConfig, rng: &mut Rng) -> Augment {
    let tilt = if config.augment_tilt > 0.0 {
        let axis = rng.unit() * std::f64::consts::TAU;
        let angle = rng.unit() * config.augment_tilt;
        Vector2::new(axis.cos(), axis.sin()) * angle
    } else {
        Vector2::zeros()
    };
    let clip =
        (config.augment_clip > 0.0 && rng.unit() < config.augment_clip).then_some(2.0 * GRAVITY);
    let spin = (config.augment_spin > 0.0).then(|| Spin {
        amplitude: rng.unit() * config.augment_spin,
        hz: rng.uniform(SPIN_HZ.start, SPIN_HZ.end),
        phase: rng.unit() * std::f64::consts::TAU,
    });
    let bounce = config
        .augment_bounce
        .map(|r| rng.uniform(r.min.ln(), r.max.ln()).exp());
    let gain = (config.augment_gain > 0.0).then(|| {
        let most = (1.0 + config.augment_gain).ln();
        rng.uniform(-most, most).exp()
    });
    let grip = if config.augment_grip > 0.0 {
        let z = rng.uniform(-1.0, 1.0);
        let phi = rng.unit() * std::f64::consts::TAU;
        let r = (1.0 - z * z).sqrt();
        Vector3::new(r * phi.cos(), r * phi.sin(), z) * (rng.unit() * config.augment_grip)
    } else {
        Vector3::zeros()
    };
    Augment {
        tilt,
        clip,
        spin,
        bounce,
        bounce_floor: config.augment_bounce_floor,
        gain,
        grip,
        ..Augment::default()
    }
}
