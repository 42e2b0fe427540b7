//! Training the velocity networks: RoNIN's recipe with the paper's optimiser settings.
//!
//! An epoch is a fresh random draw of `epoch_windows` windows (a full pass over the ~120 k
//! training windows takes hours on a CPU). Everything random is derived from the seed, the epoch
//! and the batch index, so a run stopped and resumed from its checkpoint computes exactly what an
//! uninterrupted run computes.
//!
//! Bags with waypoint fixes instead of a track train through their legs (`loss::leg_loss`): the
//! displacement the predicted velocities add up to over each leg, against the leg's true
//! displacement, after the one yaw per bag that fits best in closed form.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, OptimizerRecord};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::dataset::{Sequence, WindowRef};
use crate::inputs::Inputs;
use crate::weights::{self, Architecture, WeightsError, WeightsInfo};
use crate::{TrainDevice, VelocityNet};
use inertial_odometry_core::bag::{BagError, Topics, find_bags};
use inertial_odometry_core::pipeline::PipelineConfig;
use inertial_odometry_core::rng::Rng;

mod batch;
mod blend;
mod checkpoint;
mod draw;
mod loss;
mod validate;

pub use blend::{BlendValidation, blend};

use batch::Layout;
use checkpoint::{Files, checkpoint_error, load_net, save_checkpoint};
use draw::{draw_epoch, draw_leg_groups};
use loss::batch_loss;
use validate::{Validation, validate};

/// Everything a run depends on, as the checkpoint records it (a resumed run must match it). The
/// `train` command's options fill it; their help says what each does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub architecture: Architecture,
    pub train_dir: PathBuf,
    pub val_dir: PathBuf,
    pub epochs: usize,
    /// Windows drawn at random an epoch.
    pub epoch_windows: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    #[serde(default = "default_adam_epsilon")]
    pub adam_epsilon: f64,
    /// ReduceLROnPlateau on the validation loss: factor and patience (epochs).
    pub lr_factor: f64,
    pub lr_patience: usize,
    /// Samples between training windows, before the jitter, and between validation windows.
    pub stride: usize,
    pub val_stride: usize,
    pub seed: u64,
    pub pipeline: PipelineConfig,
    /// Weights to fine-tune instead of a random initialisation.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// The augmentations, each 0 in the paper's recipe ([`crate::dataset::Augment`]): tilt up to this angle,
    /// rad; the share of windows clipped at +-2 g; spin up to this rate, rad/s; pace changed by
    /// up to this share.
    #[serde(default)]
    pub augment_tilt: f64,
    #[serde(default)]
    pub augment_clip: f64,
    #[serde(default)]
    pub augment_spin: f64,
    #[serde(default)]
    pub augment_stretch: f64,
    /// Each window's dynamic acceleration scaled by a factor drawn log-uniformly from this range
    /// ([`crate::dataset::Augment::bounce`]); none in the paper's recipe.
    #[serde(default)]
    pub augment_bounce: Option<Range>,
    /// No window's vertical bounce is scaled below this, m/s^2
    /// ([`crate::dataset::Augment::bounce_floor`]): gentle holds keep their own.
    #[serde(default)]
    pub augment_bounce_floor: Option<f64>,
    /// Each window's accelerometer scaled by a factor from 1 / (1 + this) to 1 + this,
    /// log-uniformly ([`crate::dataset::Augment::gain`]); 0 in the paper's recipe.
    #[serde(default)]
    pub augment_gain: f64,
    /// The phone's axes inputs turned in the phone's frame by up to this angle about a random
    /// axis, rad ([`crate::dataset::Augment::grip`]); 0 in the paper's recipe.
    #[serde(default)]
    pub augment_grip: f64,
    /// Bags whose name holds any of these left out of training and validation: a phone or a
    /// carry mode held out, to score on it after.
    #[serde(default)]
    pub exclude: Vec<String>,
    /// Save every epoch's weights beside the best.
    #[serde(default)]
    pub keep_epochs: bool,
    /// Bags with waypoint ground truth, trained and validated on through their legs.
    #[serde(default)]
    pub waypoint_train_dir: Option<PathBuf>,
    #[serde(default)]
    pub waypoint_val_dir: Option<PathBuf>,
    /// The leg loss's weight beside the dense loss (`loss::leg_loss`), and how legs are grouped.
    #[serde(default = "default_leg_weight")]
    pub leg_weight: f64,
    #[serde(default = "default_leg_groups")]
    pub leg_groups: usize,
    #[serde(default = "default_legs_per_group")]
    pub legs_per_group: usize,
    /// Windows turned onto their canonical heading (`nets::canonical`), as the weights then run.
    #[serde(default)]
    pub canonical_yaw: bool,
    /// What the network reads of each sample; the architecture's `channels_in` matches it.
    #[serde(default)]
    pub inputs: Inputs,
    /// IONet's heading term's weight in its [`crate::ionet::polar_loss`].
    #[serde(default = "default_heading_weight")]
    pub heading_weight: f64,
    /// The weight of the squared speed error beside the dense MSE ([`loss::dense_loss`]); 0 in
    /// the paper's recipe.
    #[serde(default)]
    pub speed_weight: f64,
}

