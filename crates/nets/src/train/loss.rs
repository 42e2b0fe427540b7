//! The training losses: the dense windows' MSE (IONet's polar loss), and the waypoint legs'
//! displacement error after the best yaw.

use burn::nn::loss::{MseLoss, Reduction};
use burn::prelude::*;
use nalgebra::Vector2;

use super::TrainConfig;
use super::batch::{LegBatch, batch_tensors, leg_tensors};
use super::draw::{Draw, LegGroup};
use crate::VelocityNet;
use crate::dataset::Sequence;
use crate::ionet::polar_loss;
use inertial_odometry_core::rng::Rng;

/// Velocities `[windows, 2]` turned by their windows' headings `[windows, (cos, sin)]`.
pub(super) fn turn_back(v: Tensor<2>, headings: &Tensor<2>) -> Tensor<2> {
    let (c, s) = (
        headings.clone().narrow(1, 0, 1),
        headings.clone().narrow(1, 1, 1),
    );
    let (x, y) = (v.clone().narrow(1, 0, 1), v.narrow(1, 1, 1));
    Tensor::cat(
        vec![c.clone() * x.clone() - s.clone() * y.clone(), s * x + c * y],
        1,
    )
}

/// The loss on dense windows of what `net` regresses against their velocities `y`: the MSE
/// plus `speed_weight` times the mean squared speed error, or IONet's polar loss.
pub(super) fn dense_loss(
    net: &VelocityNet,
    regressed: Tensor<2>,
    y: Tensor<2>,
    config: &TrainConfig,
) -> Tensor<1> {
    match net {
        VelocityNet::IoNet(_) => polar_loss(regressed, y, config.heading_weight),
        _ => mse_and_speed(regressed, y, config.speed_weight),
    }
}

/// The MSE of velocities `[windows, 2]` plus `speed_weight` times the mean squared error of
/// their norms.
fn mse_and_speed(v: Tensor<2>, y: Tensor<2>, speed_weight: f64) -> Tensor<1> {
    let mse = MseLoss::new().forward(v.clone(), y.clone(), Reduction::Mean);
    if speed_weight == 0.0 {
        return mse;
    }
    // The small floor keeps the norm's gradient finite at rest.
    let speed = |v: Tensor<2>| v.powi_scalar(2).sum_dim(1).add_scalar(1e-9).sqrt();
    mse + (speed(v) - speed(y))
        .powi_scalar(2)
        .mean()
        .mul_scalar(speed_weight)
}

/// The leg loss of `velocities` (the batch's leg windows, `[windows, 2]`): per group of legs,
/// the weighted squared displacement error after the best yaw, which has a closed form (2-D
/// Procrustes): with a = sum w d_est . d_true and b = sum w d_est x d_true,
/// `min over yaw of sum w |R d_est - d_true|^2 = sum w (|d_est|^2 + |d_true|^2) - 2 sqrt(a^2 + b^2)`.
/// Summed over groups and divided by twice the legs, it is a mean squared velocity error per
/// component, as the dense MSE is.
pub(super) fn leg_loss(velocities: Tensor<2>, batch: &LegBatch) -> Tensor<1> {
    let d = batch.tiling.clone().matmul(velocities);
    let dot = (d.clone() * batch.truth.clone()).sum_dim(1);
    let cross = (d.clone() * batch.truth_perp.clone()).sum_dim(1);
    let sq = (d.clone() * d).sum_dim(1);
    let a = batch.grouping.clone().matmul(dot);
    let b = batch.grouping.clone().matmul(cross);
    let total = batch.grouping.clone().matmul(sq + batch.truth_sq.clone());
    let fit = (a.clone() * a + b.clone() * b).add_scalar(1e-12).sqrt();
    (total - fit.mul_scalar(2.0)).sum() / (2.0 * batch.legs as f64)
}

/// The same in f64 over one group: `(estimated, true displacement, leg duration)`.
pub(super) fn leg_loss_of(legs: &[(Vector2<f64>, Vector2<f64>, f64)]) -> f64 {
    let (mut a, mut b, mut total) = (0.0, 0.0, 0.0);
    for (est, truth, duration) in legs {
        let w = 1.0 / (duration * duration);
        a += w * est.dot(truth);
        b += w * est.perp(truth);
        total += w * (est.norm_squared() + truth.norm_squared());
    }
    total - 2.0 * (a * a + b * b).sqrt()
}

