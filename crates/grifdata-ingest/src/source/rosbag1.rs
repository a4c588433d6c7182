//! ROS 1 bags: one `.bag` file in rosbag format 2.0. A bag is a sequence of records (a
//! length-prefixed header of `name=value` fields, then length-prefixed data): the bag header,
//! chunks (uncompressed, `bz2` or `lz4`, the LZ4 frame format) holding connection and
//! message records, and after them an index section (the connections again, chunk infos).
//! Connections carry the topic, the type (`sensor_msgs/Image`) and the full message
//! definition; messages carry their connection, a receive time and a payload in ROS 1
//! serialization. They are fed to the log reader as schema, channel (message encoding
//! `ros1`) and message records, as rosbag2 is, so mapping, alignment and the message
//! decoders ([`crate::cdr::decode_ros1`]) are the ones every log shares. A bag is one
//! episode, like one MCAP file.
//!
//! The records are read in file order, chunk by chunk; a file cut short keeps every whole
//! chunk before the cut (the log reader names the cut), and a chunk that cannot be
//! decompressed or parsed is named as corrupt.
//!
//! Written here rather than on the `rosbag` crate (0.6.3): that crate memory-maps the file
//! and slices it from the bag header's `index_pos`, so a bag whose recorder never closed it
//! (`index_pos` 0) or one cut short panics or fails instead of yielding its whole chunks; it
//! also pins the older C `bzip2` 0.4. The format is small: this file is its whole reader.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use mcap::records::{Channel, MessageHeader, Record, SchemaHeader};

use grifdata_format::{SourceFormat, SourceHash};

use super::log::{self, LogScan, PassEnd};
use super::{Format, Scanned, Sink, Unit};
use crate::cdr;
use crate::log_error::LogError;
use crate::recipe::{McapRecipe, Recipe, TopicInfo};
use crate::skip::Skip;

/// What every bag begins with.
const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

/// Record op codes (the `op` header field).
mod op {
    pub(super) const MESSAGE_DATA: u8 = 0x02;
    pub(super) const BAG_HEADER: u8 = 0x03;
    pub(super) const CHUNK: u8 = 0x05;
    pub(super) const CONNECTION: u8 = 0x07;
}

/// A record header longer than this is taken as corrupt (real ones are under 1 KiB).
const HEADER_LIMIT: u32 = 1 << 24;

/// The largest index section the scan reads whole (its records are tens of bytes a chunk).
const INDEX_LIMIT: u64 = 1 << 28;

/// What can go wrong reading a bag.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// The file cannot be opened.
    #[error("cannot open: {0}")]
    Open(std::io::Error),
    /// A read failed.
    #[error("read failed at byte {offset}: {cause}")]
    Read {
        /// Where.
        offset: u64,
        /// The OS error.
        cause: std::io::Error,
    },
    /// The file does not begin with the rosbag 2.0 magic.
    #[error(
        "not a ROS 1 bag in rosbag format 2.0: it does not begin with \"#ROSBAG V2.0\" (bags of format 1.2 and older are not read)"
    )]
    Magic,
    /// The file ends inside a record (a recorder that stopped mid-write, a copy cut short).
    #[error("the file ends inside the {what} that begins at byte {at}")]
    Cut {
        /// The record cut short: "record header", "chunk", ...
        what: &'static str,
        /// Where that record begins: everything before it was whole.
        at: u64,
    },
    /// A record whose header or data does not parse.
    #[error("{what} at byte {at}: {detail}")]
    Malformed {
        /// The record.
        what: &'static str,
        /// Where it begins.
        at: u64,
        /// What is wrong.
        detail: RecordError,
    },
    /// A chunk in a compression other than none, bz2 and lz4.
    #[error("chunk at byte {at} is compressed as {compression:?}; none, bz2 and lz4 are read")]
    Compression {
        /// Where the chunk begins.
        at: u64,
        /// Its `compression` field.
        compression: String,
    },
    /// A chunk whose data does not decompress to the size its header gives.
    #[error("chunk at byte {at} ({compression}) does not decompress: {cause}")]
    Decompress {
        /// Where the chunk begins.
        at: u64,
        /// `bz2` or `lz4`.
        compression: &'static str,
        /// The decompressor's words, or the sizes that differ.
        cause: String,
    },
}

