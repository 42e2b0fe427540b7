//! What each fuzz target does with one input, shared by the libFuzzer targets
//! (`fuzz_targets/`) and the fast tier, which reruns every kept crash input
//! (`tests/fuzz-regressions/TARGET/`, in `tests/offline/fuzz.rs`). The parsers under test read
//! files, so an input is written into a scratch folder on tmpfs first, split into files by
//! [`parts`]. Nothing here may panic, whatever the input.

use std::path::{Path, PathBuf};

use clap::Parser;
use inertial_odometry::cli::Cli;
use inertial_odometry::import::{ilc, oxiod, ronin, sensor_logger};
use inertial_odometry::params::{DEFAULT_NODE_NAME, Params};
use inertial_odometry::ros_args::RosArgs;
use inertial_odometry_core::bag::{Bag, Samples, Topics};
use inertial_odometry_core::imu::ImuSample;
use inertial_odometry_core::msgs::{Imu, RosMessage};

/// A target: one input in, nothing out; it must never panic.
pub type Target = fn(&[u8]);

/// Every target, by the name of its `fuzz_targets/` file.
pub const TARGETS: [(&str, Target); 9] = [
    ("cdr_imu", cdr_imu),
    ("ros_args", ros_args),
    ("params_yaml", params_yaml),
    ("mcap", mcap),
    ("rosbag2", rosbag2),
    ("import_ilc", import_ilc),
    ("import_oxiod", import_oxiod),
    ("import_ronin", import_ronin),
    ("import_sensor_logger", import_sensor_logger),
];

/// The node's input: a DDS payload decoded as sensor_msgs/Imu, then turned into a sample.
pub fn cdr_imu(data: &[u8]) {
    if let Ok(m) = Imu::from_cdr(data) {
        let _ = ImuSample::from(&m);
    }
}

/// The command line a launch file hands the node, arguments separated by NUL: `--ros-args`
/// split off, the `-p` overrides resolved into parameters, remaps looked up, the rest parsed
/// by clap.
pub fn ros_args(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let args: Vec<String> = text.split('\0').map(String::from).collect();
    let Ok((own, ros)) = RosArgs::split(&args) else {
        return;
    };
    let node = ros.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME);
    let _ = Params::resolve(&[], &ros.params, node);
    for name in ["odom", "imu/data", "path"] {
        let _ = ros.remap(node, name);
    }
    let _ = Cli::try_parse_from(std::iter::once("inertial_odometry".to_string()).chain(own));
}

/// A ROS 2 parameter file (`--params-file`), read for the node.
pub fn params_yaml(data: &[u8]) {
    let path = scratch().join("params.yaml");
    std::fs::write(&path, data).expect("scratch file");
    let _ = Params::load(&path, DEFAULT_NODE_NAME);
}

/// A bare `.mcap` file.
pub fn mcap(data: &[u8]) {
    let path = scratch().join("bag.mcap");
    std::fs::write(&path, data).expect("scratch file");
    read_bag(&path);
}

/// A rosbag2 folder: `metadata.yaml`, then the MCAP file it names.
pub fn rosbag2(data: &[u8]) {
    let dir = scratch();
    write_files(&dir, &["metadata.yaml", "bag_0.mcap"], &parts(data, 2));
    read_bag(&dir);
}

/// An ILC (Indoor Location Competition) trace text file.
pub fn import_ilc(data: &[u8]) {
    let path = scratch().join("trace.txt");
    std::fs::write(&path, data).expect("scratch file");
    let _ = ilc::read(&path);
}

/// An OxIOD sequence: `imuN.csv`, then its `viN.csv` ground truth.
pub fn import_oxiod(data: &[u8]) {
    let dir = scratch();
    write_files(&dir, &["imu1.csv", "vi1.csv"], &parts(data, 2));
    let _ = oxiod::read(&dir.join("imu1.csv"), &dir.join("vi1.csv"));
}

/// A RoNIN sequence folder: `data.hdf5`, then `info.json`.
pub fn import_ronin(data: &[u8]) {
    let dir = scratch();
    write_files(&dir, &["data.hdf5", "info.json"], &parts(data, 2));
    let _ = ronin::read(&dir);
}

/// A Sensor Logger export folder (Android layout).
pub fn import_sensor_logger(data: &[u8]) {
    const FILES: [&str; 4] = [
        "Gyroscope.csv",
        "TotalAcceleration.csv",
        "Orientation.csv",
        "Metadata.csv",
    ];
    let dir = scratch();
    write_files(&dir, &FILES, &parts(data, FILES.len()));
    let _ = sensor_logger::read(&dir);
}

/// Opens the bag and streams every IMU and ground-truth sample, as replay does.
fn read_bag(path: &Path) {
    let Ok(bag) = Bag::open(path) else {
        return;
    };
    let topics = Topics::default();
    let Ok(samples) = Samples::new(&bag, &topics) else {
        return;
    };
    for s in samples {
        if s.is_err() {
            return;
        }
    }
}

/// This process's scratch folder, emptied for each input.
fn scratch() -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("io-fuzz-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// `data` cut into `n` parts: each but the last is prefixed by its length (u32, little-endian;
/// clamped to what is left), the last takes the rest. Binary files (HDF5, MCAP) hold any byte,
/// so no separator would do.
pub fn parts(data: &[u8], n: usize) -> Vec<&[u8]> {
    let mut out = Vec::with_capacity(n);
    let mut rest = data;
    while out.len() + 1 < n && rest.len() >= 4 {
        let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let len = len.min(rest.len() - 4);
        out.push(&rest[4..4 + len]);
        rest = &rest[4 + len..];
    }
    out.push(rest);
    out
}

/// Writes `parts` to `names` in `dir` (fewer parts leave the later files out).
fn write_files(dir: &Path, names: &[&str], parts: &[&[u8]]) {
    for (name, bytes) in names.iter().zip(parts) {
        std::fs::write(dir.join(name), bytes).expect("scratch file");
    }
}
