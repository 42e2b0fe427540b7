//! `replay` and `eval` on the shared real bags: what the output bag holds and what the metrics say.

use crate::common;

use std::ops::ControlFlow;

use inertial_odometry::bag::Bag;
use inertial_odometry::bag::Topics;
use inertial_odometry::dataset::Sequence;
use inertial_odometry::eval::{EvalConfig, Evaluation, Metrics, evaluate};
use inertial_odometry::msgs::{
    Odometry, Path as PathMsg, PoseStamped, RosMessage, TfMessage, TwistWithCovarianceStamped,
};
use inertial_odometry::params::Params;
use inertial_odometry::pipeline::PipelineConfig;
use inertial_odometry::replay::{OutputOptions, Scoring, replay};
use inertial_odometry::velocity::Method;

#[test]
#[ignore = "full tier: ../shared/data"]
fn replay_writes_odometry_path_and_ground_truth_in_time_order() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let bag = Bag::open(&common::val_bags()[0]).unwrap();
    let params = Params::default();
    let result = replay(
        &bag,
        &Topics::default(),
        params.setup(&[Method::Pdr.into()]).unwrap(),
        &common::keep_estimates(),
        Some(&OutputOptions::new(&out, false)),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    assert!(result.stopped.is_none());
    let estimates = &result.runs[0].estimates;
    // 119.5 s at 20 Hz, less the first window's second.
    assert!(
        (2350..2380).contains(&estimates.len()),
        "{}",
        estimates.len()
    );

    let written = Bag::open(&out).unwrap();
    let topics = written.topics().unwrap();
    let count = |name: &str| topics.iter().find(|t| t.name == name).and_then(|t| t.count);
    assert_eq!(count("/odom"), Some(estimates.len() as u64));
    assert_eq!(
        count("/ground_truth/pose"),
        bag.topics()
            .unwrap()
            .iter()
            .find(|t| t.name == "/ground_truth/pose")
            .unwrap()
            .count
    );
    let paths = count("/path").unwrap();
    assert!((118..=121).contains(&paths), "one path a second: {paths}");

    let mut last_log = 0;
    let mut odoms = Vec::new();
    let mut velocities = Vec::new();
    let mut last_path = None;
    for m in written.messages() {
        let m = m.unwrap();
        assert!(
            m.log_time_ns >= last_log,
            "log times run backwards on {}",
            m.topic()
        );
        last_log = m.log_time_ns;
        match m.topic() {
            "/odom" => odoms.push(Odometry::from_cdr(&m.data).unwrap()),
            "/velocity" => velocities.push(TwistWithCovarianceStamped::from_cdr(&m.data).unwrap()),
            "/path" => last_path = Some(PathMsg::from_cdr(&m.data).unwrap()),
            "/ground_truth/pose" => {
                PoseStamped::from_cdr(&m.data).unwrap();
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(velocities.len(), odoms.len());
    for ((o, v), e) in odoms.iter().zip(&velocities).zip(estimates) {
        // One estimate's own error beside it, smaller than the drift share odom carries.
        assert_eq!(v.header.stamp, o.header.stamp);
        assert_eq!(v.header.frame_id, "base_link");
        assert_eq!(v.twist.twist, o.twist.twist);
        assert!(v.twist.covariance[0] > 0.0 && v.twist.covariance[0] < o.twist.covariance[0]);
        assert_eq!(o.header.stamp.to_nanos(), e.stamp_ns);
        assert_eq!(o.header.frame_id, "odom");
        assert_eq!(o.child_frame_id, "base_link");
        assert_eq!(
            (o.pose.pose.position.x, o.pose.pose.position.y),
            (e.position.x, e.position.y)
        );
        assert!(o.twist.covariance[0] > 0.0 && o.twist.covariance[35] > 0.0);
        // The twist is the world velocity seen from the body: same speed.
        let t = o.twist.twist.linear;
        let body_speed = (t.x * t.x + t.y * t.y + t.z * t.z).sqrt();
        assert!((body_speed - e.velocity.norm()).abs() < 1e-9);
    }
    // The pose variance is the drift integrated since the start: 0 there, then growing.
    assert_eq!(odoms[0].pose.covariance[0], 0.0);
    assert!(
        odoms
            .windows(2)
            .all(|w| w[1].pose.covariance[0] >= w[0].pose.covariance[0])
    );
    assert!(odoms.last().unwrap().pose.covariance[35] > 0.0);
    let path = last_path.unwrap();
    let last = path.poses.last().unwrap();
    let odom = odoms.last().unwrap();
    assert_eq!(
        last.header.stamp, odom.header.stamp,
        "the final path ends at the last odometry"
    );
    assert_eq!(last.pose, odom.pose.pose);
    assert!(path.poses.len() <= params.output.path_max_poses);
}

/// Standing still, the velocity error is the ground truth's own window speed: computed here
/// independently from the ground-truth poses. Replay scores while it reads the bag; scoring its
/// estimates afterwards against the whole ground truth gives the same figures.
#[test]
#[ignore = "full tier: ../shared/data"]
fn zero_method_velocity_error_is_the_ground_truth_speed() {
    let path = &common::val_bags()[1];
    let bag = Bag::open(path).unwrap();
    let scoring = Scoring {
        keep_frames: true,
        ..common::keep_estimates()
    };
    let r = replay(
        &bag,
        &Topics::default(),
        Params::default().setup(&[Method::Zero.into()]).unwrap(),
        &scoring,
        None,
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    let gt = Sequence::load(path, &Topics::default(), &PipelineConfig::default())
        .unwrap()
        .ground_truth;
    let estimates = &r.runs[0].estimates;
    let scored = r.runs[0].evaluation.clone().unwrap().unwrap();
    let e = Evaluation {
        metrics: scored.score.dense().expect("a mocap track is dense"),
        frames: scored.frames,
        pairs: scored.pairs,
        windows: scored.windows,
    };
    let whole = evaluate(estimates, &gt, &EvalConfig::default()).unwrap();
    // The replay also checks the twist deviation zero reports; the rest is the same scoring.
    assert!((0.0..=1.0).contains(&e.metrics.within_std()));
    let untold = Metrics {
        twist_coverage: Default::default(),
        position_coverage: Default::default(),
        ..e.metrics
    };
    assert_eq!(format!("{untold:?}"), format!("{:?}", whole.metrics));
    assert_eq!(e.frames, whole.frames);
    assert_eq!(e.pairs, whole.pairs);
    assert!(!e.pairs.is_empty());
    assert_eq!(e.windows, whole.windows);
    // Scored from the end of the settling time on.
    let settled = estimates[0].span_first_ns + EvalConfig::default().settle_ns();
    let mut sum = 0.0;
    let mut n = 0;
    for est in estimates.iter().filter(|e| e.stamp_ns >= settled) {
        if let (Some(a), Some(b)) = (
            gt.position_at(est.span_first_ns),
            gt.position_at(est.span_last_ns),
        ) {
            let dt = (est.span_last_ns - est.span_first_ns) as f64 * 1e-9;
            sum += ((b - a) / dt).norm_squared();
            n += 1;
        }
    }
    assert!(n > 2000);
    assert!((e.metrics.vel_rmse - (sum / n as f64).sqrt()).abs() < 1e-12);
    assert!(
        e.metrics.vel_rmse > 0.5,
        "a walker moves: {}",
        e.metrics.vel_rmse
    );
    // Never moving, the aligned estimate sits on the first ground-truth position.
    assert!(
        e.frames
            .iter()
            .all(|f| (f.estimate - e.frames[0].estimate).norm() < 1e-12)
    );
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn eval_prints_every_bag_and_writes_the_json() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("val.json");
    let val = common::tyrex().join("val");
    let out = common::run_ok(&[
        "eval",
        val.to_str().unwrap(),
        "--method",
        "zero,pdr",
        "--json",
        json.to_str().unwrap(),
        // method.md's figures below align on the very first frame, as RoNIN does.
        "--settle",
        "0",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("summary over 12 bags"), "{text}");
    let j = common::read_json(&json);
    let bags = j["bags"].as_array().unwrap();
    assert_eq!(bags.len(), 24);
    for b in bags {
        for key in ["ate", "rte", "rte_10s", "vel_rmse"] {
            assert!(b[key].as_f64().unwrap() > 0.0, "{key} in {b}");
        }
    }
    let zero = j["summary"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["method"] == "zero")
        .unwrap();
    // method.md: standing still scores about 2 m ATE, 2.4 m RTE, 2.6 m RTE@10 s, 0.79 m/s on val.
    for (key, expected) in [
        ("ate_mean", 2.0),
        ("rte_mean", 2.4),
        ("rte_10s_mean", 2.6),
        ("vel_rmse_mean", 0.79),
    ] {
        let v = zero[key].as_f64().unwrap();
        assert!((v - expected).abs() < 0.1 * expected, "{key} = {v}");
    }
}

/// Ground truth published as nav_msgs/Odometry scores exactly as the same poses as PoseStamped.
#[test]
fn ground_truth_may_be_odometry() {
    use inertial_odometry::bag::BagWriter;
    use inertial_odometry::msgs::{Imu, PoseWithCovariance};
    let dir = tempfile::tempdir().unwrap();
    let source = Bag::open(&common::demo()).unwrap();
    let converted = dir.path().join("odom_gt.mcap");
    let mut w = BagWriter::create(&converted, false).unwrap();
    let imu = w.add_topic("/imu", Imu::TYPE_NAME).unwrap();
    let gt = w.add_topic("/mocap/odom", Odometry::TYPE_NAME).unwrap();
    for m in source.messages() {
        let m = m.unwrap();
        if m.topic() == "/imu" {
            w.write_raw(imu, m.log_time_ns, &m.data).unwrap();
        } else {
            let p = PoseStamped::from_cdr(&m.data).unwrap();
            let o = Odometry {
                header: p.header,
                child_frame_id: "phone".into(),
                pose: PoseWithCovariance {
                    pose: p.pose,
                    covariance: [0.0; 36],
                },
                twist: inertial_odometry::msgs::TwistWithCovariance {
                    twist: Default::default(),
                    covariance: [0.0; 36],
                },
            };
            w.write(gt, m.log_time_ns, &o).unwrap();
        }
    }
    w.finish().unwrap();
    let score = |bag: &Bag, topics: &Topics| {
        let r = replay(
            bag,
            topics,
            Params::default().setup(&[Method::Pdr.into()]).unwrap(),
            &Scoring::default(),
            None,
            &mut |_| ControlFlow::Continue(()),
        )
        .unwrap();
        common::dense(&r.runs[0])
    };
    let odom_topics = Topics {
        imu: "/imu".into(),
        ground_truth: "/mocap/odom".into(),
    };
    assert_eq!(
        score(&Bag::open(&converted).unwrap(), &odom_topics),
        score(&source, &Topics::default())
    );
}

/// `--ros-args` parameters reach replay as they reach the node.
#[test]
fn ros_args_parameters_apply_to_replay() {
    let dir = tempfile::tempdir().unwrap();
    let bag = common::demo().to_str().unwrap().to_string();
    let count = |stride: &str| {
        let out = dir.path().join(format!("s{stride}"));
        common::run_ok(&[
            "replay",
            &bag,
            "--out",
            out.to_str().unwrap(),
            "--ros-args",
            "-p",
            &format!("pipeline.stride:={stride}"),
            "-p",
            "method:=zero",
        ]);
        common::topic_count(&out, "/odom").unwrap()
    };
    let (ten, twenty) = (count("10"), count("20"));
    assert!(
        (twenty as i64 - (ten as i64 + 1) / 2).abs() <= 1,
        "{ten} vs {twenty}"
    );
}

/// With `output.publish_tf`, the odom -> base_link transform travels beside each odometry
/// message (the node publishes the same on `/tf`).
#[test]
fn tf_is_written_beside_odometry_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let bag = common::demo().to_str().unwrap().to_string();
    let replay_to = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec![
            "replay",
            &bag,
            "--method",
            "pdr",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        common::run_ok(&args);
        out
    };
    let out = replay_to("tf", &["--ros-args", "-p", "output.publish_tf:=true"]);
    let written = Bag::open(&out).unwrap();
    let (mut odoms, mut tfs) = (Vec::new(), Vec::new());
    for m in written.messages() {
        let m = m.unwrap();
        match m.topic() {
            "/odom" => odoms.push(Odometry::from_cdr(&m.data).unwrap()),
            "/tf" => tfs.push(TfMessage::from_cdr(&m.data).unwrap()),
            _ => {}
        }
    }
    assert!(odoms.len() > 2300);
    assert_eq!(odoms.len(), tfs.len());
    for (o, tf) in odoms.iter().zip(&tfs) {
        let t = &tf.transforms[0];
        assert_eq!(t.header, o.header);
        assert_eq!(t.child_frame_id, o.child_frame_id);
        assert_eq!(t.transform.translation.x, o.pose.pose.position.x);
        assert_eq!(t.transform.translation.y, o.pose.pose.position.y);
        assert_eq!(t.transform.rotation, o.pose.pose.orientation);
    }
    // Off by default: no /tf topic at all.
    let plain = replay_to("plain", &[]);
    assert_eq!(common::topic_count(&plain, "/tf"), None);
}

#[test]
fn sigint_during_replay_finalises_the_output_read_so_far() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("partial_run");
    let bag = common::demo();
    // The paper network replays this bag in ~30 s here: a signal after 3 s lands mid-way.
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_inertial_odometry"))
        .args([
            "replay",
            bag.to_str().unwrap(),
            "--method",
            "res2net-cbam",
            "--out",
        ])
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(3));
    let done = common::interrupt(child);
    let err = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    let odom = common::topic_count(&out, "/odom").expect("a finalised bag with /odom");
    assert!(
        (1..2000).contains(&odom),
        "{odom} odometry messages: the bag covers part of the replay"
    );
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("partial_run")]);
}

/// A bag with waypoint fixes (the shipped mall walk) replays, writes its output bag with the
/// fixes copied, and is scored at the fixes; exit 0.
#[test]
fn a_waypoint_bag_is_scored_at_its_fixes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("walk-out");
    let json = dir.path().join("walk.json");
    let bag = common::mall_walk();
    let o = common::run_ok(&[
        "replay",
        bag.to_str().unwrap(),
        "--method",
        "pdr",
        "--out",
        out.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("waypoint ATE m"), "{text}");
    assert_eq!(common::topic_count(&out, "/ground_truth/pose"), Some(8));
    assert!(common::topic_count(&out, "/odom").unwrap() > 900);
    let row = &common::read_json(&json)["bags"][0];
    assert_eq!(row["ground_truth"], "waypoints");
    assert_eq!(row["fixes"], 8);
    // Forced dense, the same fixes (8 s apart) leave nothing to interpolate: a clear error.
    let o = common::run(&[
        "replay",
        bag.to_str().unwrap(),
        "--method",
        "pdr",
        "--ground-truth",
        "dense",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no output overlaps the ground truth"), "{err}");
}
