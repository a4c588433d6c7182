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
    EpisodeRecord, ExistingOutput, Manifest, Progress, SourceKind, SourceRange, SourceRecord,
    WriteSummary,
};

use crate::align::Shown;
use crate::error::{IngestError, Problem};
use crate::frame::{FrameInput, ImageOptions};
use crate::recipe::Recipe;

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
    /// Every problem, in order.
    pub problems: Vec<Problem>,
    /// True when `--strict` turned problems into writing nothing.
    pub aborted_strict: bool,
}

/// A source unit: one MCAP file or one Bridge trajectory folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unit {
    /// An MCAP file.
    Mcap(PathBuf),
    /// A ROS 2 bag folder in the sqlite3 storage.
    Rosbag2(PathBuf),
    /// A Bridge trajectory folder and the root it was found under.
    Bridge {
        /// The `traj{i}` folder.
        trajectory: PathBuf,
        /// The SOURCE argument it was found under.
        root: PathBuf,
    },
}

impl Unit {
    /// The path of the unit.
    #[must_use]
    pub fn path(&self) -> &Path {
        match self {
            Self::Mcap(p) | Self::Rosbag2(p) => p,
            Self::Bridge { trajectory, .. } => trajectory,
        }
    }
}

/// Finds the units under the SOURCE arguments, in a deterministic (natural) order.
pub fn discover(sources: &[PathBuf]) -> Result<Vec<Unit>, IngestError> {
    let mut units = Vec::new();
    for source in sources {
        let before = units.len();
        if !source.exists() {
            return Err(IngestError::Source {
                path: source.clone(),
                message:
                    "does not exist; pass MCAP files, directories of them, or BridgeData raw roots"
                        .into(),
            });
        }
        if source.is_file() {
            if has_extension(source, "mcap") {
                units.push(Unit::Mcap(source.clone()));
            } else {
                return Err(IngestError::Source {
                    path: source.clone(),
                    message: "is not an .mcap file; pass MCAP files, directories of them, or BridgeData raw roots".into(),
                });
            }
        } else {
            walk(source, source, &mut units)?;
        }
        if units.len() == before {
            return Err(IngestError::Source {
                path: source.clone(),
                message: "holds no .mcap file, no rosbag2 folder (metadata.yaml and .db3 files) and no BridgeData trajectory (a folder with obs_dict.pkl and images0/)".into(),
            });
        }
    }
    Ok(units)
}

fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

fn walk(dir: &Path, root: &Path, units: &mut Vec<Unit>) -> Result<(), IngestError> {
    if crate::rosbag2::is_bag(dir) {
        units.push(Unit::Rosbag2(dir.to_path_buf()));
        return Ok(());
    }
    if crate::bridge::is_trajectory(dir) {
        units.push(Unit::Bridge {
            trajectory: dir.to_path_buf(),
            root: root.to_path_buf(),
        });
        return Ok(());
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|cause| IngestError::Io {
            action: "list",
            path: dir.to_path_buf(),
            cause,
        })?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    entries.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    for entry in entries {
        if entry.is_dir() {
            walk(&entry, root, units)?;
        } else if has_extension(&entry, "mcap") {
            units.push(Unit::Mcap(entry));
        }
    }
    Ok(())
}

/// Compares strings with digit runs as numbers (`traj2` < `traj10`, `im_2` < `im_10`).
#[must_use]
#[allow(clippy::many_single_char_names, reason = "two cursors and their heads")]
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => return std::cmp::Ordering::Equal,
            (None, _) => return std::cmp::Ordering::Less,
            (_, None) => return std::cmp::Ordering::Greater,
            (Some(c), Some(d)) if c.is_ascii_digit() && d.is_ascii_digit() => {
                let nx = x.iter().take_while(|c| c.is_ascii_digit()).count();
                let ny = y.iter().take_while(|c| c.is_ascii_digit()).count();
                let (dx, dy) = (&x[..nx], &y[..ny]);
                let tx = trim_zeros(dx);
                let ty = trim_zeros(dy);
                let order = tx
                    .len()
                    .cmp(&ty.len())
                    .then_with(|| tx.cmp(ty))
                    .then(nx.cmp(&ny));
                if order != std::cmp::Ordering::Equal {
                    return order;
                }
                x = &x[nx..];
                y = &y[ny..];
            }
            (Some(c), Some(d)) => {
                if c != d {
                    return c.cmp(d);
                }
                x = &x[1..];
                y = &y[1..];
            }
        }
    }
}

