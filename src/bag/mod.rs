//! MCAP bags as rosbag2 writes them (profile `ros2`, schema encoding `ros2msg`, message
//! encoding `cdr`): a writer for ROS messages and a streaming reader.
//!
//! The reader pulls bytes incrementally, so memory is bounded by the largest chunk or record,
//! never by the bag's length. It reads indexed and unindexed files, chunked or not, compressed
//! with zstd, lz4 or not at all. A truncated or corrupt bag yields every valid message up to the
//! damage, then one [`BagError::Damaged`] that says where reading stopped.

pub mod from_bop;

pub use from_bop::Topics;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::ros::{self, RosMessage};

/// Largest single record the reader accepts (a 4K rgb8 image is 25 MB), bytes.
pub const RECORD_LIMIT_BYTES: usize = 256 << 20;

/// rosbag2's QoS profile text for a reliable, volatile, keep-last publisher (what
/// `ros2 bag record` stores in each channel's `offered_qos_profiles`).
const RELIABLE_QOS: &str = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  \
deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    \
nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    \
nsec: 854775807\n  avoid_ros_namespace_conventions: false\n";

/// A bag could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file could not be opened or created.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("writing {path}: {why}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The writer's message.
        why: String,
    },
    /// Reading stopped at damage: truncation, a bad record or CRC, an unknown compression.
    #[error("{path}: bag damaged after {messages} messages (last log time {last_log_time_ns:?} ns, near byte {offset}): {why}")]
    Damaged {
        /// The file.
        path: PathBuf,
        /// Messages read successfully before the damage.
        messages: u64,
        /// Log time of the last good message.
        last_log_time_ns: Option<u64>,
        /// Bytes of the file consumed when the damage was found.
        offset: u64,
        /// The reader's message.
        why: String,
    },
}

/// A channel of a bag being written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ChannelId(u16);

/// Writes a rosbag2-compatible MCAP file, zstd-compressed chunks, with summary and indexes.
pub struct BagWriter {
    path: PathBuf,
    inner: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, (u16, &'static str)>,
    sequence: u32,
}

impl std::fmt::Debug for BagWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagWriter")
            .field("path", &self.path)
            .field("channels", &self.channels)
            .finish_non_exhaustive()
    }
}

/// Options of a new bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BagOptions {
    /// zstd-compress chunks (rosbag2's default is none; Foxglove reads both).
    pub compress: bool,
    /// Target uncompressed chunk size, bytes.
    pub chunk_bytes: u64,
}

impl Default for BagOptions {
    fn default() -> Self {
        Self {
            compress: true,
            chunk_bytes: 4 << 20,
        }
    }
}

impl BagWriter {
    /// Creates (or truncates) `path`.
    ///
    /// # Errors
    /// [`BagError::Io`] or [`BagError::Write`].
    pub fn create(path: &Path, options: BagOptions) -> Result<Self, BagError> {
        let file = File::create(path).map_err(|source| BagError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let inner = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("metapose/", env!("CARGO_PKG_VERSION")))
            .compression(options.compress.then_some(mcap::Compression::Zstd))
            .chunk_size(Some(options.chunk_bytes))
            .create(BufWriter::new(file))
            .map_err(|e| BagError::Write {
                path: path.to_path_buf(),
                why: e.to_string(),
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            inner,
            channels: BTreeMap::new(),
            sequence: 0,
        })
    }

    fn write_error(&self, e: impl std::fmt::Display) -> BagError {
        BagError::Write {
            path: self.path.clone(),
            why: e.to_string(),
        }
    }

    /// The channel for `topic` carrying `T`, added (with its schema) on first use.
    ///
    /// # Errors
    /// [`BagError::Write`], also when `topic` already carries another type.
    pub fn channel<T: RosMessage>(&mut self, topic: &str) -> Result<ChannelId, BagError> {
        if let Some((id, ty)) = self.channels.get(topic) {
            if *ty != T::TYPE_NAME {
                return Err(self.write_error(format!(
                    "topic {topic} already carries {ty}, not {}",
                    T::TYPE_NAME
                )));
            }
            return Ok(ChannelId(*id));
        }
        let schema = self
            .inner
            .add_schema(T::TYPE_NAME, "ros2msg", T::schema_text().as_bytes())
            .map_err(|e| self.write_error(e))?;
        let metadata = BTreeMap::from([(
            "offered_qos_profiles".to_string(),
            RELIABLE_QOS.to_string(),
        )]);
        let id = self
            .inner
            .add_channel(schema, topic, "cdr", &metadata)
            .map_err(|e| self.write_error(e))?;
        self.channels
            .insert(topic.to_string(), (id, T::TYPE_NAME));
        Ok(ChannelId(id))
    }

    /// Writes one message; `log_time_ns` is also its publish time.
    ///
    /// # Errors
    /// [`BagError::Write`].
    pub fn write<T: RosMessage>(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), BagError> {
        self.write_payload(channel, log_time_ns, &ros::encode(msg))
    }

