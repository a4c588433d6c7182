//! ROS 2 bags in the `sqlite3` storage (`metadata.yaml` plus one or more `.db3` files), the
//! default from Foxy to Humble. The `topics` table gives names, types and serialization
//! formats, `messages` the timestamps and CDR payloads; they are fed to the MCAP reader's
//! episode logic as schema, channel and message records, so mapping, alignment and the CDR
//! decoders are the same. A bag folder is one episode (a split bag's files in the order
//! `metadata.yaml` lists them), like one MCAP file.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record, SchemaHeader};

use grifdata_format::SourceFormat;

use super::log::{self, LogScan, PassEnd};
use super::{Format, Scanned, Sink, Unit};
use crate::recipe::{Recipe, TopicInfo};
use crate::skip::Skip;

/// The rosbag2 `sqlite3` storage.
pub struct Rosbag2;

impl Format for Rosbag2 {
    fn name(&self) -> &'static str {
        "rosbag2 folder"
    }

    fn record_format(&self) -> SourceFormat {
        SourceFormat::Rosbag2Sqlite
    }

    fn probe(&self, path: &Path) -> bool {
        path.is_dir() && is_bag(path)
    }

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: grifdata_format::SourceHash,
    ) -> Result<Scanned, Skip> {
        let dir = unit.path.as_path();
        let scan = scan(dir, hash).map_err(|cause| Skip::Unreadable {
            format: self.name(),
            cause,
        })?;
        log::scanned(dir, scan, recipe, fps, &mut |on_record| {
            feed(dir, &mut |_| {}, on_record)
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let dir = unit.path.as_path();
        log::read(dir, scanned, cameras, sink, &mut |on_bytes, on_record| {
            feed(dir, on_bytes, on_record)
        });
    }
}

/// Whether `dir` is a rosbag2 folder in the sqlite3 storage.
#[must_use]
pub fn is_bag(dir: &Path) -> bool {
    dir.join("metadata.yaml").is_file() && !db3_files(dir).is_empty()
}

/// The `.db3` files of a bag, in the order `metadata.yaml` lists them (`relative_file_paths`),
/// then any others it does not list, by name.
#[must_use]
pub fn db3_files(dir: &Path) -> Vec<PathBuf> {
    let mut listed: Vec<PathBuf> = std::fs::read_to_string(dir.join("metadata.yaml"))
        .map(|text| {
            let mut out = Vec::new();
            let mut inside = false;
            for line in text.lines() {
                let trimmed = line.trim();
                if trimmed.starts_with("relative_file_paths:") {
                    inside = true;
                } else if inside {
                    match trimmed.strip_prefix("- ") {
                        Some(name) => out.push(dir.join(name.trim().trim_matches(['"', '\'']))),
                        None => inside = false,
                    }
                }
            }
            out
        })
        .unwrap_or_default();
    // A bag in the mcap storage lists .mcap files: those are read as MCAP logs.
    listed.retain(|p| p.is_file() && p.extension().is_some_and(|e| e == "db3"));
    let mut others: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|e| e == "db3") && !listed.contains(p))
                .collect()
        })
        .unwrap_or_default();
    others.sort();
    listed.extend(others);
    listed
}

fn open(path: &Path) -> Result<rusqlite::Connection, String> {
    rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| format!("{}: cannot open as SQLite: {e}", path.display()))
}

/// `(id, name, type, serialization_format)` of each topic of one `.db3`.
fn topics_of(
    db: &rusqlite::Connection,
    path: &Path,
) -> Result<Vec<(i64, String, String, String)>, String> {
    let sql = "SELECT id, name, type, serialization_format FROM topics ORDER BY id";
    let mut statement = db
        .prepare(sql)
        .map_err(|e| format!("{}: no rosbag2 topics table: {e}", path.display()))?;
    let rows = statement
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
        .map_err(|e| format!("{}: topics: {e}", path.display()))?;
    rows.collect::<Result<Vec<_>, _>>()
        .map_err(|e| format!("{}: topics: {e}", path.display()))
}

/// Topics and content hash of a bag folder (`metadata.yaml` and every `.db3`, by relative
/// name and bytes).
pub(crate) fn scan(dir: &Path, hash: grifdata_format::SourceHash) -> Result<LogScan, String> {
    let mut hasher = hash.hasher();
    let mut size = 0_u64;
    let mut files = vec![dir.join("metadata.yaml")];
    files.extend(db3_files(dir));
    for file in &files {
        // Streamed: a bag's .db3 files may be gigabytes.
        let mut inner = hash.hasher();
        size += std::fs::File::open(file)
            .and_then(|mut f| super::hash_into(&mut f, &mut inner))
            .map_err(|e| format!("{}: {e}", file.display()))?;
        let name = file
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        hasher.update(name.as_bytes());
        hasher.update(&[0]);
        hasher.update(&inner.digest());
    }
    let mut topics: BTreeMap<String, String> = BTreeMap::new();
    for file in &files[1..] {
        for (_, name, kind, _) in topics_of(&open(file)?, file)? {
            topics.entry(name).or_insert(kind);
        }
    }
    Ok(LogScan {
        topics: topics
            .into_iter()
            .map(|(topic, schema_name)| TopicInfo { topic, schema_name })
            .collect(),
        metadata: Vec::new(),
        content_hash: hasher.finish(),
        size,
    })
}

/// Feeds the bag's rows as MCAP records: a schema and a channel per topic name (the same id
/// in every file of a split bag), then the messages of each file by timestamp.
fn feed(
    dir: &Path,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, String> {
    let mut channel_of_topic: BTreeMap<String, u16> = BTreeMap::new();
    let mut sequence = 0_u32;
    let mut offset = 0_u64;
    for file in db3_files(dir) {
        let db = open(&file)?;
        let mut local: BTreeMap<i64, u16> = BTreeMap::new();
        for (id, name, kind, format) in topics_of(&db, &file)? {
            let next = u16::try_from(channel_of_topic.len() + 1)
                .map_err(|_| format!("{}: more than 65535 topics", file.display()))?;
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
            .map_err(|e| format!("{}: no rosbag2 messages table: {e}", file.display()))?;
        let mut rows = statement
            .query([])
            .map_err(|e| format!("{}: messages: {e}", file.display()))?;
        loop {
            let row = match rows.next() {
                Ok(Some(row)) => row,
                Ok(None) => break,
                Err(e) => {
                    return Ok(PassEnd {
                        offset,
                        error: Some((format!("{}: {e}", file.display()), false)),
                    });
                }
            };
            let (topic_id, timestamp, data): (i64, i64, Vec<u8>) = (
                row.get(0).map_err(|e| e.to_string())?,
                row.get(1).map_err(|e| e.to_string())?,
                row.get(2).map_err(|e| e.to_string())?,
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
                return Ok(PassEnd {
                    offset,
                    error: None,
                });
            }
        }
    }
    Ok(PassEnd {
        offset,
        error: None,
    })
}