fn trim_zeros(digits: &[u8]) -> &[u8] {
    let zeros = digits.iter().take_while(|d| **d == b'0').count();
    &digits[zeros.min(digits.len().saturating_sub(1))..]
}

/// An episode as a source reader hands it over.
#[derive(Debug, Clone)]
pub struct EpisodePlan {
    /// Part of the source.
    pub range: SourceRange,
    /// Teleop or scripted.
    pub source_kind: SourceKind,
    /// Scene id.
    pub scene_id: Option<String>,
    /// Instruction, if labeled.
    pub instruction: Option<String>,
    /// Further phrasings.
    pub instruction_variants: Vec<String>,
    /// Camera names.
    pub cameras: Vec<String>,
    /// State component names.
    pub state_names: Vec<String>,
    /// Action component names.
    pub action_names: Vec<String>,
    /// First kept tick.
    pub first_tick: usize,
    /// Kept frames.
    pub frames: usize,
    /// Per camera, what it showed at every tick (kept or not).
    pub shown: Vec<Vec<Shown>>,
    /// `frames x state_dim`.
    pub states: Vec<f32>,
    /// `frames x action_dim`.
    pub actions: Vec<f32>,
}

/// The interface source readers use.
pub struct SourceContext<'a> {
    tx: mpsc::Sender<Msg>,
    pool: &'a rayon::ThreadPool,
    permits: Arc<Permits>,
    image: ImageOptions,
    next_seq: &'a mut usize,
    /// Control rate.
    pub fps: u32,
    /// The recipe (given or inferred later per file).
    pub recipe: Option<&'a Recipe>,
    bytes_read: &'a AtomicU64,
    cancelled: &'a AtomicBool,
    source: SourceRecord,
    display: PathBuf,
}

/// An episode being read.
pub struct EpisodeHandle {
    seq: usize,
    spawned: usize,
}

impl EpisodeHandle {
    /// A stand-in while the real handle is borrowed elsewhere.
    pub(crate) fn placeholder() -> Self {
        Self {
            seq: usize::MAX,
            spawned: 0,
        }
    }
}

impl SourceContext<'_> {
    /// Starts an episode.
    pub fn begin(&mut self) -> EpisodeHandle {
        let seq = *self.next_seq;
        *self.next_seq += 1;
        EpisodeHandle { seq, spawned: 0 }
    }

    /// Queues a selected frame for decoding; blocks while too many frames are in flight.
    pub fn frame(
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

    /// Ends an episode with its plan or the reason it is dropped.
    #[allow(
        clippy::needless_pass_by_value,
        reason = "the handle is used up: an episode ends once"
    )]
    pub fn end(&self, episode: EpisodeHandle, outcome: Result<EpisodePlan, Problem>) {
        let _ = self.tx.send(Msg::End {
            seq: episode.seq,
            spawned: episode.spawned,
            source: self.source.clone(),
            display: self.display.clone(),
            outcome: Box::new(outcome),
        });
    }

    /// Reports a problem that drops no episode of its own (a message, a whole source).
    pub fn problem(&self, problem: Problem) {
        let _ = self.tx.send(Msg::Problem(problem));
    }

    /// An informational line.
    pub fn note(&self, line: String) {
        let _ = self.tx.send(Msg::Note(line));
    }

    /// An informational line printed only for the first source that sends `key` (a mapping
    /// inferred the same way for a thousand files is printed once).
    pub fn note_once(&self, key: String, line: String) {
        let _ = self.tx.send(Msg::NoteOnce(key, line));
    }

    /// Adds to the bytes-read counter.
    pub fn add_bytes(&self, bytes: u64) {
        self.bytes_read.fetch_add(bytes, Ordering::Relaxed);
    }

    /// True when the run is being abandoned.
    #[must_use]
    pub fn cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// The record of the source being read.
    #[must_use]
    pub fn source(&self) -> &SourceRecord {
        &self.source
    }

    /// A problem about `record` of the current source.
    #[must_use]
    pub fn problem_at(
        &self,
        record: &str,
        message: String,
        fix: &str,
        episode_skipped: bool,
    ) -> Problem {
        Problem {
            file: self.display.clone(),
            record: record.to_owned(),
            message,
            fix: fix.to_owned(),
            episode_skipped,
        }
    }
}

