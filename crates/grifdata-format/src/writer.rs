//! The streaming dataset writer.
//!
//! Episodes arrive one at a time and go straight to Parquet (one row group per episode);
//! statistics are folded into bounded accumulators; provenance records are appended to part
//! files and assembled into `manifest.json` at the end. Memory therefore depends on the
//! largest episode and the number of distinct tasks, not on the number of episodes.
//!
//! Crash safety: everything is written into a hidden sibling directory
//! (`.<name>.grif-tmp`) that holds an [`INCOMPLETE_MARKER`](crate::layout::INCOMPLETE_MARKER)
//! until [`DatasetWriter::finish`] renames it into place. A lock file next to it keeps a
//! second writer out.
//!
//! Appending ([`DatasetWriter::append`]) stages a new version of an existing dataset: its
//! Parquet files are hard-linked into the staging directory (never modified, so sharing them is
//! safe), new episodes go to new files after them, and the small metadata files are rewritten.
//! The old version stays readable until the rename, so an interrupted append loses nothing.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
    StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Schema};
use indexmap::IndexMap;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use crate::error::{FormatError, IoContext, Result};
use crate::image::EncodedImage;
use crate::info::{Feature, Info, to_json_indent4};
use crate::layout::{self, columns};
use crate::manifest::{
    EpisodeRecord, MANIFEST_FORMAT_VERSION, ShardRecord, SourceKind, SourceRange, SourceRecord,
};
use crate::schema::{self, LIST_ELEMENT};
use crate::stats::{FeatureStats, STAT_NAMES, StatsSummary};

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
    pub fn from_info(info: &Info) -> std::result::Result<Self, String> {
        let mut cameras = Vec::new();
        for (name, feature) in info.cameras() {
            if feature.dtype != "image" {
                return Err(format!(
                    "camera {name} is stored as {}, grifdata appends only to image columns",
                    feature.dtype
                ));
            }
            let (Some(&h), Some(&w)) = (feature.shape.first(), feature.shape.get(1)) else {
                return Err(format!("camera {name} has shape {:?}", feature.shape));
            };
            cameras.push(CameraSpec {
                name: name.to_owned(),
                width_px: w as u32,
                height_px: h as u32,
            });
        }
        let names = |column: &str| -> std::result::Result<Vec<String>, String> {
            info.features
                .get(column)
                .and_then(|f| f.names.clone())
                .ok_or_else(|| format!("feature {column} is missing or has no component names"))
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
            return Err(
                "its features differ from the ones grifdata writes (another tool wrote it)".into(),
            );
        }
        Ok(config)
    }

    fn check(&self) -> std::result::Result<(), String> {
        if self.fps == 0 {
            return Err("fps must be at least 1".into());
        }
        if self.state_names.is_empty() || self.action_names.is_empty() {
            return Err("state and action need at least one component each".into());
        }
        for camera in &self.cameras {
            if camera.name.is_empty() || camera.name.contains(['/', '.', ' ']) {
                return Err(format!(
                    "camera name {:?} must be non-empty without '/', '.' or spaces",
                    camera.name
                ));
            }
            if camera.width_px == 0 || camera.height_px == 0 {
                return Err(format!("camera {} has a zero image size", camera.name));
            }
        }
        if self.chunks_size == 0 || self.data_file_size_mb == 0 {
            return Err("chunks_size and data_file_size_mb must be at least 1".into());
        }
        Ok(())
    }
}

/// Provenance of an episode handed to the writer.
#[derive(Debug, Clone)]
pub struct EpisodeMeta {
    /// Stable id, usually [`EpisodeRecord::derive_id`].
    pub episode_id: String,
    /// Index returned by [`DatasetWriter::add_source`].
    pub source: u64,
    /// Part of the source it covers.
    pub range: SourceRange,
    /// Teleop, scripted or synthetic.
    pub source_kind: SourceKind,
    /// Scene id, when known.
    pub scene_id: Option<String>,
    /// Instruction, or `None` for an unlabeled episode.
    pub instruction: Option<String>,
    /// Further phrasings of the instruction written by the annotator (Bridge `lang.txt`).
    pub instruction_variants: Vec<String>,
}

/// One episode's frames, column by column.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    /// Provenance.
    pub meta: EpisodeMeta,
    /// `length * state_dim` values, frame-major.
    pub states: Vec<f32>,
    /// `length * action_dim` values, frame-major.
    pub actions: Vec<f32>,
    /// `images[camera][frame]`, cameras in config order.
    pub images: Vec<Vec<EncodedImage>>,
}

/// What to do when the output path exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExistingOutput {
    /// Fail with [`FormatError::Exists`].
    Refuse,
    /// Replace it, atomically, once the new dataset is complete.
    Replace,
}

/// Totals of a finished dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    /// Final location.
    pub path: PathBuf,
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// Distinct tasks, the unlabeled one included.
    pub tasks: u64,
    /// Data files written.
    pub data_files: u64,
}

