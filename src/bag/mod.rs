//! MCAP bags as rosbag2 writes them (profile `ros2`, schema encoding `ros2msg`, message
//! encoding `cdr`): a writer for ROS messages and a streaming reader.
//!
//! The reader pulls bytes incrementally, so memory is bounded by the largest chunk or record,
//! never by the bag's length. It reads indexed and unindexed files, chunked or not, compressed
//! with zstd, lz4 or not at all. A truncated or corrupt bag yields every valid message up to the
//! damage, then one [`BagError::Damaged`] that says where reading stopped.

pub mod from_bop;
mod layout;

pub use from_bop::Topics;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::{Path, PathBuf};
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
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

/// Chunk compression of a new bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagCompression {
    /// Uncompressed chunks (rosbag2's default).
    None,
    /// zstd (what `ros2 bag record --compression-format zstd` writes).
    Zstd,
    /// lz4.
    Lz4,
}

/// Options of a new bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BagOptions {
    /// Chunk compression (Foxglove and rosbag2 read all three).
    pub compression: BagCompression,
    /// Group messages into chunks (otherwise each record stands alone).
    pub chunked: bool,
    /// Write message/chunk indexes and the summary section (seekable readers use them).
    pub indexed: bool,
    /// Target uncompressed chunk size, bytes.
    pub chunk_bytes: u64,
}

