//! `grifdata merge`: one dataset from several, through the same [`DatasetWriter`] an ingest
//! uses, so the result is a dataset like any other (transactional, validated, byte-identical
//! whatever the thread count).
//!
//! - **Order.** Episodes follow the inputs' order, then each input's episode order. When the
//!   inputs are shards of one sharded ingest (their manifests carry the same
//!   [`ShardRecord::run`]), the episodes go back into the order of the run's sources instead,
//!   so merging every shard gives the bytes an unsharded ingest of the same sources writes.
//! - **Frames** are copied as stored (no re-encode). Each is decoded once, for the image
//!   statistics of its episode; numeric columns are read, not recomputed from sources.
//! - **Statistics** are the writer's: exact counts, sums, sums of squares, min/max and
//!   histogram quantiles over every frame.
//! - **Sources** keep their provenance; a source whose content hash an earlier input already
//!   brought is kept once (its episodes are not copied twice) and reported.
//! - **Refused**: inputs of another fps, other cameras or image sizes, other state or action
//!   components. Splits, plans and paraphrases are not merged: rerun `grifdata split` (and
//!   the stages after it) on the result.

use std::collections::{BTreeSet, HashMap, HashSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::Float32Type;
use arrow_array::{Array, RecordBatch};
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use rayon::prelude::*;

use crate::EncodedImage;
use crate::error::{FormatError, IoContext, Result};
use crate::layout::{self, columns};
use crate::manifest::{EpisodeRecord, Manifest, ShardRecord, SourceRecord};
use crate::progress::Progress;
use crate::reader::Dataset;
use crate::writer::{
    DatasetConfig, DatasetWriter, EpisodeData, EpisodeMeta, ExistingOutput, WriteSummary,
};

/// What to merge.
#[derive(Debug, Clone)]
pub struct MergeOptions {
    /// Input datasets, in merge order.
    pub inputs: Vec<PathBuf>,
    /// The merged dataset (must not exist unless `overwrite`).
    pub out: PathBuf,
    /// Replace an existing output.
    pub overwrite: bool,
    /// Write nothing when a source would be dropped as a duplicate.
    pub strict: bool,
    /// Threads that decode frames for the statistics.
    pub jobs: usize,
}

/// What a merge did.
#[derive(Debug, Clone, Default)]
pub struct MergeReport {
    /// The merged dataset, when one was written.
    pub written: Option<WriteSummary>,
    /// Episodes written.
    pub episodes: u64,
    /// Frames written.
    pub frames: u64,
    /// Sources that an earlier input already held: (input, source path). Kept once.
    pub duplicates: Vec<(PathBuf, String)>,
    /// What was not carried over and why (splits, plans, paraphrases).
    pub notes: Vec<String>,
    /// True when the episodes were put back into the order of a sharded run's sources.
    pub shard_order: bool,
    /// True when `strict` turned duplicates into writing nothing.
    pub aborted_strict: bool,
}

/// One input, opened. Only what the merge needs per episode is kept: its manifest record
/// and where its rows are (a data file index and a row group), not the episode table.
struct Input {
    root: PathBuf,
    info: crate::info::Info,
    manifest: Manifest,
    /// The data files episodes live in.
    files: Vec<PathBuf>,
    /// Per episode (by index): index into `files`, and row group.
    places: Vec<(u32, u32)>,
}

impl Input {
    fn open(path: &Path) -> Result<Self> {
        let mut dataset = Dataset::open(path)?;
        let Some(manifest) = dataset.manifest.take() else {
            return Err(FormatError::Invalid {
                path: path.to_path_buf(),
                message: "has no meta/grif/manifest.json (it was not written by grifdata), so its \
                          sources cannot be checked; ingest its sources instead"
                    .into(),
            });
        };
        if manifest.episodes.len() != dataset.episodes.len() {
            return Err(FormatError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "the manifest lists {} episodes, the episode table {}; run `grifdata validate`",
                    manifest.episodes.len(),
                    dataset.episodes.len()
                ),
            });
        }
        // The writer puts each episode in a row group of its own, in episode order.
        let mut files: Vec<PathBuf> = Vec::new();
        let mut seen: HashMap<(u64, u64), (u32, u32)> = HashMap::new();
        let places = dataset
            .episodes
            .iter()
            .map(|e| {
                let key = (e.data_chunk_index, e.data_file_index);
                let (file, group) = seen.entry(key).or_insert_with(|| {
                    files.push(path.join(layout::data_file(key.0, key.1)));
                    ((files.len() - 1) as u32, 0)
                });
                let place = (*file, *group);
                *group += 1;
                place
            })
            .collect();
        Ok(Self {
            root: dataset.root,
            info: dataset.info,
            manifest,
            files,
            places,
        })
    }
}

