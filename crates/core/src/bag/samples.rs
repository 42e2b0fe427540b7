//! The IMU and ground-truth samples of a bag, decoded and type-checked as they stream by.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::{Bag, BagError, BagMessage, Messages, TopicInfo, TopicList};
use crate::eval::GtPose;
use crate::imu::ImuSample;
use crate::msgs::{self, RosMessage};

/// Ground truth may be a pose or an odometry stream.
pub const GROUND_TRUTH_TYPES: [&str; 2] = [msgs::PoseStamped::TYPE_NAME, msgs::Odometry::TYPE_NAME];

/// Ground-truth samples further apart than this are a hole, not interpolated across, s.
pub const GROUND_TRUTH_MAX_GAP: f64 = 0.25;

#[derive(Debug, Clone)]
pub struct Topics {
    pub imu: String,
    pub ground_truth: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            imu: "/imu".into(),
            ground_truth: "/ground_truth/pose".into(),
        }
    }
}

fn ground_truth_pose(m: &BagMessage, index: u64, path: &Path) -> Result<GtPose, BagError> {
    let decode_error = |source| BagError::Decode {
        path: path.to_path_buf(),
        topic: m.topic().to_string(),
        type_name: m.type_name().to_string(),
        index,
        source,
    };
    let (stamp, pose) = if m.type_name() == msgs::Odometry::TYPE_NAME {
        let o = msgs::Odometry::from_cdr(&m.data).map_err(decode_error)?;
        (o.header.stamp, o.pose.pose)
    } else {
        let p = msgs::PoseStamped::from_cdr(&m.data).map_err(decode_error)?;
        (p.header.stamp, p.pose)
    };
    let o = pose.orientation;
    Ok(GtPose {
        stamp_ns: stamp.to_nanos(),
        position: Vector3::new(pose.position.x, pose.position.y, pose.position.z),
        orientation: UnitQuaternion::from_quaternion(Quaternion::new(o.w, o.x, o.y, o.z)),
    })
}

/// One decoded input of interest.
pub enum Sample {
    Imu(ImuSample),
    /// A ground-truth pose, with its message for copying into an output bag.
    GroundTruth(GtPose, BagMessage),
}

/// The IMU and ground-truth samples of a bag, decoded and type-checked as they stream by.
/// Shared by replay and training, so both read bags the same way.
pub struct Samples<'a> {
    bag: &'a Bag,
    topics: &'a Topics,
    messages: Messages,
    seen: BTreeMap<String, TopicInfo>,
    imu_messages: u64,
    failed: bool,
}

impl<'a> Samples<'a> {
    /// Checks the declared topics up front (where the bag declares them).
    pub fn new(bag: &'a Bag, topics: &'a Topics) -> Result<Self, BagError> {
        bag.check_topic(&topics.imu, &[msgs::Imu::TYPE_NAME])?;
        // Ground truth is optional, but a ground-truth topic of the wrong type is a mistake.
        if let Err(e @ BagError::WrongType { .. }) =
            bag.check_topic(&topics.ground_truth, &GROUND_TRUTH_TYPES)
        {
            return Err(e);
        }
        Ok(Samples {
            bag,
            topics,
            messages: bag.messages(),
            seen: BTreeMap::new(),
            imu_messages: 0,
            failed: false,
        })
    }

    /// Messages read so far (all topics).
    pub fn messages_read(&self) -> u64 {
        self.messages.read_count()
    }

    /// After a clean end of the stream: an error if the bag held no IMU message.
    pub fn finish(self) -> Result<u64, BagError> {
        if self.imu_messages > 0 || self.failed {
            return Ok(self.imu_messages);
        }
        Err(BagError::MissingTopic {
            path: self.bag.path().to_path_buf(),
            topic: self.topics.imu.clone(),
            available: TopicList(
                self.bag
                    .topics()
                    .map_or_else(|| self.seen.into_values().collect(), <[TopicInfo]>::to_vec),
            ),
        })
    }

    fn wrong_type(&self, topic: &str, found: &str, expected: &str) -> BagError {
        BagError::WrongType {
            path: self.bag.path().to_path_buf(),
            topic: topic.to_string(),
            found: found.to_string(),
            expected: expected.to_string(),
            available: TopicList(self.seen.values().cloned().collect()),
        }
    }

    fn decode(&mut self, m: BagMessage) -> Option<Result<Sample, BagError>> {
        let info = self
            .seen
            .entry(m.topic().to_string())
            .or_insert_with(|| TopicInfo {
                name: m.topic().to_string(),
                type_name: m.type_name().to_string(),
                count: Some(0),
            });
        let index = info.count.unwrap_or(0);
        info.count = Some(index + 1);
        if m.topic() == self.topics.imu {
            if m.type_name() != msgs::Imu::TYPE_NAME {
                return Some(Err(self.wrong_type(
                    m.topic(),
                    m.type_name(),
                    msgs::Imu::TYPE_NAME,
                )));
            }
            self.imu_messages += 1;
            Some(
                msgs::Imu::from_cdr(&m.data)
                    .map(|imu| Sample::Imu(ImuSample::from(&imu)))
                    .map_err(|source| BagError::Decode {
                        path: self.bag.path().to_path_buf(),
                        topic: m.topic().to_string(),
                        type_name: m.type_name().to_string(),
                        index,
                        source,
                    }),
            )
        } else if m.topic() == self.topics.ground_truth {
            if !GROUND_TRUTH_TYPES.contains(&m.type_name()) {
                let expected = GROUND_TRUTH_TYPES.join(" or ");
                return Some(Err(self.wrong_type(m.topic(), m.type_name(), &expected)));
            }
            Some(ground_truth_pose(&m, index, self.bag.path()).map(|p| Sample::GroundTruth(p, m)))
        } else {
            None
        }
    }
}

impl Iterator for Samples<'_> {
    type Item = Result<Sample, BagError>;

    /// Yields nothing more after an error.
    fn next(&mut self) -> Option<Self::Item> {
        while !self.failed {
            let item = match self.messages.next()? {
                Ok(m) => self.decode(m),
                Err(e) => Some(Err(e)),
            };
            if let Some(item) = item {
                self.failed = item.is_err();
                return Some(item);
            }
        }
        None
    }
}
