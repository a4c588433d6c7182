//! ROS 2 MCAP logs: read linearly with the `mcap` crate's sans-io reader (chunked or not, zstd
//! or lz4, with or without a summary, so a file from a crashed recorder still ingests up to its
//! last whole message). The episodes are cut, mapped and aligned by the log reader that
//! rosbag2 and ROS 1 bags share (`log`).

use std::collections::{BTreeMap, HashMap};
use std::io::Read;

use std::path::Path;

use grifdata_format::{SourceFormat, SourceHash};
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::log::{self, LogScan, PassEnd};
use super::{Format, Scanned, Sink, Unit};
use crate::log_error::LogError;
use crate::recipe::{McapRecipe, Recipe, TopicInfo};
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

    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: SourceHash,
    ) -> Result<Scanned, Skip> {
        let path = unit.path.as_path();
        let scan = scan(path, hash).map_err(|cause| Skip::Unreadable {
            format: self.name(),
            cause,
        })?;
        log::scanned(path, scan, recipe, fps, &mut |on_record| {
            peek_records(path, on_record)
        })
    }

    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink) {
        let path = unit.path.as_path();
        log::read(path, scanned, cameras, sink, &mut |on_bytes, on_record| {
            read_records(path, on_bytes, on_record)
        });
    }

    fn partial_mapping(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
    ) -> Option<(String, McapRecipe)> {
        let (topics, metadata) = topics_and_metadata(&unit.path).ok()?;
        log::partial_mapping(&topics, &metadata, &unit.path, recipe, fps)
    }
}

/// Feeds the records of `path` from its start until `on_record` returns false: the scan's
/// look at the first messages. The first messages sit in the first chunks, so a chunk is
/// decompressed as far as those messages, not whole: checking its CRC first (as the read
/// does) would hold a whole chunk, compressed and not, for a few names; that was most of the
/// memory an ingest touched.
pub(crate) fn peek_records(
    path: &Path,
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    let mut file = open(path)?;
    records_of(&mut file, Chunks::Stream, &mut |_| {}, on_record)
}

fn open(path: &Path) -> Result<std::fs::File, LogError> {
    std::fs::File::open(path).map_err(|e| LogError::io("open", None, &e))
}

/// Feeds every record of `path` to `on_record`, each chunk's CRC checked before its records
/// are used, and every byte to `on_bytes`.
pub(crate) fn read_records(
    path: &Path,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    for_each_record(path, Chunks::Validate, on_bytes, on_record)
}

/// Feeds every record of `path` to `on_record` (streaming, 1 MiB reads).
fn for_each_record(
    path: &Path,
    chunks: Chunks,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    let mut file = open(path)?;
    let end = records_of(&mut file, chunks, on_bytes, on_record)?;
    // Whatever stopped the records, the caller sees every byte (the content hash needs them).
    super::feed_rest(&mut file, on_bytes)
        .map_err(|e| LogError::io("read", Some(end.offset()), &e))?;
    Ok(end)
}

/// What the linear reader does with a chunk.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Chunks {
    /// Yield it as one record, compressed.
    Emit,
    /// Decompress it whole and check its CRC before yielding its records.
    Validate,
    /// Decompress it as far as the records asked for (its CRC is checked only if read to
    /// its end).
    Stream,
}

fn records_of(
    file: &mut std::fs::File,
    chunks: Chunks,
    on_bytes: &mut dyn FnMut(&[u8]),
    on_record: &mut dyn FnMut(Record<'_>) -> bool,
) -> Result<PassEnd, LogError> {
    // Chunk CRCs are checked before a chunk's messages are used, so a corrupt chunk
    // contributes nothing; a file cut short keeps every whole chunk before the cut.
    let options = LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_emit_chunks(chunks == Chunks::Emit)
        .with_prevalidate_chunk_crcs(chunks == Chunks::Validate)
        .with_record_length_limit(1 << 30);
    let mut reader = LinearReader::new_with_options(options);
    if chunks == Chunks::Validate {
        reader
            .add_decompressor(WholeChunkZstd::default())
            .map_err(|e| LogError::Mcap {
                message: format!("cannot set up zstd: {e}"),
            })?;
    }
    let mut offset = 0_u64;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buffer = reader.insert(need.max(1 << 20));
                let n = loop {
                    match file.read(buffer) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(LogError::io("read", Some(offset), &e)),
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
                            return Ok(PassEnd::Done { offset });
                        }
                    }
                    Err(e) => {
                        return Ok(PassEnd::Corrupt {
                            offset,
                            cause: LogError::McapRecord {
                                opcode,
                                message: e.to_string(),
                            },
                        });
                    }
                }
            }
            Err(e) => {
                let cause = LogError::Mcap {
                    message: e.to_string(),
                };
                return Ok(if matches!(e, mcap::McapError::UnexpectedEof) {
                    PassEnd::Cut { offset, cause }
                } else {
                    PassEnd::Corrupt { offset, cause }
                });
            }
        }
    }
    Ok(PassEnd::Done { offset })
}

