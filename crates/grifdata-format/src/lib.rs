//! The grifdata dataset format: the bottom layer every pipeline stage reads and writes.
//!
//! A dataset is a LeRobot v3.0 folder (`data/chunk-XXX/file-XXX.parquet`, `meta/info.json`,
//! `meta/stats.json`, `meta/tasks.parquet`, `meta/episodes/...`) that Hugging Face
//! `datasets`, `lerobot` and Rerun open as they are, plus grifdata's own layer in
//! `meta/grif/` (the [`manifest`] with provenance, later splits, paraphrases and plans).
//! This crate knows nothing of MCAP, HTTP or training; see ARCHITECTURE.md for the layers.
//!
//! ```no_run
//! use grifdata_format::{
//!     CameraSpec, DatasetConfig, DatasetWriter, EncodedImage, EpisodeData, EpisodeMeta,
//!     ExistingOutput, ImageCodec, SourceFormat, SourceKind, SourceRange, SourceRecord,
//! };
//! # fn main() -> Result<(), grifdata_format::FormatError> {
//! let camera = CameraSpec { name: "cam0".into(), width_px: 64, height_px: 64 };
//! let config = DatasetConfig::new(5, vec![camera]);
//! let mut writer = DatasetWriter::create("out/ds".as_ref(), config, ExistingOutput::Refuse)?;
//! let hash = grifdata_format::content_hash(b"source bytes");
//! let source = writer.add_source(&SourceRecord {
//!     path: "log.mcap".into(), content_hash: hash.clone(), size_bytes: 12, format: SourceFormat::Mcap,
//!     order: None,
//! })?;
//! let frame = EncodedImage::encode_rgb(&vec![0; 64 * 64 * 3], 64, 64, ImageCodec::Png)?;
//! writer.write_episode(&EpisodeData {
//!     meta: EpisodeMeta {
//!         episode_id: grifdata_format::EpisodeRecord::derive_id(&hash, &SourceRange::Whole),
//!         source, range: SourceRange::Whole, source_kind: SourceKind::Teleop,
//!         scene_id: Some("kitchen_01".into()), instruction: Some("open the drawer".into()),
//!         instruction_variants: Vec::new(),
//!     },
//!     states: vec![0.0; 7], actions: vec![0.0; 7], images: vec![vec![frame]],
//! })?;
//! writer.finish()?;
//! let dataset = grifdata_format::Dataset::open("out/ds".as_ref())?;
//! assert_eq!(dataset.info.total_frames, 1);
//! # Ok(()) }
//! ```

mod error;
mod image;
mod info;
pub mod layout;
pub mod manifest;
pub mod merge;
mod option;
pub mod paraphrases;
pub mod progress;
pub mod reader;
pub mod rng;
#[cfg(feature = "test-support")]
pub mod sample;
pub mod schema;
pub mod splits;
mod stats;
mod summary;
pub mod validate;
mod writer;

pub use error::{FormatError, Result};
pub use image::{EncodedImage, ImageCodec, decode_rgb, decode_rgb_into, encode_jpeg};
pub use info::{Feature, Info};
pub use manifest::{
    EpisodeProvenance, EpisodeRecord, Manifest, ShardRecord, SourceFormat, SourceHash,
    SourceHasher, SourceKind, SourceRange, SourceRecord, SplitSummary, content_hash,
};
pub use option::BadOption;
pub use progress::{Progress, Silent};
pub use reader::{Dataset, EpisodeRow};
pub use stats::StatsSummary;
pub use summary::DatasetSummary;
pub use validate::{Problem, ValidationReport, validate, validate_with_progress};
pub use writer::{
    CameraSpec, ConfigError, DatasetConfig, DatasetWriter, EpisodeData, EpisodeError, EpisodeMeta,
    ExistingOutput, LayoutMismatch, WriteSummary, end_effector_axis_names,
};
