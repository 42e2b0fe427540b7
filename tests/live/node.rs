//! The live node against real ROS 2 peers on loopback: rclpy (Fast DDS) plays a shared bag's
//! `/imu` on `/imu/data` at its recorded timing and records what the node publishes, which must be what
//! `replay` writes for the same bag. Each test has its own ROS_DOMAIN_ID.

use crate::common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use inertial_odometry::bag::Bag;
use inertial_odometry::msgs::{self, RosMessage};
use inertial_odometry::node::parameters;
use inertial_odometry::params::Params;

/// `inertial_odometry run ARGS` on loopback in `domain`, logging to `log`; `env` may override.
pub fn node_command(domain: u32, log: &Path, args: &[&str], env: &[(&str, &str)]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_inertial_odometry"));
    cmd.arg("run")
        .args(args)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap());
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd
}

fn start_node(domain: u32, log: &Path, args: &[&str]) -> Child {
    node_command(domain, log, args, &[])
        .spawn()
        .expect("start the node")
}

/// `signal` (`TERM`, `INT`), then the seconds until the node exited, and its exit code.
fn terminate(mut node: Child, signal: &str) -> (f64, Option<i32>) {
    let t = Instant::now();
    let ok = Command::new("kill")
        .args([&format!("-{signal}"), &node.id().to_string()])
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

/// A node log a user reads as healthy: no panic and no `ERROR` line, stop included (RustDDS
/// logged one for each parameter service while the node's participant went first).
fn assert_clean(log: &str) {
    assert!(!log.contains("panicked"), "{log}");
    assert!(!log.contains(" ERROR "), "{log}");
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

fn messages_in<M: RosMessage>(bag: &Path, topic: &str) -> Vec<M> {
    let bag = Bag::open(bag).unwrap();
    bag.messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic() == topic)
        .map(|m| M::from_cdr(&m.data).unwrap())
        .collect()
}

/// The bag `replay BAG ARGS --out` writes.
fn replayed(dir: &Path, bag: &str, args: &[&str]) -> std::path::PathBuf {
    let out_bag = dir.join("replayed");
    let out = out_bag.to_str().unwrap();
    let mut all = vec!["replay", bag, "--out", out];
    all.extend_from_slice(args);
    common::run_ok(&all);
    out_bag
}

/// Runs a Python peer beside the node (started with `node_args`) in `domain`, then stops the
/// node with SIGTERM. Returns what the peer wrote, the node's log and its exit time.
fn exchange(
    domain: u32,
    node_args: &[&str],
    script: &str,
    peer_args: &[&str],
) -> (serde_json::Value, String, f64) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("node.log");
    let node = start_node(domain, &log, node_args);
    let json = dir.path().join("peer.json");
    let mut args = vec!["--out", json.to_str().unwrap()];
    args.extend_from_slice(peer_args);
    let peer = python_peer(domain, script, &args);
    let (exit_seconds, code) = terminate(node, "TERM");
    let log = std::fs::read_to_string(&log).unwrap();
    assert!(
        peer.status.success(),
        "{script} failed:\n{}\nnode log:\n{log}",
        String::from_utf8_lossy(&peer.stderr)
    );
    assert_eq!(code, Some(0), "SIGTERM exit code; log:\n{log}");
    assert_clean(&log);
    (common::read_json(&json), log, exit_seconds)
}