struct OpenParquet {
    writer: ArrowWriter<BufWriter<File>>,
    path: PathBuf,
    chunk_index: u64,
    file_index: u64,
}

impl OpenParquet {
    fn create(
        staging: &Path,
        relative: PathBuf,
        chunk_index: u64,
        file_index: u64,
        schema: Arc<Schema>,
        properties: WriterProperties,
    ) -> Result<Self> {
        let path = staging.join(relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).io_context("create directory", parent)?;
        }
        let file = File::create(&path).io_context("create", &path)?;
        let writer = ArrowWriter::try_new(BufWriter::new(file), schema, Some(properties)).map_err(
            |cause| FormatError::Parquet {
                path: path.clone(),
                cause,
            },
        )?;
        Ok(Self {
            writer,
            path,
            chunk_index,
            file_index,
        })
    }

    fn write_row_group(&mut self, batch: &RecordBatch) -> Result<()> {
        let parquet = |cause| FormatError::Parquet {
            path: self.path.clone(),
            cause,
        };
        self.writer.write(batch).map_err(parquet)?;
        self.writer.flush().map_err(parquet)
    }

    fn close(self) -> Result<()> {
        let buffered = self
            .writer
            .into_inner()
            .map_err(|cause| FormatError::Parquet {
                path: self.path.clone(),
                cause,
            })?;
        let file = buffered
            .into_inner()
            .map_err(std::io::IntoInnerError::into_error)
            .io_context("flush", &self.path)?;
        file.sync_all().io_context("sync", &self.path)
    }
}

struct EpisodeRow {
    episode_index: u64,
    task: String,
    length: u64,
    data_chunk_index: u64,
    data_file_index: u64,
    from_index: u64,
    stats: Vec<StatsSummary>,
}

/// Writes one dataset; see the module docs.
pub struct DatasetWriter {
    target: PathBuf,
    staging: PathBuf,
    lock_path: PathBuf,
    _lock: File,
    existing: ExistingOutput,
    config: DatasetConfig,
    features: IndexMap<String, Feature>,
    data_schema: Arc<Schema>,
    episodes_schema: Arc<Schema>,
    data: Option<OpenParquet>,
    next_data_position: (u64, u64),
    data_files: u64,
    episodes: Option<OpenParquet>,
    next_episodes_position: (u64, u64),
    pending_rows: Vec<EpisodeRow>,
    tasks: IndexMap<String, u64>,
    totals: Vec<FeatureStats>,
    total_frames: u64,
    total_episodes: u64,
    sources_part: BufWriter<File>,
    episodes_part: BufWriter<File>,
    source_count: u64,
    shard: Option<ShardRecord>,
    finished: bool,
}

const SOURCES_PART: &str = "meta/grif/.sources.part";
const EPISODES_PART: &str = "meta/grif/.episodes.part";

