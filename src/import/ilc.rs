//! Indoor Location Competition 2.0 traces (github.com/location-competition/indoor-location-
//! competition-20; Kaggle's "Indoor Location & Navigation" traces share the format), converted as
//! the shared `ilc` bags were (see their README and manifest).
//!
//! A trace is tab-separated `unix_ms TYPE_x values...` lines; `#` lines are the header and footer
//! (site, floor, phone, sensors). Lines are not in time order (the last waypoint often comes at the
//! end) and some stamps repeat: each stream is sorted and keeps the first line of a stamp.
//!
//! - `/imu`: one message per `TYPE_GYROSCOPE` sample (OS-calibrated, rad/s), `TYPE_ACCELEROMETER`
//!   (calibrated, gravity included) interpolated linearly onto its stamps. The `_UNCALIBRATED`
//!   streams repeat stale values, and `TYPE_ROTATION_VECTOR` leans on the magnetometer, so the
//!   orientation comes from the built-in 6-axis AHRS (the shared bags': x-io Fusion, gain 0.5).
//! - `/ground_truth/pose`: `TYPE_WAYPOINT x y` (m on the floor map), z = 0, identity orientation.
//! - Stamps: the unix ms as ns.
//! - Only the longest IMU part without holes over 0.2 s is kept, and only when it holds at least 4
//!   waypoints (within 0.5 s of it) and its messages span at least 20 s: the shared bags' rule,
//!   which left out a third of the competition's traces.

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use nalgebra::{UnitQuaternion, Vector3};

use super::{GROUND_TRUTH_FRAME, ImportError, Recording};
use crate::ahrs::{Ahrs, AhrsConfig};
use crate::imu::ImuSample;
use crate::msgs;

const GYRO: &str = "TYPE_GYROSCOPE";
const ACCEL: &str = "TYPE_ACCELEROMETER";
const WAYPOINT: &str = "TYPE_WAYPOINT";

const HOLE_MAX_MS: i64 = 200;
const WAYPOINT_TOLERANCE_MS: i64 = 500;
const MIN_WAYPOINTS: usize = 4;
const MIN_DURATION_MS: i64 = 20_000;
/// The latest stamp a ROS header carries (signed 32-bit seconds), ms.
const MAX_STAMP_MS: i64 = i32::MAX as i64 * 1000;

/// A trace read and cut to the part its bag keeps.
#[derive(Debug, Clone)]
pub struct Trace {
    /// The bag's name: `<site>_<floor>_<trace id>`, as the shared bags are named.
    pub name: String,
    pub recording: Recording,
    pub summary: Summary,
}

/// What the import left out, for the command to report.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    /// Data lines without a stamp and type, or whose gyro, accelerometer or waypoint values are
    /// not finite numbers.
    pub unparsable_lines: usize,
    /// Lines that repeat a stamp of their stream, per type.
    pub duplicate_stamps_dropped: BTreeMap<&'static str, usize>,
    /// Gyro samples without accelerometer samples around them (at the ends, or in an
    /// accelerometer hole).
    pub without_accel: usize,
    /// IMU holes over 0.2 s.
    pub holes: usize,
    /// IMU samples and waypoints outside the part kept.
    pub imu_cut: usize,
    pub waypoints_cut: usize,
    /// Span of the IMU part kept, and of all the trace's IMU, s.
    pub kept_s: f64,
    pub imu_s: f64,
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "kept {:.1} s of {:.1} s of IMU", self.kept_s, self.imu_s)?;
        if self.imu_cut + self.waypoints_cut > 0 {
            write!(
                f,
                ", cut {} IMU samples and {} waypoints ({} holes over {} s)",
                self.imu_cut,
                self.waypoints_cut,
                self.holes,
                HOLE_MAX_MS as f64 / 1000.0
            )?;
        }
        if self.without_accel > 0 {
            write!(
                f,
                ", {} gyro samples without accelerometer",
                self.without_accel
            )?;
        }
        for (kind, n) in &self.duplicate_stamps_dropped {
            write!(f, ", {n} duplicate {kind} stamps dropped")?;
        }
        if self.unparsable_lines > 0 {
            write!(f, ", {} unparsable lines skipped", self.unparsable_lines)?;
        }
        Ok(())
    }
}