/// The acceptance test of the node: a user's rclpy script beside `inertial_odometry run`.
#[test]
#[ignore = "full tier: loopback DDS and the Python peers"]
fn rclpy_peer_receives_what_replay_writes() {
    let _cores = crate::cores_shared();
    let dir = tempfile::tempdir().unwrap();
    let bag = common::val_bags()[0].clone();
    let bag_s = bag.to_str().unwrap();
    // The node runs one window per network call; so does this replay.
    let replay = replayed(dir.path(), bag_s, &["--batch", "1"]);
    let expected: Vec<msgs::Odometry> = messages_in(&replay, "/odom");
    let (seen, log, exit_seconds) = exchange(61, &[], "ros_peer.py", &["--bag", bag_s]);
    assert!(exit_seconds < 2.0, "exit took {exit_seconds:.2} s");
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
        // The covariances too: the node and replay publish through the same error model.
        for (field, want) in [
            ("twist_cov", &want.twist.covariance),
            ("pose_cov", &want.pose.covariance),
        ] {
            let cov = got[field].as_array().unwrap();
            for i in [0, 7, 14, 35] {
                let g = cov[i].as_f64().unwrap();
                assert!(
                    (g - want[i]).abs() <= 1e-9 * want[i].abs(),
                    "{field}[{i}]: {g} vs {}",
                    want[i]
                );
            }
        }
        assert!(got["twist_cov"][0].as_f64().unwrap() > 0.0);
    }
    let stamps: Vec<i64> = odom.iter().map(|o| o["stamp"].as_i64().unwrap()).collect();
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "stamps increase");
    // Beside each, the estimate with its own error, as replay writes it.
    let velocity = seen["velocity"].as_array().unwrap();
    let expected: Vec<msgs::TwistWithCovarianceStamped> = messages_in(&replay, "/velocity");
    assert_eq!(velocity.len(), expected.len());
    assert_eq!(velocity.len(), odom.len());
    for ((got, want), o) in velocity.iter().zip(&expected).zip(odom) {
        assert_eq!(got["frame"], "base_link");
        assert_eq!(got["stamp"], o["stamp"]);
        assert_eq!(got["twist"], o["twist"]);
        let (g, w) = (got["cov"].as_f64().unwrap(), want.twist.covariance[0]);
        assert!(g > 0.0 && (g - w).abs() <= 1e-9 * w, "{g} vs {w}");
    }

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
        ("/imu/data", "sensor_msgs/msg/Imu"),
        ("/odom", "nav_msgs/msg/Odometry"),
        ("/velocity", "geometry_msgs/msg/TwistWithCovarianceStamped"),
        ("/path", "nav_msgs/msg/Path"),
    ] {
        assert_eq!(graph["topics"][topic][0], ty, "{topic}");
    }
    // Every parameter, each request answered whole: the replies run to several KB, past the
    // one datagram RustDDS 0.15.1 could send to Fast DDS unpatched (docs/node.md).
    // Ours, and ros2-client's own use_sim_time (which it sets itself).
    let params = seen["parameters"].as_object().unwrap();
    let declared = parameters::declared(&Params::default()).len() + 1;
    assert_eq!(params.len(), declared, "{params:?}");
    assert!(params.len() > 24, "{}", params.len());
    assert_eq!(params["method"], "ronin-resnet");
    assert_eq!(params["pipeline.stride"], 10);
    assert_eq!(params["output.odom_frame"], "odom");
    assert_eq!(params["pipeline.orientation_source"], "auto");
    assert_eq!(params["pipeline.ahrs.gain"], 0.5);
    assert_eq!(params["inference.yaw_ensemble"], 4);
    assert_eq!(params["node.no_imu_warning_period"], 5.0);
    assert_eq!(params["weights.res2net_cbam"], "models/res2net-cbam.bpk");
    let descriptors = seen["descriptors"].as_object().unwrap();
    assert_eq!(descriptors.len(), declared);
    assert_eq!(descriptors["pipeline.stride"]["type"], 2, "integer");
    let sets = seen["set_results"].as_object().unwrap();
    assert_eq!(sets.len(), declared);
    for (name, result) in sets.iter().filter(|(name, _)| *name != "use_sim_time") {
        assert_eq!(result["successful"], false, "{name}");
        let reason = result["reason"].as_str().unwrap();
        assert!(
            reason.contains("read-only") && reason.contains(name),
            "{name}: {reason}"
        );
    }
    let bad = seen["bad_set_reason"].as_str().unwrap_or_default();
    assert!(
        bad.contains("pipeline.stride >= 1"),
        "set_parameters: {bad:?}"
    );
}

/// A plain Cyclone DDS application (no ROS libraries) exchanges with the node: its IMU in, our
/// odometry out, equal to what replay computes from the same samples.
#[test]
#[ignore = "full tier: loopback DDS and the Python peers"]
fn cyclone_dds_peer_exchanges_imu_and_odometry() {
    let _cores = crate::cores_shared();
    let dir = tempfile::tempdir().unwrap();
    let bag = common::val_bags()[2].clone();
    let bag_s = bag.to_str().unwrap();
    let expected: Vec<msgs::Odometry> =
        messages_in(&replayed(dir.path(), bag_s, &["--method", "pdr"]), "/odom");
    let (seen, _, _) = exchange(
        62,
        &["--method", "pdr"],
        "cyclone_peer.py",
        &["--bag", bag_s, "--seconds", "5"],
    );
    let odom = seen["odom"].as_array().unwrap();
    // 5 s of IMU: the first window completes at 1 s, then one output per 50 ms.
    assert!((79..=81).contains(&odom.len()), "{} outputs", odom.len());
    // The pipeline is causal: the first outputs of the whole bag are these.
    for (got, want) in odom.iter().zip(&expected) {
        assert_eq!(got["stamp"].as_i64().unwrap(), want.header.stamp.to_nanos());
        assert!((got["x"].as_f64().unwrap() - want.pose.pose.position.x).abs() < 1e-6);
        assert!((got["y"].as_f64().unwrap() - want.pose.pose.position.y).abs() < 1e-6);
        assert_eq!(got["child"], "base_link");
        assert!(got["twist_var"].as_f64().unwrap() > 0.0);
    }
}

