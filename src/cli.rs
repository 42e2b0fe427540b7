//! The command line: `replay` one bag, `eval` a directory of bags.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::bag::{Bag, BagError};
use crate::eval::{EvalConfig, EvalError, evaluate, tum};
use crate::params::{DEFAULT_NODE_NAME, Params, ParamsError};
use crate::replay::{OutputOptions, ReplayResult, Topics, replay};
use crate::report::{self, Row};
use crate::velocity::{Method, UnknownMethod};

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
    /// Replay one bag through the pipeline: write /odom and /path to a new bag, score against
    /// ground truth when the bag has it.
    Replay(ReplayArgs),
    /// Evaluate every bag under a directory, for one or more methods.
    Eval(EvalArgs),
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
    /// Write the table as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write aligned TUM trajectories (`BAG.METHOD.tum`, `BAG.gt.tum`) into this directory.
    #[arg(long)]
    pub tum: Option<PathBuf>,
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
    /// Comma-separated velocity sources, e.g. zero,pdr.
    #[arg(long, default_value = "zero,pdr")]
    pub method: String,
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
    Method(#[from] UnknownMethod),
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
    /// The run produced results, but a bag could not be read to its end.
    #[error("{0} bag(s) could not be read to the end (see above)")]
    Incomplete(usize),
}

fn params(common: &Common) -> Result<Params, CliError> {
    match &common.params {
        Some(p) => Ok(Params::load(p, DEFAULT_NODE_NAME)?),
        None => Ok(Params::default()),
    }
}

fn eval_config(common: &Common) -> Result<EvalConfig, CliError> {
    if !(common.rte_horizon.is_finite() && common.rte_horizon > 0.0) {
        return Err(CliError::Usage("--rte-horizon must be > 0".into()));
    }
    Ok(EvalConfig {
        rte_short_horizon: common.rte_horizon,
        ..EvalConfig::default()
    })
}

fn topics(common: &Common) -> Topics {
    Topics {
        imu: common.imu_topic.clone(),
        ground_truth: common.gt_topic.clone(),
    }
}

fn parse_methods(list: &str) -> Result<Vec<Method>, CliError> {
    let mut out: Vec<Method> = Vec::new();
    for name in list.split(',').filter(|s| !s.trim().is_empty()) {
        let m: Method = name.parse()?;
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
    let io = |source| CliError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    std::fs::write(path, text).map_err(io)
}

/// Scores a replay's runs; writes TUM files when asked.
fn score(
    result: &ReplayResult,
    config: &EvalConfig,
    tum_dir: Option<&Path>,
) -> Result<Vec<Row>, CliError> {
    let Some(gt) = &result.ground_truth else {
        return Ok(Vec::new());
    };
    let mut rows = Vec::new();
    for (method, estimates) in &result.runs {
        let e = evaluate(estimates, gt, config).map_err(|source| CliError::Eval {
            bag: result.bag.clone(),
            source,
        })?;
        if let Some(dir) = tum_dir {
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
            metrics: e.metrics,
        });
    }
    Ok(rows)
}

fn summary_line(r: &ReplayResult) -> String {
    let c = r.counters;
    format!(
        "{}: {} IMU messages over {:.1} s; dropped {} (non-finite {}, no orientation {}, \
         out of order {}), gaps {}",
        r.bag,
        r.imu_messages,
        r.imu_duration,
        c.dropped(),
        c.non_finite,
        c.no_orientation,
        c.out_of_order,
        c.gaps
    )
}

fn spinner(message: String) -> ProgressBar {
    let bar = ProgressBar::new_spinner().with_message(message);
    if let Ok(style) = ProgressStyle::with_template("{spinner} {msg} {pos} messages [{elapsed}]") {
        bar.set_style(style);
    }
    bar
}

fn emit(rows: &[Row], config: &EvalConfig, common: &Common) -> Result<(), CliError> {
    print!("{}", report::text(rows, config));
    if let Some(path) = &common.json {
        let text = serde_json::to_string_pretty(&report::json(rows, config))
            .unwrap_or_else(|_| "{}".into());
        write_file(path, &text)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

pub fn run_replay(args: &ReplayArgs) -> Result<(), CliError> {
    let params = params(&args.common)?;
    let method: Method = match &args.method {
        Some(m) => m.parse()?,
        None => params.method().map_err(CliError::Usage)?,
    };
    let config = eval_config(&args.common)?;
    let bag = Bag::open(&args.bag)?;
    let output = args
        .out
        .as_ref()
        .map(|p| OutputOptions::new(p, args.overwrite));
    let bar = spinner(bag.name());
    let result = replay(
        &bag,
        &topics(&args.common),
        &[method],
        &params,
        output.as_ref(),
        &mut |n| bar.set_position(n),
    )?;
    bar.finish_and_clear();
    eprintln!("{}", summary_line(&result));
    if let Some(path) = &result.output {
        eprintln!("wrote {}", path.display());
    }
    if result.ground_truth.is_none() {
        eprintln!(
            "{}: no ground truth on {}: not scored",
            result.bag, args.common.gt_topic
        );
    }
    let rows = score(&result, &config, args.common.tum.as_deref())?;
    if !rows.is_empty() {
        emit(&rows, &config, &args.common)?;
    }
    // What was read is scored and written above; the damage is the one error reported.
    result.stopped.map_or(Ok(()), |e| Err(e.into()))
}

/// Bags under `dir`: rosbag2 directories (with metadata.yaml) and loose .mcap files.
fn find_bags(dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    if !dir.exists() {
        return Err(BagError::NotFound(dir.to_path_buf()).into());
    }
    if dir.is_file() || dir.join("metadata.yaml").is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|source| CliError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for p in paths {
        if p.is_dir() {
            out.extend(find_bags(&p)?);
        } else if p.extension().is_some_and(|e| e == "mcap") {
            out.push(p);
        }
    }
    Ok(out)
}

pub fn run_eval(args: &EvalArgs) -> Result<(), CliError> {
    let params = params(&args.common)?;
    let methods = parse_methods(&args.method)?;
    let config = eval_config(&args.common)?;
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
    // Bags are independent: one worker per core, results kept in bag order.
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<ReplayResult, BagError>>>> =
        Mutex::new((0..bags.len()).map(|_| None).collect());
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    std::thread::scope(|s| {
        for _ in 0..workers.min(bags.len()) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(path) = bags.get(i) else { break };
                    let r = Bag::open(path).and_then(|bag| {
                        replay(&bag, &topics, &methods, &params, None, &mut |_| {})
                    });
                    bar.inc(1);
                    if let Ok(mut all) = results.lock() {
                        all[i] = Some(r);
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    let results = results.into_inner().unwrap_or_default();
    let mut rows = Vec::new();
    let mut incomplete = 0;
    for r in results.into_iter().flatten() {
        let r = r?;
        eprintln!("{}", summary_line(&r));
        if let Some(e) = &r.stopped {
            eprintln!("error: {e}");
            incomplete += 1;
        }
        if r.ground_truth.is_none() {
            return Err(CliError::Usage(format!(
                "{}: no ground truth on {}",
                r.bag, topics.ground_truth
            )));
        }
        rows.extend(score(&r, &config, args.common.tum.as_deref())?);
    }
    emit(&rows, &config, &args.common)?;
    if incomplete > 0 {
        return Err(CliError::Incomplete(incomplete));
    }
    Ok(())
}

pub fn run(cli: &Cli) -> Result<(), CliError> {
    match &cli.command {
        Command::Replay(a) => run_replay(a),
        Command::Eval(a) => run_eval(a),
    }
}