    /// Writes an already serialised CDR payload (with its encapsulation header).
    ///
    /// # Errors
    /// [`BagError::Write`].
    pub fn write_payload(
        &mut self,
        channel: ChannelId,
        log_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), BagError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel.0,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.inner
            .write_to_known_channel(&header, payload)
            .map_err(|e| self.write_error(e))
    }

    /// Writes the summary and closes the file.
    ///
    /// # Errors
    /// [`BagError::Write`].
    pub fn finish(mut self) -> Result<(), BagError> {
        self.inner.finish().map_err(|e| self.write_error(e))?;
        Ok(())
    }
}

/// One message read from a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct BagMessage {
    /// Topic.
    pub topic: Arc<str>,
    /// Schema (type) name, e.g. `sensor_msgs/msg/Image`; empty without a schema.
    pub type_name: Arc<str>,
    /// The schema text (rosbag2 `ros2msg`), empty without a schema.
    pub schema: Arc<[u8]>,
    /// Message encoding (`cdr` for ROS 2 bags).
    pub encoding: Arc<str>,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Payload (CDR with its encapsulation header for `cdr`).
    pub data: Vec<u8>,
}

impl BagMessage {
    /// Decodes the payload as `T` after checking the type name.
    ///
    /// # Errors
    /// [`ros::CdrError`] for another type, another encoding or a malformed payload.
    pub fn decode<T: RosMessage>(&self) -> Result<T, ros::CdrError> {
        if &*self.type_name != T::TYPE_NAME || &*self.encoding != "cdr" {
            return Err(ros::CdrError::Body {
                type_name: T::TYPE_NAME,
                why: format!(
                    "topic {} carries {} ({})",
                    self.topic, self.type_name, self.encoding
                ),
            });
        }
        ros::decode(&self.data)
    }
}

/// Counts the bytes the MCAP reader pulls (it keeps its source while iterating).
struct Counting<R> {
    inner: R,
    bytes: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// Interned strings of one channel, so that messages share them.
struct ChannelInfo {
    topic: Arc<str>,
    type_name: Arc<str>,
    schema: Arc<[u8]>,
    encoding: Arc<str>,
}

/// Streams the messages of a bag in file order; see the module documentation.
pub struct BagReader<R: Read = BufReader<File>> {
    path: PathBuf,
    inner: mcap::io::MessageReader<Counting<R>>,
    channels: BTreeMap<u16, ChannelInfo>,
    bytes: Arc<AtomicU64>,
    messages: u64,
    last_log_time: Option<u64>,
    failed: bool,
}

impl BagReader {
    /// Opens a bag file.
    ///
    /// # Errors
    /// [`BagError::Io`] when it cannot be opened.
    pub fn open(path: &Path) -> Result<Self, BagError> {
        let file = File::open(path).map_err(|source| BagError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self::from_reader(path, BufReader::with_capacity(1 << 20, file)))
    }
}

impl<R: Read> BagReader<R> {
    /// Reads a bag from any byte source; `path` only names it in errors.
    pub fn from_reader(path: &Path, source: R) -> Self {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(RECORD_LIMIT_BYTES);
        let bytes = Arc::new(AtomicU64::new(0));
        Self {
            path: path.to_path_buf(),
            inner: mcap::io::MessageReader::new_with_options(
                Counting {
                    inner: source,
                    bytes: bytes.clone(),
                },
                options,
            ),
            channels: BTreeMap::new(),
            bytes,
            messages: 0,
            last_log_time: None,
            failed: false,
        }
    }

    /// Messages read so far.
    pub fn messages_read(&self) -> u64 {
        self.messages
    }
}

impl<R: Read> Iterator for BagReader<R> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        match self.inner.next()? {
            Ok(m) => {
                self.messages += 1;
                self.last_log_time = Some(m.log_time);
                let ch = &m.channel;
                let info = self.channels.entry(ch.id).or_insert_with(|| ChannelInfo {
                    topic: ch.topic.as_str().into(),
                    type_name: ch
                        .schema
                        .as_ref()
                        .map_or("", |s| s.name.as_str())
                        .into(),
                    schema: ch.schema.as_ref().map_or(&[][..], |s| &s.data[..]).into(),
                    encoding: ch.message_encoding.as_str().into(),
                });
                Some(Ok(BagMessage {
                    topic: info.topic.clone(),
                    type_name: info.type_name.clone(),
                    schema: info.schema.clone(),
                    encoding: info.encoding.clone(),
                    log_time_ns: m.log_time,
                    data: m.data.into_owned(),
                }))
            }
            Err(e) => {
                self.failed = true;
                Some(Err(BagError::Damaged {
                    path: self.path.clone(),
                    messages: self.messages,
                    last_log_time_ns: self.last_log_time,
                    offset: self.bytes.load(Ordering::Relaxed),
                    why: e.to_string(),
                }))
            }
        }
    }
}
