//! `train` and `blend`: the networks' training runs and weights blends.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::Args;
use indicatif::ProgressBar;

use super::{CliError, create_dir, on_interrupt, styled};
use crate::nets::inputs::Inputs;
use crate::nets::weights::Architecture;
use crate::nets::{CbamPlacement, TrainDevice};
use crate::pipeline::PipelineConfig;
use crate::train::{BlendValidation, Range, TrainConfig, blend, train};

/// The `train` command's options: a run's [`TrainConfig`] but for the pipeline, which stays at
/// its defaults.
#[derive(Debug, Clone, Args)]
pub struct TrainOptions {
    /// ronin-resnet, res2net-cbam (placed as --cbam says), ronin-lstm, ronin-tcn or ionet.
    #[arg(long = "network")]
    architecture: Architecture,
    #[arg(long, default_value = "../shared/data/tyrex/train")]
    train_dir: PathBuf,
    #[arg(long, default_value = "../shared/data/tyrex/val")]
    val_dir: PathBuf,
    #[arg(long, default_value_t = 100)]
    epochs: usize,
    /// Windows drawn at random per epoch (a full pass is ~120 k windows).
    #[arg(long, default_value_t = 12_800)]
    epoch_windows: usize,
    #[arg(long, default_value_t = 128)]
    batch_size: usize,
    #[arg(long = "lr", default_value_t = 1e-3)]
    learning_rate: f64,
    /// Adam's epsilon. burn's default, 1e-5, is what the shipped networks trained with;
    /// PyTorch's, 1e-8 (RoNIN's code), lets RoNIN-TCN learn: at initialisation its first
    /// blocks' gradients are ~1e-7, which 1e-5 all but freezes.
    #[arg(long, default_value_t = 1e-5)]
    adam_epsilon: f64,
    /// ReduceLROnPlateau on the validation loss: the factor...
    #[arg(long, default_value_t = 0.1)]
    lr_factor: f64,
    /// ... and the patience, epochs.
    #[arg(long = "patience", default_value_t = 10)]
    lr_patience: usize,
    /// Samples between training windows (before jitter of up to +-stride/2).
    #[arg(long, default_value_t = 10)]
    stride: usize,
    /// Samples between validation windows (20 = 10 Hz).
    #[arg(long, default_value_t = 20)]
    val_stride: usize,
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Start from these weights (e.g. models/ronin-resnet.bpk) instead of a random
    /// initialisation: fine-tuning. Its architecture must be this run's.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Tilt the inputs of each window by up to this many degrees (0-45) about a random
    /// horizontal axis (the orientation's tilt error); 0: the paper's recipe. Kept in radians.
    #[arg(long, default_value = "0", value_parser = degrees_to_45)]
    augment_tilt: f64,
    /// Share of windows whose accelerometer is clipped at +-2 g per body axis, as the Nexus 5
    /// saturates when running; 0: the paper's recipe.
    #[arg(long, default_value = "0", value_parser = share)]
    augment_clip: f64,
    /// Add to each window's gyro a spin about the vertical, up to this many rad/s (0-30) at
    /// 0.5-3.5 Hz, leaving the accelerometer (a phone turning in a loose pocket); 0: the paper's
    /// recipe.
    #[arg(long, default_value = "0", value_parser = spin)]
    augment_spin: f64,
    /// Change each window's pace by up to this share (0.2: from 1/1.2 to 1.2 times as fast),
    /// drawn log-uniformly, resampling it and scaling its rates, accelerations and target to
    /// match: walkers of other cadences; 0: the paper's recipe.
    #[arg(long, default_value = "0", value_parser = share)]
    augment_stretch: f64,
    /// Scale each window's dynamic acceleration (world frame, less its 2 s centred mean) by a
    /// factor drawn log-uniformly from MIN,MAX (e.g. 0.25,2), the target unchanged: the same
    /// walk with the phone held more gently or loosely, as `eval --perturb bounce=K` replays
    /// it; none: the paper's recipe.
    #[arg(long, value_name = "MIN,MAX")]
    augment_bounce: Option<Range>,
    /// With --augment-bounce: scale no window down below this vertical bounce (the RMS of its
    /// dynamic vertical acceleration, m/s^2), so that a hold as gentle as this keeps reading as
    /// slow as it walks; none: every window scaled by its drawn factor.
    #[arg(long, value_name = "M/S^2", requires = "augment_bounce", value_parser = non_negative)]
    augment_bounce_floor: Option<f64>,
    /// Scale each window's whole accelerometer, gravity too, by a factor from 1/(1 + SHARE) to
    /// 1 + SHARE (log-uniform; 0.1: a phone's scale off by up to 10 %), as `eval --perturb
    /// accel-gain=G` replays it; 0: the paper's recipe.
    #[arg(long, default_value = "0", value_parser = share)]
    augment_gain: f64,
    /// Turn the phone's axes inputs (--inputs imu-axes...) by up to this many degrees (0-180)
    /// about a random axis of the phone, the IMU channels not: another grip of the same motion,
    /// so the network learns roughly where a phone points and not how the training phones were
    /// held; 0: none.
    #[arg(long, default_value = "0", value_parser = degrees_to_180)]
    augment_grip: f64,
    /// Leave out of training and validation every bag whose name holds this (repeatable, e.g.
    /// Nexus5 or _AR): a phone or carry mode held out, to score on after.
    #[arg(long, value_name = "PATTERN")]
    exclude: Vec<String>,
    /// Also save each epoch's weights as OUT/epochs/NETWORK-epNNN.bpk (f16, as shipped), to
    /// select by a full `eval --params` rather than by the validation loss.
    #[arg(long)]
    keep_epochs: bool,
    /// Bags with waypoint ground truth (e.g. ../shared/data/ilc/train) trained on through
    /// their legs beside the dense bags.
    #[arg(long)]
    waypoint_train_dir: Option<PathBuf>,
    /// Waypoint bags validated on beside --val-dir (e.g. ../shared/data/ilc/val).
    #[arg(long)]
    waypoint_val_dir: Option<PathBuf>,
    /// Weight of the leg loss beside the dense MSE (both are mean squared velocity errors per
    /// component, (m/s)^2).
    #[arg(long, default_value_t = 1.0, value_parser = non_negative)]
    leg_weight: f64,
    /// Groups of consecutive legs per batch, each from one bag and sharing one yaw.
    #[arg(long, default_value_t = 4)]
    leg_groups: usize,
    /// Consecutive legs per group: more legs tie the legs' headings to each other, not only
    /// their lengths.
    #[arg(long, default_value_t = 4)]
    legs_per_group: usize,
    /// Turn every window onto its canonical heading (`nets::canonical`) and its target with it:
    /// a network exactly equivariant to yaw in one pass. The weights record it and always run so.
    #[arg(long)]
    canonical_yaw: bool,
    /// What the network reads of each sample: imu (gyro and accelerometer, 6 channels),
    /// imu-axes (also the phone's x, y, z axes in the same frame, 15 channels: where it points)
    /// or imu-axes-rhythm (also the window's cadence and periodicity, 17 channels). --init
    /// weights of fewer inputs widen to more, the new channels' weights zero.
    #[arg(long, default_value_t = Inputs::Imu)]
    inputs: Inputs,
    /// IONet's balancing weight: its loss is the squared speed error plus this times the
    /// heading error, 2 (1 - cos), of each window (docs/networks.md). Only IONet reads it.
    #[arg(long, default_value_t = 1.0, value_parser = non_negative)]
    heading_weight: f64,
    /// Add this times each dense window's squared speed error to the MSE: the MSE alone lets a
    /// window whose speed the network cannot read regress toward slower, and a walk integrated
    /// from such windows comes out short. Not for IONet, whose loss has the term; 0: the
    /// paper's recipe.
    #[arg(long, default_value_t = 0.0, value_parser = non_negative)]
    speed_weight: f64,
    /// Dropout of the network's head (RoNIN-ResNet's two FC layers, the paper network's pooled
    /// features, RoNIN-TCN's blocks), 0-1; none: the architecture's default (0.5, 0.5, 0.2),
    /// also when --init weights were trained with another.
    #[arg(long, value_parser = share)]
    dropout: Option<f64>,
}

