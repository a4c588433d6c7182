//! ROS 2 bag folders (`ros2 bag record`): `metadata.yaml` plus one or more storage files,
//! one recording however many files `--max-bag-size` or `--max-bag-duration` split it into.
//! `metadata.yaml` names the storage (`storage_identifier`) and the files
//! (`relative_file_paths`, each with its `files[].starting_time`); the files are read in
//! recording order as one log, so episode boundaries and metadata records apply across
//! them.
//!
//! - [`Rosbag2`]: the `sqlite3` storage, the default from Foxy to Humble. The `topics` table
//!   gives names, types and serialization formats, `messages` the timestamps and CDR
//!   payloads; they are fed to the log reader as schema, channel and message records.
//! - [`Rosbag2Mcap`]: the `mcap` storage, the default since Iron: each file is an MCAP log,
//!   fed record by record through the MCAP reader.
//!
//! Either way the mapping, alignment and CDR decoders are the shared log reader's (`log`).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record, SchemaHeader};
use serde::Deserialize;

use grifdata_format::SourceFormat;

use super::log::{self, LogScan, PassEnd};
use super::{Format, Scanned, Sink, Unit};
use crate::log_error::LogError;
use crate::recipe::{McapRecipe, Recipe, TopicInfo};
use crate::skip::Skip;

/// A rosbag2 bag folder of one storage; [`SQLITE3`] and [`MCAP`] are the two formats.
pub struct Rosbag2 {
    storage: Storage,
}

/// The `sqlite3` storage, the default from Foxy to Humble.
pub static SQLITE3: Rosbag2 = Rosbag2 {
    storage: Storage::Sqlite3,
};

/// The `mcap` storage, the default since Iron.
pub static MCAP: Rosbag2 = Rosbag2 {
    storage: Storage::Mcap,
};

impl Rosbag2 {
    /// The bag in `dir`, when it is one of this storage.
    fn bag(&self, dir: &Path) -> Option<BagInfo> {
        BagInfo::read(dir).filter(|b| b.storage == self.storage)
    }
}

impl Format for Rosbag2 {
    fn name(&self) -> &'static str {
        match self.storage {
            Storage::Sqlite3 => "rosbag2 folder",
            Storage::Mcap => "rosbag2 folder (mcap storage)",
        }
    }

    fn record_format(&self) -> SourceFormat {
        match self.storage {
            Storage::Sqlite3 => SourceFormat::Rosbag2Sqlite,
            Storage::Mcap => SourceFormat::Rosbag2Mcap,
        }
    }

    fn probe(&self, path: &Path) -> bool {
        path.is_dir() && self.bag(path).is_some()
    }

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: grifdata_format::SourceHash,
    ) -> Result<Scanned, Skip> {
        let dir = unit.path.as_path();
        let unreadable = |cause| Skip::Unreadable {
            format: self.name(),
            cause,
        };
        let bag = self.bag(dir).ok_or_else(|| unreadable(no_bag()))?;
        let mut scan = scan_hash(dir, &bag, hash).map_err(unreadable)?;
        (scan.topics, scan.metadata) = bag.contents().map_err(unreadable)?;
        log::scanned(dir, scan, recipe, fps, &mut |on_record| {
            bag.feed(None, on_record)
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let dir = unit.path.as_path();
        let Some(bag) = self.bag(dir) else {
            // Changed on disk since its scan.
            let reason = Skip::Unreadable {
                format: self.name(),
                cause: no_bag(),
            };
            sink.problem(sink.problem_at("the whole folder", reason, true));
            return;
        };
        log::read(dir, scanned, cameras, sink, &mut |on_bytes, on_record| {
            bag.feed(Some(on_bytes), on_record)
        });
    }

    fn partial_mapping(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
    ) -> Option<(String, McapRecipe)> {
        let bag = self.bag(&unit.path)?;
        let (topics, metadata) = bag.contents().ok()?;
        log::partial_mapping(&topics, &metadata, &unit.path, recipe, fps)
    }
}

/// The error of a folder that is no bag (any more): no `metadata.yaml` with storage files.
fn no_bag() -> LogError {
    LogError::Io {
        action: "read",
        offset: None,
        kind: std::io::ErrorKind::NotFound,
        message: "no metadata.yaml with storage files".into(),
    }
}

/// The storage plugin a bag was recorded with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Storage {
    /// `.db3` files.
    Sqlite3,
    /// `.mcap` files.
    Mcap,
}

