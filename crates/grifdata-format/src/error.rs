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
    /// A dataset config that cannot be written.
    #[error("invalid dataset config: {problem} ({path})")]
    BadConfig {
        /// What is wrong.
        problem: ConfigError,
        /// The dataset that was to be written.
        path: PathBuf,
    },
    /// An existing dataset whose layout grifdata does not write, so it cannot be appended to
    /// or merged.
    #[error("cannot be {purpose}: {problem} ({path})")]
    ForeignLayout {
        /// What was asked of it: "appended to" or "merged".
        purpose: &'static str,
        /// How its layout differs.
        problem: LayoutMismatch,
        /// The dataset.
        path: PathBuf,
    },
    /// An episode handed to the writer is inconsistent.
    #[error("episode {episode_id}: {problem}")]
    BadEpisode {
        /// The stable id of the episode.
        episode_id: String,
        /// What is wrong.
        problem: EpisodeError,
    },
    /// The disk filled while a dataset was being written. The dataset is as it was: the
    /// write went to a temporary location.
    #[error(
        "no space left on device while writing {} ({}{}); free space and rerun: the dataset is unchanged",
        path.display(),
        free_bytes.map_or_else(|| "free space unknown".to_owned(), |b| format!("{} MB free", megabytes(b))),
        needed_words(*written_bytes, *needed_bytes)
    )]
    NoSpace {
        /// The dataset being written.
        path: PathBuf,
        /// Bytes free on its file system after the failure, where the system tells.
        free_bytes: Option<u64>,
        /// Bytes the run had written to the temporary location when the disk filled.
        written_bytes: u64,
        /// The whole write's size, where the caller can project it (ingest does, from the
        /// input read so far).
        needed_bytes: Option<u64>,
    },
    /// An image could not be encoded or decoded.
    #[error("image: {message}")]
    Image {
        /// What is wrong.
        message: String,
    },
}

fn megabytes(bytes: u64) -> String {
    format!("{:.1}", bytes as f64 / 1e6)
}

fn needed_words(written: u64, needed: Option<u64>) -> String {
    match needed {
        Some(needed) => format!(", about {} MB needed", megabytes(needed)),
        None => format!(", {} MB written before it filled", megabytes(written)),
    }
}

