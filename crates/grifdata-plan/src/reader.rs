//! Reading a plan: checked against the dataset, batches streamed in order.

use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{Int32Type, Int64Type};
use arrow_array::{Array, RecordBatch};
use grifdata_format::Manifest;
use grifdata_format::splits::read_splits;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};

use crate::error::{PlanError, Result, io, parquet};
use crate::{PLAN_FORMAT_VERSION, Pair, PlanEpisode, PlanInfo, fingerprint, plan_dir};

/// A plan on disk, checked against the dataset it was made for.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Its directory.
    pub dir: PathBuf,
    /// `plan.json`.
    pub info: PlanInfo,
    /// The training episodes (`episodes.parquet`).
    pub episodes: Vec<PlanEpisode>,
    /// The pairs (`pairs.parquet`), indexed by pair id.
    pub pairs: Vec<Pair>,
}

/// One batch of `batches.parquet`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Batch {
    /// Epoch.
    pub epoch: u32,
    /// Batch within the epoch.
    pub batch: u32,
    /// Pair ids.
    pub pair_ids: Vec<u32>,
    /// Positive class per entry: equal classes share an instruction.
    pub positive_class: Vec<u32>,
    /// How many leading entries came from the shuffled order.
    pub shuffled_count: usize,
}

/// One row of `goals.parquet`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GoalRow {
    /// Stable episode id.
    pub episode_id: String,
    /// Dataset episode row.
    pub episode_index: u64,
    /// Current frame.
    pub frame_index: u32,
    /// Sample number for this frame.
    pub sample: u32,
    /// Goal frame.
    pub goal_frame_index: u32,
    /// The goal is the final frame.
    pub goal_is_final: bool,
    /// The episode's instruction is visible at this budget.
    pub labeled: bool,
}

fn invalid(path: &Path, message: impl Into<String>) -> PlanError {
    PlanError::Invalid {
        message: message.into(),
        path: path.to_path_buf(),
    }
}

fn open_parquet(path: &Path, batch_rows: usize) -> Result<ParquetRecordBatchReader> {
    let file = File::open(path).map_err(io("open", path))?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(parquet(path))?
        .with_batch_size(batch_rows)
        .build()
        .map_err(parquet(path))
}

fn read_all(path: &Path) -> Result<Vec<RecordBatch>> {
    open_parquet(path, 65_536)?
        .map(|b| b.map_err(|cause| invalid(path, cause.to_string())))
        .collect()
}

fn i64s<'a>(
    batch: &'a RecordBatch,
    name: &str,
    path: &Path,
) -> Result<&'a arrow_array::Int64Array> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_primitive_opt::<Int64Type>())
        .ok_or_else(|| invalid(path, format!("column {name} (int64) is missing")))
}

fn i32s<'a>(
    batch: &'a RecordBatch,
    name: &str,
    path: &Path,
) -> Result<&'a arrow_array::Int32Array> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_primitive_opt::<Int32Type>())
        .ok_or_else(|| invalid(path, format!("column {name} (int32) is missing")))
}

fn strings<'a>(
    batch: &'a RecordBatch,
    name: &str,
    path: &Path,
) -> Result<&'a arrow_array::StringArray> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_string_opt::<i32>())
        .ok_or_else(|| invalid(path, format!("column {name} (string) is missing")))
}

fn bools<'a>(
    batch: &'a RecordBatch,
    name: &str,
    path: &Path,
) -> Result<&'a arrow_array::BooleanArray> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_boolean_opt())
        .ok_or_else(|| invalid(path, format!("column {name} (bool) is missing")))
}

impl Plan {
    /// Opens the plan for `budget` and `seed` of the dataset at `root`, refusing it when the
    /// dataset or its split changed under the plan's episodes (appended episodes are fine).
    pub fn open(root: &Path, budget: u64, seed: u64) -> Result<Plan> {
        Self::open_dir(root, &plan_dir(root, budget, seed))
    }

