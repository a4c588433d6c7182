//! Source formats behind one interface. Each format implements [`Format`]: it recognises its
//! paths (probe), identifies a source by its content (scan: content hash and size, plus what
//! the run-wide layout decision needs: cameras, state and action widths, and the mapping it
//! will use), and reads episodes into a [`Sink`]. The pipeline (`run`) consumes only this
//! interface and never names a format.
//!
//! Adding a format is one new file implementing [`Format`] plus one line in [`FORMATS`].
//!
//! - [`mcap`]: ROS 2 MCAP files (the log reader shared with rosbag2 and ROS 1 bags, its
//!   mapping, episode cutting and conversion, is in `log`).
//! - [`rosbag2`]: ROS 2 bag folders, in the `sqlite3` or the `mcap` storage.
//! - [`rosbag1`]: ROS 1 bags (`.bag`, rosbag format 2.0).
//! - [`bridge`]: BridgeData V2 raw trajectory folders.
//! - [`rlds`]: RLDS datasets (TFDS folders of `TFRecord` shards), one shard a source.
//! - [`hdf5`]: HDF5 episode files (ALOHA/ACT, robomimic and `MimicGen`, LIBERO).
//! - [`lang`]: `lang.txt` / sidecar instruction files.

use std::any::Any;
use std::path::{Path, PathBuf};

use grifdata_format::{SourceFormat, SourceKind, SourceRange};

use crate::align::Shown;
use crate::error::{IngestError, Problem};
use crate::frame::FrameInput;
use crate::recipe::{McapRecipe, Recipe};
pub use crate::skip::RecordingKind;
use crate::skip::Skip;

pub mod bridge;
pub mod hdf5;
mod hdf5_chunks;
pub mod lang;
pub(crate) mod log;
pub mod mcap;
pub(crate) mod numeric;
pub mod rlds;
pub mod rosbag1;
pub mod rosbag2;

/// Every format, in probing order: folder formats first (a rosbag2 folder, then a Bridge
/// trajectory), then file formats.
pub static FORMATS: &[&dyn Format] = &[
    &rosbag2::SQLITE3,
    &rosbag2::MCAP,
    &bridge::Bridge,
    &mcap::Mcap,
    &rosbag1::Rosbag1,
    &rlds::Rlds,
    &hdf5::Hdf5,
];

/// One source format.
pub trait Format: Sync {
    /// What a user calls a source of this format ("MCAP log").
    fn name(&self) -> &'static str;
    /// The manifest's name of the format.
    fn record_format(&self) -> SourceFormat;
    /// Whether `path` (a file or a folder) is one source of this format.
    fn probe(&self, path: &Path) -> bool;
    /// Whether a run with `recipe` reads `path` as a source of this format: [`Format::probe`]
    /// for most formats; a format whose options choose among its files (an RLDS dataset's
    /// split) narrows it here.
    fn probe_for(&self, path: &Path, _recipe: Option<&Recipe>) -> bool {
        self.probe(path)
    }
    /// Content hash (by `hash`: the run's algorithm), size, layout and mapping of a source,
    /// in one read where possible.
    ///
    /// # Errors
    /// When the source cannot be read as this format; it is skipped by the caller.
    fn scan(
        &self,
        unit: &Unit,
        recipe: Option<&Recipe>,
        fps: u32,
        hash: grifdata_format::SourceHash,
    ) -> Result<Scanned, Skip>;
    /// Reads the source's episodes into `sink`, keeping the cameras of `cameras` (indices
    /// into the scan's `layout.cameras`, in the dataset's column order).
    fn read(&self, unit: &Unit, scanned: Scanned, cameras: &[usize], sink: &mut dyn Sink);
    /// For a log whose scan cannot map it: the mapping inferred as far as its topics allow
    /// and what is missing, in words, with the partial mapping (`--print-config` shows it).
    /// `None` for formats with no topics to map, or a source that cannot be read at all.
    fn partial_mapping(
        &self,
        _unit: &Unit,
        _recipe: Option<&Recipe>,
        _fps: u32,
    ) -> Option<(String, McapRecipe)> {
        None
    }
}

