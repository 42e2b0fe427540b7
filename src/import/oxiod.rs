//! OxIOD (Chen et al., "OxIOD: The Dataset for Deep Inertial Odometry", 2018) sequences: a data
//! folder whose `syn/` holds `imuN.csv` and `viN.csv`, row for row synchronised at 100 Hz.
//!
//! `imuN.csv` columns (iOS CoreMotion): time, attitude roll, pitch, yaw (rad), rotation rate x, y,
//! z (rad/s), gravity x, y, z (g), user acceleration x, y, z (g), magnetic field x, y, z (uT).
//! `viN.csv` (Vicon): time, header (frame counter), translation x, y, z (m), rotation x, y, z, w.
//!
//! - Specific force as Android's `TYPE_ACCELEROMETER` reports it (+9.81 on z lying face up):
//!   CoreMotion's gravity and user acceleration point the other way, so
//!   `a = -(gravity + user_acc) * 9.80665`, as the shared Tyrex bags converted iOS data.
//! - Orientation (the game rotation vector's role): CoreMotion's attitude in its default
//!   `xArbitraryZVertical` frame (no magnetometer), `R = Rz(yaw) Rx(pitch) Ry(roll)`. The import
//!   checks it against the gravity column (which must point along `R^-1 (0, 0, -1)`) and refuses a
//!   sequence where they disagree.
//! - Stamps: row index / 100 Hz from 0 s. The files' time column is printed with five
//!   significant digits (`1.4955e+11` on every row), so it cannot time samples.

use std::path::{Path, PathBuf};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{GROUND_TRUTH_FRAME, ImportError, Recording};
use crate::imu::{GRAVITY, ImuSample};
use crate::msgs;

pub const RATE_HZ: f64 = 100.0;
const IMU_COLUMNS: usize = 16;
const VI_COLUMNS: usize = 9;
/// Largest median angle between the attitude's down and the gravity column, degrees.
const MAX_GRAVITY_DISAGREEMENT_DEG: f64 = 5.0;

/// The sequences of a data folder: `(N, syn/imuN.csv, syn/viN.csv)`, by N.
pub fn sequences(dir: &Path) -> Result<Vec<(u32, PathBuf, PathBuf)>, ImportError> {
    let syn = dir.join("syn");
    let entries = std::fs::read_dir(&syn).map_err(|source| ImportError::Io {
        path: syn.clone(),
        source,
    })?;
    let mut out = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(n) = name
            .strip_prefix("imu")
            .and_then(|r| r.strip_suffix(".csv"))
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        let vi = syn.join(format!("vi{n}.csv"));
        if !vi.is_file() {
            return Err(ImportError::format(
                &entry.path(),
                format!("no vi{n}.csv beside it"),
            ));
        }
        out.push((n, entry.path(), vi));
    }
    out.sort();
    if out.is_empty() {
        return Err(ImportError::format(
            &syn,
            "no imuN.csv: not an OxIOD data folder",
        ));
    }
    Ok(out)
}

/// Rows of numbers; a first line that is not numbers is a header and skipped.
fn read_csv(path: &Path, columns: usize) -> Result<Vec<Vec<f64>>, ImportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ImportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let values: Result<Vec<f64>, _> = line.split(',').map(|v| v.trim().parse()).collect();
        match values {
            Ok(v) if v.len() >= columns => rows.push(v),
            Ok(v) => {
                return Err(ImportError::format(
                    path,
                    format!("line {}: {} columns, expected {columns}", i + 1, v.len()),
                ));
            }
            Err(_) if i == 0 => continue,
            Err(e) => {
                return Err(ImportError::format(path, format!("line {}: {e}", i + 1)));
            }
        }
    }
    Ok(rows)
}

/// CoreMotion's attitude (device -> reference frame) from its Euler angles.
pub fn attitude(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), roll)
}

pub fn read(imu_csv: &Path, vi_csv: &Path) -> Result<Recording, ImportError> {
    let imu = read_csv(imu_csv, IMU_COLUMNS)?;
    let vi = read_csv(vi_csv, VI_COLUMNS)?;
    if imu.len() != vi.len() {
        return Err(ImportError::format(
            imu_csv,
            format!(
                "{} rows but {} has {}: the syn files are synchronised row for row",
                imu.len(),
                vi_csv.display(),
                vi.len()
            ),
        ));
    }
    let mut recording = Recording::default();
    let mut disagreement = Vec::with_capacity(imu.len());
    for (i, (r, v)) in imu.iter().zip(&vi).enumerate() {
        let stamp_ns = (i as f64 * 1e9 / RATE_HZ).round() as i64;
        let orientation = attitude(r[1], r[2], r[3]);
        let gravity = Vector3::new(r[7], r[8], r[9]);
        let user = Vector3::new(r[10], r[11], r[12]);
        let down = orientation.inverse() * Vector3::new(0.0, 0.0, -1.0);
        if let Some(angle) = down.try_normalize(1e-9).and_then(|d| {
            let g = gravity.try_normalize(1e-9)?;
            Some(d.dot(&g).clamp(-1.0, 1.0).acos().to_degrees())
        }) {
            disagreement.push(angle);
        }
        recording.imu.push(ImuSample {
            stamp_ns,
            gyro: Vector3::new(r[4], r[5], r[6]),
            accel: -(gravity + user) * GRAVITY,
            orientation: Some(orientation),
        });
        let position = Vector3::new(v[2], v[3], v[4]);
        let q = Quaternion::new(v[8], v[5], v[6], v[7]);
        if let Some(q) = UnitQuaternion::try_new(q, 1e-9).filter(|q| {
            q.coords
                .iter()
                .chain(position.iter())
                .all(|x| x.is_finite())
        }) {
            recording.ground_truth.push(msgs::PoseStamped::new(
                stamp_ns,
                GROUND_TRUTH_FRAME,
                &position,
                &q,
            ));
        }
    }
    disagreement.sort_by(f64::total_cmp);
    if let Some(median) = disagreement.get(disagreement.len() / 2)
        && *median > MAX_GRAVITY_DISAGREEMENT_DEG
    {
        return Err(ImportError::format(
            imu_csv,
            format!(
                "the attitude columns and the gravity column disagree by {median:.1} degrees \
                 (median): not CoreMotion's roll, pitch, yaw and gravity"
            ),
        ));
    }
    Ok(recording)
}
