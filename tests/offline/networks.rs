//! Networks as velocity sources: weights files, their errors, and a replay through a network.

use crate::common;

use std::path::Path;

use burn::prelude::*;
use burn::tensor::Distribution;
use inertial_odometry::nets::inputs::Inputs;
use inertial_odometry::nets::weights::{self, Architecture, WeightsInfo};
use inertial_odometry::nets::{Res2NetCbamConfig, RoninResNetConfig, inference_device};

/// Weights of `arch` drawn at random from `seed`, with no measured error.
fn save_random(arch: Architecture, path: &Path, seed: u64) {
    let device = inference_device();
    device.seed(seed);
    let net = arch.init(&device);
    let info = WeightsInfo {
        architecture: arch,
        training: serde_json::Value::Null,
        velocity_error: None,
        canonical_yaw: false,
        inputs: Inputs::Imu,
    };
    weights::save(&net, &info, path).unwrap();
}

fn params_file(dir: &Path, ronin: &Path, paper: &Path) -> std::path::PathBuf {
    let p = dir.join("params.yaml");
    std::fs::write(
        &p,
        format!(
            // Random weights carry no measured error, so the twist deviation is given.
            "inertial_odometry:\n  ros__parameters:\n    output: {{velocity_std: 0.5}}\n    weights:\n      ronin_resnet: {}\n      res2net_cbam: {}\n",
            ronin.display(),
            paper.display()
        ),
    )
    .unwrap();
    p
}

#[test]
fn half_precision_weights_load_back_close_to_the_original() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ronin-resnet.bpk");
    let arch = Architecture::RoninResnet(RoninResNetConfig::new());
    let device = inference_device();
    device.seed(11);
    let net = arch.init(&device);
    let info = WeightsInfo {
        architecture: arch,
        training: serde_json::json!({"note": "random"}),
        velocity_error: None,
        canonical_yaw: false,
        inputs: Inputs::Imu,
    };
    weights::save(&net, &info, &path).unwrap();
    // f16 storage: about half the f32 size (4.6 M parameters).
    let size = std::fs::metadata(&path).unwrap().len();
    assert!((9_000_000..10_000_000).contains(&size), "{size} bytes");
    let (loaded, _) = weights::load(&path, "ronin-resnet", &device).unwrap();
    let x = Tensor::<3>::random([64, 6, 200], Distribution::Normal(0.0, 1.0), &device);
    let a = net.forward(x.clone());
    let b = loaded.forward(x);
    // Judged over the batch, not per element: single outputs near zero make relative
    // per-element tolerances flaky, while what matters is the velocity error in m/s.
    let rms = |t: Tensor<2>| t.powf_scalar(2.0).mean().sqrt().into_scalar::<f32>();
    let (scale, diff) = (rms(a.clone()), rms(a.clone() - b.clone()));
    let worst = (a - b).abs().max().into_scalar::<f32>();
    assert!(scale > 0.1, "random net output scale {scale}");
    assert!(diff < 0.01 * scale, "rms diff {diff} vs output rms {scale}");
    assert!(worst < 0.01, "largest difference {worst} m/s");
}