impl FormatError {
    /// Whether the operating system said the disk is full (`ENOSPC`, or a quota), however
    /// deep in the cause.
    #[must_use]
    pub fn is_no_space(&self) -> bool {
        fn io_full(e: &std::io::Error) -> bool {
            e.kind() == std::io::ErrorKind::StorageFull
                || e.kind() == std::io::ErrorKind::QuotaExceeded
                || e.raw_os_error() == Some(28)
        }
        match self {
            Self::NoSpace { .. } => true,
            Self::Io { cause, .. } => io_full(cause),
            Self::Parquet { cause, .. } => {
                let mut source: Option<&(dyn std::error::Error + 'static)> = Some(cause);
                while let Some(e) = source {
                    if e.downcast_ref::<std::io::Error>().is_some_and(io_full) {
                        return true;
                    }
                    source = e.source();
                }
                cause.to_string().contains("No space left on device")
            }
            Self::Json { cause, .. } => {
                cause.is_io() && cause.to_string().contains("No space left on device")
            }
            _ => false,
        }
    }

    /// This error as [`FormatError::NoSpace`] for the dataset at `target`, whose temporary
    /// copy is `staging`, when the disk is full; unchanged otherwise.
    #[must_use]
    pub(crate) fn or_no_space(self, target: &std::path::Path, staging: &std::path::Path) -> Self {
        if !self.is_no_space() || matches!(self, Self::NoSpace { .. }) {
            return self;
        }
        // The temporary copy is removed when the writer is dropped: its bytes count as free.
        let written_bytes = crate::layout::tree_size(staging);
        Self::NoSpace {
            path: target.to_path_buf(),
            free_bytes: free_bytes(staging.parent().unwrap_or(staging))
                .map(|free| free + written_bytes),
            written_bytes,
            needed_bytes: None,
        }
    }
}

/// Bytes free to an unprivileged writer on the file system that holds `path`.
#[must_use]
pub fn free_bytes(path: &std::path::Path) -> Option<u64> {
    #[cfg(unix)]
    {
        let stat = rustix::fs::statvfs(path).ok()?;
        Some(stat.f_bavail.saturating_mul(stat.f_frsize))
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_recognised_however_deep_in_the_cause() {
        let full = || std::io::Error::from_raw_os_error(28);
        let io = FormatError::Io {
            action: "write",
            path: "x".into(),
            cause: full(),
        };
        assert!(io.is_no_space());
        let parquet = FormatError::Parquet {
            path: "x".into(),
            cause: parquet::errors::ParquetError::from(full()),
        };
        assert!(parquet.is_no_space());
        let other = FormatError::Io {
            action: "write",
            path: "x".into(),
            cause: std::io::Error::from_raw_os_error(13),
        };
        assert!(!other.is_no_space());

        let dir = std::env::temp_dir().join(format!("grifdata-nospace-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("staging")).unwrap();
        std::fs::write(dir.join("staging/part.parquet"), vec![0_u8; 2_000_000]).unwrap();
        let named = parquet.or_no_space(&dir.join("ds"), &dir.join("staging"));
        let FormatError::NoSpace {
            written_bytes,
            free_bytes,
            ..
        } = &named
        else {
            panic!("{named}")
        };
        assert_eq!(*written_bytes, 2_000_000);
        assert!(free_bytes.is_some_and(|b| b >= 2_000_000));
        let text = named.to_string();
        assert!(
            text.starts_with("no space left on device while writing")
                && text.contains("2.0 MB written before it filled"),
            "{text}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Why a [`DatasetConfig`] cannot be written.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// `fps` is 0.
    #[error("fps must be at least 1")]
    ZeroFps,
    /// State or action has no components.
    #[error("state and action need at least one component each")]
    NoComponents,
    /// A camera name that cannot be part of a column name.
    #[error("camera name {name:?} must be non-empty without '/', '.' or spaces")]
    BadCameraName {
        /// The name given.
        name: String,
    },
    /// A camera with a zero width or height.
    #[error("camera {camera} has a zero image size")]
    ZeroImageSize {
        /// The camera's name.
        camera: String,
    },
    /// `chunks_size` or `data_file_size_mb` is 0.
    #[error("chunks_size and data_file_size_mb must be at least 1")]
    ZeroFileLayout,
}

/// Why an existing dataset's `info.json` describes a layout grifdata does not write (so it
/// cannot be appended to or merged).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LayoutMismatch {
    /// A camera stored as something else than encoded images (video, say).
    #[error("camera {camera} is stored as {dtype}, grifdata appends only to image columns")]
    CameraNotImage {
        /// The camera's name.
        camera: String,
        /// Its feature's `dtype`.
        dtype: String,
    },
    /// A camera whose shape has no height and width.
    #[error("camera {camera} has shape {shape:?}")]
    CameraShape {
        /// The camera's name.
        camera: String,
        /// Its feature's `shape`.
        shape: Vec<u64>,
    },
    /// State or action without component names.
    #[error("feature {column} is missing or has no component names")]
    NoComponentNames {
        /// The feature's column.
        column: String,
    },
    /// The features differ from the ones the config rebuilt from them makes.
    #[error("its features differ from the ones grifdata writes (another tool wrote it)")]
    ForeignFeatures,
}

/// Why the writer refused an episode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EpisodeError {
    /// The episode has no frames.
    #[error("the episode has no frames; drop it instead of writing it")]
    NoFrames,
    /// The state values do not divide into whole states.
    #[error("{values} state values are not a whole number of {state_dim}-D states")]
    PartialState {
        /// State values handed over.
        values: usize,
        /// Components of one state.
        state_dim: usize,
    },
    /// Not one action per frame.
    #[error("{values} action values for {length} frames of {action_dim}-D actions")]
    ActionCount {
        /// Action values handed over.
        values: usize,
        /// Frames, counted by the state.
        length: usize,
        /// Components of one action.
        action_dim: usize,
    },
    /// Not one image stream per camera.
    #[error("{streams} camera streams, the dataset has {cameras}")]
    CameraCount {
        /// Streams handed over.
        streams: usize,
        /// Cameras of the dataset.
        cameras: usize,
    },
    /// A camera without one frame per state.
    #[error("camera {camera} has {frames} frames, the state has {length}")]
    CameraFrames {
        /// The camera's name.
        camera: String,
        /// Its frames.
        frames: usize,
        /// Frames, counted by the state.
        length: usize,
    },
    /// A frame of another size than its camera's.
    #[error(
        "camera {camera} frame {frame} is {width_px}x{height_px}, the dataset declares {declared_width_px}x{declared_height_px}"
    )]
    FrameSize {
        /// The camera's name.
        camera: String,
        /// The first frame of the wrong size.
        frame: usize,
        /// Its width.
        width_px: u32,
        /// Its height.
        height_px: u32,
        /// The camera's width.
        declared_width_px: u32,
        /// The camera's height.
        declared_height_px: u32,
    },
    /// A state or action value that is NaN or infinite.
    #[error("state or action holds NaN or infinity")]
    NotFinite,
    /// The episode names a source index that [`DatasetWriter::add_source`] never returned.
    #[error("source {index} was never added (add_source first)")]
    UnknownSource {
        /// The index the episode names.
        index: u64,
    },
}
