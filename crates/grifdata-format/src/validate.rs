//! `grifdata validate`: every structural and numeric rule of the format, checked in one
//! streaming pass, with every problem collected rather than stopping at the first.

use std::collections::{BTreeMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use indexmap::IndexMap;
use rayon::prelude::*;

use crate::error::Result;
use crate::info::{Feature, Info};
use crate::layout::{self, columns};
use crate::manifest::Manifest;
use crate::reader::{self, EpisodeRow};
use crate::schema;
use crate::stats::{
    ChannelHistogram, FeatureStats, QUANTILES, RESERVOIR_CAPACITY, StatsSummary, VectorStats,
};

/// Problems of one kind shown per file before the rest are counted.
const SHOWN_PER_KIND: usize = 20;
/// Timestamps may differ from `frame_index / fps` by this many seconds (lerobot's tolerance).
const TIMESTAMP_TOLERANCE_SECS: f64 = 1e-4;

/// One thing wrong with a dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// File relative to the dataset root.
    pub file: String,
    /// What is wrong, and where in the file.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.file, self.message)
    }
}

/// Everything `validate` found.
#[derive(Debug, Default, Clone)]
pub struct ValidationReport {
    /// Rule violations; a dataset is valid when this is empty.
    pub problems: Vec<Problem>,
    /// Things worth knowing that break no rule.
    pub warnings: Vec<Problem>,
    /// Episodes in the episode table.
    pub episodes: u64,
    /// Frames read from the data files.
    pub frames: u64,
    /// Images decoded.
    pub images: u64,
}

impl ValidationReport {
    /// True when no problem was found.
    #[must_use]
    pub fn is_valid(&self) -> bool {
        self.problems.is_empty()
    }
}

struct Collector {
    root: PathBuf,
    report: ValidationReport,
    /// (file, kind) -> occurrences, to summarize repeats.
    counts: BTreeMap<(String, &'static str), usize>,
}

impl Collector {
    fn relative(&self, path: &Path) -> String {
        path.strip_prefix(&self.root)
            .unwrap_or(path)
            .display()
            .to_string()
    }

    fn problem(&mut self, file: &str, kind: &'static str, message: impl Into<String>) {
        let seen = self.counts.entry((file.to_owned(), kind)).or_insert(0);
        *seen += 1;
        if *seen <= SHOWN_PER_KIND {
            self.report.problems.push(Problem {
                file: file.to_owned(),
                message: message.into(),
            });
        }
    }

    fn warning(&mut self, file: &str, message: impl Into<String>) {
        self.report.warnings.push(Problem {
            file: file.to_owned(),
            message: message.into(),
        });
    }