/// One batch's loss: the dense windows of `chunk` and, when the batch has leg groups, their
/// legs, in one forward pass.
pub(super) fn batch_loss(
    net: &VelocityNet,
    sequences: &[Sequence],
    chunk: &[Draw],
    groups: &[LegGroup],
    config: &TrainConfig,
    (epoch, batch): (usize, usize),
    device: &Device,
) -> Tensor<1> {
    let (x, y) = batch_tensors(sequences, chunk, config, device);
    if groups.is_empty() {
        return dense_loss(net, net.regress(x), y, config);
    }
    let mut rng = Rng::new(config.seed, u64::MAX - epoch as u64, batch as u64);
    let legs = leg_tensors(sequences, groups, config, &mut rng, device);
    // One pass, so BatchNorm sees the dense and the leg windows together.
    let out = net.regress(Tensor::cat(vec![x, legs.x.clone()], 0));
    let n = chunk.len();
    let m = out.dims()[0] - n;
    let dense = dense_loss(net, out.clone().narrow(0, 0, n), y, config);
    let leg_velocities = turn_back(net.velocity(out.narrow(0, n, m)), &legs.headings);
    dense + leg_loss(leg_velocities, &legs).mul_scalar(config.leg_weight)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Rotation2, UnitComplex};

    use super::*;

    /// A velocity turned costs the MSE only; one shortened costs the speed term as well.
    #[test]
    fn the_speed_term_charges_a_short_velocity_not_a_turned_one() {
        let device = crate::training_device();
        let rows =
            |r: [f32; 4]| Tensor::<2>::from_data(TensorData::new(r.to_vec(), [2, 2]), &device);
        let loss = |v, w| {
            mse_and_speed(v, rows([1.0, 0.0, 0.0, 2.0]), w)
                .into_scalar::<f32>()
                .to_f64()
        };
        let turned = rows([0.0, 1.0, 2.0, 0.0]);
        let short = rows([0.5, 0.0, 0.0, 2.0]);
        assert!((loss(turned.clone(), 2.0) - 2.5).abs() < 1e-5);
        assert!((loss(turned, 0.0) - 2.5).abs() < 1e-5);
        // MSE 0.25 / 4 components; speeds off by 0.5 and 0, squared and averaged: 0.125.
        assert!((loss(short.clone(), 2.0) - (0.0625 + 0.25)).abs() < 1e-5);
        assert!((loss(short, 0.0) - 0.0625).abs() < 1e-5);
    }

    /// Two bags' legs: the first predicted exactly but turned 0.7 rad (the unknown yaw, which
    /// costs nothing), the second half as long as the truth and turned a quarter. Each window's
    /// velocity comes in its own canonical frame and is turned back by its heading first.
    #[test]
    fn leg_loss_solves_the_yaw_per_group() {
        let device = crate::training_device();
        let turn = Rotation2::new(0.7);
        // (true displacement, duration, windows)
        let legs = [
            (Vector2::new(3.0, 4.0), 4.0, 2),
            (Vector2::new(-2.0, 1.0), 2.0, 2),
            (Vector2::new(1.0, 0.0), 1.0, 1),
        ];
        let headings = [0.3, -1.0, 2.0, 0.5, 3.0].map(UnitComplex::new);
        let (mut velocities, mut w) = (Vec::new(), 0);
        for (i, (d, duration, windows)) in legs.iter().enumerate() {
            let v = if i < 2 {
                turn * (d / *duration)
            } else {
                Vector2::new(0.0, 0.5)
            };
            for _ in 0..*windows {
                let canonical = headings[w].inverse() * v;
                velocities.extend([canonical.x as f32, canonical.y as f32]);
                w += 1;
            }
        }
        let headings: Vec<f32> = headings
            .iter()
            .flat_map(|h| [h.cos_angle() as f32, h.sin_angle() as f32])
            .collect();
        let mut tiling = vec![0f32; 3 * 5];
        let mut w = 0;
        for (l, (_, duration, windows)) in legs.iter().enumerate() {
            for _ in 0..*windows {
                tiling[l * 5 + w] = (*duration / *windows as f64) as f32;
                w += 1;
            }
        }
        let weight = |l: usize| (1.0 / (legs[l].1 * legs[l].1)) as f32;
        let grouping = vec![weight(0), weight(1), 0.0, 0.0, 0.0, weight(2)];
        let flat = |f: &dyn Fn(&Vector2<f64>) -> [f64; 2]| -> Vec<f32> {
            legs.iter()
                .flat_map(|(d, _, _)| f(d).map(|v| v as f32))
                .collect()
        };
        let sq: Vec<f32> = legs.iter().map(|l| l.0.norm_squared() as f32).collect();
        let batch = LegBatch {
            x: Tensor::zeros([5, 6, 200], &device),
            headings: Tensor::from_data(TensorData::new(headings, [5, 2]), &device),
            tiling: Tensor::from_data(TensorData::new(tiling, [3, 5]), &device),
            truth: Tensor::from_data(TensorData::new(flat(&|d| [d.x, d.y]), [3, 2]), &device),
            truth_perp: Tensor::from_data(TensorData::new(flat(&|d| [d.y, -d.x]), [3, 2]), &device),
            truth_sq: Tensor::from_data(TensorData::new(sq, [3, 1]), &device),
            grouping: Tensor::from_data(TensorData::new(grouping, [2, 3]), &device),
            legs: 3,
        };
        let v = Tensor::from_data(TensorData::new(velocities, [5, 2]), &device);
        let loss = leg_loss(turn_back(v, &batch.headings), &batch)
            .into_scalar::<f32>()
            .to_f64();
        // Only the short leg counts: 0.5 m where 1 m was walked, over 1 s, on two components of
        // three legs.
        assert!((loss - 0.25 / 6.0).abs() < 1e-6, "{loss}");
        let first = leg_loss_of(&[
            (turn * legs[0].0, legs[0].0, 4.0),
            (turn * legs[1].0, legs[1].0, 2.0),
        ]);
        let second = leg_loss_of(&[(Vector2::new(0.0, 0.5), legs[2].0, 1.0)]);
        assert!(first.abs() < 1e-12 && (second - 0.25).abs() < 1e-12);
    }
}
