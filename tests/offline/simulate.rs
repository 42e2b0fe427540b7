//! `simulate`: its recordings resemble the shared real ones and the shipped simulated bag is the
//! documented simulation; and the README's main command runs on the shipped real walk.

use crate::common;

use std::path::Path;

use common::{read_json, run, run_ok, tyrex};
use inertial_odometry::bag::Bag;
use inertial_odometry::imu::ImuSample;
use inertial_odometry::msgs::{Imu, RosMessage};
use nalgebra::Vector3;

/// The demo bag's command, as bags/README.md documents it (less `--out`).
const DEMO: &[&str] = &["--seed", "1", "--carry", "texting", "--duration", "120"];

fn imu_samples(bag: &Path) -> Vec<ImuSample> {
    let bag = Bag::open(bag).expect("open bag");
    bag.messages()
        .filter_map(|m| {
            let m = m.expect("read message");
            (m.topic() == "/imu").then(|| ImuSample::from(&Imu::from_cdr(&m.data).expect("Imu")))
        })
        .collect()
}

/// What a recording looks like: |specific force| spread, |gyro| RMS, and the step frequency
/// (the strongest line of the vertical world acceleration between 1 and 3 Hz).
#[derive(Debug)]
struct Stats {
    accel_std: f64,
    gyro_rms: f64,
    step_hz: f64,
}

fn stats(samples: &[ImuSample]) -> Stats {
    let n = samples.len() as f64;
    let norms: Vec<f64> = samples.iter().map(|s| s.accel.norm()).collect();
    let mean = norms.iter().sum::<f64>() / n;
    let accel_std = (norms.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / n).sqrt();
    let gyro_rms = (samples.iter().map(|s| s.gyro.norm_squared()).sum::<f64>() / n).sqrt();
    let vertical: Vec<(f64, f64)> = samples
        .iter()
        .map(|s| {
            let world = s.orientation.expect("orientation") * s.accel;
            (s.stamp_ns as f64 * 1e-9, world.dot(&Vector3::z()))
        })
        .collect();
    let v_mean = vertical.iter().map(|(_, a)| a).sum::<f64>() / n;
    // A direct Fourier sum on the (irregular) stamps, 0.01 Hz apart.
    let power = |f: f64| {
        let w = std::f64::consts::TAU * f;
        let (c, s) = vertical.iter().fold((0.0, 0.0), |(c, s), (t, a)| {
            (
                c + (a - v_mean) * (w * t).cos(),
                s + (a - v_mean) * (w * t).sin(),
            )
        });
        c * c + s * s
    };
    let step_hz = (100..=300)
        .map(|i| i as f64 * 0.01)
        .max_by(|a, b| power(*a).total_cmp(&power(*b)))
        .unwrap_or(0.0);
    Stats {
        accel_std,
        gyro_rms,
        step_hz,
    }
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn simulated_recordings_resemble_the_real_ones_of_the_same_carry_mode() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = [
        ("texting", "Jakob_Nexus5_Dist_Texting"),
        ("front-pocket", "Jakob_iPhone4S_Dist_FrontPocket"),
        ("swinging", "Guillaume_iPhone4S_NoDist_Swinging"),
    ];
    println!("carry mode     source  |a| std m/s^2  |gyro| rms rad/s  step Hz");
    for (carry, real) in pairs {
        let out = dir.path().join(carry);
        run_ok(&[
            "simulate",
            "--out",
            out.to_str().unwrap(),
            "--carry",
            carry,
            "--duration",
            "60",
        ]);
        let sim = stats(&imu_samples(&out));
        let real = stats(&imu_samples(&tyrex().join("val").join(real)));
        for (source, s) in [("sim", &sim), ("real", &real)] {
            println!(
                "{carry:14} {source:6} {:13.2} {:17.2} {:8.2}",
                s.accel_std, s.gyro_rms, s.step_hz
            );
        }
        let ratio = |a: f64, b: f64| a / b;
        assert!(
            (0.4..2.5).contains(&ratio(sim.accel_std, real.accel_std)),
            "{carry}: |a| spread {sim:?} vs real {real:?}"
        );
        assert!(
            (0.5..2.0).contains(&ratio(sim.gyro_rms, real.gyro_rms)),
            "{carry}: |gyro| {sim:?} vs real {real:?}"
        );
        assert!(
            (sim.step_hz - real.step_hz).abs() < 0.5,
            "{carry}: step frequency {sim:?} vs real {real:?}"
        );
    }
}

#[test]
fn the_demo_bag_is_the_documented_simulation() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let mut args = vec!["simulate", "--out", out.to_str().unwrap()];
    args.extend_from_slice(DEMO);
    run_ok(&args);
    let payloads = |p: &Path| -> Vec<(String, u64, Vec<u8>)> {
        Bag::open(p)
            .expect("open bag")
            .messages()
            .map(|m| {
                let m = m.expect("read message");
                (m.topic().to_string(), m.log_time_ns, m.data)
            })
            .collect()
    };
    let fresh = payloads(&out);
    let shipped = payloads(&common::demo());
    assert_eq!(fresh.len(), shipped.len());
    assert!(
        fresh == shipped,
        "bags/demo differs from a fresh simulation"
    );
    let bytes: u64 = std::fs::read_dir(common::demo())
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    assert!(bytes < 5_000_000, "bags/demo is {bytes} bytes");
}

