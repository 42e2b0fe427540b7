use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use mcap::{McapError, Summary};

use super::metadata::MetadataFile;
use super::{BagError, TopicInfo, TopicList, io_error};

/// An opened bag: its MCAP files and, where the bag declares them, its topics.
#[derive(Debug, Clone)]
pub struct Bag {
    path: PathBuf,
    files: Vec<PathBuf>,
    topics: Option<Vec<TopicInfo>>,
}

/// One message as stored: its channel and its CDR payload.
#[derive(Debug, Clone)]
pub struct BagMessage {
    pub channel: Arc<mcap::Channel<'static>>,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

impl BagMessage {
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }

    pub fn type_name(&self) -> &str {
        self.channel.schema.as_ref().map_or("", |s| s.name.as_str())
    }
}

impl Bag {
    /// Opens a rosbag2 directory or a bare `.mcap` file.
    pub fn open(path: &Path) -> Result<Bag, BagError> {
        if !path.exists() {
            return Err(BagError::NotFound(path.to_path_buf()));
        }
        let (files, declared) = if path.is_dir() {
            let meta = path.join("metadata.yaml");
            if meta.is_file() {
                let text = std::fs::read_to_string(&meta).map_err(io_error(&meta))?;
                let info: MetadataFile =
                    yaml_serde::from_str(&text).map_err(|source| BagError::Metadata {
                        path: meta.clone(),
                        source,
                    })?;
                let info = info.rosbag2_bagfile_information;
                let files: Vec<PathBuf> = info
                    .relative_file_paths
                    .iter()
                    .map(|f| path.join(f))
                    .collect();
                if let Some(missing) = files.iter().find(|f| !f.is_file()) {
                    return Err(BagError::NotFound(missing.clone()));
                }
                let topics = info
                    .topics_with_message_count
                    .iter()
                    .map(|t| TopicInfo {
                        name: t.topic_metadata.name.clone(),
                        type_name: t.topic_metadata.type_name.clone(),
                        count: Some(t.message_count),
                    })
                    .collect();
                (files, Some(topics))
            } else {
                let mut files: Vec<PathBuf> = std::fs::read_dir(path)
                    .map_err(io_error(path))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
                    .collect();
                files.sort();
                (files, None)
            }
        } else {
            (vec![path.to_path_buf()], None)
        };
        if files.is_empty() {
            return Err(BagError::NoMcap(path.to_path_buf()));
        }
        let topics = match declared {
            Some(t) => Some(t),
            None if files.len() == 1 => summary_topics(&files[0])?,
            None => None,
        };
        Ok(Bag {
            path: path.to_path_buf(),
            files,
            topics,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The bag's name: its directory name, or the file name without `.mcap`.
    pub fn name(&self) -> String {
        let stem = if self.path.is_dir() {
            self.path.file_name()
        } else {
            self.path.file_stem()
        };
        stem.map_or_else(
            || self.path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        )
    }

    /// Topics as declared by metadata.yaml or the MCAP summary; `None` when neither is readable
    /// (a truncated bare `.mcap`), in which case topics are checked while streaming.
    pub fn topics(&self) -> Option<&[TopicInfo]> {
        self.topics.as_deref()
    }

    /// Fails early when the bag declares its topics and `topic` is missing or of another type.
    /// Returns the declared type.
    pub fn check_topic(&self, topic: &str, types: &[&str]) -> Result<Option<String>, BagError> {
        let Some(topics) = &self.topics else {
            return Ok(None);
        };
        let Some(found) = topics.iter().find(|t| t.name == topic) else {
            return Err(BagError::MissingTopic {
                path: self.path.clone(),
                topic: topic.to_string(),
                available: TopicList(topics.clone()),
            });
        };
        if !types.contains(&found.type_name.as_str()) {
            return Err(BagError::WrongType {
                path: self.path.clone(),
                topic: topic.to_string(),
                found: found.type_name.clone(),
                expected: types.join(" or "),
                available: TopicList(topics.clone()),
            });
        }
        Ok(Some(found.type_name.clone()))
    }

    /// Streams every message, in log-time order where the file indexes its chunks (see
    /// [`Source`]); memory stays bounded by a chunk.
    pub fn messages(&self) -> Messages {
        Messages {
            files: self.files.clone(),
            next_file: 0,
            current: None,
            read: 0,
            last_log_time: None,
            done: false,
        }
    }
}

fn summary_topics(file: &Path) -> Result<Option<Vec<TopicInfo>>, BagError> {
    let Some(summary) = read_summary(file)? else {
        return Ok(None);
    };
    let counts = summary.stats.map(|s| s.channel_message_counts);
    let mut topics: Vec<TopicInfo> = summary
        .channels
        .values()
        .map(|c| TopicInfo {
            name: c.topic.clone(),
            type_name: c.schema.as_ref().map_or(String::new(), |s| s.name.clone()),
            count: counts.as_ref().and_then(|m| m.get(&c.id).copied()),
        })
        .collect();
    topics.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(Some(topics))
}

/// The file's summary section, or `None` where it has none or it is damaged (a bag cut short
/// loses its summary): such a file is still read, front to back.
fn read_summary(path: &Path) -> Result<Option<Summary>, BagError> {
    let mut file = File::open(path).map_err(io_error(path))?;
    let size = file.metadata().map_err(io_error(path))?.len();
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(MAX_RECORD_BYTES),
    );
    while let Some(event) = reader.next_event() {
        match event {
            Ok(SummaryReadEvent::ReadRequest(n)) => {
                let read = file.read(reader.insert(n)).map_err(io_error(path))?;
                reader.notify_read(read);
            }
            Ok(SummaryReadEvent::SeekRequest(to)) => {
                reader.notify_seeked(file.seek(to).map_err(io_error(path))?);
            }
            Err(_) => return Ok(None),
        }
    }
    Ok(reader.finish())
}

/// Counts bytes taken from the file, to say where a damaged bag stopped.
struct Counting {
    file: File,
    bytes: Arc<AtomicU64>,
}

impl Read for Counting {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.file.read(buf)?;
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// How one file's messages are taken out of it.
enum Source {
    /// The summary indexes the chunks: messages come in log-time order whatever order they were
    /// written in, one chunk in memory at a time (more only where chunks overlap in time).
    Indexed {
        file: File,
        channels: HashMap<u16, Arc<mcap::Channel<'static>>>,
        reader: Box<IndexedReader>,
        chunk: Vec<u8>,
    },
    /// No summary (a bag cut short, or written without chunk indexes): front to back, in the
    /// order written. Out-of-order stamps are then the pipeline's to drop.
    Linear(Box<mcap::io::MessageReader<BufReader<Counting>>>),
}

struct OpenFile {
    path: PathBuf,
    size: u64,
    /// How far into the file reading has got, for the error that says where it stopped.
    bytes: Arc<AtomicU64>,
    source: Source,
}

impl OpenFile {
    fn open(path: PathBuf) -> Result<OpenFile, BagError> {
        let summary = read_summary(&path)?.filter(|s| !s.chunk_indexes.is_empty());
        let file = File::open(&path).map_err(io_error(&path))?;
        let size = file.metadata().map_err(io_error(&path))?.len();
        let bytes = Arc::new(AtomicU64::new(0));
        let indexed = summary.and_then(|summary| {
            let options = IndexedReaderOptions::new().with_record_length_limit(MAX_RECORD_BYTES);
            // An index that does not add up is no worse than no index: read front to back.
            IndexedReader::new_with_options(&summary, options)
                .ok()
                .map(|reader| (summary.channels, reader))
        });
        let source = match indexed {
            Some((channels, reader)) => Source::Indexed {
                file,
                channels,
                reader: Box::new(reader),
                chunk: Vec::new(),
            },
            None => Source::Linear(Box::new(mcap::io::MessageReader::new_with_options(
                BufReader::with_capacity(
                    1 << 16,
                    Counting {
                        file,
                        bytes: bytes.clone(),
                    },
                ),
                mcap::sans_io::LinearReaderOptions::default()
                    .with_record_length_limit(MAX_RECORD_BYTES),
            ))),
        };
        Ok(OpenFile {
            path,
            size,
            bytes,
            source,
        })
    }

    fn next(&mut self) -> Option<Result<BagMessage, McapError>> {
        match &mut self.source {
            Source::Linear(reader) => Some(reader.next()?.map(|m| BagMessage {
                channel: m.channel,
                log_time_ns: m.log_time,
                data: m.data.into_owned(),
            })),
            Source::Indexed {
                file,
                channels,
                reader,
                chunk,
            } => loop {
                match reader.next_event()? {
                    Ok(IndexedReadEvent::ReadChunkRequest { offset, length }) => {
                        let read = file
                            .seek(SeekFrom::Start(offset))
                            .and_then(|_| {
                                chunk.resize(length, 0);
                                file.read_exact(chunk)
                            })
                            .map_err(McapError::from)
                            .and_then(|()| reader.insert_chunk_record_data(offset, chunk));
                        if let Err(e) = read {
                            return Some(Err(e));
                        }
                        self.bytes.store(offset + length as u64, Ordering::Relaxed);
                    }
                    Ok(IndexedReadEvent::Message { header, data }) => {
                        return Some(match channels.get(&header.channel_id) {
                            Some(channel) => Ok(BagMessage {
                                channel: channel.clone(),
                                log_time_ns: header.log_time,
                                data: data.to_vec(),
                            }),
                            None => Err(McapError::UnknownChannel(
                                header.sequence,
                                header.channel_id,
                            )),
                        });
                    }
                    Err(e) => return Some(Err(e)),
                }
            },
        }
    }
}

/// Larger records (chunks, after decompression) are taken for damage: a corrupt length field would
/// otherwise have the reader allocate whatever it says (the harness in `tests/fuzz.rs` found
/// 1.4e18 bytes asked for, which aborts the process). rosbag2 writes chunks of about 1 MB.
const MAX_RECORD_BYTES: usize = 256 << 20;

/// Iterator over a bag's messages. After an error it yields nothing more.
pub struct Messages {
    files: Vec<PathBuf>,
    next_file: usize,
    current: Option<OpenFile>,
    read: u64,
    last_log_time: Option<u64>,
    done: bool,
}

impl Messages {
    /// Messages yielded so far.
    pub fn read_count(&self) -> u64 {
        self.read
    }

    fn open_next(&mut self) -> Result<bool, BagError> {
        let Some(path) = self.files.get(self.next_file).cloned() else {
            return Ok(false);
        };
        self.next_file += 1;
        self.current = Some(OpenFile::open(path)?);
        Ok(true)
    }
}

impl Iterator for Messages {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        while !self.done {
            let Some(open) = &mut self.current else {
                match self.open_next() {
                    Ok(true) => continue,
                    Ok(false) => self.done = true,
                    Err(e) => {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
                continue;
            };
            match open.next() {
                Some(Ok(m)) => {
                    self.read += 1;
                    self.last_log_time = Some(m.log_time_ns);
                    return Some(Ok(m));
                }
                Some(Err(source)) => {
                    self.done = true;
                    return Some(Err(BagError::Mcap {
                        path: open.path.clone(),
                        messages: self.read,
                        last_stamp: self.last_log_time.map_or_else(
                            || "none".to_string(),
                            |t| format!("{:.3} s", t as f64 * 1e-9),
                        ),
                        offset: open.bytes.load(Ordering::Relaxed),
                        size: open.size,
                        source,
                    }));
                }
                None => self.current = None,
            }
        }
        None
    }
}