    fn finish(mut self) -> ValidationReport {
        for ((file, kind), n) in &self.counts {
            if *n > SHOWN_PER_KIND {
                self.report.problems.push(Problem {
                    file: file.clone(),
                    message: format!("... and {} more {kind} problems", n - SHOWN_PER_KIND),
                });
            }
        }
        self.report
    }
}

/// Validates the dataset at `root`. Errors only when there is no dataset to look at
/// (missing, not a dataset, incomplete); everything else is a [`Problem`].
pub fn validate(root: &Path) -> Result<ValidationReport> {
    validate_with_progress(root, &crate::Silent)
}

/// [`validate`], reporting the frames checked as stage "validating frames".
pub fn validate_with_progress(
    root: &Path,
    progress: &dyn crate::Progress,
) -> Result<ValidationReport> {
    reader::check_complete(root)?;
    let mut c = Collector {
        root: root.to_path_buf(),
        report: ValidationReport::default(),
        counts: BTreeMap::new(),
    };
    let info = match Info::read(root) {
        Ok(info) => info,
        Err(e) => {
            c.problem(layout::INFO_PATH, "info", format!("cannot be read: {e}"));
            return Ok(c.finish());
        }
    };
    check_info(&mut c, &info);
    let counter = crate::progress::Counter::start(progress, "validating frames", info.total_frames);
    let on_rows = |rows: u64| counter.add(rows);
    let tasks = match reader::read_tasks(root) {
        Ok(tasks) => Some(tasks),
        Err(e) => {
            c.problem(layout::TASKS_PATH, "tasks", e.to_string());
            None
        }
    };
    if let Some(tasks) = &tasks {
        if tasks.len() as u64 != info.total_tasks {
            c.problem(
                layout::INFO_PATH,
                "totals",
                format!(
                    "total_tasks is {} but tasks.parquet has {} rows",
                    info.total_tasks,
                    tasks.len()
                ),
            );
        }
        let distinct: HashSet<&String> = tasks.iter().collect();
        if distinct.len() != tasks.len() {
            c.problem(
                layout::TASKS_PATH,
                "tasks",
                "the same task string appears in more than one row",
            );
        }
    }
    let episodes = read_episode_table(&mut c, root);
    c.report.episodes = episodes.len() as u64;
    check_episode_table(&mut c, &info, tasks.as_deref(), &episodes);
    let manifest = match Manifest::read(root) {
        Ok(None) => {
            c.warning(
                layout::MANIFEST_PATH,
                "missing: the dataset was written by another tool, so provenance (sources, episode ids, scenes) is unknown",
            );
            None
        }
        Ok(manifest) => manifest,
        Err(e) => {
            c.problem(layout::MANIFEST_PATH, "manifest", e.to_string());
            None
        }
    };
    if let Some(manifest) = &manifest {
        check_manifest(&mut c, manifest, &episodes);
        match crate::splits::read_splits(root) {
            Ok(Some(table)) => {
                for problem in crate::splits::check_splits(&table, manifest) {
                    c.problem(crate::splits::SPLITS_PATH, "split", problem);
                }
            }
            Ok(None) => {}
            Err(e) => c.problem(crate::splits::SPLITS_PATH, "split", e.to_string()),
        }
    }
    let computed = check_data(&mut c, root, &info, tasks.as_deref(), &episodes, &on_rows);
    if let Some(computed) = computed {
        let exact = manifest.is_some();
        check_stats(&mut c, root, &info.features, &computed, exact);
    }
    Ok(c.finish())
}

fn check_info(c: &mut Collector, info: &Info) {
    let file = layout::INFO_PATH;
    if info.codebase_version != layout::CODEBASE_VERSION {
        c.problem(
            file,
            "info",
            format!(
                "codebase_version is {:?}, expected {:?}",
                info.codebase_version,
                layout::CODEBASE_VERSION
            ),
        );
    }
    if info.fps == 0 {
        c.problem(file, "info", "fps is 0");
    }
    for required in [
        columns::TIMESTAMP,
        columns::FRAME_INDEX,
        columns::EPISODE_INDEX,
        columns::INDEX,
        columns::TASK_INDEX,
    ] {
        if !info.features.contains_key(required) {
            c.problem(
                file,
                "info",
                format!("feature {required:?} is missing from features"),
            );
        }
    }
    for (name, feature) in &info.features {
        if feature.dtype == "video" {
            c.warning(
                file,
                format!("feature {name} is a video; grifdata does not check video files"),
            );
        } else if schema::arrow_type(feature).is_none() {
            c.problem(
                file,
                "info",
                format!(
                    "feature {name} has dtype {:?} and shape {:?}, which grifdata cannot check",
                    feature.dtype, feature.shape
                ),
            );
        } else if feature.dtype == "image" && feature.shape.get(2) != Some(&3) {
            c.problem(
                file,
                "info",
                format!(
                    "image feature {name} must have 3 channels, shape is {:?}",
                    feature.shape
                ),
            );
        }
    }
}

fn read_episode_table(c: &mut Collector, root: &Path) -> Vec<EpisodeRow> {
    let files = match reader::list_chunked_files(&root.join("meta/episodes")) {
        Ok(files) => files,
        Err(e) => {
            c.problem("meta/episodes", "episodes", e.to_string());
            return Vec::new();
        }
    };
    if files.is_empty() {
        c.problem(
            "meta/episodes",
            "episodes",
            "no episode table files (meta/episodes/chunk-*/file-*.parquet)",
        );
    }
    let mut rows = Vec::new();
    for path in files {
        match reader::read_episode_file(&path) {
            Ok(r) => rows.extend(r),
            Err(e) => {
                let file = c.relative(&path);
                c.problem(&file, "episodes", e.to_string());
            }
        }
    }
    rows
}

fn check_episode_table(
    c: &mut Collector,
    info: &Info,
    tasks: Option<&[String]>,
    episodes: &[EpisodeRow],
) {
    let file = "meta/episodes";
    if episodes.len() as u64 != info.total_episodes {
        c.problem(
            layout::INFO_PATH,
            "totals",
            format!(
                "total_episodes is {} but the episode table has {} rows",
                info.total_episodes,
                episodes.len()
            ),
        );
    }
    let total_length: u64 = episodes.iter().map(|e| e.length).sum();
    if total_length != info.total_frames {
        c.problem(
            layout::INFO_PATH,
            "totals",
            format!(
                "total_frames is {} but the episode lengths sum to {total_length}",
                info.total_frames
            ),
        );
    }
    let mut expected_from = 0;
    for (row, episode) in episodes.iter().enumerate() {
        if episode.episode_index != row as u64 {
            c.problem(
                file,
                "episode order",
                format!(
                    "row {row} has episode_index {}, expected {row}",
                    episode.episode_index
                ),
            );
        }
        if episode.dataset_from_index != expected_from {
            c.problem(
                file,
                "episode ranges",
                format!(
                    "episode {} starts at index {}, expected {expected_from} (ranges must be contiguous)",
                    episode.episode_index, episode.dataset_from_index
                ),
            );
        }
        if episode.dataset_to_index != episode.dataset_from_index + episode.length {
            c.problem(
                file,
                "episode ranges",
                format!(
                    "episode {} has length {} but covers indices {}..{}",
                    episode.episode_index,
                    episode.length,
                    episode.dataset_from_index,
                    episode.dataset_to_index
                ),
            );
        }
        if episode.length == 0 {
            c.problem(
                file,
                "episode ranges",
                format!("episode {} is empty", episode.episode_index),
            );
        }
        expected_from = episode.dataset_to_index;
        if let Some(tasks) = tasks {
            for task in &episode.tasks {
                if !tasks.contains(task) {
                    c.problem(
                        file,
                        "episode tasks",
                        format!(
                            "episode {} lists task {task:?}, which is not in tasks.parquet",
                            episode.episode_index
                        ),
                    );
                }
            }
        }
    }
}

fn check_manifest(c: &mut Collector, manifest: &Manifest, episodes: &[EpisodeRow]) {
    let file = layout::MANIFEST_PATH;
    if manifest.format_version != crate::manifest::MANIFEST_FORMAT_VERSION {
        c.problem(
            file,
            "manifest",
            format!(
                "format_version {} is not one this grifdata reads",
                manifest.format_version
            ),
        );
    }
    if manifest.episodes.len() != episodes.len() {
        c.problem(
            file,
            "manifest",
            format!(
                "{} episode records for {} episodes in the episode table",
                manifest.episodes.len(),
                episodes.len()
            ),
        );
    }
    for (i, source) in manifest.sources.iter().enumerate() {
        if crate::manifest::SourceHash::of(&source.content_hash).is_none() {
            c.problem(
                file,
                "manifest",
                format!(
                    "source {i} ({}) has content_hash {:?}, expected blake3:<64 hex digits> (or sha256:<64 hex digits>)",
                    source.path, source.content_hash
                ),
            );
        }
    }
    let mut ids = HashSet::new();
    for (i, record) in manifest.episodes.iter().enumerate() {
        if record.episode_index != i as u64 {
            c.problem(
                file,
                "manifest",
                format!("record {i} has episode_index {}", record.episode_index),
            );
        }
        if !ids.insert(record.provenance.episode_id.as_str()) {
            c.problem(
                file,
                "manifest",
                format!(
                    "episode id {} appears twice (episode {i})",
                    record.provenance.episode_id
                ),
            );
        }
        if record.provenance.source >= manifest.sources.len() as u64 {
            c.problem(
                file,
                "manifest",
                format!(
                    "episode {i} refers to source {}, but there are {} sources",
                    record.provenance.source,
                    manifest.sources.len()
                ),
            );
        }
        if record.provenance.instruction.as_deref() == Some(layout::UNLABELED_TASK) {
            c.problem(
                file,
                "manifest",
                format!("episode {i} has an empty instruction; unlabeled episodes must have null"),
            );
        }
        if let Some(row) = episodes.get(i) {
            if row.length != record.length {
                c.problem(
                    file,
                    "manifest",
                    format!(
                        "episode {i} has length {} here and {} in the episode table",
                        record.length, row.length
                    ),
                );
            }
            let task = record
                .provenance
                .instruction
                .as_deref()
                .unwrap_or(layout::UNLABELED_TASK);
            if row.tasks != [task] {
                c.problem(
                    file,
                    "manifest",
                    format!(
                        "episode {i} has instruction {:?} here but tasks {:?} in the episode table",
                        record.provenance.instruction, row.tasks
                    ),
                );
            }
        }
    }
}

fn check_data(
    c: &mut Collector,
    root: &Path,
    info: &Info,
    tasks: Option<&[String]>,
    episodes: &[EpisodeRow],
    on_rows: &dyn Fn(u64),
) -> Option<IndexMap<String, Option<FeatureStats>>> {
    let files = match reader::list_chunked_files(&root.join("data")) {
        Ok(files) => files,
        Err(e) => {
            c.problem("data", "data", e.to_string());
            return None;
        }
    };
    if files.is_empty() && info.total_frames > 0 {
        c.problem(
            "data",
            "data",
            "no data files (data/chunk-*/file-*.parquet)",
        );
        return None;
    }
    // Features grifdata cannot read (video, strings) get no statistics check.
    let mut recomputed: IndexMap<String, Option<FeatureStats>> = info
        .features
        .iter()
        .map(|(name, f)| {
            let checkable = schema::arrow_type(f).is_some() && f.dtype != "string";
            (
                name.clone(),
                checkable.then(|| FeatureStats::for_feature(f)),
            )
        })
        .collect();
    let mut state = ScanState {
        next_index: 0,
        episode_cursor: 0,
        readable: true,
    };
    for path in &files {
        let file = c.relative(path);
        let position = layout::chunk_position(path);
        let builder = match reader::parquet_reader(path) {
            Ok(b) => b,
            Err(e) => {
                c.problem(&file, "parquet", e.to_string());
                state.readable = false;
                continue;
            }
        };
        check_file_schema(c, &file, builder.schema(), &info.features);
        let batches = match builder.with_batch_size(256).build() {
            Ok(r) => r,
            Err(e) => {
                c.problem(&file, "parquet", e.to_string());
                state.readable = false;
                continue;
            }
        };
        for batch in batches {
            match batch {
                Ok(batch) => {
                    check_batch(
                        c,
                        &file,
                        position,
                        &batch,
                        info,
                        tasks,
                        episodes,
                        &mut state,
                        &mut recomputed,
                    );
                    on_rows(batch.num_rows() as u64);
                }
                Err(e) => {
                    c.problem(&file, "parquet", format!("cannot decode a row group: {e}; the file is truncated or corrupt, rewrite the dataset"));
                    state.readable = false;
                    break;
                }
            }
        }
    }
    c.report.frames = state.next_index;
    if state.readable && state.next_index != info.total_frames {
        c.problem(
            layout::INFO_PATH,
            "totals",
            format!(
                "total_frames is {} but the data files hold {} rows",
                info.total_frames, state.next_index
            ),
        );
    }
    state.readable.then_some(recomputed)
}

struct ScanState {
    next_index: u64,
    episode_cursor: usize,
    readable: bool,
}

fn check_file_schema(
    c: &mut Collector,
    file: &str,
    schema: &arrow_schema::Schema,
    features: &IndexMap<String, Feature>,
) {
    for (name, feature) in features {
        let Some(expected) = schema::arrow_type(feature) else {
            continue;
        };
        match schema.field_with_name(name) {
            Err(_) => c.problem(
                file,
                "schema",
                format!("column {name:?} declared in info.json is missing"),
            ),
            Ok(field) if field.data_type() != &expected => c.problem(
                file,
                "schema",
                format!(
                    "column {name:?} is {} but info.json declares {expected}",
                    field.data_type()
                ),
            ),
            Ok(_) => {}
        }
    }
    for field in schema.fields() {
        if !features.contains_key(field.name()) {
            c.problem(
                file,
                "schema",
                format!(
                    "column {:?} is not declared in info.json features",
                    field.name()
                ),
            );
        }
    }
    if !schema.metadata().contains_key("huggingface") {
        c.warning(file, "no `huggingface` schema metadata: Hugging Face `datasets` will not decode images or fixed-size vectors");
    }
}

#[allow(
    clippy::too_many_arguments,
    clippy::too_many_lines,
    reason = "one pass over a batch checks every per-row rule; splitting it would re-walk the rows"
)]
fn check_batch(
    c: &mut Collector,
    file: &str,
    position: Option<(u64, u64)>,
    batch: &RecordBatch,
    info: &Info,
    tasks: Option<&[String]>,
    episodes: &[EpisodeRow],
    state: &mut ScanState,
    recomputed: &mut IndexMap<String, Option<FeatureStats>>,
) {
    let int = |name: &str| {
        batch
            .column_by_name(name)
            .and_then(|a| a.as_primitive_opt::<Int64Type>())
    };
    let (Some(index), Some(episode_index), Some(frame_index), Some(task_index)) = (
        int(columns::INDEX),
        int(columns::EPISODE_INDEX),
        int(columns::FRAME_INDEX),
        int(columns::TASK_INDEX),
    ) else {
        c.problem(
            file,
            "schema",
            "index columns are missing or not int64; cannot check rows",
        );
        state.next_index += batch.num_rows() as u64;
        return;
    };
    let timestamps = batch
        .column_by_name(columns::TIMESTAMP)
        .and_then(|a| a.as_primitive_opt::<Float32Type>());
    let done = batch
        .column_by_name(columns::DONE)
        .and_then(|a| a.as_boolean_opt());
    for row in 0..batch.num_rows() {
        let global = state.next_index + row as u64;
        if index.value(row) != global as i64 {
            c.problem(file, "index", format!("row {global}: index is {}, expected {global} (index must be global and gapless)", index.value(row)));
        }
        while state.episode_cursor < episodes.len()
            && episodes[state.episode_cursor].dataset_to_index <= global
        {
            state.episode_cursor += 1;
        }
        let Some(episode) = episodes.get(state.episode_cursor) else {
            c.problem(
                file,
                "episode index",
                format!("row {global} lies beyond the last episode in the episode table"),
            );
            continue;
        };
        if episode_index.value(row) != episode.episode_index as i64 {
            c.problem(file, "episode index", format!("row {global}: episode_index is {}, the episode table puts this row in episode {}", episode_index.value(row), episode.episode_index));
        }
        let expected_frame = global.saturating_sub(episode.dataset_from_index);
        if frame_index.value(row) != expected_frame as i64 {
            c.problem(
                file,
                "frame index",
                format!(
                    "row {global} (episode {}): frame_index is {}, expected {expected_frame}",
                    episode.episode_index,
                    frame_index.value(row)
                ),
            );
        }
        if let Some(position) = position
            && (episode.data_chunk_index, episode.data_file_index) != position
        {
            c.problem(
                file,
                "file index",
                format!(
                    "episode {} is in this file but the episode table says chunk {} file {}",
                    episode.episode_index, episode.data_chunk_index, episode.data_file_index
                ),
            );
        }
        if let Some(timestamps) = timestamps {
            let expected = frame_index.value(row) as f64 / f64::from(info.fps.max(1));
            let actual = f64::from(timestamps.value(row));
            if (actual - expected).abs() > TIMESTAMP_TOLERANCE_SECS {
                c.problem(file, "timestamp", format!("row {global} (episode {} frame {}): timestamp {actual:.6} s, expected frame_index / fps = {expected:.6} s", episode.episode_index, frame_index.value(row)));
            }
        }
        let task = task_index.value(row);
        match tasks {
            Some(tasks) if task < 0 || task as usize >= tasks.len() => {
                c.problem(
                    file,
                    "task index",
                    format!(
                        "row {global}: task_index {task} has no row in tasks.parquet ({} tasks)",
                        tasks.len()
                    ),
                );
            }
            Some(tasks) if !episode.tasks.contains(&tasks[task as usize]) => {
                c.problem(
                    file,
                    "task index",
                    format!(
                        "row {global}: task {:?} is not among episode {}'s tasks {:?}",
                        tasks[task as usize], episode.episode_index, episode.tasks
                    ),
                );
            }
            _ => {}
        }
        if let Some(done) = done {
            let last = global + 1 == episode.dataset_to_index;
            if done.value(row) != last {
                c.problem(
                    file,
                    "done flag",
                    format!(
                        "row {global}: next.done is {}, expected {last}",
                        done.value(row)
                    ),
                );
            }
        }
    }
    for (name, feature) in &info.features {
        let Some(column) = batch.column_by_name(name) else {
            continue;
        };
        match recomputed.get_mut(name) {
            Some(Some(FeatureStats::Image(histogram))) => {
                check_images(
                    c,
                    file,
                    state.next_index,
                    column.as_ref(),
                    feature,
                    histogram,
                );
            }
            Some(Some(FeatureStats::Vector(vector_stats))) => {
                accumulate_numeric(column.as_ref(), vector_stats);
            }
            _ => {}
        }
    }
    state.next_index += batch.num_rows() as u64;
}

