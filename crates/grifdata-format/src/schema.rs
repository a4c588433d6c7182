//! Arrow schemas of the three Parquet tables, derived from `info.json` features so that the
//! writer and the validator agree by construction.

use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::{Array, ArrayRef, BinaryArray, Float64Array, Int64Array, ListArray};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Fields, Schema};
use indexmap::IndexMap;
use serde_json::{Value, json};

use crate::info::Feature;
use crate::stats::{STAT_NAMES, StatsSummary};

/// Name of list children, as pyarrow writes them (arrow-rs would say `item`).
pub const LIST_ELEMENT: &str = "element";

fn numpy_to_arrow(dtype: &str) -> Option<DataType> {
    Some(match dtype {
        "float32" => DataType::Float32,
        "float64" => DataType::Float64,
        "int64" => DataType::Int64,
        "int32" => DataType::Int32,
        "bool" => DataType::Boolean,
        "string" => DataType::Utf8,
        _ => return None,
    })
}

/// The struct every image cell is: `{bytes: binary, path: string}`.
#[must_use]
pub fn image_struct_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

/// The encoded frames of an image column (the `bytes` field of [`image_struct_fields`]), or
/// `None` when the column is not an image struct with a binary `bytes` field. The one place
/// that unpacks the image column: the writer's statistics, the validator and the trainer read
/// frames through it.
#[must_use]
pub fn image_bytes(column: &dyn Array) -> Option<&BinaryArray> {
    column
        .as_struct_opt()?
        .column_by_name("bytes")?
        .as_binary_opt::<i32>()
}

/// The Arrow type a feature is stored as, or `None` for dtypes grifdata does not know.
#[must_use]
pub fn arrow_type(feature: &Feature) -> Option<DataType> {
    if feature.dtype == "image" {
        return Some(DataType::Struct(image_struct_fields()));
    }
    let scalar = numpy_to_arrow(&feature.dtype)?;
    match feature.shape.as_slice() {
        [1] => Some(scalar),
        [n] => Some(DataType::FixedSizeList(
            Arc::new(Field::new(LIST_ELEMENT, scalar, true)),
            i32::try_from(*n).ok()?,
        )),
        _ => None,
    }
}

/// The `huggingface` schema metadata `datasets` reads to restore feature types.
#[must_use]
pub fn huggingface_metadata(features: &IndexMap<String, Feature>) -> String {
    let mut described = serde_json::Map::new();
    for (name, feature) in features {
        let value = if feature.dtype == "image" {
            json!({"_type": "Image"})
        } else if feature.shape == [1] {
            json!({"dtype": feature.dtype, "_type": "Value"})
        } else {
            json!({
                "feature": {"dtype": feature.dtype, "_type": "Value"},
                "length": feature.shape.first().copied().unwrap_or(0),
                "_type": "List",
            })
        };
        described.insert(name.clone(), value);
    }
    json!({"info": {"features": Value::Object(described)}}).to_string()
}

/// Schema of the data files. Features whose dtype is unknown are left out.
#[must_use]
pub fn data_schema(features: &IndexMap<String, Feature>) -> Schema {
    let fields: Vec<Field> = features
        .iter()
        .filter_map(|(name, feature)| arrow_type(feature).map(|t| Field::new(name, t, true)))
        .collect();
    let metadata = HashMap::from([("huggingface".to_owned(), huggingface_metadata(features))]);
    Schema::new(fields).with_metadata(metadata)
}

fn list_of(child: DataType) -> DataType {
    DataType::List(Arc::new(Field::new(LIST_ELEMENT, child, true)))
}

fn stat_type(feature: &Feature, stat: &str) -> DataType {
    if stat == "count" {
        list_of(DataType::Int64)
    } else if feature.is_visual() {
        list_of(list_of(list_of(DataType::Float64)))
    } else {
        list_of(DataType::Float64)
    }
}

/// Columns of the episode table before the stats.
pub const EPISODE_HEAD_COLUMNS: [&str; 7] = [
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
];

/// Schema of `meta/episodes/...parquet`: bookkeeping, flattened per-episode stats, file position.
#[must_use]
pub fn episodes_schema(features: &IndexMap<String, Feature>) -> Schema {
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, true),
        Field::new("tasks", list_of(DataType::Utf8), true),
    ];
    for name in &EPISODE_HEAD_COLUMNS[2..] {
        fields.push(Field::new(*name, DataType::Int64, true));
    }
    for (name, feature) in features {
        for stat in STAT_NAMES {
            fields.push(Field::new(
                format!("stats/{name}/{stat}"),
                stat_type(feature, stat),
                true,
            ));
        }
    }
    fields.push(Field::new(
        "meta/episodes/chunk_index",
        DataType::Int64,
        true,
    ));
    fields.push(Field::new(
        "meta/episodes/file_index",
        DataType::Int64,
        true,
    ));
    Schema::new(fields)
}

