//! `blend`: two weights files of one network interpolated, and measured as training validates.

use std::path::{Path, PathBuf};

use super::batch::Layout;
use super::validate::validate;
use super::{TrainError, load_validation};
use crate::weights;
use inertial_odometry_core::pipeline::PipelineConfig;

/// Where `blend` measures its result: validation bags, as `train` validates on them.
#[derive(Debug, Clone)]
pub struct BlendValidation {
    /// Dense and waypoint validation bags.
    pub dirs: Vec<PathBuf>,
    /// Samples between validation windows, as a run's `val_stride`.
    pub stride: usize,
    /// Weight of the leg loss in the validation loss, as a run's `leg_weight`.
    pub leg_weight: f64,
}

/// Writes `(1 - t) from + t toward` ([`weights::interpolate`]) to `out`, with the velocity error
/// the twist covariance needs measured on the validation bags as `train` measures it. Returns a
/// line of the validation figures.
pub fn blend(
    from: &Path,
    toward: &Path,
    t: f64,
    validation: &BlendValidation,
    out: &Path,
    log: &mut dyn FnMut(&str),
) -> Result<String, TrainError> {
    if !(0.0..=1.0).contains(&t) {
        return Err(TrainError::Config(format!("t = {t}: must lie in 0-1")));
    }
    let expected = weights::load_info(from)?.architecture.name();
    let (net, mut info) = weights::interpolate((from, expected), toward, t)?;
    let pipeline = PipelineConfig::default();
    let dirs: Vec<&Path> = validation.dirs.iter().map(PathBuf::as_path).collect();
    let (sequences, windows) = load_validation(&dirs, &pipeline, validation.stride, &[], log)?;
    let v = validate(
        &net,
        &sequences,
        &windows,
        &pipeline,
        validation.leg_weight,
        Layout {
            inputs: info.inputs,
            canonical: info.canonical_yaw,
        },
    );
    if v.error.windows == 0 {
        return Err(TrainError::Config(
            "no validation window with dense ground truth: the velocity error the twist \
             covariance is made from needs a --val-dir of dense bags"
                .into(),
        ));
    }
    let waypoints = v.waypoints.map_or(String::new(), |w| {
        format!(
            ", waypoint leg loss {:.4} ATE {:.3} m distance ratio {:.3}",
            w.leg_loss, w.ate, w.distance_ratio
        )
    });
    let speed = v
        .speed_ratio
        .map_or(String::new(), |r| format!(", speed ratio {r:.3}"));
    let line = format!(
        "t {t}: val loss {:.4}, dense ATE {:.3} m, vel RMSE {:.3} m/s{speed}{waypoints}",
        v.loss, v.ate, v.vel_rmse
    );
    if let Some(training) = info.training.as_object_mut() {
        training.insert(
            "validation".into(),
            serde_json::json!({
                "dirs": validation.dirs,
                "val_loss": v.loss,
                "val_ate_mean_m": v.ate,
                "val_vel_rmse_mean": v.vel_rmse,
                "val_speed_ratio": v.speed_ratio,
                "val_waypoints": v.waypoints,
            }),
        );
    }
    info.velocity_error = Some(v.error);
    weights::save(&net, &info, out)?;
    Ok(line)
}