impl DatasetWriter {
    /// Starts a dataset at `target` (which appears only when [`finish`](Self::finish) succeeds).
    pub fn create(target: &Path, config: DatasetConfig, existing: ExistingOutput) -> Result<Self> {
        config.check().map_err(|message| FormatError::Invalid {
            message: format!("invalid dataset config: {message}"),
            path: target.to_path_buf(),
        })?;
        if existing == ExistingOutput::Refuse && target.exists() {
            return Err(FormatError::Exists {
                path: target.to_path_buf(),
            });
        }
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).io_context("create directory", parent)?;
        }
        let lock_path = layout::temporary_sibling(target, "lock");
        let lock = File::create(&lock_path).io_context("create lock file", &lock_path)?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(FormatError::Locked { path: lock_path });
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).io_context("lock", &lock_path);
            }
        }
        let staging = layout::temporary_sibling(target, "tmp");
        if staging.exists() {
            // Left by a writer that was killed; we hold the lock, so nobody else uses it.
            std::fs::remove_dir_all(&staging).io_context("remove stale directory", &staging)?;
        }
        let grif_dir = staging.join("meta/grif");
        std::fs::create_dir_all(&grif_dir).io_context("create directory", &grif_dir)?;
        let marker = staging.join(layout::INCOMPLETE_MARKER);
        std::fs::write(
            &marker,
            b"written by grifdata; removed when the dataset is complete\n",
        )
        .io_context("write", &marker)?;
        let part = |relative: &str| -> Result<BufWriter<File>> {
            let path = staging.join(relative);
            Ok(BufWriter::new(
                File::create(&path).io_context("create", &path)?,
            ))
        };
        let features = config.features();
        let totals = features.values().map(FeatureStats::for_feature).collect();
        Ok(Self {
            data_schema: Arc::new(schema::data_schema(&features)),
            episodes_schema: Arc::new(schema::episodes_schema(&features)),
            sources_part: part(SOURCES_PART)?,
            episodes_part: part(EPISODES_PART)?,
            target: target.to_path_buf(),
            staging,
            lock_path,
            _lock: lock,
            existing,
            config,
            features,
            data: None,
            next_data_position: (0, 0),
            data_files: 0,
            episodes: None,
            next_episodes_position: (0, 0),
            pending_rows: Vec::new(),
            tasks: IndexMap::new(),
            totals,
            total_frames: 0,
            total_episodes: 0,
            source_count: 0,
            shard: None,
            finished: false,
        })
    }

    /// Opens the complete dataset at `target` for appending: new episodes follow the existing
    /// ones, task indices and sources are kept, and statistics cover old and new frames. The
    /// dataset at `target` is replaced only when [`finish`](Self::finish) succeeds.
    pub fn append(target: &Path) -> Result<Self> {
        let dataset = crate::reader::Dataset::open(target)?;
        let Some(manifest) = dataset.manifest.clone() else {
            return Err(FormatError::Invalid {
                message: "has no meta/grif/manifest.json (it was not written by grifdata), so \
                          new episodes cannot be checked against the old ones; write a new \
                          dataset instead"
                    .into(),
                path: target.to_path_buf(),
            });
        };
        let config =
            DatasetConfig::from_info(&dataset.info).map_err(|message| FormatError::Invalid {
                message: format!("cannot be appended to: {message}"),
                path: target.to_path_buf(),
            })?;
        let mut writer = Self::create(target, config, ExistingOutput::Replace)?;
        writer.adopt(&dataset, &manifest)?;
        Ok(writer)
    }

    /// Takes over the files, totals, tasks and provenance of `dataset`.
    fn adopt(
        &mut self,
        dataset: &crate::reader::Dataset,
        manifest: &crate::manifest::Manifest,
    ) -> Result<()> {
        let root = &dataset.root;
        let rewritten = [
            layout::INFO_PATH,
            layout::STATS_PATH,
            layout::TASKS_PATH,
            layout::MANIFEST_PATH,
            layout::IMAGE_HISTOGRAMS_PATH,
            // New episodes invalidate the split; `grifdata split` makes it again, and
            // existing episodes keep their assignment (it hashes their stable ids).
            crate::splits::SPLITS_PATH,
        ];
        link_tree(root, &self.staging, Path::new(""), &rewritten)?;
        let last_position = |dir: &Path| -> Result<Option<(u64, u64)>> {
            Ok(crate::reader::list_chunked_files(dir)?
                .iter()
                .filter_map(|p| layout::chunk_position(p))
                .max())
        };
        if let Some((chunk, file)) = last_position(&root.join("data"))? {
            self.next_data_position =
                layout::next_file_position(chunk, file, self.config.chunks_size);
        }
        if let Some((chunk, file)) = last_position(&root.join("meta/episodes"))? {
            self.next_episodes_position =
                layout::next_file_position(chunk, file, self.config.chunks_size);
        }
        self.data_files = dataset.data_files()?.len() as u64;
        for (index, task) in dataset.tasks.iter().enumerate() {
            self.tasks.insert(task.clone(), index as u64);
        }
        for source in &manifest.sources {
            self.add_source(source)?;
        }
        self.shard.clone_from(&manifest.shard);
        for record in &manifest.episodes {
            write_json_line(
                &mut self.episodes_part,
                record,
                &self.staging.join(EPISODES_PART),
            )?;
        }
        self.total_episodes = dataset.episodes.len() as u64;
        self.total_frames = dataset.episodes.iter().map(|e| e.length).sum();
        self.adopt_stats(dataset)
    }

    /// Rebuilds the running statistics of the existing frames: numeric features by reading their
    /// columns again (cheap), images from the stored histograms (or, without them, by decoding).
    fn adopt_stats(&mut self, dataset: &crate::reader::Dataset) -> Result<()> {
        let histograms = read_image_histograms(&dataset.root)?;
        let names: Vec<String> = self.features.keys().cloned().collect();
        let mut decode_images = false;
        for (name, total) in names.iter().zip(self.totals.iter_mut()) {
            if let FeatureStats::Image(histogram) = total {
                match histograms.get(name) {
                    Some(stored) => **histogram = stored.clone(),
                    None => decode_images = true,
                }
            }
        }
        for path in dataset.data_files()? {
            for batch in dataset.frames(&path, 1024)? {
                let batch = batch.map_err(|cause| FormatError::Arrow {
                    path: path.clone(),
                    cause,
                })?;
                for (name, total) in names.iter().zip(self.totals.iter_mut()) {
                    let Some(column) = batch.column_by_name(name) else {
                        continue;
                    };
                    match total {
                        FeatureStats::Vector(stats) => {
                            crate::validate::accumulate_numeric(column.as_ref(), stats);
                        }
                        FeatureStats::Image(histogram)
                            if decode_images && !histograms.contains_key(name) =>
                        {
                            accumulate_images(column.as_ref(), histogram, &path)?;
                        }
                        FeatureStats::Image(_) => {}
                    }
                }
            }
        }
        Ok(())
    }

    /// The features this writer produces.
    #[must_use]
    pub fn features(&self) -> &IndexMap<String, Feature> {
        &self.features
    }

    /// The layout this writer produces.
    #[must_use]
    pub fn config(&self) -> &DatasetConfig {
        &self.config
    }

    /// Episodes written so far.
    #[must_use]
    pub fn episodes_written(&self) -> u64 {
        self.total_episodes
    }

    /// Marks the dataset as holding these shards of a sharded ingest (`None`: a whole run).
    pub fn set_shard(&mut self, shard: Option<ShardRecord>) {
        self.shard = shard;
    }

    /// The shards the dataset holds, when it holds part of a sharded ingest.
    #[must_use]
    pub fn shard(&self) -> Option<&ShardRecord> {
        self.shard.as_ref()
    }

    /// Records an input source and returns the index episodes refer to it by.
    ///
    /// # Errors
    /// A failed write ([`FormatError::NoSpace`] when the disk is full).
    pub fn add_source(&mut self, source: &SourceRecord) -> Result<u64> {
        self.add_source_line(source)
            .map_err(|e| e.or_no_space(&self.target, &self.staging))
    }

    fn add_source_line(&mut self, source: &SourceRecord) -> Result<u64> {
        write_json_line(
            &mut self.sources_part,
            source,
            &self.staging.join(SOURCES_PART),
        )?;
        self.source_count += 1;
        Ok(self.source_count - 1)
    }

    fn check_episode(&self, episode: &EpisodeData) -> std::result::Result<u64, String> {
        let state_dim = self.config.state_names.len();
        let action_dim = self.config.action_names.len();
        if episode.states.is_empty() {
            return Err("the episode has no frames; drop it instead of writing it".into());
        }
        if !episode.states.len().is_multiple_of(state_dim) {
            return Err(format!(
                "{} state values are not a whole number of {state_dim}-D states",
                episode.states.len()
            ));
        }
        let length = episode.states.len() / state_dim;
        if episode.actions.len() != length * action_dim {
            return Err(format!(
                "{} action values for {length} frames of {action_dim}-D actions",
                episode.actions.len()
            ));
        }
        if episode.images.len() != self.config.cameras.len() {
            return Err(format!(
                "{} camera streams, the dataset has {}",
                episode.images.len(),
                self.config.cameras.len()
            ));
        }
        for (camera, frames) in self.config.cameras.iter().zip(&episode.images) {
            if frames.len() != length {
                return Err(format!(
                    "camera {} has {} frames, the state has {length}",
                    camera.name,
                    frames.len()
                ));
            }
            if let Some(bad) = frames
                .iter()
                .position(|f| f.width_px != camera.width_px || f.height_px != camera.height_px)
            {
                return Err(format!(
                    "camera {} frame {bad} is {}x{}, the dataset declares {}x{}",
                    camera.name,
                    frames[bad].width_px,
                    frames[bad].height_px,
                    camera.width_px,
                    camera.height_px
                ));
            }
        }
        if episode
            .states
            .iter()
            .chain(&episode.actions)
            .any(|v| !v.is_finite())
        {
            return Err("state or action holds NaN or infinity".into());
        }
        if episode.meta.source >= self.source_count {
            return Err(format!(
                "source {} was never added (add_source first)",
                episode.meta.source
            ));
        }
        Ok(length as u64)
    }

    /// Appends one episode.
    ///
    /// # Errors
    /// A bad episode, or a failed write ([`FormatError::NoSpace`] when the disk is full).
    pub fn write_episode(&mut self, episode: &EpisodeData) -> Result<()> {
        self.write_episode_rows(episode)
            .map_err(|e| e.or_no_space(&self.target, &self.staging))
    }

    fn write_episode_rows(&mut self, episode: &EpisodeData) -> Result<()> {
        let length = self
            .check_episode(episode)
            .map_err(|message| FormatError::BadEpisode {
                episode_id: episode.meta.episode_id.clone(),
                message,
            })?;
        let task = episode
            .meta
            .instruction
            .clone()
            .unwrap_or_else(|| layout::UNLABELED_TASK.to_owned());
        let next_task = self.tasks.len() as u64;
        let task_index = *self.tasks.entry(task.clone()).or_insert(next_task);
        let episode_index = self.total_episodes;
        let from_index = self.total_frames;

        let (batch, episode_stats) =
            self.episode_batch(episode, length, episode_index, from_index, task_index)?;
        if self.data.is_none() {
            let (chunk, file) = self.next_data_position;
            self.data = Some(OpenParquet::create(
                &self.staging,
                layout::data_file(chunk, file),
                chunk,
                file,
                self.data_schema.clone(),
                self.data_properties(),
            )?);
            self.data_files += 1;
        }
        let Some(data) = self.data.as_mut() else {
            unreachable!("opened above")
        };
        data.write_row_group(&batch)?;
        let (data_chunk_index, data_file_index) = (data.chunk_index, data.file_index);
        if data.writer.bytes_written() as u64 >= self.config.data_file_size_mb * 1_000_000 {
            self.roll_data_file()?;
        }

        for (total, part) in self.totals.iter_mut().zip(&episode_stats) {
            total.merge(part);
        }
        self.pending_rows.push(EpisodeRow {
            episode_index,
            task,
            length,
            data_chunk_index,
            data_file_index,
            from_index,
            stats: episode_stats.iter().map(FeatureStats::summary).collect(),
        });
        if self.pending_rows.len() >= layout::EPISODES_PER_ROW_GROUP {
            self.flush_episode_rows()?;
        }
        let record = EpisodeRecord {
            episode_index,
            episode_id: episode.meta.episode_id.clone(),
            source: episode.meta.source,
            range: episode.meta.range.clone(),
            source_kind: episode.meta.source_kind,
            scene_id: episode.meta.scene_id.clone(),
            instruction: episode.meta.instruction.clone(),
            instruction_variants: episode.meta.instruction_variants.clone(),
            length,
        };
        write_json_line(
            &mut self.episodes_part,
            &record,
            &self.staging.join(EPISODES_PART),
        )?;
        self.total_episodes += 1;
        self.total_frames += length;
        Ok(())
    }

    fn data_properties(&self) -> WriterProperties {
        let mut builder = WriterProperties::builder().set_compression(Compression::SNAPPY);
        for camera in &self.config.cameras {
            let bytes = ColumnPath::new(vec![
                format!("{}{}", columns::IMAGE_PREFIX, camera.name),
                "bytes".to_owned(),
            ]);
            // Encoded frames never repeat, and min/max of JPEG bytes help no query: a
            // dictionary attempt and statistics would only cost time and memory.
            builder = builder
                .set_column_dictionary_enabled(bytes.clone(), false)
                .set_column_statistics_enabled(bytes, EnabledStatistics::None);
        }
        builder.build()
    }

    fn roll_data_file(&mut self) -> Result<()> {
        if let Some(data) = self.data.take() {
            self.next_data_position = layout::next_file_position(
                data.chunk_index,
                data.file_index,
                self.config.chunks_size,
            );
            data.close()?;
        }
        Ok(())
    }

    fn episode_batch(
        &self,
        episode: &EpisodeData,
        length: u64,
        episode_index: u64,
        from_index: u64,
        task_index: u64,
    ) -> Result<(RecordBatch, Vec<FeatureStats>)> {
        let n = length as usize;
        let fps = self.config.fps;
        let mut stats: Vec<FeatureStats> = self
            .features
            .values()
            .map(FeatureStats::for_feature)
            .collect();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(self.features.len());
        let mut stat_slot = 0;
        for frames in &episode.images {
            let bytes = BinaryArray::from_iter_values(frames.iter().map(|f| f.bytes.as_slice()));
            let paths = StringArray::new_null(n);
            columns.push(Arc::new(StructArray::new(
                schema::image_struct_fields(),
                vec![Arc::new(bytes), Arc::new(paths)],
                None,
            )));
            if let FeatureStats::Image(histogram) = &mut stats[stat_slot] {
                for frame in frames {
                    histogram.merge(&frame.histogram);
                }
            }
            stat_slot += 1;
        }
        for values in [&episode.states, &episode.actions] {
            let dim = values.len() / n;
            columns.push(Arc::new(FixedSizeListArray::new(
                Arc::new(Field::new(LIST_ELEMENT, DataType::Float32, true)),
                dim as i32,
                Arc::new(Float32Array::from(values.clone())),
                None,
            )));
            if let FeatureStats::Vector(v) = &mut stats[stat_slot] {
                let mut row = vec![0.0; dim];
                for frame in values.chunks_exact(dim) {
                    for (slot, value) in row.iter_mut().zip(frame) {
                        *slot = f64::from(*value);
                    }
                    v.push(&row);
                }
            }
            stat_slot += 1;
        }
        let done: Vec<bool> = (0..n).map(|i| i + 1 == n).collect();
        let timestamps: Vec<f32> = (0..n).map(|i| i as f32 / fps as f32).collect();
        let frame_index: Vec<i64> = (0..n as i64).collect();
        let index: Vec<i64> = (0..n as i64).map(|i| i + from_index as i64).collect();
        let scalar_columns: [(ArrayRef, Vec<f64>); 6] = [
            (
                Arc::new(BooleanArray::from(done.clone())),
                done.iter().map(|d| f64::from(u8::from(*d))).collect(),
            ),
            (
                Arc::new(Float32Array::from(timestamps.clone())),
                timestamps.iter().map(|t| f64::from(*t)).collect(),
            ),
            (
                Arc::new(Int64Array::from(frame_index.clone())),
                frame_index.iter().map(|v| *v as f64).collect(),
            ),
            (
                Arc::new(Int64Array::from(vec![episode_index as i64; n])),
                vec![episode_index as f64; n],
            ),
            (
                Arc::new(Int64Array::from(index.clone())),
                index.iter().map(|v| *v as f64).collect(),
            ),
            (
                Arc::new(Int64Array::from(vec![task_index as i64; n])),
                vec![task_index as f64; n],
            ),
        ];
        for (column, values) in scalar_columns {
            columns.push(column);
            if let FeatureStats::Vector(v) = &mut stats[stat_slot] {
                for value in values {
                    v.push(&[value]);
                }
            }
            stat_slot += 1;
        }
        let batch = RecordBatch::try_new(self.data_schema.clone(), columns).map_err(|cause| {
            FormatError::Arrow {
                path: self.staging.clone(),
                cause,
            }
        })?;
        Ok((batch, stats))
    }

    fn flush_episode_rows(&mut self) -> Result<()> {
        if self.pending_rows.is_empty() {
            return Ok(());
        }
        if self.episodes.is_none() {
            let (chunk, file) = self.next_episodes_position;
            let properties = WriterProperties::builder()
                .set_compression(Compression::SNAPPY)
                .build();
            self.episodes = Some(OpenParquet::create(
                &self.staging,
                layout::episodes_file(chunk, file),
                chunk,
                file,
                self.episodes_schema.clone(),
                properties,
            )?);
        }
        let Some(episodes) = self.episodes.as_mut() else {
            unreachable!("opened above")
        };
        let rows = std::mem::take(&mut self.pending_rows);
        let batch = episode_rows_batch(
            &rows,
            &self.features,
            &self.episodes_schema,
            (episodes.chunk_index, episodes.file_index),
        )
        .map_err(|cause| FormatError::Arrow {
            path: episodes.path.clone(),
            cause,
        })?;
        episodes.write_row_group(&batch)?;
        let rows_in_file = episodes
            .writer
            .flushed_row_groups()
            .iter()
            .map(parquet::file::metadata::RowGroupMetaData::num_rows)
            .sum::<i64>();
        if (rows_in_file as u64 >= layout::EPISODES_PER_FILE
            || episodes.writer.bytes_written() as u64 >= self.config.data_file_size_mb * 1_000_000)
            && let Some(done) = self.episodes.take()
        {
            self.next_episodes_position = layout::next_file_position(
                done.chunk_index,
                done.file_index,
                self.config.chunks_size,
            );
            done.close()?;
        }
        Ok(())
    }

    /// Completes the dataset and moves it into place. Until this returns, `target` is untouched.
    ///
    /// # Errors
    /// A failed write ([`FormatError::NoSpace`] when the disk is full); the target is then
    /// as it was.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.complete()
            .map_err(|e| e.or_no_space(&self.target, &self.staging))
    }

    fn complete(&mut self) -> Result<WriteSummary> {
        self.roll_data_file()?;
        self.flush_episode_rows()?;
        if let Some(episodes) = self.episodes.take() {
            episodes.close()?;
        }
        self.write_tasks()?;
        self.write_stats()?;
        self.write_image_histograms()?;
        self.write_info()?;
        self.write_manifest()?;
        let marker = self.staging.join(layout::INCOMPLETE_MARKER);
        std::fs::remove_file(&marker).io_context("remove", &marker)?;
        if self.target.exists() {
            if self.existing == ExistingOutput::Refuse {
                return Err(FormatError::Exists {
                    path: self.target.clone(),
                });
            }
            let old = layout::temporary_sibling(&self.target, "old");
            if old.exists() {
                std::fs::remove_dir_all(&old).io_context("remove", &old)?;
            }
            std::fs::rename(&self.target, &old).io_context("move aside", &self.target)?;
            std::fs::rename(&self.staging, &self.target)
                .io_context("rename into place", &self.staging)?;
            std::fs::remove_dir_all(&old).io_context("remove", &old)?;
        } else {
            std::fs::rename(&self.staging, &self.target)
                .io_context("rename into place", &self.staging)?;
        }
        self.finished = true;
        let _ = std::fs::remove_file(&self.lock_path);
        Ok(WriteSummary {
            path: self.target.clone(),
            episodes: self.total_episodes,
            frames: self.total_frames,
            tasks: self.tasks.len() as u64,
            data_files: self.data_files,
        })
    }

    fn write_tasks(&self) -> Result<()> {
        let path = self.staging.join(layout::TASKS_PATH);
        let schema = Arc::new(schema::tasks_schema());
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from_iter_values(
                    self.tasks.values().map(|i| *i as i64),
                )),
                Arc::new(StringArray::from_iter_values(self.tasks.keys())),
            ],
        )
        .map_err(|cause| FormatError::Arrow {
            path: path.clone(),
            cause,
        })?;
        let properties = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let mut file = OpenParquet::create(
            &self.staging,
            PathBuf::from(layout::TASKS_PATH),
            0,
            0,
            schema,
            properties,
        )?;
        file.write_row_group(&batch)?;
        file.close()
    }

    fn write_image_histograms(&self) -> Result<()> {
        let mut object = serde_json::Map::new();
        for (name, total) in self.features.keys().zip(&self.totals) {
            if let FeatureStats::Image(histogram) = total {
                object.insert(
                    name.clone(),
                    serde_json::json!({
                        "images": histogram.images,
                        "bins": histogram.bins.iter().map(|c| c.to_vec()).collect::<Vec<_>>(),
                    }),
                );
            }
        }
        let path = self.staging.join(layout::IMAGE_HISTOGRAMS_PATH);
        std::fs::write(
            &path,
            serde_json::to_vec(&serde_json::Value::Object(object)).unwrap_or_default(),
        )
        .io_context("write", &path)
    }

    fn write_stats(&self) -> Result<()> {
        let mut object = serde_json::Map::new();
        for (name, total) in self.features.keys().zip(&self.totals) {
            object.insert(name.clone(), total.summary().to_json());
        }
        let path = self.staging.join(layout::STATS_PATH);
        std::fs::write(&path, to_json_indent4(&serde_json::Value::Object(object)))
            .io_context("write", &path)
    }

    fn write_info(&self) -> Result<()> {
        let info = Info {
            codebase_version: layout::CODEBASE_VERSION.to_owned(),
            robot_type: self.config.robot_type.clone(),
            total_episodes: self.total_episodes,
            total_frames: self.total_frames,
            total_tasks: self.tasks.len() as u64,
            chunks_size: self.config.chunks_size,
            data_files_size_in_mb: self.config.data_file_size_mb,
            video_files_size_in_mb: layout::DEFAULT_VIDEO_FILES_SIZE_MB,
            fps: self.config.fps,
            splits: IndexMap::from([("train".to_owned(), format!("0:{}", self.total_episodes))]),
            data_path: layout::DATA_PATH_TEMPLATE.to_owned(),
            video_path: None,
            features: self.features.clone(),
        };
        let path = self.staging.join(layout::INFO_PATH);
        std::fs::write(&path, info.to_json_bytes()).io_context("write", &path)
    }

    /// Streams the part files into one JSON document without loading them.
    fn write_manifest(&mut self) -> Result<()> {
        let sources_path = self.staging.join(SOURCES_PART);
        let episodes_path = self.staging.join(EPISODES_PART);
        self.sources_part
            .flush()
            .io_context("flush", &sources_path)?;
        self.episodes_part
            .flush()
            .io_context("flush", &episodes_path)?;
        let path = self.staging.join(layout::MANIFEST_PATH);
        let mut out = BufWriter::new(File::create(&path).io_context("create", &path)?);
        let header = format!(
            "{{\n  \"format_version\": {MANIFEST_FORMAT_VERSION},\n  \"grifdata_version\": {},\n",
            serde_json::Value::from(env!("CARGO_PKG_VERSION"))
        );
        let shard = self
            .shard
            .as_ref()
            .map(|s| {
                serde_json::to_string(s).map_err(|cause| FormatError::Json {
                    path: path.clone(),
                    cause,
                })
            })
            .transpose()?;
        let mut body = || -> std::io::Result<()> {
            out.write_all(header.as_bytes())?;
            for (key, part, last) in [
                ("sources", &sources_path, false),
                ("episodes", &episodes_path, shard.is_none()),
            ] {
                write!(out, "  \"{key}\": [")?;
                let reader = BufReader::new(File::open(part)?);
                for (i, line) in reader.lines().enumerate() {
                    let separator = if i == 0 { "\n    " } else { ",\n    " };
                    write!(out, "{separator}{}", line?)?;
                }
                write!(out, "\n  ]{}\n", if last { "" } else { "," })?;
            }
            if let Some(shard) = &shard {
                writeln!(out, "  \"shard\": {shard}")?;
            }
            out.write_all(b"}\n")?;
            out.flush()?;
            out.get_ref().sync_all()
        };
        body().io_context("write", &path)?;
        std::fs::remove_file(&sources_path).io_context("remove", &sources_path)?;
        std::fs::remove_file(&episodes_path).io_context("remove", &episodes_path)
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        if !self.finished {
            // An abandoned write (an error upstream) leaves nothing behind; a killed process
            // leaves the staging directory, which the next writer removes.
            let _ = std::fs::remove_dir_all(&self.staging);
            let _ = std::fs::remove_file(&self.lock_path);
        }
    }
}

