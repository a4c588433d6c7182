//! The error type of the format crate. Messages name the bad value and the fix, paths last.

use std::path::PathBuf;

/// Everything that can go wrong while writing or reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// An operating-system call on a file or directory failed.
    #[error("cannot {action}: {cause} ({path})")]
    Io {
        /// What grifdata was doing, e.g. "create directory".
        action: &'static str,
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error (part of the message, so not chained again).
        cause: std::io::Error,
    },
    /// The path does not exist at all.
    #[error("no dataset here: the directory does not exist; check the path ({path})")]
    Missing {
        /// The path given.
        path: PathBuf,
    },
    /// The directory exists but holds no dataset.
    #[error(
        "not a dataset: meta/info.json is missing; point at the dataset root, the folder that holds data/ and meta/ ({path})"
    )]
    NotADataset {
        /// The directory given.
        path: PathBuf,
    },
    /// A writer created the dataset but never finished it.
    #[error(
        "dataset is incomplete: it is still being written, or the process writing it was killed; rerun the command that writes it ({path})"
    )]
    Incomplete {
        /// The incomplete dataset or its temporary directory.
        path: PathBuf,
    },
    /// The output exists and replacing it was not asked for.
    #[error(
        "output exists already and replacing it was not asked for; choose another output path, or replace it ({path})"
    )]
    Exists {
        /// The existing output.
        path: PathBuf,
    },
    /// Another process holds the dataset's write lock.
    #[error(
        "another grifdata process is writing this dataset; wait for it to finish, or remove the lock file if no such process runs ({path})"
    )]
    Locked {
        /// The lock file.
        path: PathBuf,
    },
    /// A Parquet file could not be read or written.
    #[error("{cause}; the file is truncated or not Parquet: rewrite the dataset ({path})")]
    Parquet {
        /// The Parquet file.
        path: PathBuf,
        /// The underlying error (part of the message, so not chained again).
        cause: parquet::errors::ParquetError,
    },
    /// Arrow rejected the data handed to it (a schema or length mismatch).
    #[error("{cause} ({path})")]
    Arrow {
        /// The file being written or read.
        path: PathBuf,
        /// The underlying error (part of the message, so not chained again).
        cause: arrow_schema::ArrowError,
    },
    /// A JSON file could not be parsed.
    #[error("invalid JSON: {cause}; restore the file or rewrite the dataset ({path})")]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// The underlying error (part of the message, so not chained again).
        cause: serde_json::Error,
    },
    /// A file parsed but its content breaks the format.
    #[error("{message} ({path})")]
    Invalid {
        /// What is wrong and what to do.
        message: String,
        /// The offending file.
        path: PathBuf,
    },
    /// An episode handed to the writer is inconsistent.
    #[error("episode {episode_id}: {message}")]
    BadEpisode {
        /// The stable id of the episode.
        episode_id: String,
        /// What is wrong and what to do.
        message: String,
    },
    /// An image could not be encoded or decoded.
    #[error("image: {message}")]
    Image {
        /// What is wrong.
        message: String,
    },
}

/// Shorthand for results of this crate.
pub type Result<T, E = FormatError> = std::result::Result<T, E>;

/// Attaches a path and an action to an `io::Error`.
pub(crate) trait IoContext<T> {
    fn io_context(self, action: &'static str, path: impl Into<PathBuf>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn io_context(self, action: &'static str, path: impl Into<PathBuf>) -> Result<T> {
        self.map_err(|source| FormatError::Io {
            action,
            path: path.into(),
            cause: source,
        })
    }
}