/// What a bag folder's `metadata.yaml` says of its files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct BagInfo {
    /// The storage.
    pub(crate) storage: Storage,
    /// The storage files, in recording order: by `files[].starting_time` where every file
    /// has one, else as `relative_file_paths` lists them; then any file of the storage's
    /// extension the list leaves out, by name.
    pub(crate) files: Vec<PathBuf>,
}

#[derive(Deserialize)]
struct MetadataYaml {
    rosbag2_bagfile_information: Information,
}

#[derive(Deserialize)]
struct Information {
    #[serde(default)]
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    files: Vec<FileEntry>,
}

#[derive(Deserialize)]
struct FileEntry {
    path: String,
    #[serde(default)]
    starting_time: Option<Time>,
}

#[derive(Deserialize)]
struct Time {
    nanoseconds_since_epoch: i64,
}

impl BagInfo {
    /// The bag in `dir`, or `None` when `dir` holds no `metadata.yaml` or no storage file.
    /// A `metadata.yaml` that does not parse still marks a bag: its files are found by
    /// extension.
    #[must_use]
    pub(crate) fn read(dir: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(dir.join("metadata.yaml")).ok()?;
        let info = serde_yaml_ng::from_str::<MetadataYaml>(&text)
            .ok()
            .map(|m| m.rosbag2_bagfile_information);
        let by_extension = |ext: &str| -> Vec<PathBuf> {
            let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
                .map(|entries| {
                    entries
                        .filter_map(Result::ok)
                        .map(|e| e.path())
                        .filter(|p| p.is_file() && super::has_extension(p, ext))
                        .collect()
                })
                .unwrap_or_default();
            found.sort_by(|a, b| super::natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
            found
        };
        let storage = match info.as_ref().map(|i| i.storage_identifier.as_str()) {
            Some("sqlite3") => Storage::Sqlite3,
            Some("mcap") => Storage::Mcap,
            _ if !by_extension("db3").is_empty() => Storage::Sqlite3,
            _ if !by_extension("mcap").is_empty() => Storage::Mcap,
            _ => return None,
        };
        let ext = match storage {
            Storage::Sqlite3 => "db3",
            Storage::Mcap => "mcap",
        };
        let mut files: Vec<PathBuf> = Vec::new();
        if let Some(info) = &info {
            let mut listed: Vec<(Option<i64>, PathBuf)> = info
                .relative_file_paths
                .iter()
                .map(|name| {
                    let start = info
                        .files
                        .iter()
                        .find(|f| f.path == *name)
                        .and_then(|f| f.starting_time.as_ref())
                        .map(|t| t.nanoseconds_since_epoch);
                    (start, dir.join(name))
                })
                .collect();
            if listed.iter().all(|(start, _)| start.is_some()) {
                listed.sort_by_key(|(start, _)| *start);
            }
            files.extend(
                listed
                    .into_iter()
                    .map(|(_, p)| p)
                    .filter(|p| p.is_file() && super::has_extension(p, ext)),
            );
        }
        for other in by_extension(ext) {
            if !files.contains(&other) {
                files.push(other);
            }
        }
        (!files.is_empty()).then_some(Self { storage, files })
    }
}

impl BagInfo {
    /// The bag's topics (by name, over all its files) and metadata records (in recording
    /// order; the sqlite3 storage has none).
    fn contents(&self) -> Result<(Vec<TopicInfo>, Vec<log::MetadataRecord>), LogError> {
        match self.storage {
            Storage::Sqlite3 => Ok((sqlite_topics(self)?, Vec::new())),
            Storage::Mcap => mcap_contents(self),
        }
    }

