//! The facts `grifdata info` shows, gathered from metadata only (no frame is read).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use crate::error::{FormatError, Result};
use crate::layout::{self, columns};
use crate::reader::Dataset;

/// One camera stream.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CameraSummary {
    /// Camera name.
    pub name: String,
    /// Frame width in pixels.
    pub width_px: u64,
    /// Frame height in pixels.
    pub height_px: u64,
}

/// The split as `info` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SplitInfo {
    /// Seed.
    pub seed: u64,
    /// Unit of holding out.
    pub holdout_by: String,
    /// Held-out episodes.
    pub heldout: u64,
    /// Labeled training episodes.
    pub train_labeled: u64,
    /// Unlabeled episodes.
    pub unlabeled: u64,
    /// Budgets and their sizes.
    pub budgets: Vec<u64>,
    /// Held-out episodes per scene.
    pub heldout_per_scene: BTreeMap<String, u64>,
    /// False when episodes were added after the split.
    pub current: bool,
}

/// A human- and machine-readable overview of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetSummary {
    /// Dataset root.
    pub path: PathBuf,
    /// LeRobot codebase version.
    pub codebase_version: String,
    /// Robot name, if recorded.
    pub robot_type: Option<String>,
    /// Control rate.
    pub fps: u32,
    /// Number of episodes.
    pub episodes: u64,
    /// Number of frames.
    pub frames: u64,
    /// Frames divided by fps.
    pub duration_secs: f64,
    /// Episodes with an instruction.
    pub labeled_episodes: u64,
    /// Episodes without one.
    pub unlabeled_episodes: u64,
    /// Distinct instructions (the unlabeled task not counted).
    pub distinct_instructions: u64,
    /// Camera streams in column order.
    pub cameras: Vec<CameraSummary>,
    /// State vector length.
    pub state_dim: u64,
    /// Action vector length.
    pub action_dim: u64,
    /// Episodes per scene id, sorted by id (`unknown` when no scene was recorded).
    pub scenes: BTreeMap<String, u64>,
    /// Episodes per source kind, sorted by kind.
    pub source_kinds: BTreeMap<String, u64>,
    /// Distinct source files.
    pub sources: u64,
    /// Instructions that have paraphrases (`grifdata augment`).
    pub paraphrased_instructions: u64,
    /// Paraphrases in all.
    pub paraphrases: u64,
    /// Providers and models that wrote them, `provider/model`, sorted.
    pub paraphrase_sources: Vec<String>,
    /// Instructions by how many paraphrases they have (`count -> instructions`); the
    /// instructions of the dataset without any count under 0.
    pub paraphrase_coverage: BTreeMap<u64, u64>,
    /// The split (`grifdata split`), if any.
    pub split: Option<SplitInfo>,
    /// Number of data files.
    pub data_files: u64,
    /// Whether grifdata's manifest is present.
    pub has_manifest: bool,
    /// Bytes of all files.
    pub size_on_disk_bytes: u64,
}

