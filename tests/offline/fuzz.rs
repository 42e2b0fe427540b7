//! A bounded random-input harness (seeded, so a failure names the case that reproduces it): CDR
//! decoding of every message type, MCAP reading of damaged bags, and the pipeline fed arbitrary
//! IMU sequences. Nothing may panic; what decodes must be usable, what fails must say so.
//!
//! `IO_FUZZ_CASES` (default 300) sets the cases per target; the note of each run reports them.

use crate::common;

use std::ops::ControlFlow;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;

use inertial_odometry::bag::Bag;
use inertial_odometry::bag::Topics;
use inertial_odometry::imu::ImuSample;
use inertial_odometry::msgs::{Imu, Odometry, Path as PathMsg, PoseStamped, RosMessage, TfMessage};
use inertial_odometry::params::Params;
use inertial_odometry::pipeline::{Pipeline, PipelineConfig};
use inertial_odometry::replay::replay;
use inertial_odometry::rng::Rng;
use inertial_odometry::velocity::Method;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

fn cases() -> u64 {
    std::env::var("IO_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300)
}

/// Runs `case` for every seed, reporting the first seed that panics.
fn each_case(name: &str, mut case: impl FnMut(&mut Rng)) {
    let n = cases();
    for seed in 0..n {
        let mut rng = Rng::new(seed, 0xF022, 0);
        let outcome = catch_unwind(AssertUnwindSafe(|| case(&mut rng)));
        assert!(outcome.is_ok(), "{name}: case {seed} panicked");
    }
    println!("{name}: {n} cases, no panic");
}

/// A few damaging edits of `bytes`: flipped bytes, overwritten runs, a truncation.
fn mutate(bytes: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for _ in 0..1 + rng.below(4) {
        if b.is_empty() {
            break;
        }
        match rng.below(3) {
            0 => {
                let i = rng.below(b.len());
                b[i] ^= 1 << rng.below(8);
            }
            1 => {
                let i = rng.below(b.len());
                let end = (i + 1 + rng.below(16)).min(b.len());
                for x in &mut b[i..end] {
                    *x = rng.next_u64() as u8;
                }
            }
            _ => b.truncate(rng.below(b.len())),
        }
    }
    b
}

fn random_bytes(rng: &mut Rng, max: usize) -> Vec<u8> {
    (0..rng.below(max)).map(|_| rng.next_u64() as u8).collect()
}

/// Decodes `bytes` as `M`; whatever decodes re-encodes and decodes to the same message.
fn decode<M: RosMessage + PartialEq + std::fmt::Debug>(bytes: &[u8]) {
    if let Ok(m) = M::from_cdr(bytes) {
        let again = M::from_cdr(&m.to_cdr()).expect("a decoded message re-encodes");
        // NaN payloads compare unequal to themselves; compare their encodings instead.
        assert_eq!(again.to_cdr(), m.to_cdr());
    }
}

fn sample_messages() -> (Imu, PoseStamped, Odometry, PathMsg, TfMessage) {
    let bag = Bag::open(&common::val_bags()[0]).unwrap();
    let mut imu = None;
    let mut pose = None;
    for m in bag.messages() {
        let m = m.unwrap();
        match m.topic() {
            "/imu" if imu.is_none() => imu = Imu::from_cdr(&m.data).ok(),
            "/ground_truth/pose" if pose.is_none() => pose = PoseStamped::from_cdr(&m.data).ok(),
            _ => {}
        }
        if imu.is_some() && pose.is_some() {
            break;
        }
    }
    let pose = pose.unwrap();
    let odom = Odometry {
        header: pose.header.clone(),
        child_frame_id: "base_link".into(),
        pose: inertial_odometry::msgs::PoseWithCovariance {
            pose: pose.pose,
            covariance: [0.1; 36],
        },
        twist: inertial_odometry::msgs::TwistWithCovariance {
            twist: Default::default(),
            covariance: [0.2; 36],
        },
    };
    let path = PathMsg {
        header: pose.header.clone(),
        poses: vec![pose.clone(); 3],
    };
    let tf = TfMessage::default();
    (imu.unwrap(), pose, odom, path, tf)
}

#[test]
#[ignore = "full tier: minutes of fuzzing"]
fn cdr_decoding_never_panics_on_damaged_or_random_payloads() {
    let (imu, pose, odom, path, tf) = sample_messages();
    let valid = [
        imu.to_cdr(),
        pose.to_cdr(),
        odom.to_cdr(),
        path.to_cdr(),
        tf.to_cdr(),
    ];
    each_case("cdr", |rng| {
        let bytes = if rng.below(4) == 0 {
            random_bytes(rng, 600)
        } else {
            mutate(&valid[rng.below(valid.len())], rng)
        };
        decode::<Imu>(&bytes);
        decode::<PoseStamped>(&bytes);
        decode::<Odometry>(&bytes);
        decode::<PathMsg>(&bytes);
        decode::<TfMessage>(&bytes);
    });
}

#[test]
#[ignore = "full tier: minutes of fuzzing"]
fn damaged_mcap_files_read_to_an_error_never_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small.mcap");
    common::run_ok(&[
        "simulate",
        "--out",
        small.to_str().unwrap(),
        "--duration",
        "3",
        "--rate",
        "50",
    ]);
    let original = std::fs::read(&small).unwrap();
    let params = Params::default();
    let damaged = dir.path().join("damaged.mcap");
    let (mut opened, mut read_to_end) = (0, 0);
    each_case("mcap", |rng| {
        std::fs::write(&damaged, mutate(&original, rng)).unwrap();
        let Ok(bag) = Bag::open(Path::new(&damaged)) else {
            return;
        };
        opened += 1;
        // Every message until the damage, then one error and nothing more.
        let mut errors = 0;
        for m in bag.messages() {
            if m.is_err() {
                errors += 1;
            }
        }
        assert!(errors <= 1, "the reader went on after an error");
        if let Ok(result) = replay(
            &bag,
            &Topics::default(),
            params.setup(&[Method::Pdr.into()]).unwrap(),
            &common::keep_estimates(),
            None,
            &mut |_| ControlFlow::Continue(()),
        ) {
            if result.stopped.is_none() {
                read_to_end += 1;
            }
            for run in &result.runs {
                assert!(
                    run.estimates
                        .iter()
                        .all(|e| e.position.iter().all(|v| v.is_finite()))
                );
            }
        }
    });
    println!("mcap: {opened} damaged files opened, {read_to_end} replayed to their end");
}

