//! The ingest pipeline.
//!
//! ```text
//! reader thread ──(frames)──► rayon pool: decode + resize + encode ──┐
//!      │                                                             ▼
//!      └──(episode plans, problems)──────────────────────────► assembler (caller's thread)
//!                                                                    │ in source order
//!                                                                    ▼
//!                                                              DatasetWriter
//! ```
//!
//! One reader thread walks the sources in order, aligns each episode and hands every selected
//! frame to the pool as soon as it is selected; a permit counter bounds the frames in flight,
//! so memory does not grow with the input. The assembler writes episodes strictly in reading
//! order, so the output does not depend on the number of threads. The whole run is one
//! transaction: the dataset (new, or a new version of the existing one with the episodes
//! appended) appears only when every source has been read.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, mpsc};
use std::time::Duration;

use grifdata_format::{
    CameraSpec, DatasetConfig, DatasetWriter, EncodedImage, EpisodeData, EpisodeMeta,
    EpisodeRecord, ExistingOutput, Manifest, Progress, ShardRecord, SourceRecord, WriteSummary,
};

use crate::align::Shown;
use crate::error::{IngestError, Problem};
use crate::frame::{FrameError, FrameInput, ImageOptions};
use crate::layout;
use crate::recipe::Recipe;
use crate::shard::Shard;
use crate::skip::Skip;
use crate::source::{
    EpisodeHandle, EpisodePlan, Scanned, Sink, Unit, discover_for, episode_label, size_of,
};

/// What to ingest and how.
#[derive(Debug, Clone)]
pub struct IngestOptions {
    /// MCAP files, directories of them, BridgeData raw roots.
    pub sources: Vec<PathBuf>,
    /// The dataset to create or append to.
    pub out: PathBuf,
    /// Topic mapping; `None` infers one per MCAP file.
    pub recipe: Option<Recipe>,
    /// Control rate.
    pub fps: u32,
    /// Stored frame size, fit and codec.
    pub image: ImageOptions,
    /// Worker threads for frames.
    pub jobs: usize,
    /// Replace an existing dataset instead of appending to it.
    pub overwrite: bool,
    /// Write nothing when any record is skipped.
    pub strict: bool,
    /// The dataset's cameras by topic (logs) or folder (Bridge), in column order; empty:
    /// the cameras every source has.
    pub cameras: Vec<String>,
    /// Ingest only this shard's share of the sources (`None`: all of them).
    pub shard: Option<Shard>,
}

/// What an ingest reports while it runs (called from the caller's thread): progress in the
/// shape every stage uses (stage "reading sources" counts source bytes read; the status
/// counts episodes and frames written; lines are the mapping chosen and sources already
/// ingested), plus each skipped record.
pub trait Events: Progress {
    /// A record was skipped.
    fn problem(&self, _problem: &Problem) {}
}

impl Events for grifdata_format::Silent {}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct IngestReport {
    /// The dataset after the run, if one was written.
    pub written: Option<WriteSummary>,
    /// Episodes added by this run.
    pub new_episodes: u64,
    /// Of which labeled.
    pub labeled: u64,
    /// Frames added by this run.
    pub new_frames: u64,
    /// Sources read in this run.
    pub sources_read: u64,
    /// Sources skipped because the dataset already holds them.
    pub sources_already_ingested: u64,
    /// Episodes dropped.
    pub skipped_episodes: u64,
    /// Messages dropped inside kept episodes.
    pub skipped_messages: u64,
    /// Files under the SOURCE folders that hold recordings no format reads where they lie.
    pub skipped_files: u64,
    /// Every problem, in order.
    pub problems: Vec<Problem>,
    /// True when `--strict` turned problems into writing nothing.
    pub aborted_strict: bool,
    /// Every distinct mapping the sources were read with, in first-use order.
    pub mappings: Vec<MappingUse>,
}

/// One mapping (where cameras, state, actions and instruction come from) and its sources.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MappingUse {
    /// The mapping in words, as printed.
    pub mapping: String,
    /// The first source read with it.
    pub first: PathBuf,
    /// How many sources were read with it.
    pub sources: u64,
}