impl Default for BagOptions {
    fn default() -> Self {
        Self {
            compression: BagCompression::Zstd,
            chunked: true,
            indexed: true,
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
        let compression = match options.compression {
            BagCompression::None => None,
            BagCompression::Zstd => Some(mcap::Compression::Zstd),
            BagCompression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let inner = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("metapose/", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .use_chunks(options.chunked)
            .chunk_size(Some(options.chunk_bytes))
            .emit_message_indexes(options.indexed)
            .emit_chunk_indexes(options.indexed)
            .emit_summary_records(options.indexed)
            .emit_summary_offsets(options.indexed)
            .emit_statistics(options.indexed)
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
        let metadata =
            BTreeMap::from([("offered_qos_profiles".to_string(), RELIABLE_QOS.to_string())]);
        let id = self
            .inner
            .add_channel(schema, topic, "cdr", &metadata)
            .map_err(|e| self.write_error(e))?;
        self.channels.insert(topic.to_string(), (id, T::TYPE_NAME));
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

/// Interned strings of one channel, so that messages share them.
#[derive(Clone, PartialEq)]
struct ChannelInfo {
    topic: Arc<str>,
    type_name: Arc<str>,
    schema: Arc<[u8]>,
    encoding: Arc<str>,
}

/// A schema as its record gives it.
#[derive(PartialEq)]
struct SchemaInfo {
    name: Arc<str>,
    data: Arc<[u8]>,
}

/// Streams the messages of a bag in file order; see the module documentation.
///
/// It drives the `mcap` crate's sans-io linear reader itself, so that each record's body is
/// checked by [`layout::check_record`] before the crate parses it: no declared length is
/// trusted beyond the bytes the record has, and memory stays bounded by the record size limit.
pub struct BagReader<R: Read = BufReader<File>> {
    path: PathBuf,
    source: R,
    inner: mcap::sans_io::LinearReader,
    definitions: Definitions,
    bytes: u64,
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
        Ok(Self::from_reader(
            path,
            BufReader::with_capacity(1 << 20, file),
        ))
    }
}

/// What one record contributed.
enum Step {
    /// A message to hand out.
    Message(BagMessage),
    /// A record that defines something or is skipped; read on.
    Continue,
}

impl<R: Read> BagReader<R> {
    /// Reads a bag from any byte source; `path` only names it in errors.
    pub fn from_reader(path: &Path, source: R) -> Self {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_record_length_limit(RECORD_LIMIT_BYTES);
        Self {
            path: path.to_path_buf(),
            source,
            inner: mcap::sans_io::LinearReader::new_with_options(options),
            definitions: Definitions::default(),
            bytes: 0,
            messages: 0,
            last_log_time: None,
            failed: false,
        }
    }

    /// Messages read so far.
    pub fn messages_read(&self) -> u64 {
        self.messages
    }

    fn damaged(&mut self, why: String) -> BagError {
        self.failed = true;
        BagError::Damaged {
            path: self.path.clone(),
            messages: self.messages,
            last_log_time_ns: self.last_log_time,
            offset: self.bytes,
            why,
        }
    }
}

/// The schemas and channels seen so far.
#[derive(Default)]
struct Definitions {
    schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, ChannelInfo>,
}

/// Files a definition under its id; a repeat must be identical (the summary section repeats
/// them), a different one is damage.
fn define<T: PartialEq>(
    map: &mut BTreeMap<u16, T>,
    id: u16,
    info: T,
    what: &str,
) -> Result<(), String> {
    match map.get(&id) {
        Some(known) if *known != info => Err(format!("{what} {id} redefined differently")),
        Some(_) => Ok(()),
        None => {
            map.insert(id, info);
            Ok(())
        }
    }
}

impl Definitions {
    /// Checks, parses and files one record.
    fn file(&mut self, opcode: u8, body: &[u8]) -> Result<Step, String> {
        layout::check_record(opcode, body).map_err(|e| e.to_string())?;
        // The layout check covers the crate's known panics (an attachment shorter than its own
        // header sliced out of bounds); the guard stays for any other.
        let parsed = std::panic::catch_unwind(|| mcap::parse_record(opcode, body))
            .map_err(|panic| {
                let why = panic
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "unknown panic".into());
                format!("malformed record (the MCAP parser panicked: {why})")
            })?
            .map_err(|e| e.to_string())?;
        match parsed {
            mcap::records::Record::Schema { header, data } => {
                let info = SchemaInfo {
                    name: header.name.as_str().into(),
                    data: data.as_ref().into(),
                };
                define(&mut self.schemas, header.id, info, "schema")?;
            }
            mcap::records::Record::Channel(ch) => {
                let (type_name, schema) = if ch.schema_id == 0 {
                    (Arc::from(""), Arc::from(&[][..]))
                } else {
                    let s = self.schemas.get(&ch.schema_id).ok_or_else(|| {
                        format!(
                            "channel {} refers to unknown schema {}",
                            ch.id, ch.schema_id
                        )
                    })?;
                    (s.name.clone(), s.data.clone())
                };
                let info = ChannelInfo {
                    topic: ch.topic.as_str().into(),
                    type_name,
                    schema,
                    encoding: ch.message_encoding.as_str().into(),
                };
                define(&mut self.channels, ch.id, info, "channel")?;
            }
            mcap::records::Record::Message { header, data } => {
                let info = self.channels.get(&header.channel_id).ok_or_else(|| {
                    format!(
                        "message {} on unknown channel {}",
                        header.sequence, header.channel_id
                    )
                })?;
                return Ok(Step::Message(BagMessage {
                    topic: info.topic.clone(),
                    type_name: info.type_name.clone(),
                    schema: info.schema.clone(),
                    encoding: info.encoding.clone(),
                    log_time_ns: header.log_time,
                    data: data.into_owned(),
                }));
            }
            _ => {}
        }
        Ok(Step::Continue)
    }
}

impl<R: Read> Iterator for BagReader<R> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        loop {
            let event = match self.inner.next_event()? {
                Ok(event) => event,
                Err(e) => return Some(Err(self.damaged(e.to_string()))),
            };
            match event {
                mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                    // `Read` says retry on `Interrupted`; notifying zero bytes signals EOF.
                    let read = loop {
                        match self.source.read(self.inner.insert(need)) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                            Err(e) => return Some(Err(self.damaged(format!("read error: {e}")))),
                        }
                    };
                    self.bytes += read as u64;
                    self.inner.notify_read(read);
                }
                mcap::sans_io::LinearReadEvent::Record { data, opcode } => {
                    match self.definitions.file(opcode, data) {
                        Ok(Step::Message(m)) => {
                            self.messages += 1;
                            self.last_log_time = Some(m.log_time_ns);
                            return Some(Ok(m));
                        }
                        Ok(Step::Continue) => {}
                        Err(why) => return Some(Err(self.damaged(why))),
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::builtin_interfaces::Time;
    use crate::ros::msgs::sensor_msgs::Image;
    use crate::ros::msgs::std_msgs::Header;
    use crate::ros::msgs::vision_msgs::Detection2DArray;

    fn image(i: u32) -> Image {
        Image {
            header: Header {
                stamp: Time::from_nanos(u64::from(i) * 1_000),
                frame_id: "cam".into(),
            },
            height: 4,
            width: 4,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 12,
            data: (0..48).map(|v| (v as u32 * 7 + i) as u8).collect(),
        }
    }

    fn write(path: &Path, options: BagOptions, n: u32) {
        let mut bag = BagWriter::create(path, options).unwrap();
        let img = bag.channel::<Image>("/image").unwrap();
        let det = bag.channel::<Detection2DArray>("/detections").unwrap();
        assert_eq!(bag.channel::<Image>("/image").unwrap(), img);
        assert!(bag.channel::<Detection2DArray>("/image").is_err());
        for i in 0..n {
            bag.write(img, u64::from(i) * 1_000, &image(i)).unwrap();
            bag.write(det, u64::from(i) * 1_000, &Detection2DArray::default())
                .unwrap();
        }
        bag.finish().unwrap();
    }

    #[test]
    fn every_layout_and_compression_reads_back() {
        let dir = std::env::temp_dir().join(format!("metapose-bagfmt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for compression in [
            BagCompression::None,
            BagCompression::Zstd,
            BagCompression::Lz4,
        ] {
            for (chunked, indexed) in [(true, true), (true, false), (false, true), (false, false)] {
                let path = dir.join(format!("{compression:?}-{chunked}-{indexed}.mcap"));
                let options = BagOptions {
                    compression,
                    chunked,
                    indexed,
                    chunk_bytes: 256,
                };
                write(&path, options, 20);
                let msgs: Vec<BagMessage> = BagReader::open(&path)
                    .unwrap()
                    .map(|m| m.unwrap())
                    .collect();
                assert_eq!(msgs.len(), 40, "{options:?}");
                assert_eq!(&*msgs[2].type_name, "sensor_msgs/msg/Image");
                assert_eq!(msgs[2].decode::<Image>().unwrap(), image(1));
                assert!(msgs[3].decode::<Image>().is_err(), "type is checked");
                let schema = String::from_utf8(msgs[0].schema.to_vec()).unwrap();
                assert!(schema.contains("MSG: std_msgs/Header"));
            }
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_truncated_bag_yields_its_valid_prefix_then_says_where_it_stopped() {
        let dir = std::env::temp_dir().join(format!("metapose-bagcut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("full.mcap");
        write(
            &path,
            BagOptions {
                chunk_bytes: 512,
                ..Default::default()
            },
            50,
        );
        let bytes = std::fs::read(&path).unwrap();
        for frac in [0.3, 0.7, 0.95] {
            let cut = (bytes.len() as f64 * frac) as usize;
            let r =
                BagReader::from_reader(Path::new("cut.mcap"), std::io::Cursor::new(&bytes[..cut]));
            let all: Vec<_> = r.collect();
            let (good, bad): (Vec<_>, Vec<_>) = all.into_iter().partition(Result::is_ok);
            assert_eq!(bad.len(), 1, "exactly one error, at the end");
            // A cut inside the summary section keeps every message; one in the data, a prefix.
            assert!(
                !good.is_empty() && good.len() <= 100,
                "{frac}: {} good",
                good.len()
            );
            if frac < 0.5 {
                assert!(good.len() < 100, "{frac}: {} good", good.len());
            }
            match &bad[0] {
                Err(BagError::Damaged {
                    messages, offset, ..
                }) => {
                    assert_eq!(*messages as usize, good.len());
                    assert!(*offset as usize <= cut);
                }
                other => panic!("{other:?}"),
            }
        }
        // Garbage is an error, not a panic.
        let junk = BagReader::from_reader(Path::new("junk"), std::io::Cursor::new(vec![7u8; 100]));
        assert_eq!(junk.filter(Result::is_err).count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
