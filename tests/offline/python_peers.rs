//! Our bags and metrics checked by public Python tools: rosbags, mcap-ros2-support and evo
//! (installed into .venv by scripts/setup-python.sh).

use crate::common;

use std::process::Command;

fn python(args: &[&str]) -> serde_json::Value {
    let out = Command::new(common::python())
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{args:?}\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON from the script")
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-12)
}

#[test]
#[ignore = "full tier: the Python peers (.venv) and ../shared/data"]
fn ate_and_rte_agree_with_evo_ape_and_evo_rpe() {
    let dir = tempfile::tempdir().unwrap();
    for bag in common::val_bags() {
        let name = bag.file_name().unwrap().to_str().unwrap();
        let json = dir.path().join(format!("{name}.json"));
        let tum = dir.path().join("tum");
        common::run_ok(&[
            "replay",
            bag.to_str().unwrap(),
            "--method",
            "pdr",
            "--tum",
            tum.to_str().unwrap(),
            "--json",
            json.to_str().unwrap(),
        ]);
        let ours = common::read_json(&json);
        let ours = &ours["bags"][0];
        let gt = tum.join(format!("{name}.gt.tum"));
        let est = tum.join(format!("{name}.pdr.tum"));
        // 20 outputs per second: 60 s and 10 s horizons.
        let evo = python(&[
            common::python_script("evo_metrics.py").to_str().unwrap(),
            gt.to_str().unwrap(),
            est.to_str().unwrap(),
            "1200",
            "200",
        ]);
        for (what, mine, theirs) in [
            ("ATE", &ours["ate"], &evo["ape_rmse"]),
            ("RTE", &ours["rte"], &evo["rpe_rmse"]["1200"]),
            ("RTE@10s", &ours["rte_10s"], &evo["rpe_rmse"]["200"]),
        ] {
            let (mine, theirs) = (mine.as_f64().unwrap(), theirs.as_f64().unwrap());
            assert!(
                relative(mine, theirs) < 1e-3,
                "{name} {what}: ours {mine}, evo {theirs}"
            );
        }
    }
}

#[test]
#[ignore = "full tier: the Python peers (.venv) and ../shared/data"]
fn replay_output_opens_in_rosbags_mcap_ros2_and_evo() {
    let dir = tempfile::tempdir().unwrap();
    let out_bag = dir.path().join("replayed");
    let bag = &common::val_bags()[2];
    common::run_ok(&[
        "replay",
        bag.to_str().unwrap(),
        "--method",
        "pdr",
        "--out",
        out_bag.to_str().unwrap(),
    ]);
    let seen = python(&[
        common::python_script("check_bag.py").to_str().unwrap(),
        out_bag.to_str().unwrap(),
    ]);
    let ours = inertial_odometry::bag::Bag::open(&out_bag).unwrap();
    let topics = ours.topics().unwrap();
    for t in topics {
        let n = t.count.unwrap();
        assert!(n > 0);
        assert_eq!(seen["rosbags"][&t.name], n, "rosbags on {}", t.name);
        assert_eq!(seen["mcap_ros2"][&t.name], n, "mcap-ros2 on {}", t.name);
        assert_eq!(seen["rosbags_types"][&t.name], t.type_name.as_str());
    }
    let odom = topics
        .iter()
        .find(|t| t.name == "/odom")
        .unwrap()
        .count
        .unwrap();
    let gt = topics
        .iter()
        .find(|t| t.name == "/ground_truth/pose")
        .unwrap()
        .count
        .unwrap();
    assert_eq!(seen["evo_traj"]["poses"], serde_json::json!([odom, gt]));
}

/// The fusion check (scripts/fusion_check.py, filterpy's EKF) on the 43 ILC val walks: fusing one
/// fix every 30 s with the published twist covariance, the held-back fixes are closer than with
/// the constant covariance published before the error model, and their NEES lies within half to
/// twice the 2 a calibrated filter gives (measured on the weights of 2026-12-25: NEES 1.43
/// against 4.57 for the constant; 2.168 against 2.195 m, f32 products 2.170 against 2.198 m).
/// One floor alone does not hold it: on F3's 19 walks the constant is 0.07 m closer.
#[test]
#[ignore = "full tier: the Python peers (.venv) and ../shared/data"]
fn an_ekf_fusing_the_twist_with_sparse_fixes_trusts_the_published_covariance() {
    let ilc = common::tyrex().join("../ilc/val");
    let dir = tempfile::tempdir().unwrap();
    let mut bags = Vec::new();
    for entry in std::fs::read_dir(&ilc).unwrap() {
        let bag = entry.unwrap().path();
        let name = bag.file_name().unwrap().to_str().unwrap().to_string();
        let out = dir.path().join(&name);
        common::run_ok(&[
            "replay",
            bag.to_str().unwrap(),
            "--method",
            "ronin-resnet",
            "--out",
            out.to_str().unwrap(),
        ]);
        bags.push(out.to_str().unwrap().to_string());
    }
    assert_eq!(bags.len(), 43);
    // The constant: the shipped ronin-resnet's window error s (its weights' pooled window RMSE
    // over sqrt 2), the twist deviation it published before.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let weights = common::read_json(&root.join("models/ronin-resnet.json"));
    let rmse = weights["velocity_error"]["rmse"].as_f64().unwrap();
    let constant = format!("{:.3}", rmse * std::f64::consts::FRAC_1_SQRT_2);
    let script = root.join("scripts/fusion_check.py");
    let mut args = vec![
        script.to_str().unwrap(),
        "--constant-std",
        &constant,
        "--json",
        "-",
    ];
    args.extend(bags.iter().map(String::as_str));
    let j = python(&args);
    let (published, constant) = (&j["published"], &j["constant"]);
    assert!(published["fixes"].as_u64().unwrap() > 150, "{j}");
    let error = |c: &serde_json::Value| c["mean_error_m"].as_f64().unwrap();
    assert!(error(published) < error(constant), "{j}");
    let nees = published["mean_nees"].as_f64().unwrap();
    assert!((1.0..=4.0).contains(&nees), "{j}");
    assert!(constant["mean_nees"].as_f64().unwrap() > 4.0, "{j}");
}
