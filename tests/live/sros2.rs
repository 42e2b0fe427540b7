//! SROS2: the node secured by an enclave of a keystore made with openssl alone
//! (`scripts/sros2-keystore.sh`), in the layout `ros2 security` writes. The secured peer is a
//! ros2-client participant of the test's own ([`Player`]) with RustDDS's security plugins: the
//! PyPI wheels of Fast DDS and Cyclone DDS are built without them.

use crate::common;
use crate::node::node_command;
use crate::player::{Player, imu_at, stop_node};
use crate::soak::logged;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use inertial_odometry::node::environment::{DiscoveryRange, Environment};

const DOMAIN: u16 = 69;

/// `scripts/sros2-keystore.sh KEYSTORE ENCLAVES...`: a new CA per keystore.
fn keystore(dir: &Path, enclaves: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/sros2-keystore.sh");
    let out = Command::new("bash")
        .arg(script)
        .arg(dir)
        .args(enclaves)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn secured(keystore: &Path, enclave: &str) -> Environment {
    Environment {
        domain_id: DOMAIN,
        range: DiscoveryRange::Localhost,
        security: Some(keystore.join("enclaves").join(enclave)),
    }
}

/// A secured peer exchanges `/imu` and `/odom` with the node while an unsecured rclpy peer and
/// a peer whose certificate another CA signed, on the same domain at the same time, neither
/// see the node nor reach it.
#[test]
#[ignore = "full tier: loopback DDS, openssl and the Python peers"]
fn only_peers_of_the_keystore_reach_a_secured_node() {
    let _cores = crate::cores_shared();
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("keystore");
    let foreign = dir.path().join("foreign");
    keystore(&ours, &["/inertial_odometry", "/player"]);
    keystore(&foreign, &["/player"]);
    let log_path = dir.path().join("node.log");
    let node = node_command(
        DOMAIN.into(),
        &log_path,
        &[
            "--method",
            "pdr",
            "--ros-args",
            "--enclave",
            "/inertial_odometry",
        ],
        &[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", ours.to_str().unwrap()),
        ],
    )
    .env_remove("ROS_SECURITY_ENCLAVE_OVERRIDE")
    .spawn()
    .expect("start the node");

    let intruder_json = dir.path().join("intruder.json");
    let bag = common::demo();
    let intruder = Command::new(common::python())
        .arg(common::python_script("ros_peer.py"))
        .args([
            "--bag",
            bag.to_str().unwrap(),
            "--seconds",
            "10",
            "--blind",
            "4",
        ])
        .arg("--out")
        .arg(&intruder_json)
        .env("ROS_DOMAIN_ID", DOMAIN.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the rclpy peer");
    let messages = imu_at(200.0, 15.0);
    let imposter = std::thread::spawn({
        let env = secured(&foreign, "player");
        let messages = messages[..2000].to_vec();
        move || {
            let p = Player::new(&env, "imposter");
            let matched = p.wait_for_node(Duration::from_secs(8));
            p.play(&messages, |_| {});
            std::thread::sleep(Duration::from_secs(2));
            let received = p.odometry_received();
            p.leave();
            (matched, received)
        }
    });
    let player = Player::new(&secured(&ours, "player"), "player");
    let matched = player.wait_for_node(Duration::from_secs(30));
    player.play(&messages, |_| {});
    std::thread::sleep(Duration::from_secs(2));
    let received = player.odometry_received();

    let (imposter_matched, imposter_received) = imposter.join().unwrap();
    let intruder = intruder.wait_with_output().unwrap();
    let log = stop_node(node, &log_path);
    player.leave();
    assert!(log.contains("SROS2 enclave"), "{log}");
    assert!(
        intruder.status.success(),
        "{}",
        String::from_utf8_lossy(&intruder.stderr)
    );
    let taken = logged(&log, "IMU messages");
    let seen = common::read_json(&intruder_json);
    println!(
        "secured peer: matched {matched}, {} IMU sent, {taken} taken, {received} /odom back; \
         rclpy: {} IMU sent, {} /odom; other CA's peer: matched {imposter_matched}, {imposter_received} /odom",
        messages.len(),
        seen["imu_published"],
        seen["odom"].as_array().map_or(0, Vec::len),
    );

    // The secured peer: matched, its IMU taken, the odometry back (20 Hz after the first 1 s).
    assert!(matched, "the secured peer never matched the node:\n{log}");
    assert!(
        received >= 150,
        "secured peer received {received} /odom:\n{log}"
    );
    // Only its samples reached the pipeline: the others' 2,000 each would push the count over.
    assert!(
        taken >= 9 * messages.len() as u64 / 10 && taken <= messages.len() as u64,
        "{taken} IMU messages taken, {} sent by the secured peer:\n{log}",
        messages.len()
    );

    assert!(seen["imu_published"].as_u64().unwrap() > 1000, "{seen}");
    assert_eq!(
        seen["odom"].as_array().unwrap().len(),
        0,
        "unsecured peer got /odom"
    );
    assert_eq!(seen["graph"]["imu_subscribers"], 0, "{}", seen["graph"]);
    assert!(
        !seen["graph"]["nodes"]
            .to_string()
            .contains("inertial_odometry"),
        "the unsecured peer saw the node: {}",
        seen["graph"]
    );

    assert!(!imposter_matched, "the other CA's peer matched the node");
    assert_eq!(imposter_received, 0, "the other CA's peer got /odom");
}

/// Enforce with an enclave that lacks a file: one line naming it, exit 1, before the network
/// is joined (so this runs in the fast tier: the files' contents are never read).
#[test]
fn enforce_with_a_broken_enclave_exits_naming_the_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let enclave = dir.path().join("enclaves/inertial_odometry");
    std::fs::create_dir_all(&enclave).unwrap();
    for f in inertial_odometry::node::security::ENCLAVE_FILES {
        std::fs::write(enclave.join(f), "").unwrap();
    }
    let missing = enclave.join("permissions.p7s");
    std::fs::remove_file(&missing).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_inertial_odometry"))
        .args(["run", "--ros-args", "--enclave", "/inertial_odometry"])
        .env("ROS_DOMAIN_ID", DOMAIN.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("ROS_SECURITY_ENABLE", "true")
        .env("ROS_SECURITY_STRATEGY", "Enforce")
        .env("ROS_SECURITY_KEYSTORE", dir.path())
        .env_remove("ROS_SECURITY_ENCLAVE_OVERRIDE")
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.starts_with("error: "), "{stderr}");
    assert!(stderr.contains(missing.to_str().unwrap()), "{stderr}");
}