fn run_node_briefly(
    domain: u32,
    args: &[&str],
    env: &[(&str, &str)],
    wait: f64,
) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("node.log");
    let mut node = node_command(domain, &log, args, env).spawn().unwrap();
    let t = Instant::now();
    while t.elapsed().as_secs_f64() < wait {
        if node.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let code = match node.try_wait().unwrap() {
        Some(status) => status.code(),
        None => terminate(node, "INT").1,
    };
    (code, std::fs::read_to_string(&log).unwrap())
}

/// Start-up mistakes are one clear line and exit 1, before anything joins the network; a node
/// left without IMU says so, repeatedly, and still stops cleanly.
#[test]
#[ignore = "full tier: loopback DDS and the Python peers"]
fn bad_configuration_fails_clearly_and_silence_is_reported() {
    let _cores = crate::cores_shared();
    // (arguments, environment, expected message)
    type Case<'a> = (&'a [&'a str], &'a [(&'a str, &'a str)], &'a str);
    let cases: [Case; 4] = [
        (
            &[],
            &[("ROS_DOMAIN_ID", "500")],
            "ROS_DOMAIN_ID=`500`: must be an integer from 0 to 232",
        ),
        (
            &[],
            &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "WIDE")],
            "ROS_AUTOMATIC_DISCOVERY_RANGE=`WIDE`",
        ),
        (
            &["--ros-args", "-p", "pipeline.strid:=3"],
            &[],
            "unknown field `strid`",
        ),
        (
            &["--ros-args", "-p", "weights.ronin_resnet:=/nowhere/w.bpk"],
            &[],
            "/nowhere/w.bpk: weights file not found",
        ),
    ];
    for (args, env, message) in cases {
        let (code, log) = run_node_briefly(63, args, env, 20.0);
        assert_eq!(code, Some(1), "{args:?} {env:?}: {log}");
        assert!(log.contains(message), "{args:?} {env:?}: {log}");
        assert!(!log.contains("panicked"), "{log}");
    }
    // Stopped by SIGINT.
    let (code, log) = run_node_briefly(64, &["--method", "zero"], &[], 12.0);
    assert_eq!(code, Some(0), "{log}");
    assert_clean(&log);
    // One every 5 s once the node is up (start-up takes a fraction of a second).
    let warnings = log.matches("no IMU message on /imu/data").count();
    assert!((2..=3).contains(&warnings), "{warnings} warnings:\n{log}");
}

/// Payloads that do not decode as sensor_msgs/Imu (a broken driver), NaN samples and stale
/// repeats are skipped and counted, in a throttled log line and on `/diagnostics`; the good
/// samples around them still make odometry.
#[test]
#[ignore = "full tier: loopback DDS and the Python peers"]
fn bad_imu_messages_are_skipped_counted_and_diagnosed() {
    let _cores = crate::cores_shared();
    let bag = common::val_bags()[2].clone();
    let (seen, log, _) = exchange(
        65,
        &["--method", "pdr"],
        "ros_peer.py",
        &[
            "--bag",
            bag.to_str().unwrap(),
            "--seconds",
            "5",
            "--bad-every",
            "25",
        ],
    );
    let odom = seen["odom"].as_array().unwrap().len();
    assert!((79..=81).contains(&odom), "{odom} outputs\n{log}");
    assert!(log.contains("unreadable message(s) skipped"), "{log}");
    let lines = log.matches("unreadable message(s) skipped").count();
    assert!(lines <= 7, "throttled to about one line a second: {lines}");
    // 5 s at ~94 Hz, one bad payload of each kind per 25 good ones.
    assert!(
        log.contains("(18 unreadable,") || log.contains("(19 unreadable,"),
        "{log}"
    );

    // About one report a second, its counts rising while the bad samples come.
    let reports = seen["diagnostics"].as_array().unwrap();
    assert!(reports.len() >= 6, "{reports:?}");
    let count = |r: &serde_json::Value, key: &str| -> u64 {
        r["values"][key].as_str().unwrap().parse().unwrap()
    };
    let last = reports.last().unwrap();
    assert_eq!(last["name"], "inertial_odometry: IMU odometry");
    assert_eq!(last["values"]["method"], "pdr");
    for key in ["unreadable", "dropped non-finite", "dropped out of order"] {
        assert!((18..=19).contains(&count(last, key)), "{key}: {last}");
        assert!(count(&reports[0], key) < count(last, key), "{key} rises");
    }
    assert_eq!(count(last, "holes"), 0);
    assert!(count(last, "accepted") > 400, "{last}");
    // WARN (1) while the bad samples come, naming them (and whatever else the period had, such
    // as a low rate in the periods where the playing starts or stops).
    let messages: Vec<&str> = reports
        .iter()
        .filter(|r| r["level"] == 1)
        .map(|r| r["message"].as_str().unwrap())
        .collect();
    assert!(
        messages
            .iter()
            .any(|m| m.contains("samples dropped (non-finite") && m.contains("unreadable")),
        "{messages:?}"
    );
    let rate = reports
        .iter()
        .map(|r| {
            r["values"]["input rate (Hz)"]
                .as_str()
                .unwrap()
                .parse::<f64>()
                .unwrap()
        })
        .fold(0.0, f64::max);
    assert!((80.0..130.0).contains(&rate), "peak {rate} Hz");
}