impl DatasetSummary {
    /// Summarizes an opened dataset.
    #[allow(clippy::too_many_lines, reason = "one field after another")]
    pub fn of(dataset: &Dataset) -> Result<Self> {
        let info = &dataset.info;
        let dim = |name: &str| info.features.get(name).map_or(0, |f| f.components() as u64);
        let cameras = info
            .cameras()
            .into_iter()
            .map(|(name, feature)| CameraSummary {
                name: name.to_owned(),
                width_px: feature.shape.get(1).copied().unwrap_or(0),
                height_px: feature.shape.first().copied().unwrap_or(0),
            })
            .collect();
        let mut scenes = BTreeMap::new();
        let mut source_kinds = BTreeMap::new();
        let (labeled, sources) = if let Some(manifest) = &dataset.manifest {
            for episode in &manifest.episodes {
                let scene = episode
                    .provenance
                    .scene_id
                    .clone()
                    .unwrap_or_else(|| "unknown".into());
                *scenes.entry(scene).or_insert(0) += 1;
                *source_kinds
                    .entry(episode.provenance.source_kind.as_str().to_owned())
                    .or_insert(0) += 1;
            }
            (
                manifest.episodes.iter().filter(|e| e.is_labeled()).count() as u64,
                manifest.sources.len() as u64,
            )
        } else {
            let labeled = dataset
                .episodes
                .iter()
                .filter(|e| e.tasks.iter().any(|t| t != layout::UNLABELED_TASK))
                .count();
            (labeled as u64, 0)
        };
        let episodes = dataset.episodes.len() as u64;
        let data_files = dataset.data_file_rows()?;
        let rows: u64 = data_files.iter().map(|(_, rows)| rows).sum();
        if rows != info.total_frames {
            return Err(FormatError::Invalid {
                message: format!(
                    "total_frames is {} but the data files hold {rows} rows; run `grifdata validate` for details",
                    info.total_frames
                ),
                path: dataset.root.join(layout::INFO_PATH),
            });
        }
        let paraphrases = crate::paraphrases::read_paraphrases(&dataset.root)?.unwrap_or_default();
        let instructions_with_paraphrases: std::collections::BTreeSet<&str> =
            paraphrases.iter().map(|p| p.instruction.as_str()).collect();
        let mut per_instruction: BTreeMap<&str, u64> = BTreeMap::new();
        for p in &paraphrases {
            *per_instruction.entry(p.instruction.as_str()).or_default() += 1;
        }
        let mut paraphrase_coverage: BTreeMap<u64, u64> = BTreeMap::new();
        for count in per_instruction.values() {
            *paraphrase_coverage.entry(*count).or_default() += 1;
        }
        let paraphrase_sources: std::collections::BTreeSet<String> = paraphrases
            .iter()
            .map(|p| format!("{}/{}", p.provider, p.model))
            .collect();
        let split = match (
            crate::splits::read_splits(&dataset.root)?,
            &dataset.manifest,
        ) {
            (Some(table), Some(manifest)) => {
                let scene_of: std::collections::HashMap<&str, String> = manifest
                    .episodes
                    .iter()
                    .map(|e| {
                        (
                            e.provenance.episode_id.as_str(),
                            e.provenance
                                .scene_id
                                .clone()
                                .unwrap_or_else(|| "unknown".into()),
                        )
                    })
                    .collect();
                let mut heldout_per_scene = BTreeMap::new();
                for r in table.rows.iter().filter(|r| r.heldout) {
                    let scene = scene_of
                        .get(r.episode_id.as_str())
                        .cloned()
                        .unwrap_or_else(|| "unknown".into());
                    *heldout_per_scene.entry(scene).or_insert(0) += 1;
                }
                Some(SplitInfo {
                    seed: table.params.seed,
                    holdout_by: table.params.holdout_by.clone(),
                    heldout: table.rows.iter().filter(|r| r.heldout).count() as u64,
                    train_labeled: table
                        .rows
                        .iter()
                        .filter(|r| r.labeled && !r.heldout)
                        .count() as u64,
                    unlabeled: table.rows.iter().filter(|r| !r.labeled).count() as u64,
                    budgets: table.params.budgets.clone(),
                    heldout_per_scene,
                    current: table.rows.len() == manifest.episodes.len(),
                })
            }
            _ => None,
        };
        Ok(Self {
            split,
            paraphrased_instructions: instructions_with_paraphrases.len() as u64,
            paraphrases: paraphrases.len() as u64,
            paraphrase_sources: paraphrase_sources.into_iter().collect(),
            paraphrase_coverage,
            data_files: data_files.len() as u64,
            path: dataset.root.clone(),
            codebase_version: info.codebase_version.clone(),
            robot_type: info.robot_type.clone(),
            fps: info.fps,
            episodes,
            frames: info.total_frames,
            duration_secs: info.total_frames as f64 / f64::from(info.fps.max(1)),
            labeled_episodes: labeled,
            unlabeled_episodes: episodes - labeled.min(episodes),
            distinct_instructions: dataset
                .tasks
                .iter()
                .filter(|t| t.as_str() != layout::UNLABELED_TASK)
                .count() as u64,
            cameras,
            state_dim: dim(columns::STATE),
            action_dim: dim(columns::ACTION),
            scenes,
            source_kinds,
            sources,
            has_manifest: dataset.manifest.is_some(),
            size_on_disk_bytes: dataset.size_on_disk_bytes()?,
        })
    }
}
