//! Drawn windows and legs as the tensors a training step takes.

use burn::prelude::*;
use nalgebra::UnitComplex;

use super::TrainConfig;
use super::draw::{Draw, LegGroup, window_augment};
use crate::canonical;
use crate::dataset::{Augment, Leg, Sequence};
use crate::inputs::Inputs;
use inertial_odometry_core::rng::Rng;

/// How a network takes its windows: which inputs, and whether turned onto their canonical
/// heading, as its weights file records.
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    pub(super) inputs: Inputs,
    pub(super) canonical: bool,
}

impl Layout {
    pub(super) fn of(config: &TrainConfig) -> Self {
        Layout {
            inputs: config.inputs,
            canonical: config.canonical_yaw,
        }
    }

    /// Writes a window's input as `augment` changes it; returns the heading that turns the
    /// network's output back (identity unless canonical).
    pub(super) fn write(
        self,
        s: &Sequence,
        start: usize,
        window: usize,
        augment: &Augment,
        out: &mut Vec<f32>,
    ) -> UnitComplex<f64> {
        let from = out.len();
        s.write_input(start, window, augment, self.inputs, out);
        if self.canonical {
            canonical::canonicalise(&mut out[from..], window)
        } else {
            UnitComplex::identity()
        }
    }
}

/// Windows as `[batch, channels, window]` inputs and `[batch, 2]` targets.
pub(super) fn batch_tensors(
    sequences: &[Sequence],
    draws: &[Draw],
    config: &TrainConfig,
    device: &Device,
) -> (Tensor<3>, Tensor<2>) {
    let (layout, window) = (Layout::of(config), config.pipeline.window);
    let period = config.pipeline.period_ns();
    let channels = config.inputs.channels();
    let mut x = Vec::with_capacity(draws.len() * channels * window);
    let mut y = Vec::with_capacity(draws.len() * 2);
    for d in draws {
        let s = &sequences[d.window.sequence];
        let heading = layout.write(s, d.window.start, window, &d.augment, &mut x);
        let t = s
            .target(d.window.start, d.augment.span(window), period)
            .unwrap_or_default()
            * d.augment.pace(window);
        let t = heading.inverse() * (nalgebra::Rotation2::new(d.augment.yaw) * t);
        y.extend([t.x as f32, t.y as f32]);
    }
    let n = draws.len();
    (
        Tensor::from_data(TensorData::new(x, [n, channels, window]), device),
        Tensor::from_data(TensorData::new(y, [n, 2]), device),
    )
}

/// A batch's legs as tensors: the windows' inputs, `tiling` `[legs, windows]` (each window's
/// time share in its leg's row), the true displacements `[legs, 2]`, the same turned a quarter
/// clockwise and their squared lengths `[legs, 1]`, and `grouping` `[groups, legs]` (each leg's
/// weight 1/duration^2 in its group's row, so a leg's error counts as a mean velocity error).
pub(super) struct LegBatch {
    pub(super) x: Tensor<3>,
    /// Each window's canonical heading `[windows, (cos, sin)]`, which turns its output back.
    pub(super) headings: Tensor<2>,
    pub(super) tiling: Tensor<2>,
    pub(super) truth: Tensor<2>,
    pub(super) truth_perp: Tensor<2>,
    pub(super) truth_sq: Tensor<2>,
    pub(super) grouping: Tensor<2>,
    pub(super) legs: usize,
}

pub(super) fn leg_tensors(
    sequences: &[Sequence],
    groups: &[LegGroup],
    config: &TrainConfig,
    rng: &mut Rng,
    device: &Device,
) -> LegBatch {
    let window = config.pipeline.window;
    let legs: Vec<(usize, &LegGroup, &Leg)> = groups
        .iter()
        .enumerate()
        .flat_map(|(gi, g)| {
            g.legs
                .iter()
                .map(move |&l| (gi, g, &sequences[g.sequence].legs[l]))
        })
        .collect();
    let windows: usize = legs.iter().map(|(_, _, l)| l.starts.len()).sum();
    let (layout, channels) = (Layout::of(config), config.inputs.channels());
    let mut x = Vec::with_capacity(windows * channels * window);
    let mut tiling = vec![0f32; legs.len() * windows];
    let mut grouping = vec![0f32; groups.len() * legs.len()];
    let (mut truth, mut perp, mut sq) = (Vec::new(), Vec::new(), Vec::new());
    let mut headings = Vec::with_capacity(2 * windows);
    let mut w = 0;
    for (l, &(gi, g, leg)) in legs.iter().enumerate() {
        for &start in &leg.starts {
            let augment = Augment {
                yaw: g.yaw,
                ..window_augment(config, rng)
            };
            let s = &sequences[g.sequence];
            let h = layout.write(s, start, window, &augment, &mut x);
            headings.extend([h.cos_angle() as f32, h.sin_angle() as f32]);
            tiling[l * windows + w] = leg.dt() as f32;
            w += 1;
        }
        let weight = 1.0 / (leg.duration * leg.duration);
        grouping[gi * legs.len() + l] = weight as f32;
        let d = leg.displacement;
        truth.extend([d.x as f32, d.y as f32]);
        perp.extend([d.y as f32, -d.x as f32]);
        sq.push(d.norm_squared() as f32);
    }
    let n = legs.len();
    LegBatch {
        x: Tensor::from_data(TensorData::new(x, [windows, channels, window]), device),
        headings: Tensor::from_data(TensorData::new(headings, [windows, 2]), device),
        tiling: Tensor::from_data(TensorData::new(tiling, [n, windows]), device),
        truth: Tensor::from_data(TensorData::new(truth, [n, 2]), device),
        truth_perp: Tensor::from_data(TensorData::new(perp, [n, 2]), device),
        truth_sq: Tensor::from_data(TensorData::new(sq, [n, 1]), device),
        grouping: Tensor::from_data(TensorData::new(grouping, [groups.len(), n]), device),
        legs: n,
    }
}
