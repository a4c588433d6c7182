//! `grifdata augment`: five paraphrases per unique instruction, from the embedded offline
//! lexicon (the default) or any OpenAI-compatible server, parsed and validated, cached per
//! request set and resumable. Writes `meta/grif/paraphrases.parquet`.
//!
//! ```no_run
//! use grifdata_augment::{AugmentOptions, Provider, augment};
//! use grifdata_format::Silent;
//! # fn main() -> Result<(), grifdata_augment::AugmentError> {
//! let dataset = std::path::Path::new("datasets/demo");
//! let report = augment(dataset, &AugmentOptions::new(Provider::Offline, dataset), &Silent)?;
//! println!("{} instructions paraphrased", report.results.len());
//! # Ok(()) }
//! ```

mod cache;
mod error;
#[cfg(feature = "test-support")]
pub mod fake_server;
mod meaning;
mod offline;
mod openai;
mod parse;
mod prompt;
mod run;

pub use error::{AugmentError, Result};
pub use meaning::{Category, MeaningCheck, Rejection, Vocabulary, VocabularyError};
pub use openai::{ApiKey, OpenAiSettings, Usage};
pub use prompt::PromptTemplate;
pub use run::{
    Audit, AugmentOptions, AugmentReport, CandidateStats, DryRun, Instruction, Provider,
    ReasonCount, Stop, Structured, audit, augment, dry_run, unique_instructions,
};
