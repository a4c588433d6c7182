//! What every episode of a dataset shares: [`DatasetConfig`] and its cameras, the `info.json`
//! features it makes, its checks ([`ConfigError`]), and the config read back from an existing
//! dataset ([`LayoutMismatch`] when grifdata did not write that layout).

use indexmap::IndexMap;

use crate::error::{ConfigError, LayoutMismatch};
use crate::info::{Feature, Info};
use crate::layout::{self, columns};

/// One camera stream of the dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraSpec {
    /// Camera name; the column is `observation.images.<name>`.
    pub name: String,
    /// Frame width in pixels.
    pub width_px: u32,
    /// Frame height in pixels.
    pub height_px: u32,
}

/// The names of the 7 end-effector components GRIF uses for state and action.
#[must_use]
pub fn end_effector_axis_names() -> Vec<String> {
    ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect()
}

/// What every episode of a dataset has in common.
#[derive(Debug, Clone)]
pub struct DatasetConfig {
    /// Control rate in frames per second.
    pub fps: u32,
    /// Robot name stored in `info.json`.
    pub robot_type: Option<String>,
    /// Camera streams, in column order.
    pub cameras: Vec<CameraSpec>,
    /// Names of the state components.
    pub state_names: Vec<String>,
    /// Names of the action components.
    pub action_names: Vec<String>,
    /// A data file is closed after it passes this size.
    pub data_file_size_mb: u64,
    /// Files per chunk directory.
    pub chunks_size: u64,
}

impl DatasetConfig {
    /// A config with 7-D end-effector state and action and LeRobot's file-size defaults.
    #[must_use]
    pub fn new(fps: u32, cameras: Vec<CameraSpec>) -> Self {
        Self {
            fps,
            robot_type: None,
            cameras,
            state_names: end_effector_axis_names(),
            action_names: end_effector_axis_names(),
            data_file_size_mb: layout::DEFAULT_DATA_FILES_SIZE_MB,
            chunks_size: layout::DEFAULT_CHUNKS_SIZE,
        }
    }

    /// The `info.json` features: cameras, state, action, `next.done`, then LeRobot's defaults.
    #[must_use]
    pub fn features(&self) -> IndexMap<String, Feature> {
        let mut features = IndexMap::new();
        for camera in &self.cameras {
            features.insert(
                format!("{}{}", columns::IMAGE_PREFIX, camera.name),
                Feature::image(camera.height_px, camera.width_px),
            );
        }
        features.insert(
            columns::STATE.to_owned(),
            Feature::vector(&self.state_names),
        );
        features.insert(
            columns::ACTION.to_owned(),
            Feature::vector(&self.action_names),
        );
        features.insert(columns::DONE.to_owned(), Feature::scalar("bool"));
        features.insert(columns::TIMESTAMP.to_owned(), Feature::scalar("float32"));
        for name in [
            columns::FRAME_INDEX,
            columns::EPISODE_INDEX,
            columns::INDEX,
            columns::TASK_INDEX,
        ] {
            features.insert(name.to_owned(), Feature::scalar("int64"));
        }
        features
    }

    /// The config that reproduces an existing dataset's layout (for appending).
    pub fn from_info(info: &Info) -> Result<Self, LayoutMismatch> {
        let mut cameras = Vec::new();
        for (name, feature) in info.cameras() {
            if feature.dtype != "image" {
                return Err(LayoutMismatch::CameraNotImage {
                    camera: name.to_owned(),
                    dtype: feature.dtype.clone(),
                });
            }
            let (Some(&h), Some(&w)) = (feature.shape.first(), feature.shape.get(1)) else {
                return Err(LayoutMismatch::CameraShape {
                    camera: name.to_owned(),
                    shape: feature.shape.clone(),
                });
            };
            cameras.push(CameraSpec {
                name: name.to_owned(),
                width_px: w as u32,
                height_px: h as u32,
            });
        }
        let names = |column: &str| -> Result<Vec<String>, LayoutMismatch> {
            info.features
                .get(column)
                .and_then(|f| f.names.clone())
                .ok_or_else(|| LayoutMismatch::NoComponentNames {
                    column: column.to_owned(),
                })
        };
        let config = Self {
            fps: info.fps,
            robot_type: info.robot_type.clone(),
            cameras,
            state_names: names(columns::STATE)?,
            action_names: names(columns::ACTION)?,
            data_file_size_mb: info.data_files_size_in_mb,
            chunks_size: info.chunks_size,
        };
        if config.features() != info.features {
            return Err(LayoutMismatch::ForeignFeatures);
        }
        Ok(config)
    }

