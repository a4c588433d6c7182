//! The streaming dataset writer.
//!
//! Episodes arrive one at a time and go straight to Parquet (one row group per episode);
//! statistics are folded into bounded accumulators; provenance records are appended to part
//! files and assembled into `manifest.json` at the end. Memory therefore depends on the
//! largest episode and the number of distinct tasks, not on the number of episodes.
//!
//! Crash safety: everything is written into a hidden sibling directory
//! (`.<name>.grif-tmp`) that holds an [`INCOMPLETE_MARKER`](crate::layout::INCOMPLETE_MARKER)
//! until [`DatasetWriter::finish`] renames it into place. A lock file next to it keeps a
//! second writer out.
//!
//! Appending ([`DatasetWriter::append`]) stages a new version of an existing dataset: its
//! Parquet files are hard-linked into the staging directory (never modified, so sharing them is
//! safe), new episodes go to new files after them, and the small metadata files are rewritten.
//! The old version stays readable until the rename, so an interrupted append loses nothing.
//!
//! This file holds the writer's state and the types it is handed; its work is split by stage:
//! `config` (the layout every episode shares, and its checks), `staging` (the temporary
//! directory, its lock, the Parquet files open in it, the rename into place), `episode` (an
//! episode's checks, frame rows and episode-table row), `append` (taking over an existing
//! dataset) and `finish` (the tasks, statistics, `info.json` and manifest written at the end).

mod append;
mod config;
mod episode;
mod finish;
mod staging;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_schema::Schema;
use indexmap::IndexMap;

use crate::error::{FormatError, IoContext, Result};
use crate::image::EncodedImage;
use crate::info::Feature;
use crate::manifest::{ShardRecord, SourceRecord};
use crate::stats::FeatureStats;

pub use crate::error::{ConfigError, EpisodeError, LayoutMismatch};
pub use config::{CameraSpec, DatasetConfig, end_effector_axis_names};
pub use episode::EpisodeMeta;

use episode::EpisodeRow;
use staging::OpenParquet;

/// One episode's frames, column by column.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// Provenance.
    pub meta: EpisodeMeta,
    /// `length * state_dim` values, frame-major.
    pub states: Vec<f32>,
    /// `length * action_dim` values, frame-major.
    pub actions: Vec<f32>,
    /// `images[camera][frame]`, cameras in config order.
    pub images: Vec<Vec<EncodedImage>>,
}

/// What to do when the output path exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExistingOutput {
    /// Fail with [`FormatError::Exists`].
    Refuse,
    /// Replace it, atomically, once the new dataset is complete.
    Replace,
}

/// Totals of a finished dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    /// Final location.
    pub path: PathBuf,
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// Distinct tasks, the unlabeled one included.
    pub tasks: u64,
    /// Data files written.
    pub data_files: u64,
}

/// Writes one dataset; see the module docs.
pub struct DatasetWriter {
    target: PathBuf,
    staging: PathBuf,
    lock_path: PathBuf,
    _lock: File,
    existing: ExistingOutput,
    config: DatasetConfig,
    features: IndexMap<String, Feature>,
    data_schema: Arc<Schema>,
    episodes_schema: Arc<Schema>,
    data: Option<OpenParquet>,
    next_data_position: (u64, u64),
    data_files: u64,
    episodes: Option<OpenParquet>,
    next_episodes_position: (u64, u64),
    pending_rows: Vec<EpisodeRow>,
    tasks: IndexMap<String, u64>,
    totals: Vec<FeatureStats>,
    total_frames: u64,
    total_episodes: u64,
    sources_part: BufWriter<File>,
    episodes_part: BufWriter<File>,
    source_count: u64,
    shard: Option<ShardRecord>,
    finished: bool,
}

/// One JSON line per source, in the staging directory until `finish` assembles the manifest.
const SOURCES_PART: &str = "meta/grif/.sources.part";
/// One JSON line per episode record, likewise.
const EPISODES_PART: &str = "meta/grif/.episodes.part";

impl DatasetWriter {
    /// The features this writer produces.
    #[must_use]
    pub fn features(&self) -> &IndexMap<String, Feature> {
        &self.features
    }

    /// The layout this writer produces.
    #[must_use]
    pub fn config(&self) -> &DatasetConfig {
        &self.config
    }

    /// Episodes written so far.
    #[must_use]
    pub fn episodes_written(&self) -> u64 {
        self.total_episodes
    }

    /// Marks the dataset as holding these shards of a sharded ingest (`None`: a whole run).
    pub fn set_shard(&mut self, shard: Option<ShardRecord>) {
        self.shard = shard;
    }

    /// The shards the dataset holds, when it holds part of a sharded ingest.
    #[must_use]
    pub fn shard(&self) -> Option<&ShardRecord> {
        self.shard.as_ref()
    }

    /// Records an input source and returns the index episodes refer to it by.
    ///
    /// # Errors
    /// A failed write ([`FormatError::NoSpace`] when the disk is full).
    pub fn add_source(&mut self, source: &SourceRecord) -> Result<u64> {
        self.add_source_line(source)
            .map_err(|e| e.or_no_space(&self.target, &self.staging))
    }

    fn add_source_line(&mut self, source: &SourceRecord) -> Result<u64> {
        write_json_line(
            &mut self.sources_part,
            source,
            &self.staging.join(SOURCES_PART),
        )?;
        self.source_count += 1;
        Ok(self.source_count - 1)
    }
}

/// Appends `value` as one line of JSON to a part file.
fn write_json_line<T: serde::Serialize>(
    out: &mut BufWriter<File>,
    value: &T,
    path: &Path,
) -> Result<()> {
    serde_json::to_writer(&mut *out, value).map_err(|cause| FormatError::Json {
        path: path.to_path_buf(),
        cause,
    })?;
    out.write_all(b"\n").io_context("write", path)
}
