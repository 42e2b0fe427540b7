//! Training the velocity networks: RoNIN's recipe with the paper's optimiser settings.
//!
//! An epoch is a fresh random draw of `epoch_windows` windows (a full pass over the ~120 k
//! training windows takes hours on a CPU). Everything random is derived from the seed, the epoch
//! and the batch index, so a run stopped and resumed from its checkpoint computes exactly what an
//! uninterrupted run computes.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::nn::loss::{MseLoss, Reduction};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer, OptimizerRecord};
use burn::prelude::*;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::bag::BagError;
use crate::dataset::{Augment, Sequence, Spin, WindowRef};
use crate::eval::{EvalConfig, evaluate};
use crate::imu::GRAVITY;
use crate::nets::engine::{Act, FastNet};
use crate::nets::sgemm::Precision;
use crate::nets::weights::{self, Architecture, VelocityError, WeightsError, WeightsInfo};
use crate::nets::{VelocityNet, training_device};
use crate::pipeline::PipelineConfig;
use crate::replay::Topics;
use crate::rng::Rng;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub architecture: Architecture,
    pub train_dir: PathBuf,
    pub val_dir: PathBuf,
    pub epochs: usize,
    pub epoch_windows: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// ReduceLROnPlateau on the validation loss.
    pub lr_factor: f64,
    pub lr_patience: usize,
    /// Samples between training windows (before jitter of up to +-stride/2).
    pub stride: usize,
    /// Samples between validation windows.
    pub val_stride: usize,
    pub seed: u64,
    pub pipeline: PipelineConfig,
    /// Weights to start from (fine-tuning) instead of a random initialisation.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// Largest orientation tilt error simulated per window, rad (0, the paper's recipe: none).
    #[serde(default)]
    pub augment_tilt: f64,
    /// Share of windows whose accelerometer is clipped at +-2 g as the Nexus 5's is (0, the
    /// paper's recipe: none).
    #[serde(default)]
    pub augment_clip: f64,
    /// Largest amplitude of the extra spin about the vertical added to a window's gyro, rad/s
    /// (0, the paper's recipe: none).
    #[serde(default)]
    pub augment_spin: f64,
    /// Largest change of pace simulated per window, as a share: the window is drawn from
    /// between 1/(1 + s) and 1 + s times its length of recording, log-uniformly, and resampled
    /// (0, the paper's recipe: none).
    #[serde(default)]
    pub augment_stretch: f64,
    /// Also save each epoch's weights (`epochs/NAME-epNNN.bpk`), for selecting by a full
    /// `eval` rather than by the validation loss.
    #[serde(default)]
    pub keep_epochs: bool,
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

/// One training example: a window, jittered and augmented.
#[derive(Debug, Clone, Copy)]
struct Draw {
    window: WindowRef,
    augment: Augment,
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
    pub learning_rate: f64,
    pub seconds: f64,
}