/// What is wrong inside a record: its header's `name=value` fields (or those of a
/// connection record's data), or the records of a chunk. The detail of
/// [`BagError::Malformed`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    /// A record header longer than any real one (over `HEADER_LIMIT`): taken as corrupt.
    #[error("a header of {length} bytes")]
    HeaderTooLong {
        /// The header's declared length.
        length: u32,
    },
    /// The bytes end inside a field's 4-byte length.
    #[error("a field length is cut short")]
    FieldLengthCut,
    /// A field longer than what is left of the header.
    #[error("a field of {length} bytes runs past the header")]
    FieldPastEnd {
        /// The field's declared length.
        length: u32,
    },
    /// A field without the `=` between its name and its value.
    #[error("a field has no '='")]
    NoEquals,
    /// A field the record needs is not there.
    #[error("no {field} field")]
    MissingField {
        /// The field's name.
        field: &'static str,
    },
    /// A number field of another size than its type's.
    #[error("field {field} has {found} bytes, not {expected}")]
    BadLength {
        /// The field's name.
        field: &'static str,
        /// Bytes of its type: 4 for a `u32`, 8 for a `u64`.
        expected: usize,
        /// Bytes it has.
        found: usize,
    },
    /// A text field that is not UTF-8.
    #[error("field {field} is not UTF-8")]
    NotUtf8 {
        /// The field's name.
        field: &'static str,
    },
    /// A record header without its `op` field.
    #[error("no op field")]
    NoOp,
    /// A record inside a chunk that runs past the chunk's end.
    #[error("a record runs past the chunk's end")]
    PastChunk,
    /// More connections than the log's channel ids (`u16`) can number.
    #[error("more than 65535 connections")]
    TooManyConnections,
}

impl BagError {
    /// Where reading stopped: the start of the record in question.
    fn at(&self) -> u64 {
        match self {
            Self::Open(_) | Self::Magic => 0,
            Self::Read { offset, .. } => *offset,
            Self::Cut { at, .. }
            | Self::Malformed { at, .. }
            | Self::Compression { at, .. }
            | Self::Decompress { at, .. } => *at,
        }
    }

    /// The error as the log reader takes it: a clean cut, or corrupt data.
    fn into_pass_end(self) -> PassEnd {
        let offset = self.at();
        let cut = matches!(self, Self::Cut { .. });
        let cause = self.into();
        if cut {
            PassEnd::Cut { offset, cause }
        } else {
            PassEnd::Corrupt { offset, cause }
        }
    }
}

impl From<BagError> for LogError {
    fn from(error: BagError) -> Self {
        match error {
            BagError::Open(e) => LogError::io("open", None, &e),
            BagError::Read { offset, cause } => LogError::io("read", Some(offset), &cause),
            other => LogError::Bag {
                message: other.to_string(),
            },
        }
    }
}

/// The ROS 1 bag format.
pub struct Rosbag1;

impl Format for Rosbag1 {
    fn name(&self) -> &'static str {
        "ROS 1 bag"
    }

    fn record_format(&self) -> SourceFormat {
        SourceFormat::Rosbag1
    }

    fn probe(&self, path: &Path) -> bool {
        path.is_file() && super::has_extension(path, "bag")
    }

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: SourceHash,
    ) -> Result<Scanned, Skip> {
        let path = unit.path.as_path();
        let scan = scan(path, hash).map_err(|e| Skip::Unreadable {
            format: self.name(),
            cause: e.into(),
        })?;
        log::scanned(path, scan, recipe, fps, &mut |on_record| {
            feed(path, &mut |_| {}, on_record)
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let path = unit.path.as_path();
        log::read(path, scanned, cameras, sink, &mut |on_bytes, on_record| {
            feed(path, on_bytes, on_record)
        });
    }

    fn partial_mapping(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
    ) -> Option<(String, McapRecipe)> {
        let mut file = std::fs::File::open(&unit.path).ok()?;
        let size = file.metadata().ok()?.len();
        let topics = topics(&mut file, size, &unit.path).ok()?;
        log::partial_mapping(&topics, &[], &unit.path, recipe, fps)
    }
}

/// One connection: a topic with its type and message definition.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Connection {
    id: u32,
    topic: String,
    kind: String,
    definition: Vec<u8>,
    md5sum: String,
    callerid: Option<String>,
}