pub(crate) fn accumulate_numeric(column: &dyn Array, stats: &mut VectorStats) {
    let values: Vec<f64> = if let Some(list) = column.as_fixed_size_list_opt() {
        let child = list.values();
        if let Some(f) = child.as_primitive_opt::<Float32Type>() {
            f.values().iter().map(|v| f64::from(*v)).collect()
        } else if let Some(f) = child.as_primitive_opt::<arrow_array::types::Float64Type>() {
            f.values().to_vec()
        } else {
            return;
        }
    } else if let Some(f) = column.as_primitive_opt::<Float32Type>() {
        f.values().iter().map(|v| f64::from(*v)).collect()
    } else if let Some(i) = column.as_primitive_opt::<Int64Type>() {
        i.values().iter().map(|v| *v as f64).collect()
    } else if let Some(b) = column.as_boolean_opt() {
        b.iter()
            .map(|v| f64::from(u8::from(v.unwrap_or(false))))
            .collect()
    } else {
        return;
    };
    let rows = column.len();
    if rows == 0 {
        return;
    }
    let components = values.len() / rows;
    for row in values.chunks_exact(components.max(1)) {
        stats.push(row);
    }
}

fn check_images(
    c: &mut Collector,
    file: &str,
    first_row: u64,
    column: &dyn Array,
    feature: &Feature,
    histogram: &mut ChannelHistogram,
) {
    if column.as_struct_opt().is_none() {
        return;
    }
    let Some(bytes) = crate::schema::image_bytes(column) else {
        c.problem(file, "image", "image struct has no binary `bytes` field");
        return;
    };
    let (height, width) = (feature.shape[0], feature.shape[1]);
    let results: Vec<std::result::Result<ChannelHistogram, ImageProblem>> = (0..bytes.len())
        .into_par_iter()
        .map(|row| {
            if bytes.is_null(row) {
                return Err(ImageProblem::Null);
            }
            let data = bytes.value(row);
            let decoded = image::load_from_memory(data).map_err(ImageProblem::Undecodable)?;
            let color = decoded.color();
            if color.channel_count() != 3 {
                return Err(ImageProblem::NotRgb { color });
            }
            if u64::from(decoded.width()) != width || u64::from(decoded.height()) != height {
                return Err(ImageProblem::Size {
                    width_px: decoded.width(),
                    height_px: decoded.height(),
                    declared_width_px: width,
                    declared_height_px: height,
                });
            }
            Ok(ChannelHistogram::of_rgb(decoded.into_rgb8().as_raw()))
        })
        .collect();
    for (row, result) in results.into_iter().enumerate() {
        c.report.images += 1;
        match result {
            Ok(h) => histogram.merge(&h),
            Err(problem) => c.problem(
                file,
                "image",
                format!(
                    "row {} column {}: {problem}",
                    first_row + row as u64,
                    column_label(feature)
                ),
            ),
        }
    }
}