impl EpochLog {
    pub fn line(&self, epochs: usize) -> String {
        format!(
            "epoch {:>3}/{epochs}  train {:.6}  val {:.6}  val ATE {:.3} m  val vel RMSE {:.4} m/s  lr {:.0e}  {:.0} s",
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

struct Files {
    state: PathBuf,
    model: PathBuf,
    optimizer: PathBuf,
    best: PathBuf,
    epochs: PathBuf,
    name: String,
}

impl Files {
    fn new(dir: &Path, name: &str) -> Self {
        Files {
            state: dir.join("checkpoint.json"),
            model: dir.join("checkpoint.bpk"),
            optimizer: dir.join("optimizer.bpk"),
            best: dir.join(format!("{name}.bpk")),
            epochs: dir.join("epochs"),
            name: name.to_string(),
        }
    }

    /// The weights kept of epoch `n` (1-based).
    fn epoch(&self, n: usize) -> PathBuf {
        self.epochs.join(format!("{}-ep{n:03}.bpk", self.name))
    }
}

fn checkpoint_error(path: &Path, e: impl ToString) -> TrainError {
    TrainError::Checkpoint {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Bags below `dir` loaded as training sequences.
fn load_sequences(
    dir: &Path,
    pipeline: &PipelineConfig,
    log: &mut dyn FnMut(&str),
) -> Result<Vec<Sequence>, TrainError> {
    let topics = Topics::default();
    let mut out = Vec::new();
    for path in crate::cli::find_bags(dir).map_err(|e| TrainError::Config(e.to_string()))? {
        out.push(Sequence::load(&path, &topics, pipeline)?);
    }
    log(&format!("{}: {} bags", dir.display(), out.len()));
    if out.is_empty() {
        return Err(TrainError::NoData(dir.to_path_buf()));
    }
    Ok(out)
}

/// Windows as `[batch, 6, window]` inputs and `[batch, 2]` targets.
fn batch_tensors(
    sequences: &[Sequence],
    draws: &[Draw],
    config: &PipelineConfig,
    device: &Device,
) -> (Tensor<3>, Tensor<2>) {
    let period = (1e9 / config.rate_hz).round() as i64;
    let mut x = Vec::with_capacity(draws.len() * 6 * config.window);
    let mut y = Vec::with_capacity(draws.len() * 2);
    for d in draws {
        let s = &sequences[d.window.sequence];
        s.write_input(d.window.start, config.window, &d.augment, &mut x);
        let t = s
            .target(d.window.start, d.augment.span(config.window), period)
            .unwrap_or_default()
            * d.augment.pace(config.window);
        let t = nalgebra::Rotation2::new(d.augment.yaw) * t;
        y.extend([t.x as f32, t.y as f32]);
    }
    let n = draws.len();
    (
        Tensor::from_data(TensorData::new(x, [n, 6, config.window]), device),
        Tensor::from_data(TensorData::new(y, [n, 2]), device),
    )
}

/// Frequencies of the augmentation's spin, Hz: from half the walking stride rate to the running
/// step rate.
const SPIN_HZ: std::ops::Range<f64> = 0.5..3.5;

/// The epoch's draws: `count` windows, start jittered by up to +-stride/2, random yaw, and the
/// tilt, clipping, spin and stretch asked for.
fn draw_epoch(
    sequences: &[Sequence],
    windows: &[WindowRef],
    config: &TrainConfig,
    epoch: usize,
) -> Vec<Draw> {
    let mut rng = Rng::new(config.seed, epoch as u64, u64::MAX);
    let period = (1e9 / config.pipeline.rate_hz).round() as i64;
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
            let tilt = if config.augment_tilt > 0.0 {
                let axis = rng.unit() * std::f64::consts::TAU;
                let angle = rng.unit() * config.augment_tilt;
                Vector2::new(axis.cos(), axis.sin()) * angle
            } else {
                Vector2::zeros()
            };
            let clip = (config.augment_clip > 0.0 && rng.unit() < config.augment_clip)
                .then_some(2.0 * GRAVITY);
            let spin = (config.augment_spin > 0.0).then(|| Spin {
                amplitude: rng.unit() * config.augment_spin,
                hz: rng.uniform(SPIN_HZ.start, SPIN_HZ.end),
                phase: rng.unit() * std::f64::consts::TAU,
            });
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
                    tilt,
                    clip,
                    spin,
                    span,
                },
            }
        })
        .collect()
}

/// Runs a network over every `stride`-th window of each sequence, in batches, through the
/// inference engine replay uses: predicted velocities per sequence (window order).
pub fn predict(
    net: &FastNet,
    sequences: &[Sequence],
    windows: &[Vec<usize>],
    config: &PipelineConfig,
) -> Vec<Vec<Vector2<f64>>> {
    const BATCH: usize = 256;
    let n = config.window;
    let mut one = Vec::with_capacity(6 * n);
    sequences
        .iter()
        .zip(windows)
        .map(|(s, starts)| {
            let mut out = Vec::with_capacity(starts.len());
            for chunk in starts.chunks(BATCH) {
                let mut x = Act::zeros(6, chunk.len(), n);
                for (w, &start) in chunk.iter().enumerate() {
                    one.clear();
                    s.write_input(start, n, &Augment::default(), &mut one);
                    x.set_window(w, &one);
                }
                out.extend(net.velocities(&x));
            }
            out
        })
        .collect()
}

/// Validation: loss, ATE and velocity error of the integrated predictions.
struct Validation {
    loss: f64,
    ate: f64,
    vel_rmse: f64,
    error: VelocityError,
}

fn validate(
    net: &VelocityNet,
    sequences: &[Sequence],
    windows: &[Vec<usize>],
    config: &TrainConfig,
) -> Validation {
    let net = FastNet::new(&net.valid().fold(), Precision::Auto);
    let predictions = predict(&net, sequences, windows, &config.pipeline);
    let p = &config.pipeline;
    let period = (1e9 / p.rate_hz).round() as i64;
    let (mut sq, mut sx, mut sy, mut n) = (0.0, 0.0, 0.0, 0usize);
    let (mut ate, mut vel) = (0.0, 0.0);
    for ((s, starts), v) in sequences.iter().zip(windows).zip(&predictions) {
        for (&start, &velocity) in starts.iter().zip(v) {
            if let Some(t) = s.target(start, p.window, period) {
                let e = velocity - t;
                sq += e.norm_squared();
                sx += e.x * e.x;
                sy += e.y * e.y;
                n += 1;
            }
        }
        let estimates = s.estimates(starts, v, p.window);
        if let Ok(e) = evaluate(&estimates, &s.ground_truth, &EvalConfig::default()) {
            ate += e.metrics.ate;
            vel += e.metrics.vel_rmse;
        }
    }
    let k = sequences.len() as f64;
    let n = n.max(1) as f64;
    Validation {
        // MSE over both components, as the training loss.
        loss: sq / (2.0 * n),
        ate: ate / k,
        vel_rmse: vel / k,
        error: VelocityError {
            rmse: (sq / n).sqrt(),
            std_x: (sx / n).sqrt(),
            std_y: (sy / n).sqrt(),
            windows: n as usize,
        },
    }
}

/// Trains (or resumes) into `out`. Stops early, with a checkpoint, when `stop` is raised.
/// `log` receives one line per event; `progress` (batch, batches) drives a progress bar.
pub fn train(
    config: &TrainConfig,
    out: &Path,
    resume: bool,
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
    let device = training_device();
    let (mut net, mut optim, mut state) = if resume {
        let text =
            std::fs::read_to_string(&files.state).map_err(|e| checkpoint_error(&files.state, e))?;
        let mut state: TrainState =
            serde_json::from_str(&text).map_err(|e| checkpoint_error(&files.state, e))?;
        // The epoch budget may grow on resume; nothing else may change.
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
        let net = load_net(&config.architecture, &files.model, &device)?;
        let optim_record = OptimizerRecord::load(&files.optimizer)
            .map_err(|e| checkpoint_error(&files.optimizer, e))?;
        let optim = AdamConfig::new().init().load_record(optim_record);
        log(&format!(
            "resuming at epoch {} batch {} ({} s trained so far)",
            state.epoch + 1,
            state.batch,
            state.seconds.round()
        ));
        (net, optim, state)
    } else {
        device.seed(config.seed);
        let state = TrainState {
            config: config.clone(),
            epoch: 0,
            batch: 0,
            partial_loss: 0.0,
            learning_rate: config.learning_rate,
            best_val_loss: f64::INFINITY,
            bad_epochs: 0,
            history: Vec::new(),
            seconds: 0.0,
        };
        let net = match &config.init {
            Some(path) => {
                log(&format!("starting from {}", path.display()));
                weights::load_trainable(path, &config.architecture)?
            }
            None => config.architecture.init(&device),
        };
        (net, AdamConfig::new().init(), state)
    };
    let train_seqs = load_sequences(&config.train_dir, &config.pipeline, log)?;
    let val_seqs = load_sequences(&config.val_dir, &config.pipeline, log)?;
    let period = (1e9 / config.pipeline.rate_hz).round() as i64;
    let train_windows: Vec<WindowRef> = train_seqs
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            s.window_starts(config.pipeline.window, config.stride, period)
                .into_iter()
                .map(move |start| WindowRef { sequence: i, start })
        })
        .collect();
    let val_windows: Vec<Vec<usize>> = val_seqs
        .iter()
        .map(|s| {
            (0..s.samples.len().saturating_sub(config.pipeline.window - 1))
                .step_by(config.val_stride)
                .collect()
        })
        .collect();
    log(&format!(
        "{} training windows (stride {}), {} validation windows (stride {})",
        train_windows.len(),
        config.stride,
        val_windows.iter().map(Vec::len).sum::<usize>(),
        config.val_stride
    ));
    if train_windows.is_empty() {
        return Err(TrainError::NoData(config.train_dir.clone()));
    }
    let batches = config.epoch_windows / config.batch_size;
    while state.epoch < config.epochs {
        let started = Instant::now();
        let draws = draw_epoch(&train_seqs, &train_windows, config, state.epoch);
        while state.batch < batches {
            if stop.load(Ordering::Relaxed) {
                state.seconds += started.elapsed().as_secs_f64();
                save_checkpoint(&files, &net, &optim, &state)?;
                log(&format!(
                    "stopped: checkpoint at epoch {} batch {}; continue with --resume",
                    state.epoch + 1,
                    state.batch
                ));
                return Ok(state);
            }
            let b = state.batch;
            device.seed(Rng::new(config.seed, state.epoch as u64, b as u64).next_u64());
            let chunk = &draws[b * config.batch_size..(b + 1) * config.batch_size];
            let (x, y) = batch_tensors(&train_seqs, chunk, &config.pipeline, &device);
            let loss = MseLoss::new().forward(net.forward(x), y, Reduction::Mean);
            let value = loss.clone().into_scalar::<f32>().to_f64();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(state.learning_rate, net, grads);
            state.partial_loss += value;
            state.batch += 1;
            progress(state.batch, batches);
        }
        let v = validate(&net, &val_seqs, &val_windows, config);
        state.seconds += started.elapsed().as_secs_f64();
        let entry = EpochLog {
            epoch: state.epoch,
            train_loss: state.partial_loss / batches as f64,
            val_loss: v.loss,
            val_ate: v.ate,
            val_vel_rmse: v.vel_rmse,
            learning_rate: state.learning_rate,
            seconds: state.seconds,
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
                "config": config,
            }),
            velocity_error: Some(v.error),
        };
        if config.keep_epochs {
            weights::save(&net, &info, &files.epoch(state.epoch + 1))?;
        }
        if v.loss < state.best_val_loss {
            state.best_val_loss = v.loss;
            state.bad_epochs = 0;
            weights::save(&net, &info, &files.best)?;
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
        save_checkpoint(&files, &net, &optim, &state)?;
    }
    Ok(state)
}