fn write_json_line<T: serde::Serialize>(
    out: &mut BufWriter<File>,
    value: &T,
    path: &Path,
) -> Result<()> {
    serde_json::to_writer(&mut *out, value).map_err(|cause| FormatError::Json {
        path: path.to_path_buf(),
        cause,
    })?;
    out.write_all(b"\n").io_context("write", path)
}

fn episode_rows_batch(
    rows: &[EpisodeRow],
    features: &IndexMap<String, Feature>,
    schema: &Arc<Schema>,
    (meta_chunk, meta_file): (u64, u64),
) -> std::result::Result<RecordBatch, arrow_schema::ArrowError> {
    let int_column = |f: &dyn Fn(&EpisodeRow) -> u64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| f(r) as i64),
        ))
    };
    let tasks = schema::list_array(
        DataType::Utf8,
        &vec![1; rows.len()],
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.task.as_str()),
        )),
    );
    let mut columns: Vec<ArrayRef> = vec![
        int_column(&|r| r.episode_index),
        Arc::new(tasks),
        int_column(&|r| r.length),
        int_column(&|r| r.data_chunk_index),
        int_column(&|r| r.data_file_index),
        int_column(&|r| r.from_index),
        int_column(&|r| r.from_index + r.length),
    ];
    for (feature_slot, feature) in features.values().enumerate() {
        let summaries: Vec<&StatsSummary> = rows.iter().map(|r| &r.stats[feature_slot]).collect();
        for stat in STAT_NAMES {
            columns.push(schema::stat_column(&summaries, stat, feature.is_visual()));
        }
    }
    columns.push(int_column(&|_| meta_chunk));
    columns.push(int_column(&|_| meta_file));
    RecordBatch::try_new(schema.clone(), columns)
}

