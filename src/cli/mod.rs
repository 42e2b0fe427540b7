//! The command line, one module per kind of command: `run` the node ([`node`]), `replay` one bag
//! and `eval` a directory of bags ([`score`]), `train` a network and `blend` two weights files
//! ([`train`]), `simulate` a recording and `import` public datasets' ([`data`]). This module
//! holds what they share: the errors, the engine options, signals, progress bars and files.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::bag::BagError;
use crate::eval::EvalError;
use crate::import::ImportError;
use crate::nets::sgemm::Precision;
use crate::nets::source::{Inference, Runner, YawMode};
use crate::nets::weights::WeightsError;
use crate::node::NodeError;
use crate::params::{DEFAULT_NODE_NAME, Params, ParamsError};
use crate::plot::PlotError;
use crate::replay::ReplayError;
use crate::ros_args::RosArgs;
use crate::sim::SimError;
use crate::sim::carry::UnknownCarryMode;
use crate::train::TrainError;
use crate::velocity::{MethodSpecError, UnknownMethod};

mod data;
mod node;
mod score;
mod train;

pub use data::{Dataset, ImportArgs, SimulateArgs};
pub use node::RunArgs;
pub use score::{Common, EvalArgs, ReplayArgs};
pub use train::{BlendArgs, BlendValidationOptions, TrainArgs, TrainOptions};

#[derive(Debug, Parser)]
#[command(
    name = "inertial_odometry",
    version,
    about = "Pedestrian inertial odometry from a smartphone IMU"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the ROS 2 node: `imu` (sensor_msgs/Imu) in, `odom` and `path` out, until SIGINT or
    /// SIGTERM. Takes `--ros-args` as launch files pass them.
    Run(RunArgs),
    /// Replay one bag through the pipeline: write /odom and /path to a new bag, score against
    /// ground truth when the bag has it.
    Replay(ReplayArgs),
    /// Evaluate every bag under a directory, for one or more methods.
    Eval(EvalArgs),
    /// Train a velocity network on bags with ground truth (checkpoints every epoch; resumable).
    Train(TrainArgs),
    /// Blend two weights files of one network, (1 - t) FROM + t TOWARD, and measure the blend on
    /// validation bags as `train` does: a fine-tune moved back toward the weights it started
    /// from (WiSE-FT) keeps more of what those did well.
    Blend(BlendArgs),
    /// Write a synthetic recording: a pedestrian carrying a phone, its IMU and true pose.
    Simulate(SimulateArgs),
    /// Convert a public dataset's sequence (RoNIN, OxIOD, Indoor Location Competition) into a bag
    /// `replay` and `eval` run on.
    Import(ImportArgs),
}

/// How the networks run.
#[derive(Debug, Args)]
/// Overrides of the parameters `inference.*` (the parameter file's defaults otherwise).
pub struct Engine {
    /// The matrix kernel: auto (the fastest this CPU has), avx512, avx2 or portable (the gemm
    /// crate); or burn, burn's own modules (the reference). Also INERTIAL_ODOMETRY_KERNEL.
    #[arg(long)]
    pub kernel: Option<String>,
    /// What the networks multiply in: auto (bf16 products, f32 sums, where the CPU has
    /// AVX512_BF16 and the avx512 kernel runs; else f32), bf16 (those products on every kernel,
    /// emulated where the CPU lacks them: what a BF16 machine publishes) or f32. [default: auto]
    #[arg(long)]
    pub precision: Option<Precision>,
    /// Average the networks' velocities over the input turned about the vertical by 360/N
    /// degree steps, turned back (1: none). Cancels the networks' fixed-direction bias.
    /// [default: 4]
    #[arg(long)]
    pub yaw_ensemble: Option<usize>,
    /// Where the N turns go: cycle (one pass a window, consecutive windows turned in turn,
    /// each estimate the mean of the last N windows, stamped at their span's centre) or each
    /// (every window run N times). [default: cycle]
    #[arg(long)]
    pub yaw_mode: Option<YawMode>,
}