#[test]
fn missing_or_mismatched_weights_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let ronin = dir.path().join("ronin.bpk");
    save_random(
        Architecture::RoninResnet(RoninResNetConfig::new()),
        &ronin,
        11,
    );
    let bag = common::demo().to_str().unwrap().to_string();

    let missing = dir.path().join("nothing.bpk");
    let params = params_file(dir.path(), &missing, &ronin);
    let p = params.to_str().unwrap();
    let o = common::run(&["replay", &bag, "--method", "ronin-resnet", "--params", p]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1));
    assert!(err.contains("nothing.bpk: weights file not found"), "{err}");

    // RoNIN weights where the paper network's should be.
    let o = common::run(&["replay", &bag, "--method", "res2net-cbam", "--params", p]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("the weights are for ronin-resnet, not res2net-cbam"),
        "{err}"
    );

    // A description that claims another layout than the tensors hold.
    let forged = dir.path().join("forged.bpk");
    std::fs::copy(&ronin, &forged).unwrap();
    let info = WeightsInfo {
        architecture: Architecture::RoninResnet(RoninResNetConfig::new().with_fc_dim(256)),
        training: serde_json::Value::Null,
        velocity_error: None,
        canonical_yaw: false,
        inputs: Inputs::Imu,
    };
    std::fs::write(
        weights::info_path(&forged),
        serde_json::to_string(&info).unwrap(),
    )
    .unwrap();
    let params = params_file(dir.path(), &forged, &ronin);
    let o = common::run(&[
        "replay",
        &bag,
        "--method",
        "ronin-resnet",
        "--params",
        params.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("does not match its architecture"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_network_drives_the_same_replay_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let paper = dir.path().join("paper.bpk");
    // Small paper-net layout so the test stays quick; the pipeline does not care.
    save_random(
        Architecture::Res2netCbam(Res2NetCbamConfig::new().with_layers([1, 1, 1, 1])),
        &paper,
        11,
    );
    let params = params_file(dir.path(), &paper, &paper);
    let bag = common::demo().to_str().unwrap().to_string();
    let replay = |batch: &str| {
        let out_bag = dir.path().join(format!("out{batch}"));
        let json = dir.path().join(format!("r{batch}.json"));
        common::run_ok(&[
            "replay",
            &bag,
            "--method",
            "res2net-cbam",
            "--params",
            params.to_str().unwrap(),
            "--out",
            out_bag.to_str().unwrap(),
            "--batch",
            batch,
            "--json",
            json.to_str().unwrap(),
        ]);
        assert!(common::topic_count(&out_bag, "/odom").unwrap() > 2300);
        common::read_json(&json)["bags"][0].clone()
    };
    // One window per call (as the node runs) and batches of 64 agree to float rounding.
    let (single, batched) = (replay("1"), replay("64"));
    assert_eq!(single["frames"], batched["frames"]);
    for key in ["ate", "rte", "vel_rmse"] {
        let (a, b) = (
            single[key].as_f64().unwrap(),
            batched[key].as_f64().unwrap(),
        );
        assert!((a - b).abs() <= 1e-4 * a.abs(), "{key}: {a} vs {b}");
    }
}

/// The weights shipped in models/ load into their architectures and produce finite velocities,
/// with the validation error that sets the odometry covariance.
#[test]
fn shipped_weights_load_and_run() {
    use inertial_odometry::align::AlignedSample;
    use inertial_odometry::nets::source::{Inference, NetworkSource};
    use inertial_odometry::resample::Window;
    use inertial_odometry::sources::WeightsPaths;
    use inertial_odometry::velocity::{Method, VelocitySource};
    use nalgebra::{UnitQuaternion, Vector3};
    let paths = WeightsPaths::default();
    let samples: Vec<AlignedSample> = (0..200)
        .map(|i| AlignedSample {
            stamp_ns: i * 5_000_000,
            gyro: Vector3::new(0.0, 0.0, 0.1),
            accel: Vector3::new(0.3, 0.0, 9.81),
            orientation: UnitQuaternion::identity(),
        })
        .collect();
    // Every method the weights table names, so a network added to it is checked too.
    for method in Method::ALL {
        let Some(path) = paths.of(&method.into()) else {
            continue;
        };
        let name = method.name();
        let mut source = NetworkSource::load(&path, name, Inference::default()).unwrap();
        let error = source
            .info()
            .velocity_error
            .expect("measured velocity error");
        assert!(error.rmse > 0.0 && error.std_x > 0.0 && error.std_y > 0.0);
        // The weights' own window error, with the drift measured for them in
        // models/velocity-error.json.
        let measured = source.measured_error().expect("a measured error");
        assert_eq!(measured.rmse, error.rmse, "{name}");
        assert_eq!(
            measured.drift,
            inertial_odometry::velocity::measured(method).and_then(|e| e.drift),
            "{name}"
        );
        assert!(measured.drift.is_some(), "{name}");
        let v = source.velocity(&Window {
            samples: &samples,
            index: 0,
        });
        assert!(
            v.x.is_finite() && v.y.is_finite() && v.norm() < 10.0,
            "{name}: {v}"
        );
    }
}

/// bf16 products (the default where the CPU has AVX512_BF16) must not change what the node
/// publishes by more than a small share of the networks' own error. This runs on every CPU:
/// where the hardware lacks bf16 the products are emulated (`Precision::Bf16`), so a weights
/// change cannot pass unchecked on an AVX2 machine.
///
/// Per window the bound is direct: pooled over all 12 Tyrex val bags, the velocity may move by
/// at most 5 cm/s and by 1 cm/s RMS, against the networks' own window error of 0.37-0.38 m/s
/// RMS (measured 2026-12-24, emulated: at most 1.5 / 2.0 cm/s, RMS 0.20 / 0.35 cm/s, for
/// RoNIN-ResNet / the paper network). The ATE and RTE of one bag integrate those differences
/// over minutes and move by chance (up to 1.3 % here; 4 % for one bag's RTE in hardware with
/// single passes), so they are bounded where a user reads them, as means over the val bags:
/// within 2 % of f32's (measured: under 0.1 %; the table is in `docs/performance.md`). Where the
/// hardware runs, the emulation must reproduce it: per window within a tenth of bf16's own
/// RMS effect, since the two differ only in the order of f32 sums.
#[test]
#[ignore = "full tier: ../shared/data"]
fn bf16_products_keep_the_shipped_networks_output() {
    use inertial_odometry::bag::Bag;
    use inertial_odometry::bag::Topics;
    use inertial_odometry::nets::sgemm::{Kernel, Precision};
    use inertial_odometry::nets::source::{Inference, Runner};
    use inertial_odometry::params::Params;
    use inertial_odometry::pipeline::PipelineConfig;
    use inertial_odometry::replay::{Run, replay};
    use inertial_odometry::velocity::Method;
    let methods = [Method::RoninResnet.into(), Method::Res2netCbam.into()];
    let run = |bag: &Bag, precision: Precision, kernel: Runner| -> Vec<Run> {
        // The node's defaults, so what is compared is what it publishes, but for batches of
        // 64 windows as replay runs them (the same outputs to float rounding, 10 times faster).
        let defaults = Params::default();
        let params = Params {
            inference: Inference {
                precision,
                kernel,
                ..defaults.inference
            },
            pipeline: PipelineConfig {
                batch: 64,
                ..defaults.pipeline
            },
            ..defaults
        };
        replay(
            bag,
            &Topics::default(),
            params.setup(&methods).unwrap(),
            &common::keep_estimates(),
            None,
            &mut |_| std::ops::ControlFlow::Continue(()),
        )
        .unwrap()
        .runs
    };
    let default = Inference::default().kernel;
    let Runner::Engine(kernel) = default else {
        panic!("the default runner is the engine")
    };
    let hardware = !Precision::Bf16.emulates_bf16(kernel);
    let how = if hardware { "in hardware" } else { "emulated" };
    let differences = |a: &Run, f: &Run| -> Vec<f64> {
        assert_eq!(a.estimates.len(), f.estimates.len());
        a.estimates
            .iter()
            .zip(&f.estimates)
            .map(|(a, f)| (a.velocity - f.velocity).norm())
            .collect()
    };
    let rms = |d: &[f64]| (d.iter().map(|d| d * d).sum::<f64>() / d.len() as f64).sqrt();
    let mut bags: Vec<_> = std::fs::read_dir(common::tyrex().join("val"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    bags.sort();
    assert_eq!(bags.len(), 12);
    // Per network: the window differences, and (ATE, RTE) of bf16 and of f32, per bag.
    let mut windows = vec![Vec::new(); methods.len()];
    let mut scores = vec![Vec::new(); methods.len()];
    for (i, path) in bags.iter().enumerate() {
        let bag = Bag::open(path).unwrap();
        let (bf16, exact) = (
            run(&bag, Precision::Bf16, default),
            run(&bag, Precision::F32, default),
        );
        for (n, (a, f)) in bf16.iter().zip(&exact).enumerate() {
            let d = differences(a, f);
            let (ma, mf) = (common::dense(a), common::dense(f));
            eprintln!(
                "{:<40} {:<13} window max {:.4} rms {:.4} m/s, ATE {:.3} / {:.3}, RTE {:.3} / {:.3} m (bf16 / f32)",
                path.file_name().unwrap().to_string_lossy(),
                a.method,
                d.iter().copied().fold(0.0, f64::max),
                rms(&d),
                ma.ate,
                mf.ate,
                ma.rte,
                mf.rte
            );
            windows[n].extend(d);
            scores[n].push([ma.ate, mf.ate, ma.rte, mf.rte]);
        }
        // Where the hardware runs, the emulation (the same products on the AVX2 kernel) stands
        // in for it on the first bag.
        if i == 0 && hardware && Kernel::Avx2.available() {
            let emulated = run(&bag, Precision::Bf16, Runner::Engine(Kernel::Avx2));
            for ((h, e), f) in bf16.iter().zip(&emulated).zip(&exact) {
                let (off, effect) = (rms(&differences(h, e)), rms(&differences(h, f)));
                eprintln!(
                    "{}: emulated against hardware bf16 rms {off:.5}, bf16 against f32 {effect:.5} m/s",
                    h.method
                );
                assert!(off <= 0.1 * effect, "{}: {off} vs {effect}", h.method);
            }
        }
    }
    for (n, method) in methods.iter().enumerate() {
        let d = &windows[n];
        let (worst, rms) = (d.iter().copied().fold(0.0, f64::max), rms(d));
        let mean = |k: usize| scores[n].iter().map(|s| s[k]).sum::<f64>() / bags.len() as f64;
        let [ate, ate_f32, rte, rte_f32] = [0, 1, 2, 3].map(mean);
        eprintln!(
            "{method} over {} windows of {} bags, bf16 {how}: window max {worst:.4} rms {rms:.4} m/s; mean ATE {ate:.3} / {ate_f32:.3}, RTE {rte:.3} / {rte_f32:.3} m (bf16 / f32)",
            d.len(),
            bags.len()
        );
        assert!(d.len() > 12 * 2000);
        assert!(
            worst < 0.05 && rms < 0.01,
            "{method}: worst {worst} rms {rms} m/s"
        );
        for (name, x, y) in [("ATE", ate, ate_f32), ("RTE", rte, rte_f32)] {
            assert!(
                (x - y).abs() <= 0.02 * y,
                "{method}: mean {name} {x} vs {y}"
            );
        }
    }
}

/// The yaw ensemble turns with its input: a window turned by a quarter turn gives the velocity
/// turned by a quarter turn (exactly, up to float rounding), which a single pass of a shipped
/// network does not (its output carries a bias fixed in the window's frame). Weights marked
/// canonical run one pass on the window turned onto its canonical heading, equivariant to any
/// turn.
#[test]
fn the_yaw_ensemble_and_canonical_weights_are_equivariant_where_a_single_pass_is_not() {
    use inertial_odometry::align::AlignedSample;
    use inertial_odometry::nets::sgemm::Precision;
    use inertial_odometry::nets::source::{Inference, NetworkSource, YawMode};
    use inertial_odometry::resample::Window;
    use inertial_odometry::sources::WeightsPaths;
    use inertial_odometry::velocity::VelocitySource;
    use nalgebra::{UnitComplex, UnitQuaternion, Vector3};
    let mut rng = inertial_odometry::rng::Rng::new(3, 4, 5);
    let mut noise = |scale: f64| Vector3::from_fn(|_, _| scale * rng.normal());
    let walk: Vec<AlignedSample> = (0..200)
        .map(|i| {
            let t = i as f64 / 200.0;
            let step = (std::f64::consts::TAU * 1.8 * t).sin();
            AlignedSample {
                stamp_ns: i * 5_000_000,
                gyro: Vector3::new(0.3 * step, 0.2, 0.1) + noise(0.05),
                accel: Vector3::new(1.5 * step, 0.4 * step, 9.81 + 2.0 * step) + noise(0.2),
                orientation: UnitQuaternion::identity(),
            }
        })
        .collect();
    let turned = |turn: UnitComplex<f64>| -> Vec<AlignedSample> {
        // The whole phone turns with the window: its IMU and, for weights that read them, its axes.
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn.angle());
        walk.iter()
            .map(|s| AlignedSample {
                gyro: yaw * s.gyro,
                accel: yaw * s.accel,
                orientation: yaw * s.orientation,
                ..*s
            })
            .collect()
    };
    let paths = WeightsPaths::default();
    let shipped = paths.resolve(&paths.ronin_resnet);
    let mismatch = |path: &Path, yaw_ensemble: usize, turn: UnitComplex<f64>| {
        let inference = Inference {
            precision: Precision::F32,
            yaw_ensemble,
            yaw_mode: YawMode::Each,
            ..Inference::default()
        };
        let mut source = NetworkSource::load(path, "ronin-resnet", inference).unwrap();
        let v = source.velocity(&Window {
            samples: &walk,
            index: 0,
        });
        let w = source.velocity(&Window {
            samples: &turned(turn),
            index: 0,
        });
        assert!(v.norm() > 0.05, "{v}");
        (turn * v - w).norm()
    };
    let quarter = UnitComplex::new(std::f64::consts::FRAC_PI_2);
    let (single, ensemble) = (
        mismatch(&shipped, 1, quarter),
        mismatch(&shipped, 4, quarter),
    );
    assert!(ensemble < 1e-4, "ensemble off by {ensemble} m/s");
    assert!(single > 1e-3, "single pass off by only {single} m/s");

    // The cycled ensemble spends the same turns on consecutive windows (by their index): over
    // four repeats of one window it averages to the window's own ensemble.
    let mut each = NetworkSource::load(
        &shipped,
        "ronin-resnet",
        Inference {
            precision: Precision::F32,
            yaw_mode: YawMode::Each,
            ..Inference::default()
        },
    )
    .unwrap();
    let mut cycle = NetworkSource::load(
        &shipped,
        "ronin-resnet",
        Inference {
            precision: Precision::F32,
            ..Inference::default()
        },
    )
    .unwrap();
    let window = |index| Window {
        samples: &walk,
        index,
    };
    let mut passes = Vec::new();
    cycle.velocities(&[0, 1, 2, 3].map(window), &mut passes);
    let mean = passes.iter().sum::<nalgebra::Vector2<f64>>() / 4.0;
    let off = (mean - each.velocity(&window(0))).norm();
    assert!(off < 1e-5, "cycle off the ensemble by {off} m/s");
    assert!((passes[0] - passes[1]).norm() > 1e-3, "the turns differ");
    assert_eq!((cycle.span(), each.span()), (4, 1));

    let dir = tempfile::tempdir().unwrap();
    let canonical = dir.path().join("canonical.bpk");
    std::fs::copy(&shipped, &canonical).unwrap();
    let mut info = weights::load_info(&shipped).unwrap();
    info.canonical_yaw = true;
    std::fs::write(
        weights::info_path(&canonical),
        serde_json::to_string(&info).unwrap(),
    )
    .unwrap();
    for yaw in [0.3, 1.0, -2.5] {
        let off = mismatch(&canonical, 4, UnitComplex::new(yaw));
        assert!(
            off < 1e-4,
            "canonical weights off by {off} m/s at {yaw} rad"
        );
    }
}

/// The sequence networks (RoNIN's and IONet) run through replay like the others, and `blend` mixes two weights
/// files into one that carries its measured error (small layouts: the behaviour, not the size).
#[test]
fn sequence_networks_replay_and_blend() {
    use inertial_odometry::nets::{IoNetConfig, RoninLstmConfig, RoninTcnConfig};
    let dir = tempfile::tempdir().unwrap();
    let save = |arch: Architecture, name: &str, seed: u64| {
        let path = dir.path().join(name);
        save_random(arch, &path, seed);
        path
    };
    let lstm = || Architecture::RoninLstm(RoninLstmConfig::new().with_hidden(8).with_layers(1));
    let (a, b) = (save(lstm(), "a.bpk", 1), save(lstm(), "b.bpk", 2));
    let tcn = save(
        Architecture::RoninTcn(RoninTcnConfig::new().with_channels(vec![8, 4])),
        "tcn.bpk",
        3,
    );
    let ionet = save(
        Architecture::Ionet(IoNetConfig::new().with_hidden(8).with_layers(1)),
        "ionet.bpk",
        4,
    );
    let mixed = dir.path().join("mixed.bpk");
    let demo = common::demo();
    let demo = demo.to_str().unwrap();
    let blend = |extra: &[&str]| {
        let mut args = vec![
            "blend",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--t",
            "0.5",
            "--val-dir",
            demo,
            "--out",
            mixed.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        common::run(&args)
    };
    let o = blend(&[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("t 0.5: val loss"));
    let info = weights::load_info(&mixed).unwrap();
    let error = info
        .velocity_error
        .expect("measured on the demo's dense track");
    assert!(error.windows > 0 && error.rmse > 0.0, "{error:?}");
    assert_eq!(info.training["interpolated"]["t"], serde_json::json!(0.5));
    let again = blend(&[]);
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("--overwrite"),
        "an existing output is kept"
    );
    let wrong = common::run(&[
        "blend",
        a.to_str().unwrap(),
        tcn.to_str().unwrap(),
        "--t",
        "0.5",
        "--out",
        dir.path().join("x.bpk").to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&wrong.stderr)
            .contains("the weights are for ronin-tcn, not ronin-lstm"),
        "{}",
        String::from_utf8_lossy(&wrong.stderr)
    );

    let params = dir.path().join("params.yaml");
    std::fs::write(
        &params,
        format!(
            "inertial_odometry:\n  ros__parameters:\n    output: {{velocity_std: 0.5}}\n    weights:\n      ronin_lstm: {}\n      ronin_tcn: {}\n      ionet: {}\n",
            mixed.display(),
            tcn.display(),
            ionet.display()
        ),
    )
    .unwrap();
    for method in ["ronin-lstm", "ronin-tcn", "ionet"] {
        let o = common::run_ok(&[
            "replay",
            demo,
            "--method",
            method,
            "--params",
            params.to_str().unwrap(),
        ]);
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains(method) && text.contains("ATE"), "{text}");
    }

    // Two weights files of one network side by side, each labelled as named.
    let (a_label, b_label) = (
        format!("ronin-lstm@{}", a.display()),
        format!("ronin-lstm@{}", b.display()),
    );
    let tum = tempfile::tempdir().unwrap();
    let o = common::run_ok(&[
        "eval",
        demo,
        "--method",
        &format!("{a_label},{b_label}"),
        "--params",
        params.to_str().unwrap(),
        "--tum",
        tum.path().to_str().unwrap(),
    ]);
    // Their trajectories side by side too, the weights' paths flattened into the file names.
    for label in [&a_label, &b_label] {
        let name = format!("demo.{}.tum", label.replace('/', "_"));
        assert!(tum.path().join(&name).is_file(), "no {name}");
    }
    let text = String::from_utf8_lossy(&o.stdout);
    let summary = |label: &str| {
        // The summary row: "LABEL  mean / median ...".
        text.lines()
            .find(|l| l.starts_with(label) && l.contains(" / "))
            .unwrap_or_else(|| panic!("no {label} row in {text}"))
            .split_whitespace()
            .nth(1)
            .unwrap()
            .to_string()
    };
    assert_ne!(summary(&a_label), summary(&b_label), "{text}");
    let o = common::run(&["eval", demo, "--method", "pdr@x.bpk"]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("only a network takes @WEIGHTS"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `eval` over paper networks placed differently prints the Table I ablation, each run labelled
/// with the placement its weights record.
#[test]
fn eval_ranks_the_paper_networks_cbam_placements() {
    let dir = tempfile::tempdir().unwrap();
    let placed = |p: &str| {
        let path = dir.path().join(format!("{p}.bpk"));
        let config = Res2NetCbamConfig::new()
            .with_layers([1, 1, 1, 1])
            .with_cbam(p.parse().unwrap());
        save_random(Architecture::Res2netCbam(config), &path, 11);
        format!("res2net-cbam@{}", path.display())
    };
    let (p1, p3) = (placed("p1"), placed("p3"));
    let params = params_file(dir.path(), Path::new("unused.bpk"), Path::new("unused.bpk"));
    let walk = common::mall_walk();
    let o = common::run_ok(&[
        "eval",
        walk.to_str().unwrap(),
        "--method",
        &format!("pdr,{p1},{p3}"),
        "--params",
        params.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&o.stdout);
    let table = text
        .split("CBAM placement (Table I")
        .nth(1)
        .and_then(|t| t.split("\n\n").next())
        .unwrap_or_else(|| panic!("no ablation in {text}"));
    for (placement, label) in [("p1", &p1), ("p3", &p3)] {
        let line = table
            .lines()
            .find(|l| l.starts_with(placement))
            .unwrap_or_else(|| panic!("no {placement} row in {table}"));
        assert!(
            line.contains(label.as_str()) && (line.contains("(1)") || line.contains("(2)")),
            "{line}"
        );
    }
    assert!(!table.contains("pdr"), "{table}");
}

/// A crowd's batch changes no stream's output: windows of three streams pooled through one
/// shared network, at whatever moments they come due together, give each stream what its own
/// pipeline gives, within 1e-5 m/s, on every kernel path this CPU has, burn's included, and in
/// both yaw ensemble modes.
#[test]
fn pooled_streams_get_what_each_stream_gets_alone() {
    use inertial_odometry::nets::source::{Inference, NetworkSource, Runner, YawMode};
    use inertial_odometry::pipeline::{Estimate, Pipeline, PipelineConfig};
    use inertial_odometry::sources::WeightsPaths;
    use inertial_odometry::velocity::VelocitySource;
    let streams: Vec<_> = (0..3).map(|seed| simulated(seed, 4.0)).collect();
    let config = PipelineConfig::default();
    let alone = |source: &NetworkSource| -> Vec<Vec<Estimate>> {
        streams
            .iter()
            .map(|samples| {
                let mut p = Pipeline::new(&config, source.share().unwrap());
                let mut out = Vec::new();
                for s in samples {
                    p.push(s, &mut out);
                }
                out
            })
            .collect()
    };
    let pooled = |source: &NetworkSource| -> Vec<Vec<Estimate>> {
        let mut pipelines: Vec<Pipeline> = (0..streams.len())
            .map(|_| Pipeline::new(&config, source.share().unwrap()))
            .collect();
        let mut outs = vec![Vec::new(); streams.len()];
        let mut shared = source.share().unwrap();
        let longest = streams.iter().map(Vec::len).max().unwrap();
        for i in 0..longest {
            for ((p, out), samples) in pipelines.iter_mut().zip(outs.iter_mut()).zip(&streams) {
                if let Some(s) = samples.get(i) {
                    p.gather(s, out);
                }
            }
            if i % 13 == 0 {
                let mut crowd: Vec<(&mut Pipeline, &mut Vec<Estimate>)> =
                    pipelines.iter_mut().zip(outs.iter_mut()).collect();
                Pipeline::finish_pooled(shared.as_mut(), &mut crowd);
            }
        }
        for (p, out) in pipelines.iter_mut().zip(outs.iter_mut()) {
            p.finish(out);
        }
        outs
    };
    let runners = runners();
    let paths = WeightsPaths::default();
    for (name, file) in [
        ("ronin-resnet", &paths.ronin_resnet),
        ("res2net-cbam", &paths.res2net_cbam),
    ] {
        for &kernel in &runners {
            for yaw_mode in [YawMode::Cycle, YawMode::Each] {
                // The paper network once per kernel: it is the slow one.
                if name == "res2net-cbam" && (yaw_mode == YawMode::Each || kernel == Runner::Burn) {
                    continue;
                }
                let inference = Inference {
                    kernel,
                    yaw_mode,
                    ..Inference::default()
                };
                let source = NetworkSource::load(&paths.resolve(file), name, inference).unwrap();
                let (want, got) = (alone(&source), pooled(&source));
                for (want, got) in want.iter().zip(&got) {
                    assert_eq!(want.len(), got.len());
                    assert!(want.len() > 50, "{}", want.len());
                    for (a, b) in want.iter().zip(got) {
                        assert_eq!(a.stamp_ns, b.stamp_ns);
                        let off = (a.velocity - b.velocity).norm();
                        assert!(off <= 1e-5, "{name} {kernel} {yaw_mode}: {off} m/s");
                        assert!((a.position - b.position).norm() <= 1e-5, "{name} {kernel}");
                    }
                }
            }
        }
    }
}

/// A simulated walk's IMU stream, `duration` s.
fn simulated(seed: u64, duration: f64) -> Vec<inertial_odometry::imu::ImuSample> {
    use inertial_odometry::sim::{Event, SimConfig, SimError, simulate};
    let config = SimConfig {
        seed,
        duration,
        ..SimConfig::default()
    };
    let mut out = Vec::new();
    simulate::<SimError>(&config, |e| {
        if let Event::Imu(m) = e {
            out.push((&m).into());
        }
        Ok(())
    })
    .unwrap();
    out
}

/// Every kernel path this CPU has, and burn's.
fn runners() -> Vec<inertial_odometry::nets::source::Runner> {
    use inertial_odometry::nets::sgemm::Kernel;
    use inertial_odometry::nets::source::Runner;
    let mut runners: Vec<Runner> = [Kernel::Avx512, Kernel::Avx2, Kernel::Portable]
        .into_iter()
        .filter(|k| k.available())
        .map(Runner::Engine)
        .collect();
    runners.push(Runner::Burn);
    runners
}

/// IMU-only weights written before weights files named their inputs load as `imu`, and widened
/// to the phone's axes (what `train --inputs imu-axes --init` starts from) they compute the same
/// function, whatever the axes hold, on every kernel path and burn's: a fine-tune starts exactly
/// from the weights it widens, and the replay pipeline serves 15 channels as it serves 6.
/// Widening a network of more channels than asked is refused.
#[test]
fn imu_weights_widened_to_the_phone_axes_start_from_the_same_function() {
    use inertial_odometry::nets::source::{Inference, NetworkSource};
    use inertial_odometry::pipeline::{Estimate, Pipeline, PipelineConfig};
    let dir = tempfile::tempdir().unwrap();
    let imu = dir.path().join("imu.bpk");
    save_random(Architecture::RoninResnet(RoninResNetConfig::new()), &imu, 7);
    let mut old: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(weights::info_path(&imu)).unwrap()).unwrap();
    old.as_object_mut().unwrap().remove("inputs").unwrap();
    std::fs::write(weights::info_path(&imu), old.to_string()).unwrap();
    let info = weights::load_info(&imu).unwrap();
    assert_eq!(info.inputs, Inputs::Imu);
    let axes = info
        .architecture
        .with_channels_in(Inputs::ImuAxes.channels());
    let device = inference_device();
    let widened = weights::load_trainable(&imu, &axes, &device).unwrap();
    let path = dir.path().join("ronin-resnet.bpk");
    let widened_info = WeightsInfo {
        architecture: axes.clone(),
        inputs: Inputs::ImuAxes,
        ..info
    };
    weights::save(&widened, &widened_info, &path).unwrap();
    let config = PipelineConfig::default();
    let samples = simulated(5, 6.0);
    let run = |file: &Path, inference: Inference| -> (Inputs, Vec<Estimate>) {
        let source = NetworkSource::load(file, "ronin-resnet", inference).unwrap();
        let inputs = source.info().inputs;
        let mut p = Pipeline::new(&config, Box::new(source));
        let mut out = Vec::new();
        for s in &samples {
            p.push(s, &mut out);
        }
        p.finish(&mut out);
        (inputs, out)
    };
    for kernel in runners() {
        let inference = Inference {
            kernel,
            ..Inference::default()
        };
        let (old, want) = run(&imu, inference);
        let (new, got) = run(&path, inference);
        assert_eq!((old, new), (Inputs::Imu, Inputs::ImuAxes));
        assert!(want.len() >= 100, "{}", want.len());
        assert_eq!(want.len(), got.len());
        for (a, b) in want.iter().zip(&got) {
            let off = (a.velocity - b.velocity).norm();
            assert!(off <= 1e-5, "{kernel}: {off} m/s");
        }
    }
    let err = weights::load_trainable(&path, &info.architecture, &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("15 input channels, more than the 6"), "{err}");
    // A description whose inputs do not match its tensors' channels is refused at load.
    let forged = WeightsInfo {
        inputs: Inputs::Imu,
        ..widened_info
    };
    std::fs::write(
        weights::info_path(&path),
        serde_json::to_string(&forged).unwrap(),
    )
    .unwrap();
    let err = NetworkSource::load(&path, "ronin-resnet", Inference::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("takes 15 input channels, but its inputs (imu) are 6"),
        "{err}"
    );
}