/// Why two inputs cannot be merged, if they cannot.
fn incompatible(first: &DatasetConfig, other: &DatasetConfig) -> Option<String> {
    if first.fps != other.fps {
        return Some(format!("fps {} against {}", other.fps, first.fps));
    }
    let cameras = |c: &DatasetConfig| -> Vec<String> {
        c.cameras
            .iter()
            .map(|c| format!("{} {}x{}", c.name, c.width_px, c.height_px))
            .collect()
    };
    if cameras(first) != cameras(other) {
        return Some(format!(
            "cameras [{}] against [{}]",
            cameras(other).join(", "),
            cameras(first).join(", ")
        ));
    }
    for (what, a, b) in [
        ("state", &first.state_names, &other.state_names),
        ("action", &first.action_names, &other.action_names),
    ] {
        if a != b {
            return Some(format!(
                "a {}-D {what} [{}] against {}-D [{}]",
                b.len(),
                b.join(", "),
                a.len(),
                a.join(", ")
            ));
        }
    }
    None
}

/// The episodes to copy, in merge order: (input, episode index).
fn merge_order(inputs: &[Input]) -> (Vec<(usize, usize)>, Option<ShardRecord>) {
    let shards: Vec<Option<&ShardRecord>> =
        inputs.iter().map(|i| i.manifest.shard.as_ref()).collect();
    let same_run = shards.first().copied().flatten().is_some_and(|first| {
        shards
            .iter()
            .all(|s| s.is_some_and(|s| s.run == first.run && s.count == first.count))
    });
    let all: Vec<(usize, usize)> = inputs
        .iter()
        .enumerate()
        .flat_map(|(i, input)| (0..input.manifest.episodes.len()).map(move |e| (i, e)))
        .collect();
    if !same_run {
        return (all, None);
    }
    let order_of = |&(i, e): &(usize, usize)| -> (u64, usize, usize) {
        let input = &inputs[i];
        let record = &input.manifest.episodes[e];
        let source = &input.manifest.sources[record.provenance.source as usize];
        (source.order.unwrap_or(u64::MAX), i, e)
    };
    let mut ordered = all;
    ordered.sort_by_key(order_of);
    let first = shards[0]
        .cloned()
        .unwrap_or_else(|| unreachable!("same_run"));
    let indices: BTreeSet<u32> = shards
        .iter()
        .flatten()
        .flat_map(|s| s.indices.iter().copied())
        .collect();
    let merged = ShardRecord {
        run: first.run,
        count: first.count,
        indices: indices.into_iter().collect(),
    };
    (ordered, Some(merged))
}

/// Merges `options.inputs` into `options.out`.
///
/// # Errors
/// An input that is not a complete grifdata dataset, inputs that cannot be merged (named),
/// an output that exists, or a failure to write.
pub fn merge(options: &MergeOptions, progress: &dyn Progress) -> Result<MergeReport> {
    if options.inputs.is_empty() {
        return Err(FormatError::Invalid {
            path: options.out.clone(),
            message: "no input dataset to merge".into(),
        });
    }
    let (inputs, config) = open_inputs(&options.inputs)?;
    let mut report = MergeReport {
        notes: not_carried_over(&inputs),
        ..MergeReport::default()
    };
    let (order, shard) = merge_order(&inputs);
    report.shard_order = shard.is_some();
    let complete = shard
        .as_ref()
        .is_some_and(|s| s.indices.len() as u32 == s.count);
    let order = keep_sources_once(&inputs, order, &mut report.duplicates);
    if options.strict && !report.duplicates.is_empty() {
        report.aborted_strict = true;
        return Ok(report);
    }
    write_merged(
        options,
        &inputs,
        &config,
        &order,
        shard,
        complete,
        &mut report,
        progress,
    )?;
    Ok(report)
}

/// Opens every input and checks they can be merged; the config they share.
fn open_inputs(paths: &[PathBuf]) -> Result<(Vec<Input>, DatasetConfig)> {
    let inputs: Vec<Input> = paths
        .iter()
        .map(|p| Input::open(p))
        .collect::<Result<_>>()?;
    let configs: Vec<DatasetConfig> = inputs
        .iter()
        .map(|i| {
            DatasetConfig::from_info(&i.info).map_err(|problem| FormatError::ForeignLayout {
                purpose: "merged",
                problem,
                path: i.root.clone(),
            })
        })
        .collect::<Result<_>>()?;
    for (input, config) in inputs.iter().zip(&configs).skip(1) {
        if let Some(why) = incompatible(&configs[0], config) {
            return Err(FormatError::Invalid {
                path: input.root.clone(),
                message: format!(
                    "cannot be merged with {}: it has {why}; merge only datasets ingested with the same cameras, image size, fps and state/action mapping",
                    inputs[0].root.display()
                ),
            });
        }
    }
    let config = configs
        .into_iter()
        .next()
        .unwrap_or_else(|| unreachable!("inputs checked"));
    Ok((inputs, config))
}

