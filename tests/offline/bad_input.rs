//! Bad input on the command line: one clear error line and a non-zero exit, never a panic, and
//! whatever could be read is kept.

use crate::common;

use std::path::Path;
use std::process::Output;

use inertial_odometry::bag::{Bag, BagWriter};
use inertial_odometry::msgs::{PoseStamped, RosMessage};
use inertial_odometry::velocity::Method;

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exactly one line starting `error:`, no panic, exit code 1.
fn assert_clean_failure(o: &Output, expect: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{err}");
    assert!(errors[0].contains(expect), "{err}");
}

/// The simulated demo walk: two minutes at 200 Hz, as long as a Tyrex bag.
const DEMO: &str = "bags/demo";

#[test]
fn truncated_mcap_replays_what_it_can_then_fails_saying_where() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(Path::new(DEMO).join("demo.mcap")).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 60 / 100]).unwrap();
    let out_bag = dir.path().join("out");
    let o = common::run(&[
        "replay",
        cut.to_str().unwrap(),
        "--out",
        out_bag.to_str().unwrap(),
    ]);
    assert_clean_failure(&o, "ended in the middle of a record");
    let err = stderr(&o);
    assert!(err.contains("unreadable MCAP after"), "{err}");
    // The part before the damage is scored and written to a valid bag.
    assert!(String::from_utf8_lossy(&o.stdout).contains("summary over 1 bags"));
    let odom = common::topic_count(&out_bag, "/odom").unwrap();
    let written = Bag::open(&out_bag).unwrap();
    // 60 % of the bytes holds about 60 % of two minutes: well over 1000 outputs at 20 Hz.
    assert!((1000..2370).contains(&odom), "{odom}");
    assert_eq!(written.messages().filter(|m| m.is_err()).count(), 0);
}

#[test]
fn empty_directory_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    for cmd in ["replay", "eval"] {
        let o = common::run(&[cmd, dir.path().to_str().unwrap()]);
        assert_clean_failure(&o, "no");
    }
    let o = common::run(&["replay", dir.path().to_str().unwrap()]);
    assert_clean_failure(&o, "no .mcap file");
}

#[test]
fn missing_path_is_a_clear_error() {
    let o = common::run(&["replay", "/nonexistent/bag"]);
    assert_clean_failure(&o, "no such file or directory");
}

