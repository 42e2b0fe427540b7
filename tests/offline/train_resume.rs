//! Training survives interruption: stopping mid-epoch and resuming gives the same loss curve and
//! the same weights as an uninterrupted run with the same seed.

use crate::common;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use burn::prelude::*;
use burn::tensor::Distribution;
use inertial_odometry::nets::inputs::Inputs;
use inertial_odometry::nets::weights::{self, Architecture};
use inertial_odometry::nets::{RoninResNetConfig, TrainDevice, inference_device};
use inertial_odometry::pipeline::PipelineConfig;
use inertial_odometry::train::{Range, TrainConfig, TrainState, train};

/// Training draws dropout masks and initial weights from the device's one random stream, which
/// a second training in the same process would interleave with: the tests take turns.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn link(bag: &Path, dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    std::os::unix::fs::symlink(bag, dir.join(bag.file_name().unwrap())).unwrap();
}

fn config(root: &Path) -> TrainConfig {
    let tyrex = common::tyrex();
    link(
        &tyrex.join("train/Jakob_iPhone5_Dist_Texting"),
        &root.join("train"),
    );
    link(
        &tyrex.join("val/Jakob_iPhone5_NoDist_Texting"),
        &root.join("val"),
    );
    TrainConfig {
        architecture: Architecture::RoninResnet(RoninResNetConfig::new()),
        train_dir: root.join("train"),
        val_dir: root.join("val"),
        epochs: 2,
        epoch_windows: 24,
        batch_size: 8,
        learning_rate: 1e-3,
        adam_epsilon: 1e-5,
        lr_factor: 0.1,
        lr_patience: 10,
        stride: 10,
        val_stride: 400,
        seed: 7,
        pipeline: PipelineConfig::default(),
        init: None,
        // Augmented, so resuming must also replay the augmentation's draws.
        augment_tilt: 0.05,
        augment_clip: 0.5,
        augment_spin: 4.0,
        augment_stretch: 0.2,
        augment_bounce: Some(Range {
            min: 0.25,
            max: 2.0,
        }),
        augment_bounce_floor: Some(0.8),
        augment_gain: 0.1,
        augment_grip: 0.0,
        exclude: Vec::new(),
        keep_epochs: true,
        waypoint_train_dir: None,
        waypoint_val_dir: None,
        leg_weight: 1.0,
        leg_groups: 4,
        legs_per_group: 4,
        heading_weight: 1.0,
        speed_weight: 0.0,
        canonical_yaw: false,
        inputs: Inputs::Imu,
    }
}

fn run(config: &TrainConfig, out: &Path, resume: bool, stop_after: Option<usize>) -> TrainState {
    let stop = Arc::new(AtomicBool::new(false));
    let mut batches = 0;
    let flag = stop.clone();
    train(
        config,
        out,
        resume,
        TrainDevice::Cpu,
        stop,
        &mut |_| {},
        &mut |_, _| {
            batches += 1;
            if Some(batches) == stop_after {
                flag.store(true, Ordering::Relaxed);
            }
        },
    )
    .unwrap()
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn stopped_and_resumed_run_equals_an_uninterrupted_one() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = tempfile::tempdir().unwrap();
    let config = config(root.path());
    let straight = run(&config, &root.path().join("a"), false, None);
    assert_eq!(straight.history.len(), 2);

    // Stop inside the second epoch (3 batches per epoch), then resume.
    let b = root.path().join("b");
    let stopped = run(&config, &b, false, Some(4));
    assert_eq!((stopped.epoch, stopped.batch), (1, 1));
    assert_eq!(stopped.history.len(), 1);
    let resumed = run(&config, &b, true, None);
    assert_eq!(resumed.history.len(), 2);
    for (x, y) in straight.history.iter().zip(&resumed.history) {
        // Identical to the printed precision (and in practice bit for bit).
        assert_eq!(
            format!("{:.6} {:.6} {:.3}", x.train_loss, x.val_loss, x.val_ate),
            format!("{:.6} {:.6} {:.3}", y.train_loss, y.val_loss, y.val_ate)
        );
    }
    // The final weights compute the same velocities.
    let velocities = |dir: &Path| {
        let device = inference_device();
        let record = burn::store::ModuleRecord::load(dir.join("checkpoint.bpk")).unwrap();
        let net = config.architecture.init(&device).load_record(record);
        device.seed(3);
        let x = Tensor::<3>::random([2, 6, 200], Distribution::Normal(0.0, 1.0), &device);
        net.forward(x).into_data().try_to_vec::<f32>().unwrap()
    };
    assert_eq!(velocities(&root.path().join("a")), velocities(&b));
    // Each epoch's weights were kept, loadable as shipped weights, with that epoch's record.
    for dir in [root.path().join("a"), b.clone()] {
        for epoch in [1, 2] {
            let path = dir.join(format!("epochs/ronin-resnet-ep00{epoch}.bpk"));
            let (_, info) = weights::load(&path, "ronin-resnet", &inference_device()).unwrap();
            assert_eq!(info.training["epoch"], epoch, "{}", path.display());
        }
    }

    // Resuming with other settings is refused.
    let mut other = config.clone();
    other.learning_rate = 1e-2;
    let err = train(
        &other,
        &b,
        true,
        TrainDevice::Cpu,
        Arc::new(AtomicBool::new(false)),
        &mut |_| {},
        &mut |_, _| {},
    );
    assert!(err.unwrap_err().to_string().contains("other settings"));
}

