//! Errors of `grifdata plan`; each message says what is wrong, with the numbers, and the fix.

use std::path::PathBuf;

use grifdata_format::FormatError;

/// Everything that can stop a plan from being made or read.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Reading or writing a file failed.
    #[error(transparent)]
    Format(#[from] FormatError),
    /// The dataset has no grifdata manifest (no stable ids).
    #[error(
        "{0} has no grifdata manifest, so its episodes have no stable ids to plan with; ingest it with grifdata"
    )]
    NoManifest(PathBuf),
    /// The dataset has no split.
    #[error("{0} has no split (meta/grif/splits.parquet); run `grifdata split` first")]
    NoSplit(PathBuf),
    /// The split no longer matches the dataset.
    #[error("the dataset changed since the split: {0}")]
    SplitStale(String),
    /// The budget is not one of the split's.
    #[error(
        "budget {budget} is not in the split (its budgets are {budgets:?}); pick one of them, or split again with this budget among them"
    )]
    BudgetNotInSplit {
        /// Asked for.
        budget: u64,
        /// The split's budgets.
        budgets: Vec<u64>,
    },
    /// The batch is larger than the pairs available.
    #[error(
        "batch size {batch_size} is larger than the {pairs} contrastive pairs of budget {budget}; use a batch size of {pairs} or less, or a larger budget"
    )]
    BatchTooLarge {
        /// Asked for.
        batch_size: usize,
        /// Pairs in the budget.
        pairs: usize,
        /// The budget.
        budget: u64,
    },
    /// An option is out of range.
    #[error("{0}")]
    Option(#[from] grifdata_format::BadOption),
    /// A plan on disk does not match the dataset any more.
    #[error("the plan in {dir} is stale: {reason}; rerun `grifdata plan` to make it again")]
    Stale {
        /// The plan directory.
        dir: PathBuf,
        /// What changed.
        reason: String,
    },
    /// No plan exists at the place asked for.
    #[error("no plan at {0}; make it with `grifdata plan`")]
    Missing(PathBuf),
    /// A plan file is damaged.
    #[error("{message}; rerun `grifdata plan` to make it again ({path})")]
    Invalid {
        /// What is wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
}

/// Shorthand.
pub type Result<T, E = PlanError> = std::result::Result<T, E>;

pub(crate) fn io(
    action: &'static str,
    path: impl Into<PathBuf>,
) -> impl FnOnce(std::io::Error) -> PlanError {
    let path = path.into();
    move |cause| {
        PlanError::Format(FormatError::Io {
            action,
            path,
            cause,
        })
    }
}

pub(crate) fn parquet(
    path: impl Into<PathBuf>,
) -> impl FnOnce(parquet::errors::ParquetError) -> PlanError {
    let path = path.into();
    move |cause| PlanError::Format(FormatError::Parquet { path, cause })
}

pub(crate) fn arrow(
    path: impl Into<PathBuf>,
) -> impl FnOnce(arrow_schema::ArrowError) -> PlanError {
    let path = path.into();
    move |cause| PlanError::Format(FormatError::Arrow { path, cause })
}
