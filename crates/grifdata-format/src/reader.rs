//! Opening a dataset: completeness checks, `info.json`, tasks, the episode table, the manifest,
//! and streaming access to the frames.

use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use arrow_array::{Array, Int64Array, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};

use crate::error::{FormatError, IoContext, Result};
use crate::info::Info;
use crate::layout;
use crate::manifest::Manifest;
use crate::schema;

/// One row of the LeRobot episode table (stats columns left out).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeRow {
    /// Episode number.
    pub episode_index: u64,
    /// Distinct tasks of its frames.
    pub tasks: Vec<String>,
    /// Number of frames.
    pub length: u64,
    /// Chunk of the data file holding its frames.
    pub data_chunk_index: u64,
    /// File of the data file holding its frames.
    pub data_file_index: u64,
    /// Global index of its first frame.
    pub dataset_from_index: u64,
    /// One past the global index of its last frame.
    pub dataset_to_index: u64,
}

/// Refuses paths that are missing, not datasets, or not completely written.
pub fn check_complete(root: &Path) -> Result<()> {
    if root.join(layout::INCOMPLETE_MARKER).exists() {
        return Err(FormatError::Incomplete {
            path: root.to_path_buf(),
        });
    }
    if !root.exists() {
        let staging = layout::temporary_sibling(root, "tmp");
        if staging.exists() {
            return Err(FormatError::Incomplete { path: staging });
        }
        return Err(FormatError::Missing {
            path: root.to_path_buf(),
        });
    }
    if !root.join(layout::INFO_PATH).is_file() {
        return Err(FormatError::NotADataset {
            path: root.to_path_buf(),
        });
    }
    Ok(())
}

/// Opens a Parquet file for batch reading.
pub fn parquet_reader(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).io_context("open", path)?;
    ParquetRecordBatchReaderBuilder::try_new(file).map_err(|cause| FormatError::Parquet {
        path: path.to_path_buf(),
        cause,
    })
}

/// Reads a whole (small) Parquet file into batches.
pub fn read_parquet(path: &Path) -> Result<Vec<RecordBatch>> {
    let reader = parquet_reader(path)?
        .build()
        .map_err(|cause| FormatError::Parquet {
            path: path.to_path_buf(),
            cause,
        })?;
    reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|cause| FormatError::Arrow {
            path: path.to_path_buf(),
            cause,
        })
}

fn invalid(path: &Path, message: impl Into<String>) -> FormatError {
    FormatError::Invalid {
        message: message.into(),
        path: path.to_path_buf(),
    }
}

/// The int64 column `name` of `batch`, or an error naming the file.
pub fn int64_column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a Int64Array> {
    let column = batch
        .column_by_name(name)
        .ok_or_else(|| invalid(path, format!("column {name:?} is missing")))?;
    column.as_primitive_opt::<Int64Type>().ok_or_else(|| {
        invalid(
            path,
            format!("column {name:?} is {} instead of int64", column.data_type()),
        )
    })
}

fn string_values(array: &dyn Array, path: &Path, what: &str) -> Result<Vec<String>> {
    let out: Option<Vec<String>> = match array.data_type() {
        DataType::Utf8 => Some(
            array
                .as_string::<i32>()
                .iter()
                .map(|s| s.unwrap_or_default().to_owned())
                .collect(),
        ),
        DataType::LargeUtf8 => Some(
            array
                .as_string::<i64>()
                .iter()
                .map(|s| s.unwrap_or_default().to_owned())
                .collect(),
        ),
        _ => None,
    };
    out.ok_or_else(|| {
        invalid(
            path,
            format!(
                "{what} are {} instead of strings; rewrite the file with string tasks",
                array.data_type()
            ),
        )
    })
}

/// Reads `meta/tasks.parquet` into task strings ordered by `task_index`.
pub fn read_tasks(root: &Path) -> Result<Vec<String>> {
    let path = root.join(layout::TASKS_PATH);
    if !path.is_file() {
        return Err(invalid(
            &path,
            "meta/tasks.parquet is missing; rewrite the dataset",
        ));
    }
    let builder = parquet_reader(&path)?;
    let index_column = schema::pandas_index_column(builder.schema().metadata()).ok_or_else(|| {
        invalid(
            &path,
            "tasks.parquet has no pandas index metadata, so pandas and lerobot would return task \
             numbers instead of task strings; rewrite it with the task text as the pandas index \
             (grifdata writes it that way)",
        )
    })?;
    let batches = read_parquet(&path)?;
    let mut tasks: Vec<(i64, String)> = Vec::new();
    for batch in &batches {
        let indices = int64_column(batch, "task_index", &path)?;
        let text = batch.column_by_name(&index_column).ok_or_else(|| {
            invalid(
                &path,
                format!("pandas metadata names index column {index_column:?}, which is missing"),
            )
        })?;
        let strings = string_values(text.as_ref(), &path, "tasks")?;
        tasks.extend(indices.values().iter().copied().zip(strings));
    }
    for (row, (index, task)) in tasks.iter().enumerate() {
        if *index != row as i64 {
            return Err(invalid(
                &path,
                format!(
                    "row {row} (task {task:?}) has task_index {index}; rows must be in task_index order 0..n because lerobot looks tasks up by position"
                ),
            ));
        }
    }
    Ok(tasks.into_iter().map(|(_, t)| t).collect())
}

