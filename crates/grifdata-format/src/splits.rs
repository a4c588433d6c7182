//! `meta/grif/splits.parquet`: which episodes are held out for evaluation and which labeled
//! training episodes each annotation budget keeps. Written by `grifdata split`, one row per
//! episode; the parameters travel in the file's schema metadata (`grifdata.split`).

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::{ArrayRef, BooleanArray, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use crate::error::{FormatError, Result};
use crate::manifest::Manifest;
use crate::reader;

/// Location of the table relative to the dataset root.
pub const SPLITS_PATH: &str = "meta/grif/splits.parquet";
/// Schema metadata key holding [`SplitParams`] as JSON.
pub const PARAMS_KEY: &str = "grifdata.split";

/// How the split was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitParams {
    /// Seed of the hash.
    pub seed: u64,
    /// `episode`, `scene` or `instruction`.
    pub holdout_by: String,
    /// Share of labeled units held out (the threshold on the hash).
    pub holdout_fraction: f64,
    /// Budgets, descending.
    pub budgets: Vec<u64>,
}

/// One episode's assignment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitRow {
    /// Row of the episode table.
    pub episode_index: u64,
    /// Stable id from the manifest.
    pub episode_id: String,
    /// Has an instruction.
    pub labeled: bool,
    /// In the held-out evaluation set.
    pub heldout: bool,
    /// Per budget (in [`SplitParams::budgets`] order): its instruction is visible to training.
    pub in_budget: Vec<bool>,
}

/// The whole table.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitTable {
    /// Parameters.
    pub params: SplitParams,
    /// One row per episode, in episode order.
    pub rows: Vec<SplitRow>,
}

fn budget_column(budget: u64) -> String {
    format!("budget_{budget}")
}

/// Writes the table atomically.
pub fn write_splits(root: &Path, table: &SplitTable) -> Result<PathBuf> {
    let path = root.join(SPLITS_PATH);
    let temporary = root.join("meta/grif/.splits.parquet.tmp");
    let params = serde_json::to_string(&table.params).map_err(|cause| FormatError::Json {
        path: path.clone(),
        cause,
    })?;
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new("episode_id", DataType::Utf8, false),
        Field::new("labeled", DataType::Boolean, false),
        Field::new("split", DataType::Utf8, false),
    ];
    for b in &table.params.budgets {
        fields.push(Field::new(budget_column(*b), DataType::Boolean, false));
    }
    let schema = Arc::new(Schema::new_with_metadata(
        fields,
        HashMap::from([(PARAMS_KEY.to_owned(), params)]),
    ));
    let rows = &table.rows;
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| r.episode_index as i64),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.episode_id.as_str()),
        )),
        Arc::new(BooleanArray::from(
            rows.iter().map(|r| r.labeled).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from_iter_values(
            rows.iter()
                .map(|r| if r.heldout { "heldout" } else { "train" }),
        )),
    ];
    for (k, _) in table.params.budgets.iter().enumerate() {
        columns.push(Arc::new(BooleanArray::from(
            rows.iter()
                .map(|r| r.in_budget.get(k).copied().unwrap_or(false))
                .collect::<Vec<_>>(),
        )));
    }
    let batch =
        RecordBatch::try_new(schema.clone(), columns).map_err(|cause| FormatError::Arrow {
            path: path.clone(),
            cause,
        })?;
    crate::paraphrases::write_batch_atomically(&path, &temporary, schema, &batch)?;
    Ok(path)
}