impl From<TrainOptions> for TrainConfig {
    fn from(o: TrainOptions) -> Self {
        TrainConfig {
            architecture: o.architecture,
            train_dir: o.train_dir,
            val_dir: o.val_dir,
            epochs: o.epochs,
            epoch_windows: o.epoch_windows,
            batch_size: o.batch_size,
            learning_rate: o.learning_rate,
            adam_epsilon: o.adam_epsilon,
            lr_factor: o.lr_factor,
            lr_patience: o.lr_patience,
            stride: o.stride,
            val_stride: o.val_stride,
            seed: o.seed,
            init: o.init,
            augment_tilt: o.augment_tilt,
            augment_clip: o.augment_clip,
            augment_spin: o.augment_spin,
            augment_stretch: o.augment_stretch,
            augment_bounce: o.augment_bounce,
            augment_bounce_floor: o.augment_bounce_floor,
            augment_gain: o.augment_gain,
            augment_grip: o.augment_grip,
            exclude: o.exclude,
            keep_epochs: o.keep_epochs,
            waypoint_train_dir: o.waypoint_train_dir,
            waypoint_val_dir: o.waypoint_val_dir,
            leg_weight: o.leg_weight,
            leg_groups: o.leg_groups,
            legs_per_group: o.legs_per_group,
            canonical_yaw: o.canonical_yaw,
            inputs: o.inputs,
            heading_weight: o.heading_weight,
            speed_weight: o.speed_weight,
            pipeline: PipelineConfig::default(),
        }
    }
}

/// Where `blend` measures its result, as `train` validates.
#[derive(Debug, Clone, Args)]
pub struct BlendValidationOptions {
    /// Dense and waypoint validation bags (repeatable).
    #[arg(long = "val-dir", default_values = ["../shared/data/tyrex/val"])]
    dirs: Vec<PathBuf>,
    /// Samples between validation windows, as `train --val-stride`.
    #[arg(long = "val-stride", default_value_t = 20)]
    stride: usize,
    /// Weight of the leg loss in the validation loss, as `train --leg-weight`.
    #[arg(long, default_value_t = 1.0, value_parser = non_negative)]
    leg_weight: f64,
}