impl Engine {
    fn apply(&self, inference: &mut Inference) -> Result<(), CliError> {
        if let Some(name) = &self.kernel {
            inference.kernel = Runner::requested(name).map_err(CliError::Usage)?;
        }
        if let Some(n) = self.yaw_ensemble {
            if n == 0 {
                return Err(CliError::Usage("--yaw-ensemble must be at least 1".into()));
            }
            inference.yaw_ensemble = n;
        }
        inference.precision = self.precision.unwrap_or(inference.precision);
        inference.yaw_mode = self.yaw_mode.unwrap_or(inference.yaw_mode);
        inference.check().map_err(CliError::Usage)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Node(#[from] NodeError),
    #[error(transparent)]
    Method(#[from] UnknownMethod),
    #[error(transparent)]
    MethodSpec(#[from] MethodSpecError),
    #[error(transparent)]
    Carry(#[from] UnknownCarryMode),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error(transparent)]
    Import(#[from] ImportError),
    #[error("{bag}: {source}")]
    Eval { bag: String, source: EvalError },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{0}: no bag found (no metadata.yaml or .mcap below it)")]
    NoBags(PathBuf),
    #[error("{0}")]
    Usage(String),
    #[error("{failed} of {total} traces not imported (see above)")]
    TracesNotImported { failed: usize, total: usize },
    /// The run produced results, but a bag could not be read to its end.
    #[error("{0} bag(s) could not be read to the end (see above)")]
    Incomplete(usize),
    #[error("interrupted: what was read is scored above and its output finalised")]
    Interrupted,
    #[error("stopped before the last epoch; the checkpoint in {0} resumes with --resume")]
    TrainStopped(PathBuf),
}

/// Runs a command. `ros` holds the `--ros-args` section, split off before clap parses the rest.
pub fn run(cli: &Cli, ros: &RosArgs) -> Result<(), CliError> {
    match &cli.command {
        Command::Run(a) => node::run_node(a, ros),
        Command::Replay(a) => score::run_replay(a, ros),
        Command::Eval(a) => score::run_eval(a, ros),
        Command::Train(a) => train::run_train(a),
        Command::Blend(a) => train::run_blend(a),
        Command::Simulate(a) => data::run_simulate(a),
        Command::Import(a) => data::run_import(a),
    }
}

/// `--params`, then `--ros-args --params-file`s, then `-p` overrides, as the node takes them.
fn resolve_params(file: Option<&PathBuf>, ros: &RosArgs) -> Result<Params, CliError> {
    let files: Vec<PathBuf> = file.into_iter().chain(&ros.params_files).cloned().collect();
    let node = ros.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME);
    Ok(Params::resolve(&files, &ros.params, node)?)
}

fn write_file(path: &Path, text: &str) -> Result<(), CliError> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        create_dir(dir)?;
    }
    std::fs::write(path, text).map_err(|source| CliError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn create_dir(dir: &Path) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|source| CliError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

/// Installs the SIGINT/SIGTERM handler: the first signal calls `first`, which asks the command
/// to stop cleanly; a second exits at once (130).
fn on_interrupt(first: impl Fn() + Send + 'static) -> Result<(), CliError> {
    let seen = AtomicBool::new(false);
    ctrlc::set_handler(move || {
        if seen.swap(true, Ordering::Relaxed) {
            std::process::exit(130);
        }
        first();
    })
    .map_err(|e| CliError::Usage(format!("cannot install the signal handler: {e}")))
}

/// Continue unless `interrupted` was raised: what a replay's progress callback answers.
fn continue_unless(interrupted: &AtomicBool) -> ControlFlow<()> {
    if interrupted.load(Ordering::Relaxed) {
        ControlFlow::Break(())
    } else {
        ControlFlow::Continue(())
    }
}

/// `bar` drawn by `template` (indicatif's syntax).
fn styled(bar: ProgressBar, template: &str) -> ProgressBar {
    if let Ok(style) = ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}