/// The `name=value` fields of a record header (or of a connection record's data).
struct Fields<'a>(Vec<(&'a [u8], &'a [u8])>);

impl<'a> Fields<'a> {
    fn parse(mut bytes: &'a [u8]) -> Result<Self, RecordError> {
        let mut fields = Vec::new();
        while !bytes.is_empty() {
            let (length, rest) = split_u32(bytes).ok_or(RecordError::FieldLengthCut)?;
            let field = rest
                .get(..length as usize)
                .ok_or(RecordError::FieldPastEnd { length })?;
            let equals = field
                .iter()
                .position(|b| *b == b'=')
                .ok_or(RecordError::NoEquals)?;
            fields.push((&field[..equals], &field[equals + 1..]));
            bytes = &rest[length as usize..];
        }
        Ok(Self(fields))
    }

    fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.0
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
    }

    fn op(&self) -> Option<u8> {
        match self.get("op") {
            Some([op]) => Some(*op),
            _ => None,
        }
    }

    /// The value of field `name`, which the record needs.
    fn required(&self, name: &'static str) -> Result<&'a [u8], RecordError> {
        self.get(name)
            .ok_or(RecordError::MissingField { field: name })
    }

    /// The value of field `name` as `N` bytes.
    fn bytes<const N: usize>(&self, name: &'static str) -> Result<[u8; N], RecordError> {
        let value = self.required(name)?;
        <[u8; N]>::try_from(value).map_err(|_| RecordError::BadLength {
            field: name,
            expected: N,
            found: value.len(),
        })
    }

    fn u32(&self, name: &'static str) -> Result<u32, RecordError> {
        self.bytes(name).map(u32::from_le_bytes)
    }

    fn u64(&self, name: &'static str) -> Result<u64, RecordError> {
        self.bytes(name).map(u64::from_le_bytes)
    }

    fn text(&self, name: &'static str) -> Result<String, RecordError> {
        let value = self.required(name)?;
        String::from_utf8(value.to_vec()).map_err(|_| RecordError::NotUtf8 { field: name })
    }
}

fn split_u32(bytes: &[u8]) -> Option<(u32, &[u8])> {
    let (head, rest) = bytes.split_first_chunk::<4>()?;
    Some((u32::from_le_bytes(*head), rest))
}

/// The first record of `bytes` (inside a chunk, or the index section): header, data, rest.
fn split_record(bytes: &[u8]) -> Option<(&[u8], &[u8], &[u8])> {
    let (header_length, rest) = split_u32(bytes)?;
    let header = rest.get(..header_length as usize)?;
    let (data_length, rest) = split_u32(&rest[header_length as usize..])?;
    let data = rest.get(..data_length as usize)?;
    Some((header, data, &rest[data_length as usize..]))
}

/// A connection record: `conn` and `topic` in its header, the connection header (`topic`,
/// `type`, `md5sum`, `message_definition`, ...) in its data.
fn connection(header: &Fields<'_>, data: &[u8]) -> Result<Connection, RecordError> {
    let id = header.u32("conn")?;
    let inner = Fields::parse(data)?;
    let topic = inner.text("topic").or_else(|_| header.text("topic"))?;
    Ok(Connection {
        id,
        topic,
        kind: inner.text("type")?,
        definition: inner.get("message_definition").unwrap_or_default().to_vec(),
        md5sum: inner.text("md5sum").unwrap_or_default(),
        // The publishing node: several nodes on one topic are several connections.
        callerid: inner.text("callerid").ok(),
    })
}