/// Reads the table, or `None` when the dataset has no split.
pub fn read_splits(root: &Path) -> Result<Option<SplitTable>> {
    let path = root.join(SPLITS_PATH);
    if !path.exists() {
        return Ok(None);
    }
    let invalid = |message: String| FormatError::Invalid {
        message,
        path: path.clone(),
    };
    let builder = reader::parquet_reader(&path)?;
    let params: SplitParams = builder
        .schema()
        .metadata()
        .get(PARAMS_KEY)
        .and_then(|text| serde_json::from_str(text).ok())
        .ok_or_else(|| {
            invalid(format!(
                "has no {PARAMS_KEY} metadata; split the dataset again"
            ))
        })?;
    let mut rows = Vec::new();
    for batch in reader::read_parquet(&path)? {
        let index = reader::int64_column(&batch, "episode_index", &path)?;
        let column = |name: &str| {
            batch.column_by_name(name).ok_or_else(|| {
                invalid(format!(
                    "column {name:?} is missing; split the dataset again"
                ))
            })
        };
        let ids = column("episode_id")?
            .as_string_opt::<i32>()
            .ok_or_else(|| invalid("episode_id is not text".into()))?
            .clone();
        let labeled = column("labeled")?
            .as_boolean_opt()
            .ok_or_else(|| invalid("labeled is not boolean".into()))?
            .clone();
        let split = column("split")?
            .as_string_opt::<i32>()
            .ok_or_else(|| invalid("split is not text".into()))?
            .clone();
        let budgets: Vec<BooleanArray> = params
            .budgets
            .iter()
            .map(|b| {
                column(&budget_column(*b))?
                    .as_boolean_opt()
                    .cloned()
                    .ok_or_else(|| invalid(format!("{} is not boolean", budget_column(*b))))
            })
            .collect::<Result<_>>()?;
        for i in 0..batch.num_rows() {
            rows.push(SplitRow {
                episode_index: index.value(i).max(0) as u64,
                episode_id: ids.value(i).to_owned(),
                labeled: labeled.value(i),
                heldout: split.value(i) == "heldout",
                in_budget: budgets.iter().map(|b| b.value(i)).collect(),
            });
        }
    }
    Ok(Some(SplitTable { params, rows }))
}

/// Everything wrong with a split, as sentences (empty when it is sound).
#[must_use]
pub fn check_splits(table: &SplitTable, manifest: &Manifest) -> Vec<String> {
    let mut problems = Vec::new();
    let ids: HashSet<&str> = table.rows.iter().map(|r| r.episode_id.as_str()).collect();
    let missing = manifest
        .episodes
        .iter()
        .filter(|e| !ids.contains(e.provenance.episode_id.as_str()))
        .count();
    if missing > 0 || table.rows.len() != manifest.episodes.len() {
        problems.push(format!(
            "covers {} episodes but the dataset has {} ({missing} without a row): the dataset changed since the split; split it again",
            table.rows.len(),
            manifest.episodes.len()
        ));
    }
    let budgets = &table.params.budgets;
    if budgets.windows(2).any(|w| w[0] <= w[1]) {
        problems.push(format!("budgets {budgets:?} are not strictly descending"));
    }
    let labeled: HashMap<&str, bool> = manifest
        .episodes
        .iter()
        .map(|e| {
            (
                e.provenance.episode_id.as_str(),
                e.provenance.instruction.is_some(),
            )
        })
        .collect();
    let pool = table
        .rows
        .iter()
        .filter(|r| r.labeled && !r.heldout)
        .count() as u64;
    for r in &table.rows {
        if labeled
            .get(r.episode_id.as_str())
            .is_some_and(|l| *l != r.labeled)
        {
            problems.push(format!(
                "episode {} is marked labeled={} but the manifest says otherwise",
                r.episode_id, r.labeled
            ));
        }
        if r.heldout && !r.labeled {
            problems.push(format!(
                "episode {} is held out but unlabeled",
                r.episode_id
            ));
        }
        for (k, inside) in r.in_budget.iter().enumerate() {
            if *inside && (r.heldout || !r.labeled) {
                problems.push(format!("episode {} is in budget {} but is held out or unlabeled (held-out and train must be disjoint)", r.episode_id, budgets[k]));
            }
            // Nesting: a member of a smaller budget is in every larger one.
            if *inside && k > 0 && !r.in_budget[k - 1] {
                problems.push(format!(
                    "episode {} is in budget {} but not in budget {}: budgets must be nested",
                    r.episode_id,
                    budgets[k],
                    budgets[k - 1]
                ));
            }
        }
    }
    for (k, b) in budgets.iter().enumerate() {
        let count = table
            .rows
            .iter()
            .filter(|r| r.in_budget.get(k).copied().unwrap_or(false))
            .count() as u64;
        if *b > pool {
            problems.push(format!(
                "budget {b} exceeds the {pool} labeled training episodes"
            ));
        } else if count != *b {
            problems.push(format!("budget {b} holds {count} episodes"));
        }
    }
    problems.truncate(50);
    problems
}