impl TrainConfig {
    /// Batches an epoch: whole ones, the draws' remainder left out.
    pub fn batches(&self) -> usize {
        self.epoch_windows / self.batch_size
    }
}

/// A closed range of positive factors, `MIN,MAX` on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Range {
    pub min: f64,
    pub max: f64,
}

impl std::str::FromStr for Range {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?}: MIN,MAX with 0 < MIN <= MAX, e.g. 0.25,2");
        let (min, max) = s.split_once(',').ok_or_else(bad)?;
        let (min, max) = (
            min.trim().parse::<f64>().map_err(|_| bad())?,
            max.trim().parse::<f64>().map_err(|_| bad())?,
        );
        (min > 0.0 && min <= max && max.is_finite())
            .then_some(Range { min, max })
            .ok_or_else(bad)
    }
}

fn default_adam_epsilon() -> f64 {
    1e-5
}

fn default_leg_weight() -> f64 {
    1.0
}

fn default_heading_weight() -> f64 {
    1.0
}

fn default_leg_groups() -> usize {
    4
}

fn default_legs_per_group() -> usize {
    4
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("{path}: {message}")]
    Checkpoint { path: PathBuf, message: String },
    #[error("{0}: no bag with ground-truth windows")]
    NoData(PathBuf),
    #[error("{0}")]
    Config(String),
}

/// What a checkpoint remembers besides the tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub config: TrainConfig,
    /// The next epoch to run (0-based) and, inside it, the next batch.
    pub epoch: usize,
    pub batch: usize,
    /// Sum of batch losses so far in the interrupted epoch.
    pub partial_loss: f64,
    pub learning_rate: f64,
    pub best_val_loss: f64,
    pub bad_epochs: usize,
    pub history: Vec<EpochLog>,
    /// Seconds spent training over all sessions.
    pub seconds: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub val_ate: f64,
    pub val_vel_rmse: f64,
    /// The dense windows' predicted speed along their true direction over their true speed.
    #[serde(default)]
    pub val_speed_ratio: Option<f64>,
    pub learning_rate: f64,
    pub seconds: f64,
    /// On the waypoint validation bags: the leg loss, the mean waypoint ATE and the median
    /// distance ratio.
    #[serde(default)]
    pub val_waypoints: Option<WaypointValidation>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WaypointValidation {
    pub leg_loss: f64,
    pub ate: f64,
    pub distance_ratio: f64,
}

impl EpochLog {
    pub fn line(&self, epochs: usize) -> String {
        let waypoints = self.val_waypoints.map_or(String::new(), |w| {
            format!(
                "  legs {:.4}  wp ATE {:.2} m  distance x{:.2}",
                w.leg_loss, w.ate, w.distance_ratio
            )
        });
        let speed = self
            .val_speed_ratio
            .map_or(String::new(), |r| format!("  speed x{r:.2}"));
        format!(
            "epoch {:>3}/{epochs}  train {:.6}  val {:.6}  val ATE {:.3} m  val vel RMSE {:.4} m/s{speed}{waypoints}  lr {:.0e}  {:.0} s",
            self.epoch + 1,
            self.train_loss,
            self.val_loss,
            self.val_ate,
            self.val_vel_rmse,
            self.learning_rate,
            self.seconds
        )
    }
}