/// What is wrong with one stored frame.
#[derive(Debug, thiserror::Error)]
enum ImageProblem {
    #[error("image bytes are null")]
    Null,
    #[error("image does not decode: {0}")]
    Undecodable(image::ImageError),
    #[error(
        "image has {} channels ({color:?}); the feature declares RGB, and lerobot would return a wrong tensor shape",
        .color.channel_count()
    )]
    NotRgb { color: image::ColorType },
    #[error(
        "image is {width_px}x{height_px}, info.json declares {declared_width_px}x{declared_height_px}"
    )]
    Size {
        width_px: u32,
        height_px: u32,
        declared_width_px: u64,
        declared_height_px: u64,
    },
}

fn column_label(feature: &Feature) -> String {
    format!(
        "{}x{} image",
        feature.shape.get(1).unwrap_or(&0),
        feature.shape.first().unwrap_or(&0)
    )
}

fn check_stats(
    c: &mut Collector,
    root: &Path,
    features: &IndexMap<String, Feature>,
    computed: &IndexMap<String, Option<FeatureStats>>,
    exact: bool,
) {
    let file = layout::STATS_PATH;
    let path = root.join(file);
    let stored: serde_json::Value = match std::fs::read(&path)
        .map_err(|e| e.to_string())
        .and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string()))
    {
        Ok(v) => v,
        Err(e) => {
            c.problem(
                file,
                "stats",
                format!("cannot be read: {e}; normalization needs it, rewrite the dataset"),
            );
            return;
        }
    };
    for (name, feature) in features {
        let Some(Some(truth)) = computed
            .get(name)
            .map(|s| s.as_ref().map(FeatureStats::summary))
        else {
            continue;
        };
        let Some(summary) = stored.get(name).and_then(StatsSummary::from_json) else {
            c.problem(
                file,
                "stats",
                format!(
                    "feature {name} has no complete entry (min, max, mean, std, count, q01..q99)"
                ),
            );
            continue;
        };
        compare_stats(c, file, name, feature, &summary, &truth, exact);
    }
}