    /// Feeds the bag's records as one log. `on_bytes` is `None` for the scan's look at the
    /// first messages.
    fn feed(
        &self,
        on_bytes: Option<OnBytes<'_>>,
        on_record: &mut dyn FnMut(Record<'_>) -> bool,
    ) -> Result<PassEnd, LogError> {
        match (self.storage, on_bytes) {
            (Storage::Sqlite3, Some(on_bytes)) => feed(&self.files, on_bytes, on_record),
            (Storage::Sqlite3, None) => feed(&self.files, &mut |_| {}, on_record),
            (Storage::Mcap, on_bytes) => feed_mcap(&self.files, on_bytes, on_record),
        }
    }
}

/// The content hash and size of a bag folder: `metadata.yaml` and every storage file, by
/// name and bytes, streamed (a bag's files may be gigabytes).
fn scan_hash(
    dir: &Path,
    bag: &BagInfo,
    hash: grifdata_format::SourceHash,
) -> Result<LogScan, LogError> {
    let mut hasher = hash.hasher();
    let mut size = 0_u64;
    let mut files = vec![dir.join("metadata.yaml")];
    files.extend(bag.files.iter().cloned());
    for file in &files {
        let mut inner = hash.hasher();
        size += std::fs::File::open(file)
            .and_then(|mut f| super::hash_into(&mut f, &mut inner))
            .map_err(|e| LogError::io("read", None, &e).in_file(file))?;
        let name = file
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        hasher.update(name.as_bytes());
        hasher.update(&[0]);
        hasher.update(&inner.digest());
    }
    Ok(LogScan {
        topics: Vec::new(),
        metadata: Vec::new(),
        content_hash: hasher.finish(),
        size,
    })
}

/// Where a read's bytes go (the content hash and the progress counter).
type OnBytes<'a> = &'a mut dyn FnMut(&[u8]);

/// Feeds the MCAP files of a bag as one log, in order. Each file declares its own schemas
/// and channels before its messages, so the ids of one file never reach another's. `on_bytes`
/// is `None` for the scan's look at the first messages (chunks streamed, not validated).
fn feed_mcap(
    files: &[PathBuf],
    mut on_bytes: Option<OnBytes<'_>>,
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    let mut offset = 0_u64;
    for file in files {
        let mut stopped = false;
        let mut wrapped = |record: Record<'_>| {
            let go_on = on_record(record);
            stopped |= !go_on;
            go_on
        };
        let end = match on_bytes.as_deref_mut() {
            Some(on_bytes) => super::mcap::read_records(file, on_bytes, &mut wrapped),
            None => super::mcap::peek_records(file, &mut wrapped),
        }
        .map_err(|e| e.in_file(file))?;
        let end = end.after(offset, file);
        offset = end.offset();
        if !matches!(end, PassEnd::Done { .. }) {
            return Ok(end);
        }
        if stopped {
            break;
        }
    }
    Ok(PassEnd::Done { offset })
}

fn open(path: &Path) -> Result<rusqlite::Connection, LogError> {
    rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| sqlite("cannot open as SQLite", &e, path))
}

/// A `SQLite` error while doing `what` in `path`.
fn sqlite(what: &'static str, error: &rusqlite::Error, path: &Path) -> LogError {
    LogError::Sqlite {
        what,
        message: error.to_string(),
    }
    .in_file(path)
}

/// `(id, name, type, serialization_format)` of each topic of one `.db3`.
fn topics_of(
    db: &rusqlite::Connection,
    path: &Path,
) -> Result<Vec<(i64, String, String, String)>, LogError> {
    let sql = "SELECT id, name, type, serialization_format FROM topics ORDER BY id";
    let mut statement = db
        .prepare(sql)
        .map_err(|e| sqlite("no rosbag2 topics table", &e, path))?;
    let rows = statement
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
        .map_err(|e| sqlite("topics", &e, path))?;
    rows.collect::<Result<Vec<_>, _>>()
        .map_err(|e| sqlite("topics", &e, path))
}