/// Bags below `dir` loaded as training sequences, but those whose file name holds any of
/// `exclude`.
pub(super) fn load_sequences(
    dir: &Path,
    pipeline: &PipelineConfig,
    exclude: &[String],
    log: &mut dyn FnMut(&str),
) -> Result<Vec<Sequence>, TrainError> {
    let topics = Topics::default();
    let mut out = Vec::new();
    let mut left_out = 0;
    for path in find_bags(dir)? {
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        if exclude
            .iter()
            .any(|pattern| name.contains(pattern.as_str()))
        {
            left_out += 1;
            continue;
        }
        out.push(Sequence::load(&path, &topics, pipeline)?);
    }
    let legs: usize = out.iter().map(|s| s.legs.len()).sum();
    log(&format!(
        "{}: {} bags{}{}",
        dir.display(),
        out.len(),
        if legs > 0 {
            format!(", {legs} waypoint legs")
        } else {
            String::new()
        },
        if left_out > 0 {
            format!(" ({left_out} left out: {})", exclude.join(", "))
        } else {
            String::new()
        }
    ));
    if out.is_empty() && left_out > 0 {
        return Err(TrainError::Config(format!(
            "{}: every bag left out by --exclude {}",
            dir.display(),
            exclude.join(", ")
        )));
    }
    if out.is_empty() {
        return Err(TrainError::NoData(dir.to_path_buf()));
    }
    Ok(out)
}

pub(super) fn adam(config: &TrainConfig) -> AdamConfig {
    AdamConfig::new().with_epsilon(config.adam_epsilon as f32)
}

/// The validation bags of `dirs` and the start of every `stride`-th window of each.
pub(super) fn load_validation(
    dirs: &[&Path],
    pipeline: &PipelineConfig,
    stride: usize,
    exclude: &[String],
    log: &mut dyn FnMut(&str),
) -> Result<(Vec<Sequence>, Vec<Vec<usize>>), TrainError> {
    let mut sequences = Vec::new();
    for dir in dirs {
        sequences.extend(load_sequences(dir, pipeline, exclude, log)?);
    }
    let windows = sequences
        .iter()
        .map(|s| {
            (0..s.samples.len().saturating_sub(pipeline.window - 1))
                .step_by(stride.max(1))
                .collect()
        })
        .collect();
    Ok((sequences, windows))
}

/// Trains (or resumes) into `out` on `on`. Stops early, with a checkpoint, when `stop` is
/// raised. `log` receives one line per event; `progress` (batch, batches) drives a progress bar.
pub fn train(
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    on: TrainDevice,
    stop: Arc<AtomicBool>,
    log: &mut dyn FnMut(&str),
    progress: &mut dyn FnMut(usize, usize),
) -> Result<TrainState, TrainError> {
    if config.batch_size == 0 || config.epoch_windows < config.batch_size {
        return Err(TrainError::Config(
            "epoch_windows must be at least batch_size (> 0)".into(),
        ));
    }
    let files = Files::new(out, config.architecture.name());
    std::fs::create_dir_all(out).map_err(|e| checkpoint_error(out, e))?;
    let base = on.device().map_err(TrainError::Config)?;
    let device = base.clone().autodiff();
    let mut run = if resume {
        Run::resume(config, &files, &device, log)?
    } else {
        Run::start(config, &base, &device, log)?
    };
    let data = TrainingData::load(config, log)?;
    while run.state.epoch < config.epochs {
        let started = Instant::now();
        let finished;
        (run, finished) = run.epoch(&data, config, &device, &stop, progress);
        if !finished {
            run.state.seconds += started.elapsed().as_secs_f64();
            run.save(&files)?;
            log(&format!(
                "stopped: checkpoint at epoch {} batch {}; continue with --resume",
                run.state.epoch + 1,
                run.state.batch
            ));
            return Ok(run.state);
        }
        let v = validate(
            &run.net,
            &data.val,
            &data.val_windows,
            &config.pipeline,
            config.leg_weight,
            Layout::of(config),
        );
        run.state.seconds += started.elapsed().as_secs_f64();
        run.finish_epoch(&v, config, &files, log)?;
    }
    Ok(run.state)
}

