//! `simulate` and `import`: recordings made or converted into bags.

use std::path::{Path, PathBuf};

use clap::Args;

use super::CliError;
use crate::import::{self, Recording};
use crate::sim::SimConfig;
use crate::sim::carry::CarryMode;
use crate::sim::walker::WalkerConfig;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Dataset {
    /// A RoNIN sequence folder (data.hdf5 + info.json): one bag.
    Ronin,
    /// An OxIOD data folder (syn/imuN.csv + syn/viN.csv): one bag per N, OUT/seqN.
    Oxiod,
    /// An Indoor Location Competition 2.0 (or Kaggle Indoor Location & Navigation) trace, or a
    /// folder of them (*.txt): one bag per trace, OUT/<site>_<floor>_<trace id>.
    Ilc,
    /// A Sensor Logger recording (iOS or Android): the export's folder of CSV files, unzipped.
    /// One bag, IMU only.
    SensorLogger,
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    pub dataset: Dataset,
    /// The dataset folder (ilc: a trace file or a folder of traces; sensor-logger: the unzipped
    /// export).
    pub dir: PathBuf,
    /// Output bag (RoNIN, Sensor Logger) or directory of bags (OxIOD, ILC).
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
        Dataset::SensorLogger => {
            let imported = import::sensor_logger::read(&args.dir)?;
            eprintln!(
                "{}: {} recording; {} gyroscope samples left out (outside the other sensors' \
                 span or in their gaps over 0.2 s), {} rows with a repeated stamp dropped",
                args.dir.display(),
                imported.platform,
                imported.left_out,
                imported.repeated
            );
            import_one(&imported.recording, &args.out, args.overwrite)
        }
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
