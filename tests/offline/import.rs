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

/// 20 s of a simulated walk (phone held in front), stamped in ns since 1970 as Sensor Logger's
/// `time` is.
fn sensor_logger_walk() -> Vec<ImuSample> {
    use inertial_odometry::sim::{Event, SimConfig, SimError, simulate};
    let config = SimConfig {
        duration: 20.0,
        ..SimConfig::default()
    };
    let mut out = Vec::new();
    simulate::<SimError>(&config, |e| {
        if let Event::Imu(m) = e {
            out.push(ImuSample::from(&m));
        }
        Ok(())
    })
    .unwrap();
    out
}

/// A CSV as Sensor Logger writes it: `header`, then per row `time`, `seconds_elapsed` and the
/// values under their names in the header's order.
fn sensor_logger_csv(
    header: &str,
    rows: impl Iterator<Item = (i64, Vec<(&'static str, f64)>)>,
) -> String {
    let names: Vec<&str> = header.split(',').collect();
    let mut text = format!("{header}\n");
    let mut first = None;
    for (t, values) in rows {
        let t0 = *first.get_or_insert(t);
        let cells: Vec<String> = names
            .iter()
            .map(|name| match *name {
                "time" => t.to_string(),
                "seconds_elapsed" => format!("{}", (t - t0) as f64 * 1e-9),
                name => values
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, v)| format!("{v}"))
                    .unwrap_or_else(|| panic!("{name}")),
            })
            .collect();
        writeln!(text, "{}", cells.join(",")).unwrap();
    }
    text
}

fn xyz(v: Vector3<f64>) -> Vec<(&'static str, f64)> {
    vec![("x", v.x), ("y", v.y), ("z", v.z)]
}

/// The orientation as the app writes it: device -> north-west-up (our east-north-up turned
/// back by 90 degrees about the vertical), with its Euler angles beside (which the import
/// ignores).
fn sensor_logger_quaternion(q: &UnitQuaternion<f64>) -> Vec<(&'static str, f64)> {
    let nwu = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_2) * q;
    let (roll, pitch, yaw) = nwu.euler_angles();
    let c = nwu.coords;
    vec![
        ("qx", c.x),
        ("qy", c.y),
        ("qz", c.z),
        ("qw", c.w),
        ("roll", roll),
        ("pitch", pitch),
        ("yaw", yaw),
    ]
}

/// An iOS export as the app's documentation and its 2021 sample show it: Accelerometer.csv
/// (gravity removed) and Gravity.csv in m/s^2, both pointing the other way from Android's, and
/// Orientation.csv's older column order, all on the same stamps.
fn write_sensor_logger_ios(dir: &Path, walk: &[ImuSample], platform: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let write = |name: &str, text: String| std::fs::write(dir.join(name), text).unwrap();
    write(
        "Metadata.csv",
        format!(
            "version,device name,recording time,platform,appVersion\n2,iPhone 11 Pro Max,2021-07-20_21-03-53,{platform},1.6.0\n"
        ),
    );
    let gravity =
        |s: &ImuSample| s.orientation.unwrap().inverse() * Vector3::new(0.0, 0.0, 9.80665);
    let vectors = |f: &dyn Fn(&ImuSample) -> Vector3<f64>| {
        walk.iter()
            .map(move |s| (s.stamp_ns, xyz(f(s))))
            .collect::<Vec<_>>()
            .into_iter()
    };
    write(
        "Gyroscope.csv",
        sensor_logger_csv("time,seconds_elapsed,z,y,x", vectors(&|s| s.gyro)),
    );
    write(
        "Accelerometer.csv",
        sensor_logger_csv(
            "time,seconds_elapsed,z,y,x",
            vectors(&|s| -(s.accel - gravity(s))),
        ),
    );
    write(
        "Gravity.csv",
        sensor_logger_csv("time,seconds_elapsed,z,y,x", vectors(&|s| -gravity(s))),
    );
    write(
        "Orientation.csv",
        sensor_logger_csv(
            "time,seconds_elapsed,yaw,qx,qz,roll,qw,qy,pitch",
            walk.iter().map(|s| {
                (
                    s.stamp_ns,
                    sensor_logger_quaternion(&s.orientation.unwrap()),
                )
            }),
        ),
    );
}