/// The file, read forward in order; every byte consumed goes to `on_bytes`.
struct Input<'a> {
    file: BufReader<std::fs::File>,
    on_bytes: &'a mut dyn FnMut(&[u8]),
    offset: u64,
}

/// One top-level record, read whole.
struct RawRecord {
    at: u64,
    header: Vec<u8>,
    data: Vec<u8>,
}

impl Input<'_> {
    /// Up to `length` bytes (fewer only at the end of the file), allocated as they arrive
    /// so that a damaged length does not allocate gigabytes.
    fn take(&mut self, length: u64) -> Result<Vec<u8>, BagError> {
        let mut out = Vec::new();
        (&mut self.file)
            .take(length)
            .read_to_end(&mut out)
            .map_err(|cause| BagError::Read {
                offset: self.offset,
                cause,
            })?;
        (self.on_bytes)(&out);
        self.offset += out.len() as u64;
        Ok(out)
    }

    fn u32(&mut self, what: &'static str, at: u64) -> Result<u32, BagError> {
        let bytes = self.take(4)?;
        <[u8; 4]>::try_from(bytes.as_slice())
            .map(u32::from_le_bytes)
            .map_err(|_| BagError::Cut { what, at })
    }

    /// The next record, `None` at the end of the file.
    fn record(&mut self) -> Result<Option<RawRecord>, BagError> {
        let at = self.offset;
        let first = self.take(4)?;
        let header_length = match <[u8; 4]>::try_from(first.as_slice()) {
            Ok(b) => u32::from_le_bytes(b),
            Err(_) if first.is_empty() => return Ok(None),
            Err(_) => {
                return Err(BagError::Cut {
                    what: "record header",
                    at,
                });
            }
        };
        if header_length > HEADER_LIMIT {
            return Err(BagError::Malformed {
                what: "record",
                at,
                detail: RecordError::HeaderTooLong {
                    length: header_length,
                },
            });
        }
        let header = self.take(u64::from(header_length))?;
        if header.len() < header_length as usize {
            return Err(BagError::Cut {
                what: "record header",
                at,
            });
        }
        let what = match Fields::parse(&header).ok().and_then(|f| f.op()) {
            Some(op::CHUNK) => "chunk",
            _ => "record",
        };
        let data_length = self.u32(what, at)?;
        let data = self.take(u64::from(data_length))?;
        if data.len() < data_length as usize {
            return Err(BagError::Cut { what, at });
        }
        Ok(Some(RawRecord { at, header, data }))
    }
}

/// Turns connections and messages into log records, each connection once.
struct Emitter<'a> {
    on_record: &'a mut dyn FnMut(Record<'_>) -> bool,
    channel_of: HashMap<u32, u16>,
    sequence: u32,
}

