//! Errors that stop an ingest run, and the per-record problems that only skip an episode.

use std::fmt;
use std::path::PathBuf;

use crate::skip::Skip;

/// Why a log's records (an MCAP file, a rosbag2 folder, a ROS 1 bag) could not be read, or
/// stopped before the end. The foreign errors it wraps are kept as their words, so that a
/// [`Skip`] that carries one can be cloned and compared.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LogError {
    /// An operating-system call failed.
    #[error("cannot {action}{}: {message}", offset.map(|o| format!(" at byte {o}")).unwrap_or_default())]
    Io {
        /// What was attempted ("open", "read").
        action: &'static str,
        /// Where in the file, when reading.
        offset: Option<u64>,
        /// The error's kind.
        kind: std::io::ErrorKind,
        /// The OS error's words.
        message: String,
    },
    /// The MCAP reader stopped: a record cut short, a chunk whose CRC does not match.
    #[error("{message}")]
    Mcap {
        /// The `mcap` crate's words.
        message: String,
    },
    /// An MCAP record whose fields do not parse.
    #[error("record with opcode {opcode:#04x} cannot be parsed: {message}")]
    McapRecord {
        /// The record's opcode.
        opcode: u8,
        /// The `mcap` crate's words.
        message: String,
    },
    /// A rosbag2 sqlite3 file that is not the database a bag holds.
    #[error("{what}: {message}")]
    Sqlite {
        /// What failed: "cannot open as `SQLite`", "no rosbag2 topics table", ...
        what: &'static str,
        /// The `SQLite` error's words.
        message: String,
    },
    /// More topics than a log can number.
    #[error("more than 65535 topics")]
    TooManyTopics,
    /// A ROS 1 bag that does not read: not rosbag 2.0, a record cut short or malformed, a
    /// chunk that does not decompress.
    #[error("{message}")]
    Bag {
        /// The bag reader's words.
        message: String,
    },
    /// The error is in one file of a bag folder.
    #[error("{}: {cause}", path.display())]
    InFile {
        /// The file.
        path: PathBuf,
        /// What went wrong in it.
        cause: Box<LogError>,
    },
}

impl LogError {
    /// An I/O error while doing `action` (at `offset` when reading).
    #[must_use]
    pub fn io(action: &'static str, offset: Option<u64>, error: &std::io::Error) -> Self {
        Self::Io {
            action,
            offset,
            kind: error.kind(),
            message: error.to_string(),
        }
    }

    /// This error as one in `path`, a file of a bag folder.
    #[must_use]
    pub fn in_file(self, path: &std::path::Path) -> Self {
        Self::InFile {
            path: path.to_path_buf(),
            cause: Box::new(self),
        }
    }
}

/// An error that ends the run (nothing is written).
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// A filesystem operation failed.
    #[error("cannot {action} {}: {cause}", path.display())]
    Io {
        /// What was attempted.
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// The OS error.
        #[source]
        cause: std::io::Error,
    },
    /// A recipe that cannot be used.
    #[error("recipe {}: {message}", path.display())]
    Recipe {
        /// The recipe file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A source path that is neither an MCAP file, a directory of them, nor a Bridge tree.
    #[error("{}: {message}", path.display())]
    Source {
        /// The path given.
        path: PathBuf,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// The output dataset could not be written.
    #[error(transparent)]
    Format(#[from] grifdata_format::FormatError),
    /// Options that contradict each other or the existing dataset.
    #[error("{0}")]
    Usage(String),
    /// An option whose value cannot work.
    #[error("{0}")]
    Option(#[from] grifdata_format::BadOption),
    /// The output path holds something that is not a grifdata dataset.
    #[error(
        "the output exists and is not a grifdata dataset, so it cannot be appended to; write elsewhere or replace it ({})",
        path.display()
    )]
    NotADataset {
        /// The output path.
        path: PathBuf,
    },
    /// Appending at another rate than the dataset's.
    #[error(
        "the dataset was ingested at {dataset_fps} fps, this run is at {run_fps} fps; append at {dataset_fps} fps or write a new dataset ({})",
        path.display()
    )]
    FpsMismatch {
        /// The dataset.
        path: PathBuf,
        /// Its rate.
        dataset_fps: u32,
        /// The run's rate.
        run_fps: u32,
    },
}

/// A problem with one record: the episode (or message) it concerns is skipped, the run goes on.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The source file or folder.
    pub file: PathBuf,
    /// The record: an episode, a message (topic and time), a pickle.
    pub record: String,
    /// Why, as a typed reason; its `Display` is the message and [`Skip::fix`] the fix.
    pub reason: Skip,
    /// True when the whole episode was dropped, false when only a message was.
    pub episode_skipped: bool,
}

impl Problem {
    /// What is wrong.
    #[must_use]
    pub fn message(&self) -> String {
        self.reason.to_string()
    }

    /// What the user can do about it.
    #[must_use]
    pub fn fix(&self) -> String {
        self.reason.fix()
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {}: {}; {}",
            self.file.display(),
            self.record,
            self.reason,
            self.reason.fix()
        )
    }
}
