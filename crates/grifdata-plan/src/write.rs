//! Writing a plan directory: staged in a hidden sibling and renamed into place.

use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{Int32Builder, Int64Builder, ListBuilder};
use arrow_array::{ArrayRef, BooleanArray, Int32Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use grifdata_format::splits::SplitParams;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::error::{Result, arrow, io, parquet};
use crate::{
    BatchStatistics, GoalStatistics, HalfAccumulator, PLAN_FORMAT_VERSION, Pair, PlanCounts,
    PlanEpisode, PlanInfo, PlanOptions, build_epoch, fingerprint, plan_dir, positive_classes,
};
use grifdata_format::Progress;
use grifdata_format::rng::{Rng, fnv1a};

/// Rows per record batch of `goals.parquet` (bounds memory independently of the frame count).
const GOAL_ROWS_PER_BATCH: usize = 65_536;

pub(crate) fn parquet_writer(
    path: &Path,
    schema: Arc<Schema>,
) -> Result<ArrowWriter<std::fs::File>> {
    let file = std::fs::File::create(path).map_err(io("create", path))?;
    let properties = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_max_row_group_row_count(Some(262_144))
        .build();
    ArrowWriter::try_new(file, schema, Some(properties)).map_err(parquet(path))
}

fn write_one(path: &Path, schema: Arc<Schema>, columns: Vec<ArrayRef>) -> Result<()> {
    let batch = RecordBatch::try_new(schema.clone(), columns).map_err(arrow(path))?;
    let mut writer = parquet_writer(path, schema)?;
    writer.write(&batch).map_err(parquet(path))?;
    writer.close().map_err(parquet(path))?;
    Ok(())
}

fn field(name: &str, t: DataType) -> Field {
    Field::new(name, t, false)
}

fn list_field(name: &str, t: DataType) -> Field {
    Field::new(
        name,
        DataType::List(Arc::new(Field::new("item", t, true))),
        false,
    )
}

pub(crate) fn batches_schema() -> Arc<Schema> {
    Arc::new(Schema::new(vec![
        field("epoch", DataType::Int32),
        field("batch", DataType::Int32),
        list_field("pair_ids", DataType::Int64),
        list_field("positive_class", DataType::Int32),
        field("shuffled_count", DataType::Int32),
        field("distinct_scenes", DataType::Int32),
        field("duplicate_instruction_pairs", DataType::Int32),
    ]))
}

pub(crate) fn goals_schema() -> Arc<Schema> {
    Arc::new(Schema::new(vec![
        field("episode_id", DataType::Utf8),
        field("episode_index", DataType::Int64),
        field("frame_index", DataType::Int32),
        field("sample", DataType::Int32),
        field("goal_frame_index", DataType::Int32),
        field("goal_is_final", DataType::Boolean),
        field("labeled", DataType::Boolean),
    ]))
}

#[allow(
    clippy::too_many_lines,
    reason = "one pass writing the five files in order, sharing the accumulators"
)]
pub(crate) fn write_plan(
    root: &Path,
    options: &PlanOptions,
    split: &SplitParams,
    episodes: &[PlanEpisode],
    pairs: &[Pair],
    single_frame: u64,
    progress: &dyn Progress,
) -> Result<PlanInfo> {
    let final_dir = plan_dir(root, options.budget, options.seed);
    let parent = final_dir.parent().unwrap_or(root).to_path_buf();
    let name = final_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stage = parent.join(format!(".{name}.tmp"));
    std::fs::create_dir_all(&parent).map_err(io("create directory", &parent))?;
    if stage.exists() {
        std::fs::remove_dir_all(&stage).map_err(io("remove stale staging directory", &stage))?;
    }
    std::fs::create_dir(&stage).map_err(io("create directory", &stage))?;

    // episodes.parquet
    let path = stage.join("episodes.parquet");
    write_one(
        &path,
        Arc::new(Schema::new(vec![
            field("episode_id", DataType::Utf8),
            field("episode_index", DataType::Int64),
            field("length", DataType::Int64),
            field("scene_id", DataType::Utf8),
            field("labeled", DataType::Boolean),
            Field::new("task_index", DataType::Int64, true),
        ])),
        vec![
            Arc::new(StringArray::from_iter_values(
                episodes.iter().map(|e| e.episode_id.as_str()),
            )),
            Arc::new(Int64Array::from_iter_values(
                episodes.iter().map(|e| e.episode_index as i64),
            )),
            Arc::new(Int64Array::from_iter_values(
                episodes.iter().map(|e| e.length as i64),
            )),
            Arc::new(StringArray::from_iter_values(
                episodes.iter().map(|e| e.scene_id.as_str()),
            )),
            Arc::new(BooleanArray::from(
                episodes.iter().map(|e| e.labeled).collect::<Vec<_>>(),
            )),
            Arc::new(Int64Array::from(
                episodes
                    .iter()
                    .map(|e| e.task_index.map(|t| t as i64))
                    .collect::<Vec<_>>(),
            )),
        ],
    )?;

    // pairs.parquet
    let path = stage.join("pairs.parquet");
    write_one(
        &path,
        Arc::new(Schema::new(vec![
            field("pair_id", DataType::Int64),
            field("episode_id", DataType::Utf8),
            field("episode_index", DataType::Int64),
            field("start_frame_index", DataType::Int32),
            field("goal_frame_index", DataType::Int32),
            field("task_index", DataType::Int64),
            field("scene_id", DataType::Utf8),
        ])),
        vec![
            Arc::new(Int64Array::from_iter_values(0..pairs.len() as i64)),
            Arc::new(StringArray::from_iter_values(
                pairs
                    .iter()
                    .map(|p| episodes[p.episode as usize].episode_id.as_str()),
            )),
            Arc::new(Int64Array::from_iter_values(
                pairs.iter().map(|p| p.episode_index as i64),
            )),
            Arc::new(Int32Array::from_iter_values(
                pairs.iter().map(|p| p.start_frame as i32),
            )),
            Arc::new(Int32Array::from_iter_values(
                pairs.iter().map(|p| p.goal_frame as i32),
            )),
            Arc::new(Int64Array::from_iter_values(
                pairs.iter().map(|p| p.task_index as i64),
            )),
            Arc::new(StringArray::from_iter_values(
                pairs
                    .iter()
                    .map(|p| episodes[p.episode as usize].scene_id.as_str()),
            )),
        ],
    )?;

    // batches.parquet, one record batch per epoch.
    let path = stage.join("batches.parquet");
    let schema = batches_schema();
    let mut writer = parquet_writer(&path, schema.clone())?;
    let (mut shuffled_acc, mut grouped_acc, mut whole_acc) = (
        HalfAccumulator::default(),
        HalfAccumulator::default(),
        HalfAccumulator::default(),
    );
    let mut batches_per_epoch = 0;
    progress.stage("batches", u64::from(options.epochs));
    for epoch in 0..options.epochs {
        let batches = build_epoch(pairs, options, epoch);
        batches_per_epoch = batches.len() as u64;
        let mut ids_col = ListBuilder::new(Int64Builder::new());
        let mut class_col = ListBuilder::new(Int32Builder::new());
        let (mut lead_col, mut scenes_col, mut dup_col) = (Vec::new(), Vec::new(), Vec::new());
        for (ids, lead) in &batches {
            shuffled_acc.add(pairs, &ids[..*lead]);
            grouped_acc.add(pairs, &ids[*lead..]);
            let mut whole = HalfAccumulator::default();
            whole.add(pairs, ids);
            whole_acc.add(pairs, ids);
            for id in ids {
                ids_col.values().append_value(i64::from(*id));
            }
            ids_col.append(true);
            for c in positive_classes(pairs, ids) {
                class_col.values().append_value(c as i32);
            }
            class_col.append(true);
            lead_col.push(*lead as i32);
            scenes_col.push(whole.scenes as i32);
            dup_col.push(whole.duplicates as i32);
        }
        let n = batches.len() as i32;
        let columns: Vec<ArrayRef> = vec![
            Arc::new(Int32Array::from(vec![epoch as i32; n as usize])),
            Arc::new(Int32Array::from_iter_values(0..n)),
            Arc::new(ids_col.finish()),
            Arc::new(class_col.finish()),
            Arc::new(Int32Array::from(lead_col)),
            Arc::new(Int32Array::from(scenes_col)),
            Arc::new(Int32Array::from(dup_col)),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns).map_err(arrow(&path))?;
        writer.write(&batch).map_err(parquet(&path))?;
        progress.set_done(u64::from(epoch) + 1);
    }
    writer.close().map_err(parquet(&path))?;

    // goals.parquet, streamed.
    let path = stage.join("goals.parquet");
    let schema = goals_schema();
    let mut writer = parquet_writer(&path, schema.clone())?;
    let mut rows = GoalColumns::default();
    let (mut training_frames, mut goal_rows) = (0u64, 0u64);
    let (mut unlabeled_rows, mut unlabeled_final, mut unlabeled_offset) = (0u64, 0u64, 0u64);
    progress.stage("goals", episodes.len() as u64);
    for (i, e) in episodes.iter().enumerate() {
        let mut rng = Rng::new(options.seed, fnv1a(&e.episode_id));
        let frames = e.length.saturating_sub(1);
        training_frames += frames;
        for t in 0..frames {
            for s in 0..options.goal_samples {
                let goal = options
                    .goal_strategy
                    .sample(&mut rng, t, e.length, e.labeled);
                let is_final = goal == e.length - 1;
                if !e.labeled {
                    unlabeled_rows += 1;
                    unlabeled_final += u64::from(is_final);
                    unlabeled_offset += goal - t;
                }
                rows.push(e, t, s, goal, is_final);
                goal_rows += 1;
                if rows.len() == GOAL_ROWS_PER_BATCH {
                    writer
                        .write(&rows.take(&schema, &path)?)
                        .map_err(parquet(&path))?;
                }
            }
        }
        if i % 1024 == 0 || i + 1 == episodes.len() {
            progress.set_done(i as u64 + 1);
        }
    }
    if rows.len() > 0 {
        writer
            .write(&rows.take(&schema, &path)?)
            .map_err(parquet(&path))?;
    }
    writer.close().map_err(parquet(&path))?;

    let mut instructions: Vec<u64> = pairs.iter().map(|p| p.task_index).collect();
    instructions.sort_unstable();
    instructions.dedup();
    let mut scenes: Vec<u32> = pairs.iter().map(|p| p.scene).collect();
    scenes.sort_unstable();
    scenes.dedup();
    let labeled = episodes.iter().filter(|e| e.labeled).count() as u64;
    let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let info = PlanInfo {
        format_version: PLAN_FORMAT_VERSION,
        params: options.clone(),
        split: split.clone(),
        fingerprint: fingerprint(episodes, split),
        counts: PlanCounts {
            episodes: episodes.len() as u64,
            labeled_episodes: labeled,
            unlabeled_episodes: episodes.len() as u64 - labeled,
            single_frame_episodes: single_frame,
            pairs: pairs.len() as u64,
            instructions: instructions.len() as u64,
            scenes: scenes.len() as u64,
            batches_per_epoch,
            batches: batches_per_epoch * u64::from(options.epochs),
            training_frames,
            goal_rows,
        },
        batch_statistics: BatchStatistics {
            shuffled: shuffled_acc.finish(),
            grouped: grouped_acc.finish(),
            whole: whole_acc.finish(),
        },
        goal_statistics: GoalStatistics {
            unlabeled_final_share: ratio(unlabeled_final, unlabeled_rows),
            unlabeled_mean_offset: ratio(unlabeled_offset, unlabeled_rows),
        },
    };
    let path = stage.join("plan.json");
    let mut text = serde_json::to_string_pretty(&info).unwrap_or_default();
    text.push('\n');
    std::fs::write(&path, text).map_err(io("write", &path))?;

    // Swap into place: the old plan stays until the new one is complete.
    let old = parent.join(format!(".{name}.old"));
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io("remove", &old))?;
    }
    if final_dir.exists() {
        std::fs::rename(&final_dir, &old).map_err(io("move aside", &final_dir))?;
    }
    std::fs::rename(&stage, &final_dir).map_err(io("rename into place", &stage))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io("remove", &old))?;
    }
    Ok(info)
}

