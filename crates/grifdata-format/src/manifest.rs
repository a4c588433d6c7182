//! `meta/grif/manifest.json`: grifdata's provenance layer (sources, stable episode ids, scenes,
//! instructions). LeRobot readers ignore `meta/grif/`.

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{FormatError, IoContext, Result};
use crate::layout;

/// Version of the manifest layout; bumped on incompatible changes.
pub const MANIFEST_FORMAT_VERSION: u32 = 1;

/// How the trajectory was produced.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// A human operator drove the robot.
    Teleop,
    /// A scripted policy drove the robot.
    Scripted,
    /// Generated directly by a simulator, not read from a robot log.
    Synthetic,
}

impl SourceKind {
    /// The lowercase name used in files and reports.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Teleop => "teleop",
            Self::Scripted => "scripted",
            Self::Synthetic => "synthetic",
        }
    }
}

/// The file format a source was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SourceFormat {
    /// A ROS 2 MCAP log.
    Mcap,
    /// A `BridgeData` V2 raw trajectory folder.
    BridgeRaw,
    /// A ROS 2 bag folder in the sqlite3 storage (`metadata.yaml` and `.db3` files).
    Rosbag2Sqlite,
    /// A ROS 2 bag folder in the mcap storage (`metadata.yaml` and `.mcap` files), read as
    /// one recording.
    Rosbag2Mcap,
    /// A ROS 1 bag file (rosbag format 2.0, `.bag`).
    Rosbag1,
    /// One `TFRecord` shard of an RLDS (TFDS) dataset folder, read with the folder's
    /// `dataset_info.json` and `features.json`; each record is one episode.
    Rlds,
    /// An HDF5 file of robot episodes (ALOHA/ACT, robomimic, `MimicGen`, LIBERO).
    Hdf5,
    /// Made in memory by a program (tests, generators); `path` names the generator.
    Generated,
}

/// One input file or folder, identified by its content hash.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct SourceRecord {
    /// Path as given on the command line (or the generator's name).
    pub path: String,
    /// `blake3:<hex>` of the file's bytes (for a folder: of its files' hashes in name
    /// order); `sha256:<hex>` in datasets begun before BLAKE3 (see [`SourceHash`]).
    pub content_hash: String,
    /// Size of the source in bytes.
    pub size_bytes: u64,
    /// Format the source was read as.
    pub format: SourceFormat,
    /// Position of the source among all the sources its run found (before a shard took its
    /// share), so `grifdata merge` can put the episodes of a sharded run back in the order an
    /// unsharded run writes. Only sharded runs (and merges of some of their shards) record it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub order: Option<u64>,
}

/// A dataset made by some shards of one sharded ingest (`grifdata ingest --shard I/N`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ShardRecord {
    /// Identifies the run: a hash of its SOURCE arguments and options, the same in every shard.
    pub run: String,
    /// Shards in the run.
    pub count: u32,
    /// The shards this dataset holds, ascending.
    pub indices: Vec<u32>,
}

/// Which part of its source an episode came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SourceRange {
    /// The whole source.
    Whole,
    /// A log-time interval of an MCAP file, nanoseconds, end inclusive.
    Time {
        /// First log time of the episode.
        start_nanos: u64,
        /// Last log time of the episode.
        end_nanos: u64,
    },
    /// A byte interval of the source, end exclusive.
    Bytes {
        /// First byte.
        start: u64,
        /// One past the last byte.
        end: u64,
    },
    /// One record of a record file (an RLDS shard's `tf.train.Example`, one episode): its
    /// position and byte span, end exclusive, and the file the dataset's builder made it
    /// from, when the record names one (RLDS `episode_metadata/file_path`).
    Record {
        /// Position of the record in the file, from 0.
        index: u64,
        /// First byte of the record's framing.
        start: u64,
        /// One past the last byte of its framing.
        end: u64,
        /// The original file the episode was converted from.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        file_path: Option<String>,
    },
    /// A trajectory folder inside a source tree, relative to the source root.
    Folder {
        /// Relative folder path.
        path: String,
    },
    /// A named group inside the source file (an HDF5 demo: `data/demo_3`).
    Group {
        /// The group's path from the file's root.
        path: String,
    },
}

/// Where an episode came from and what it shows: its manifest record ([`EpisodeRecord`]) less
/// the index and length the writer assigns. The writer is handed it as
/// [`EpisodeMeta`](crate::EpisodeMeta).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeProvenance {
    /// Stable id: derived from the source's content hash and the range, so it survives
    /// re-ingesting, appending and reordering.
    pub episode_id: String,
    /// Index into `sources`.
    pub source: u64,
    /// Part of the source this episode covers.
    pub range: SourceRange,
    /// Teleop, scripted or synthetic.
    pub source_kind: SourceKind,
    /// Scene (environment) id, when known.
    pub scene_id: Option<String>,
    /// Natural-language instruction; null for unlabeled episodes (task `""` in LeRobot terms).
    pub instruction: Option<String>,
    /// Further phrasings of the instruction by the annotator (Bridge `lang.txt` lines after the
    /// first); the first phrasing is `instruction`, the LeRobot task.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub instruction_variants: Vec<String>,
}