    /// Opens the plan in `dir` (see [`Plan::open`]).
    pub fn open_dir(root: &Path, dir: &Path) -> Result<Plan> {
        let json = dir.join("plan.json");
        if !json.is_file() {
            return Err(PlanError::Missing(dir.to_path_buf()));
        }
        let text = std::fs::read_to_string(&json).map_err(io("read", &json))?;
        let info: PlanInfo = serde_json::from_str(&text)
            .map_err(|e| invalid(&json, format!("not a plan.json: {e}")))?;
        if info.format_version != PLAN_FORMAT_VERSION {
            return Err(invalid(
                &json,
                format!(
                    "plan format {} but this grifdata reads {PLAN_FORMAT_VERSION}",
                    info.format_version
                ),
            ));
        }
        let path = dir.join("episodes.parquet");
        let mut episodes = Vec::new();
        for b in read_all(&path)? {
            let ids = strings(&b, "episode_id", &path)?;
            let index = i64s(&b, "episode_index", &path)?;
            let length = i64s(&b, "length", &path)?;
            let scene = strings(&b, "scene_id", &path)?;
            let labeled = bools(&b, "labeled", &path)?;
            let task = i64s(&b, "task_index", &path)?;
            for r in 0..b.num_rows() {
                episodes.push(PlanEpisode {
                    episode_id: ids.value(r).to_owned(),
                    episode_index: index.value(r) as u64,
                    length: length.value(r) as u64,
                    scene_id: scene.value(r).to_owned(),
                    labeled: labeled.value(r),
                    task_index: (!task.is_null(r)).then(|| task.value(r) as u64),
                });
            }
        }
        if fingerprint(&episodes, &info.split) != info.fingerprint {
            return Err(invalid(
                &path,
                "does not match the fingerprint in plan.json (edited or damaged)",
            ));
        }
        check_fresh(root, dir, &info, &episodes)?;
        let path = dir.join("pairs.parquet");
        let mut pairs = Vec::new();
        let scene_of: std::collections::HashMap<&str, u32> = {
            let mut m = std::collections::HashMap::new();
            for e in &episodes {
                let next = m.len() as u32;
                m.entry(e.scene_id.as_str()).or_insert(next);
            }
            m
        };
        let row_of: std::collections::HashMap<&str, usize> = episodes
            .iter()
            .enumerate()
            .map(|(i, e)| (e.episode_id.as_str(), i))
            .collect();
        for b in read_all(&path)? {
            let ids = strings(&b, "episode_id", &path)?;
            let start = i32s(&b, "start_frame_index", &path)?;
            let goal = i32s(&b, "goal_frame_index", &path)?;
            let task = i64s(&b, "task_index", &path)?;
            for r in 0..b.num_rows() {
                let Some(&episode) = row_of.get(ids.value(r)) else {
                    return Err(invalid(
                        &path,
                        format!(
                            "pair {} names an episode not in episodes.parquet",
                            pairs.len()
                        ),
                    ));
                };
                let e = &episodes[episode];
                pairs.push(Pair {
                    episode: episode as u32,
                    episode_index: e.episode_index,
                    start_frame: start.value(r) as u32,
                    goal_frame: goal.value(r) as u32,
                    task_index: task.value(r) as u64,
                    scene: scene_of[e.scene_id.as_str()],
                });
            }
        }
        if pairs.len() as u64 != info.counts.pairs {
            return Err(invalid(
                &path,
                format!(
                    "holds {} pairs, plan.json says {}",
                    pairs.len(),
                    info.counts.pairs
                ),
            ));
        }
        Ok(Plan {
            dir: dir.to_path_buf(),
            info,
            episodes,
            pairs,
        })
    }

    /// The batches in order (epoch by epoch), read one at a time.
    pub fn batches(&self) -> Result<Batches> {
        let path = self.dir.join("batches.parquet");
        Ok(Batches {
            reader: open_parquet(&path, 1)?,
            pending: None,
            row: 0,
            pairs: self.pairs.len(),
            path,
        })
    }

    /// The goal rows in order, read in blocks of 8,192 rows.
    pub fn goals(&self) -> Result<Goals> {
        let path = self.dir.join("goals.parquet");
        Ok(Goals {
            reader: open_parquet(&path, 8192)?,
            pending: None,
            row: 0,
            path,
        })
    }
}

