//! Sensor Logger (Kelvin Choi; iOS and Android) recordings: the export's folder of CSV files, one
//! per sensor (unzip the export first). The format, as its documentation
//! (github.com/tszheichoi/awesome-sensor-logger: README, UNITS, COORDINATES, CROSSPLATFORM) gives
//! it:
//! - Every file has a header line. The column order has changed between app versions, so columns
//!   are found by name. `time` is Unix time in ns; `seconds_elapsed` is ignored (it may be
//!   negative).
//! - `Gyroscope.csv` (`x`, `y`, `z`, rad/s, the same signs on both platforms) gives the samples:
//!   each `/imu` message is one gyroscope sample, and the other sensors are interpolated onto its
//!   stamps (the app samples each sensor on its own clock ticks).
//! - Specific force, gravity included, in m/s^2: Android's `TotalAcceleration.csv` if present,
//!   else `Accelerometer.csv` (gravity removed) plus `Gravity.csv`. iOS reports both the other way
//!   round from Android (gravity along -z lying face up), so an iOS recording is negated unless
//!   `Metadata.csv` says the app standardised it (the "Standardise Units & Frames" setting).
//! - `Orientation.csv` (`qx`, `qy`, `qz`, `qw`; device -> a north-west-up world) is turned into
//!   east-north-up by a 90-degree turn about the vertical and checked against gravity: a
//!   recording whose orientation does not put the specific force upwards is refused. Without the
//!   file the messages carry no orientation, and the node's AHRS orients them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{ImportError, Recording};
use crate::imu::ImuSample;

/// Widest gap across which another sensor is interpolated onto a gyroscope stamp; a gyroscope
/// sample inside a longer gap of that sensor is left out (the pipeline sees a hole).
const MAX_INTERPOLATION_GAP_NS: i64 = 200_000_000;
/// Largest median angle between the specific force turned into the world, averaged over a
/// second, and the vertical, degrees. Averaged, a walk's or a run's accelerations cancel and
/// gravity's reaction is left; a wrong sign or a rotation read the wrong way round is far off.
const MAX_UP_DISAGREEMENT_DEG: f64 = 15.0;
const UP_BLOCK_NS: i64 = 1_000_000_000;

/// What the import found, for its summary line.
#[derive(Debug, Clone)]
pub struct Imported {
    pub recording: Recording,
    pub platform: String,
    /// Gyroscope samples left out: outside the other sensors' span or in their gaps.
    pub left_out: usize,
    /// Rows dropped for a repeated or backward stamp, over all files.
    pub repeated: usize,
}

/// One sensor's rows, sorted by time, repeated stamps dropped.
struct Series {
    time: Vec<i64>,
    values: Vec<Vec<f64>>,
}

/// Reads the export folder `dir`.
pub fn read(dir: &Path) -> Result<Imported, ImportError> {
    let files = files(dir)?;
    let file = |name: &str| files.get(name).cloned();
    let gyro_path = file("gyroscope.csv").ok_or_else(|| {
        ImportError::format(dir, "no Gyroscope.csv: not a Sensor Logger export folder")
    })?;
    let mut repeated = 0;
    let mut series = |path: &Path, columns: &[&str]| -> Result<Series, ImportError> {
        let (s, dropped) = read_series(path, columns)?;
        repeated += dropped;
        Ok(s)
    };
    let xyz = ["x", "y", "z"];
    let gyro = series(&gyro_path, &xyz)?;
    let (platform, standardised) = match file("metadata.csv") {
        Some(path) => metadata(&path)?,
        None => ("android".into(), false),
    };
    let negate = platform == "ios" && !standardised;
    // Specific force as one or two series that add up.
    let force: Vec<Series> = match (
        file("totalacceleration.csv"),
        file("accelerometer.csv"),
        file("gravity.csv"),
    ) {
        (Some(total), _, _) => vec![series(&total, &xyz)?],
        (None, Some(user), Some(gravity)) => vec![series(&user, &xyz)?, series(&gravity, &xyz)?],
        _ => {
            return Err(ImportError::format(
                dir,
                "no TotalAcceleration.csv, nor Accelerometer.csv with Gravity.csv: no \
                 gravity-included acceleration to import",
            ));
        }
    };
    let orientation_path = file("orientation.csv");
    let orientation = match &orientation_path {
        Some(path) => Some(series(path, &["qx", "qy", "qz", "qw"])?),
        None => None,
    };
    let sign = if negate { -1.0 } else { 1.0 };
    // North-west-up -> east-north-up: north is +y, west is -x.
    let enu = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    let mut recording = Recording::default();
    let mut left_out = 0;
    for (&stamp_ns, g) in gyro.time.iter().zip(&gyro.values) {
        let accel = force
            .iter()
            .map(|s| interpolate(s, stamp_ns).map(|v| Vector3::new(v[0], v[1], v[2])))
            .sum::<Option<Vector3<f64>>>();
        let orientation = match &orientation {
            Some(s) => interpolate_rotation(s, stamp_ns).map(|q| Some(enu * q)),
            None => Some(None),
        };
        let (Some(accel), Some(orientation)) = (accel, orientation) else {
            left_out += 1;
            continue;
        };
        recording.imu.push(ImuSample {
            stamp_ns,
            gyro: Vector3::new(g[0], g[1], g[2]),
            accel: accel * sign,
            orientation,
        });
    }
    if recording.imu.is_empty() {
        return Err(ImportError::format(
            dir,
            "no gyroscope sample falls where every other sensor has data",
        ));
    }
    if let Some(path) = &orientation_path {
        check_up(&recording, path)?;
    }
    Ok(Imported {
        recording,
        platform,
        left_out,
        repeated,
    })
}