/// The pipeline's side of a source being read: the [`Sink`] a reader writes into.
struct SourceContext<'a> {
    tx: mpsc::Sender<Msg>,
    pool: &'a rayon::ThreadPool,
    permits: Arc<Permits>,
    image: ImageOptions,
    next_seq: &'a mut usize,
    fps: u32,
    recipe: Option<&'a Recipe>,
    bytes_read: &'a AtomicU64,
    cancelled: &'a AtomicBool,
    source: SourceRecord,
    display: PathBuf,
}

impl Sink for SourceContext<'_> {
    fn fps(&self) -> u32 {
        self.fps
    }

    fn workers(&self) -> &rayon::ThreadPool {
        self.pool
    }

    fn recipe(&self) -> Option<&Recipe> {
        self.recipe
    }

    fn begin(&mut self) -> EpisodeHandle {
        let seq = *self.next_seq;
        *self.next_seq += 1;
        EpisodeHandle { seq, spawned: 0 }
    }

    fn frame(
        &self,
        episode: &mut EpisodeHandle,
        camera: usize,
        tick: usize,
        input: FrameInput,
        label: String,
    ) {
        self.permits.acquire();
        episode.spawned += 1;
        let tx = self.tx.clone();
        let options = self.image;
        let seq = episode.seq;
        self.pool.spawn(move || {
            let result = crate::frame::process(&input, &options);
            drop(input);
            let _ = tx.send(Msg::Frame {
                seq,
                camera,
                tick,
                result,
                label,
            });
        });
    }

    fn end(&self, episode: EpisodeHandle, outcome: Result<EpisodePlan, Problem>) {
        let _ = self.tx.send(Msg::End {
            seq: episode.seq,
            spawned: episode.spawned,
            source: self.source.clone(),
            display: self.display.clone(),
            outcome: Box::new(outcome),
        });
    }

    fn problem(&self, problem: Problem) {
        let _ = self.tx.send(Msg::Problem(problem));
    }

    fn note(&self, line: String) {
        let _ = self.tx.send(Msg::Note(line));
    }

    fn note_once(&self, key: String, line: String) {
        let _ = self.tx.send(Msg::NoteOnce(key, line));
    }

    fn add_bytes(&self, bytes: u64) {
        self.bytes_read.fetch_add(bytes, Ordering::Relaxed);
    }

    fn cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    fn display(&self) -> &Path {
        &self.display
    }
}

enum Msg {
    Frame {
        seq: usize,
        camera: usize,
        tick: usize,
        result: Result<EncodedImage, FrameError>,
        label: String,
    },
    End {
        seq: usize,
        spawned: usize,
        source: SourceRecord,
        display: PathBuf,
        outcome: Box<Result<EpisodePlan, Problem>>,
    },
    Problem(Problem),
    Note(String),
    NoteOnce(String, String),
    /// The mapping a source is read with: printed for the first source that uses it,
    /// counted for the others.
    Mapping {
        mapping: String,
        path: PathBuf,
    },
    AlreadyIngested(PathBuf),
    SourceRead,
    Done,
}

/// A counting semaphore bounding frames in flight.
struct Permits {
    free: Mutex<usize>,
    changed: Condvar,
}

impl Permits {
    fn new(n: usize) -> Self {
        Self {
            free: Mutex::new(n),
            changed: Condvar::new(),
        }
    }

