//! `meta/grif/paraphrases.parquet`: instruction paraphrases written by `grifdata augment`,
//! one row per (instruction, paraphrase). Replaced atomically as a whole.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::{Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::error::{FormatError, IoContext, Result};
use crate::reader;

/// Location of the table relative to the dataset root.
pub const PARAPHRASES_PATH: &str = "meta/grif/paraphrases.parquet";

/// One paraphrase of one instruction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParaphraseRow {
    /// The original instruction (a task string of the dataset).
    pub instruction: String,
    /// Its row in `meta/tasks.parquet`.
    pub task_index: u64,
    /// 0-based position among the instruction's paraphrases.
    pub paraphrase_index: u64,
    /// The paraphrase.
    pub text: String,
    /// `offline` or `openai`.
    pub provider: String,
    /// Model name (`lexicon-v1` for the offline provider).
    pub model: String,
    /// `sha256:` hash of the prompt template.
    pub prompt_hash: String,
    /// Requests (or generation rounds) it took to get this instruction's paraphrases.
    pub attempts: u64,
}

fn schema() -> Schema {
    let text = |name: &str| Field::new(name, DataType::Utf8, true);
    let int = |name: &str| Field::new(name, DataType::Int64, true);
    Schema::new(vec![
        text("instruction"),
        int("task_index"),
        int("paraphrase_index"),
        text("text"),
        text("provider"),
        text("model"),
        text("prompt_hash"),
        int("attempts"),
    ])
}

/// Writes the table, replacing any previous one only once the new file is complete.
pub fn write_paraphrases(root: &Path, rows: &[ParaphraseRow]) -> Result<PathBuf> {
    let path = root.join(PARAPHRASES_PATH);
    let temporary = root.join("meta/grif/.paraphrases.parquet.tmp");
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).io_context("create directory", parent)?;
    }
    let schema = Arc::new(schema());
    let strings = |f: &dyn Fn(&ParaphraseRow) -> &str| -> Arc<StringArray> {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let ints = |f: &dyn Fn(&ParaphraseRow) -> u64| -> Arc<Int64Array> {
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| f(r) as i64),
        ))
    };
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            strings(&|r| &r.instruction),
            ints(&|r| r.task_index),
            ints(&|r| r.paraphrase_index),
            strings(&|r| &r.text),
            strings(&|r| &r.provider),
            strings(&|r| &r.model),
            strings(&|r| &r.prompt_hash),
            ints(&|r| r.attempts),
        ],
    )
    .map_err(|cause| FormatError::Arrow {
        path: path.clone(),
        cause,
    })?;
    write_batch_atomically(&path, &temporary, schema, &batch)?;
    Ok(path)
}

/// Writes `batch` as a one-row-group Parquet file at `temporary`, then renames it to `path`, so
/// a reader sees the old table or the new one, never half of one.
pub(crate) fn write_batch_atomically(
    path: &Path,
    temporary: &Path,
    schema: Arc<Schema>,
    batch: &RecordBatch,
) -> Result<()> {
    let file = std::fs::File::create(temporary).io_context("create", temporary)?;
    let properties = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let parquet = |cause| FormatError::Parquet {
        path: temporary.to_path_buf(),
        cause,
    };
    let mut writer = ArrowWriter::try_new(file, schema, Some(properties)).map_err(parquet)?;
    writer.write(batch).map_err(parquet)?;
    writer.close().map_err(parquet)?;
    std::fs::rename(temporary, path).io_context("rename into place", temporary)
}

/// Reads the table, or `None` when the dataset has no paraphrases yet.
pub fn read_paraphrases(root: &Path) -> Result<Option<Vec<ParaphraseRow>>> {
    let path = root.join(PARAPHRASES_PATH);
    if !path.exists() {
        return Ok(None);
    }
    let mut rows = Vec::new();
    for batch in reader::read_parquet(&path)? {
        let text = |name: &str| -> Result<Vec<String>> {
            let column = batch
                .column_by_name(name)
                .ok_or_else(|| FormatError::Invalid {
                    message: format!("column {name:?} is missing; rerun `grifdata augment`"),
                    path: path.clone(),
                })?;
            let strings = column
                .as_string_opt::<i32>()
                .ok_or_else(|| FormatError::Invalid {
                    message: format!("column {name:?} is not a string column"),
                    path: path.clone(),
                })?;
            Ok(strings
                .iter()
                .map(|s| s.unwrap_or_default().to_owned())
                .collect())
        };
        let int = |name: &str| -> Result<Vec<u64>> {
            Ok(reader::int64_column(&batch, name, &path)?
                .values()
                .iter()
                .map(|v| (*v).max(0) as u64)
                .collect())
        };
        let (
            instruction,
            task_index,
            paraphrase_index,
            text_column,
            provider,
            model,
            prompt_hash,
            attempts,
        ) = (
            text("instruction")?,
            int("task_index")?,
            int("paraphrase_index")?,
            text("text")?,
            text("provider")?,
            text("model")?,
            text("prompt_hash")?,
            int("attempts")?,
        );
        for i in 0..batch.num_rows() {
            rows.push(ParaphraseRow {
                instruction: instruction[i].clone(),
                task_index: task_index[i],
                paraphrase_index: paraphrase_index[i],
                text: text_column[i].clone(),
                provider: provider[i].clone(),
                model: model[i].clone(),
                prompt_hash: prompt_hash[i].clone(),
                attempts: attempts[i],
            });
        }
    }
    Ok(Some(rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let rows: Vec<ParaphraseRow> = (0..3)
            .map(|i| ParaphraseRow {
                instruction: "open the drawer".into(),
                task_index: 1,
                paraphrase_index: i,
                text: format!("pull the drawer open {i}"),
                provider: "offline".into(),
                model: "lexicon-v1".into(),
                prompt_hash: "sha256:00".into(),
                attempts: 1,
            })
            .collect();
        write_paraphrases(dir.path(), &rows).unwrap();
        assert_eq!(read_paraphrases(dir.path()).unwrap().unwrap(), rows);
        assert!(
            !dir.path()
                .join("meta/grif/.paraphrases.parquet.tmp")
                .exists()
        );
    }
}