enum Msg {
    Frame {
        seq: usize,
        camera: usize,
        tick: usize,
        result: Result<EncodedImage, String>,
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
    AlreadyIngested(PathBuf),
    SourceRead,
    Failed(IngestError),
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

/// Feeds a file's bytes to `hasher` in 1 MiB reads; returns its size.
pub(crate) fn hash_into(
    file: &mut std::fs::File,
    hasher: &mut sha2::Sha256,
) -> std::io::Result<u64> {
    use sha2::Digest;
    use std::io::Read;
    let mut buffer = vec![0; 1 << 20];
    let mut total = 0;
    loop {
        let n = file.read(&mut buffer)?;
        if n == 0 {
            return Ok(total);
        }
        hasher.update(&buffer[..n]);
        total += n as u64;
    }
}

/// `sha256:` hash and size of a unit: an MCAP file's bytes; for a Bridge trajectory, the
/// hashes of its files (relative name and bytes) in name order.
pub fn unit_hash(unit: &Unit) -> Result<(String, u64), IngestError> {
    use sha2::{Digest, Sha256};
    let io = |action: &'static str, path: &Path| {
        let path = path.to_path_buf();
        move |cause| IngestError::Io {
            action,
            path,
            cause,
        }
    };
    let hash_file = |path: &Path, hasher: &mut Sha256| -> Result<u64, IngestError> {
        let mut file = std::fs::File::open(path).map_err(io("open", path))?;
        hash_into(&mut file, hasher).map_err(io("read", path))
    };
    let mut hasher = Sha256::new();
    let size = match unit {
        Unit::Mcap(path) => hash_file(path, &mut hasher)?,
        Unit::Rosbag2(path) => {
            let scan = crate::rosbag2::scan(path).map_err(|message| IngestError::Source {
                path: path.clone(),
                message,
            })?;
            return Ok((scan.content_hash, scan.size));
        }
        Unit::Bridge { trajectory, .. } => {
            let mut files = Vec::new();
            collect_files(trajectory, trajectory, &mut files)?;
            files.sort();
            let mut total = 0;
            for relative in files {
                let mut inner = Sha256::new();
                total += hash_file(&trajectory.join(&relative), &mut inner)?;
                hasher.update(relative.as_bytes());
                hasher.update([0]);
                hasher.update(inner.finalize());
            }
            total
        }
    };
    let digest = hasher.finalize();
    Ok((grifdata_format::manifest::hash_string(&digest), size))
}

fn collect_files(base: &Path, dir: &Path, out: &mut Vec<String>) -> Result<(), IngestError> {
    let entries = std::fs::read_dir(dir).map_err(|cause| IngestError::Io {
        action: "list",
        path: dir.to_path_buf(),
        cause,
    })?;
    for entry in entries.filter_map(Result::ok) {
        let path = entry.path();
        if path.is_dir() {
            collect_files(base, &path, out)?;
        } else if let Ok(relative) = path.strip_prefix(base) {
            out.push(relative.to_string_lossy().replace('\\', "/"));
        }
    }
    Ok(())
}

/// Runs an ingest.
pub fn ingest(options: &IngestOptions, events: &dyn Events) -> Result<IngestReport, IngestError> {
    if options.fps == 0 {
        return Err(grifdata_format::BadOption::new(
            "fps",
            0,
            "the control rate must be at least 1",
        )
        .into());
    }
    let units = discover(&options.sources)?;
    let total_bytes: u64 = units.iter().map(|u| dir_or_file_size(u.path())).sum();
    events.stage(&format!("reading {} sources", units.len()), total_bytes);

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
    let mut writer = if existing.is_some() {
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

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs.max(1))
        .thread_name(|i| format!("grifdata-frame-{i}"))
        .build()
        .map_err(|e| IngestError::Usage(format!("cannot start worker threads: {e}")))?;
    let permits = Arc::new(Permits::new(options.jobs.max(1) * 6));
    let bytes_read = AtomicU64::new(0);
    let cancelled = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<Msg>();
    let mut report = IngestReport::default();

    std::thread::scope(|scope| -> Result<(), IngestError> {
        let reader_tx = tx.clone();
        let (pool, permits, bytes_read, cancelled, units, known) =
            (&pool, &permits, &bytes_read, &cancelled, &units, &known);
        scope.spawn(move || {
            read_all(
                units, known, options, pool, permits, bytes_read, cancelled, &reader_tx,
            );
            let _ = reader_tx.send(Msg::Done);
        });
        drop(tx);
        let result = assemble(
            &rx,
            options,
            &mut writer,
            &mut report,
            permits,
            bytes_read,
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
    })?;

    let skipped = report.skipped_episodes + report.skipped_messages;
    if options.strict && skipped > 0 {
        report.aborted_strict = true;
        return Ok(report);
    }
    if let Some(writer) = writer
        && (report.new_episodes > 0 || options.overwrite)
    {
        report.written = Some(writer.finish()?);
    }
    Ok(report)
}

fn dir_or_file_size(path: &Path) -> u64 {
    if path.is_file() {
        return path.metadata().map_or(0, |m| m.len());
    }
    std::fs::read_dir(path).map_or(0, |entries| {
        entries
            .filter_map(Result::ok)
            .map(|e| dir_or_file_size(&e.path()))
            .sum()
    })
}

#[allow(
    clippy::too_many_arguments,
    reason = "the reader thread's whole shared state"
)]
fn read_all(
    units: &[Unit],
    known: &HashSet<String>,
    options: &IngestOptions,
    pool: &rayon::ThreadPool,
    permits: &Arc<Permits>,
    bytes_read: &AtomicU64,
    cancelled: &AtomicBool,
    tx: &mpsc::Sender<Msg>,
) {
    let mut next_seq = 0;
    let mut seen = HashSet::new();
    for unit in units {
        if cancelled.load(Ordering::Relaxed) {
            return;
        }
        // Logs are hashed in the same read that finds their topics.
        let mut scanned = None;
        let scan_log = match unit {
            Unit::Mcap(path) => Some((path, crate::mcap_source::scan(path), "MCAP log")),
            Unit::Rosbag2(path) => Some((path, crate::rosbag2::scan(path), "rosbag2 folder")),
            Unit::Bridge { .. } => None,
        };
        let hashed = match scan_log {
            Some((path, result, kind)) => match result {
                Ok(scan) => {
                    let h = (scan.content_hash.clone(), scan.size);
                    scanned = Some(scan);
                    Ok(h)
                }
                Err(message) => {
                    let _ = tx.send(Msg::Problem(Problem {
                        file: path.clone(),
                        record: "file".into(),
                        message,
                        fix: format!("check that it is a readable {kind}; it is skipped"),
                        episode_skipped: true,
                    }));
                    continue;
                }
            },
            None => unit_hash(unit),
        };
        let (hash, size) = match hashed {
            Ok(h) => h,
            Err(e) => {
                let _ = tx.send(Msg::Failed(e));
                return;
            }
        };
        if known.contains(&hash) || !seen.insert(hash.clone()) {
            bytes_read.fetch_add(size, Ordering::Relaxed);
            let _ = tx.send(Msg::AlreadyIngested(unit.path().to_path_buf()));
            continue;
        }
        let (format, display) = match unit {
            Unit::Mcap(p) => (grifdata_format::SourceFormat::Mcap, p.clone()),
            Unit::Rosbag2(p) => (grifdata_format::SourceFormat::Rosbag2Sqlite, p.clone()),
            Unit::Bridge { trajectory, .. } => {
                (grifdata_format::SourceFormat::BridgeRaw, trajectory.clone())
            }
        };
        let before = bytes_read.load(Ordering::Relaxed);
        let mut ctx = SourceContext {
            tx: tx.clone(),
            pool,
            permits: permits.clone(),
            image: options.image,
            next_seq: &mut next_seq,
            fps: options.fps,
            recipe: options.recipe.as_ref(),
            bytes_read,
            cancelled,
            source: SourceRecord {
                path: display.to_string_lossy().into_owned(),
                content_hash: hash,
                size_bytes: size,
                format,
            },
            display,
        };
        match unit {
            Unit::Mcap(path) => {
                if let Some(scan) = scanned {
                    crate::mcap_source::read(path, scan, &mut ctx);
                }
            }
            Unit::Rosbag2(path) => {
                if let Some(scan) = scanned {
                    crate::rosbag2::read(path, scan, &mut ctx);
                }
            }
            Unit::Bridge { trajectory, root } => crate::bridge::read(trajectory, root, &mut ctx),
        }
        // Keep the progress exact whatever the reader counted.
        bytes_read.store(before + size, Ordering::Relaxed);
        let _ = tx.send(Msg::SourceRead);
    }
}