    fn acquire(&self) {
        let mut free = self
            .free
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        while *free == 0 {
            free = self
                .changed
                .wait(free)
                .unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        *free -= 1;
    }

    fn release(&self) {
        let mut free = self
            .free
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        *free += 1;
        self.changed.notify_one();
    }
}

/// Runs an ingest.
///
/// # Errors
/// Options that cannot work, sources that do not exist, an output that cannot be written.
pub fn ingest(options: &IngestOptions, events: &dyn Events) -> Result<IngestReport, IngestError> {
    if options.fps == 0 {
        return Err(grifdata_format::BadOption::new(
            "fps",
            0,
            "the control rate must be at least 1",
        )
        .into());
    }
    let discovery = discover_for(&options.sources, options.recipe.as_ref())?;
    let not_read_line = discovery.not_read_line();
    let unreadable = discovery.unreadable_recordings();
    let (units, positions) = shard_units(discovery.units, options);
    let total_bytes: u64 = units.iter().map(|u| size_of(&u.path)).sum();

    let (known, mut writer) = open_existing(options)?;
    if let Some(w) = &writer
        && w.shard() != shard_record(options).as_ref()
    {
        let held = w.shard().map_or_else(
            || "a whole (unsharded) ingest".to_owned(),
            |s| format!("shard(s) {:?} of {} of run {}", s.indices, s.count, s.run),
        );
        return Err(IngestError::Usage(format!(
            "{} holds {held}; write each shard of a run to a folder of its own, and append to a shard only with the same sources and options",
            options.out.display()
        )));
    }

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs.max(1))
        .thread_name(|i| format!("grifdata-frame-{i}"))
        .build()
        .map_err(|e| IngestError::Usage(format!("cannot start worker threads: {e}")))?;

    // Every source is scanned before anything is read: the dataset's cameras and widths are
    // decided once, from all of them.
    events.stage(&format!("scanning {} sources", units.len()), total_bytes);
    // A dataset begun with SHA-256 source hashes keeps them, so that its sources are still
    // recognised when given again.
    let hash = grifdata_format::SourceHash::for_dataset(known.iter().map(String::as_str));
    let scans = scan_all(&units, options, hash, &pool, events);
    let existing_config = writer.as_ref().map(DatasetWriter::config);
    let layout = layout::decide(&units, &scans, &known, existing_config, &options.cameras);
    for line in &layout.notes {
        events.line(line);
    }

    events.stage(&format!("reading {} sources", units.len()), total_bytes);
    let permits = Arc::new(Permits::new(options.jobs.max(1) * 6));
    let bytes_read = AtomicU64::new(0);
    let cancelled = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<Msg>();
    let mut report = IngestReport::default();
    report_not_read(not_read_line, unreadable, &mut report, events);

    std::thread::scope(|scope| -> Result<(), IngestError> {
        let reader_tx = tx.clone();
        let shared = Shared {
            options,
            pool: &pool,
            permits: &permits,
            bytes_read: &bytes_read,
            cancelled: &cancelled,
            known: &known,
        };
        let (units, positions, verdicts) = (&units, &positions, layout.verdicts);
        scope.spawn(move || {
            read_all(units, positions, scans, verdicts, &shared, &reader_tx);
            let _ = reader_tx.send(Msg::Done);
        });
        drop(tx);
        let result = assemble(
            &rx,
            options,
            &mut writer,
            &mut report,
            &permits,
            &bytes_read,
            events,
        );
        if result.is_err() {
            cancelled.store(true, Ordering::Relaxed);
            // Drain so that the reader and the workers can finish.
            while let Ok(msg) = rx.recv() {
                if let Msg::Frame { .. } = msg {
                    permits.release();
                }
            }
        }
        result
    })
    .map_err(|e| with_projected_need(e, total_bytes, bytes_read.load(Ordering::Relaxed)))?;

    let skipped = report.skipped_episodes + report.skipped_messages + report.skipped_files;
    if options.strict && skipped > 0 {
        report.aborted_strict = true;
        return Ok(report);
    }
    if let Some(writer) = writer
        && (report.new_episodes > 0 || options.overwrite)
    {
        let summary = writer
            .finish()
            .map_err(|e| with_projected_need(e.into(), total_bytes, total_bytes))?;
        report.written = Some(summary);
    }
    Ok(report)
}

/// This run's sources (the shard's, or all) with their positions among all the sources found.
fn shard_units(all: Vec<Unit>, options: &IngestOptions) -> (Vec<Unit>, Vec<u64>) {
    all.into_iter()
        .enumerate()
        .filter(|(_, unit)| {
            options
                .shard
                .is_none_or(|s| crate::shard::shard_of(unit, s.count) == s.index)
        })
        .map(|(i, unit)| (unit, i as u64))
        .unzip()
}