/// Refuses a plan whose episodes moved, changed length or got another split assignment.
fn check_fresh(root: &Path, dir: &Path, info: &PlanInfo, episodes: &[PlanEpisode]) -> Result<()> {
    let stale = |reason: String| PlanError::Stale {
        dir: dir.to_path_buf(),
        reason,
    };
    let manifest =
        Manifest::read(root)?.ok_or_else(|| PlanError::NoManifest(root.to_path_buf()))?;
    for e in episodes {
        match manifest.episodes.get(e.episode_index as usize) {
            Some(m) if m.provenance.episode_id == e.episode_id && m.length == e.length => {}
            Some(m) => {
                return Err(stale(format!(
                    "episode {} was row {} with {} frames; that row now holds episode {} with {} frames",
                    e.episode_id, e.episode_index, e.length, m.provenance.episode_id, m.length
                )));
            }
            None => {
                return Err(stale(format!(
                    "episode {} (row {}) is gone: the dataset has {} episodes",
                    e.episode_id,
                    e.episode_index,
                    manifest.episodes.len()
                )));
            }
        }
    }
    if let Some(split) = read_splits(root)? {
        if split.params != info.split {
            return Err(stale(format!(
                "the split was remade (seed {}, budgets {:?}; the plan was made on seed {}, budgets {:?})",
                split.params.seed, split.params.budgets, info.split.seed, info.split.budgets
            )));
        }
        let k = split
            .params
            .budgets
            .iter()
            .position(|b| *b == info.params.budget);
        for e in episodes {
            let row = split.rows.get(e.episode_index as usize);
            let ok = row.is_some_and(|r| {
                r.episode_id == e.episode_id
                    && !r.heldout
                    && k.and_then(|k| r.in_budget.get(k).copied()).unwrap_or(false) == e.labeled
            });
            if !ok {
                return Err(stale(format!(
                    "episode {} no longer has the split assignment the plan used",
                    e.episode_id
                )));
            }
        }
    }
    Ok(())
}

/// Iterator over [`Batch`]es.
pub struct Batches {
    reader: ParquetRecordBatchReader,
    pending: Option<RecordBatch>,
    row: usize,
    pairs: usize,
    path: PathBuf,
}

impl Batches {
    fn decode(&self, b: &RecordBatch, r: usize) -> Result<Batch> {
        let path = &self.path;
        let list_i64 = |name: &str| -> Result<Vec<i64>> {
            let col = b
                .column_by_name(name)
                .and_then(|c| c.as_list_opt::<i32>())
                .ok_or_else(|| invalid(path, format!("column {name} (list) is missing")))?;
            let v = col.value(r);
            if let Some(v) = v.as_primitive_opt::<Int64Type>() {
                Ok(v.values().to_vec())
            } else if let Some(v) = v.as_primitive_opt::<Int32Type>() {
                Ok(v.values().iter().map(|x| i64::from(*x)).collect())
            } else {
                Err(invalid(path, format!("column {name} holds no integers")))
            }
        };
        let ids = list_i64("pair_ids")?;
        let classes = list_i64("positive_class")?;
        if ids.len() != classes.len() || ids.iter().any(|i| *i < 0 || *i as usize >= self.pairs) {
            return Err(invalid(
                path,
                format!("batch row {} is inconsistent with pairs.parquet", self.row),
            ));
        }
        Ok(Batch {
            epoch: i32s(b, "epoch", path)?.value(r) as u32,
            batch: i32s(b, "batch", path)?.value(r) as u32,
            pair_ids: ids.iter().map(|i| *i as u32).collect(),
            positive_class: classes.iter().map(|i| *i as u32).collect(),
            shuffled_count: i32s(b, "shuffled_count", path)?.value(r) as usize,
        })
    }
}

impl Iterator for Batches {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(b) = &self.pending
                && self.row < b.num_rows()
            {
                let out = self.decode(b, self.row);
                self.row += 1;
                return Some(out);
            }
            match self.reader.next()? {
                Ok(b) => {
                    self.pending = Some(b);
                    self.row = 0;
                }
                Err(e) => return Some(Err(invalid(&self.path, e.to_string()))),
            }
        }
    }
}

/// Iterator over [`GoalRow`]s.
pub struct Goals {
    reader: ParquetRecordBatchReader,
    pending: Option<RecordBatch>,
    row: usize,
    path: PathBuf,
}

impl Iterator for Goals {
    type Item = Result<GoalRow>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(b) = &self.pending
                && self.row < b.num_rows()
            {
                let r = self.row;
                self.row += 1;
                let path = &self.path;
                let row = (|| {
                    Ok(GoalRow {
                        episode_id: strings(b, "episode_id", path)?.value(r).to_owned(),
                        episode_index: i64s(b, "episode_index", path)?.value(r) as u64,
                        frame_index: i32s(b, "frame_index", path)?.value(r) as u32,
                        sample: i32s(b, "sample", path)?.value(r) as u32,
                        goal_frame_index: i32s(b, "goal_frame_index", path)?.value(r) as u32,
                        goal_is_final: bools(b, "goal_is_final", path)?.value(r),
                        labeled: bools(b, "labeled", path)?.value(r),
                    })
                })();
                return Some(row);
            }
            match self.reader.next()? {
                Ok(b) => {
                    self.pending = Some(b);
                    self.row = 0;
                }
                Err(e) => return Some(Err(invalid(&self.path, e.to_string()))),
            }
        }
    }
}