/// The read pass's zstd chunks, decompressed in one call.
///
/// A chunk whose CRC is checked before use is decompressed whole anyway; asking the reader
/// for all its compressed bytes first lets zstd decode it straight into the reader's buffer
/// (`ZSTD_decompressDCtx`), where the streaming decoder the `mcap` crate registers decodes
/// into its own window and copies out: that copy was most of the read thread's `memmove`,
/// about 1.6% of an ingest's CPU. Anything the one call cannot decode (a chunk it was not
/// given whole, a damaged frame) goes to the streaming decoder, as before, which reports
/// the error.
#[derive(Default)]
struct WholeChunkZstd {
    dctx: Option<zstd_safe::DCtx<'static>>,
    stream: Option<zstd_safe::DStream<'static>>,
    /// This chunk went to the streaming decoder.
    streaming: bool,
    need: usize,
}

impl WholeChunkZstd {
    fn stream_error(code: zstd_safe::ErrorCode) -> mcap::McapError {
        mcap::McapError::DecompressionError(zstd_safe::get_error_name(code).into())
    }
}

impl mcap::sans_io::decompressor::Decompressor for WholeChunkZstd {
    fn next_read_size(&self) -> usize {
        // The whole chunk (the reader clamps this to what remains of it).
        if self.streaming {
            self.need
        } else {
            usize::MAX
        }
    }

    fn decompress(
        &mut self,
        src: &[u8],
        dst: &mut [u8],
    ) -> mcap::McapResult<mcap::sans_io::decompressor::DecompressResult> {
        use mcap::sans_io::decompressor::DecompressResult;
        if !self.streaming {
            let dctx = self.dctx.get_or_insert_with(zstd_safe::DCtx::create);
            if let Ok(wrote) = dctx.decompress(dst, src) {
                return Ok(DecompressResult {
                    consumed: src.len(),
                    wrote,
                });
            }
            self.streaming = true;
        }
        if self.stream.is_none() {
            let mut stream = zstd_safe::DStream::create();
            stream.init().map_err(Self::stream_error)?;
            self.stream = Some(stream);
        }
        let Some(stream) = &mut self.stream else {
            unreachable!("made above")
        };
        let mut input = zstd_safe::InBuffer::around(src);
        let mut output = zstd_safe::OutBuffer::around(dst);
        self.need = stream
            .decompress_stream(&mut output, &mut input)
            .map_err(Self::stream_error)?;
        Ok(DecompressResult {
            consumed: input.pos,
            wrote: output.pos(),
        })
    }

    fn reset(&mut self) -> mcap::McapResult<()> {
        if self.streaming
            && let Some(stream) = &mut self.stream
        {
            stream
                .reset(zstd_safe::ResetDirective::SessionOnly)
                .map_err(Self::stream_error)?;
        }
        self.streaming = false;
        self.need = 0;
        Ok(())
    }

    fn name(&self) -> &'static str {
        "zstd"
    }
}

/// Topics, metadata and content hash of a file. The hash reads every byte once, in a buffer
/// the thread keeps. Channels and metadata come from the summary section when the file has
/// a complete one (a few positioned reads; no chunk is touched); otherwise from the records
/// themselves (see [`records_scan`]).
pub(crate) fn scan(path: &Path, hash: SourceHash) -> Result<LogScan, LogError> {
    let mut file = open(path)?;
    let mut hasher = hash.hasher();
    let size =
        super::hash_into(&mut file, &mut hasher).map_err(|e| LogError::io("read", None, &e))?;
    let content_hash = hasher.finish();
    let (topics, metadata) = contents(&mut file, size, path)?;
    Ok(LogScan {
        topics,
        metadata,
        content_hash,
        size,
    })
}