/// A decoded frame and its label, by (camera, tick).
type FrameResults = HashMap<(usize, usize), (Result<EncodedImage, String>, String)>;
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
            Msg::Failed(error) => return Err(error),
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
    let plan = match *outcome {
        Ok(plan) => plan,
        Err(problem) => {
            record_problem(report, events, problem);
            return Ok(());
        }
    };
    let mut frames = entry.frames;
    let problem = |record: String, message: String, fix: &str, skipped: bool| Problem {
        file: display.clone(),
        record,
        message,
        fix: fix.to_owned(),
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
            let resolved = source_tick.and_then(|t| frames.get(&(camera, t)));
            match resolved {
                Some((Ok(image), _)) => out.push(image.clone()),
                Some((Err(e), label)) => {
                    if let Some(previous) = out.last().cloned() {
                        if matches!(s, Shown::New { .. }) {
                            message_problems.push(problem(
                                label.clone(),
                                format!("undecodable image: {e}"),
                                "the tick reuses the previous frame",
                                false,
                            ));
                        }
                        out.push(previous);
                    } else {
                        let p = problem(
                            format!("{episode_label}, {label}"),
                            format!("undecodable image and no earlier frame to fall back on: {e}"),
                            "check the camera topic's encoding; the episode is skipped",
                            true,
                        );
                        record_problem(report, events, p);
                        return Ok(());
                    }
                }
                None => {
                    let p = problem(
                        episode_label.clone(),
                        format!(
                            "camera {} has no frame at tick {tick}",
                            plan.cameras[camera]
                        ),
                        "",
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
        *writer = Some(DatasetWriter::create(&options.out, config, existing)?);
    }
    let Some(w) = writer.as_mut() else {
        unreachable!("created above")
    };
    let config = w.config();
    let cameras: Vec<&str> = config.cameras.iter().map(|c| c.name.as_str()).collect();
    let mismatch = if cameras == plan.cameras.iter().map(String::as_str).collect::<Vec<_>>() {
        dimension_mismatch("state", &plan.state_names, &config.state_names)
            .or_else(|| dimension_mismatch("action", &plan.action_names, &config.action_names))
    } else {
        Some(format!(
            "cameras {:?} but the dataset has {:?}",
            plan.cameras, cameras
        ))
    };
    if let Some(mismatch) = mismatch {
        let p = problem(
            episode_label,
            format!("has {mismatch}"),
            "map the same cameras and state/action topics for every source (a recipe), or ingest it into another dataset",
            true,
        );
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

/// "a 6-D state [...] but the dataset's state is 7-D [...]" when the sizes differ.
fn dimension_mismatch(what: &str, episode: &[String], dataset: &[String]) -> Option<String> {
    (episode.len() != dataset.len()).then(|| {
        format!(
            "a {}-D {what} {episode:?} but the dataset's {what} is {}-D {dataset:?}",
            episode.len(),
            dataset.len()
        )
    })
}

/// A short name of an episode's range for messages.
#[must_use]
pub fn episode_label(range: &SourceRange) -> String {
    match range {
        SourceRange::Whole => "episode (whole file)".to_owned(),
        SourceRange::Time {
            start_nanos,
            end_nanos,
        } => format!("episode log time {start_nanos}..{end_nanos} ns"),
        SourceRange::Bytes { start, end } => format!("episode bytes {start}..{end}"),
        SourceRange::Folder { path } => format!("trajectory {path}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_compares_numbers() {
        let mut names = vec!["im_10.jpg", "im_2.jpg", "im_1.jpg", "traj10", "traj9"];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            ["im_1.jpg", "im_2.jpg", "im_10.jpg", "traj9", "traj10"]
        );
    }
}
