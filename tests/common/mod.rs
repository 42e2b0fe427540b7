//! Helpers shared by the integration tests: the shared real bags and the built binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `../shared/data/tyrex` beside the checkout; the tests need it and say so when it is missing.
pub fn tyrex() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/tyrex");
    assert!(
        p.join("val").is_dir(),
        "the shared recordings are expected at {} (../shared beside the checkout)",
        p.display()
    );
    p
}

/// The shipped simulated walk (`bags/demo`): two minutes at 200 Hz with dense ground truth, as
/// long as a Tyrex bag, for the tests of the fast tier.
pub fn demo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/demo")
}

/// The README's first command's bag: a real ILC mall walk (50 s at 50 Hz) with waypoint fixes.
pub fn mall_walk() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/mall-walk")
}

/// One val bag per phone (Nexus 5 ~199 Hz, iPhone 4S ~107 Hz, iPhone 5 ~94 Hz).
pub fn val_bags() -> Vec<PathBuf> {
    [
        "Jakob_Nexus5_Dist_Texting",
        "Guillaume_iPhone4S_NoDist_Swinging",
        "Jakob_iPhone5_NoDist_BackPocket",
    ]
    .iter()
    .map(|n| tyrex().join("val").join(n))
    .collect()
}

pub fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_inertial_odometry"))
        .args(args)
        .output()
        .expect("run the inertial_odometry binary")
}

/// Runs the binary and requires success, showing its stderr otherwise.
pub fn run_ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Sends `child` SIGINT, as Ctrl-C does, and waits for it to end.
pub fn interrupt(child: std::process::Child) -> Output {
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("run kill");
    assert!(killed.success());
    child
        .wait_with_output()
        .expect("wait for the interrupted child")
}

/// Messages a bag declares on `topic`.
pub fn topic_count(bag: &Path, topic: &str) -> Option<u64> {
    let bag = inertial_odometry::bag::Bag::open(bag).expect("open bag");
    bag.topics()?.iter().find(|t| t.name == topic)?.count
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("read JSON")).expect("parse JSON")
}

/// The project's Python with the test peers (scripts/setup-python.sh makes it).
pub fn python() -> PathBuf {
    let p = std::env::var_os("IO_PYTHON").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"),
        PathBuf::from,
    );
    assert!(
        p.exists(),
        "{} missing: run scripts/setup-python.sh (scripts/test.sh does)",
        p.display()
    );
    p
}

pub fn python_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(name)
}

/// Replays `bag` with one method and the default topics and parameters, keeping every estimate
/// and writing nothing.
pub fn replay_default(
    bag: &inertial_odometry::bag::Bag,
    method: inertial_odometry::velocity::Method,
) -> inertial_odometry::replay::ReplayResult {
    replay_with(bag, &inertial_odometry::params::Params::default(), method)
}

/// [`replay_default`] with other parameters.
pub fn replay_with(
    bag: &inertial_odometry::bag::Bag,
    params: &inertial_odometry::params::Params,
    method: inertial_odometry::velocity::Method,
) -> inertial_odometry::replay::ReplayResult {
    let setup = params.setup(&[method.into()]).expect("build the source");
    inertial_odometry::replay::replay(
        bag,
        &inertial_odometry::bag::Topics::default(),
        setup,
        &keep_estimates(),
        None,
        &mut |_| std::ops::ControlFlow::Continue(()),
    )
    .expect("replay")
}

/// Scoring with the defaults, keeping every estimate for the test to look at.
pub fn keep_estimates() -> inertial_odometry::replay::Scoring {
    inertial_odometry::replay::Scoring {
        keep_estimates: true,
        ..Default::default()
    }
}

/// A run's scores against dense ground truth (the run must have been scored against some).
pub fn dense(run: &inertial_odometry::replay::Run) -> inertial_odometry::eval::Metrics {
    run.evaluation
        .clone()
        .expect("the bag has ground truth")
        .expect("scored")
        .score
        .dense()
        .expect("dense ground truth")
}