/// One source: a file or a folder of one format, and the SOURCE argument it was found under.
#[derive(Clone)]
pub struct Unit {
    /// Its format.
    pub format: &'static dyn Format,
    /// The file or folder.
    pub path: PathBuf,
    /// The SOURCE argument it was found under.
    pub root: PathBuf,
}

impl std::fmt::Debug for Unit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}", self.format.name(), self.path.display())
    }
}

impl Unit {
    /// The path of the unit.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The format's name.
    #[must_use]
    pub fn kind(&self) -> &'static str {
        self.format.name()
    }
}

/// What a source's scan tells the run before anything is read.
pub struct Scanned {
    /// Content hash, by the run's algorithm: `blake3:<hex>`, or `sha256:<hex>` for a
    /// dataset begun before BLAKE3 (see [`grifdata_format::SourceHash`]).
    pub content_hash: String,
    /// Bytes.
    pub size: u64,
    /// Cameras, state and action as this source would give them.
    pub layout: Layout,
    /// Where its cameras, state, actions and instruction come from, in words.
    pub mapping: String,
    /// The topic mapping a log is read with (given or inferred); `None` for folders.
    pub recipe: Option<McapRecipe>,
    /// What the format keeps from the scan for its read.
    pub(crate) detail: Box<dyn Any + Send>,
}

/// A source's cameras and widths.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// Each camera's identity (its topic, or its folder), in the source's own order.
    pub cameras: Vec<String>,
    /// State component names, when the scan can know them.
    pub state_names: Option<Vec<String>>,
    /// Action component names, when the scan can know them.
    pub action_names: Option<Vec<String>>,
}

/// Where readers put episodes: implemented by the pipeline.
pub trait Sink {
    /// Control rate.
    fn fps(&self) -> u32;
    /// The run's recipe, if one was given.
    fn recipe(&self) -> Option<&Recipe>;
    /// Starts an episode.
    fn begin(&mut self) -> EpisodeHandle;
    /// Queues a selected frame for decoding; may block while too many frames are in flight.
    fn frame(
        &self,
        episode: &mut EpisodeHandle,
        camera: usize,
        tick: usize,
        input: FrameInput,
        label: String,
    );
    /// Ends an episode with its plan or the reason it is dropped.
    fn end(&self, episode: EpisodeHandle, outcome: Result<EpisodePlan, Problem>);
    /// A problem that drops no episode of its own (a message, a whole source).
    fn problem(&self, problem: Problem);
    /// An informational line.
    fn note(&self, line: String);
    /// A line printed only for the first source that sends `key`.
    fn note_once(&self, key: String, line: String);
    /// Adds to the bytes-read counter.
    fn add_bytes(&self, bytes: u64);
    /// True when the run is being abandoned.
    fn cancelled(&self) -> bool;
    /// The frame workers, for a reader with work that parallelises (inflating chunks).
    fn workers(&self) -> &rayon::ThreadPool;
    /// The source being read, as messages name it.
    fn display(&self) -> &Path;
    /// A problem about `record` of the current source.
    fn problem_at(&self, record: &str, reason: Skip, episode_skipped: bool) -> Problem {
        Problem {
            file: self.display().to_path_buf(),
            record: record.to_owned(),
            reason,
            episode_skipped,
        }
    }
}

/// An episode being read.
pub struct EpisodeHandle {
    pub(crate) seq: usize,
    pub(crate) spawned: usize,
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

/// The dataset's name of its `i`-th camera.
#[must_use]
pub fn camera_name(i: usize) -> String {
    format!("image_{i}")
}

/// What [`discover`] finds under the SOURCE arguments.
#[derive(Debug, Default)]
pub struct Discovery {
    /// The sources, in a deterministic (natural) order.
    pub units: Vec<Unit>,
    /// Files under a SOURCE folder that no format reads and that are no known sidecar, in
    /// natural order.
    pub not_read: Vec<PathBuf>,
}

impl Discovery {
    /// The files not read that hold recordings in a form grifdata cannot read where they
    /// lie (a `.db3` without its `metadata.yaml`, a compressed bag file): each one is a
    /// skip with its fix.
    #[must_use]
    pub fn unreadable_recordings(&self) -> Vec<(PathBuf, Skip)> {
        self.not_read
            .iter()
            .filter_map(|p| not_a_source(p).map(|skip| (p.clone(), skip)))
            .collect()
    }