/// Says which files under the SOURCE folders the run does not read: recordings it cannot
/// read where they lie are problems (the run exits 3), the rest one line.
fn report_not_read(
    line: Option<String>,
    unreadable: Vec<(PathBuf, Skip)>,
    report: &mut IngestReport,
    events: &dyn Events,
) {
    if let Some(line) = line {
        events.line(&line);
    }
    for (file, reason) in unreadable {
        let problem = Problem {
            file,
            record: "the whole file".into(),
            reason,
            episode_skipped: false,
        };
        report.skipped_files += 1;
        events.problem(&problem);
        report.problems.push(problem);
    }
}

/// A full disk's error with the space the whole run needs, projected from what it wrote
/// for the input it had read (`read` of `total` bytes).
fn with_projected_need(error: IngestError, total: u64, read: u64) -> IngestError {
    match error {
        IngestError::Format(grifdata_format::FormatError::NoSpace {
            path,
            free_bytes,
            written_bytes,
            needed_bytes: None,
        }) => {
            let needed = (written_bytes as f64 * total as f64 / read.max(1) as f64) as u64;
            IngestError::Format(grifdata_format::FormatError::NoSpace {
                path,
                free_bytes,
                written_bytes,
                needed_bytes: Some(needed.max(written_bytes)),
            })
        }
        other => other,
    }
}

/// Identifies a sharded run: the same in every shard given the same SOURCE arguments and
/// options, different for another run.
fn run_id(options: &IngestOptions, count: u32) -> String {
    use sha2::{Digest, Sha256};
    let mut hasher = Sha256::new();
    for source in &options.sources {
        hasher.update(source.to_string_lossy().as_bytes());
        hasher.update([0]);
    }
    let image = &options.image;
    hasher.update(
        format!(
            "fps={};size={}x{};fit={:?};codec={:?};cameras={:?};shards={count}",
            options.fps, image.width, image.height, image.fit, image.codec, options.cameras
        )
        .as_bytes(),
    );
    if let Some(recipe) = &options.recipe {
        hasher.update(recipe.to_toml().as_bytes());
    }
    grifdata_format::manifest::hash_string(&hasher.finalize()[..16])
}

/// The manifest's record of a sharded run's shard.
fn shard_record(options: &IngestOptions) -> Option<ShardRecord> {
    options.shard.map(|s| ShardRecord {
        run: run_id(options, s.count),
        count: s.count,
        indices: vec![s.index],
    })
}

/// The content hashes the output already holds, and a writer appending to it (none for a
/// new dataset).
fn open_existing(
    options: &IngestOptions,
) -> Result<(HashSet<String>, Option<DatasetWriter>), IngestError> {
    let existing = if options.out.exists() && !options.overwrite {
        match Manifest::read(&options.out) {
            Ok(Some(m)) => Some(m),
            Ok(None) | Err(_) => {
                return Err(IngestError::NotADataset {
                    path: options.out.clone(),
                });
            }
        }
    } else {
        None
    };
    let known: HashSet<String> = existing
        .iter()
        .flat_map(|m| m.sources.iter().map(|s| s.content_hash.clone()))
        .collect();
    let writer = if existing.is_some() {
        let writer = DatasetWriter::append(&options.out)?;
        if writer.config().fps != options.fps {
            return Err(IngestError::FpsMismatch {
                path: options.out.clone(),
                dataset_fps: writer.config().fps,
                run_fps: options.fps,
            });
        }
        Some(writer)
    } else {
        None
    };
    Ok((known, writer))
}

