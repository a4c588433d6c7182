//! Sharded ingest: every shard of an array job finds the same sources, keeps those whose
//! path hashes to its index, and writes a dataset of its own; `grifdata merge` joins them.
//! No coordination is needed: the assignment is a stable hash of each source's path relative
//! to the SOURCE argument it was found under, so a rerun of one shard redoes only that shard.

use sha2::{Digest, Sha256};

use crate::source::Unit;

/// One shard of a sharded run: `index` of `count` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, 0-based.
    pub index: u32,
    /// Shards in the run.
    pub count: u32,
}

/// Why numbers or a text do not name a shard.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    /// A shard count of 0.
    #[error("a run has at least 1 shard")]
    NoShards,
    /// An index at or past the count.
    #[error("shard index {index} is not below the shard count {count} (indices are 0-based)")]
    IndexPastCount {
        /// The index given.
        index: u32,
        /// The count given.
        count: u32,
    },
    /// A text that is not two numbers with a `/` between them.
    #[error("{text:?} is not I/N (for example 0/4)")]
    NotIndexOfCount {
        /// The text given.
        text: String,
    },
}

impl Shard {
    /// A shard, checked: `count` at least 1, `index` below it.
    ///
    /// # Errors
    /// [`ShardError::NoShards`] or [`ShardError::IndexPastCount`] when the numbers cannot
    /// name a shard.
    pub fn new(index: u32, count: u32) -> Result<Self, ShardError> {
        if count == 0 {
            return Err(ShardError::NoShards);
        }
        if index >= count {
            return Err(ShardError::IndexPastCount { index, count });
        }
        Ok(Self { index, count })
    }

    /// Parses `I/N`.
    ///
    /// # Errors
    /// [`ShardError::NotIndexOfCount`] when the text is not two numbers, else as
    /// [`Shard::new`].
    pub fn parse(text: &str) -> Result<Self, ShardError> {
        let not_shard = || ShardError::NotIndexOfCount {
            text: text.to_owned(),
        };
        let (i, n) = text.split_once('/').ok_or_else(not_shard)?;
        let number = |s: &str| s.trim().parse::<u32>().map_err(|_| not_shard());
        Self::new(number(i)?, number(n)?)
    }
}

/// The relative path a unit is assigned by: its path below the SOURCE argument it was found
/// under (its file name when the argument was the file itself).
#[must_use]
pub fn key_of(unit: &Unit) -> String {
    let relative = unit.path.strip_prefix(&unit.root).unwrap_or(&unit.path);
    let relative = if relative.as_os_str().is_empty() {
        unit.path.file_name().map_or(relative, std::path::Path::new)
    } else {
        relative
    };
    relative.to_string_lossy().replace('\\', "/")
}

/// The shard (of `count`) a unit belongs to.
#[must_use]
pub fn shard_of(unit: &Unit, count: u32) -> u32 {
    let digest = Sha256::digest(key_of(unit).as_bytes());
    let mut head = [0_u8; 8];
    head.copy_from_slice(&digest[..8]);
    (u64::from_le_bytes(head) % u64::from(count.max(1))) as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_are_checked_and_parsed() {
        assert_eq!(Shard::parse(" 1 / 4"), Ok(Shard { index: 1, count: 4 }));
        assert_eq!(Shard::new(0, 0), Err(ShardError::NoShards));
        assert_eq!(Shard::parse("1/0"), Err(ShardError::NoShards));
        assert_eq!(
            Shard::parse("4/4"),
            Err(ShardError::IndexPastCount { index: 4, count: 4 })
        );
        for text in ["4", "a/4", "1/-2", "1/4/8"] {
            assert!(
                matches!(Shard::parse(text), Err(ShardError::NotIndexOfCount { text: t }) if t == text),
                "{text}"
            );
        }
        assert_eq!(
            ShardError::IndexPastCount { index: 4, count: 4 }.to_string(),
            "shard index 4 is not below the shard count 4 (indices are 0-based)"
        );
    }
}