/// Values that drivers really send now and then.
fn wild(rng: &mut Rng) -> f64 {
    match rng.below(12) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => -f64::INFINITY,
        3 => 0.0,
        4 => 1e300,
        5 => 19.6133,
        _ => rng.normal() * 5.0,
    }
}

#[test]
#[ignore = "full tier: minutes of fuzzing"]
fn the_pipeline_takes_arbitrary_imu_sequences() {
    let params = Params::default();
    each_case("pipeline", |rng| {
        let config = PipelineConfig {
            orientation_source: match rng.below(3) {
                0 => inertial_odometry::pipeline::OrientationSource::Message,
                1 => inertial_odometry::pipeline::OrientationSource::Ahrs,
                _ => inertial_odometry::pipeline::OrientationSource::Auto,
            },
            batch: 1 + rng.below(8),
            ..PipelineConfig::default()
        };
        let method = if rng.below(2) == 0 {
            Method::Zero
        } else {
            Method::Pdr
        };
        let mut pipeline = Pipeline::new(&config, params.source(&method.into()).unwrap());
        let mut out = Vec::new();
        let mut stamp: i64 = rng.below(1 << 20) as i64 * 1_000_000_000;
        for _ in 0..rng.below(3000) {
            stamp = match rng.below(50) {
                0 => stamp.saturating_sub(rng.below(1_000_000_000_000) as i64), // clock back
                1 => stamp.saturating_add(rng.below(10_000_000_000) as i64),    // a hole
                2 => stamp,                                                     // a duplicate
                3 => i64::MAX - rng.below(1000) as i64,                         // absurd stamps
                4 => i64::MIN + rng.below(1000) as i64,
                _ => stamp.saturating_add(1_000_000 + rng.below(20_000_000) as i64),
            };
            let quaternion = Quaternion::new(wild(rng), wild(rng), wild(rng), wild(rng));
            let orientation = match rng.below(6) {
                0 => None,
                1 => Some(UnitQuaternion::new_unchecked(quaternion)),
                _ => Some(UnitQuaternion::from_euler_angles(
                    rng.normal(),
                    rng.normal(),
                    rng.normal(),
                )),
            };
            let s = ImuSample {
                stamp_ns: stamp,
                gyro: Vector3::new(wild(rng), wild(rng), wild(rng)),
                accel: Vector3::new(wild(rng), wild(rng), 9.8 + wild(rng)),
                orientation,
            };
            pipeline.push(&s, &mut out);
        }
        pipeline.finish(&mut out);
        for e in &out {
            assert!(
                e.position
                    .iter()
                    .chain(e.velocity.iter())
                    .all(|v| v.is_finite()),
                "non-finite output {e:?}"
            );
        }
    });
}

/// What each libFuzzer target (`fuzz/`, `scripts/fuzz.sh`) does with an input, compiled here on
/// stable so the fast tier reruns the inputs that once crashed one.
#[path = "../../fuzz/src/lib.rs"]
mod fuzz_targets;

/// Every kept crash input (`tests/fuzz-regressions/TARGET/`), and a few empty, tiny and random
/// inputs, through every coverage-guided target's entry point: no panic.
#[test]
fn fuzz_targets_survive_kept_crashes_and_trivial_inputs() {
    let kept = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let mut rng = Rng::new(7, 0xF022, 1);
    let mut trivial: Vec<Vec<u8>> = vec![vec![], vec![0], vec![0xff; 4], vec![0xff; 64]];
    trivial.extend((0..8).map(|_| random_bytes(&mut rng, 256)));
    for (name, target) in fuzz_targets::TARGETS {
        let mut inputs: Vec<(String, Vec<u8>)> = trivial
            .iter()
            .enumerate()
            .map(|(i, b)| (format!("trivial {i}"), b.clone()))
            .collect();
        if let Ok(dir) = std::fs::read_dir(kept.join(name)) {
            for entry in dir {
                let path = entry.unwrap().path();
                inputs.push((path.display().to_string(), std::fs::read(&path).unwrap()));
            }
        }
        for (what, data) in &inputs {
            let outcome = catch_unwind(AssertUnwindSafe(|| target(data)));
            assert!(outcome.is_ok(), "{name}: {what} panicked");
        }
    }
}
