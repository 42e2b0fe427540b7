//! Bag I/O: rosbag2 directories (metadata.yaml + .mcap) and bare `.mcap` files, read as a stream
//! and written atomically (temporary name, renamed when finalised).

mod metadata;
mod reader;
mod writer;

use std::fmt;
use std::path::PathBuf;

pub use reader::{Bag, BagMessage, Messages};
pub use writer::{BagWriter, TopicId};

/// Maps an I/O error to one that names the file.
fn io_error(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> BagError + '_ {
    move |source| BagError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A topic as a bag declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    pub name: String,
    /// `pkg/msg/Type`.
    pub type_name: String,
    pub count: Option<u64>,
}

impl fmt::Display for TopicInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.name, self.type_name)?;
        if let Some(n) = self.count {
            write!(f, " x{n}")?;
        }
        Ok(())
    }
}

/// The topics a bag holds, for error messages.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicList(pub Vec<TopicInfo>);

impl fmt::Display for TopicList {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            return f.write_str("no topics");
        }
        let names: Vec<String> = self.0.iter().map(ToString::to_string).collect();
        f.write_str(&names.join(", "))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{0}: no such file or directory")]
    NotFound(PathBuf),
    #[error("{0}: no .mcap file in this directory (expected a rosbag2 bag or a .mcap file)")]
    NoMcap(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: unreadable rosbag2 metadata: {source}")]
    Metadata {
        path: PathBuf,
        source: serde_yaml::Error,
    },
    #[error(
        "{path}: unreadable MCAP after {messages} messages (last stamp {last_stamp}, \
         byte {offset} of {size}): {source}"
    )]
    Mcap {
        path: PathBuf,
        messages: u64,
        last_stamp: String,
        offset: u64,
        size: u64,
        source: mcap::McapError,
    },
    #[error("{path}: writing MCAP: {source}")]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: no topic {topic}; the bag has {available}")]
    MissingTopic {
        path: PathBuf,
        topic: String,
        available: TopicList,
    },
    #[error("{path}: topic {topic} is {found}, expected {expected}; the bag has {available}")]
    WrongType {
        path: PathBuf,
        topic: String,
        found: String,
        expected: String,
        available: TopicList,
    },
    #[error("{path}: message {index} on {topic} does not decode as {type_name}: {source}")]
    Decode {
        path: PathBuf,
        topic: String,
        type_name: String,
        index: u64,
        source: crate::msgs::MsgError,
    },
    #[error("{0}: output already exists (pass --overwrite to replace it)")]
    OutputExists(PathBuf),
    #[error("no message definition for {0} in msgs/: cannot write it")]
    UnknownType(String),
}
