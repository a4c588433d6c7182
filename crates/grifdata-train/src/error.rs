//! Errors of training and evaluation.

/// What can stop a run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The dataset could not be read.
    #[error(transparent)]
    Format(#[from] grifdata_format::FormatError),
    /// The plan could not be made or read.
    #[error(transparent)]
    Plan(#[from] grifdata_plan::PlanError),
    /// The run directory holds a run and continuing it was not asked for.
    #[error(
        "{} already holds a run; continue it, or choose another run directory",
        path.display()
    )]
    RunExists {
        /// The run directory.
        path: std::path::PathBuf,
    },
    /// The run directory holds a run whose options (its `config.json`) differ from those it
    /// is continued with.
    #[error(
        "{} holds a run with other options (differing: {fields}); continue it with the options of its config.json, or choose another run directory",
        path.display()
    )]
    RunChanged {
        /// The run directory.
        path: std::path::PathBuf,
        /// The options that differ, by name.
        fields: String,
    },
    /// An option value that cannot work.
    #[error("{0}")]
    Option(#[from] grifdata_format::BadOption),
    /// Training data is missing or inconsistent.
    #[error("{0}")]
    Data(String),
    /// The tokenizer failed.
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    /// A checkpoint could not be read or written.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file operation failed.
    #[error("cannot {action} {path}: {cause}")]
    Io {
        /// What was being done.
        action: &'static str,
        /// The path.
        path: std::path::PathBuf,
        /// Why.
        cause: std::io::Error,
    },
}

/// Shorthand.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;

/// Maps an io error with context.
pub(crate) fn io(
    action: &'static str,
    path: &std::path::Path,
) -> impl FnOnce(std::io::Error) -> TrainError + use<> {
    let path = path.to_path_buf();
    move |cause| TrainError::Io {
        action,
        path,
        cause,
    }
}