/// Hard-links every file under `from/relative` into `to/relative` (copying where links are not
/// supported), except the `skip` paths, which the writer rewrites.
fn link_tree(from: &Path, to: &Path, relative: &Path, skip: &[&str]) -> Result<()> {
    let dir = from.join(relative);
    let mut entries: Vec<_> = std::fs::read_dir(&dir)
        .io_context("list", &dir)?
        .filter_map(std::result::Result::ok)
        .collect();
    entries.sort_by_key(std::fs::DirEntry::file_name);
    for entry in entries {
        let name = entry.file_name();
        let rel = relative.join(&name);
        let rel_text = rel.to_string_lossy().replace('\\', "/");
        if skip.contains(&rel_text.as_str()) || name == layout::INCOMPLETE_MARKER {
            continue;
        }
        let source = from.join(&rel);
        let target = to.join(&rel);
        if entry.file_type().io_context("inspect", &source)?.is_dir() {
            std::fs::create_dir_all(&target).io_context("create directory", &target)?;
            link_tree(from, to, &rel, skip)?;
        } else if std::fs::hard_link(&source, &target).is_err() {
            std::fs::copy(&source, &target).io_context("copy", &source)?;
        }
    }
    Ok(())
}

fn read_image_histograms(root: &Path) -> Result<IndexMap<String, crate::stats::ChannelHistogram>> {
    let path = root.join(layout::IMAGE_HISTOGRAMS_PATH);
    let mut out = IndexMap::new();
    let Ok(bytes) = std::fs::read(&path) else {
        return Ok(out);
    };
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|cause| FormatError::Json {
            path: path.clone(),
            cause,
        })?;
    let Some(object) = value.as_object() else {
        return Ok(out);
    };
    for (name, entry) in object {
        let mut histogram = crate::stats::ChannelHistogram {
            images: entry
                .get("images")
                .and_then(serde_json::Value::as_u64)
                .unwrap_or(0),
            ..Default::default()
        };
        let Some(channels) = entry.get("bins").and_then(serde_json::Value::as_array) else {
            continue;
        };
        if channels.len() != 3 {
            continue;
        }
        for (channel, bins) in channels.iter().enumerate() {
            for (value, n) in bins.as_array().into_iter().flatten().take(256).enumerate() {
                histogram.bins[channel][value] = n.as_u64().unwrap_or(0);
            }
        }
        out.insert(name.clone(), histogram);
    }
    Ok(out)
}

fn accumulate_images(
    column: &dyn arrow_array::Array,
    histogram: &mut crate::stats::ChannelHistogram,
    path: &Path,
) -> Result<()> {
    let Some(bytes) = crate::schema::image_bytes(column) else {
        return Ok(());
    };
    for frame in bytes.iter().flatten() {
        let decoded = crate::image::decode_rgb(frame).map_err(|e| FormatError::Invalid {
            message: format!("holds an undecodable image: {e}"),
            path: path.to_path_buf(),
        })?;
        histogram.merge(&crate::stats::ChannelHistogram::of_rgb(decoded.as_raw()));
    }
    Ok(())
}