impl From<BlendValidationOptions> for BlendValidation {
    fn from(o: BlendValidationOptions) -> Self {
        BlendValidation {
            dirs: o.dirs,
            stride: o.stride,
            leg_weight: o.leg_weight,
        }
    }
}

fn number_in(s: &str, range: std::ops::RangeInclusive<f64>, what: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|v| range.contains(v))
        .ok_or_else(|| format!("{what} from {} to {}", range.start(), range.end()))
}

fn degrees_to_45(s: &str) -> Result<f64, String> {
    number_in(s, 0.0..=45.0, "degrees").map(f64::to_radians)
}

fn degrees_to_180(s: &str) -> Result<f64, String> {
    number_in(s, 0.0..=180.0, "degrees").map(f64::to_radians)
}

fn share(s: &str) -> Result<f64, String> {
    number_in(s, 0.0..=1.0, "a share")
}

fn spin(s: &str) -> Result<f64, String> {
    number_in(s, 0.0..=30.0, "rad/s")
}

fn non_negative(s: &str) -> Result<f64, String> {
    number_in(s, 0.0..=f64::MAX, "a number")
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub options: TrainOptions,
    /// CBAM placement of the paper's network (Table I ablation): p1, p2, p3 or p4.
    #[arg(long, default_value = "p4")]
    pub cbam: CbamPlacement,
    /// Run directory: checkpoints, the training log and the best weights (NETWORK.bpk/.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its last checkpoint (same settings; --epochs may grow).
    #[arg(long)]
    pub resume: bool,
    /// Where the training steps run: cpu, or cuda with a build of `--features cuda` (a run may
    /// resume on the other).
    #[arg(long, default_value = "cpu")]
    pub device: TrainDevice,
}

#[derive(Debug, Args)]
pub struct BlendArgs {
    pub from: PathBuf,
    pub toward: PathBuf,
    /// Share of the way from FROM to TOWARD, 0-1.
    #[arg(long)]
    pub t: f64,
    #[command(flatten)]
    pub validation: BlendValidationOptions,
    /// The blended weights (NAME.bpk, with NAME.json beside it).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run_blend(args: &BlendArgs) -> Result<(), CliError> {
    if args.out.exists() && !args.overwrite {
        return Err(CliError::Usage(format!(
            "{} exists (pass --overwrite to replace it)",
            args.out.display()
        )));
    }
    let mut log = |line: &str| eprintln!("{line}");
    let line = blend(
        &args.from,
        &args.toward,
        args.t,
        &args.validation.clone().into(),
        &args.out,
        &mut log,
    )?;
    println!("{line}");
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

pub fn run_train(args: &TrainArgs) -> Result<(), CliError> {
    let mut config = TrainConfig::from(args.options.clone());
    config.architecture = config
        .architecture
        .with_channels_in(config.inputs.channels());
    if let Architecture::Res2netCbam(c) = &config.architecture {
        config.architecture = Architecture::Res2netCbam(c.clone().with_cbam(args.cbam));
    }
    if let Some(p) = args.options.dropout {
        config.architecture = config.architecture.with_dropout(p).ok_or_else(|| {
            CliError::Usage(format!(
                "--dropout: {} has no dropout",
                config.architecture.name()
            ))
        })?;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // A second Ctrl-C while the checkpoint is written kills the process as usual.
    let _ = on_interrupt(move || {
        flag.store(true, Ordering::Relaxed);
        eprintln!("stopping after this batch (checkpointing)...");
    });
    let mut log_file = open_log(&args.out)?;
    let bar = styled(
        ProgressBar::new(0),
        "{bar:30} {pos}/{len} batches [{elapsed}<{eta}] {msg}",
    );
    let mut log = |line: &str| {
        // `println` prints nothing where stderr is no terminal (nohup, a log file).
        bar.suspend(|| eprintln!("{line}"));
        let _ = writeln!(log_file, "{line}");
    };
    let state = train(
        &config,
        &args.out,
        args.resume,
        args.device,
        stop,
        &mut log,
        &mut |b, n| {
            bar.set_length(n as u64);
            bar.set_position(b as u64);
        },
    )?;
    bar.finish_and_clear();
    // A stop is a checkpoint, not a finished run: scripts must not score it.
    if state.epoch < state.config.epochs {
        return Err(CliError::TrainStopped(args.out.clone()));
    }
    eprintln!(
        "trained {} epochs in {:.0} s; best weights: {}",
        state.epoch,
        state.seconds,
        args.out
            .join(format!("{}.bpk", config.architecture.name()))
            .display()
    );
    Ok(())
}

/// The run directory's `train.log`, appended to (a resumed run continues it).
fn open_log(out: &Path) -> Result<std::fs::File, CliError> {
    create_dir(out)?;
    let path = out.join("train.log");
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|source| CliError::Io { path, source })
}