/// What the inputs hold that a merge does not carry over.
fn not_carried_over(inputs: &[Input]) -> Vec<String> {
    let mut notes = Vec::new();
    for input in inputs {
        let root = &input.root;
        for (relative, what) in [
            (crate::splits::SPLITS_PATH, "its split"),
            ("meta/grif/plans", "its plans"),
            (crate::paraphrases::PARAPHRASES_PATH, "its paraphrases"),
        ] {
            if root.join(relative).exists() {
                notes.push(format!(
                    "{}: {what} is not carried over (run `grifdata split` on the merged dataset, then the stages after it)",
                    root.display()
                ));
            }
        }
    }
    // Sources are matched by content hash; a dataset begun before BLAKE3 names them by
    // SHA-256, so a source in inputs of both kinds is not recognised as one.
    let algorithms: std::collections::BTreeSet<&str> = inputs
        .iter()
        .flat_map(|input| &input.manifest.sources)
        .filter_map(|s| crate::manifest::SourceHash::of(&s.content_hash))
        .map(crate::manifest::SourceHash::name)
        .collect();
    if algorithms.len() > 1 {
        notes.push(
            "the inputs identify their sources by different hashes (blake3 and sha256): a source held by inputs of both kinds is kept once per kind; re-ingest the older datasets to merge them exactly".to_owned(),
        );
    }
    notes
}

/// Drops the episodes of a source an earlier input (in merge order) already brought;
/// records (input, source path) once per dropped source.
fn keep_sources_once(
    inputs: &[Input],
    order: Vec<(usize, usize)>,
    duplicates: &mut Vec<(PathBuf, String)>,
) -> Vec<(usize, usize)> {
    let source_of = |i: usize, e: usize| -> &SourceRecord {
        let record = &inputs[i].manifest.episodes[e];
        &inputs[i].manifest.sources[record.provenance.source as usize]
    };
    let mut first_input_of: HashMap<&str, usize> = HashMap::new();
    for &(i, e) in &order {
        first_input_of
            .entry(source_of(i, e).content_hash.as_str())
            .or_insert(i);
    }
    let mut reported: HashSet<(usize, &str)> = HashSet::new();
    order
        .into_iter()
        .filter(|&(i, e)| {
            let source = source_of(i, e);
            let keep = first_input_of[source.content_hash.as_str()] == i;
            if !keep && reported.insert((i, source.content_hash.as_str())) {
                duplicates.push((inputs[i].root.clone(), source.path.clone()));
            }
            keep
        })
        .collect()
}

/// Copies the episodes of `order` into a new dataset.
#[allow(
    clippy::too_many_arguments,
    reason = "the merge's decided state, handed on once"
)]
fn write_merged(
    options: &MergeOptions,
    inputs: &[Input],
    config: &DatasetConfig,
    order: &[(usize, usize)],
    shard: Option<ShardRecord>,
    complete: bool,
    report: &mut MergeReport,
    progress: &dyn Progress,
) -> Result<()> {
    let existing = if options.overwrite {
        ExistingOutput::Replace
    } else {
        ExistingOutput::Refuse
    };
    let mut writer = DatasetWriter::create(&options.out, config.clone(), existing)?;
    writer.set_shard(shard.filter(|_| !complete));
    let total_frames: u64 = order
        .iter()
        .map(|&(i, e)| inputs[i].manifest.episodes[e].length)
        .sum();
    progress.stage(
        &format!(
            "merging {} episodes from {} datasets",
            order.len(),
            inputs.len()
        ),
        total_frames,
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.jobs.max(1))
        .build()
        .map_err(|e| FormatError::Invalid {
            path: options.out.clone(),
            message: format!("cannot start worker threads: {e}"),
        })?;
    let mut source_index: HashMap<(usize, u64), u64> = HashMap::new();
    let mut metadata: HashMap<usize, (PathBuf, ArrowReaderMetadata)> = HashMap::new();
    for &(i, e) in order {
        let input = &inputs[i];
        let record = &input.manifest.episodes[e];
        let source = if let Some(index) = source_index.get(&(i, record.provenance.source)) {
            *index
        } else {
            let mut kept: SourceRecord =
                input.manifest.sources[record.provenance.source as usize].clone();
            if complete || !report.shard_order {
                kept.order = None;
            }
            let index = writer.add_source(&kept)?;
            source_index.insert((i, record.provenance.source), index);
            index
        };
        let batch = read_episode(input, e, &mut metadata, i)?;
        let episode = episode_data(
            &batch,
            record,
            source,
            config,
            &pool,
            &input.files[input.places[e].0 as usize],
        )?;
        writer.write_episode(&episode)?;
        report.episodes += 1;
        report.frames += record.length;
        progress.set_done(report.frames);
    }
    report.written = Some(writer.finish()?);
    Ok(())
}

