//! `replay` and `eval`: bags through the pipeline, scored against their ground truth.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use clap::Args;
use indicatif::ProgressBar;
use rayon::prelude::*;

use super::{
    CliError, Engine, continue_unless, create_dir, on_interrupt, resolve_params, styled, write_file,
};
use crate::bag::{Bag, Topics, find_bags};
use crate::eval::{EvalConfig, GroundTruthKind, Score, tum};
use crate::nets::weights::{Architecture, load_info};
use crate::params::Params;
use crate::perturb::Perturbation;
use crate::plot;
use crate::replay::{OutputOptions, ReplayResult, Scoring, replay};
use crate::report::{self, MethodPairs, Row, Variant};
use crate::ros_args::RosArgs;
use crate::sources::WeightsPaths;
use crate::velocity::{Method, MethodSpec};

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
    /// Velocity source: zero, pdr or a network, as `eval --method` names them, NETWORK@WEIGHTS
    /// included (default: the parameter file's `method`).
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
    /// The robustness check: also replay every bag under each of these comma-separated
    /// perturbations of its IMU, e.g. bounce=0.5,gyro-bias=1, and print each method's error and
    /// distance ratio under each beside the figures as recorded. NAME=VALUE, with NAME one of
    /// bounce (the dynamic acceleration scaled), accel-gain, accel-bias (m/s^2), gyro-bias
    /// (deg/s), accel-noise (m/s^2), gyro-noise (deg/s), lowpass (Hz), rate (Hz), jitter (ms)
    /// or tilt (deg); docs/evaluation.md.
    #[arg(long, value_delimiter = ',')]
    pub perturb: Vec<Perturbation>,
    #[command(flatten)]
    pub common: Common,
}

/// Replay and eval batch windows (`--batch`); the node keeps `pipeline.batch`.
fn params(common: &Common, ros: &RosArgs) -> Result<Params, CliError> {
    let mut params = resolve_params(common.params.as_ref(), ros)?;
    if common.batch == 0 {
        return Err(CliError::Usage("--batch must be at least 1".into()));
    }
    params.pipeline.batch = common.batch;
    common.engine.apply(&mut params.inference)?;
    Ok(params)
}

/// Frames are kept only for the TUM files and plots that need them (and, with them, the drift
/// pairs `eval --velocity-error` fits).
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

/// A replay's scores as rows; writes TUM files and the trajectory plot when asked.
/// The drift pairs kept go into `pairs`, by method.
fn score(
    result: ReplayResult,
    common: &Common,
    pairs: &mut BTreeMap<String, MethodPairs>,
) -> Result<Vec<Row>, CliError> {
    let mut rows = Vec::new();
    let mut runs = Vec::new();
    let bag = bag_label(&result);
    for run in result.runs {
        let Some(evaluation) = run.evaluation else {
            continue;
        };
        let method = report::perturbed(&run.method.to_string(), result.perturbation.as_ref());
        let e = evaluation.map_err(|source| CliError::Eval {
            bag: result.bag.clone(),
            source,
        })?;
        if let Some(dir) = &common.tum {
            // Named with format!, not with_extension: a perturbed bag's label has a dot; a
            // METHOD@FILE label's slashes would make folders.
            write_file(
                &dir.join(format!("{bag}.{}.tum", method.replace('/', "_"))),
                &tum(&e.frames, false),
            )?;
            write_file(&dir.join(format!("{bag}.gt.tum")), &tum(&e.frames, true))?;
        }
        let kept = pairs.entry(method.clone()).or_default();
        match e.score {
            Score::Dense(_) => kept.dense.extend(e.pairs),
            Score::Waypoints(_) => kept.waypoints.extend(e.pairs),
        }
        kept.windows.extend(e.windows);
        rows.push(Row {
            bag: result.bag.clone(),
            method: method.clone(),
            metrics: e.score,
        });
        runs.push(plot::Run {
            method,
            frames: e.frames,
        });
    }
    if let Some(dir) = &common.plot
        && !runs.is_empty()
    {
        let path = dir.join(format!("{bag}.trajectory.svg"));
        create_dir(dir)?;
        plot::trajectories(&bag, &runs, &path)?;
    }
    Ok(rows)
}