#[test]
#[ignore = "full tier: ../shared/data"]
fn fine_tuning_starts_from_the_given_weights_and_trains_them() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = tempfile::tempdir().unwrap();
    let mut config = config(root.path());
    config.epochs = 1;
    config.learning_rate = 0.0;
    // The recording as it is: a pace or a sensor scale the shipped weights were not trained on
    // would blur what the frozen loss shows.
    config.augment_stretch = 0.0;
    config.augment_bounce = None;
    config.augment_gain = 0.0;
    let shipped =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/ronin-resnet.bpk");
    // Both runs read what the shipped weights read (the phone's axes and the step rhythm).
    let info = weights::load_info(&shipped).unwrap();
    config.architecture = info.architecture;
    config.inputs = info.inputs;
    let train_loss = |config: &TrainConfig, dir: &str| {
        run(config, &root.path().join(dir), false, None).history[0].train_loss
    };
    let random = train_loss(&config, "random");
    let tuned = TrainConfig {
        init: Some(shipped.clone()),
        ..config.clone()
    };
    // With a zero learning rate the loss is that of the shipped weights (in training mode, on a
    // bag they were trained on): far below a random network's (0.111 against 0.173 for the
    // weights of 2026-12-25).
    let frozen = train_loss(&tuned, "frozen");
    assert!(frozen < 0.75 * random, "{frozen} vs random {random}");
    // With a learning rate the parameters move: batches after the first see other weights.
    let moving = train_loss(
        &TrainConfig {
            learning_rate: 1e-4,
            ..tuned.clone()
        },
        "moving",
    );
    assert!((moving - frozen).abs() > 1e-7, "{moving} vs {frozen}");
    // Weights of another architecture are refused with the file named.
    let other = TrainConfig {
        init: Some(shipped.with_file_name("res2net-cbam.bpk")),
        ..config.clone()
    };
    let err = refusal(&other, &root.path().join("other"), TrainDevice::Cpu);
    assert!(
        err.contains("res2net-cbam.bpk") && err.contains("ronin-resnet"),
        "{err}"
    );
    // A held-out pattern that leaves no training bag is refused with the folder and pattern.
    let excluded = TrainConfig {
        exclude: vec!["Jakob_iPhone5_Dist".into()],
        ..config.clone()
    };
    let err = refusal(&excluded, &root.path().join("excluded"), TrainDevice::Cpu);
    assert!(
        err.contains("train: every bag left out") && err.contains("Jakob_iPhone5_Dist"),
        "{err}"
    );
    // A build without the cuda feature says how to get one, before reading any bag.
    #[cfg(not(feature = "cuda"))]
    {
        let err = refusal(&config, &root.path().join("gpu"), TrainDevice::Cuda);
        assert!(err.contains("--features cuda"), "{err}");
    }
}

/// The error a fresh run of `config` into `out` on `on` stops with.
fn refusal(config: &TrainConfig, out: &Path, on: TrainDevice) -> String {
    let stop = Arc::new(AtomicBool::new(false));
    train(config, out, false, on, stop, &mut |_| {}, &mut |_, _| {})
        .unwrap_err()
        .to_string()
}

/// Ctrl-C stops `train` with a checkpoint and exit 130, as replay's interrupt: a script must
/// tell a stopped run from a finished one, which `--resume` then ends with exit 0.
#[test]
fn sigint_stops_train_with_a_checkpoint_and_exit_130() {
    let root = tempfile::tempdir().unwrap();
    for dir in ["train", "val"] {
        link(&common::demo(), &root.path().join(dir));
    }
    let out = root.path().join("run");
    let args = |epochs: &str| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_inertial_odometry"));
        cmd.arg("train")
            .args([
                "--network",
                "ronin-tcn",
                "--epoch-windows",
                "8",
                "--batch-size",
                "8",
            ])
            .args(["--val-stride", "400", "--epochs", epochs, "--train-dir"])
            .arg(root.path().join("train"))
            .arg("--val-dir")
            .arg(root.path().join("val"))
            .arg("--out")
            .arg(&out)
            .stderr(std::process::Stdio::piped());
        cmd
    };
    let child = args("10000").spawn().unwrap();
    let log = out.join("train.log");
    // Signalled once it trains, so the stop lands mid-run.
    let started = std::time::Instant::now();
    while !std::fs::read_to_string(&log).is_ok_and(|l| l.contains("epoch ")) {
        assert!(
            started.elapsed().as_secs() < 120,
            "no epoch logged in 2 min"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let done = common::interrupt(child);
    let err = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{err}");
    assert!(err.contains("--resume"), "{err}");
    let state: TrainState =
        serde_json::from_str(&std::fs::read_to_string(out.join("checkpoint.json")).unwrap())
            .unwrap();
    // Resumed with the budget ending one epoch on, the run finishes: exit 0.
    let finish = (state.epoch + 1).to_string();
    let done = args(&finish).arg("--resume").output().unwrap();
    let err = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{err}");
    assert!(err.contains(&format!("trained {finish} epochs")), "{err}");
}