/// One node, three phones: rclpy plays three bags at once on `alice/`, `bob/` and `carol/`.
/// Each namespace gets its own odometry in its own frames, alice's equal to what replay writes
/// for her bag; carol stops early, her `/diagnostics` status turns ERROR naming the silence,
/// and the other two play on, unaffected.
#[test]
#[ignore = "full tier: loopback DDS and the Python peers"]
fn three_streams_get_their_own_odometry_and_one_stopping_spares_the_others() {
    let _cores = crate::cores_shared();
    let dir = tempfile::tempdir().unwrap();
    let bags = common::val_bags();
    let paths: Vec<&str> = bags.iter().map(|b| b.to_str().unwrap()).collect();
    let replay = replayed(dir.path(), paths[0], &["--batch", "1"]);
    let expected: Vec<msgs::Odometry> = messages_in(&replay, "/odom");
    let (seen, log, _) = exchange(
        70,
        &[
            "--ros-args",
            "-p",
            "node.inputs:=[alice, bob, carol]",
            "-p",
            "node.no_imu_warning_period:=2.0",
        ],
        "crowd_peer.py",
        &[
            "--stream",
            "alice",
            paths[0],
            "--stream",
            "bob",
            paths[1],
            "--stream",
            "carol",
            paths[2],
            "--seconds",
            "12",
            "--stop",
            "carol",
            "--stop-after",
            "4",
        ],
    );
    let odom = |ns: &str| seen["odom"][ns].as_array().unwrap().clone();
    // One odometry a stride from the first full window on.
    for (ns, seconds) in [("alice", 12.0), ("bob", 12.0), ("carol", 4.0)] {
        let n = odom(ns).len() as f64;
        let want = (seconds - 1.0) / 0.05 + 1.0;
        assert!(
            (n - want).abs() <= 3.0,
            "{ns}: {n} odometry, not {want}\n{log}"
        );
        for o in odom(ns) {
            assert_eq!(o["frame"], format!("{ns}/odom"));
            assert_eq!(o["child"], format!("{ns}/base_link"));
        }
    }
    for (got, want) in odom("alice").iter().zip(&expected) {
        assert_eq!(got["stamp"].as_i64().unwrap(), want.header.stamp.to_nanos());
        let p = &want.pose.pose.position;
        for (axis, w) in [("x", p.x), ("y", p.y)] {
            let g = got[axis].as_f64().unwrap();
            assert!((g - w).abs() < 1e-4, "alice {axis}: {g} vs {w}");
        }
    }
    // While alice and bob still play, carol's status is an ERROR about her silence and theirs
    // are not.
    let reports = seen["diagnostics"].as_array().unwrap();
    let during = |ns: &str| -> Vec<&serde_json::Value> {
        reports
            .iter()
            .filter(|r| r["name"] == format!("inertial_odometry/{ns}: IMU odometry"))
            .filter(|r| (7.5..11.5).contains(&r["t"].as_f64().unwrap()))
            .collect()
    };
    let carol = during("carol");
    assert!(carol.len() >= 3, "{reports:?}");
    for r in carol {
        assert_eq!(r["level"], 2, "{r}");
        assert!(
            r["message"]
                .as_str()
                .unwrap()
                .contains("no IMU message for"),
            "{r}"
        );
    }
    for ns in ["alice", "bob"] {
        let mine = during(ns);
        assert!(mine.len() >= 3, "{ns}: {reports:?}");
        assert!(mine.iter().all(|r| r["level"] != 2), "{ns}: {mine:?}");
    }
    assert!(log.contains("no IMU message on /carol/imu/data"), "{log}");
}