/// The bag's name, and the perturbation its IMU went through.
fn bag_label(r: &ReplayResult) -> String {
    report::perturbed(&r.bag, r.perturbation.as_ref())
}

fn summary_line(r: &ReplayResult) -> String {
    let c = r.counters;
    format!(
        "{}: {} IMU messages over {:.1} s; dropped {} (non-finite {}, no orientation {}, \
         out of order {}), gaps {}, clock jumps back {}, accelerometer saturated {}, oriented by \
         the AHRS {}",
        bag_label(r),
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

/// The tables on stdout, and the box plots when asked.
fn emit(
    rows: &[Row],
    config: &EvalConfig,
    common: &Common,
    variants: &[Variant],
) -> Result<(), CliError> {
    print!("{}", report::text(rows, config, variants));
    if let Some(dir) = &common.plot {
        create_dir(dir)?;
        plot::box_plots(rows, &dir.join("boxplots.svg"))?;
        plot::calibration(rows, &dir.join("calibration.svg"))?;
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
    let bar = styled(
        ProgressBar::new_spinner().with_message(bag.name()),
        "{spinner} {msg} {pos} messages [{elapsed}]",
    );
    let interrupt = interrupt_flag();
    let mut result = replay(
        &bag,
        &topics(&args.common),
        setup,
        &scoring,
        output.as_ref(),
        &mut |n| {
            bar.set_position(n);
            continue_unless(&interrupt)
        },
    )?;
    bar.finish_and_clear();
    log_replay(&result, &args.common.gt_topic);
    let (interrupted, stopped) = (result.interrupted, result.stopped.take());
    let rows = score(result, &args.common, &mut BTreeMap::new())?;
    if !rows.is_empty() {
        emit(&rows, &scoring.config, &args.common, &[])?;
        if let Some(path) = &args.common.json {
            write_json(&rows, &scoring.config, &[], path)?;
        }
    }
    if interrupted {
        return Err(CliError::Interrupted);
    }
    // What was read is scored and written above; the damage is the one error reported.
    stopped.map_or(Ok(()), |e| Err(e.into()))
}

/// What a replay read and wrote, and whether it can be scored.
fn log_replay(result: &ReplayResult, gt_topic: &str) {
    eprintln!("{}", summary_line(result));
    if let Some(path) = &result.output {
        eprintln!("wrote {}", path.display());
    }
    if result.ground_truth_poses == 0 {
        eprintln!("{}: no ground truth on {gt_topic}: not scored", result.bag);
    }
}

/// Set by the first SIGINT/SIGTERM of a replay or eval, which then stop reading and finish what
/// they read (output bags finalised).
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    // A command runs once a process: the handler cannot be taken already.
    let _ = on_interrupt(move || set.store(true, Ordering::Relaxed));
    flag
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
    let mut scoring = scoring(&args.common)?;
    scoring.keep_frames |= args.velocity_error.is_some();
    let bags = find_bags(&args.dir)?;
    if bags.is_empty() {
        return Err(CliError::NoBags(args.dir.clone()));
    }
    let topics = topics(&args.common);
    let interrupt = interrupt_flag();
    let jobs: Vec<(&PathBuf, Option<Perturbation>)> = bags
        .iter()
        .flat_map(|b| {
            std::iter::once(None)
                .chain(args.perturb.iter().copied().map(Some))
                .map(move |p| (b, p))
        })
        .collect();
    let results = replay_all(&jobs, &params, &methods, &topics, &scoring, &interrupt);
    let Replayed {
        rows,
        incomplete,
        pairs,
    } = scored_rows(results, &topics, &args.common)?;
    // The tables, plots and velocity errors are of the bags as recorded; the perturbed runs
    // have their own table, and the JSON has every row.
    let recorded: Vec<Row> = rows
        .iter()
        .filter(|r| !report::under_perturbation(&r.method, &args.perturb))
        .cloned()
        .collect();
    emit(&recorded, &scoring.config, &args.common, &variants)?;
    if !args.perturb.is_empty() {
        print!("{}", report::robustness(&rows, &args.perturb));
    }
    if let Some(path) = &args.common.json {
        write_json(&rows, &scoring.config, &variants, path)?;
    }
    if let Some(path) = &args.velocity_error {
        write_velocity_errors(&recorded, &pairs, path)?;
    }
    if interrupt.load(Ordering::Relaxed) {
        return Err(CliError::Interrupted);
    }
    if incomplete > 0 {
        return Err(CliError::Incomplete(incomplete));
    }
    Ok(())
}

/// Every bag through every method, once as recorded and once under each perturbation asked
/// for, in bag order; `None` for a replay an interrupt left out.
fn replay_all(
    jobs: &[(&PathBuf, Option<Perturbation>)],
    params: &Params,
    methods: &[MethodSpec],
    topics: &Topics,
    scoring: &Scoring,
    interrupt: &AtomicBool,
) -> Vec<Option<Result<ReplayResult, CliError>>> {
    let bar = styled(
        ProgressBar::new(jobs.len() as u64),
        "{bar:30} {pos}/{len} bags [{elapsed}<{eta}] {msg}",
    );
    let finished = AtomicUsize::new(0);
    // Bags are independent: rayon spreads them over the cores, results kept in bag order.
    let results = jobs
        .par_iter()
        .map(|&(path, perturbation)| {
            if interrupt.load(Ordering::Relaxed) {
                return None;
            }
            let r = (|| -> Result<ReplayResult, CliError> {
                let bag = Bag::open(path)?;
                let mut setup = params.setup(methods)?;
                setup.perturbation = perturbation;
                Ok(replay(&bag, topics, setup, scoring, None, &mut |_| {
                    continue_unless(interrupt)
                })?)
            })();
            if bar.is_hidden() {
                // No terminal to draw the bar on: a line a bag, so a log shows the progress.
                let done = finished.fetch_add(1, Ordering::Relaxed) + 1;
                let label = report::perturbed(&path.display().to_string(), perturbation.as_ref());
                eprintln!("{done}/{} bags: {label}", jobs.len());
            } else {
                bar.inc(1);
            }
            Some(r)
        })
        .collect();
    bar.finish_and_clear();
    results
}

/// The replays' rows, each bag's summary logged, and how many bags could not be read to the
/// end. A bag without ground truth is an error: eval scores, it does not only replay.
/// The replays' rows, how many stopped early, and the drift pairs kept, by method.
struct Replayed {
    rows: Vec<Row>,
    incomplete: usize,
    pairs: BTreeMap<String, MethodPairs>,
}

fn scored_rows(
    results: Vec<Option<Result<ReplayResult, CliError>>>,
    topics: &Topics,
    common: &Common,
) -> Result<Replayed, CliError> {
    let mut rows = Vec::new();
    let mut incomplete = 0;
    let mut pairs = BTreeMap::new();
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
        rows.extend(score(r, common, &mut pairs)?);
    }
    Ok(Replayed {
        rows,
        incomplete,
        pairs,
    })
}

/// `--json`: every row and each method's summary.
fn write_json(
    rows: &[Row],
    config: &EvalConfig,
    variants: &[Variant],
    path: &std::path::Path,
) -> Result<(), CliError> {
    let text = serde_json::to_string_pretty(&report::json(rows, config, variants))
        .unwrap_or_else(|_| "{}".into());
    write_file(path, &text)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// `--velocity-error`: each method's measured error, with the command that measured it.
fn write_velocity_errors(
    rows: &[Row],
    pairs: &BTreeMap<String, MethodPairs>,
    path: &std::path::Path,
) -> Result<(), CliError> {
    let command = std::env::args().skip(1).collect::<Vec<_>>().join(" ");
    let value = report::velocity_errors(rows, pairs, &format!("inertial_odometry {command}"));
    let text = serde_json::to_string_pretty(&value).unwrap_or_else(|_| "{}".into());
    write_file(path, &format!("{text}\n"))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}