/// A bag with ground truth only, written as a bare .mcap.
fn bag_without_imu(path: &Path) {
    let mut w = BagWriter::create(path, false).unwrap();
    let id = w
        .add_topic("/ground_truth/pose", PoseStamped::TYPE_NAME)
        .unwrap();
    for i in 0..10u64 {
        w.write(id, i * 1_000_000, &PoseStamped::default()).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn bag_without_imu_names_the_topics_it_has() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("gt_only.mcap");
    bag_without_imu(&bag);
    let o = common::run(&["replay", bag.to_str().unwrap()]);
    assert_clean_failure(
        &o,
        "no topic /imu; the bag has /ground_truth/pose (geometry_msgs/msg/PoseStamped) x10",
    );
}

#[test]
fn wrong_topic_type_names_what_was_found() {
    let o = common::run(&["replay", DEMO, "--imu-topic", "/ground_truth/pose"]);
    assert_clean_failure(
        &o,
        "is geometry_msgs/msg/PoseStamped, expected sensor_msgs/msg/Imu",
    );
    let o = common::run(&["replay", DEMO, "--gt-topic", "/imu"]);
    assert_clean_failure(
        &o,
        "expected geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry",
    );
}

#[test]
fn existing_output_is_not_overwritten_unless_asked() {
    let dir = tempfile::tempdir().unwrap();
    let out_bag = dir.path().join("out");
    std::fs::create_dir(&out_bag).unwrap();
    std::fs::write(out_bag.join("keep"), "data").unwrap();
    let bag = DEMO.to_string();
    let o = common::run(&["replay", &bag, "--out", out_bag.to_str().unwrap()]);
    assert_clean_failure(&o, "already exists");
    assert!(out_bag.join("keep").exists());
    let o = common::run(&[
        "replay",
        &bag,
        "--out",
        out_bag.to_str().unwrap(),
        "--overwrite",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!out_bag.join("keep").exists());
    assert!(Bag::open(&out_bag).is_ok());
}

#[test]
fn unknown_method_and_bad_parameters_are_clear_errors() {
    let bag = DEMO.to_string();
    let o = common::run(&["replay", &bag, "--method", "magic"]);
    assert_clean_failure(&o, "unknown method `magic`");
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("p.yaml");
    std::fs::write(
        &params,
        "inertial_odometry:\n  ros__parameters:\n    pipeline: {stride: 0}\n",
    )
    .unwrap();
    let o = common::run(&["replay", &bag, "--params", params.to_str().unwrap()]);
    assert_clean_failure(&o, "pipeline.stride");
    let o = common::run(&["replay", &bag, "--ros-args", "-p", "pipeline.strid:=3"]);
    assert_clean_failure(&o, "unknown field `strid`");
    let o = common::run(&["replay", &bag, "--ros-args", "--frobnicate"]);
    assert_clean_failure(&o, "unknown ROS argument `--frobnicate`");
}

/// rosbags writes `custom_data: null` into metadata.yaml when a bag has none.
#[test]
fn metadata_without_custom_data_opens() {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(DEMO);
    let bag = dir.path().join("demo");
    std::fs::create_dir(&bag).unwrap();
    let demo = std::fs::canonicalize(src.join("demo.mcap")).unwrap();
    std::os::unix::fs::symlink(demo, bag.join("demo.mcap")).unwrap();
    let meta = std::fs::read_to_string(src.join("metadata.yaml")).unwrap();
    assert!(meta.contains("  custom_data: {}\n"));
    let meta = meta.replace("  custom_data: {}\n", "  custom_data: null\n");
    std::fs::write(bag.join("metadata.yaml"), meta).unwrap();
    let opened = Bag::open(&bag).unwrap();
    assert_eq!(opened.topics().unwrap().len(), 2);
}

/// The demo bag rewritten with its messages out of log-time order: blocks of 400 messages in
/// reverse order, and within each block neighbours swapped.
fn scrambled_demo(path: &Path) {
    let source = Bag::open(Path::new("bags/demo")).unwrap();
    let mut messages: Vec<_> = source.messages().map(Result::unwrap).collect();
    for pair in messages.chunks_mut(2) {
        pair.reverse();
    }
    let mut w = BagWriter::create(path, false).unwrap();
    let mut ids = std::collections::HashMap::new();
    for block in messages.chunks(400).rev() {
        for m in block {
            let id = match ids.get(m.topic()) {
                Some(&id) => id,
                None => {
                    let id = w.add_topic(m.topic(), m.type_name()).unwrap();
                    ids.insert(m.topic().to_string(), id);
                    id
                }
            };
            w.write_raw(id, m.log_time_ns, &m.data).unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn a_bag_written_out_of_order_is_read_in_log_time_order() {
    let dir = tempfile::tempdir().unwrap();
    let scrambled = dir.path().join("scrambled.mcap");
    scrambled_demo(&scrambled);
    let original = Bag::open(Path::new("bags/demo")).unwrap();
    let bag = Bag::open(&scrambled).unwrap();
    let stamps: Vec<u64> = bag.messages().map(|m| m.unwrap().log_time_ns).collect();
    assert_eq!(stamps.len() as u64, original.messages().count() as u64);
    assert!(stamps.is_sorted(), "messages not in log-time order");

    let want = common::replay_default(&original, Method::Pdr);
    let got = common::replay_default(&bag, Method::Pdr);
    assert_eq!(got.counters.out_of_order, 0);
    assert_eq!(got.counters, want.counters);
    assert_eq!(got.runs, want.runs);
    assert!(got.stopped.is_none());
}

#[test]
fn an_out_of_order_bag_cut_short_is_read_as_written_and_its_late_samples_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let scrambled = dir.path().join("scrambled.mcap");
    scrambled_demo(&scrambled);
    // Without its summary the file has no chunk index to sort by.
    let bytes = std::fs::read(&scrambled).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 9 / 10]).unwrap();
    let result = common::replay_default(&Bag::open(&cut).unwrap(), Method::Pdr);
    assert!(result.stopped.is_some());
    // Swapped neighbours: about one IMU sample in two comes after a later one.
    let c = result.counters;
    assert!(c.out_of_order * 3 > c.accepted, "{c:?}");
    // Reversed blocks: each is a jump back in time, a restart.
    assert!(c.clock_jumps > 10, "{c:?}");
}