    /// One line for the other files not read, grouped by kind ("3 files not read: 2 .txt,
    /// 1 .json (the first: PATH)"), or `None` when there are none.
    #[must_use]
    pub fn not_read_line(&self) -> Option<String> {
        let others: Vec<&PathBuf> = self
            .not_read
            .iter()
            .filter(|p| not_a_source(p).is_none())
            .collect();
        let first = others.first()?;
        let mut kinds: std::collections::BTreeMap<String, usize> =
            std::collections::BTreeMap::new();
        for path in &others {
            let kind = match path.extension().map(|e| e.to_string_lossy().to_lowercase()) {
                // A shard of a TFDS folder that the run does not read: another split's.
                Some(e) if e.starts_with("tfrecord") && rlds::in_tfds_folder(path) => {
                    "shard of an RLDS split not read (rlds.split picks the split)".to_owned()
                }
                Some(e) => format!(".{e}"),
                None => "without extension".to_owned(),
            };
            *kinds.entry(kind).or_default() += 1;
        }
        let mut kinds: Vec<(String, usize)> = kinds.into_iter().collect();
        kinds.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        let listing: Vec<String> = kinds.iter().map(|(k, n)| format!("{n} {k}")).collect();
        Some(format!(
            "{} not read (no source format): {} (the first: {})",
            crate::plural(others.len() as u64, "file"),
            listing.join(", "),
            first.display()
        ))
    }
}

/// Files that sit beside the sources as their parts or descriptions: read with them, or
/// not meant to be.
const SIDECARS: &[&str] = &[
    "metadata.yaml",
    "lang.txt",
    // A BridgeData collection's description of its robot and session.
    "collection_metadata.json",
    // A TFDS (RLDS) dataset folder's description, read with each of its shards.
    "dataset_info.json",
    "features.json",
    "config.json",
    "readme.md",
    "readme.txt",
    "readme",
    "license",
];

fn is_sidecar(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    SIDECARS.contains(&name.as_str()) || name.ends_with(".lang.txt")
}

/// The skip for a file that holds a recording grifdata cannot read where it lies.
fn not_a_source(path: &Path) -> Option<Skip> {
    let ext = path.extension()?.to_string_lossy().to_lowercase();
    let inner = Path::new(path.file_stem()?)
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase());
    let kind = match ext.as_str() {
        "db3" => RecordingKind::Db3,
        "zstd" if matches!(inner.as_deref(), Some("db3" | "mcap")) => {
            RecordingKind::CompressedBagFile
        }
        // TFDS shards: `name-train.tfrecord-00000-of-00004`. A shard in a TFDS folder that
        // the run does not read is of another split: listed with the files not read.
        e if e.starts_with("tfrecord") && !rlds::in_tfds_folder(path) => RecordingKind::TfRecord,
        _ => return None,
    };
    Some(Skip::NotASource { kind })
}

/// Finds the sources under the SOURCE arguments, in a deterministic (natural) order, and
/// the files under them that no format reads.
///
/// # Errors
/// A SOURCE that does not exist, a file of no format, or a folder that holds no source of
/// any format.
pub fn discover(sources: &[PathBuf]) -> Result<Discovery, IngestError> {
    discover_for(sources, None)
}