#[derive(Default)]
struct GoalColumns {
    ids: Vec<String>,
    index: Vec<i64>,
    frame: Vec<i32>,
    sample: Vec<i32>,
    goal: Vec<i32>,
    is_final: Vec<bool>,
    labeled: Vec<bool>,
}

impl GoalColumns {
    fn len(&self) -> usize {
        self.frame.len()
    }

    fn push(&mut self, e: &PlanEpisode, t: u64, s: u32, goal: u64, is_final: bool) {
        self.ids.push(e.episode_id.clone());
        self.index.push(e.episode_index as i64);
        self.frame.push(t as i32);
        self.sample.push(s as i32);
        self.goal.push(goal as i32);
        self.is_final.push(is_final);
        self.labeled.push(e.labeled);
    }

    fn take(&mut self, schema: &Arc<Schema>, path: &Path) -> Result<RecordBatch> {
        let columns: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from_iter_values(self.ids.drain(..))),
            Arc::new(Int64Array::from(std::mem::take(&mut self.index))),
            Arc::new(Int32Array::from(std::mem::take(&mut self.frame))),
            Arc::new(Int32Array::from(std::mem::take(&mut self.sample))),
            Arc::new(Int32Array::from(std::mem::take(&mut self.goal))),
            Arc::new(BooleanArray::from(std::mem::take(&mut self.is_final))),
            Arc::new(BooleanArray::from(std::mem::take(&mut self.labeled))),
        ];
        RecordBatch::try_new(schema.clone(), columns).map_err(arrow(path))
    }
}
