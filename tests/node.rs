//! The live node against real ROS 2 peers on loopback: rclpy (Fast DDS) plays a shared bag's
//! `/imu` at its recorded timing and records what the node publishes, which must be what
//! `replay` writes for the same bag. Each test has its own ROS_DOMAIN_ID.

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use inertial_odometry::bag::Bag;
use inertial_odometry::msgs::{self, RosMessage};

/// Starts `inertial_odometry run` on loopback in `domain`, logging to `log`.
fn start_node(domain: u32, log: &Path, args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_inertial_odometry"))
        .arg("run")
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .expect("start the node")
}

/// SIGTERM, then the seconds until the node exited, and its exit code.
fn terminate(mut node: Child) -> (f64, Option<i32>) {
    let t = Instant::now();
    let ok = Command::new("kill")
        .args(["-TERM", &node.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -TERM");
    loop {
        if let Some(status) = node.try_wait().unwrap() {
            return (t.elapsed().as_secs_f64(), status.code());
        }
        if t.elapsed() > Duration::from_secs(10) {
            let _ = node.kill();
            return (f64::INFINITY, None);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn python_peer(domain: u32, script: &str, args: &[&str]) -> std::process::Output {
    Command::new(common::python())
        .arg(common::python_script(script))
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .output()
        .expect("run the python peer")
}

fn odometry_in(bag: &Path) -> Vec<msgs::Odometry> {
    let bag = Bag::open(bag).unwrap();
    bag.messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic() == "/odom")
        .map(|m| msgs::Odometry::from_cdr(&m.data).unwrap())
        .collect()
}

/// The acceptance test of the node: a user's rclpy script beside `inertial_odometry run`.
#[test]
fn rclpy_peer_receives_what_replay_writes() {
    let dir = tempfile::tempdir().unwrap();
    let bag = common::val_bags()[0].clone();
    let bag_s = bag.to_str().unwrap();
    let out_bag = dir.path().join("replayed");
    // The node runs one window per network call; so does this replay.
    common::run_ok(&[
        "replay",
        bag_s,
        "--batch",
        "1",
        "--out",
        out_bag.to_str().unwrap(),
    ]);
    let expected = odometry_in(&out_bag);

    let domain = 61;
    let log = dir.path().join("node.log");
    let node = start_node(domain, &log, &[]);
    let json = dir.path().join("peer.json");
    let peer = python_peer(
        domain,
        "ros_peer.py",
        &["--bag", bag_s, "--out", json.to_str().unwrap()],
    );
    let (exit_seconds, code) = terminate(node);
    let log = std::fs::read_to_string(&log).unwrap();
    assert!(
        peer.status.success(),
        "peer failed:\n{}\nnode log:\n{log}",
        String::from_utf8_lossy(&peer.stderr)
    );
    assert_eq!(code, Some(0), "SIGTERM exit code; log:\n{log}");
    assert!(exit_seconds < 2.0, "exit took {exit_seconds:.2} s");
    assert!(!log.contains("panicked"), "{log}");

    let seen = common::read_json(&json);
    let odom = seen["odom"].as_array().unwrap();
    let played = seen["played_seconds"].as_f64().unwrap();
    assert!(
        (played - 119.5).abs() < 2.0,
        "the player kept the recorded timing: {played:.1} s"
    );
    // One odometry per stride, the same as replay, with the same poses.
    assert_eq!(odom.len(), expected.len(), "node log:\n{log}");
    for (got, want) in odom.iter().zip(&expected) {
        assert_eq!(got["frame"], "odom");
        assert_eq!(got["child"], "base_link");
        assert_eq!(got["stamp"].as_i64().unwrap(), want.header.stamp.to_nanos());
        let p = &want.pose.pose.position;
        for (axis, w) in [("x", p.x), ("y", p.y), ("z", p.z)] {
            let g = got["pose"][axis].as_f64().unwrap();
            assert!((g - w).abs() < 1e-6, "{axis}: {g} vs {w}");
        }
        let cov = got["twist_cov"].as_array().unwrap();
        assert!(cov[0].as_f64().unwrap() > 0.0 && cov[7].as_f64().unwrap() > 0.0);
    }
    let stamps: Vec<i64> = odom.iter().map(|o| o["stamp"].as_i64().unwrap()).collect();
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "stamps increase");

    // The last path ends where the odometry ends.
    let path = seen["paths"].as_array().unwrap().last().unwrap().clone();
    let last = &odom.last().unwrap()["pose"];
    assert_eq!(path["frame"], "odom");
    assert_eq!(path["last"]["x"], last["x"]);
    assert_eq!(path["last"]["y"], last["y"]);
    assert!(path["poses"].as_u64().unwrap() <= 1000, "bounded path");

    // rclpy sees the node, its topics with their types, and its parameters.
    let graph = &seen["graph"];
    let nodes: Vec<&str> = graph["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert!(nodes.contains(&"/inertial_odometry"), "{nodes:?}");
    for (topic, ty) in [
        ("/imu", "sensor_msgs/msg/Imu"),
        ("/odom", "nav_msgs/msg/Odometry"),
        ("/path", "nav_msgs/msg/Path"),
    ] {
        assert_eq!(graph["topics"][topic][0], ty, "{topic}");
    }
    let params = &seen["parameters"];
    assert_eq!(params["method"], "ronin-resnet");
    assert_eq!(params["pipeline.stride"], 10);
    assert_eq!(params["output.odom_frame"], "odom");
    let rejected = seen["set_rejected"].as_str().unwrap_or_default();
    assert!(
        rejected.contains("read-only"),
        "set_parameters: {rejected:?}"
    );
}