/// [`discover`] for a run with `recipe`, whose options can choose among a format's files
/// (an RLDS dataset's split).
///
/// # Errors
/// As [`discover`].
pub fn discover_for(
    sources: &[PathBuf],
    recipe: Option<&Recipe>,
) -> Result<Discovery, IngestError> {
    let mut found = Discovery::default();
    for source in sources {
        let before = found.units.len();
        if !source.exists() {
            return Err(IngestError::Source {
                path: source.clone(),
                message: format!("does not exist; pass {ACCEPTED}"),
            });
        }
        if source.is_file() {
            let Some(format) = FORMATS.iter().find(|f| f.probe(source)) else {
                let message = match not_a_source(source) {
                    Some(Skip::NotASource { kind }) => {
                        format!("is {}; {}", kind.describe(), kind.fix())
                    }
                    _ => format!("is no source grifdata reads; pass {ACCEPTED}"),
                };
                return Err(IngestError::Source {
                    path: source.clone(),
                    message,
                });
            };
            found.units.push(Unit {
                format: *format,
                path: source.clone(),
                root: source.clone(),
            });
        } else {
            walk(source, source, recipe, &mut found)?;
        }
        if found.units.len() == before {
            return Err(IngestError::Source {
                path: source.clone(),
                message: format!(
                    "holds no source grifdata reads ({}); pass {ACCEPTED}",
                    match found.not_read.len() {
                        0 => "it holds no file".to_owned(),
                        n => format!("{} of no source format", crate::plural(n as u64, "file")),
                    }
                ),
            });
        }
    }
    Ok(found)
}

/// The sources a user can pass, in words.
const ACCEPTED: &str = "MCAP files (.mcap), ROS 1 bags (.bag), rosbag2 bag folders (metadata.yaml with .db3 or .mcap files), BridgeData raw trajectories (a folder with obs_dict.pkl and images0/), HDF5 episode files (.hdf5, .h5: ALOHA, robomimic, MimicGen, LIBERO), RLDS datasets (a TFDS folder with dataset_info.json, features.json and .tfrecord shards), or folders that hold them";

fn walk(
    dir: &Path,
    root: &Path,
    recipe: Option<&Recipe>,
    found: &mut Discovery,
) -> Result<(), IngestError> {
    if let Some(format) = FORMATS.iter().find(|f| f.probe(dir)) {
        found.units.push(Unit {
            format: *format,
            path: dir.to_path_buf(),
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
            walk(&entry, root, recipe, found)?;
        } else if let Some(format) = FORMATS.iter().find(|f| f.probe_for(&entry, recipe)) {
            found.units.push(Unit {
                format: *format,
                path: entry,
                root: root.to_path_buf(),
            });
        } else if !is_sidecar(&entry) {
            found.not_read.push(entry);
        }
    }
    Ok(())
}

pub(crate) fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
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

/// Feeds a file's bytes to `hasher` in 1 MiB reads; returns its size.
pub(crate) fn hash_into(
    file: &mut std::fs::File,
    hasher: &mut grifdata_format::SourceHasher,
) -> std::io::Result<u64> {
    feed_rest(file, &mut |bytes| hasher.update(bytes))
}

/// Feeds the rest of `file`, from where it stands, to `on_bytes` in 1 MiB reads; returns
/// how many bytes that was. The buffer is one a thread, kept: a fresh 1 MiB a file is a
/// megabyte of page faults and zeroing each time (a Bridge trajectory hashes every image
/// file).
pub(crate) fn feed_rest(
    file: &mut std::fs::File,
    on_bytes: &mut dyn FnMut(&[u8]),
) -> std::io::Result<u64> {
    use std::io::Read;
    thread_local! {
        static BUFFER: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    BUFFER.with_borrow_mut(|buffer| {
        buffer.resize(1 << 20, 0);
        let mut total = 0;
        loop {
            let n = match file.read(buffer) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e),
            };
            if n == 0 {
                return Ok(total);
            }
            on_bytes(&buffer[..n]);
            total += n as u64;
        }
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
        SourceRange::Record {
            index, start, end, ..
        } => format!("episode record {index} (bytes {start}..{end})"),
        SourceRange::Folder { path } => format!("trajectory {path}"),
        SourceRange::Group { path } => format!("demo {path}"),
    }
}

/// Size in bytes of a file, or of everything under a folder.
#[must_use]
pub fn size_of(path: &Path) -> u64 {
    if path.is_file() {
        return path.metadata().map_or(0, |m| m.len());
    }
    std::fs::read_dir(path).map_or(0, |entries| {
        entries
            .filter_map(Result::ok)
            .map(|e| size_of(&e.path()))
            .sum()
    })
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