/// The traces at `path`: the file itself, or a folder's `*.txt` files in name order.
pub fn traces(path: &Path) -> Result<Vec<PathBuf>, ImportError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let entries = std::fs::read_dir(path).map_err(|source| ImportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut out: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "txt") && p.is_file())
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(ImportError::format(path, "no *.txt traces in this folder"));
    }
    Ok(out)
}

/// The streams the bags use, as they appear in the file.
#[derive(Debug, Default)]
struct Lines {
    site_id: Option<String>,
    floor: Option<String>,
    gyro: Vec<(i64, [f64; 3])>,
    accel: Vec<(i64, [f64; 3])>,
    waypoints: Vec<(i64, [f64; 2])>,
    unparsable: usize,
}

/// The first `N` fields as finite numbers (the accuracy column after them is ignored). Read as
/// f32: the logger prints Android's float values in Java's shortest form (`-0.31166077`), so this
/// gives back the sensor's value exactly, as the shared bags hold it.
fn values<'a, const N: usize>(mut fields: impl Iterator<Item = &'a str>) -> Option<[f64; N]> {
    let mut v = [0.0; N];
    for x in &mut v {
        *x = fields
            .next()?
            .trim()
            .parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())?
            .into();
    }
    Some(v)
}

fn parse(text: &str) -> Lines {
    let mut lines = Lines::default();
    for line in text.lines() {
        let line = line.trim_end();
        if let Some(header) = line.strip_prefix('#') {
            for (key, value) in header.split('\t').filter_map(|f| f.split_once(':')) {
                let slot = match key.trim() {
                    "SiteID" => &mut lines.site_id,
                    "FloorName" => &mut lines.floor,
                    _ => continue,
                };
                slot.get_or_insert_with(|| value.trim().to_string());
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        let mut fields = line.split('\t');
        let stamp = fields
            .next()
            .and_then(|t| t.trim().parse::<i64>().ok())
            .filter(|t| (0..=MAX_STAMP_MS).contains(t));
        let parsed = match (stamp, fields.next()) {
            (Some(t), Some(GYRO)) => values(fields).map(|v| lines.gyro.push((t, v))),
            (Some(t), Some(ACCEL)) => values(fields).map(|v| lines.accel.push((t, v))),
            (Some(t), Some(WAYPOINT)) => values(fields).map(|v| lines.waypoints.push((t, v))),
            (Some(_), Some(_)) => Some(()),
            _ => None,
        };
        if parsed.is_none() {
            lines.unparsable += 1;
        }
    }
    lines
}

/// Sorts a stream by stamp, keeping the first line of each stamp; returns how many it dropped.
fn sort_dedup<T>(stream: &mut Vec<(i64, T)>) -> usize {
    stream.sort_by_key(|s| s.0);
    let n = stream.len();
    stream.dedup_by_key(|s| s.0);
    n - stream.len()
}

/// The accelerometer at `t`, linear between the samples around it; `None` outside the stream or
/// across one of its holes.
fn accel_at(accel: &[(i64, [f64; 3])], t: i64) -> Option<Vector3<f64>> {
    let i = accel.partition_point(|a| a.0 < t);
    let (t1, a1) = accel.get(i)?;
    if *t1 == t {
        return Some(Vector3::from(*a1));
    }
    let (t0, a0) = accel.get(i.checked_sub(1)?)?;
    if t1 - t0 > HOLE_MAX_MS {
        return None;
    }
    let f = (t - t0) as f64 / (t1 - t0) as f64;
    Some(Vector3::from(*a0).lerp(&Vector3::from(*a1), f))
}

/// A file-name-safe part of a bag name.
fn safe(part: &str) -> String {
    part.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// `<site>_<floor>_<trace id>`. The site is the folder above `<floor>/path_data_files/` in the
/// competition's layout (`site2`, as the shared bags have it), else the header's SiteID (Kaggle's
/// folders are named by it); the floor is the header's FloorName, else the layout's. Without a
/// site and floor, the trace id alone.
fn bag_name(path: &Path, site_id: Option<&str>, floor: Option<&str>) -> String {
    let id = path.file_stem().unwrap_or_default().to_string_lossy();
    let name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
    let layout = path
        .parent()
        .filter(|p| p.file_name().is_some_and(|n| n == "path_data_files"))
        .and_then(Path::parent)
        .and_then(|floor_dir| Some((name(floor_dir.parent()?)?, name(floor_dir)?)));
    let site = layout.as_ref().map(|l| l.0.as_str()).or(site_id);
    let floor = floor.or(layout.as_ref().map(|l| l.1.as_str()));
    match (site, floor) {
        (Some(site), Some(floor)) if !site.is_empty() && !floor.is_empty() => {
            format!("{}_{}_{}", safe(site), safe(floor), safe(&id))
        }
        _ => safe(&id),
    }
}

/// One IMU part between holes, with the waypoints within the tolerance of it.
#[derive(Debug, Clone)]
struct Part {
    imu: Range<usize>,
    waypoints: Range<usize>,
    /// First to last IMU sample, and first to last message, ms.
    imu_ms: i64,
    span_ms: i64,
}

fn parts(imu: &[(i64, [f64; 3], Vector3<f64>)], waypoints: &[(i64, [f64; 2])]) -> Vec<Part> {
    let mut bounds = vec![0];
    bounds.extend((1..imu.len()).filter(|&i| imu[i].0 - imu[i - 1].0 > HOLE_MAX_MS));
    bounds.push(imu.len());
    bounds
        .windows(2)
        .map(|b| {
            let (first, last) = (imu[b[0]].0, imu[b[1] - 1].0);
            let lo = waypoints.partition_point(|w| w.0 < first - WAYPOINT_TOLERANCE_MS);
            let hi = waypoints.partition_point(|w| w.0 <= last + WAYPOINT_TOLERANCE_MS);
            let kept = &waypoints[lo..hi];
            let (start, end) = match (kept.first(), kept.last()) {
                (Some(a), Some(b)) => (first.min(a.0), last.max(b.0)),
                _ => (first, last),
            };
            Part {
                imu: b[0]..b[1],
                waypoints: lo..hi,
                imu_ms: last - first,
                span_ms: end - start,
            }
        })
        .collect()
}

pub fn read(path: &Path) -> Result<Trace, ImportError> {
    let bytes = std::fs::read(path).map_err(|source| ImportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut lines = parse(&String::from_utf8_lossy(&bytes));
    for (kind, empty) in [
        (GYRO, lines.gyro.is_empty()),
        (ACCEL, lines.accel.is_empty()),
        (WAYPOINT, lines.waypoints.is_empty()),
    ] {
        if empty {
            return Err(ImportError::format(
                path,
                format!("no {kind} lines: a trace needs gyro, accelerometer and waypoints"),
            ));
        }
    }
    let mut summary = Summary {
        unparsable_lines: lines.unparsable,
        ..Summary::default()
    };
    for (kind, dropped) in [
        (GYRO, sort_dedup(&mut lines.gyro)),
        (ACCEL, sort_dedup(&mut lines.accel)),
        (WAYPOINT, sort_dedup(&mut lines.waypoints)),
    ] {
        if dropped > 0 {
            summary.duplicate_stamps_dropped.insert(kind, dropped);
        }
    }
    let imu: Vec<_> = lines
        .gyro
        .iter()
        .filter_map(|&(t, g)| accel_at(&lines.accel, t).map(|a| (t, g, a)))
        .collect();
    summary.without_accel = lines.gyro.len() - imu.len();
    if imu.is_empty() {
        return Err(ImportError::format(
            path,
            format!("no {GYRO} sample has {ACCEL} samples around it"),
        ));
    }
    let parts = parts(&imu, &lines.waypoints);
    let qualifies = |p: &&Part| p.waypoints.len() >= MIN_WAYPOINTS && p.span_ms >= MIN_DURATION_MS;
    let longest =
        |a: &&Part, b: &&Part| a.imu_ms.cmp(&b.imu_ms).then(b.imu.start.cmp(&a.imu.start));
    let Some(part) = parts.iter().filter(qualifies).max_by(longest) else {
        let longest = parts.iter().max_by(longest).map_or_else(String::new, |p| {
            format!(
                ": the longest lasts {:.1} s with {} waypoints",
                p.span_ms as f64 / 1000.0,
                p.waypoints.len()
            )
        });
        return Err(ImportError::format(
            path,
            format!(
                "no IMU part without holes over {} s holds {MIN_WAYPOINTS} waypoints (within \
                 {} s) and lasts {} s, as a bag needs{longest}",
                HOLE_MAX_MS as f64 / 1000.0,
                WAYPOINT_TOLERANCE_MS as f64 / 1000.0,
                MIN_DURATION_MS / 1000,
            ),
        ));
    };
    summary.holes = parts.len() - 1;
    summary.imu_cut = imu.len() - part.imu.len();
    summary.waypoints_cut = lines.waypoints.len() - part.waypoints.len();
    summary.kept_s = part.imu_ms as f64 / 1000.0;
    summary.imu_s = (imu[imu.len() - 1].0 - imu[0].0) as f64 / 1000.0;

    let mut recording = Recording::default();
    let mut ahrs = Ahrs::new(&AhrsConfig::default(), HOLE_MAX_MS as f64 / 1000.0);
    for &(t, g, accel) in &imu[part.imu.clone()] {
        let stamp_ns = t * 1_000_000;
        let gyro = Vector3::from(g);
        recording.imu.push(ImuSample {
            stamp_ns,
            gyro,
            accel,
            orientation: ahrs.update(stamp_ns, &gyro, &accel),
        });
    }
    for &(t, [x, y]) in &lines.waypoints[part.waypoints.clone()] {
        recording.ground_truth.push(msgs::PoseStamped::new(
            t * 1_000_000,
            GROUND_TRUTH_FRAME,
            &Vector3::new(x, y, 0.0),
            &UnitQuaternion::identity(),
        ));
    }
    Ok(Trace {
        name: bag_name(path, lines.site_id.as_deref(), lines.floor.as_deref()),
        recording,
        summary,
    })
}

#[cfg(test)]
mod tests {
    use std::fmt::Write as _;

    use super::*;

    const T0: i64 = 1_574_142_012_000;
    const HEADER: &str =
        "#\tSiteID:5dbc1d84c1eb61796cf7c010\tSiteName:mall\tFloorId:x\tFloorName:F3\n";

    /// A trace's data lines: gyro and accelerometer every 20 ms over `range` (ms from T0; the
    /// accelerometer 10 ms later, so it is interpolated), a waypoint every 5 s. A phone lying
    /// flat, turning about the vertical at `x` rad/s, `x` growing 1 per s.
    fn imu_lines(range: Range<i64>) -> Vec<String> {
        let mut lines = Vec::new();
        for ms in range.step_by(20) {
            let t = T0 + ms;
            let x = ms as f64 * 1e-3;
            lines.push(format!("{t}\t{GYRO}\t0\t0\t{x}\t3"));
            lines.push(format!("{}\t{ACCEL}\t{}\t0.0\t9.8\t2", t + 10, x * 1e-2));
            lines.push(format!("{t}\t{GYRO}_UNCALIBRATED\t9\t9\t9\t0\t0\t0\t3"));
            if ms % 5000 == 0 {
                lines.push(format!("{t}\t{WAYPOINT}\t{x}\t{}", -x));
            }
        }
        lines
    }

    fn write(dir: &Path, name: &str, lines: &[String]) -> PathBuf {
        let mut text = HEADER.to_string();
        for l in lines {
            writeln!(text, "{l}").unwrap();
        }
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    fn error(lines: &[String]) -> String {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "t.txt", lines);
        let e = read(&path).unwrap_err();
        assert!(matches!(e, ImportError::Format { .. }), "{e}");
        let e = e.to_string();
        assert!(e.starts_with(&path.display().to_string()), "{e}");
        e
    }

    #[test]
    fn a_trace_without_gyro_accelerometer_or_waypoints_is_a_clear_error() {
        let lines = imu_lines(0..25_000);
        for kind in [GYRO, ACCEL, WAYPOINT] {
            let without: Vec<String> = lines
                .iter()
                .filter(|l| l.split('\t').nth(1) != Some(kind))
                .cloned()
                .collect();
            let e = error(&without);
            assert!(e.contains(&format!("no {kind} lines")), "{e}");
        }
        let e = error(&["not a trace".into()]);
        assert!(e.contains(&format!("no {GYRO} lines")), "{e}");
    }

    #[test]
    fn an_unreadable_file_is_an_io_error() {
        let dir = tempfile::tempdir().unwrap();
        let e = read(&dir.path().join("missing.txt")).unwrap_err();
        assert!(matches!(e, ImportError::Io { .. }), "{e}");
        // A folder of no traces says so.
        let e = traces(dir.path()).unwrap_err().to_string();
        assert!(e.contains("no *.txt traces"), "{e}");
    }

    #[test]
    fn unsorted_lines_and_repeated_stamps_come_out_in_order_once() {
        let mut lines = imu_lines(0..25_000);
        // The first waypoint at the end (as the files put the last one), a block of lines
        // backwards, repeated stamps with other values, and lines that do not parse.
        let first_waypoint = lines.remove(3);
        lines.push(first_waypoint);
        lines[100..400].reverse();
        let t = T0 + 1000;
        lines.push(format!("{t}\t{GYRO}\t7\t7\t7\t3"));
        lines.push(format!("{t}\t{GYRO}\t8\t8\t8\t3"));
        lines.push(format!("{}\t{ACCEL}\t7\t7\t7\t3", t + 10));
        lines.push(format!("{}\t{WAYPOINT}\t7\t7", T0 + 5000));
        lines.push(format!("{t}\t{GYRO}\tx\t1\t1\t3"));
        lines.push(format!("{t}\t{ACCEL}\t1\t1"));
        lines.push("12x\tTYPE_WIFI\tssid".into());
        lines.push(format!("{t}\tTYPE_WIFI\tssid\tbssid\t-60"));
        let dir = tempfile::tempdir().unwrap();
        let trace = read(&write(dir.path(), "t.txt", &lines)).unwrap();
        let s = &trace.summary;
        assert_eq!(s.unparsable_lines, 3);
        let dropped: Vec<_> = s.duplicate_stamps_dropped.clone().into_iter().collect();
        assert_eq!(dropped, [(ACCEL, 1), (GYRO, 2), (WAYPOINT, 1)]);
        let imu = &trace.recording.imu;
        // 0-24.98 s every 20 ms less the gyro sample at 0 s, before the first accelerometer one.
        assert_eq!(imu.len(), 1249);
        assert!(
            imu.windows(2)
                .all(|w| w[1].stamp_ns - w[0].stamp_ns == 20_000_000)
        );
        assert_eq!(imu[0].stamp_ns, (T0 + 20) * 1_000_000);
        // The first line of a stamp is kept.
        assert_eq!(imu[49].gyro, Vector3::new(0.0, 0.0, 1.0));
        let gt = &trace.recording.ground_truth;
        assert_eq!(gt.len(), 5);
        assert!(
            gt.windows(2)
                .all(|w| w[0].header.stamp.to_nanos() < w[1].header.stamp.to_nanos())
        );
        let p = gt[1].pose.position;
        assert_eq!((p.x, p.y, p.z), (5.0, -5.0, 0.0));
        assert_eq!(gt[0].pose.orientation.w, 1.0);
        assert_eq!(gt[0].header.frame_id, GROUND_TRUTH_FRAME);
    }

    #[test]
    fn the_accelerometer_is_interpolated_onto_the_gyro_stamps_and_orients_the_imu() {
        let dir = tempfile::tempdir().unwrap();
        let trace = read(&write(dir.path(), "t.txt", &imu_lines(0..25_000))).unwrap();
        let imu = &trace.recording.imu;
        // Gyro at 0 ms has no accelerometer before it; at 20 ms the accelerometer is halfway
        // between its samples at 10 and 30 ms (x = 0 and 2e-4, read as f32).
        assert_eq!(trace.summary.without_accel, 1);
        assert_eq!(imu[0].stamp_ns, (T0 + 20) * 1_000_000);
        assert!((imu[0].accel - Vector3::new(1e-4, 0.0, 9.8)).norm() < 1e-6);
        // The AHRS puts gravity's reaction up.
        for s in imu {
            let up = s.orientation.unwrap() * s.accel.normalize();
            assert!(up.z > 0.99, "{up:?}");
        }
    }

    #[test]
    fn the_longest_part_with_enough_waypoints_is_kept() {
        // 0-10 s, a 0.5 s hole, 10.5-35 s, a 0.3 s hole, 35.3-70 s without waypoints but one
        // at 70.3 s: that last part is longest but holds one waypoint. The first gyro sample of
        // each part has no accelerometer sample before it within 0.2 s.
        let mut lines = imu_lines(0..10_000);
        lines.extend(imu_lines(10_500..35_000));
        lines.extend(
            imu_lines(35_300..70_000)
                .into_iter()
                .filter(|l| !l.contains(WAYPOINT)),
        );
        lines.push(format!("{}\t{WAYPOINT}\t1\t1", T0 + 70_300));
        let dir = tempfile::tempdir().unwrap();
        let trace = read(&write(dir.path(), "t.txt", &lines)).unwrap();
        let s = &trace.summary;
        assert_eq!(s.holes, 2);
        let imu = &trace.recording.imu;
        assert_eq!(s.without_accel, 3);
        assert_eq!(imu[0].stamp_ns, (T0 + 10_520) * 1_000_000);
        assert_eq!(imu[imu.len() - 1].stamp_ns, (T0 + 34_980) * 1_000_000);
        // Waypoints at 15, 20, 25, 30 s; 0, 5 and 70.3 s are cut.
        assert_eq!(trace.recording.ground_truth.len(), 4);
        assert_eq!((s.waypoints_cut, s.kept_s, s.imu_s), (3, 24.46, 69.96));
        assert_eq!(s.imu_cut, 499 + 1734);
        let text = s.to_string();
        assert!(
            text.contains("cut 2233 IMU samples and 3 waypoints (2 holes"),
            "{text}"
        );

        // Without the middle part nothing qualifies: a clear error, no bag.
        let mut lines = imu_lines(0..10_000);
        lines.extend(imu_lines(35_300..50_000));
        let e = error(&lines);
        assert!(e.contains("no IMU part without holes over 0.2 s"), "{e}");
        assert!(
            e.contains("the longest lasts 14.7 s with 2 waypoints"),
            "{e}"
        );
    }

    #[test]
    fn bags_are_named_by_site_floor_and_trace_id() {
        let id = "5dd38ffd27889b0006b76aca";
        let flat = Path::new("raw").join(format!("{id}.txt"));
        let layout = Path::new("data/site2/F3/path_data_files").join(format!("{id}.txt"));
        let site = Some("5dbc1d84c1eb61796cf7c010");
        assert_eq!(
            bag_name(&flat, site, Some("F3")),
            format!("5dbc1d84c1eb61796cf7c010_F3_{id}")
        );
        assert_eq!(
            bag_name(&layout, site, Some("F3")),
            format!("site2_F3_{id}")
        );
        assert_eq!(bag_name(&layout, None, None), format!("site2_F3_{id}"));
        assert_eq!(bag_name(&flat, None, Some("F3")), id);
        assert_eq!(
            bag_name(&flat, Some("a/b"), Some("..")),
            format!("a_b____{id}")
        );
    }
}