#[test]
fn the_readme_main_command_scores_every_method_on_the_real_walk() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("walk.json");
    let plots = dir.path().join("plots");
    let out = run_ok(&[
        "eval",
        common::mall_walk().to_str().unwrap(),
        "--method",
        "zero,pdr,ronin-resnet,res2net-cbam",
        "--json",
        json.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    let report = read_json(&json);
    let bags = report["bags"].as_array().unwrap();
    assert_eq!(bags.len(), 4, "{text}");
    let metric = |method: &str, key: &str| {
        bags.iter()
            .find(|b| b["method"] == method)
            .and_then(|b| b[key].as_f64())
            .unwrap_or_else(|| panic!("{method} {key} missing:\n{text}"))
    };
    for method in ["zero", "pdr", "ronin-resnet", "res2net-cbam"] {
        for key in [
            "waypoint_ate",
            "waypoint_ate_walk",
            "leg_error",
            "distance_ratio",
        ] {
            let v = metric(method, key);
            assert!(v.is_finite() && v >= 0.0, "{method} {key} = {v}");
        }
        assert_eq!(metric(method, "fixes"), 8.0, "every fix scored:\n{text}");
        assert!(text.contains(method), "{method} not in the table:\n{text}");
    }
    assert!(text.contains("waypoint fixes"), "{text}");
    // The 50 s walk has no 60 s drift to score: `-` in the table, null in the JSON, no NaN.
    assert!(!text.contains("NaN") && !text.contains("inf"), "{text}");
    let position = text
        .lines()
        .skip_while(|l| !l.starts_with("position calibration"))
        .find(|l| l.starts_with("pdr"))
        .unwrap_or_else(|| panic!("no position calibration:\n{text}"));
    assert!(position.trim_end().ends_with(" -"), "{position}");
    for summary in report["summary"].as_array().unwrap() {
        let horizons = summary["position_calibration"].as_array().unwrap();
        assert_eq!(horizons[2]["horizon_s"], 60.0);
        assert!(horizons[2]["nees"].is_null(), "{summary}");
        assert!(horizons[0]["nees"].as_f64().is_some(), "{summary}");
    }
    // Standing still scores the RMS distance from the first fix: the manifest's 26.282 m.
    assert!(
        (metric("zero", "waypoint_ate") - 26.282).abs() < 5e-4,
        "{text}"
    );
    assert_eq!(metric("zero", "distance_ratio"), 0.0);
    // PDR counts this walker's steps well (its step length fits); each network beats standing
    // still.
    assert!(metric("pdr", "waypoint_ate") < 0.3 * metric("zero", "waypoint_ate"));
    for net in ["ronin-resnet", "res2net-cbam"] {
        assert!(
            metric(net, "waypoint_ate") < 0.6 * metric("zero", "waypoint_ate"),
            "{text}"
        );
    }
    // The plots: one trajectory figure with every method and the fixes, and the box plots.
    let svg = std::fs::read_to_string(plots.join("mall-walk.trajectory.svg")).expect("trajectory");
    for label in [
        "ground truth",
        "zero",
        "pdr",
        "ronin-resnet",
        "res2net-cbam",
        "x (m)",
        "y (m)",
    ] {
        assert!(svg.contains(label), "trajectory plot lacks {label:?}");
    }
    let boxes = std::fs::read_to_string(plots.join("boxplots.svg")).expect("box plots");
    for label in ["ATE (m)", "RTE / leg error (m)", "ronin-resnet"] {
        assert!(boxes.contains(label), "box plots lack {label:?}");
    }
    // The fixes 10 and 30 s apart against each method's error model, as a table and a plot.
    assert!(text.contains("position calibration"), "{text}");
    let calibration = std::fs::read_to_string(plots.join("calibration.svg")).expect("calibration");
    for label in [
        "position within 1 std, waypoint fixes",
        "68 %: calibrated",
        "velocity within k std, dense ground truth",
        "res2net-cbam",
    ] {
        assert!(
            calibration.contains(label),
            "calibration plot lacks {label:?}"
        );
    }
}

#[test]
fn bad_simulation_settings_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let out = out.to_str().unwrap();
    for (args, expect) in [
        (vec!["--carry", "pocket"], "unknown carry mode"),
        (vec!["--duration=-1"], "duration"),
        (vec!["--rate", "5"], "IMU rate"),
        (vec!["--speed-min", "2", "--speed-max", "1"], "speed"),
    ] {
        let mut all = vec!["simulate", "--out", out];
        all.extend(args);
        let o = run(&all);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{all:?}: {err}");
        assert!(err.contains(expect), "{all:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(!Path::new(out).exists(), "{all:?} left a bag behind");
    }
}