/// The channels (with their schema names) and metadata records of an MCAP file.
pub(crate) fn topics_and_metadata(
    path: &Path,
) -> Result<(Vec<TopicInfo>, Vec<log::MetadataRecord>), LogError> {
    let mut file = open(path)?;
    let size = file
        .metadata()
        .map_err(|e| LogError::io("read the size of", None, &e))?
        .len();
    contents(&mut file, size, path)
}

fn contents(
    file: &mut std::fs::File,
    size: u64,
    path: &Path,
) -> Result<(Vec<TopicInfo>, Vec<log::MetadataRecord>), LogError> {
    let found = match summary_scan(file, size) {
        Some(found) => found,
        None => records_scan(path)?,
    };
    let topics = found
        .channels
        .values()
        .map(|(topic, schema)| TopicInfo {
            topic: topic.clone(),
            schema_name: found.schemas.get(schema).cloned().unwrap_or_default(),
        })
        .collect();
    Ok((topics, found.metadata))
}

/// A log's schemas and channels by id, and its metadata records in file order.
#[derive(Debug, Default, PartialEq)]
struct Found {
    schemas: HashMap<u16, String>,
    channels: BTreeMap<u16, (String, u16)>,
    metadata: Vec<log::MetadataRecord>,
}

impl Found {
    fn take(&mut self, record: Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                self.channels.insert(c.id, (c.topic, c.schema_id));
            }
            Record::Metadata(m) => self.metadata.push((m.name, m.metadata)),
            _ => {}
        }
    }
}

/// Channels and metadata from the records: every record outside the chunks first (the
/// summary's repeated channels, every metadata record), then, when no channel was outside
/// a chunk, a second pass that decompresses them.
fn records_scan(path: &Path) -> Result<Found, LogError> {
    let mut found = Found::default();
    for chunks in [Chunks::Emit, Chunks::Validate] {
        let mut on_record = |record: Record<'_>| {
            // Metadata records are never inside chunks: the first pass has them all.
            if chunks == Chunks::Emit || !matches!(record, Record::Metadata(_)) {
                found.take(record);
            }
            true
        };
        for_each_record(path, chunks, &mut |_| {}, &mut on_record)?;
        if !found.channels.is_empty() {
            break;
        }
    }
    Ok(found)
}

/// Channels and metadata from the summary section, or `None` when the file has no summary
/// this can trust: no footer (a file cut short), a summary CRC that does not match, no
/// statistics record, or fewer channels, schemas or metadata indexes than the statistics
/// count (a writer may leave any of them out of the summary). Then the records decide.
fn summary_scan(file: &mut std::fs::File, size: u64) -> Option<Found> {
    use mcap::records::op;
    const FOOTER_RECORD: u64 = 1 + 8 + 20;
    let magic = mcap::MAGIC.len() as u64;
    let footer_at = size.checked_sub(magic + FOOTER_RECORD)?;
    if footer_at < magic {
        return None;
    }
    let tail = read_at(file, footer_at, FOOTER_RECORD + magic)?;
    let le64 = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or_default());
    if tail[0] != op::FOOTER || le64(&tail[1..9]) != 20 || &tail[29..] != mcap::MAGIC {
        return None;
    }
    let (summary_start, offsets_start) = (le64(&tail[9..17]), le64(&tail[17..25]));
    let crc = u32::from_le_bytes(tail[25..29].try_into().ok()?);
    if summary_start < magic || summary_start >= footer_at {
        return None;
    }
    let section = read_at(file, summary_start, footer_at - summary_start)?;
    if crc != 0 {
        let mut hasher = crc32fast::Hasher::new();
        hasher.update(&section);
        hasher.update(&tail[..25]);
        if hasher.finalize() != crc {
            return None;
        }
    }
    let records_end = if (summary_start..=footer_at).contains(&offsets_start) {
        usize::try_from(offsets_start - summary_start).ok()?
    } else {
        section.len()
    };
    let mut found = Found::default();
    let (mut statistics, mut indexes) = (None, Vec::new());
    let mut rest = &section[..records_end];
    while !rest.is_empty() {
        let (opcode, body, next) = split_record(rest)?;
        rest = next;
        match mcap::parse_record(opcode, body).ok()? {
            Record::Statistics(s) => statistics = Some(s),
            Record::MetadataIndex(index) => indexes.push(index),
            record => found.take(record),
        }
    }
    let statistics = statistics?;
    if found.channels.is_empty()
        || found.channels.len() != statistics.channel_count as usize
        || found.schemas.len() < usize::from(statistics.schema_count)
        || indexes.len() != statistics.metadata_count as usize
    {
        return None;
    }
    indexes.sort_by_key(|index| index.offset);
    for index in indexes {
        if index.offset.checked_add(index.length)? > summary_start {
            return None;
        }
        let bytes = read_at(file, index.offset, index.length)?;
        let (opcode, body, _) = split_record(&bytes)?;
        if opcode != op::METADATA {
            return None;
        }
        found.take(mcap::parse_record(opcode, body).ok()?);
    }
    Some(found)
}

