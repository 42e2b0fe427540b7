//! ROS 2 message types we read and write, as serde structs in `.msg` field order.
//!
//! The `.msg` texts under `msgs/` are the single source of the MCAP schemas we write: a schema is
//! the type's text followed by every type it depends on (`ros2msg` encoding, as rosbag2 writes it).
//! Payloads are CDR with the 4-byte encapsulation header, the same bytes DDS carries.

use byteorder::{BigEndian, LittleEndian};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_big_array::BigArray;

/// `.msg` texts, keyed by `pkg/Type` as they are referenced inside other definitions.
const DEFINITIONS: &[(&str, &str)] = &[
    (
        "builtin_interfaces/Time",
        include_str!("../../../msgs/builtin_interfaces/msg/Time.msg"),
    ),
    (
        "std_msgs/Header",
        include_str!("../../../msgs/std_msgs/msg/Header.msg"),
    ),
    (
        "geometry_msgs/Vector3",
        include_str!("../../../msgs/geometry_msgs/msg/Vector3.msg"),
    ),
    (
        "geometry_msgs/Point",
        include_str!("../../../msgs/geometry_msgs/msg/Point.msg"),
    ),
    (
        "geometry_msgs/Quaternion",
        include_str!("../../../msgs/geometry_msgs/msg/Quaternion.msg"),
    ),
    (
        "geometry_msgs/Pose",
        include_str!("../../../msgs/geometry_msgs/msg/Pose.msg"),
    ),
    (
        "geometry_msgs/PoseStamped",
        include_str!("../../../msgs/geometry_msgs/msg/PoseStamped.msg"),
    ),
    (
        "geometry_msgs/PoseWithCovariance",
        include_str!("../../../msgs/geometry_msgs/msg/PoseWithCovariance.msg"),
    ),
    (
        "geometry_msgs/Twist",
        include_str!("../../../msgs/geometry_msgs/msg/Twist.msg"),
    ),
    (
        "geometry_msgs/TwistWithCovariance",
        include_str!("../../../msgs/geometry_msgs/msg/TwistWithCovariance.msg"),
    ),
    (
        "geometry_msgs/TwistWithCovarianceStamped",
        include_str!("../../../msgs/geometry_msgs/msg/TwistWithCovarianceStamped.msg"),
    ),
    (
        "geometry_msgs/Transform",
        include_str!("../../../msgs/geometry_msgs/msg/Transform.msg"),
    ),
    (
        "geometry_msgs/TransformStamped",
        include_str!("../../../msgs/geometry_msgs/msg/TransformStamped.msg"),
    ),
    (
        "sensor_msgs/Imu",
        include_str!("../../../msgs/sensor_msgs/msg/Imu.msg"),
    ),
    (
        "nav_msgs/Odometry",
        include_str!("../../../msgs/nav_msgs/msg/Odometry.msg"),
    ),
    (
        "nav_msgs/Path",
        include_str!("../../../msgs/nav_msgs/msg/Path.msg"),
    ),
    (
        "tf2_msgs/TFMessage",
        include_str!("../../../msgs/tf2_msgs/msg/TFMessage.msg"),
    ),
    (
        "diagnostic_msgs/KeyValue",
        include_str!("../../../msgs/diagnostic_msgs/msg/KeyValue.msg"),
    ),
    (
        "diagnostic_msgs/DiagnosticStatus",
        include_str!("../../../msgs/diagnostic_msgs/msg/DiagnosticStatus.msg"),
    ),
    (
        "diagnostic_msgs/DiagnosticArray",
        include_str!("../../../msgs/diagnostic_msgs/msg/DiagnosticArray.msg"),
    ),
];

/// CDR encapsulation identifiers (the first two bytes of every payload).
const CDR_BE: [u8; 2] = [0x00, 0x00];
const CDR_LE: [u8; 2] = [0x00, 0x01];

#[derive(Debug, thiserror::Error)]
pub enum MsgError {
    #[error("payload of {len} bytes is too short for a CDR message")]
    TooShort { len: usize },
    #[error("unsupported CDR encapsulation {0:02x?} (only plain CDR is read)")]
    Encapsulation([u8; 2]),
    #[error("CDR decoding failed: {0}")]
    Cdr(#[from] cdr_encoding::Error),
}

/// A ROS 2 message type with its `.msg` definition.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// The full type name, `pkg/msg/Type`, as rosbag2 metadata and MCAP schemas name it.
    const TYPE_NAME: &'static str;

    /// Serialises to a CDR payload (little endian, with encapsulation header).
    fn to_cdr(&self) -> Vec<u8> {
        let mut out = vec![CDR_LE[0], CDR_LE[1], 0, 0];
        // Serialising plain structs into a Vec cannot fail: the only errors are I/O errors and
        // unsupported serde types, which none of our message structs contain.
        cdr_encoding::to_writer::<_, LittleEndian, _>(&mut out, self)
            .expect("CDR serialisation of a message struct");
        out
    }

    /// Parses a CDR payload (either byte order).
    fn from_cdr(payload: &[u8]) -> Result<Self, MsgError> {
        if payload.len() < 4 {
            return Err(MsgError::TooShort { len: payload.len() });
        }
        let body = &payload[4..];
        let (msg, _) = match [payload[0], payload[1]] {
            CDR_LE => cdr_encoding::from_bytes::<Self, LittleEndian>(body)?,
            CDR_BE => cdr_encoding::from_bytes::<Self, BigEndian>(body)?,
            other => return Err(MsgError::Encapsulation(other)),
        };
        Ok(msg)
    }

