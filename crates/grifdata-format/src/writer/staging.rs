//! Where a dataset is written until it is complete: the hidden staging directory and its lock
//! ([`DatasetWriter::create`]), the Parquet files open in it ([`OpenParquet`]), the rename
//! into place at the end, and the clean-up of an abandoned write.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use indexmap::IndexMap;
use parquet::arrow::ArrowWriter;
use parquet::file::properties::WriterProperties;

use super::{DatasetConfig, DatasetWriter, EPISODES_PART, ExistingOutput, SOURCES_PART};
use crate::error::{FormatError, IoContext, Result};
use crate::layout;
use crate::schema;
use crate::stats::FeatureStats;

/// A Parquet file being written in the staging directory, and where it sits in the chunked
/// layout.
pub(super) struct OpenParquet {
    pub(super) writer: ArrowWriter<BufWriter<File>>,
    pub(super) path: PathBuf,
    pub(super) chunk_index: u64,
    pub(super) file_index: u64,
}

impl OpenParquet {
    /// Creates `staging/relative` (and its directories).
    pub(super) fn create(
        staging: &Path,
        relative: PathBuf,
        chunk_index: u64,
        file_index: u64,
        schema: Arc<Schema>,
        properties: WriterProperties,
    ) -> Result<Self> {
        let path = staging.join(relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).io_context("create directory", parent)?;
        }
        let file = File::create(&path).io_context("create", &path)?;
        let writer = ArrowWriter::try_new(BufWriter::new(file), schema, Some(properties)).map_err(
            |cause| FormatError::Parquet {
                path: path.clone(),
                cause,
            },
        )?;
        Ok(Self {
            writer,
            path,
            chunk_index,
            file_index,
        })
    }

    /// Writes `batch` as one row group.
    pub(super) fn write_row_group(&mut self, batch: &RecordBatch) -> Result<()> {
        let parquet = |cause| FormatError::Parquet {
            path: self.path.clone(),
            cause,
        };
        self.writer.write(batch).map_err(parquet)?;
        self.writer.flush().map_err(parquet)
    }

    /// Writes the footer and syncs the file to disk.
    pub(super) fn close(self) -> Result<()> {
        let buffered = self
            .writer
            .into_inner()
            .map_err(|cause| FormatError::Parquet {
                path: self.path.clone(),
                cause,
            })?;
        let file = buffered
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)
            .io_context("flush", &self.path)?;
        file.sync_all().io_context("sync", &self.path)
    }
}

impl DatasetWriter {
    /// Starts a dataset at `target` (which appears only when [`finish`](Self::finish) succeeds).
    pub fn create(target: &Path, config: DatasetConfig, existing: ExistingOutput) -> Result<Self> {
        config.check().map_err(|problem| FormatError::BadConfig {
            problem,
            path: target.to_path_buf(),
        })?;
        if existing == ExistingOutput::Refuse && target.exists() {
            return Err(FormatError::Exists {
                path: target.to_path_buf(),
            });
        }
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).io_context("create directory", parent)?;
        }
        let lock_path = layout::temporary_sibling(target, "lock");
        let lock = File::create(&lock_path).io_context("create lock file", &lock_path)?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(FormatError::Locked { path: lock_path });
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).io_context("lock", &lock_path);
            }
        }
        let staging = layout::temporary_sibling(target, "tmp");
        if staging.exists() {
            // Left by a writer that was killed; we hold the lock, so nobody else uses it.
            std::fs::remove_dir_all(&staging).io_context("remove stale directory", &staging)?;
        }
        let grif_dir = staging.join("meta/grif");
        std::fs::create_dir_all(&grif_dir).io_context("create directory", &grif_dir)?;
        let marker = staging.join(layout::INCOMPLETE_MARKER);
        std::fs::write(
            &marker,
            b"written by grifdata; removed when the dataset is complete\n",
        )
        .io_context("write", &marker)?;
        let part = |relative: &str| -> Result<BufWriter<File>> {
            let path = staging.join(relative);
            Ok(BufWriter::new(
                File::create(&path).io_context("create", &path)?,
            ))
        };
        let features = config.features();
        let totals = features.values().map(FeatureStats::for_feature).collect();
        Ok(Self {
            data_schema: Arc::new(schema::data_schema(&features)),
            episodes_schema: Arc::new(schema::episodes_schema(&features)),
            sources_part: part(SOURCES_PART)?,
            episodes_part: part(EPISODES_PART)?,
            target: target.to_path_buf(),
            staging,
            lock_path,
            _lock: lock,
            existing,
            config,
            features,
            data: None,
            next_data_position: (0, 0),
            data_files: 0,
            episodes: None,
            next_episodes_position: (0, 0),
            pending_rows: Vec::new(),
            tasks: IndexMap::new(),
            totals,
            total_frames: 0,
            total_episodes: 0,
            source_count: 0,
            shard: None,
            finished: false,
        })
    }

    /// Marks the staged dataset complete and renames it to the target, moving an existing
    /// target aside first (and removing it after) when replacing was asked for.
    pub(super) fn publish(&mut self) -> Result<()> {
        let marker = self.staging.join(layout::INCOMPLETE_MARKER);
        std::fs::remove_file(&marker).io_context("remove", &marker)?;
        if self.target.exists() {
            if self.existing == ExistingOutput::Refuse {
                return Err(FormatError::Exists {
                    path: self.target.clone(),
                });
            }
            let old = layout::temporary_sibling(&self.target, "old");
            if old.exists() {
                std::fs::remove_dir_all(&old).io_context("remove", &old)?;
            }
            std::fs::rename(&self.target, &old).io_context("move aside", &self.target)?;
            std::fs::rename(&self.staging, &self.target)
                .io_context("rename into place", &self.staging)?;
            std::fs::remove_dir_all(&old).io_context("remove", &old)?;
        } else {
            std::fs::rename(&self.staging, &self.target)
                .io_context("rename into place", &self.staging)?;
        }
        self.finished = true;
        let _ = std::fs::remove_file(&self.lock_path);
        Ok(())
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if !self.finished {
            // An abandoned write (an error upstream) leaves nothing behind; a killed process
            // leaves the staging directory, which the next writer removes.
            let _ = std::fs::remove_dir_all(&self.staging);
            let _ = std::fs::remove_file(&self.lock_path);
        }
    }
}