impl Emitter<'_> {
    /// Emits the schema and channel of a connection seen for the first time.
    fn connection(&mut self, connection: Connection, at: u64) -> Result<bool, BagError> {
        if self.channel_of.contains_key(&connection.id) {
            return Ok(true);
        }
        let id = u16::try_from(self.channel_of.len() + 1).map_err(|_| BagError::Malformed {
            what: "connection",
            at,
            detail: RecordError::TooManyConnections,
        })?;
        self.channel_of.insert(connection.id, id);
        let schema = Record::Schema {
            header: SchemaHeader {
                id,
                name: connection.kind,
                encoding: "ros1msg".into(),
            },
            data: Cow::Owned(connection.definition),
        };
        let mut metadata = BTreeMap::new();
        if !connection.md5sum.is_empty() {
            metadata.insert("md5sum".to_owned(), connection.md5sum);
        }
        if let Some(caller) = connection.callerid {
            metadata.insert("callerid".to_owned(), caller);
        }
        Ok((self.on_record)(schema)
            && (self.on_record)(Record::Channel(Channel {
                id,
                schema_id: id,
                topic: connection.topic,
                message_encoding: cdr::ROS1.into(),
                metadata,
            })))
    }

    /// Emits a message of a known connection (one of an unknown connection is dropped).
    fn message(&mut self, header: &Fields<'_>, data: &[u8], at: u64) -> Result<bool, BagError> {
        let malformed = |detail: RecordError| BagError::Malformed {
            what: "message record",
            at,
            detail,
        };
        let conn = header.u32("conn").map_err(malformed)?;
        // `time`: seconds then nanoseconds, two little-endian u32.
        let time = header.u64("time").map_err(malformed)?;
        let log_time = (time & 0xffff_ffff) * 1_000_000_000 + (time >> 32);
        let Some(&channel_id) = self.channel_of.get(&conn) else {
            return Ok(true);
        };
        self.sequence = self.sequence.wrapping_add(1);
        Ok((self.on_record)(Record::Message {
            header: MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time,
                publish_time: log_time,
            },
            data: Cow::Borrowed(data),
        }))
    }

    /// The records of one chunk's (decompressed) data.
    fn chunk(&mut self, mut bytes: &[u8], at: u64) -> Result<bool, BagError> {
        let malformed = |detail: RecordError| BagError::Malformed {
            what: "chunk",
            at,
            detail,
        };
        while !bytes.is_empty() {
            let (header, data, rest) =
                split_record(bytes).ok_or_else(|| malformed(RecordError::PastChunk))?;
            bytes = rest;
            let fields = Fields::parse(header).map_err(malformed)?;
            let keep_going = match fields.op() {
                Some(op::CONNECTION) => {
                    self.connection(connection(&fields, data).map_err(malformed)?, at)?
                }
                Some(op::MESSAGE_DATA) => self.message(&fields, data, at)?,
                _ => true,
            };
            if !keep_going {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

/// A chunk's records, decompressed.
fn decompress<'d>(fields: &Fields<'_>, data: &'d [u8], at: u64) -> Result<Cow<'d, [u8]>, BagError> {
    let compression = fields.get("compression").unwrap_or_default();
    let size = fields.u32("size").map_err(|detail| BagError::Malformed {
        what: "chunk",
        at,
        detail,
    })?;
    let (name, mut out): (&'static str, Vec<u8>) = match compression {
        b"none" => return Ok(Cow::Borrowed(data)),
        b"bz2" => ("bz2", Vec::new()),
        b"lz4" => ("lz4", Vec::new()),
        other => {
            return Err(BagError::Compression {
                at,
                compression: String::from_utf8_lossy(other).into_owned(),
            });
        }
    };
    let failed = |cause: String| BagError::Decompress {
        at,
        compression: name,
        cause,
    };
    // At most one byte past the declared size is read: enough to tell that it is exceeded.
    let limit = u64::from(size) + 1;
    out.reserve(size as usize);
    let result = if name == "bz2" {
        bzip2::read::BzDecoder::new(data)
            .take(limit)
            .read_to_end(&mut out)
    } else {
        lz4::Decoder::new(data).and_then(|d| d.take(limit).read_to_end(&mut out))
    };
    result.map_err(|e| failed(e.to_string()))?;
    if out.len() != size as usize {
        return Err(failed(format!(
            "{} bytes come out, its header says {size}",
            out.len()
        )));
    }
    Ok(Cow::Owned(out))
}

/// Feeds the bag's connections (as a schema and a channel each) and messages as log
/// records, in file order, until `on_record` returns false; every byte read goes to
/// `on_bytes`.
fn feed(
    path: &Path,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    let file = std::fs::File::open(path).map_err(|e| LogError::io("open", None, &e))?;
    let mut input = Input {
        file: BufReader::with_capacity(1 << 20, file),
        on_bytes,
        offset: 0,
    };
    let mut emitter = Emitter {
        on_record,
        channel_of: HashMap::new(),
        sequence: 0,
    };
    Ok(match records(&mut input, &mut emitter) {
        Ok(()) => PassEnd::Done {
            offset: input.offset,
        },
        Err(e) => e.into_pass_end(),
    })
}

fn records(input: &mut Input<'_>, emitter: &mut Emitter<'_>) -> Result<(), BagError> {
    if input.take(MAGIC.len() as u64)? != MAGIC {
        return Err(BagError::Magic);
    }
    while let Some(record) = input.record()? {
        let at = record.at;
        let malformed = |detail: RecordError| BagError::Malformed {
            what: "record",
            at,
            detail,
        };
        let fields = Fields::parse(&record.header).map_err(malformed)?;
        let keep_going = match fields.op() {
            Some(op::CHUNK) => {
                let inner = decompress(&fields, &record.data, at)?;
                emitter.chunk(&inner, at)?
            }
            Some(op::CONNECTION) => {
                emitter.connection(connection(&fields, &record.data).map_err(malformed)?, at)?
            }
            Some(op::MESSAGE_DATA) => emitter.message(&fields, &record.data, at)?,
            // The bag header, index data and chunk info records hold nothing the log needs.
            Some(_) => true,
            None => return Err(malformed(RecordError::NoOp)),
        };
        if !keep_going {
            return Ok(());
        }
    }
    Ok(())
}

/// Topics and content hash of a bag. The hash reads every byte once; the connections come
/// from the index section when the bag header points at a complete one (one positioned
/// read, no chunk touched), otherwise from the records, chunks decompressed.
pub(crate) fn scan(path: &Path, hash: SourceHash) -> Result<LogScan, BagError> {
    let mut file = std::fs::File::open(path).map_err(BagError::Open)?;
    let mut hasher = hash.hasher();
    let size = super::hash_into(&mut file, &mut hasher)
        .map_err(|cause| BagError::Read { offset: 0, cause })?;
    let content_hash = hasher.finish();
    Ok(LogScan {
        topics: topics(&mut file, size, path)?,
        metadata: Vec::new(),
        content_hash,
        size,
    })
}

/// The bag's topics with their types, from the index section when the recorder closed the
/// bag, else from the connection records in the chunks.
fn topics(file: &mut std::fs::File, size: u64, path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let connections = match index_connections(file, size) {
        Some(found) => found,
        None => records_connections(path)?,
    };
    let mut topics: Vec<TopicInfo> = Vec::new();
    for c in connections {
        // Two publishers on one topic are two connections of one topic.
        if !topics.iter().any(|t| t.topic == c.topic) {
            topics.push(TopicInfo {
                topic: c.topic,
                schema_name: c.kind,
            });
        }
    }
    Ok(topics)
}

/// The connections of the index section, or `None` when the bag header points at none (a
/// bag whose recorder did not close it) or the section holds fewer than it counts.
fn index_connections(file: &mut std::fs::File, size: u64) -> Option<Vec<Connection>> {
    file.seek(SeekFrom::Start(0)).ok()?;
    let mut head = vec![0; 4096 + MAGIC.len()];
    let n = file.read(&mut head).ok()?;
    let head = head.get(..n)?.strip_prefix(MAGIC)?;
    let (header, _, _) = split_record(head)?;
    let fields = Fields::parse(header).ok()?;
    if fields.op() != Some(op::BAG_HEADER) {
        return None;
    }
    let index_pos = fields.u64("index_pos").ok()?;
    let count = fields.u32("conn_count").ok()? as usize;
    if index_pos < MAGIC.len() as u64 || index_pos >= size || size - index_pos > INDEX_LIMIT {
        return None;
    }
    file.seek(SeekFrom::Start(index_pos)).ok()?;
    let mut section = Vec::new();
    file.read_to_end(&mut section).ok()?;
    let mut rest = section.as_slice();
    let mut found = Vec::new();
    while !rest.is_empty() {
        let (header, data, next) = split_record(rest)?;
        rest = next;
        let fields = Fields::parse(header).ok()?;
        if fields.op() == Some(op::CONNECTION) {
            found.push(connection(&fields, data).ok()?);
        }
    }
    (found.len() == count && count > 0).then_some(found)
}

/// The connections of every chunk (and any outside them), in the order they first appear.
fn records_connections(path: &Path) -> Result<Vec<Connection>, BagError> {
    let mut kinds: HashMap<u16, String> = HashMap::new();
    let mut found = Vec::new();
    let mut on_record = |record: Record<'_>| {
        match record {
            Record::Schema { header, .. } => {
                kinds.insert(header.id, header.name);
            }
            Record::Channel(c) => found.push(Connection {
                id: u32::from(c.id),
                topic: c.topic,
                kind: kinds.get(&c.schema_id).cloned().unwrap_or_default(),
                definition: Vec::new(),
                md5sum: String::new(),
                callerid: c.metadata.get("callerid").cloned(),
            }),
            _ => {}
        }
        true
    };
    let file = std::fs::File::open(path).map_err(BagError::Open)?;
    let mut input = Input {
        file: BufReader::with_capacity(1 << 20, file),
        on_bytes: &mut |_| {},
        offset: 0,
    };
    let mut emitter = Emitter {
        on_record: &mut on_record,
        channel_of: HashMap::new(),
        sequence: 0,
    };
    // Not a bag at all: the scan says so. A cut or a corrupt chunk: what came before it
    // is the source; the read names the problem.
    if let Err(e @ (BagError::Magic | BagError::Open(_) | BagError::Read { .. })) =
        records(&mut input, &mut emitter)
    {
        return Err(e);
    }
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(name: &str, value: &[u8]) -> Vec<u8> {
        let mut out = ((name.len() + 1 + value.len()) as u32)
            .to_le_bytes()
            .to_vec();
        out.extend(name.as_bytes());
        out.push(b'=');
        out.extend(value);
        out
    }

    fn record(header: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
        let header: Vec<u8> = header.concat();
        let mut out = (header.len() as u32).to_le_bytes().to_vec();
        out.extend(&header);
        out.extend((data.len() as u32).to_le_bytes());
        out.extend(data);
        out
    }

    /// A bag with one uncompressed chunk: a `std_msgs/String` connection and two messages.
    fn small_bag(compression: &str) -> Vec<u8> {
        let connection_data = [
            field("topic", b"/task/instruction"),
            field("type", b"std_msgs/String"),
            field("md5sum", b"992ce8a1687cec8c8bd883ec73ca41d1"),
            field("message_definition", b"string data\n"),
        ]
        .concat();
        let connection = record(
            &[
                field("op", &[op::CONNECTION]),
                field("conn", &7_u32.to_le_bytes()),
                field("topic", b"/task/instruction"),
            ],
            &connection_data,
        );
        let message = |secs: u32, text: &str| {
            let mut payload = (text.len() as u32).to_le_bytes().to_vec();
            payload.extend(text.as_bytes());
            let time = (u64::from(250_u32) << 32) | u64::from(secs);
            record(
                &[
                    field("op", &[op::MESSAGE_DATA]),
                    field("conn", &7_u32.to_le_bytes()),
                    field("time", &time.to_le_bytes()),
                ],
                &payload,
            )
        };
        let inner = [connection, message(10, "open"), message(11, "close")].concat();
        let mut bag = MAGIC.to_vec();
        bag.extend(record(
            &[
                field("op", &[op::BAG_HEADER]),
                field("index_pos", &0_u64.to_le_bytes()),
                field("conn_count", &0_u32.to_le_bytes()),
                field("chunk_count", &1_u32.to_le_bytes()),
            ],
            &[b' '; 16],
        ));
        bag.extend(record(
            &[
                field("op", &[op::CHUNK]),
                field("compression", compression.as_bytes()),
                field("size", &(inner.len() as u32).to_le_bytes()),
            ],
            &inner,
        ));
        bag
    }

    fn messages_of(bytes: &[u8]) -> (Vec<(String, u64, Vec<u8>)>, PassEnd) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.bag");
        std::fs::write(&path, bytes).unwrap();
        let mut topics = HashMap::new();
        let mut out = Vec::new();
        let end = feed(&path, &mut |_| {}, &mut |record| {
            match record {
                Record::Channel(c) => {
                    assert_eq!(c.message_encoding, "ros1");
                    topics.insert(c.id, c.topic);
                }
                Record::Message { header, data } => {
                    out.push((
                        topics[&header.channel_id].clone(),
                        header.log_time,
                        data.to_vec(),
                    ));
                }
                _ => {}
            }
            true
        })
        .unwrap();
        (out, end)
    }

    #[test]
    fn an_uncompressed_chunk_yields_its_connection_and_messages() {
        let (messages, end) = messages_of(&small_bag("none"));
        assert!(matches!(end, PassEnd::Done { .. }), "{end:?}");
        assert_eq!(messages.len(), 2);
        assert_eq!(messages[0].0, "/task/instruction");
        assert_eq!(messages[0].1, 10_000_000_250);
        assert_eq!(
            cdr::decode_ros1("std_msgs/String", &messages[1].2).unwrap(),
            Some(cdr::RosMessage::Text("close".into()))
        );
    }

    #[test]
    fn a_cut_is_clean_and_an_unknown_compression_is_named() {
        let bag = small_bag("none");
        let (messages, end) = messages_of(&bag[..bag.len() - 3]);
        assert!(messages.is_empty());
        let PassEnd::Cut { cause, .. } = end else {
            panic!("{end:?}")
        };
        assert!(cause.to_string().contains("inside the chunk"), "{cause}");
        let (_, end) = messages_of(&small_bag("zstd"));
        let PassEnd::Corrupt { cause, .. } = end else {
            panic!("{end:?}")
        };
        assert!(cause.to_string().contains("\"zstd\""), "{cause}");
        let (_, end) = messages_of(b"#ROSBAG V1.2\n");
        let PassEnd::Corrupt { cause, .. } = end else {
            panic!("{end:?}")
        };
        assert!(cause.to_string().contains("format 2.0"), "{cause}");
    }

    #[test]
    fn header_fields_name_what_is_wrong() {
        let header = [field("conn", &7_u32.to_le_bytes()), field("topic", &[0xff])].concat();
        let fields = Fields::parse(&header).unwrap();
        assert_eq!(fields.u32("conn"), Ok(7));
        assert_eq!(
            fields.u64("conn"),
            Err(RecordError::BadLength {
                field: "conn",
                expected: 8,
                found: 4
            })
        );
        assert_eq!(
            fields.text("topic"),
            Err(RecordError::NotUtf8 { field: "topic" })
        );
        assert_eq!(
            fields.u32("time"),
            Err(RecordError::MissingField { field: "time" })
        );
        assert!(matches!(
            Fields::parse(&header[..header.len() - 1]),
            Err(RecordError::FieldPastEnd { length: 7 })
        ));
        assert!(matches!(
            Fields::parse(&header[..2]),
            Err(RecordError::FieldLengthCut)
        ));
        assert!(matches!(
            Fields::parse(&[1, 0, 0, 0, b'x']),
            Err(RecordError::NoEquals)
        ));
    }

    #[test]
    fn print_config_sees_what_a_bag_without_a_camera_has() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("instruction_only.bag");
        std::fs::write(&path, small_bag("none")).unwrap();
        let unit = Unit {
            format: &Rosbag1,
            path: path.clone(),
            root: path,
        };
        let (words, partial) = Rosbag1.partial_mapping(&unit, None, 5).unwrap();
        assert!(
            words.contains("cameras none") && words.contains("missing: no camera topic"),
            "{words}"
        );
        assert_eq!(
            partial.instruction.topic.as_deref(),
            Some("/task/instruction")
        );
    }
}