    /// The MCAP `ros2msg` schema: this type's text, then each dependency after a separator.
    fn schema() -> String {
        schema_text(Self::TYPE_NAME)
    }
}

/// `pkg/msg/Type` -> `pkg/Type`, the form used inside definitions.
fn short_name(type_name: &str) -> String {
    type_name.replacen("/msg/", "/", 1)
}

fn definition(short: &str) -> &'static str {
    DEFINITIONS
        .iter()
        .find(|(name, _)| *name == short)
        .map(|(_, text)| *text)
        .unwrap_or_else(|| panic!("no .msg definition for {short} in msgs/"))
}

/// Complex field types of a definition, in field order (array suffixes removed).
fn field_types(text: &str) -> impl Iterator<Item = &str> {
    text.lines()
        .filter_map(|line| line.split('#').next()?.split_whitespace().next())
        .map(|ty| ty.split('[').next().unwrap_or(ty))
        .filter(|ty| ty.contains('/'))
}

/// Builds the rosbag2 schema text: dependencies depth-first in order of first use, as rosbags does.
fn schema_text(type_name: &str) -> String {
    fn visit(short: &str, seen: &mut Vec<String>) {
        for dep in field_types(definition(short)) {
            if !seen.iter().any(|s| s == dep) {
                seen.push(dep.to_string());
                visit(dep, seen);
            }
        }
    }
    let short = short_name(type_name);
    let mut deps = Vec::new();
    visit(&short, &mut deps);
    let mut text = definition(&short).to_string();
    for dep in deps {
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(&dep);
        text.push('\n');
        text.push_str(definition(&dep));
    }
    text
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the epoch (negative stamps are clamped to zero).
    pub fn from_nanos(ns: i64) -> Self {
        let ns = ns.max(0);
        Time {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    pub fn to_nanos(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    pub fn new(stamp_ns: i64, frame_id: &str) -> Self {
        Header {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id.to_string(),
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// ROS field order x, y, z, w (w = scalar).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl From<&nalgebra::UnitQuaternion<f64>> for Quaternion {
    fn from(q: &nalgebra::UnitQuaternion<f64>) -> Self {
        Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        }
    }
}

impl From<&nalgebra::Vector3<f64>> for Vector3 {
    fn from(v: &nalgebra::Vector3<f64>) -> Self {
        Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

impl From<&nalgebra::Vector3<f64>> for Point {
    fn from(v: &nalgebra::Vector3<f64>) -> Self {
        Point {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

impl PoseStamped {
    pub fn new(
        stamp_ns: i64,
        frame_id: &str,
        position: &nalgebra::Vector3<f64>,
        orientation: &nalgebra::UnitQuaternion<f64>,
    ) -> Self {
        PoseStamped {
            header: Header::new(stamp_ns, frame_id),
            pose: Pose {
                position: Point::from(position),
                orientation: Quaternion::from(orientation),
            },
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    #[serde(with = "BigArray")]
    pub covariance: [f64; 36],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovarianceStamped {
    pub header: Header,
    pub twist: TwistWithCovariance,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    pub header: Header,
    pub poses: Vec<PoseStamped>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
    pub const STALE: u8 = 3;
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

impl RosMessage for Imu {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/Imu";
}
impl RosMessage for PoseStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";
}
impl RosMessage for Odometry {
    const TYPE_NAME: &'static str = "nav_msgs/msg/Odometry";
}
impl RosMessage for TwistWithCovarianceStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/TwistWithCovarianceStamped";
}
impl RosMessage for Path {
    const TYPE_NAME: &'static str = "nav_msgs/msg/Path";
}
impl RosMessage for TfMessage {
    const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";
}
impl RosMessage for DiagnosticArray {
    const TYPE_NAME: &'static str = "diagnostic_msgs/msg/DiagnosticArray";
}

/// Schema text for any type we know by name (used when copying a channel into an output bag).
pub fn schema_for(type_name: &str) -> Option<String> {
    let short = short_name(type_name);
    DEFINITIONS
        .iter()
        .any(|(name, _)| *name == short)
        .then(|| schema_text(type_name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_list_every_dependency_once() {
        let odom = Odometry::schema();
        for dep in [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/PoseWithCovariance",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
            "geometry_msgs/TwistWithCovariance",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ] {
            assert_eq!(odom.matches(&format!("MSG: {dep}\n")).count(), 1, "{dep}");
        }
        assert!(odom.starts_with("std_msgs/Header header\nstring child_frame_id\n"));
        let separator = format!("\n{}\n", "=".repeat(80));
        assert_eq!(odom.matches(&separator).count(), 9);
        assert!(TfMessage::schema().contains("MSG: geometry_msgs/Transform\n"));
    }

    #[test]
    fn time_converts_both_ways() {
        let t = Time::from_nanos(1_700_000_000_510_482_086);
        assert_eq!(t.sec, 1_700_000_000);
        assert_eq!(t.nanosec, 510_482_086);
        assert_eq!(t.to_nanos(), 1_700_000_000_510_482_086);
    }

    #[test]
    fn short_payload_is_an_error() {
        assert!(matches!(
            Imu::from_cdr(&[0, 1]),
            Err(MsgError::TooShort { len: 2 })
        ));
        assert!(matches!(
            Imu::from_cdr(&[0, 7, 0, 0, 1]),
            Err(MsgError::Encapsulation(_))
        ));
        assert!(matches!(
            Imu::from_cdr(&[0, 1, 0, 0, 1, 2]),
            Err(MsgError::Cdr(_))
        ));
    }
}