/// The first record of `bytes`: its opcode, its body and what follows it.
fn split_record(bytes: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let (&opcode, rest) = bytes.split_first()?;
    let length = usize::try_from(u64::from_le_bytes(rest.get(..8)?.try_into().ok()?)).ok()?;
    let body = rest.get(8..8_usize.checked_add(length)?)?;
    Some((opcode, body, &rest[8 + length..]))
}

/// `length` bytes of `file` from `offset`, or `None` when they cannot be read.
fn read_at(file: &mut std::fs::File, offset: u64, length: u64) -> Option<Vec<u8>> {
    use std::io::{Seek, SeekFrom};
    let mut bytes = vec![0; usize::try_from(length).ok()?];
    file.seek(SeekFrom::Start(offset)).ok()?;
    file.read_exact(&mut bytes).ok()?;
    Some(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_whole_zstd_chunk_decodes_in_one_call_and_a_partial_one_streams() {
        use mcap::sans_io::decompressor::Decompressor;
        let plain: Vec<u8> = (0..300_000_u32).map(|i| (i * 7 / 5) as u8).collect();
        let mut packed = vec![0_u8; zstd_safe::compress_bound(plain.len())];
        let n = zstd_safe::compress(&mut packed[..], &plain, 3).unwrap();
        packed.truncate(n);

        let mut decoder = WholeChunkZstd::default();
        assert_eq!(decoder.next_read_size(), usize::MAX);
        let mut out = vec![0_u8; plain.len()];
        let done = decoder.decompress(&packed, &mut out).unwrap();
        assert_eq!((done.consumed, done.wrote), (packed.len(), plain.len()));
        assert!(out == plain && !decoder.streaming);
        decoder.reset().unwrap();

        // Half the input: the one call cannot finish, the streaming decoder takes over.
        let mut out = vec![0_u8; plain.len()];
        let (mut read, mut wrote) = (0, 0);
        for part in [&packed[..n / 2], &packed[n / 2..]] {
            let mut at = 0;
            while at < part.len() {
                let step = decoder.decompress(&part[at..], &mut out[wrote..]).unwrap();
                at += step.consumed;
                wrote += step.wrote;
            }
            read += part.len();
        }
        assert!(decoder.streaming);
        assert_eq!((read, wrote), (n, plain.len()));
        assert!(out == plain);
        decoder.reset().unwrap();
        assert!(!decoder.streaming);

        // Not zstd at all: an error, as the streaming decoder reports it.
        let mut out = vec![0_u8; 16];
        assert!(decoder.decompress(b"not a zstd frame", &mut out).is_err());
    }

    fn fixtures() -> Vec<std::path::PathBuf> {
        fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
            for entry in std::fs::read_dir(dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    walk(&path, out);
                } else if path.extension().is_some_and(|e| e == "mcap") {
                    out.push(path);
                }
            }
        }
        let mut out = Vec::new();
        walk(&grifdata_testdata::root(), &mut out);
        out.sort();
        out
    }

    fn summary_of(path: &Path) -> Option<Found> {
        let mut file = std::fs::File::open(path).unwrap();
        let size = file.metadata().unwrap().len();
        summary_scan(&mut file, size)
    }

    #[test]
    fn the_summary_tells_what_the_records_tell() {
        let (mut trusted, mut not) = (0, 0);
        for path in fixtures() {
            let Ok(records) = records_scan(&path) else {
                continue;
            };
            match summary_of(&path) {
                Some(summary) => {
                    assert_eq!(summary, records, "{}", path.display());
                    trusted += 1;
                }
                None => not += 1,
            }
        }
        // Both kinds are in the fixtures: the writers' files with a summary, and files
        // without one (a crashed recorder's, the nosummary corpus).
        assert!(trusted >= 10 && not >= 4, "{trusted} trusted, {not} not");
    }

    /// A log with two metadata records (an instruction among them) and one channel.
    fn write_log(path: &Path, options: mcap::WriteOptions) {
        let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut w = options.create(file).unwrap();
        let schema = w
            .add_schema("std_msgs/msg/String", "ros2msg", b"string data")
            .unwrap();
        let channel = w
            .add_channel(schema, "/task/instruction", "cdr", &BTreeMap::new())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 0,
            log_time: 5,
            publish_time: 5,
        };
        w.write_to_known_channel(&header, &[0, 1, 0, 0, 1, 0, 0, 0, 0])
            .unwrap();
        for (name, value) in [("episode", "7"), ("task", "put the cup in the sink")] {
            let metadata = mcap::records::Metadata {
                name: name.to_owned(),
                metadata: BTreeMap::from([(name.to_owned(), value.to_owned())]),
            };
            w.write_metadata(&metadata).unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn a_summary_that_leaves_metadata_out_is_not_trusted() {
        let dir = tempfile::tempdir().unwrap();
        let whole = dir.path().join("whole.mcap");
        write_log(&whole, mcap::WriteOptions::new());
        let found = summary_of(&whole).expect("a complete summary is used");
        assert_eq!(found, records_scan(&whole).unwrap());
        assert_eq!(found.metadata.len(), 2);
        assert_eq!(found.metadata[1].1["task"], "put the cup in the sink");

        // Without metadata indexes the statistics still count 2 records: the summary is
        // passed over and the records give the instruction.
        let no_indexes = dir.path().join("no_indexes.mcap");
        write_log(
            &no_indexes,
            mcap::WriteOptions::new().emit_metadata_indexes(false),
        );
        assert!(summary_of(&no_indexes).is_none());
        let scanned = scan(&no_indexes, SourceHash::Blake3).unwrap();
        assert_eq!(scanned.metadata.len(), 2);
        assert_eq!(scanned.topics[0].topic, "/task/instruction");

        // Without statistics nothing says the summary is complete.
        let no_statistics = dir.path().join("no_statistics.mcap");
        write_log(
            &no_statistics,
            mcap::WriteOptions::new().emit_statistics(false),
        );
        assert!(summary_of(&no_statistics).is_none());
        assert_eq!(
            scan(&no_statistics, SourceHash::Blake3)
                .unwrap()
                .metadata
                .len(),
            2
        );

        // A summary whose bytes do not match its CRC is not read.
        let mut bytes = std::fs::read(&whole).unwrap();
        let summary_start = usize::try_from(u64::from_le_bytes(
            bytes[bytes.len() - 37 + 9..bytes.len() - 37 + 17]
                .try_into()
                .unwrap(),
        ))
        .unwrap();
        bytes[summary_start + 12] ^= 0x40;
        let flipped = dir.path().join("flipped.mcap");
        std::fs::write(&flipped, &bytes).unwrap();
        assert!(summary_of(&flipped).is_none());
    }

    #[test]
    fn the_hash_is_of_every_byte_whichever_way_the_topics_were_found() {
        for path in fixtures().into_iter().take(8) {
            let bytes = std::fs::read(&path).unwrap();
            let Ok(scanned) = scan(&path, SourceHash::Blake3) else {
                continue;
            };
            assert_eq!(
                scanned.content_hash,
                format!("blake3:{}", blake3::hash(&bytes).to_hex())
            );
            assert_eq!(scanned.size, bytes.len() as u64);
            let old = scan(&path, SourceHash::Sha256).unwrap();
            assert_eq!(old.content_hash, grifdata_format::content_hash(&bytes));
        }
    }
}