/// Scans every unit on the pool, in parallel, keeping their order; reports the bytes
/// scanned as progress from the caller's thread.
fn scan_all(
    units: &[Unit],
    options: &IngestOptions,
    hash: grifdata_format::SourceHash,
    pool: &rayon::ThreadPool,
    events: &dyn Events,
) -> Vec<Result<Scanned, Skip>> {
    use rayon::prelude::*;
    let scanned_bytes = AtomicU64::new(0);
    // The caller's thread shows progress until the scan ends, and wakes the moment it
    // does (a sleep-and-poll here held the read back by up to a poll period).
    let (finished_tx, finished_rx) = mpsc::channel::<()>();
    std::thread::scope(|scope| {
        let worker = scope.spawn(|| {
            let out = pool.install(|| {
                units
                    .par_iter()
                    .map(|unit| {
                        let scan =
                            unit.format
                                .scan(unit, options.recipe.as_ref(), options.fps, hash);
                        scanned_bytes.fetch_add(size_of(&unit.path), Ordering::Relaxed);
                        scan
                    })
                    .collect()
            });
            drop(finished_tx);
            out
        });
        while let Err(mpsc::RecvTimeoutError::Timeout) =
            finished_rx.recv_timeout(Duration::from_millis(50))
        {
            events.set_done(scanned_bytes.load(Ordering::Relaxed));
        }
        events.set_done(scanned_bytes.load(Ordering::Relaxed));
        worker
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    })
}

/// What the reader thread shares with the pipeline.
struct Shared<'a> {
    options: &'a IngestOptions,
    pool: &'a rayon::ThreadPool,
    permits: &'a Arc<Permits>,
    bytes_read: &'a AtomicU64,
    cancelled: &'a AtomicBool,
    known: &'a HashSet<String>,
}

fn read_all(
    units: &[Unit],
    positions: &[u64],
    scans: Vec<Result<Scanned, Skip>>,
    verdicts: Vec<layout::Verdict>,
    shared: &Shared<'_>,
    tx: &mpsc::Sender<Msg>,
) {
    let mut next_seq = 0;
    let mut seen = HashSet::new();
    for (((unit, &position), scan), verdict) in units.iter().zip(positions).zip(scans).zip(verdicts)
    {
        if shared.cancelled.load(Ordering::Relaxed) {
            return;
        }
        let size = size_of(&unit.path);
        let problem = |record: &str, reason: Skip| {
            let _ = tx.send(Msg::Problem(Problem {
                file: unit.path.clone(),
                record: record.to_owned(),
                reason,
                episode_skipped: true,
            }));
        };
        let scanned = match scan {
            Ok(s) => s,
            Err(reason) => {
                let record = match reason {
                    Skip::Unreadable { .. } | Skip::Hdf5(_) => "file",
                    _ => "topics",
                };
                problem(record, reason);
                shared.bytes_read.fetch_add(size, Ordering::Relaxed);
                continue;
            }
        };
        if shared.known.contains(&scanned.content_hash)
            || !seen.insert(scanned.content_hash.clone())
        {
            shared.bytes_read.fetch_add(size, Ordering::Relaxed);
            let _ = tx.send(Msg::AlreadyIngested(unit.path.clone()));
            continue;
        }
        let cameras = match verdict {
            layout::Verdict::Read { cameras } => cameras,
            layout::Verdict::Refuse(reason) => {
                problem("all episodes", reason);
                shared.bytes_read.fetch_add(size, Ordering::Relaxed);
                continue;
            }
            layout::Verdict::Skip => continue,
        };
        let _ = tx.send(Msg::Mapping {
            mapping: scanned.mapping.clone(),
            path: unit.path.clone(),
        });
        let before = shared.bytes_read.load(Ordering::Relaxed);
        let mut ctx = SourceContext {
            tx: tx.clone(),
            pool: shared.pool,
            permits: shared.permits.clone(),
            image: shared.options.image,
            next_seq: &mut next_seq,
            fps: shared.options.fps,
            recipe: shared.options.recipe.as_ref(),
            bytes_read: shared.bytes_read,
            cancelled: shared.cancelled,
            source: SourceRecord {
                path: unit.path.to_string_lossy().into_owned(),
                content_hash: scanned.content_hash.clone(),
                size_bytes: scanned.size,
                format: unit.format.record_format(),
                order: shared.options.shard.map(|_| position),
            },
            display: unit.path.clone(),
        };
        unit.format.read(unit, scanned, &cameras, &mut ctx);
        // Keep the progress exact whatever the reader counted.
        shared.bytes_read.store(before + size, Ordering::Relaxed);
        let _ = tx.send(Msg::SourceRead);
    }
}