/// Builds a `list<element>` array from per-row lengths over a flat child array.
pub(crate) fn list_array(child_type: DataType, lengths: &[usize], values: ArrayRef) -> ListArray {
    ListArray::new(
        Arc::new(Field::new(LIST_ELEMENT, child_type, true)),
        OffsetBuffer::from_lengths(lengths.iter().copied()),
        values,
        None,
    )
}

/// The column of one stat over a group of episodes.
pub(crate) fn stat_column(summaries: &[&StatsSummary], stat: &str, is_image: bool) -> ArrayRef {
    if stat == "count" {
        let counts: Vec<i64> = summaries.iter().map(|s| s.count as i64).collect();
        let lengths = vec![1; summaries.len()];
        return Arc::new(list_array(
            DataType::Int64,
            &lengths,
            Arc::new(Int64Array::from(counts)),
        ));
    }
    let rows: Vec<&[f64]> = summaries
        .iter()
        .map(|s| s.get(stat).unwrap_or_default())
        .collect();
    let flat: Vec<f64> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    let row_lengths: Vec<usize> = rows.iter().map(|r| r.len()).collect();
    let values: ArrayRef = Arc::new(Float64Array::from(flat.clone()));
    if !is_image {
        return Arc::new(list_array(DataType::Float64, &row_lengths, values));
    }
    // Images: [channel][1][1].
    let singles = vec![1; flat.len()];
    let innermost = list_array(DataType::Float64, &singles, values);
    let middle = list_array(list_of(DataType::Float64), &singles, Arc::new(innermost));
    Arc::new(list_array(
        list_of(list_of(DataType::Float64)),
        &row_lengths,
        Arc::new(middle),
    ))
}

/// Schema of `meta/tasks.parquet`, with the `pandas` metadata that makes pandas (and so
/// lerobot) read the task text back as the `DataFrame` index. Layout as pandas 2.3 writes a
/// `DataFrame` whose index is named `task` (what lerobot 0.6 writes).
#[must_use]
pub fn tasks_schema() -> Schema {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{
            "name": null, "field_name": null, "pandas_type": "unicode",
            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}
        }],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "attributes": {},
        "creator": {"library": "grifdata", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.3.3"
    });
    Schema::new(vec![
        Field::new("task_index", DataType::Int64, true),
        Field::new("task", DataType::Utf8, true),
    ])
    .with_metadata(HashMap::from([("pandas".to_owned(), pandas.to_string())]))
}

/// The index column named by pandas metadata, if the metadata is present and well formed.
#[must_use]
pub fn pandas_index_column(metadata: &arrow_schema::Metadata) -> Option<String> {
    let pandas: Value = serde_json::from_str(metadata.get("pandas")?).ok()?;
    let column = pandas.get("index_columns")?.as_array()?.first()?;
    column.as_str().map(str::to_owned)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn features() -> IndexMap<String, Feature> {
        let names: Vec<String> = (0..7).map(|i| format!("c{i}")).collect();
        IndexMap::from([
            (
                "observation.images.cam0".to_owned(),
                Feature::image(128, 128),
            ),
            ("observation.state".to_owned(), Feature::vector(&names)),
            ("timestamp".to_owned(), Feature::scalar("float32")),
            ("index".to_owned(), Feature::scalar("int64")),
        ])
    }

    #[test]
    fn data_schema_matches_lerobot_types() {
        let schema = data_schema(&features());
        assert_eq!(
            schema.field(0).data_type(),
            &DataType::Struct(image_struct_fields())
        );
        match schema.field(1).data_type() {
            DataType::FixedSizeList(child, 7) => assert_eq!(child.name(), "element"),
            other => panic!("{other:?}"),
        }
        assert_eq!(schema.field(2).data_type(), &DataType::Float32);
        let hf: Value = serde_json::from_str(&schema.metadata()["huggingface"]).unwrap();
        assert_eq!(hf["info"]["features"]["observation.state"]["length"], 7);
        assert_eq!(
            hf["info"]["features"]["observation.images.cam0"]["_type"],
            "Image"
        );
    }

    #[test]
    fn episode_schema_has_ten_stats_per_feature() {
        let schema = episodes_schema(&features());
        assert_eq!(schema.fields().len(), 7 + 4 * 10 + 2);
        assert_eq!(
            schema
                .field_with_name("stats/observation.images.cam0/mean")
                .unwrap()
                .data_type(),
            &list_of(list_of(list_of(DataType::Float64)))
        );
    }

    #[test]
    fn tasks_schema_names_its_pandas_index() {
        assert_eq!(
            pandas_index_column(tasks_schema().metadata()).as_deref(),
            Some("task")
        );
    }
}
