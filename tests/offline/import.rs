//! `import ronin` and `import oxiod` on constructed files with known values: units, frames and
//! quaternion order arrive as the bags' conventions want them, and `replay` runs on the result.
//! `import ilc` on the shared raw traces gives back the shared bags made from them.

use crate::common;

use std::f64::consts::FRAC_PI_2;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::{python, python_script, run, run_ok};
use inertial_odometry::bag::Bag;
use inertial_odometry::bag::{Sample, Samples, Topics};
use inertial_odometry::eval::GtPose;
use inertial_odometry::imu::ImuSample;
use inertial_odometry::msgs::{Imu, PoseStamped, RosMessage};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

fn decoded<M: RosMessage>(bag: &Path, topic: &str) -> Vec<M> {
    Bag::open(bag)
        .expect("open bag")
        .messages()
        .map(|m| m.expect("read message"))
        .filter(|m| m.topic() == topic)
        .map(|m| M::from_cdr(&m.data).expect("decode"))
        .collect()
}

fn rotation(q: &inertial_odometry::msgs::Quaternion) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z))
}

fn vec3(v: &inertial_odometry::msgs::Vector3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// Runs `import DATASET DIR --out OUT`, which must fail cleanly; returns its stderr.
fn import_fails(dataset: &str, dir: &Path, out: &Path) -> String {
    let o = run(&[
        "import",
        dataset,
        dir.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn replay_scores(bag: &Path, method: &str) {
    let out = run_ok(&["replay", bag.to_str().unwrap(), "--method", method]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("ATE"), "replay printed no scores:\n{text}");
}

#[test]
#[ignore = "full tier: the Python peers (.venv) and ../shared/data"]
fn ronin_sequence_imports_with_its_units_quaternion_order_and_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("a000_1");
    let made = Command::new(python())
        .arg(python_script("make_ronin.py"))
        .arg(&seq)
        .output()
        .expect("run make_ronin.py");
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let bag = dir.path().join("ronin_bag");
    run_ok(&[
        "import",
        "ronin",
        seq.to_str().unwrap(),
        "--out",
        bag.to_str().unwrap(),
    ]);
    let imu: Vec<Imu> = decoded(&bag, "/imu");
    let gt: Vec<PoseStamped> = decoded(&bag, "/ground_truth/pose");
    // 2000 frames less start_frame 10; one lost Tango frame is left out of the ground truth.
    assert_eq!(imu.len(), 1990);
    assert_eq!(gt.len(), 1989);
    // Seconds of device time into nanoseconds: frame 10 is at 1000.05 s.
    assert_eq!(imu[0].header.stamp.to_nanos(), 1_000_050_000_000);
    assert_eq!(
        imu[1].header.stamp.to_nanos() - imu[0].header.stamp.to_nanos(),
        5_000_000
    );
    // game_rv is stored w, x, y, z: a 90-degree yaw.
    let q = rotation(&imu[0].orientation);
    let expected = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
    assert!(q.angle_to(&expected) < 1e-9, "orientation {q:?}");
    // acce = scale * (raw - bias) gives back gravity on z.
    let a = vec3(&imu[0].linear_acceleration);
    assert!(
        (a - Vector3::new(0.0, 0.0, 9.81)).norm() < 1e-9,
        "accel {a:?}"
    );
    assert!((vec3(&imu[0].angular_velocity) - Vector3::new(0.01, 0.02, 0.03)).norm() < 1e-12);
    // Ground truth: Tango position in metres, orientation tango_ori * start_calibration.
    let p = &gt[0].pose.position;
    assert!((p.x - 0.05).abs() < 1e-9 && p.y == 0.0, "position {p:?}");
    let o = rotation(&gt[0].pose.orientation);
    let half_turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
    assert!(
        o.angle_to(&half_turn) < 1e-9,
        "ground-truth orientation {o:?}"
    );
    replay_scores(&bag, "zero");
}

#[test]
fn ronin_folder_without_data_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = import_fails("ronin", dir.path(), &dir.path().join("x"));
    assert!(err.contains("no data.hdf5"), "{err}");
}

/// One OxIOD syn row: attitude (roll, pitch, yaw), rate, gravity and user acceleration in g.
fn oxiod_row(attitude: [f64; 3], rate: [f64; 3], gravity: [f64; 3], user: [f64; 3]) -> String {
    let mut cols = vec![1.4955e11];
    cols.extend(attitude);
    cols.extend(rate);
    cols.extend(gravity);
    cols.extend(user);
    cols.extend([20.0, -5.0, 40.0]);
    cols.iter()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

fn write_oxiod(dir: &Path, n: usize, gravity: [f64; 3]) {
    let syn = dir.join("syn");
    std::fs::create_dir_all(&syn).unwrap();
    let (mut imu, mut vi) = (String::new(), String::new());
    let h = FRAC_PI_2 / 2.0;
    for i in 0..n {
        // Phone upright (pitch 90 degrees) facing a 90-degree yaw; walking 1 m/s along Vicon x.
        let row = oxiod_row(
            [0.0, FRAC_PI_2, FRAC_PI_2],
            [0.1, 0.2, 0.3],
            gravity,
            [0.01, 0.0, 0.0],
        );
        writeln!(imu, "{row}").unwrap();
        let x = i as f64 / 100.0;
        writeln!(
            vi,
            "1.4955e+11,{},{x},0,0,0,0,{},{}",
            55308 + i,
            h.sin(),
            h.cos()
        )
        .unwrap();
    }
    std::fs::write(syn.join("imu1.csv"), imu).unwrap();
    std::fs::write(syn.join("vi1.csv"), vi).unwrap();
}

#[test]
fn oxiod_sequence_imports_as_specific_force_with_coremotion_attitude() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data1");
    // Upright phone: CoreMotion's gravity points to the phone's bottom edge, -y, in g.
    write_oxiod(&data, 3000, [0.0, -1.0, 0.0]);
    let out = dir.path().join("bags");
    run_ok(&[
        "import",
        "oxiod",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let bag = out.join("seq1");
    let imu: Vec<Imu> = decoded(&bag, "/imu");
    let gt: Vec<PoseStamped> = decoded(&bag, "/ground_truth/pose");
    assert_eq!((imu.len(), gt.len()), (3000, 3000));
    // Rows at 100 Hz from 0 s.
    assert_eq!(imu[0].header.stamp.to_nanos(), 0);
    assert_eq!(imu[1].header.stamp.to_nanos(), 10_000_000);
    // Specific force = -(gravity + user acceleration) * g: +9.81 along the phone's top edge.
    let a = vec3(&imu[0].linear_acceleration);
    let expected = Vector3::new(-0.01, 1.0, 0.0) * 9.80665;
    assert!((a - expected).norm() < 1e-9, "accel {a:?}");
    assert_eq!(vec3(&imu[0].angular_velocity), Vector3::new(0.1, 0.2, 0.3));
    // Attitude Rz(yaw) Rx(pitch) Ry(roll): the top edge points up, the screen along +x.
    let q = rotation(&imu[0].orientation);
    assert!((q * Vector3::y() - Vector3::z()).norm() < 1e-9);
    assert!(
        (q * Vector3::z() - Vector3::x()).norm() < 1e-9,
        "{:?}",
        q * Vector3::z()
    );
    // And the specific force, rotated into the world, is gravity's reaction: up.
    let up = q * a;
    assert!(up.z > 9.8 && up.xy().norm() < 0.2, "{up:?}");
    // Vicon rotation is stored x, y, z, w: a 90-degree yaw; positions in metres.
    let o = rotation(&gt[0].pose.orientation);
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
    assert!(o.angle_to(&yaw) < 1e-9, "{o:?}");
    assert!((gt[100].pose.position.x - 1.0).abs() < 1e-12);
    replay_scores(&bag, "zero");
}

#[test]
fn oxiod_gravity_that_contradicts_the_attitude_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data1");
    // Gravity towards the top edge of an upright phone: not what CoreMotion reports.
    write_oxiod(&data, 50, [0.0, 1.0, 0.0]);
    let out = dir.path().join("bags");
    let err = import_fails("oxiod", &data, &out);
    assert!(err.contains("disagree by 180.0 degrees"), "{err}");
    assert!(!out.join("seq1").exists());
}

#[test]
fn oxiod_rows_that_do_not_match_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data1");
    write_oxiod(&data, 20, [0.0, -1.0, 0.0]);
    let vi = data.join("syn/vi1.csv");
    let text = std::fs::read_to_string(&vi).unwrap();
    std::fs::write(&vi, text.lines().take(10).collect::<Vec<_>>().join("\n")).unwrap();
    let err = import_fails("oxiod", &data, &dir.path().join("bags"));
    assert!(
        err.contains("20 rows but") && err.contains("has 10"),
        "{err}"
    );
}

/// `../shared/data/ilc` beside the checkout.
fn ilc() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/ilc");
    assert!(
        p.join("raw").is_dir(),
        "the shared ILC bags are expected at {} (../shared beside the checkout)",
        p.display()
    );
    p
}

/// A bag's IMU samples and ground-truth poses, read as replay reads them.
fn samples(bag: &Path) -> (Vec<ImuSample>, Vec<GtPose>) {
    let bag = Bag::open(bag).expect("open bag");
    let topics = Topics::default();
    let (mut imu, mut gt) = (Vec::new(), Vec::new());
    for sample in Samples::new(&bag, &topics).expect("bag topics") {
        match sample.expect("read sample") {
            Sample::Imu(s) => imu.push(s),
            Sample::GroundTruth(p, _) => gt.push(p),
        }
    }
    (imu, gt)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn ilc_traces_import_as_the_shared_bags_were_made() {
    let data = ilc();
    let dir = tempfile::tempdir().unwrap();
    // The competition's layout, whose folders name the bags as the shared ones are named.
    let traces = dir.path().join("site2/F3/path_data_files");
    std::fs::create_dir_all(&traces).unwrap();
    let mut ids = Vec::new();
    for entry in std::fs::read_dir(data.join("raw")).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, traces.join(path.file_name().unwrap())).unwrap();
        ids.push(path.file_stem().unwrap().to_string_lossy().into_owned());
    }
    ids.sort();
    assert_eq!(ids.len(), 3);
    let out = dir.path().join("bags");
    let o = run_ok(&[
        "import",
        "ilc",
        traces.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let log = String::from_utf8_lossy(&o.stderr);
    for id in &ids {
        let name = format!("site2_F3_{id}");
        let (imu, gt) = samples(&out.join(&name));
        let (shared_imu, shared_gt) = samples(&data.join("val").join(&name));
        // The whole trace is kept (no holes), nothing repeats and every line parses.
        let said = log
            .lines()
            .find(|l| l.contains(&format!("{id}.txt: kept")))
            .unwrap_or_else(|| panic!("no summary of {id}:\n{log}"));
        assert!(!said.contains(", "), "{said}");
        let stamps = |s: &[ImuSample]| s.iter().map(|s| s.stamp_ns).collect::<Vec<_>>();
        assert_eq!(stamps(&imu), stamps(&shared_imu), "{name}");
        for (a, b) in imu.iter().zip(&shared_imu) {
            assert!((a.gyro - b.gyro).norm() < 1e-9, "{name}: {a:?} {b:?}");
            assert!((a.accel - b.accel).norm() < 1e-9, "{name}: {a:?} {b:?}");
        }
        assert_eq!(gt.len(), shared_gt.len(), "{name}");
        for (a, b) in gt.iter().zip(&shared_gt) {
            assert_eq!(a.stamp_ns, b.stamp_ns, "{name}");
            assert!(
                (a.position - b.position).norm() < 1e-9,
                "{name}: {a:?} {b:?}"
            );
            assert_eq!((a.position.z, a.orientation.angle()), (0.0, 0.0));
        }
        // The built-in AHRS against x-io Fusion: the yaw is arbitrary in both, so the tilt
        // (gravity's direction in the body frame) is compared. Measured on the three traces:
        // median 2.2, 2.5, 2.4 degrees, 95th percentile 4.1, 5.4, 3.5 (the largest, 7.5-12
        // degrees, at the first sample, where ours starts level with the accelerometer and
        // Fusion's initialisation is still turning).
        let up = |s: &ImuSample| s.orientation.expect("orientation").inverse() * Vector3::z();
        let mut tilt: Vec<f64> = imu
            .iter()
            .zip(&shared_imu)
            .map(|(a, b)| up(a).angle(&up(b)).to_degrees())
            .collect();
        tilt.sort_by(f64::total_cmp);
        let (median, p95, max) = (
            percentile(&tilt, 0.5),
            percentile(&tilt, 0.95),
            tilt[tilt.len() - 1],
        );
        let said =
            format!("{name}: tilt difference median {median:.2}, p95 {p95:.2}, max {max:.2} deg");
        eprintln!("{said}");
        assert!(median < 4.0 && p95 < 8.0, "{said}");
    }

    // A single trace outside that layout is named by its header's SiteID and FloorName.
    let id = &ids[0];
    let single = dir.path().join("single");
    run_ok(&[
        "import",
        "ilc",
        data.join("raw").join(format!("{id}.txt")).to_str().unwrap(),
        "--out",
        single.to_str().unwrap(),
    ]);
    let bag = single.join(format!("5dbc1d84c1eb61796cf7c010_F3_{id}"));
    assert_eq!(
        samples(&bag).0.len(),
        samples(&out.join(format!("site2_F3_{id}"))).0.len()
    );
}