/// A decoded frame and its label, by (camera, tick).
type FrameResults = HashMap<(usize, usize), (Result<EncodedImage, FrameError>, String)>;
/// The end of an episode: frames spawned, source, display path, outcome.
type EpisodeEnd = (
    usize,
    SourceRecord,
    PathBuf,
    Box<Result<EpisodePlan, Problem>>,
);

#[derive(Default)]
struct Pending {
    frames: FrameResults,
    end: Option<EpisodeEnd>,
}

fn assemble(
    rx: &mpsc::Receiver<Msg>,
    options: &IngestOptions,
    writer: &mut Option<DatasetWriter>,
    report: &mut IngestReport,
    permits: &Permits,
    bytes_read: &AtomicU64,
    events: &dyn Events,
) -> Result<(), IngestError> {
    let mut pending: HashMap<usize, Pending> = HashMap::new();
    let mut next_write = 0;
    let mut source_index: HashMap<String, u64> = HashMap::new();
    let mut noted: std::collections::HashSet<String> = std::collections::HashSet::new();
    let mut done = false;
    while !done || pending.contains_key(&next_write) {
        let msg = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(msg) => msg,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                events.set_done(bytes_read.load(Ordering::Relaxed));
                continue;
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match msg {
            Msg::Frame {
                seq,
                camera,
                tick,
                result,
                label,
            } => {
                permits.release();
                pending
                    .entry(seq)
                    .or_default()
                    .frames
                    .insert((camera, tick), (result, label));
            }
            Msg::End {
                seq,
                spawned,
                source,
                display,
                outcome,
            } => {
                pending.entry(seq).or_default().end = Some((spawned, source, display, outcome));
            }
            Msg::Problem(problem) => record_problem(report, events, problem),
            Msg::Note(line) => events.line(&line),
            Msg::NoteOnce(key, line) => {
                if noted.insert(key) {
                    events.line(&line);
                }
            }
            Msg::Mapping { mapping, path } => {
                if let Some(used) = report.mappings.iter_mut().find(|m| m.mapping == mapping) {
                    used.sources += 1;
                } else {
                    events.line(&format!("{}: {mapping}", path.display()));
                    report.mappings.push(MappingUse {
                        mapping,
                        first: path,
                        sources: 1,
                    });
                }
            }
            Msg::AlreadyIngested(path) => {
                report.sources_already_ingested += 1;
                events.line(&format!(
                    "{}: already in the dataset (same content hash), skipped",
                    path.display()
                ));
            }
            Msg::SourceRead => {
                report.sources_read += 1;
                events.set_done(bytes_read.load(Ordering::Relaxed));
            }
            Msg::Done => done = true,
        }
        // Write every episode that is complete, in order.
        while let Some(entry) = pending.get(&next_write) {
            let complete = entry
                .end
                .as_ref()
                .is_some_and(|(spawned, ..)| entry.frames.len() == *spawned);
            if !complete {
                break;
            }
            let Some(entry) = pending.remove(&next_write) else {
                break;
            };
            next_write += 1;
            write_one(entry, options, writer, report, &mut source_index, events)?;
        }
    }
    for used in report.mappings.iter().filter(|m| m.sources > 1) {
        events.line(&format!(
            "{} sources were read with the mapping shown for {}",
            used.sources,
            used.first.display()
        ));
    }
    Ok(())
}

fn record_problem(report: &mut IngestReport, events: &dyn Events, problem: Problem) {
    if problem.episode_skipped {
        report.skipped_episodes += 1;
    } else {
        report.skipped_messages += 1;
    }
    events.problem(&problem);
    report.problems.push(problem);
}