/// A run's network, optimiser and progress.
struct Run {
    net: VelocityNet,
    optim: ModuleOptimizer,
    state: TrainState,
}

/// The bags a run trains and validates on, and the windows drawn from them.
struct TrainingData {
    train: Vec<Sequence>,
    windows: Vec<WindowRef>,
    val: Vec<Sequence>,
    val_windows: Vec<Vec<usize>>,
}

impl TrainingData {
    fn load(config: &TrainConfig, log: &mut dyn FnMut(&str)) -> Result<Self, TrainError> {
        let (pipeline, exclude) = (&config.pipeline, &config.exclude);
        let mut train = load_sequences(&config.train_dir, pipeline, exclude, log)?;
        if let Some(dir) = &config.waypoint_train_dir {
            train.extend(load_sequences(dir, pipeline, exclude, log)?);
        }
        let val_dirs: Vec<&Path> = std::iter::once(config.val_dir.as_path())
            .chain(config.waypoint_val_dir.as_deref())
            .collect();
        let (val, val_windows) =
            load_validation(&val_dirs, pipeline, config.val_stride, exclude, log)?;
        let period = config.pipeline.period_ns();
        let windows: Vec<WindowRef> = train
            .iter()
            .enumerate()
            .flat_map(|(i, s)| {
                s.window_starts(config.pipeline.window, config.stride, period)
                    .into_iter()
                    .map(move |start| WindowRef { sequence: i, start })
            })
            .collect();
        log(&format!(
            "{} training windows (stride {}), {} validation windows (stride {})",
            windows.len(),
            config.stride,
            val_windows.iter().map(Vec::len).sum::<usize>(),
            config.val_stride
        ));
        if windows.is_empty() {
            return Err(TrainError::NoData(config.train_dir.clone()));
        }
        Ok(TrainingData {
            train,
            windows,
            val,
            val_windows,
        })
    }
}

impl Run {
    /// A new run: random weights seeded by the config, or the `init` weights to fine-tune.
    fn start(
        config: &TrainConfig,
        base: &Device,
        device: &Device,
        log: &mut dyn FnMut(&str),
    ) -> Result<Self, TrainError> {
        device.seed(config.seed);
        let net = match &config.init {
            Some(path) => {
                log(&format!("starting from {}", path.display()));
                weights::load_trainable(path, &config.architecture, base)?
            }
            None => config.architecture.init(device),
        };
        Ok(Run {
            net,
            optim: adam(config).init(),
            state: TrainState {
                config: config.clone(),
                epoch: 0,
                batch: 0,
                partial_loss: 0.0,
                learning_rate: config.learning_rate,
                best_val_loss: f64::INFINITY,
                bad_epochs: 0,
                history: Vec::new(),
                seconds: 0.0,
            },
        })
    }

    /// The run checkpointed in `files`, which must have been made with `config` (the epoch
    /// budget may grow).
    fn resume(
        config: &TrainConfig,
        files: &Files,
        device: &Device,
        log: &mut dyn FnMut(&str),
    ) -> Result<Self, TrainError> {
        let text =
            std::fs::read_to_string(&files.state).map_err(|e| checkpoint_error(&files.state, e))?;
        let mut state: TrainState =
            serde_json::from_str(&text).map_err(|e| checkpoint_error(&files.state, e))?;
        let same = TrainConfig {
            epochs: state.config.epochs,
            ..config.clone()
        } == state.config;
        if !same {
            return Err(TrainError::Config(format!(
                "{}: the checkpoint was made with other settings; resume with the same ones",
                files.state.display()
            )));
        }
        state.config.epochs = config.epochs;
        let net = load_net(&config.architecture, &files.model, device)?;
        let optim_record = OptimizerRecord::load(&files.optimizer)
            .map_err(|e| checkpoint_error(&files.optimizer, e))?;
        let optim = adam(config).init().load_record(optim_record);
        log(&format!(
            "resuming at epoch {} batch {} ({} s trained so far)",
            state.epoch + 1,
            state.batch,
            state.seconds.round()
        ));
        Ok(Run { net, optim, state })
    }