/// Provenance of one episode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct EpisodeRecord {
    /// Row of the LeRobot episode table.
    pub episode_index: u64,
    /// Where the episode came from; in JSON its fields sit beside `episode_index`.
    #[serde(flatten)]
    pub provenance: EpisodeProvenance,
    /// Number of frames.
    pub length: u64,
}

impl EpisodeRecord {
    /// The stable episode id for `range` of the source with `content_hash`:
    /// the first 16 hex digits of SHA-256 over both.
    ///
    /// # Panics
    /// Never: serializing a [`SourceRange`] cannot fail.
    #[must_use]
    pub fn derive_id(content_hash: &str, range: &SourceRange) -> String {
        let mut hasher = Sha256::new();
        hasher.update(content_hash.as_bytes());
        hasher.update([0]);
        // Reason: a derived Serialize on this enum cannot fail.
        #[allow(clippy::expect_used)]
        hasher.update(serde_json::to_vec(range).expect("range serializes"));
        let digest = hasher.finalize();
        hex(&digest[..8])
    }

    /// True when the episode has an instruction.
    #[must_use]
    pub fn is_labeled(&self) -> bool {
        self.provenance.instruction.is_some()
    }
}

/// The whole manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Manifest {
    /// Layout version of this file ([`MANIFEST_FORMAT_VERSION`]).
    pub format_version: u32,
    /// Version of grifdata that wrote the dataset.
    pub grifdata_version: String,
    /// Every source read, in the order first seen.
    pub sources: Vec<SourceRecord>,
    /// One record per episode, in `episode_index` order.
    pub episodes: Vec<EpisodeRecord>,
    /// Summary of `meta/grif/splits.parquet`, written by `grifdata split`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<SplitSummary>,
    /// Set when the dataset holds some, not all, shards of a sharded ingest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardRecord>,
}

/// What `grifdata split` recorded in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SplitSummary {
    /// Seed of the assignment hash.
    pub seed: u64,
    /// `episode`, `scene` or `instruction`.
    pub holdout_by: String,
    /// Share of labeled units held out.
    pub holdout_fraction: f64,
    /// Labeled episodes.
    pub labeled: u64,
    /// Held-out episodes.
    pub heldout: u64,
    /// Labeled training episodes.
    pub train_labeled: u64,
    /// Budgets, descending.
    pub budgets: Vec<u64>,
    /// Distinct held-out instructions.
    pub heldout_instructions: u64,
    /// Of which also training instructions (exact string).
    pub overlapping_instructions: u64,
}

impl Manifest {
    /// Rewrites `meta/grif/manifest.json` of `root` atomically.
    pub fn write(&self, root: &Path) -> Result<()> {
        let path = root.join(layout::MANIFEST_PATH);
        let temporary = root.join("meta/grif/.manifest.json.tmp");
        let bytes = serde_json::to_vec_pretty(self).map_err(|cause| FormatError::Json {
            path: path.clone(),
            cause,
        })?;
        std::fs::write(&temporary, bytes).io_context("write", &temporary)?;
        std::fs::rename(&temporary, &path).io_context("rename into place", &temporary)
    }
}

impl Manifest {
    /// Reads the manifest of the dataset at `root`, or `None` when it has none (a dataset
    /// written by another LeRobot tool).
    pub fn read(root: &Path) -> Result<Option<Self>> {
        let path = root.join(layout::MANIFEST_PATH);
        if !path.exists() {
            return Ok(None);
        }
        let file = std::fs::File::open(&path).io_context("open", &path)?;
        serde_json::from_reader(std::io::BufReader::new(file))
            .map(Some)
            .map_err(|cause| FormatError::Json { path, cause })
    }
}

/// How ingest identifies a source by its bytes.
///
/// New datasets use BLAKE3 (2.4x SHA-256's speed here: 3.7-4.0 against 1.54 GB/s on one
/// core, and the hash reads every input byte, so it was 6% of an ingest's CPU). Datasets
/// begun before it hold `sha256:` hashes; a run appending to one keeps SHA-256, so a source
/// it already holds is still recognised ([`SourceHash::for_dataset`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SourceHash {
    /// `blake3:<hex>`, 32 bytes.
    #[default]
    Blake3,
    /// `sha256:<hex>`, 32 bytes.
    Sha256,
}