#[allow(
    clippy::too_many_lines,
    reason = "resolve frames, check the layout, write: one episode's path"
)]
fn write_one(
    entry: Pending,
    options: &IngestOptions,
    writer: &mut Option<DatasetWriter>,
    report: &mut IngestReport,
    source_index: &mut HashMap<String, u64>,
    events: &dyn Events,
) -> Result<(), IngestError> {
    let Some((_, source, display, outcome)) = entry.end else {
        return Ok(());
    };
    let mut plan = match *outcome {
        Ok(plan) => plan,
        Err(problem) => {
            record_problem(report, events, problem);
            return Ok(());
        }
    };
    let mut frames = entry.frames;
    let problem = |record: String, reason: Skip, skipped: bool| Problem {
        file: display.clone(),
        record,
        reason,
        episode_skipped: skipped,
    };
    let episode_label = episode_label(&plan.range);
    // Resolve each kept tick of each camera to an image.
    let mut images: Vec<Vec<EncodedImage>> = Vec::with_capacity(plan.cameras.len());
    let mut message_problems = Vec::new();
    for (camera, shown) in plan.shown.iter().enumerate() {
        let mut out: Vec<EncodedImage> = Vec::with_capacity(plan.frames);
        let mut source_tick = None;
        for (tick, s) in shown.iter().enumerate().take(plan.first_tick + plan.frames) {
            if let Shown::New { .. } = s {
                source_tick = Some(tick);
            }
            if tick < plan.first_tick {
                continue;
            }
            // A frame is shown until the next new one: moved out at its last tick, copied
            // before (an image is 8 kB of bytes and a 6 kB histogram).
            let last_use = tick + 1 == plan.first_tick + plan.frames
                || matches!(shown.get(tick + 1), Some(Shown::New { .. }));
            let resolved = source_tick.and_then(|t| {
                if last_use {
                    frames.remove(&(camera, t))
                } else {
                    frames.get(&(camera, t)).cloned()
                }
            });
            match resolved {
                Some((Ok(image), _)) => out.push(image),
                Some((Err(e), label)) => {
                    if let Some(previous) = out.last().cloned() {
                        if matches!(s, Shown::New { .. }) {
                            message_problems.push(problem(
                                label.clone(),
                                Skip::UndecodableFrame { cause: e.clone() },
                                false,
                            ));
                        }
                        out.push(previous);
                    } else {
                        let p = problem(
                            format!("{episode_label}, {label}"),
                            Skip::UndecodableFirstFrame { cause: e.clone() },
                            true,
                        );
                        record_problem(report, events, p);
                        return Ok(());
                    }
                }
                None => {
                    let p = problem(
                        episode_label.clone(),
                        Skip::FrameMissing {
                            camera: plan.cameras[camera].clone(),
                            tick,
                        },
                        true,
                    );
                    record_problem(report, events, p);
                    return Ok(());
                }
            }
        }
        frames.retain(|(c, _), _| *c != camera);
        images.push(out);
    }
    // Check the episode fits the dataset.
    let size = (options.image.width, options.image.height);
    if writer.is_none() {
        let cameras = plan
            .cameras
            .iter()
            .map(|name| CameraSpec {
                name: name.clone(),
                width_px: size.0,
                height_px: size.1,
            })
            .collect();
        let mut config = DatasetConfig::new(options.fps, cameras);
        config.state_names.clone_from(&plan.state_names);
        config.action_names.clone_from(&plan.action_names);
        let existing = if options.overwrite {
            ExistingOutput::Replace
        } else {
            ExistingOutput::Refuse
        };
        let mut created = DatasetWriter::create(&options.out, config, existing)?;
        created.set_shard(shard_record(options));
        *writer = Some(created);
    }
    let Some(w) = writer.as_mut() else {
        unreachable!("created above")
    };
    let config = w.config();
    // Components are matched by name: a source that names the dataset's components in
    // another order (a driver that publishes its joints in its own order) is reordered.
    if let Some(states) = reorder_by_name(&plan.state_names, &config.state_names, &plan.states) {
        plan.states = states;
        plan.state_names.clone_from(&config.state_names);
    }
    if let Some(actions) = reorder_by_name(&plan.action_names, &config.action_names, &plan.actions)
    {
        plan.actions = actions;
        plan.action_names.clone_from(&config.action_names);
    }
    let cameras: Vec<&str> = config.cameras.iter().map(|c| c.name.as_str()).collect();
    // The run-wide decision made these agree wherever the scan could know them; this
    // catches what it could not (a stream whose first message was not decodable).
    let mismatch = if let Some(missing) = cameras
        .iter()
        .find(|c| !plan.cameras.iter().any(|p| p == *c))
    {
        Some(Skip::MissingCamera {
            camera: (*missing).to_owned(),
            identity: "by name".into(),
            present: plan.cameras.join(", "),
        })
    } else {
        dimension_mismatch("state", &plan.state_names, &config.state_names)
            .or_else(|| dimension_mismatch("action", &plan.action_names, &config.action_names))
    };
    if let Some(reason) = mismatch {
        let p = problem(episode_label, reason, true);
        record_problem(report, events, p);
        return Ok(());
    }
    for p in message_problems {
        record_problem(report, events, p);
    }
    let index = if let Some(i) = source_index.get(&source.content_hash) {
        *i
    } else {
        let i = w.add_source(&source)?;
        source_index.insert(source.content_hash.clone(), i);
        i
    };
    let episode_id = EpisodeRecord::derive_id(&source.content_hash, &plan.range);
    let labeled = plan.instruction.is_some();
    let data = EpisodeData {
        meta: EpisodeMeta {
            episode_id,
            source: index,
            range: plan.range,
            source_kind: plan.source_kind,
            scene_id: plan.scene_id,
            instruction: plan.instruction,
            instruction_variants: plan.instruction_variants,
        },
        states: plan.states,
        actions: plan.actions,
        images,
    };
    w.write_episode(&data)?;
    report.new_episodes += 1;
    report.labeled += u64::from(labeled);
    report.new_frames += plan.frames as u64;
    events.status(&format!(
        "{} episodes, {} frames",
        report.new_episodes, report.new_frames
    ));
    Ok(())
}