#[test]
fn sensor_logger_ios_export_imports_as_the_walk_it_recorded_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let walk = sensor_logger_walk();
    let export = dir.path().join("2021-07-20_21-03-53");
    write_sensor_logger_ios(&export, &walk, "ios");
    let bag = dir.path().join("walk");
    run_ok(&[
        "import",
        "sensor-logger",
        export.to_str().unwrap(),
        "--out",
        bag.to_str().unwrap(),
    ]);
    let imu: Vec<Imu> = decoded(&bag, "/imu");
    assert_eq!(imu.len(), walk.len());
    for (m, s) in imu.iter().zip(&walk) {
        assert_eq!(m.header.stamp.to_nanos(), s.stamp_ns);
        assert!((vec3(&m.angular_velocity) - s.gyro).norm() < 1e-9);
        // iOS signs turned round: the specific force, gravity included, as Android reports it.
        assert!(
            (vec3(&m.linear_acceleration) - s.accel).norm() < 1e-9,
            "{m:?}"
        );
        // North-west-up turned back into east-north-up.
        assert!(rotation(&m.orientation).angle_to(&s.orientation.unwrap()) < 1e-9);
    }
    let out = run_ok(&["replay", bag.to_str().unwrap(), "--method", "pdr"]);
    assert!(out.status.success());

    // Told it is Android's, the same files have gravity upside down: refused, not imported.
    let wrong = dir.path().join("wrong");
    write_sensor_logger_ios(&wrong, &walk, "android");
    let err = import_fails("sensor-logger", &wrong, &dir.path().join("wrong-bag"));
    assert!(err.contains("degrees away from up"), "{err}");
    assert!(!dir.path().join("wrong-bag").exists());
}

/// Android: TotalAcceleration.csv (gravity included) at half the gyroscope's rate, the
/// orientation on stamps of its own, the newer column order, a repeated row, and a hole.
#[test]
fn sensor_logger_android_export_is_interpolated_onto_the_gyroscope() {
    let dir = tempfile::tempdir().unwrap();
    let walk = sensor_logger_walk();
    let export = dir.path().join("export");
    std::fs::create_dir_all(&export).unwrap();
    let write = |name: &str, text: String| std::fs::write(export.join(name), text).unwrap();
    write(
        "metadata.csv",
        "version,device name,recording time,platform,appVersion\n2,Pixel 7,2023-10-28_13-52-24,android,1.29.0\n".into(),
    );
    let mut gyro: Vec<_> = walk.iter().map(|s| (s.stamp_ns, xyz(s.gyro))).collect();
    gyro.insert(10, gyro[10].clone());
    write(
        "Gyroscope.csv",
        sensor_logger_csv("time,seconds_elapsed,z,y,x", gyro.into_iter()),
    );
    // Every other sample, and none for 0.5 s from sample 2000 (10 s in).
    let kept = |i: usize| i.is_multiple_of(2) && !(2000..2100).contains(&i);
    write(
        "TotalAcceleration.csv",
        sensor_logger_csv(
            "time,seconds_elapsed,z,y,x",
            walk.iter()
                .enumerate()
                .filter(|(i, _)| kept(*i))
                .map(|(_, s)| (s.stamp_ns, xyz(s.accel))),
        ),
    );
    write(
        "Orientation.csv",
        sensor_logger_csv(
            "time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw",
            walk.iter().map(|s| {
                (
                    s.stamp_ns,
                    sensor_logger_quaternion(&s.orientation.unwrap()),
                )
            }),
        ),
    );
    let bag = dir.path().join("walk.mcap");
    let o = run_ok(&[
        "import",
        "sensor-logger",
        export.to_str().unwrap(),
        "--out",
        bag.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    // Left out: the samples inside the hole (from the last row before it to the first after),
    // and any past the last acceleration row.
    let rows: Vec<i64> = (0..walk.len())
        .filter(|i| kept(*i))
        .map(|i| walk[i].stamp_ns)
        .collect();
    let left_out = walk
        .iter()
        .filter(|s| {
            let t = s.stamp_ns;
            t > *rows.last().unwrap() || (t > walk[1998].stamp_ns && t < walk[2100].stamp_ns)
        })
        .count();
    assert!(
        err.contains(&format!(
            "android recording; {left_out} gyroscope samples left out"
        )),
        "{err}"
    );
    assert!(
        err.contains("1 rows with a repeated stamp dropped"),
        "{err}"
    );
    let imu: Vec<Imu> = decoded(&bag, "/imu");
    assert_eq!(imu.len(), walk.len() - left_out);
    let by_stamp: std::collections::HashMap<i64, &ImuSample> =
        walk.iter().map(|s| (s.stamp_ns, s)).collect();
    let index: std::collections::HashMap<i64, usize> = walk
        .iter()
        .enumerate()
        .map(|(i, s)| (s.stamp_ns, i))
        .collect();
    for m in &imu {
        let t = m.header.stamp.to_nanos();
        let (s, i) = (by_stamp[&t], index[&t]);
        let a = vec3(&m.linear_acceleration);
        if i % 2 == 0 {
            assert!((a - s.accel).norm() < 1e-9, "on a row of its own");
        } else {
            // Between its neighbours' rows, component by component.
            let (lo, hi) = (walk[i - 1].accel, walk[i + 1].accel);
            for k in 0..3 {
                let (min, max) = (lo[k].min(hi[k]), lo[k].max(hi[k]));
                assert!(a[k] >= min - 1e-9 && a[k] <= max + 1e-9, "sample {i}");
            }
        }
        assert!(rotation(&m.orientation).angle_to(&s.orientation.unwrap()) < 1e-9);
    }
    run_ok(&["replay", bag.to_str().unwrap(), "--method", "pdr"]);
}