/// Files matching `<dir>/chunk-NNN/file-NNN.parquet`, in (chunk, file) order.
pub fn list_chunked_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let mut chunks: Vec<PathBuf> = std::fs::read_dir(dir)
        .io_context("list", dir)?
        .filter_map(std::result::Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("chunk-"))
        })
        .collect();
    chunks.sort();
    for chunk in chunks {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&chunk)
            .io_context("list", &chunk)?
            .filter_map(std::result::Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .collect();
        files.sort();
        out.extend(files);
    }
    Ok(out)
}

/// Reads the rows of one episode-table file.
pub fn read_episode_file(path: &Path) -> Result<Vec<EpisodeRow>> {
    let mut rows = Vec::new();
    for batch in read_parquet(path)? {
        let column = |name| int64_column(&batch, name, path);
        let (episode, length, chunk, file, from, to) = (
            column("episode_index")?,
            column("length")?,
            column("data/chunk_index")?,
            column("data/file_index")?,
            column("dataset_from_index")?,
            column("dataset_to_index")?,
        );
        let tasks = batch
            .column_by_name("tasks")
            .ok_or_else(|| invalid(path, "column \"tasks\" is missing"))?;
        let tasks = tasks.as_list_opt::<i32>().ok_or_else(|| {
            invalid(
                path,
                format!(
                    "column \"tasks\" is {} instead of list<string>",
                    tasks.data_type()
                ),
            )
        })?;
        for row in 0..batch.num_rows() {
            let to_u64 = |a: &Int64Array| a.value(row).max(0) as u64;
            rows.push(EpisodeRow {
                episode_index: to_u64(episode),
                tasks: string_values(tasks.value(row).as_ref(), path, "episode tasks")?,
                length: to_u64(length),
                data_chunk_index: to_u64(chunk),
                data_file_index: to_u64(file),
                dataset_from_index: to_u64(from),
                dataset_to_index: to_u64(to),
            });
        }
    }
    Ok(rows)
}

/// Reads every episode-table file, rows in file order.
pub fn read_episodes(root: &Path) -> Result<Vec<EpisodeRow>> {
    let mut rows = Vec::new();
    for path in list_chunked_files(&root.join("meta/episodes"))? {
        rows.extend(read_episode_file(&path)?);
    }
    Ok(rows)
}

/// An opened dataset: its metadata in memory, its frames on disk.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Dataset root.
    pub root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// Task strings by `task_index`.
    pub tasks: Vec<String>,
    /// The episode table.
    pub episodes: Vec<EpisodeRow>,
    /// grifdata's manifest, absent for datasets written by other tools.
    pub manifest: Option<Manifest>,
}

impl Dataset {
    /// Opens the dataset at `root`, refusing incomplete or malformed metadata.
    pub fn open(root: &Path) -> Result<Self> {
        check_complete(root)?;
        let info = Info::read(root)?;
        if info.codebase_version != layout::CODEBASE_VERSION {
            return Err(invalid(
                &root.join(layout::INFO_PATH),
                format!(
                    "codebase_version is {:?}; grifdata reads {} datasets: convert it with lerobot's converter first",
                    info.codebase_version,
                    layout::CODEBASE_VERSION
                ),
            ));
        }
        let tasks = read_tasks(root)?;
        let episodes = read_episodes(root)?;
        if episodes.len() as u64 != info.total_episodes {
            return Err(invalid(
                &root.join(layout::INFO_PATH),
                format!(
                    "total_episodes is {} but the episode table has {} rows; run `grifdata validate` for details",
                    info.total_episodes,
                    episodes.len()
                ),
            ));
        }
        let manifest = Manifest::read(root)?;
        Ok(Self {
            root: root.to_path_buf(),
            info,
            tasks,
            episodes,
            manifest,
        })
    }

    /// Data files on disk, in (chunk, file) order.
    pub fn data_files(&self) -> Result<Vec<PathBuf>> {
        list_chunked_files(&self.root.join("data"))
    }

    /// A streaming reader over one data file with at most `batch_rows` rows per batch.
    pub fn frames(&self, data_file: &Path, batch_rows: usize) -> Result<ParquetRecordBatchReader> {
        parquet_reader(data_file)?
            .with_batch_size(batch_rows)
            .build()
            .map_err(|cause| FormatError::Parquet {
                path: data_file.to_path_buf(),
                cause,
            })
    }

    /// Row count of every data file, read from the Parquet footers only.
    pub fn data_file_rows(&self) -> Result<Vec<(PathBuf, u64)>> {
        self.data_files()?
            .into_iter()
            .map(|path| {
                let rows = parquet_reader(&path)?.metadata().file_metadata().num_rows();
                Ok((path, rows.max(0) as u64))
            })
            .collect()
    }

    /// Total bytes of all files under the root.
    pub fn size_on_disk_bytes(&self) -> Result<u64> {
        directory_size(&self.root)
    }
}

/// Total bytes of the files under `dir`, recursively.
pub fn directory_size(dir: &Path) -> Result<u64> {
    let mut total = 0;
    for entry in std::fs::read_dir(dir).io_context("list", dir)? {
        let entry = entry.io_context("list", dir)?;
        let meta = entry.metadata().io_context("stat", entry.path())?;
        total += if meta.is_dir() {
            directory_size(&entry.path())?
        } else {
            meta.len()
        };
    }
    Ok(total)
}
