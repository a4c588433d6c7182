//! ROS 2 MCAP logs: read linearly with the `mcap` crate's sans-io reader (chunked or not, zstd
//! or lz4, with or without a summary, so a file from a crashed recorder still ingests up to its
//! last whole message). The episodes are cut, mapped and aligned by the log reader that
//! rosbag2 shares (`log`).

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use grifdata_format::SourceFormat;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::log::{self, LogScan, PassEnd};
use super::{Format, Scanned, Sink, Unit};
use crate::recipe::{Recipe, TopicInfo};
use crate::skip::Skip;

/// The MCAP format.
pub struct Mcap;

impl Format for Mcap {
    fn name(&self) -> &'static str {
        "MCAP log"
    }

    fn record_format(&self) -> SourceFormat {
        SourceFormat::Mcap
    }

    fn probe(&self, path: &Path) -> bool {
        path.is_file() && super::has_extension(path, "mcap")
    }

    fn scan(&self, unit: &Unit, recipe: Option<&Recipe>, fps: u32) -> Result<Scanned, Skip> {
        let path = unit.path.as_path();
        let scan = scan(path).map_err(|cause| Skip::Unreadable {
            format: self.name(),
            cause,
        })?;
        log::scanned(path, scan, recipe, fps, &mut |on_record| {
            // The first messages sit in the first chunks: stop as soon as they are seen.
            let mut file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
            records_of(&mut file, false, &mut |_| {}, on_record)
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let path = unit.path.as_path();
        log::read(path, scanned, cameras, sink, &mut |on_bytes, on_record| {
            for_each_record(path, false, on_bytes, on_record)
        });
    }
}

/// Feeds every record of `path` to `on_record` (streaming, 1 MiB reads).
fn for_each_record(
    path: &Path,
    emit_chunks: bool,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, String> {
    let mut file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let end = records_of(&mut file, emit_chunks, on_bytes, on_record)?;
    // Whatever stopped the records, the caller sees every byte (the content hash needs them).
    let mut rest = vec![0; 1 << 20];
    loop {
        match file.read(&mut rest) {
            Ok(0) => break,
            Ok(n) => on_bytes(&rest[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("read failed: {e}")),
        }
    }
    Ok(end)
}

fn records_of(
    file: &mut std::fs::File,
    emit_chunks: bool,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, String> {
    // Chunk CRCs are checked before a chunk's messages are used, so a corrupt chunk
    // contributes nothing; a file cut short keeps every whole chunk before the cut.
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_emit_chunks(emit_chunks)
        .with_prevalidate_chunk_crcs(!emit_chunks)
        .with_record_length_limit(1 << 30);
    let mut reader = LinearReader::new_with_options(options);
    let mut offset = 0_u64;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buffer = reader.insert(need.max(1 << 20));
                let n = loop {
                    match file.read(buffer) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(format!("read failed at byte {offset}: {e}")),
                    }
                };
                on_bytes(&buffer[..n]);
                reader.notify_read(n);
                offset += n as u64;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => {
                        if !on_record(record) {
                            return Ok(PassEnd {
                                offset,
                                error: None,
                            });
                        }
                    }
                    Err(e) => {
                        return Ok(PassEnd {
                            offset,
                            error: Some((
                                format!("record with opcode {opcode:#04x} cannot be parsed: {e}"),
                                false,
                            )),
                        });
                    }
                }
            }
            Err(e) => {
                let eof = matches!(e, mcap::McapError::UnexpectedEof);
                return Ok(PassEnd {
                    offset,
                    error: Some((e.to_string(), eof)),
                });
            }
        }
    }
    Ok(PassEnd {
        offset,
        error: None,
    })
}

/// Topics, metadata and content hash of a file in one read. Channels come from the summary
/// section when present (no chunk is decompressed); otherwise a second pass decompresses.
pub(crate) fn scan(path: &Path) -> Result<LogScan, String> {
    use sha2::{Digest, Sha256};
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: BTreeMap<u16, (String, u16)> = BTreeMap::new();
    let mut metadata = Vec::new();
    let mut hasher = Sha256::new();
    let mut size = 0_u64;
    for emit_chunks in [true, false] {
        let mut on_record = |record: Record<'_>| {
            match record {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    channels.insert(c.id, (c.topic, c.schema_id));
                }
                Record::Metadata(m) if emit_chunks => {
                    metadata.push((m.name, m.metadata));
                }
                _ => {}
            }
            true
        };
        let mut on_bytes = |bytes: &[u8]| {
            if emit_chunks {
                hasher.update(bytes);
                size += bytes.len() as u64;
            }
        };
        for_each_record(path, emit_chunks, &mut on_bytes, &mut on_record)?;
        if !channels.is_empty() {
            break;
        }
    }
    let content_hash = grifdata_format::manifest::hash_string(&hasher.finalize());
    let topics = channels
        .values()
        .map(|(topic, schema)| TopicInfo {
            topic: topic.clone(),
            schema_name: schemas.get(schema).cloned().unwrap_or_default(),
        })
        .collect();
    Ok(LogScan {
        topics,
        metadata,
        content_hash,
        size,
    })
}