/// The folder's CSV files by lower-case name (the app's names vary in case between documents).
fn files(dir: &Path) -> Result<HashMap<String, PathBuf>, ImportError> {
    let entries = std::fs::read_dir(dir).map_err(|source| ImportError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    Ok(entries
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().to_lowercase(), e.path()))
        .filter(|(name, _)| name.ends_with(".csv"))
        .collect())
}

fn read_text(path: &Path) -> Result<String, ImportError> {
    std::fs::read_to_string(path).map_err(|source| ImportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The header's column index of each of `names`.
fn columns(path: &Path, header: &str, names: &[&str]) -> Result<Vec<usize>, ImportError> {
    let header: Vec<String> = header
        .split(',')
        .map(|c| c.trim().trim_matches('"').to_lowercase())
        .collect();
    names
        .iter()
        .map(|name| {
            header.iter().position(|c| c == name).ok_or_else(|| {
                ImportError::format(
                    path,
                    format!("no column `{name}` in the header ({})", header.join(",")),
                )
            })
        })
        .collect()
}

/// `time` and `names` of every row, in time order; rows with a repeated or backward stamp are
/// dropped and counted.
fn read_series(path: &Path, names: &[&str]) -> Result<(Series, usize), ImportError> {
    let text = read_text(path)?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| ImportError::format(path, "empty file"))?;
    let mut wanted = vec!["time"];
    wanted.extend_from_slice(names);
    let index = columns(path, header, &wanted)?;
    let mut rows: Vec<(i64, Vec<f64>)> = Vec::new();
    for (i, line) in lines {
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        let cell = |k: usize| {
            cells.get(index[k]).copied().ok_or_else(|| {
                ImportError::format(path, format!("line {}: too few columns", i + 1))
            })
        };
        let time = cell(0)?;
        // ns since 1970 need all 19 digits: read as an integer, or else as a float (exported
        // through a spreadsheet).
        let time = time
            .parse::<i64>()
            .ok()
            .or_else(|| time.parse::<f64>().ok().map(|t| t.round() as i64))
            .ok_or_else(|| {
                ImportError::format(path, format!("line {}: time {time:?} is no number", i + 1))
            })?;
        let values = (1..wanted.len())
            .map(|k| {
                let c = cell(k)?;
                c.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        ImportError::format(
                            path,
                            format!("line {}: {} {c:?} is no finite number", i + 1, wanted[k]),
                        )
                    })
            })
            .collect::<Result<Vec<f64>, _>>()?;
        rows.push((time, values));
    }
    rows.sort_by_key(|(t, _)| *t);
    let before = rows.len();
    rows.dedup_by_key(|(t, _)| *t);
    let dropped = before - rows.len();
    if rows.is_empty() {
        return Err(ImportError::format(path, "no data rows"));
    }
    let (time, values) = rows.into_iter().unzip();
    Ok((Series { time, values }, dropped))
}

/// The platform (`ios` or `android`) and whether the app standardised iOS values to Android's
/// conventions, from `Metadata.csv`'s first row.
fn metadata(path: &Path) -> Result<(String, bool), ImportError> {
    let text = read_text(path)?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let (Some(header), Some(row)) = (lines.next(), lines.next()) else {
        return Err(ImportError::format(path, "no header and row"));
    };
    let names: Vec<String> = header.split(',').map(|c| c.trim().to_lowercase()).collect();
    let cells: Vec<&str> = row.split(',').map(str::trim).collect();
    let value = |name: &str| {
        names
            .iter()
            .position(|n| n == name)
            .and_then(|i| cells.get(i))
            .map(|v| v.to_lowercase())
    };
    let platform = value("platform")
        .filter(|p| p == "ios" || p == "android")
        .ok_or_else(|| ImportError::format(path, "no platform ios or android"))?;
    let standardised = value("standardisation").is_some_and(|v| v == "true" || v == "1");
    Ok((platform, standardised))
}

