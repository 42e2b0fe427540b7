//! Importers: public pedestrian-IMU datasets and phone recordings turned into bags like the
//! shared ones (`/imu` with gyro, specific force including gravity and the 6-axis orientation;
//! `/ground_truth/pose` where there is one), so `replay`, `eval` and `train` run on them
//! unchanged.

pub mod ilc;
pub mod oxiod;
pub mod ronin;
pub mod sensor_logger;

use std::path::{Path, PathBuf};

use crate::bag::{BagError, BagWriter};
use crate::imu::ImuSample;
use crate::msgs::{self, RosMessage};

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error(transparent)]
    Bag(#[from] BagError),
}

impl ImportError {
    fn format(path: &Path, message: impl Into<String>) -> Self {
        ImportError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// A dataset sequence read into memory (datasets keep whole sequences in one file; a 10-minute
/// 200 Hz sequence is about 40 MB here).
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub imu: Vec<ImuSample>,
    /// Ground-truth poses of the phone (body -> world) in the dataset's world frame.
    pub ground_truth: Vec<msgs::PoseStamped>,
}

/// Frame of the imported ground truth (the dataset's own world frame).
pub const GROUND_TRUTH_FRAME: &str = "map";

/// Writes a recording as a bag with the shared recordings' topics, messages in stamp order.
pub fn write_bag(
    recording: &Recording,
    out: &Path,
    overwrite: bool,
) -> Result<PathBuf, ImportError> {
    let mut writer = BagWriter::create(out, overwrite)?;
    let result = (|| {
        let imu = writer.add_topic("/imu", msgs::Imu::TYPE_NAME)?;
        let gt = writer.add_topic("/ground_truth/pose", msgs::PoseStamped::TYPE_NAME)?;
        let mut poses = recording.ground_truth.iter().peekable();
        for sample in &recording.imu {
            while let Some(p) = poses.next_if(|p| p.header.stamp.to_nanos() <= sample.stamp_ns) {
                writer.write(gt, p.header.stamp.to_nanos() as u64, p)?;
            }
            let m = sample.to_message("imu_link");
            writer.write(imu, sample.stamp_ns.max(0) as u64, &m)?;
        }
        for p in poses {
            writer.write(gt, p.header.stamp.to_nanos() as u64, p)?;
        }
        Ok::<_, BagError>(())
    })();
    match result {
        Ok(()) => Ok(writer.finish()?),
        Err(e) => {
            writer.abandon();
            Err(e.into())
        }
    }
}
