use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use super::metadata::{
    BagInfo, FileInfo, MetadataFile, Nanoseconds, NanosecondsSinceEpoch, TopicMetadata,
    TopicWithCount,
};
use super::{BagError, io_error};
use crate::msgs::{self, RosMessage};

/// A channel added to a [`BagWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicId(usize);

struct Topic {
    name: String,
    type_name: String,
    channel: u16,
    count: u64,
}

/// Writes a rosbag2 directory (or a bare `.mcap` when the path ends in `.mcap`).
///
/// Everything goes to a temporary name beside the target and is renamed into place by
/// [`finish`](Self::finish), so a reader never sees a half-written bag under the final name.
pub struct BagWriter {
    target: PathBuf,
    staging: PathBuf,
    mcap_path: PathBuf,
    bare: bool,
    writer: mcap::Writer<BufWriter<File>>,
    topics: Vec<Topic>,
    bounds: Option<(u64, u64)>,
}

impl BagWriter {
    pub fn create(target: &Path, overwrite: bool) -> Result<BagWriter, BagError> {
        if target.exists() && !overwrite {
            return Err(BagError::OutputExists(target.to_path_buf()));
        }
        let bare = target.extension().is_some_and(|e| e == "mcap");
        let name = target
            .file_name()
            .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
        let staging = target.with_file_name(format!(".{name}.partial"));
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(io_error(parent))?;
        }
        remove_any(&staging).map_err(io_error(&staging))?;
        let mcap_path = if bare {
            staging.clone()
        } else {
            std::fs::create_dir(&staging).map_err(io_error(&staging))?;
            let stem = target
                .file_stem()
                .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
            staging.join(format!("{stem}.mcap"))
        };
        let file = File::create(&mcap_path).map_err(io_error(&mcap_path))?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("inertial_odometry ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(|source| BagError::Write {
                path: mcap_path.clone(),
                source,
            })?;
        Ok(BagWriter {
            target: target.to_path_buf(),
            staging,
            mcap_path,
            bare,
            writer,
            topics: Vec::new(),
            bounds: None,
        })
    }

    fn write_error(&self) -> impl FnOnce(mcap::McapError) -> BagError + '_ {
        move |source| BagError::Write {
            path: self.mcap_path.clone(),
            source,
        }
    }

    /// Adds a topic of a type we have a `.msg` definition for (`pkg/msg/Type`).
    pub fn add_topic(&mut self, name: &str, type_name: &str) -> Result<TopicId, BagError> {
        let schema =
            msgs::schema_for(type_name).ok_or_else(|| BagError::UnknownType(type_name.into()))?;
        let schema_id = self
            .writer
            .add_schema(type_name, "ros2msg", schema.as_bytes());
        let schema_id = schema_id.map_err(self.write_error())?;
        let channel = self
            .writer
            .add_channel(schema_id, name, "cdr", &BTreeMap::new());
        let channel = channel.map_err(self.write_error())?;
        self.topics.push(Topic {
            name: name.to_string(),
            type_name: type_name.to_string(),
            channel,
            count: 0,
        });
        Ok(TopicId(self.topics.len() - 1))
    }

    /// Writes a CDR payload (with encapsulation header) on a topic.
    pub fn write_raw(&mut self, id: TopicId, log_time_ns: u64, cdr: &[u8]) -> Result<(), BagError> {
        let topic = &mut self.topics[id.0];
        let header = mcap::records::MessageHeader {
            channel_id: topic.channel,
            sequence: topic.count as u32,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        topic.count += 1;
        self.bounds = Some(match self.bounds {
            None => (log_time_ns, log_time_ns),
            Some((a, b)) => (a.min(log_time_ns), b.max(log_time_ns)),
        });
        let result = self.writer.write_to_known_channel(&header, cdr);
        result.map_err(self.write_error())
    }

    pub fn write<M: RosMessage>(
        &mut self,
        id: TopicId,
        log_time_ns: u64,
        msg: &M,
    ) -> Result<(), BagError> {
        debug_assert_eq!(self.topics[id.0].type_name, M::TYPE_NAME);
        self.write_raw(id, log_time_ns, &msg.to_cdr())
    }

    /// Finalises the MCAP, writes metadata.yaml and renames the bag into place.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        let result = self.writer.finish();
        result.map_err(self.write_error())?;
        if !self.bare {
            let meta = self.staging.join("metadata.yaml");
            std::fs::write(&meta, self.metadata_yaml()).map_err(io_error(&meta))?;
        }
        remove_any(&self.target).map_err(io_error(&self.target))?;
        std::fs::rename(&self.staging, &self.target).map_err(io_error(&self.target))?;
        Ok(self.target)
    }

    fn metadata_yaml(&self) -> String {
        let (start, end) = self.bounds.unwrap_or((0, 0));
        let total: u64 = self.topics.iter().map(|t| t.count).sum();
        let file_name = self
            .mcap_path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let info = BagInfo {
            version: 9,
            storage_identifier: "mcap".into(),
            duration: Nanoseconds {
                nanoseconds: end - start,
            },
            starting_time: NanosecondsSinceEpoch {
                nanoseconds_since_epoch: start,
            },
            message_count: total,
            topics_with_message_count: self
                .topics
                .iter()
                .map(|t| TopicWithCount {
                    message_count: t.count,
                    topic_metadata: TopicMetadata {
                        name: t.name.clone(),
                        type_name: t.type_name.clone(),
                        serialization_format: "cdr".into(),
                        offered_qos_profiles: yaml_serde::Value::Sequence(Vec::new()),
                        type_description_hash: String::new(),
                    },
                })
                .collect(),
            relative_file_paths: vec![file_name.clone()],
            files: vec![FileInfo {
                path: file_name,
                starting_time: NanosecondsSinceEpoch {
                    nanoseconds_since_epoch: start,
                },
                duration: Nanoseconds {
                    nanoseconds: end - start,
                },
                message_count: total,
            }],
            ros_distro: "inertial_odometry".into(),
            custom_data: Some(Default::default()),
            ..Default::default()
        };
        yaml_serde::to_string(&MetadataFile {
            rosbag2_bagfile_information: info,
        })
        .unwrap_or_default()
    }
}

impl BagWriter {
    /// Drops an unfinished bag (nothing worth keeping was written): removes the temporary files.
    pub fn abandon(self) {
        let _ = remove_any(&self.staging);
    }
}

fn remove_any(path: &Path) -> std::io::Result<()> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(path),
        Ok(_) => std::fs::remove_file(path),
    }
}