    /// Whether a dataset can be written with this config.
    pub(super) fn check(&self) -> Result<(), ConfigError> {
        if self.fps == 0 {
            return Err(ConfigError::ZeroFps);
        }
        if self.state_names.is_empty() || self.action_names.is_empty() {
            return Err(ConfigError::NoComponents);
        }
        for camera in &self.cameras {
            if camera.name.is_empty() || camera.name.contains(['/', '.', ' ']) {
                return Err(ConfigError::BadCameraName {
                    name: camera.name.clone(),
                });
            }
            if camera.width_px == 0 || camera.height_px == 0 {
                return Err(ConfigError::ZeroImageSize {
                    camera: camera.name.clone(),
                });
            }
        }
        if self.chunks_size == 0 || self.data_file_size_mb == 0 {
            return Err(ConfigError::ZeroFileLayout);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> DatasetConfig {
        DatasetConfig::new(
            5,
            vec![CameraSpec {
                name: "front".into(),
                width_px: 32,
                height_px: 24,
            }],
        )
    }

    fn info(config: &DatasetConfig) -> Info {
        Info {
            codebase_version: layout::CODEBASE_VERSION.to_owned(),
            robot_type: Some("arm".into()),
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: 7,
            data_files_size_in_mb: 3,
            video_files_size_in_mb: layout::DEFAULT_VIDEO_FILES_SIZE_MB,
            fps: config.fps,
            splits: IndexMap::new(),
            data_path: layout::DATA_PATH_TEMPLATE.to_owned(),
            video_path: None,
            features: config.features(),
        }
    }

    #[test]
    fn bad_configs_are_refused_with_the_reason() {
        assert_eq!(config().check(), Ok(()));
        let with = |change: &dyn Fn(&mut DatasetConfig)| {
            let mut config = config();
            change(&mut config);
            config.check().unwrap_err()
        };
        assert_eq!(with(&|c| c.fps = 0), ConfigError::ZeroFps);
        assert_eq!(with(&|c| c.action_names.clear()), ConfigError::NoComponents);
        let error = with(&|c| c.cameras[0].name = "a/b".into());
        assert_eq!(error, ConfigError::BadCameraName { name: "a/b".into() });
        assert_eq!(
            error.to_string(),
            r#"camera name "a/b" must be non-empty without '/', '.' or spaces"#
        );
        let error = with(&|c| c.cameras[0].height_px = 0);
        assert_eq!(error.to_string(), "camera front has a zero image size");
        assert_eq!(with(&|c| c.chunks_size = 0), ConfigError::ZeroFileLayout);
    }

    #[test]
    fn from_info_rebuilds_the_config_or_names_the_mismatch() {
        let written = DatasetConfig {
            robot_type: Some("arm".into()),
            chunks_size: 7,
            data_file_size_mb: 3,
            ..config()
        };
        let read = DatasetConfig::from_info(&info(&written)).unwrap();
        assert_eq!(read.cameras, written.cameras);
        assert_eq!(read.features(), written.features());
        assert_eq!(
            (
                read.robot_type.as_deref(),
                read.chunks_size,
                read.data_file_size_mb
            ),
            (Some("arm"), 7, 3)
        );

        let mut video = info(&written);
        video.features[0].dtype = "video".into();
        let error = DatasetConfig::from_info(&video).unwrap_err();
        assert_eq!(
            error.to_string(),
            "camera front is stored as video, grifdata appends only to image columns"
        );
        let mut flat = info(&written);
        flat.features[0].shape = vec![24];
        assert_eq!(
            DatasetConfig::from_info(&flat).unwrap_err().to_string(),
            "camera front has shape [24]"
        );
        let mut unnamed = info(&written);
        unnamed.features[columns::STATE].names = None;
        assert_eq!(
            DatasetConfig::from_info(&unnamed).unwrap_err(),
            LayoutMismatch::NoComponentNames {
                column: columns::STATE.to_owned()
            }
        );
        let mut foreign = info(&written);
        foreign
            .features
            .insert("observation.extra".into(), Feature::scalar("float32"));
        assert_eq!(
            DatasetConfig::from_info(&foreign).unwrap_err(),
            LayoutMismatch::ForeignFeatures
        );
    }
}
