//! `meta/info.json`: the LeRobot dataset description (totals, fps, features, path templates).

use std::path::Path;

use indexmap::IndexMap;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::{FormatError, IoContext, Result};
use crate::layout;

/// One column of the dataset as `info.json` declares it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Feature {
    /// A numpy dtype string (`float32`, `int64`, `bool`), or `image`, `video`, `string`.
    pub dtype: String,
    /// Shape of one value: `[7]` for a 7-vector, `[1]` for a scalar, `[H, W, 3]` for an image.
    pub shape: Vec<u64>,
    /// Names of the axes or the vector's components; null for scalars.
    pub names: Option<Vec<String>>,
}

impl Feature {
    /// An RGB image feature of the given size.
    #[must_use]
    pub fn image(height_px: u32, width_px: u32) -> Self {
        Self {
            dtype: "image".to_owned(),
            shape: vec![u64::from(height_px), u64::from(width_px), 3],
            names: Some(vec!["height".into(), "width".into(), "channels".into()]),
        }
    }

    /// A float32 vector whose components have the given names.
    #[must_use]
    pub fn vector(names: &[String]) -> Self {
        Self {
            dtype: "float32".to_owned(),
            shape: vec![names.len() as u64],
            names: Some(names.to_vec()),
        }
    }

    /// A scalar of the given numpy dtype.
    #[must_use]
    pub fn scalar(dtype: &str) -> Self {
        Self {
            dtype: dtype.to_owned(),
            shape: vec![1],
            names: None,
        }
    }

    /// True for `image` and `video` features.
    #[must_use]
    pub fn is_visual(&self) -> bool {
        self.dtype == "image" || self.dtype == "video"
    }

    /// Number of scalar components of one value (1 for scalars, N for vectors, 3 channels for images).
    #[must_use]
    pub fn components(&self) -> usize {
        if self.is_visual() {
            3
        } else {
            self.shape.iter().product::<u64>() as usize
        }
    }
}

/// The content of `meta/info.json`, keys in the order lerobot 0.4.4 writes them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Info {
    /// Always `v3.0` for datasets this crate writes.
    pub codebase_version: String,
    /// Free-form robot name, e.g. `widowx`.
    pub robot_type: Option<String>,
    /// Number of episodes.
    pub total_episodes: u64,
    /// Number of frames (rows of all data files).
    pub total_frames: u64,
    /// Number of rows of `meta/tasks.parquet`, the unlabeled task included.
    pub total_tasks: u64,
    /// Files per chunk directory.
    pub chunks_size: u64,
    /// Size after which a data file is closed, in megabytes.
    pub data_files_size_in_mb: u64,
    /// Size after which a video file is closed, in megabytes (unused: no video).
    pub video_files_size_in_mb: u64,
    /// Control rate: frames per second.
    pub fps: u32,
    /// Named episode ranges, e.g. `{"train": "0:N"}`.
    pub splits: IndexMap<String, String>,
    /// Template of data file paths.
    pub data_path: String,
    /// Template of video file paths; null without video.
    pub video_path: Option<String>,
    /// Columns in file order.
    pub features: IndexMap<String, Feature>,
}

impl Info {
    /// Reads and parses `meta/info.json` under `root`.
    pub fn read(root: &Path) -> Result<Self> {
        let path = root.join(layout::INFO_PATH);
        let bytes = std::fs::read(&path).io_context("read", &path)?;
        serde_json::from_slice(&bytes).map_err(|cause| FormatError::Json { path, cause })
    }

    /// Serializes like Python's `json.dump(indent=4)`, which is what lerobot writes.
    #[must_use]
    pub fn to_json_bytes(&self) -> Vec<u8> {
        to_json_indent4(self)
    }

    /// Camera names (the part after `observation.images.`), in column order.
    #[must_use]
    pub fn cameras(&self) -> Vec<(&str, &Feature)> {
        self.features
            .iter()
            .filter_map(|(key, feature)| {
                key.strip_prefix(layout::columns::IMAGE_PREFIX)
                    .filter(|_| feature.is_visual())
                    .map(|camera| (camera, feature))
            })
            .collect()
    }
}

/// Serializes any value with 4-space indentation (Python `json.dump(indent=4)`).
pub(crate) fn to_json_indent4<T: Serialize>(value: &T) -> Vec<u8> {
    let mut out = Vec::new();
    let formatter = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut serializer = serde_json::Serializer::with_formatter(&mut out, formatter);
    // Reason: serializing plain data structs with string keys into a Vec cannot fail.
    #[allow(clippy::expect_used)]
    value
        .serialize(&mut serializer)
        .expect("serializing to memory cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_lerobot_reference_info() {
        let root = grifdata_testdata::path("lerobot_v30_reference");
        let info = Info::read(&root).unwrap();
        assert_eq!(info.codebase_version, "v3.0");
        assert_eq!(info.total_frames, 31);
        assert_eq!(info.cameras().len(), 1);
        assert_eq!(info.cameras()[0].0, "cam0");
        assert_eq!(info.features["observation.state"].components(), 7);
        // Round trip keeps the key order lerobot wrote.
        let text = String::from_utf8(info.to_json_bytes()).unwrap();
        let original = std::fs::read_to_string(root.join(layout::INFO_PATH)).unwrap();
        assert_eq!(text, original);
    }
}
