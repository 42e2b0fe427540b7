//! Replay end to end, as a user runs it: the binary of this profile over a shared val bag, per
//! method, whole process (start-up, weights, reading, resampling, networks, writing the output
//! bag): windows/s, real-time factor (IMU time / wall time) and peak RSS. Then peak RSS over
//! 2-minute and 1-hour bags (shared bags concatenated, stamps shifted to follow on), with and
//! without ground truth, to show what grows with the bag and what does not.
//!
//! `cargo bench --bench replay [-- --quick] [-- METHOD ...]` (`--quick` skips the 1-hour bag).
//! Use the release profile for the figures docs/performance.md reports.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use inertial_odometry::bag::{Bag, BagWriter};
use inertial_odometry::msgs::{Imu, PoseStamped, RosMessage, Time};

const DATA: &str = "../shared/data/tyrex";
const BAG: &str = "../shared/data/tyrex/val/Jakob_Nexus5_Dist_Texting";

struct Run {
    wall_s: f64,
    peak_rss_kib: i64,
    odometry: u64,
}

/// Runs `replay` as a child process; peak RSS from `wait4`, which reports that child alone.
fn replay(bag: &Path, method: &str, out: &Path) -> Run {
    let _ = std::fs::remove_dir_all(out);
    let start = Instant::now();
    #[expect(
        clippy::zombie_processes,
        reason = "reaped by wait4 below, for its rusage"
    )]
    let child = Command::new(env!("CARGO_BIN_EXE_inertial_odometry"))
        .args(["replay", bag.to_str().unwrap(), "--method", method, "--out"])
        .arg(out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start replay");
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value for wait4 to overwrite.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waits for our own child, whose pid we own; `status` and `usage` outlive the call.
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    let wall_s = start.elapsed().as_secs_f64();
    assert!(
        pid > 0 && libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "replay of {} failed",
        bag.display()
    );
    let odometry = Bag::open(out)
        .expect("open the output bag")
        .topics()
        .and_then(|t| t.iter().find(|t| t.name == "/odom"))
        .and_then(|t| t.count)
        .expect("/odom counted");
    Run {
        wall_s,
        peak_rss_kib: usage.ru_maxrss,
        odometry,
    }
}

/// First to last `/imu` log time, s.
fn imu_seconds(bag: &Path) -> f64 {
    let bag = Bag::open(bag).expect("open bag");
    let stamps: Vec<u64> = bag
        .messages()
        .map(|m| m.expect("read bag"))
        .filter(|m| m.topic() == "/imu")
        .map(|m| m.log_time_ns)
        .collect();
    (stamps[stamps.len() - 1] - stamps[0]) as f64 * 1e-9
}

fn shifted(stamp: Time, by_ns: i64) -> Time {
    Time::from_nanos(stamp.to_nanos() + by_ns)
}

/// Every shared bag's `/imu` (and `/ground_truth/pose` with `ground_truth`), one after the other
/// with a 1 s hole between them (a gap restart), until `seconds` are written.
fn long_bag(out: &Path, seconds: f64, ground_truth: bool) {
    let mut bags: Vec<PathBuf> = ["train", "val"]
        .iter()
        .flat_map(|split| std::fs::read_dir(Path::new(DATA).join(split)).expect("shared data"))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.join("metadata.yaml").is_file())
        .collect();
    bags.sort();
    let _ = std::fs::remove_dir_all(out);
    let mut w = BagWriter::create(out, true).expect("create the long bag");
    let imu = w.add_topic("/imu", Imu::TYPE_NAME).unwrap();
    let gt = w
        .add_topic("/ground_truth/pose", PoseStamped::TYPE_NAME)
        .unwrap();
    // Last stamp written, ns; the shared bags' log times equal their header stamps.
    let (mut end, mut covered) = (0i64, 0.0);
    for path in bags.iter().cycle() {
        if covered >= seconds {
            break;
        }
        let bag = Bag::open(path).expect("open a shared bag");
        let mut shift = None;
        for m in bag.messages() {
            let m = m.expect("read a shared bag");
            let t = m.log_time_ns as i64;
            let by = *shift.get_or_insert(end + 1_000_000_000 - t);
            let (id, cdr) = match m.topic() {
                "/imu" => {
                    let mut msg = Imu::from_cdr(&m.data).expect("decode Imu");
                    msg.header.stamp = shifted(msg.header.stamp, by);
                    (imu, msg.to_cdr())
                }
                "/ground_truth/pose" if ground_truth => {
                    let mut msg = PoseStamped::from_cdr(&m.data).expect("decode PoseStamped");
                    msg.header.stamp = shifted(msg.header.stamp, by);
                    (gt, msg.to_cdr())
                }
                _ => continue,
            };
            w.write_raw(id, (t + by) as u64, &cdr).unwrap();
            end = end.max(t + by);
        }
        covered = (end - 1_000_000_000) as f64 * 1e-9;
    }
    w.finish().expect("finish the long bag");
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let quick = args.iter().any(|a| a == "--quick");
    let mut methods: Vec<&str> = args
        .iter()
        .filter(|a| !a.starts_with("--"))
        .map(String::as_str)
        .collect();
    if methods.is_empty() {
        methods = vec!["pdr", "ronin-resnet", "res2net-cbam"];
    }
    let work = Path::new(env!("CARGO_TARGET_TMPDIR")).join("replay-bench");
    std::fs::create_dir_all(&work).unwrap();
    let bag = Path::new(BAG);
    let seconds = imu_seconds(bag);
    println!(
        "replay of {} ({seconds:.1} s of IMU), whole process:",
        bag.display()
    );
    println!("| method | wall | windows/s | real-time factor | peak RSS |");
    println!("| --- | --- | --- | --- | --- |");
    for method in &methods {
        let r = replay(bag, method, &work.join("out"));
        println!(
            "| {method} | {:.2} s | {:.0} | {:.1}x | {:.1} MiB |",
            r.wall_s,
            r.odometry as f64 / r.wall_s,
            seconds / r.wall_s,
            r.peak_rss_kib as f64 / 1024.0
        );
    }
    if quick {
        return;
    }
    // Scored bags add the streaming scorer; the IMU-only bags show the pipeline and the output
    // bag alone.
    println!("peak RSS against bag length (ronin-resnet, the default method):");
    println!("| bag | ground truth (scored) | IMU time | wall | peak RSS |");
    println!("| --- | --- | --- | --- | --- |");
    for ground_truth in [true, false] {
        for (name, seconds) in [("2 minutes", 120.0), ("1 hour", 3600.0)] {
            let path = work.join(format!("{name}-{ground_truth}").replace(' ', "-"));
            long_bag(&path, seconds, ground_truth);
            let r = replay(&path, "ronin-resnet", &work.join("out"));
            println!(
                "| {name} of shared bags | {} | {:.0} s | {:.1} s | {:.1} MiB |",
                if ground_truth { "yes" } else { "no" },
                imu_seconds(&path),
                r.wall_s,
                r.peak_rss_kib as f64 / 1024.0
            );
        }
    }
}
