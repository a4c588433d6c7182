//! `grifdata augment`: five paraphrases per unique instruction, from the embedded offline
//! lexicon (the default) or any OpenAI-compatible server, parsed and validated, cached per
//! request set and resumable. Writes `meta/grif/paraphrases.parquet`.
//!
//! ```no_run
//! use grifdata_augment::{AugmentOptions, Provider, Silent, augment};
//! # fn main() -> Result<(), grifdata_augment::AugmentError> {
//! let dataset = std::path::Path::new("datasets/demo");
//! let report = augment(dataset, &AugmentOptions::new(Provider::Offline, dataset), &Silent)?;
//! println!("{} instructions paraphrased", report.results.len());
//! # Ok(()) }
//! ```

pub mod cache;
pub mod error;
pub mod fake_server;
pub mod offline;
pub mod openai;
pub mod parse;
pub mod prompt;
pub mod run;

pub use error::{AugmentError, Result};
pub use openai::{ApiKey, OpenAiSettings, Usage};
pub use prompt::PromptTemplate;
pub use run::{
    AugmentOptions, AugmentReport, DryRun, Events, Instruction, Provider, Silent, augment, dry_run,
    unique_instructions,
};
