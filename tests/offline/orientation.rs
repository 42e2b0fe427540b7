//! IMUs without an orientation: the built-in AHRS takes the game rotation vector's place.

use crate::common;

use std::path::Path;

use common::{read_json, run_ok, tyrex};
use inertial_odometry::bag::{Bag, BagWriter};
use inertial_odometry::msgs::{Imu, PoseStamped, Quaternion, RosMessage};

/// A copy of `src` whose IMU messages say "no orientation", as many drivers publish.
fn strip_orientation(src: &Path, dst: &Path) -> u64 {
    let bag = Bag::open(src).unwrap();
    let mut out = BagWriter::create(dst, false).unwrap();
    let imu = out.add_topic("/imu", Imu::TYPE_NAME).unwrap();
    let gt = out
        .add_topic("/ground_truth/pose", PoseStamped::TYPE_NAME)
        .unwrap();
    let mut count = 0;
    for m in bag.messages() {
        let m = m.unwrap();
        match m.topic() {
            "/imu" => {
                let mut msg = Imu::from_cdr(&m.data).unwrap();
                msg.orientation = Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 0.0,
                };
                msg.orientation_covariance = [0.0; 9];
                msg.orientation_covariance[0] = -1.0;
                out.write(imu, m.log_time_ns, &msg).unwrap();
                count += 1;
            }
            _ => out.write_raw(gt, m.log_time_ns, &m.data).unwrap(),
        }
    }
    out.finish().unwrap();
    count
}

/// RoNIN-ResNet's ATE on `bag`, single passes: the comparison is of orientation sources, and
/// the yaw ensemble lowers the bag orientation's ATE more (0.81 -> 0.63 m here) than the AHRS's
/// (1.12 -> 0.98 m).
fn ate(bag: &Path, extra: &[&str], json: &Path) -> (f64, String) {
    let mut args = vec![
        "replay",
        bag.to_str().unwrap(),
        "--method",
        "ronin-resnet",
        "--yaw-ensemble",
        "1",
        "--json",
        json.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = run_ok(&args);
    let report = read_json(json);
    let ate = report["bags"][0]["ate"].as_f64().expect("ate");
    (ate, String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn imu_without_orientation_is_oriented_by_the_builtin_ahrs() {
    let dir = tempfile::tempdir().unwrap();
    let src = tyrex().join("val/Jakob_iPhone5_NoDist_BackPocket");
    let stripped = dir.path().join("stripped");
    let n = strip_orientation(&src, &stripped);
    let json = dir.path().join("r.json");
    let (with_rv, _) = ate(&src, &[], &json);
    let (with_ahrs, log) = ate(&stripped, &[], &json);
    assert!(
        log.contains(&format!("oriented by the AHRS {n}")),
        "every sample should come from the AHRS:\n{log}"
    );
    assert!(
        with_ahrs < 1.5 * with_rv,
        "ATE {with_ahrs} with the AHRS against {with_rv} with the bag's orientation"
    );
    // Asked for the message's orientation only, the same bag has none to give.
    let o = common::run(&[
        "replay",
        stripped.to_str().unwrap(),
        "--method",
        "zero",
        "--ros-args",
        "-p",
        "pipeline.orientation_source:=message",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&format!("no orientation {n}")), "{err}");
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn orientation_source_ahrs_ignores_the_message_orientation() {
    let dir = tempfile::tempdir().unwrap();
    let src = tyrex().join("val/Jakob_iPhone5_NoDist_BackPocket");
    let json = dir.path().join("r.json");
    let (with_rv, _) = ate(&src, &[], &json);
    let (with_ahrs, log) = ate(
        &src,
        &["--ros-args", "-p", "pipeline.orientation_source:=ahrs"],
        &json,
    );
    assert!(log.contains("oriented by the AHRS 11370"), "{log}");
    assert!(with_ahrs < 1.5 * with_rv, "{with_ahrs} against {with_rv}");
    assert!(with_ahrs != with_rv, "the AHRS made no difference");
}

/// The shipped mall walk, whose orientation (x-io Fusion, started at the identity) settles in its
/// first seconds: `auto` orients those 3 s by the AHRS, then follows the message's orientation
/// turned by one fixed yaw, so the two runs differ after the hand-over by that yaw alone.
#[test]
fn auto_holds_the_ahrs_for_the_first_3_s_then_follows_the_message_at_a_fixed_yaw() {
    use inertial_odometry::align::yaw;
    use inertial_odometry::params::Params;
    use inertial_odometry::pipeline::OrientationSource;
    use inertial_odometry::velocity::Method;
    use nalgebra::Vector3;

    let bag = Bag::open(&common::mall_walk()).unwrap();
    let run = |source| {
        let mut params = Params::default();
        params.pipeline.orientation_source = source;
        common::replay_with(&bag, &params, Method::Pdr)
    };
    let (auto, message) = (
        run(OrientationSource::Auto),
        run(OrientationSource::Message),
    );
    let stamps: Vec<i64> = bag
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic() == "/imu")
        .map(|m| Imu::from_cdr(&m.data).unwrap().header.stamp.to_nanos())
        .collect();
    let settled_ns = stamps[0] + 3_000_000_000;
    let settling = stamps.iter().filter(|&&t| t < settled_ns).count() as u64;
    assert_eq!(auto.counters.ahrs, settling);
    assert_eq!(message.counters.ahrs, 0);
    // About 50 Hz.
    assert!((140..=160).contains(&settling), "{settling}");

    let (a, m) = (&auto.runs[0].estimates, &message.runs[0].estimates);
    assert_eq!(a.len(), m.len());
    let turns: Vec<f64> = a
        .iter()
        .zip(m)
        // Past the grid samples interpolated across the hand-over.
        .filter(|(e, _)| e.stamp_ns > settled_ns + 100_000_000)
        .map(|(a, m)| {
            let d = a.orientation * m.orientation.inverse();
            // A turn about the vertical alone: the up axis stays where it was.
            assert!((d * Vector3::z() - Vector3::z()).norm() < 1e-9);
            yaw(&d)
        })
        .collect();
    assert!(turns.len() > 900);
    let spread = turns
        .iter()
        .map(|t| (t - turns[0]).abs())
        .fold(0.0, f64::max);
    assert!(
        spread < 1e-9,
        "the yaw between the runs moves by {spread} rad"
    );
    // The message's filter was still settling: the hand-over's turn is not nothing.
    assert!(turns[0].abs() > 1e-3, "{}", turns[0]);
}
