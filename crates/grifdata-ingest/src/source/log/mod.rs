//! The log reader shared by every ROS log source: MCAP files, rosbag2 bags (either storage)
//! and ROS 1 bags each feed it records (schemas, channels, messages, metadata) in log order,
//! and it does the rest in three stages:
//!
//! - [`mapping`]: which topic is which camera, state, action, instruction or episode boundary
//!   (the recipe's mapping, or one inferred from the log's topics), what the scan reports of
//!   it (the layout, the mapping in words), and where an episode's instruction, scene and
//!   source kind come from (a topic, the metadata, a sidecar file).
//! - [`episode`]: the state machine of one read: records routed to their roles, episodes
//!   cut at boundary messages or metadata intervals, and the end of the pass ([`PassEnd`]: a
//!   file cut short keeps what was whole).
//! - [`convert`]: messages turned into an episode's data (camera frames selected per tick,
//!   state and action samples), and a finished episode aligned to the control rate into the
//!   plan the sink writes.
//!
//! This file holds what the sources and the stages share: a pass's end, the scan's record
//! and the feeds' shapes.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::records::Record;

use crate::log_error::LogError;
use crate::recipe::TopicInfo;

mod convert;
mod episode;
mod mapping;

pub(crate) use episode::read;
pub(crate) use mapping::{partial_mapping, scanned};

/// A metadata record.
pub type MetadataRecord = (String, BTreeMap<String, String>);

/// What a pass over a log's records ended with.
#[derive(Debug)]
pub(crate) enum PassEnd {
    /// Every record was read, or the caller stopped the pass; `offset` bytes consumed.
    Done {
        /// Bytes consumed.
        offset: u64,
    },
    /// The file ends inside a record (a recorder that crashed): what came before is whole.
    Cut {
        /// Bytes consumed: the start of the record cut short.
        offset: u64,
        /// The reader's error.
        cause: LogError,
    },
    /// Corrupt data before the end: reading stopped there.
    Corrupt {
        /// Where reading stopped.
        offset: u64,
        /// The reader's error.
        cause: LogError,
    },
}

impl PassEnd {
    /// Bytes consumed.
    pub(crate) fn offset(&self) -> u64 {
        match self {
            Self::Done { offset } | Self::Cut { offset, .. } | Self::Corrupt { offset, .. } => {
                *offset
            }
        }
    }

    /// The same end `skipped` bytes further on, its error in `path` (a file of a bag folder).
    pub(crate) fn after(self, skipped: u64, path: &Path) -> Self {
        match self {
            Self::Done { offset } => Self::Done {
                offset: offset + skipped,
            },
            Self::Cut { offset, cause } => Self::Cut {
                offset: offset + skipped,
                cause: cause.in_file(path),
            },
            Self::Corrupt { offset, cause } => Self::Corrupt {
                offset: offset + skipped,
                cause: cause.in_file(path),
            },
        }
    }
}

/// What a channel's messages are to the mapping; a topic can have several roles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    /// The mapping's camera `i`.
    Camera(usize),
    /// The mapping's state stream `i`.
    State(usize),
    /// The mapping's action (command) stream `i`.
    Action(usize),
    /// The instruction topic.
    Instruction,
    /// The topic whose messages begin and end episodes.
    Boundary,
}

/// What a first pass over a log learns.
#[derive(Debug, Clone)]
pub(crate) struct LogScan {
    /// Channels and their schema names.
    pub(crate) topics: Vec<TopicInfo>,
    /// Metadata records.
    pub(crate) metadata: Vec<MetadataRecord>,
    /// Content hash of the log's bytes, by the run's algorithm: `blake3:<hex>`, or
    /// `sha256:<hex>` for a dataset begun before BLAKE3 (see `grifdata_format::SourceHash`).
    pub(crate) content_hash: String,
    /// Size in bytes.
    pub(crate) size: u64,
}

/// Something that feeds a log's records (schemas, channels, messages, metadata) in log
/// order, and its bytes: the MCAP file reader, the rosbag2 `SQLite` reader, the ROS 1 bag
/// reader.
pub(crate) type Feed<'f> = dyn FnMut(&mut dyn FnMut(&[u8]), &mut dyn FnMut(Record<'_>) -> bool) -> Result<PassEnd, LogError>
    + 'f;

/// Feeds a log's records from its start until the callback returns false (the scan's look
/// at the first messages).
pub(crate) type Peek<'f> =
    dyn FnMut(&mut dyn FnMut(Record<'_>) -> bool) -> Result<PassEnd, LogError> + 'f;