/// The rows of episode `e` of `input` (one row group), reusing the file's footer.
fn read_episode(
    input: &Input,
    e: usize,
    cache: &mut HashMap<usize, (PathBuf, ArrowReaderMetadata)>,
    key: usize,
) -> Result<RecordBatch> {
    let (file, group) = input.places[e];
    let (path, group) = (&input.files[file as usize], group as usize);
    let parquet = |cause| FormatError::Parquet {
        path: path.clone(),
        cause,
    };
    let file = File::open(path).io_context("open", path)?;
    let fresh = cache.get(&key).is_none_or(|(p, _)| p != path);
    if fresh {
        let metadata =
            ArrowReaderMetadata::load(&file, ArrowReaderOptions::default()).map_err(parquet)?;
        cache.insert(key, (path.clone(), metadata));
    }
    let Some((_, metadata)) = cache.get(&key) else {
        unreachable!("inserted above")
    };
    if group >= metadata.metadata().num_row_groups() {
        return Err(FormatError::Invalid {
            path: path.clone(),
            message: format!(
                "has {} row groups; episode {e} should be row group {group} (one per episode)",
                metadata.metadata().num_row_groups()
            ),
        });
    }
    let rows = metadata.metadata().row_group(group).num_rows() as usize;
    let mut reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, metadata.clone())
        .with_row_groups(vec![group])
        .with_batch_size(rows.max(1))
        .build()
        .map_err(parquet)?;
    let batch = reader
        .next()
        .transpose()
        .map_err(|cause| FormatError::Arrow {
            path: path.clone(),
            cause,
        })?
        .ok_or_else(|| FormatError::Invalid {
            path: path.clone(),
            message: format!("row group {group} is empty"),
        })?;
    Ok(batch)
}

fn episode_data(
    batch: &RecordBatch,
    record: &EpisodeRecord,
    source: u64,
    config: &DatasetConfig,
    pool: &rayon::ThreadPool,
    path: &Path,
) -> Result<EpisodeData> {
    let invalid = |message: String| FormatError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    if batch.num_rows() as u64 != record.length {
        return Err(invalid(format!(
            "episode {} has {} rows, its record says {}",
            record.episode_index,
            batch.num_rows(),
            record.length
        )));
    }
    let vector = |name: &str| -> Result<Vec<f32>> {
        let column = batch
            .column_by_name(name)
            .ok_or_else(|| invalid(format!("no {name} column")))?;
        let list = column
            .as_fixed_size_list_opt()
            .ok_or_else(|| invalid(format!("{name} is not a fixed-size list")))?;
        let values = list
            .values()
            .as_primitive_opt::<Float32Type>()
            .ok_or_else(|| invalid(format!("{name} does not hold float32")))?;
        Ok(values.values().to_vec())
    };
    let states = vector(columns::STATE)?;
    let actions = vector(columns::ACTION)?;
    let mut images = Vec::with_capacity(config.cameras.len());
    for camera in &config.cameras {
        let name = format!("{}{}", columns::IMAGE_PREFIX, camera.name);
        let column = batch
            .column_by_name(&name)
            .ok_or_else(|| invalid(format!("no {name} column")))?;
        let bytes = column
            .as_struct_opt()
            .and_then(|s| s.column(0).as_binary_opt::<i32>())
            .ok_or_else(|| invalid(format!("{name} is not an image struct")))?;
        let frames: Vec<Vec<u8>> = (0..bytes.len()).map(|r| bytes.value(r).to_vec()).collect();
        let decoded: Vec<EncodedImage> = pool.install(|| {
            frames
                .into_par_iter()
                .map(EncodedImage::from_encoded)
                .collect::<Result<_>>()
        })?;
        images.push(decoded);
    }
    Ok(EpisodeData {
        meta: EpisodeMeta {
            source,
            ..record.provenance.clone()
        },
        states,
        actions,
        images,
    })
}
