//! Where every file of a dataset lives, and the constants of the LeRobot v3.0 layout.

use std::path::{Path, PathBuf};

/// The LeRobot codebase version this crate writes and reads.
pub const CODEBASE_VERSION: &str = "v3.0";
/// Data files per chunk directory (LeRobot's default).
pub const DEFAULT_CHUNKS_SIZE: u64 = 1000;
/// A data file is closed once it passes this many megabytes (LeRobot's default).
pub const DEFAULT_DATA_FILES_SIZE_MB: u64 = 100;
/// Declared for compatibility; grifdata writes no video.
pub const DEFAULT_VIDEO_FILES_SIZE_MB: u64 = 200;
/// Template of data file paths, as stored in `info.json`.
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// The task string of unlabeled episodes. LeRobot has no other marker for "no
/// instruction" and accepts the empty string as an ordinary task (it rejects null).
pub const UNLABELED_TASK: &str = "";
/// Episode metadata rows per row group. LeRobot buffers 10, but each row group of this
/// ~90-column table keeps ~90 column-chunk records in the writer until the file closes, so
/// small groups make writer memory grow with the episode count; readers accept any size.
pub const EPISODES_PER_ROW_GROUP: usize = 1000;
/// Episode metadata rows per episode-table file, which bounds the footer the writer holds.
pub const EPISODES_PER_FILE: u64 = 10_000;
/// Name of the file that marks a dataset directory as still being written.
pub const INCOMPLETE_MARKER: &str = ".grif-incomplete";

/// Relative path of `meta/info.json`.
pub const INFO_PATH: &str = "meta/info.json";
/// Relative path of `meta/stats.json`.
pub const STATS_PATH: &str = "meta/stats.json";
/// Relative path of `meta/tasks.parquet`.
pub const TASKS_PATH: &str = "meta/tasks.parquet";
/// Relative path of grifdata's manifest.
pub const MANIFEST_PATH: &str = "meta/grif/manifest.json";
/// Relative path of the per-camera pixel histograms behind the image statistics, kept so that
/// an append can extend `stats.json` exactly without decoding every stored image again.
pub const IMAGE_HISTOGRAMS_PATH: &str = "meta/grif/image_histograms.json";

/// Column names every frame has.
pub mod columns {
    /// Seconds since the episode's first frame, float32.
    pub const TIMESTAMP: &str = "timestamp";
    /// Frame number within the episode, from 0.
    pub const FRAME_INDEX: &str = "frame_index";
    /// Episode number within the dataset, from 0.
    pub const EPISODE_INDEX: &str = "episode_index";
    /// Global frame number, gapless over the dataset.
    pub const INDEX: &str = "index";
    /// Row of `meta/tasks.parquet`.
    pub const TASK_INDEX: &str = "task_index";
    /// Robot state vector.
    pub const STATE: &str = "observation.state";
    /// Action vector.
    pub const ACTION: &str = "action";
    /// True on the last frame of an episode.
    pub const DONE: &str = "next.done";
    /// Prefix of camera columns: `observation.images.<camera>`.
    pub const IMAGE_PREFIX: &str = "observation.images.";
}

/// Relative path of data file `file_index` in chunk `chunk_index`.
#[must_use]
pub fn data_file(chunk_index: u64, file_index: u64) -> PathBuf {
    PathBuf::from(format!(
        "data/chunk-{chunk_index:03}/file-{file_index:03}.parquet"
    ))
}

/// Relative path of episode metadata file `file_index` in chunk `chunk_index`.
#[must_use]
pub fn episodes_file(chunk_index: u64, file_index: u64) -> PathBuf {
    PathBuf::from(format!(
        "meta/episodes/chunk-{chunk_index:03}/file-{file_index:03}.parquet"
    ))
}

/// Bytes of the files under `dir` that this write made: a file hard-linked from the dataset
/// being appended to (more than one link) is not counted.
#[must_use]
pub fn tree_size(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .filter_map(Result::ok)
        .map(|entry| {
            let path = entry.path();
            match std::fs::symlink_metadata(&path) {
                Ok(m) if m.is_dir() => tree_size(&path),
                Ok(m) if linked_once(&m) => m.len(),
                _ => 0,
            }
        })
        .sum()
}

fn linked_once(metadata: &std::fs::Metadata) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        metadata.nlink() == 1
    }
    #[cfg(not(unix))]
    {
        let _ = metadata;
        true
    }
}

/// The hidden sibling directory a dataset is written into before it is renamed into place.
#[must_use]
pub fn temporary_sibling(dataset: &Path, suffix: &str) -> PathBuf {
    let name = dataset.file_name().map_or_else(
        || "dataset".to_owned(),
        |n| n.to_string_lossy().into_owned(),
    );
    dataset.with_file_name(format!(".{name}.grif-{suffix}"))
}

/// `(chunk, file)` of `.../chunk-XXX/file-YYY.parquet`, `None` for other paths.
#[must_use]
pub fn chunk_position(path: &Path) -> Option<(u64, u64)> {
    let file = path
        .file_stem()?
        .to_str()?
        .strip_prefix("file-")?
        .parse()
        .ok()?;
    let chunk = path
        .parent()?
        .file_name()?
        .to_str()?
        .strip_prefix("chunk-")?
        .parse()
        .ok()?;
    Some((chunk, file))
}

/// Next (chunk, file) position after `(chunk, file)` given `chunks_size` files per chunk.
#[must_use]
pub fn next_file_position(chunk_index: u64, file_index: u64, chunks_size: u64) -> (u64, u64) {
    if file_index + 1 >= chunks_size {
        (chunk_index + 1, 0)
    } else {
        (chunk_index, file_index + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_follow_the_lerobot_templates() {
        assert_eq!(
            data_file(0, 7),
            PathBuf::from("data/chunk-000/file-007.parquet")
        );
        assert_eq!(
            episodes_file(2, 13),
            PathBuf::from("meta/episodes/chunk-002/file-013.parquet")
        );
        assert_eq!(next_file_position(0, 998, 1000), (0, 999));
        assert_eq!(next_file_position(0, 999, 1000), (1, 0));
    }

    #[test]
    fn temporary_sibling_sits_next_to_the_dataset() {
        let tmp = temporary_sibling(Path::new("/x/out/ds"), "tmp");
        assert_eq!(tmp, PathBuf::from("/x/out/.ds.grif-tmp"));
    }
}