/// `s` at `t`: a row's values at its own time, else linear between its neighbours; None outside
/// its span or across a wide gap.
fn interpolate(s: &Series, t: i64) -> Option<Vec<f64>> {
    let (i, j, w) = bracket(&s.time, t)?;
    Some(
        s.values[i]
            .iter()
            .zip(&s.values[j])
            .map(|(a, b)| a + (b - a) * w)
            .collect(),
    )
}

/// The quaternion series `s` (x, y, z, w) at `t`, by slerp.
fn interpolate_rotation(s: &Series, t: i64) -> Option<UnitQuaternion<f64>> {
    let (i, j, w) = bracket(&s.time, t)?;
    let q = |v: &[f64]| UnitQuaternion::try_new(Quaternion::new(v[3], v[0], v[1], v[2]), 1e-6);
    let (a, b) = (q(&s.values[i])?, q(&s.values[j])?);
    Some(a.try_slerp(&b, w, 1e-9).unwrap_or(a))
}

/// The rows `i <= j` around `t` and `t`'s share of the way from one to the other: `i == j` where
/// a row is at `t`; None outside the rows' span or where they are too far apart.
fn bracket(time: &[i64], t: i64) -> Option<(usize, usize, f64)> {
    let j = time.partition_point(|&x| x < t);
    if time.get(j) == Some(&t) {
        return Some((j, j, 0.0));
    }
    let i = j.checked_sub(1)?;
    let (a, b) = (time[i], *time.get(j)?);
    if b - a > MAX_INTERPOLATION_GAP_NS {
        return None;
    }
    Some((i, j, (t - a) as f64 / (b - a) as f64))
}

/// Refuses an orientation that does not turn the specific force upwards (each second's mean,
/// the median over the seconds), as a quaternion of the other convention or a wrong sign would
/// not. (Lying flat, the two conventions differ only in the yaw's sense, which this cannot see.)
fn check_up(recording: &Recording, path: &Path) -> Result<(), ImportError> {
    let mut blocks: Vec<(i64, Vector3<f64>)> = Vec::new();
    for s in &recording.imu {
        let Some(q) = s.orientation else { continue };
        let block = s.stamp_ns.div_euclid(UP_BLOCK_NS);
        match blocks.last_mut() {
            Some((b, sum)) if *b == block => *sum += q * s.accel,
            _ => blocks.push((block, q * s.accel)),
        }
    }
    let mut angles: Vec<f64> = blocks
        .iter()
        .filter_map(|(_, sum)| {
            let up = sum.try_normalize(1e-9)?;
            Some(up.z.clamp(-1.0, 1.0).acos().to_degrees())
        })
        .collect();
    angles.sort_by(f64::total_cmp);
    match angles.get(angles.len() / 2) {
        Some(median) if *median > MAX_UP_DISAGREEMENT_DEG => Err(ImportError::format(
            path,
            format!(
                "the orientation turns the specific force {median:.0} degrees away from up \
                 (median): not Sensor Logger's device -> world quaternion, or the platform in \
                 Metadata.csv is wrong"
            ),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(time: &[i64], values: &[f64]) -> Series {
        Series {
            time: time.to_vec(),
            values: values.iter().map(|v| vec![*v]).collect(),
        }
    }

    #[test]
    fn interpolation_stays_inside_the_span_and_its_narrow_gaps() {
        let s = series(
            &[0, 10_000_000, 410_000_000, 420_000_000],
            &[0.0, 1.0, 5.0, 6.0],
        );
        assert_eq!(interpolate(&s, 5_000_000), Some(vec![0.5]));
        assert_eq!(interpolate(&s, 10_000_000), Some(vec![1.0]));
        assert_eq!(interpolate(&s, 420_000_000), Some(vec![6.0]));
        assert_eq!(interpolate(&s, 200_000_000), None, "a 0.4 s gap");
        assert_eq!(interpolate(&s, -1), None);
        assert_eq!(interpolate(&s, 420_000_001), None);
        assert_eq!(interpolate(&series(&[0], &[1.0]), 0), Some(vec![1.0]));
    }
}