impl SourceHash {
    /// The algorithm of the hashes a dataset already holds (SHA-256 if any of them is one),
    /// BLAKE3 for a new dataset.
    pub fn for_dataset<'a>(known: impl IntoIterator<Item = &'a str>) -> Self {
        if known.into_iter().any(|h| Self::of(h) == Some(Self::Sha256)) {
            Self::Sha256
        } else {
            Self::Blake3
        }
    }

    /// The algorithm a hash string was made with, if it is one of these.
    #[must_use]
    pub fn of(hash: &str) -> Option<Self> {
        let (name, hex) = hash.split_once(':')?;
        let algorithm = match name {
            "blake3" => Self::Blake3,
            "sha256" => Self::Sha256,
            _ => return None,
        };
        (hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit())).then_some(algorithm)
    }

    /// A hasher of this algorithm.
    #[must_use]
    pub fn hasher(self) -> SourceHasher {
        match self {
            Self::Blake3 => SourceHasher::Blake3(Box::new(blake3::Hasher::new())),
            Self::Sha256 => SourceHasher::Sha256(Sha256::new()),
        }
    }

    /// The prefix of its hash strings (`blake3` or `sha256`).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Blake3 => "blake3",
            Self::Sha256 => "sha256",
        }
    }
}

/// A streaming hash of one of the [`SourceHash`] algorithms.
#[derive(Clone)]
pub enum SourceHasher {
    /// BLAKE3.
    Blake3(Box<blake3::Hasher>),
    /// SHA-256.
    Sha256(Sha256),
}

impl SourceHasher {
    /// Feeds bytes.
    pub fn update(&mut self, bytes: &[u8]) {
        match self {
            Self::Blake3(h) => {
                h.update(bytes);
            }
            Self::Sha256(h) => h.update(bytes),
        }
    }

    /// The 32-byte digest.
    #[must_use]
    pub fn digest(self) -> [u8; 32] {
        match self {
            Self::Blake3(h) => *h.finalize().as_bytes(),
            Self::Sha256(h) => h.finalize().into(),
        }
    }

    /// `<algorithm>:<hex>`.
    #[must_use]
    pub fn finish(self) -> String {
        let name = match &self {
            Self::Blake3(_) => SourceHash::Blake3.name(),
            Self::Sha256(_) => SourceHash::Sha256.name(),
        };
        format!("{name}:{}", hex(&self.digest()))
    }
}

/// `sha256:<hex>` of a byte slice.
#[must_use]
pub fn content_hash(bytes: &[u8]) -> String {
    hash_string(&Sha256::digest(bytes))
}

/// `sha256:<hex>` of a finished SHA-256 digest (for hashes computed while streaming).
#[must_use]
pub fn hash_string(digest: &[u8]) -> String {
    format!("sha256:{}", hex(digest))
}

/// Lowercase hex of bytes.
fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(bytes.len() * 2), |mut out, b| {
            let _ = write!(out, "{b:02x}");
            out
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_ids_are_stable_and_distinct() {
        let hash = content_hash(b"log bytes");
        let a = EpisodeRecord::derive_id(&hash, &SourceRange::Whole);
        assert_eq!(a, EpisodeRecord::derive_id(&hash, &SourceRange::Whole));
        assert_eq!(a.len(), 16);
        let b = EpisodeRecord::derive_id(
            &hash,
            &SourceRange::Time {
                start_nanos: 0,
                end_nanos: 5,
            },
        );
        assert_ne!(a, b);
    }

    #[test]
    fn episode_records_keep_provenance_at_their_top_level() {
        let record = EpisodeRecord {
            episode_index: 3,
            provenance: EpisodeProvenance {
                episode_id: "00ff".into(),
                source: 1,
                range: SourceRange::Folder {
                    path: "traj0".into(),
                },
                source_kind: SourceKind::Scripted,
                scene_id: None,
                instruction: Some("open it".into()),
                instruction_variants: vec!["pull it".into()],
            },
            length: 9,
        };
        let text = serde_json::to_string(&record).unwrap();
        assert_eq!(
            text,
            r#"{"episode_index":3,"episode_id":"00ff","source":1,"range":{"kind":"folder","path":"traj0"},"source_kind":"scripted","scene_id":null,"instruction":"open it","instruction_variants":["pull it"],"length":9}"#
        );
        assert_eq!(
            serde_json::from_str::<EpisodeRecord>(&text).unwrap(),
            record
        );
        let mut bare = record.clone();
        bare.provenance.instruction_variants.clear();
        let text = serde_json::to_string(&bare).unwrap();
        assert!(!text.contains("instruction_variants"), "{text}");
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&text).unwrap(), bare);
    }

    #[test]
    fn source_hashes_name_their_algorithm() {
        let mut blake = SourceHash::Blake3.hasher();
        blake.update(b"");
        assert_eq!(
            blake.finish(),
            "blake3:af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262"
        );
        let mut sha = SourceHash::Sha256.hasher();
        sha.update(b"ab");
        sha.update(b"c");
        assert_eq!(sha.finish(), content_hash(b"abc"));
        assert_eq!(SourceHash::for_dataset([]), SourceHash::Blake3);
        let old = content_hash(b"x");
        assert_eq!(SourceHash::for_dataset([old.as_str()]), SourceHash::Sha256);
        assert_eq!(SourceHash::of(&old), Some(SourceHash::Sha256));
        assert_eq!(SourceHash::of("blake3:00"), None);
        assert_eq!(SourceHash::of("md5:abc"), None);
    }

    #[test]
    fn content_hash_is_sha256() {
        assert_eq!(
            content_hash(b""),
            "sha256:e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }
}
