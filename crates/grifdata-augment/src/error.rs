//! Errors of the augment stage. Messages never contain the API key.

/// What can stop `augment` as a whole (per-instruction failures are reported, not raised).
#[derive(Debug, thiserror::Error)]
pub enum AugmentError {
    /// The prompt template is unusable.
    #[error("{0}")]
    Prompt(String),
    /// The dataset could not be read or written.
    #[error(transparent)]
    Format(#[from] grifdata_format::FormatError),
    /// The provider settings are unusable (no key, bad URL).
    #[error("{0}")]
    Config(String),
    /// The server refused the credentials or the request as a whole.
    #[error("{0}")]
    Fatal(String),
    /// An option whose value cannot work.
    #[error("{0}")]
    Option(#[from] grifdata_format::BadOption),
    /// A cache file could not be read or written.
    #[error("paraphrase cache: {0}")]
    Cache(String),
}

/// Shorthand.
pub type Result<T, E = AugmentError> = std::result::Result<T, E>;
