//! RoNIN (Herath et al., ICRA 2020; github.com/Sachini/ronin) sequences: a folder with
//! `data.hdf5` and `info.json`.
//!
//! Read as RoNIN's own loader (`source/data_glob_speed.py`) reads them: `synced/time` (s, device
//! clock), `synced/gyro` (Android `TYPE_GYROSCOPE`, bias-compensated by the OS, rad/s),
//! `synced/acce` (`TYPE_ACCELEROMETER`, gravity included, m/s^2; corrected as
//! `imu_acce_scale * (acce - imu_acce_bias)` when `info.json` has both), `synced/game_rv` (w, x, y,
//! z), all at 200 Hz; ground truth `pose/tango_pos` (m) and `pose/tango_ori` (w, x, y, z) of the
//! Tango phone, turned into the IMU phone's orientation with `info.json`'s `start_calibration`
//! (`tango_ori * start_calibration`, RoNIN's `rot_imu_to_tango`). Frames before `start_frame` are
//! skipped, as RoNIN does.

use std::path::Path;

use hdf5_reader::Hdf5File;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{GROUND_TRUTH_FRAME, ImportError, Recording};
use crate::imu::ImuSample;
use crate::msgs;

/// `info.json` fields the loader uses (all optional).
#[derive(Debug, Default, serde::Deserialize)]
struct Info {
    start_frame: Option<usize>,
    imu_acce_bias: Option<[f64; 3]>,
    imu_acce_scale: Option<[f64; 3]>,
    start_calibration: Option<[f64; 4]>,
}

/// Deflate, the strongest filter HDF5 files carry, expands data at most about 1032-fold: a
/// dataset whose shape claims more than that is damaged, and is refused before its buffer is
/// allocated.
const MAX_EXPANSION: u64 = 1032;

/// The opened `data.hdf5`, with its size on disk.
struct Hdf5<'a> {
    file: Hdf5File,
    path: &'a Path,
    bytes: u64,
}

impl Hdf5<'_> {
    /// A float64 dataset as rows of `columns` values.
    fn rows(&self, name: &str, columns: usize) -> Result<Vec<f64>, ImportError> {
        let err = |m: String| ImportError::format(self.path, format!("{name}: {m}"));
        let dataset = self.file.dataset(name).map_err(|e| err(e.to_string()))?;
        let shape = dataset.shape().to_vec();
        let expected = if columns == 1 {
            shape.len() == 1 || (shape.len() == 2 && shape[1] == 1)
        } else {
            shape.len() == 2 && shape[1] == columns as u64
        };
        if !expected {
            return Err(err(format!("shape {shape:?}, expected N x {columns}")));
        }
        let n = shape
            .iter()
            .try_fold(1u64, |n, &d| n.checked_mul(d))
            .filter(|n| n.saturating_mul(8) <= self.bytes.saturating_mul(MAX_EXPANSION))
            .ok_or_else(|| {
                err(format!(
                    "shape {shape:?} is more than a {}-byte file can hold",
                    self.bytes
                ))
            })?;
        let mut values = vec![0.0; n as usize];
        dataset
            .read_into::<f64>(&mut values)
            .map_err(|e| err(e.to_string()))?;
        Ok(values)
    }
}

/// A w, x, y, z quaternion; `None` when zero or not finite.
fn quaternion(wxyz: &[f64]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    q.coords
        .iter()
        .all(|v| v.is_finite())
        .then(|| UnitQuaternion::try_new(q, 1e-9))
        .flatten()
}

fn vector(xyz: &[f64]) -> Vector3<f64> {
    Vector3::new(xyz[0], xyz[1], xyz[2])
}

pub fn read(dir: &Path) -> Result<Recording, ImportError> {
    let h5 = dir.join("data.hdf5");
    if !h5.is_file() {
        return Err(ImportError::format(
            dir,
            "no data.hdf5: not a RoNIN sequence folder",
        ));
    }
    let info_path = dir.join("info.json");
    let info: Info = match std::fs::read_to_string(&info_path) {
        Ok(text) => serde_json::from_str(&text)
            .map_err(|e| ImportError::format(&info_path, e.to_string()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Info::default(),
        Err(source) => {
            return Err(ImportError::Io {
                path: info_path,
                source,
            });
        }
    };
    let file = Hdf5 {
        file: Hdf5File::open(&h5).map_err(|e| ImportError::format(&h5, e.to_string()))?,
        path: &h5,
        bytes: std::fs::metadata(&h5)
            .map_err(|source| ImportError::Io {
                path: h5.clone(),
                source,
            })?
            .len(),
    };
    let time = file.rows("synced/time", 1)?;
    let gyro = file.rows("synced/gyro", 3)?;
    let acce = file.rows("synced/acce", 3)?;
    let game_rv = file.rows("synced/game_rv", 4)?;
    let position = file.rows("pose/tango_pos", 3)?;
    let tango_ori = file.rows("pose/tango_ori", 4)?;
    let n = time.len();
    for (name, len) in [
        ("synced/gyro", gyro.len() / 3),
        ("synced/acce", acce.len() / 3),
        ("synced/game_rv", game_rv.len() / 4),
        ("pose/tango_pos", position.len() / 3),
        ("pose/tango_ori", tango_ori.len() / 4),
    ] {
        if len != n {
            return Err(ImportError::format(
                &h5,
                format!("{name} has {len} rows, synced/time {n}"),
            ));
        }
    }
    let scale = vector(&info.imu_acce_scale.unwrap_or([1.0; 3]));
    let bias = vector(&info.imu_acce_bias.unwrap_or([0.0; 3]));
    let imu_to_tango = info
        .start_calibration
        .as_ref()
        .map_or(Some(UnitQuaternion::identity()), |q| quaternion(q))
        .ok_or_else(|| ImportError::format(&info_path, "start_calibration is not a rotation"))?;
    let mut recording = Recording::default();
    for i in info.start_frame.unwrap_or(0)..n {
        let stamp_ns = (time[i] * 1e9).round() as i64;
        recording.imu.push(ImuSample {
            stamp_ns,
            gyro: vector(&gyro[3 * i..]),
            accel: (vector(&acce[3 * i..]) - bias).component_mul(&scale),
            orientation: quaternion(&game_rv[4 * i..]),
        });
        let p = vector(&position[3 * i..]);
        if let Some(q) = quaternion(&tango_ori[4 * i..]).filter(|_| p.iter().all(|v| v.is_finite()))
        {
            recording.ground_truth.push(msgs::PoseStamped::new(
                stamp_ns,
                GROUND_TRUTH_FRAME,
                &p,
                &(q * imu_to_tango),
            ));
        }
    }
    Ok(recording)
}