/// `values` (rows of `from.len()` components named `from`) with their columns in the order
/// of `to`, when `to` is a reordering of `from` (the same unique names); `None` when the
/// order is already the same or the names are not a reordering.
fn reorder_by_name(from: &[String], to: &[String], values: &[f32]) -> Option<Vec<f32>> {
    if from == to || from.len() != to.len() || from.is_empty() {
        return None;
    }
    let position: HashMap<&str, usize> = from
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    if position.len() != from.len() {
        return None;
    }
    let columns: Vec<usize> = to
        .iter()
        .map(|n| position.get(n.as_str()).copied())
        .collect::<Option<_>>()?;
    Some(
        values
            .chunks_exact(from.len())
            .flat_map(|row| columns.iter().map(move |&c| row[c]))
            .collect(),
    )
}

/// A width mismatch when the sizes differ.
fn dimension_mismatch(what: &'static str, episode: &[String], dataset: &[String]) -> Option<Skip> {
    (episode.len() != dataset.len()).then(|| Skip::WidthMismatch {
        what,
        got: episode.len(),
        got_names: episode.join(", "),
        want: dataset.len(),
        want_names: dataset.join(", "),
    })
}

#[cfg(test)]
mod tests {
    use super::reorder_by_name;

    fn names(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn components_are_matched_by_name_not_by_position() {
        let from = names(&["b", "a", "c"]);
        let to = names(&["a", "b", "c"]);
        let rows = [2.0, 1.0, 3.0, 20.0, 10.0, 30.0];
        assert_eq!(
            reorder_by_name(&from, &to, &rows),
            Some(vec![1.0, 2.0, 3.0, 10.0, 20.0, 30.0])
        );
        // The same order, other names, duplicate names: left to the width check.
        assert_eq!(reorder_by_name(&to, &to, &rows), None);
        assert_eq!(
            reorder_by_name(&from, &names(&["a", "b", "x"]), &rows),
            None
        );
        assert_eq!(
            reorder_by_name(&names(&["a", "a", "b"]), &names(&["a", "b", "a"]), &rows),
            None
        );
    }
}