/// The topics of a bag in the sqlite3 storage, over all its files, by name.
fn sqlite_topics(bag: &BagInfo) -> Result<Vec<TopicInfo>, LogError> {
    let mut topics: BTreeMap<String, String> = BTreeMap::new();
    for file in &bag.files {
        for (_, name, kind, _) in topics_of(&open(file)?, file)? {
            topics.entry(name).or_insert(kind);
        }
    }
    Ok(by_name(topics))
}

/// The topics (by name, over all its files) and metadata records (in recording order) of a
/// bag in the mcap storage.
fn mcap_contents(bag: &BagInfo) -> Result<(Vec<TopicInfo>, Vec<log::MetadataRecord>), LogError> {
    let mut topics: BTreeMap<String, String> = BTreeMap::new();
    let mut metadata = Vec::new();
    for file in &bag.files {
        let (file_topics, file_metadata) =
            super::mcap::topics_and_metadata(file).map_err(|e| e.in_file(file))?;
        for t in file_topics {
            topics.entry(t.topic).or_insert(t.schema_name);
        }
        metadata.extend(file_metadata);
    }
    Ok((by_name(topics), metadata))
}

fn by_name(topics: BTreeMap<String, String>) -> Vec<TopicInfo> {
    topics
        .into_iter()
        .map(|(topic, schema_name)| TopicInfo { topic, schema_name })
        .collect()
}

/// Feeds the bag's rows as MCAP records: a schema and a channel per topic name (the same id
/// in every file of a split bag), then the messages of each file by timestamp.
fn feed(
    files: &[PathBuf],
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    let mut channel_of_topic: BTreeMap<String, u16> = BTreeMap::new();
    let mut sequence = 0_u32;
    let mut offset = 0_u64;
    for file in files {
        let db = open(file)?;
        let mut local: BTreeMap<i64, u16> = BTreeMap::new();
        for (id, name, kind, format) in topics_of(&db, file)? {
            let next = u16::try_from(channel_of_topic.len() + 1)
                .map_err(|_| LogError::TooManyTopics.in_file(file))?;
            let channel = *channel_of_topic.entry(name.clone()).or_insert_with(|| {
                let schema = Record::Schema {
                    header: SchemaHeader {
                        id: next,
                        name: kind.clone(),
                        encoding: "ros2msg".into(),
                    },
                    data: Cow::Borrowed(&[]),
                };
                on_record(schema);
                on_record(Record::Channel(mcap::records::Channel {
                    id: next,
                    schema_id: next,
                    topic: name.clone(),
                    message_encoding: format.clone(),
                    metadata: BTreeMap::new(),
                }));
                next
            });
            local.insert(id, channel);
        }
        let mut statement = db
            .prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id")
            .map_err(|e| sqlite("no rosbag2 messages table", &e, file))?;
        let mut rows = statement
            .query([])
            .map_err(|e| sqlite("messages", &e, file))?;
        loop {
            let row = match rows.next() {
                Ok(Some(row)) => row,
                Ok(None) => break,
                Err(e) => {
                    return Ok(PassEnd::Corrupt {
                        offset,
                        cause: sqlite("a message row", &e, file),
                    });
                }
            };
            let (topic_id, timestamp, data): (i64, i64, Vec<u8>) = (
                row.get(0)
                    .map_err(|e| sqlite("a message's topic", &e, file))?,
                row.get(1)
                    .map_err(|e| sqlite("a message's timestamp", &e, file))?,
                row.get(2)
                    .map_err(|e| sqlite("a message's data", &e, file))?,
            );
            on_bytes(&data);
            offset += data.len() as u64;
            let Some(&channel_id) = local.get(&topic_id) else {
                continue;
            };
            let time = u64::try_from(timestamp).unwrap_or(0);
            sequence = sequence.wrapping_add(1);
            let keep_going = on_record(Record::Message {
                header: MessageHeader {
                    channel_id,
                    sequence,
                    log_time: time,
                    publish_time: time,
                },
                data: Cow::Owned(data),
            });
            if !keep_going {
                return Ok(PassEnd::Done { offset });
            }
        }
    }
    Ok(PassEnd::Done { offset })
}
