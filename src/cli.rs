//! The command line: `run` the node, `replay` one bag, `eval` a directory of bags, `train`.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::bag::{Bag, BagError, Topics, find_bags};
use crate::eval::{EvalConfig, EvalError, GroundTruthKind, tum};
use crate::import::{self, ImportError, Recording};
use crate::nets::sgemm::Precision;
use crate::nets::source::{Inference, Runner, YawMode};
use crate::nets::weights::{Architecture, WeightsError, load_info};
use crate::nets::{CbamPlacement, TrainDevice};
use crate::node::environment::Environment;
use crate::node::{self, NodeError};
use crate::params::{DEFAULT_NODE_NAME, Params, ParamsError};
use crate::plot::{self, PlotError};
use crate::replay::{OutputOptions, ReplayError, ReplayResult, Scoring, replay};
use crate::report::{self, Row, Variant};
use crate::ros_args::RosArgs;
use crate::sim::carry::{CarryMode, UnknownCarryMode};
use crate::sim::walker::WalkerConfig;
use crate::sim::{SimConfig, SimError};
use crate::sources::WeightsPaths;
use crate::train::{BlendValidation, TrainConfig, TrainError, blend, train};
use crate::velocity::{Method, MethodSpec, MethodSpecError, UnknownMethod};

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

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Dataset {
    /// A RoNIN sequence folder (data.hdf5 + info.json): one bag.
    Ronin,
    /// An OxIOD data folder (syn/imuN.csv + syn/viN.csv): one bag per N, OUT/seqN.
    Oxiod,
    /// An Indoor Location Competition 2.0 (or Kaggle Indoor Location & Navigation) trace, or a
    /// folder of them (*.txt): one bag per trace, OUT/<site>_<floor>_<trace id>.
    Ilc,
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    pub dataset: Dataset,
    /// The dataset folder (ilc: a trace file or a folder of traces).
    pub dir: PathBuf,
    /// Output bag (RoNIN) or directory of bags (OxIOD, ILC).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace output bags that exist.
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Output bag: a rosbag2 directory, or a bare MCAP file if it ends in .mcap.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the output bag if it exists.
    #[arg(long)]
    pub overwrite: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Length of the recording, s.
    #[arg(long, default_value_t = 120.0)]
    pub duration: f64,
    /// IMU sample rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    pub rate: f64,
    /// texting, phoning, ar, swinging, front-pocket or back-pocket.
    #[arg(long, default_value = "texting")]
    pub carry: String,
    /// Slowest walking speed, m/s (a speed is drawn per leg of the route; default 0.5).
    #[arg(long)]
    pub speed_min: Option<f64>,
    /// Fastest walking speed, m/s (default 1.2).
    #[arg(long)]
    pub speed_max: Option<f64>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// ROS 2 parameter file, read before any `--ros-args --params-file`.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Velocity source (default: the parameter `method`).
    #[arg(long)]
    pub method: Option<String>,
    #[command(flatten)]
    pub engine: Engine,
}

/// How the networks run.
#[derive(Debug, Args)]
pub struct Engine {
    /// The matrix kernel: auto (the fastest this CPU has), avx512, avx2 or portable (the gemm
    /// crate); or burn, burn's own modules (the reference). Also INERTIAL_ODOMETRY_KERNEL.
    #[arg(long)]
    pub kernel: Option<String>,
    /// What the networks multiply in: auto (bf16 products, f32 sums, where the CPU has
    /// AVX512_BF16 and the avx512 kernel runs; else f32) or f32.
    #[arg(long, default_value = "auto")]
    pub precision: Precision,
    /// Average the networks' velocities over the input turned about the vertical by 360/N
    /// degree steps, turned back (1: none). Cancels the networks' fixed-direction bias.
    #[arg(long, default_value_t = 4)]
    pub yaw_ensemble: usize,
    /// Where the N turns go: cycle (one pass a window, consecutive windows turned in turn,
    /// each estimate the mean of the last N windows, stamped at their span's centre) or each
    /// (every window run N times).
    #[arg(long, default_value = "cycle")]
    pub yaw_mode: YawMode,
}