/// A network of `architecture` with the tensors of `path` (a checkpoint or weights file, cast to
/// the module's f32), on the training device.
fn load_net(
    architecture: &Architecture,
    path: &Path,
    device: &Device,
) -> Result<VelocityNet, TrainError> {
    let record = burn::store::ModuleRecord::load(path).map_err(|e| checkpoint_error(path, e))?;
    architecture
        .init(device)
        .try_load_record(record)
        .map_err(|e| checkpoint_error(path, e))
}

fn save_checkpoint(
    files: &Files,
    net: &VelocityNet,
    optim: &ModuleOptimizer,
    state: &TrainState,
) -> Result<(), TrainError> {
    // `valid` syncs BatchNorm running statistics, which a plain clone may hold unsynced.
    net.valid()
        .save_file(&files.model)
        .map_err(|e| checkpoint_error(&files.model, e))?;
    optim
        .to_record()
        .save(&files.optimizer)
        .map_err(|e| checkpoint_error(&files.optimizer, e))?;
    let json =
        serde_json::to_string_pretty(state).map_err(|e| checkpoint_error(&files.state, e))?;
    // Written last: a checkpoint.json always describes tensors already on disk.
    std::fs::write(&files.state, json).map_err(|e| checkpoint_error(&files.state, e))
}
