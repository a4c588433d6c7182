//! Errors that stop an ingest run, and the per-record problems that only skip an episode.

use std::fmt;
use std::path::PathBuf;

use crate::skip::Skip;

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
    /// A recipe that does not parse: not TOML, or fields a recipe does not have.
    #[error("recipe {}: {message}", path.display())]
    Recipe {
        /// The recipe file.
        path: PathBuf,
        /// The TOML parser's words, free text: where in the file and what is wrong.
        message: String,
    },
    /// A recipe that parses but cannot be used.
    #[error("recipe {}: {reason}", path.display())]
    InvalidRecipe {
        /// The recipe file.
        path: PathBuf,
        /// What is wrong and how to fix it.
        reason: RecipeError,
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

/// Why a recipe that parses cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecipeError {
    /// `mcap.max_staleness_s` is zero, negative or NaN.
    #[error("mcap.max_staleness_s must be positive")]
    StalenessNotPositive,
    /// Cameras mapped but no state topic.
    #[error("[[mcap.cameras]] is set but [[mcap.state]] is empty: map at least one state topic")]
    NoState,
    /// Cameras mapped but neither action topics nor actions from the state.
    #[error("map [[mcap.action]] topics or set mcap.action_from_state = true")]
    NoAction,
    /// Two mapped cameras with one name.
    #[error("two cameras share a name")]
    SharedCameraName,
    /// `rlds.source_fps = 0`.
    #[error("rlds.source_fps must be at least 1")]
    ZeroSourceFps,
    /// `rlds.split = ""`.
    #[error("rlds.split is empty; name a split such as \"train\"")]
    EmptySplit,
    /// A `mcap.source_kind` other than `teleop` and `scripted`.
    #[error("mcap.source_kind is {kind:?}; use \"teleop\" or \"scripted\"")]
    SourceKind {
        /// The value given.
        kind: String,
    },
}
