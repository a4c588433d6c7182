//! Why a log's records could not be read: the error the log readers (MCAP, rosbag2, ROS 1)
//! hand the shared log reader, and the skips carry. Its own module, below `skip` and the
//! readers, so that neither imports the other.

use std::path::PathBuf;

/// Why a log's records (an MCAP file, a rosbag2 folder, a ROS 1 bag) could not be read, or
/// stopped before the end. The foreign errors it wraps are kept as their words, so that a
/// `Skip` that carries one can be cloned and compared.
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