    /// Trains the rest of the current epoch's batches; false when `stop` ended it early. (The
    /// run moves through, as the optimiser takes the network by value.)
    fn epoch(
        mut self,
        data: &TrainingData,
        config: &TrainConfig,
        device: &Device,
        stop: &AtomicBool,
        progress: &mut dyn FnMut(usize, usize),
    ) -> (Self, bool) {
        let batches = config.batches();
        let epoch = self.state.epoch;
        let draws = draw_epoch(&data.train, &data.windows, config, epoch);
        let leg_groups = draw_leg_groups(&data.train, config, epoch);
        while self.state.batch < batches {
            if stop.load(Ordering::Relaxed) {
                return (self, false);
            }
            let b = self.state.batch;
            device.seed(Rng::new(config.seed, epoch as u64, b as u64).next_u64());
            let chunk = &draws[b * config.batch_size..(b + 1) * config.batch_size];
            let groups = leg_groups
                .get(b * config.leg_groups..(b + 1) * config.leg_groups)
                .unwrap_or_default();
            let loss = batch_loss(
                &self.net,
                &data.train,
                chunk,
                groups,
                config,
                (epoch, b),
                device,
            );
            let value = loss.clone().into_scalar::<f32>().to_f64();
            let grads = GradientsParams::from_grads(loss.backward(), &self.net);
            self.net = self.optim.step(self.state.learning_rate, self.net, grads);
            self.state.partial_loss += value;
            self.state.batch += 1;
            progress(self.state.batch, batches);
        }
        (self, true)
    }

    /// Logs the finished epoch, keeps its weights when they are the best (or every epoch's when
    /// asked), cuts the learning rate on a plateau and checkpoints.
    fn finish_epoch(
        &mut self,
        v: &Validation,
        config: &TrainConfig,
        files: &Files,
        log: &mut dyn FnMut(&str),
    ) -> Result<(), TrainError> {
        let state = &mut self.state;
        let entry = EpochLog {
            epoch: state.epoch,
            train_loss: state.partial_loss / config.batches() as f64,
            val_loss: v.loss,
            val_ate: v.ate,
            val_vel_rmse: v.vel_rmse,
            val_speed_ratio: v.speed_ratio,
            learning_rate: state.learning_rate,
            seconds: state.seconds,
            val_waypoints: v.waypoints,
        };
        log(&entry.line(config.epochs));
        state.history.push(entry);
        let info = WeightsInfo {
            architecture: config.architecture.clone(),
            training: serde_json::json!({
                "epoch": state.epoch + 1,
                "train_seconds": state.seconds,
                "val_loss": v.loss,
                "val_ate_mean_m": v.ate,
                "val_vel_rmse_mean": v.vel_rmse,
                "val_speed_ratio": v.speed_ratio,
                "val_waypoints": v.waypoints,
                "config": config,
            }),
            velocity_error: Some(v.error),
            canonical_yaw: config.canonical_yaw,
            inputs: config.inputs,
        };
        if config.keep_epochs {
            weights::save(&self.net, &info, &files.epoch(state.epoch + 1))?;
        }
        if v.loss < state.best_val_loss {
            state.best_val_loss = v.loss;
            state.bad_epochs = 0;
            weights::save(&self.net, &info, &files.best)?;
        } else {
            state.bad_epochs += 1;
            if state.bad_epochs > config.lr_patience {
                state.learning_rate *= config.lr_factor;
                state.bad_epochs = 0;
                log(&format!("learning rate -> {:.0e}", state.learning_rate));
            }
        }
        state.epoch += 1;
        state.batch = 0;
        state.partial_loss = 0.0;
        self.save(files)
    }

    fn save(&self, files: &Files) -> Result<(), TrainError> {
        save_checkpoint(files, &self.net, &self.optim, &self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::Range;

    #[test]
    fn ranges_parse_and_bad_ones_say_what_is_wanted() {
        assert_eq!(
            "0.25, 2".parse::<Range>(),
            Ok(Range {
                min: 0.25,
                max: 2.0
            })
        );
        for bad in ["2", "0,1", "2,1", "a,b", "0.5,inf", "-1,1"] {
            let e = bad.parse::<Range>().unwrap_err();
            assert!(e.contains(bad) && e.contains("MIN,MAX"), "{e}");
        }
    }
}
