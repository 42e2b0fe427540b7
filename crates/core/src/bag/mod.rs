//! Bag I/O: rosbag2 directories (metadata.yaml + .mcap) and bare `.mcap` files, read as a stream
//! and written atomically (temporary name, renamed when finalised).

mod metadata;
mod reader;
mod samples;
mod writer;

use std::fmt;
use std::path::{Path, PathBuf};

pub use reader::{Bag, BagMessage, Messages};
pub use samples::{GROUND_TRUTH_MAX_GAP, GROUND_TRUTH_TYPES, Sample, Samples, Topics};
pub use writer::{BagWriter, TopicId};

/// Bags under `dir`, in path order: rosbag2 directories (with metadata.yaml) and loose .mcap
/// files; `dir` itself when it is one.
pub fn find_bags(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    if !dir.exists() {
        return Err(BagError::NotFound(dir.to_path_buf()));
    }
    if dir.is_file() || dir.join("metadata.yaml").is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io_error(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    paths.sort();
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            out.extend(find_bags(&p)?);
        } else if p.extension().is_some_and(|e| e == "mcap") {
            out.push(p);
        }
    }
    Ok(out)
}

/// Maps an I/O error to one that names the file.
fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> BagError + '_ {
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
        source: yaml_serde::Error,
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