impl Engine {
    fn inference(&self) -> Result<Inference, CliError> {
        if self.yaw_ensemble == 0 {
            return Err(CliError::Usage("--yaw-ensemble must be at least 1".into()));
        }
        let kernel = match &self.kernel {
            Some(name) => Runner::choose(name.trim()),
            None => Runner::from_env(),
        }
        .map_err(CliError::Usage)?;
        Ok(Inference {
            kernel,
            precision: self.precision,
            yaw_ensemble: self.yaw_ensemble,
            yaw_mode: self.yaw_mode,
        })
    }
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub config: TrainConfig,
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
    #[arg(long, value_enum, default_value_t = TrainDevice::Cpu)]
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
    pub validation: BlendValidation,
    /// The blended weights (NAME.bpk, with NAME.json beside it).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Debug, Args)]
pub struct Common {
    /// ROS 2 parameter file (`inertial_odometry: {ros__parameters: ...}`); defaults otherwise.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// IMU topic (sensor_msgs/msg/Imu).
    #[arg(long, default_value = "/imu")]
    pub imu_topic: String,
    /// Ground-truth topic (geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry).
    #[arg(long, default_value = "/ground_truth/pose")]
    pub gt_topic: String,
    /// Short RTE horizon reported beside the 1-minute RTE, s.
    #[arg(long, default_value_t = 10.0)]
    pub rte_horizon: f64,
    /// Seconds at the start of each bag left unscored while the orientation settles; the RoNIN
    /// alignment is taken at the first frame after them (0: at the very first frame).
    #[arg(long, default_value_t = 3.0)]
    pub settle: f64,
    /// How the ground truth is scored: auto (waypoints when its poses lie over 1 s apart in the
    /// median), dense (a track: ATE, RTE, velocity errors) or waypoints (at each fix).
    #[arg(long, default_value = "auto")]
    pub ground_truth: GroundTruthKind,
    /// Waypoints: fixes after the first that the alignment's yaw is fitted to, at least ...
    #[arg(long, default_value_t = 2)]
    pub fit_legs: usize,
    /// ... and at least up to the first fix this far from the first, m (0: fit_legs alone).
    #[arg(long, default_value_t = 10.0)]
    pub fit_distance: f64,
    /// Write the table as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write aligned TUM trajectories (`BAG.METHOD.tum`, `BAG.gt.tum`) into this directory.
    #[arg(long)]
    pub tum: Option<PathBuf>,
    /// Draw SVG plots into this directory: `BAG.trajectory.svg` per bag (every method over the
    /// ground truth) and `boxplots.svg` (ATE and RTE per method).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Windows per network call (overrides `pipeline.batch`, which the live node keeps at 1).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    #[command(flatten)]
    pub engine: Engine,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// rosbag2 directory or .mcap file.
    pub bag: PathBuf,
    /// Velocity source: zero or pdr (default: the parameter file's `method`).
    #[arg(long)]
    pub method: Option<String>,
    /// Output bag: a rosbag2 directory, or a bare MCAP file if it ends in .mcap.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Replace the output bag if it exists.
    #[arg(long)]
    pub overwrite: bool,
    #[command(flatten)]
    pub common: Common,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Directory searched recursively for bags (or one bag).
    pub dir: PathBuf,
    /// Comma-separated velocity sources, e.g. zero,pdr. A network may name its weights,
    /// METHOD@FILE (res2net-cbam@runs/p1/res2net-cbam.bpk), to score weights side by side.
    #[arg(long, default_value = "zero,pdr")]
    pub method: String,
    /// Write each method's window velocity error, pooled over the dense bags, to this file (the
    /// form of models/velocity-error.json, which the twist covariance of zero and pdr reads).
    #[arg(long)]
    pub velocity_error: Option<PathBuf>,
    #[command(flatten)]
    pub common: Common,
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

/// `--params`, then `--ros-args --params-file`s, then `-p` overrides, as the node takes them.
fn resolve_params(file: Option<&PathBuf>, ros: &RosArgs) -> Result<Params, CliError> {
    let files: Vec<PathBuf> = file.into_iter().chain(&ros.params_files).cloned().collect();
    let node = ros.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME);
    Ok(Params::resolve(&files, &ros.params, node)?)
}

/// Replay and eval batch windows (`--batch`); the node keeps `pipeline.batch`.
fn params(common: &Common, ros: &RosArgs) -> Result<Params, CliError> {
    let mut params = resolve_params(common.params.as_ref(), ros)?;
    if common.batch == 0 {
        return Err(CliError::Usage("--batch must be at least 1".into()));
    }
    params.pipeline.batch = common.batch;
    params.inference = common.engine.inference()?;
    Ok(params)
}

/// Frames are kept only for the TUM files and plots that need them.
fn scoring(common: &Common) -> Result<Scoring, CliError> {
    if !(common.rte_horizon.is_finite() && common.rte_horizon > 0.0) {
        return Err(CliError::Usage("--rte-horizon must be > 0".into()));
    }
    if !(common.settle.is_finite() && common.settle >= 0.0) {
        return Err(CliError::Usage("--settle must be >= 0".into()));
    }
    if common.fit_legs == 0 {
        return Err(CliError::Usage("--fit-legs must be at least 1".into()));
    }
    if !(common.fit_distance.is_finite() && common.fit_distance >= 0.0) {
        return Err(CliError::Usage("--fit-distance must be >= 0".into()));
    }
    Ok(Scoring {
        config: EvalConfig {
            rte_short_horizon: common.rte_horizon,
            settle: common.settle,
            ground_truth: common.ground_truth,
            fit_legs: common.fit_legs,
            fit_distance: common.fit_distance,
            ..EvalConfig::default()
        },
        keep_frames: common.tum.is_some() || common.plot.is_some(),
        keep_estimates: false,
    })
}

fn topics(common: &Common) -> Topics {
    Topics {
        imu: common.imu_topic.clone(),
        ground_truth: common.gt_topic.clone(),
    }
}

fn parse_methods(list: &str) -> Result<Vec<MethodSpec>, CliError> {
    let mut out: Vec<MethodSpec> = Vec::new();
    for name in list.split(',').filter(|s| !s.trim().is_empty()) {
        let m: MethodSpec = name.parse()?;
        if !out.contains(&m) {
            out.push(m);
        }
    }
    if out.is_empty() {
        return Err(CliError::Usage("--method names no method".into()));
    }
    Ok(out)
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

/// A replay's scores as rows; writes TUM files and the trajectory plot when asked.
fn score(result: ReplayResult, common: &Common) -> Result<Vec<Row>, CliError> {
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    for run in result.runs {
        let Some(evaluation) = run.evaluation else {
            continue;
        };
        let method = run.method;
        let e = evaluation.map_err(|source| CliError::Eval {
            bag: result.bag.clone(),
            source,
        })?;
        if let Some(dir) = &common.tum {
            let stem = dir.join(&result.bag);
            write_file(
                &stem.with_extension(format!("{method}.tum")),
                &tum(&e.frames, false),
            )?;
            write_file(&stem.with_extension("gt.tum"), &tum(&e.frames, true))?;
        }
        rows.push(Row {
            bag: result.bag.clone(),
            method: method.to_string(),
            metrics: e.score,
        });
        runs.push(plot::Run {
            method: method.to_string(),
            frames: e.frames,
        });
    }
    if let Some(dir) = &common.plot
        && !runs.is_empty()
    {
        let path = dir.join(format!("{}.trajectory.svg", result.bag));
        create_dir(dir)?;
        plot::trajectories(&result.bag, &runs, &path)?;
    }
    Ok(rows)
}

fn create_dir(dir: &Path) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|source| CliError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

fn summary_line(r: &ReplayResult) -> String {
    let c = r.counters;
    format!(
        "{}: {} IMU messages over {:.1} s; dropped {} (non-finite {}, no orientation {}, \
         out of order {}), gaps {}, clock jumps back {}, accelerometer saturated {}, oriented by \
         the AHRS {}",
        r.bag,
        r.imu_messages,
        r.imu_duration,
        c.dropped(),
        c.non_finite,
        c.no_orientation,
        c.out_of_order,
        c.gaps,
        c.clock_jumps,
        c.saturated,
        c.ahrs
    )
}

fn spinner(message: String) -> ProgressBar {
    let bar = ProgressBar::new_spinner().with_message(message);
    if let Ok(style) = ProgressStyle::with_template("{spinner} {msg} {pos} messages [{elapsed}]") {
        bar.set_style(style);
    }
    bar
}

fn emit(
    rows: &[Row],
    config: &EvalConfig,
    common: &Common,
    variants: &[Variant],
) -> Result<(), CliError> {
    print!("{}", report::text(rows, config, variants));
    if let Some(path) = &common.json {
        let text = serde_json::to_string_pretty(&report::json(rows, config, variants))
            .unwrap_or_else(|_| "{}".into());
        write_file(path, &text)?;
        eprintln!("wrote {}", path.display());
    }
    if let Some(dir) = &common.plot {
        create_dir(dir)?;
        plot::box_plots(rows, &dir.join("boxplots.svg"))?;
        eprintln!("wrote plots into {}", dir.display());
    }
    Ok(())
}

pub fn run_replay(args: &ReplayArgs, ros: &RosArgs) -> Result<(), CliError> {
    let params = params(&args.common, ros)?;
    let method: MethodSpec = match &args.method {
        Some(m) => m.parse()?,
        None => params.method.into(),
    };
    let setup = params.setup(&[method])?;
    let scoring = scoring(&args.common)?;
    let bag = Bag::open(&args.bag)?;
    let output = args
        .out
        .as_ref()
        .map(|p| OutputOptions::new(p, args.overwrite));
    let bar = spinner(bag.name());
    let interrupt = interrupt_flag();
    let mut result = replay(
        &bag,
        &topics(&args.common),
        setup,
        &scoring,
        output.as_ref(),
        &mut |n| {
            bar.set_position(n);
            checked(&interrupt)
        },
    )?;
    bar.finish_and_clear();
    eprintln!("{}", summary_line(&result));
    if let Some(path) = &result.output {
        eprintln!("wrote {}", path.display());
    }
    if result.ground_truth_poses == 0 {
        eprintln!(
            "{}: no ground truth on {}: not scored",
            result.bag, args.common.gt_topic
        );
    }
    let (interrupted, stopped) = (result.interrupted, result.stopped.take());
    let rows = score(result, &args.common)?;
    if !rows.is_empty() {
        emit(&rows, &scoring.config, &args.common, &[])?;
    }
    if interrupted {
        return Err(CliError::Interrupted);
    }
    // What was read is scored and written above; the damage is the one error reported.
    stopped.map_or(Ok(()), |e| Err(e.into()))
}

/// Set by the first SIGINT/SIGTERM of a replay or eval, which then stop reading and finish what
/// they read (output bags finalised); a second signal exits at once (130).
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    let _ = ctrlc::set_handler(move || {
        if set.swap(true, Ordering::Relaxed) {
            std::process::exit(130);
        }
    });
    flag
}

fn checked(flag: &AtomicBool) -> ControlFlow<()> {
    if flag.load(Ordering::Relaxed) {
        ControlFlow::Break(())
    } else {
        ControlFlow::Continue(())
    }
}

/// The paper network's runs among `methods`, each with the CBAM placement its weights record.
fn variants(methods: &[MethodSpec], weights: &WeightsPaths) -> Result<Vec<Variant>, CliError> {
    let mut out = Vec::new();
    for spec in methods.iter().filter(|s| s.method == Method::Res2netCbam) {
        let Some(path) = weights.of(spec) else {
            continue;
        };
        if let Architecture::Res2netCbam(c) = load_info(&path)?.architecture {
            out.push(Variant {
                method: spec.to_string(),
                placement: c.cbam.to_string(),
            });
        }
    }
    Ok(out)
}

pub fn run_eval(args: &EvalArgs, ros: &RosArgs) -> Result<(), CliError> {
    let params = params(&args.common, ros)?;
    let methods = parse_methods(&args.method)?;
    let variants = variants(&methods, &params.weights)?;
    let scoring = scoring(&args.common)?;
    let bags = find_bags(&args.dir)?;
    if bags.is_empty() {
        return Err(CliError::NoBags(args.dir.clone()));
    }
    let topics = topics(&args.common);
    let bar = ProgressBar::new(bags.len() as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:30} {pos}/{len} bags [{elapsed}<{eta}] {msg}")
    {
        bar.set_style(style);
    }
    let interrupt = interrupt_flag();
    let finished = AtomicUsize::new(0);
    // Bags are independent: rayon spreads them over the cores, results kept in bag order.
    let results: Vec<Option<Result<ReplayResult, CliError>>> = bags
        .par_iter()
        .map(|path| {
            if interrupt.load(Ordering::Relaxed) {
                return None;
            }
            let r = (|| -> Result<ReplayResult, CliError> {
                let bag = Bag::open(path)?;
                let setup = params.setup(&methods)?;
                Ok(replay(&bag, &topics, setup, &scoring, None, &mut |_| {
                    checked(&interrupt)
                })?)
            })();
            if bar.is_hidden() {
                // No terminal to draw the bar on: a line a bag, so a log shows the progress.
                let done = finished.fetch_add(1, Ordering::Relaxed) + 1;
                eprintln!("{done}/{} bags: {}", bags.len(), path.display());
            } else {
                bar.inc(1);
            }
            Some(r)
        })
        .collect();
    bar.finish_and_clear();
    let mut rows = Vec::new();
    let mut incomplete = 0;
    for r in results.into_iter().flatten() {
        let r = r?;
        eprintln!("{}", summary_line(&r));
        if let Some(e) = &r.stopped {
            eprintln!("error: {e}");
            incomplete += 1;
        }
        if r.ground_truth_poses == 0 {
            return Err(CliError::Usage(format!(
                "{}: no ground truth on {}",
                r.bag, topics.ground_truth
            )));
        }
        rows.extend(score(r, &args.common)?);
    }
    emit(&rows, &scoring.config, &args.common, &variants)?;
    if let Some(path) = &args.velocity_error {
        let command = std::env::args().skip(1).collect::<Vec<_>>().join(" ");
        let value = report::velocity_errors(&rows, &format!("inertial_odometry {command}"));
        let text = serde_json::to_string_pretty(&value).unwrap_or_else(|_| "{}".into());
        write_file(path, &format!("{text}\n"))?;
        eprintln!("wrote {}", path.display());
    }
    if interrupt.load(Ordering::Relaxed) {
        return Err(CliError::Interrupted);
    }
    if incomplete > 0 {
        return Err(CliError::Incomplete(incomplete));
    }
    Ok(())
}

/// Runs a command. `ros` holds the `--ros-args` section, split off before clap parses the rest.
pub fn run(cli: &Cli, ros: &RosArgs) -> Result<(), CliError> {
    match &cli.command {
        Command::Run(a) => run_node(a, ros),
        Command::Replay(a) => run_replay(a, ros),
        Command::Eval(a) => run_eval(a, ros),
        Command::Train(a) => run_train(a),
        Command::Blend(a) => run_blend(a),
        Command::Simulate(a) => run_simulate(a),
        Command::Import(a) => run_import(a),
    }
}

/// Our log lines at `--log-level` (ROS's names), the libraries' at warn; `RUST_LOG` overrides.
fn init_logging(level: Option<&str>) -> Result<(), CliError> {
    let level = match level.unwrap_or("info").to_ascii_lowercase().as_str() {
        "debug" => "debug",
        "info" => "info",
        "warn" => "warn",
        "error" | "fatal" => "error",
        other => {
            return Err(CliError::Usage(format!(
                "--log-level {other}: use debug, info, warn, error or fatal"
            )));
        }
    };
    // RustDDS warns about every interface it may not use, and its UDP listener errors about
    // multicast groups it never joined on loopback-only runs.
    let filters = format!(
        "warn,rustdds=error,rustdds::network::udp_listener=off,\
         ros2_client::distributions=error,inertial_odometry={level}"
    );
    let _ = env_logger::Builder::new()
        .parse_filters(&filters)
        .parse_env("RUST_LOG")
        .try_init();
    Ok(())
}

pub fn run_node(args: &RunArgs, ros: &RosArgs) -> Result<(), CliError> {
    init_logging(ros.log_level.as_deref())?;
    let env = Environment::from_env().map_err(NodeError::from)?;
    let mut params = resolve_params(args.params.as_ref(), ros)?;
    params.inference = args.engine.inference()?;
    if let Some(m) = &args.method {
        params.method = m.parse()?;
    }
    let (stop, stopped) = smol::channel::bounded(1);
    let signals = AtomicUsize::new(0);
    // The first SIGINT/SIGTERM stops the node cleanly; a second one kills it.
    ctrlc::set_handler(move || {
        if signals.fetch_add(1, Ordering::Relaxed) > 0 {
            std::process::exit(130);
        }
        let _ = stop.try_send(());
    })
    .map_err(|e| CliError::Usage(format!("cannot install the signal handler: {e}")))?;
    node::run(&params, ros, env, stopped)?;
    Ok(())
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
        &args.validation,
        &args.out,
        &mut log,
    )?;
    println!("{line}");
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

pub fn run_train(args: &TrainArgs) -> Result<(), CliError> {
    let mut config = args.config.clone();
    if let Architecture::Res2netCbam(c) = &config.architecture {
        config.architecture = Architecture::Res2netCbam(c.clone().with_cbam(args.cbam));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // A second Ctrl-C while the checkpoint is written kills the process as usual.
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::Relaxed) {
            std::process::exit(130);
        }
        eprintln!("stopping after this batch (checkpointing)...");
    });
    let log_path = args.out.join("train.log");
    std::fs::create_dir_all(&args.out).map_err(|source| CliError::Io {
        path: args.out.clone(),
        source,
    })?;
    let mut log_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|source| CliError::Io {
            path: log_path.clone(),
            source,
        })?;
    let bar = ProgressBar::new(0);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:30} {pos}/{len} batches [{elapsed}<{eta}] {msg}")
    {
        bar.set_style(style);
    }
    let mut log = |line: &str| {
        // `println` prints nothing where stderr is no terminal (nohup, a log file).
        bar.suspend(|| eprintln!("{line}"));
        use std::io::Write;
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

pub fn run_simulate(args: &SimulateArgs) -> Result<(), CliError> {
    let walker = WalkerConfig::default();
    let config = SimConfig {
        seed: args.seed,
        duration: args.duration,
        imu_rate: args.rate,
        carry: args.carry.parse::<CarryMode>()?,
        walker: WalkerConfig {
            speed_min: args.speed_min.unwrap_or(walker.speed_min),
            speed_max: args.speed_max.unwrap_or(walker.speed_max),
            ..walker
        },
        ..SimConfig::default()
    };
    let (path, summary) = crate::sim::write_bag(&config, &args.out, args.overwrite)?;
    eprintln!(
        "wrote {}: {} IMU and {} ground-truth messages over {:.1} s, {:.1} m walked ({})",
        path.display(),
        summary.imu_messages,
        summary.ground_truth_messages,
        config.duration,
        summary.distance,
        config.carry
    );
    Ok(())
}

fn import_one(recording: &Recording, out: &Path, overwrite: bool) -> Result<(), CliError> {
    let path = import::write_bag(recording, out, overwrite)?;
    let span = match (recording.imu.first(), recording.imu.last()) {
        (Some(a), Some(b)) => (b.stamp_ns - a.stamp_ns) as f64 * 1e-9,
        _ => 0.0,
    };
    eprintln!(
        "wrote {}: {} IMU and {} ground-truth messages over {span:.1} s",
        path.display(),
        recording.imu.len(),
        recording.ground_truth.len()
    );
    Ok(())
}

/// Reads one ILC trace, says what was cut, and writes its bag under `args.out`.
fn import_trace(path: &Path, args: &ImportArgs) -> Result<(), CliError> {
    let trace = import::ilc::read(path)?;
    eprintln!("{}: {}", path.display(), trace.summary);
    import_one(
        &trace.recording,
        &args.out.join(&trace.name),
        args.overwrite,
    )
}

pub fn run_import(args: &ImportArgs) -> Result<(), CliError> {
    match args.dataset {
        Dataset::Ronin => import_one(&import::ronin::read(&args.dir)?, &args.out, args.overwrite),
        Dataset::Oxiod => {
            for (n, imu, vi) in import::oxiod::sequences(&args.dir)? {
                let recording = import::oxiod::read(&imu, &vi)?;
                import_one(
                    &recording,
                    &args.out.join(format!("seq{n}")),
                    args.overwrite,
                )?;
            }
            Ok(())
        }
        Dataset::Ilc => {
            let traces = import::ilc::traces(&args.dir)?;
            if let [one] = traces.as_slice() {
                return import_trace(one, args);
            }
            // A folder goes on past a trace it cannot import: a third of the competition's
            // traces are too short for a bag.
            let failed = traces
                .iter()
                .filter(|t| {
                    import_trace(t, args)
                        .inspect_err(|e| eprintln!("skipped: {e}"))
                        .is_err()
                })
                .count();
            if failed > 0 {
                return Err(CliError::TracesNotImported {
                    failed,
                    total: traces.len(),
                });
            }
            Ok(())
        }
    }
}