#[allow(
    clippy::too_many_lines,
    reason = "a flat list of per-stat rules reads best in one place"
)]
fn compare_stats(
    c: &mut Collector,
    file: &str,
    name: &str,
    feature: &Feature,
    stored: &StatsSummary,
    truth: &StatsSummary,
    exact: bool,
) {
    if stored.count != truth.count {
        c.problem(
            file,
            "stats",
            format!(
                "{name}: count is {} but the data has {}",
                stored.count, truth.count
            ),
        );
    }
    let components = truth.mean.len();
    for stat in [
        "min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99",
    ] {
        let values = stored.get(stat).unwrap_or_default();
        if values.len() != components {
            c.problem(
                file,
                "stats",
                format!(
                    "{name}.{stat} has {} values, expected {components}",
                    values.len()
                ),
            );
        }
    }
    let range_of = |i: usize| (truth.max[i] - truth.min[i]).abs();
    for i in 0..components
        .min(stored.mean.len())
        .min(stored.min.len())
        .min(stored.max.len())
    {
        let close =
            |a: f64, b: f64, relative: f64| (a - b).abs() <= relative * (1.0 + range_of(i)) + 1e-9;
        // Lenient for datasets from other writers: lerobot samples frames for image stats.
        let mean_tolerance = if exact || !feature.is_visual() {
            1e-6
        } else {
            0.05
        };
        for (stat, a, b) in [
            ("min", stored.min[i], truth.min[i]),
            ("max", stored.max[i], truth.max[i]),
        ] {
            if !close(
                a,
                b,
                if feature.is_visual() && !exact {
                    0.05
                } else {
                    1e-6
                },
            ) {
                c.problem(
                    file,
                    "stats",
                    format!("{name}.{stat}[{i}] is {a} but the data gives {b}"),
                );
            }
        }
        if !close(stored.mean[i], truth.mean[i], mean_tolerance) {
            c.problem(
                file,
                "stats",
                format!(
                    "{name}.mean[{i}] is {} but the data gives {}",
                    stored.mean[i], truth.mean[i]
                ),
            );
        }
        if exact {
            if let Some(&std) = stored.std.get(i)
                && !close(std, truth.std[i], 1e-6)
            {
                c.problem(
                    file,
                    "stats",
                    format!(
                        "{name}.std[{i}] is {std} but the data gives {}",
                        truth.std[i]
                    ),
                );
            }
            // Quantiles are exact up to the reservoir's capacity, a sample estimate beyond.
            let tolerance = if truth.count as usize <= RESERVOIR_CAPACITY {
                1e-6
            } else {
                0.02
            };
            for (q, (key, _)) in QUANTILES.iter().enumerate() {
                if let (Some(a), Some(b)) = (stored.quantiles[q].get(i), truth.quantiles[q].get(i))
                    && !close(*a, *b, tolerance)
                {
                    c.problem(
                        file,
                        "stats",
                        format!("{name}.{key}[{i}] is {a} but the data gives {b}"),
                    );
                }
            }
        } else {
            let ordered = stored
                .quantiles
                .windows(2)
                .all(|w| match (w[0].get(i), w[1].get(i)) {
                    (Some(a), Some(b)) => a <= b,
                    _ => true,
                });
            if !ordered {
                c.problem(
                    file,
                    "stats",
                    format!("{name}: quantiles of component {i} are not in increasing order"),
                );
            }
        }
    }
}
