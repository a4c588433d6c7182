//! `grifdata info` and `grifdata validate` at the process boundary, on good and broken datasets.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, BinaryArray, RecordBatch, StructArray, cast::AsArray};
use support::{grifdata, texts, write_sample_dataset};

const DATA_FILE: &str = "data/chunk-000/file-000.parquet";

fn sample(dir: &Path) -> std::path::PathBuf {
    let dataset = dir.join("ds");
    write_sample_dataset(&dataset, 6, 8);
    dataset
}

fn path_arg(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Runs validate, asserts exit 1 and one problem line containing every needle.
fn assert_problem(dataset: &Path, needles: &[&str]) {
    let output = grifdata(&["validate", path_arg(dataset)]);
    let (stdout, stderr) = texts(&output);
    assert_eq!(output.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stdout
            .lines()
            .any(|line| line.starts_with("problem: ") && needles.iter().all(|n| line.contains(n))),
        "no problem line with {needles:?} in:\n{stdout}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// Runs a command, asserts exit 1 with a single-line error containing every needle.
fn assert_one_line_error(args: &[&str], needles: &[&str]) {
    let output = grifdata(args);
    let (stdout, stderr) = texts(&output);
    assert_eq!(output.status.code(), Some(1), "{stdout}\n{stderr}");
    let lines: Vec<&str> = stderr.lines().collect();
    assert_eq!(lines.len(), 1, "expected one line, got:\n{stderr}");
    for needle in needles {
        assert!(
            lines[0].contains(needle),
            "{needle:?} not in {:?}",
            lines[0]
        );
    }
    assert!(lines[0].starts_with("error: "), "{}", lines[0]);
}

#[test]
fn a_fresh_dataset_validates_and_summarizes() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    let output = grifdata(&["validate", path_arg(&dataset)]);
    let (stdout, stderr) = texts(&output);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("valid (6 episodes, 54 frames, 54 images checked)"),
        "{stderr}"
    );

    let output = grifdata(&["info", path_arg(&dataset)]);
    let (stdout, _) = texts(&output);
    assert!(output.status.success());
    assert!(
        stdout.contains("episodes      6 (4 labeled, 2 unlabeled)"),
        "{stdout}"
    );
    assert!(stdout.contains("frames        54 at 5 fps"), "{stdout}");
    assert!(stdout.contains("cameras       cam0 64x48"), "{stdout}");
    assert!(
        stdout.contains("scenes        4: sample_scene_00 (2)"),
        "{stdout}"
    );
    assert!(stdout.contains("scripted (2), teleop (4)"), "{stdout}");

    let output = grifdata(&["info", "--json", path_arg(&dataset)]);
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["episodes"], 6);
    assert_eq!(json["frames"], 54);
    assert_eq!(json["labeled_episodes"], 4);
    assert_eq!(json["distinct_instructions"], 2);
    assert_eq!(json["cameras"][0]["width_px"], 64);
    assert_eq!(json["source_kinds"]["teleop"], 4);
    assert!(json["size_on_disk_bytes"].as_u64().unwrap() > 1000);
}

#[test]
fn the_lerobot_reference_dataset_is_valid() {
    let reference = grifdata_testdata::path("lerobot_v30_reference");
    let output = grifdata(&["validate", "--json", path_arg(&reference)]);
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(json["valid"], true, "{json}");
    assert_eq!(json["frames"], 31);
    assert_eq!(json["images"], 31);
    let output = grifdata(&["info", path_arg(&reference)]);
    let (stdout, _) = texts(&output);
    assert!(
        stdout.contains("episodes      4 (3 labeled, 1 unlabeled)"),
        "{stdout}"
    );
    assert!(stdout.contains("no grifdata manifest"), "{stdout}");
}

#[test]
fn missing_and_non_dataset_directories_get_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    for verb in ["info", "validate"] {
        assert_one_line_error(&[verb, path_arg(&missing)], &["does not exist", "nope"]);
        assert_one_line_error(
            &[verb, path_arg(dir.path())],
            &["not a dataset", "meta/info.json is missing"],
        );
    }
}

#[test]
fn a_truncated_data_file_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    let file = dataset.join(DATA_FILE);
    let bytes = std::fs::read(&file).unwrap();
    std::fs::write(&file, &bytes[..bytes.len() / 2]).unwrap();
    assert_problem(&dataset, &[DATA_FILE, "truncated"]);
    assert_one_line_error(
        &["info", path_arg(&dataset)],
        &["file-000.parquet", "truncated"],
    );
}

#[test]
fn wrong_totals_in_info_json_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    let info_path = dataset.join("meta/info.json");
    let mut info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&info_path).unwrap()).unwrap();
    info["total_frames"] = serde_json::json!(60);
    std::fs::write(&info_path, serde_json::to_vec_pretty(&info).unwrap()).unwrap();
    assert_problem(
        &dataset,
        &[
            "meta/info.json",
            "total_frames is 60 but the data files hold 54 rows",
        ],
    );
    assert_one_line_error(
        &["info", path_arg(&dataset)],
        &["total_frames is 60", "info.json"],
    );
}

#[test]
fn tasks_without_pandas_metadata_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    let schema = Arc::new(arrow_schema::Schema::new(vec![
        arrow_schema::Field::new("task_index", arrow_schema::DataType::Int64, true),
        arrow_schema::Field::new("task", arrow_schema::DataType::Utf8, true),
    ]));
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(arrow_array::Int64Array::from(vec![0, 1, 2])),
            Arc::new(arrow_array::StringArray::from(vec![
                "pick up the red block",
                "open the drawer",
                "",
            ])),
        ],
    )
    .unwrap();
    let file = std::fs::File::create(dataset.join("meta/tasks.parquet")).unwrap();
    let mut writer = parquet::arrow::ArrowWriter::try_new(file, schema, None).unwrap();
    writer.write(&batch).unwrap();
    writer.close().unwrap();
    assert_problem(
        &dataset,
        &["meta/tasks.parquet", "no pandas index metadata"],
    );
    assert_one_line_error(
        &["info", path_arg(&dataset)],
        &["tasks.parquet", "pandas index metadata"],
    );
}

#[test]
fn a_corrupt_image_is_reported_with_its_row() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    let file = dataset.join(DATA_FILE);
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(
        std::fs::File::open(&file).unwrap(),
    )
    .unwrap();
    let schema = reader.schema().clone();
    let batches: Vec<RecordBatch> = reader.build().unwrap().map(Result::unwrap).collect();
    let out = std::fs::File::create(&file).unwrap();
    let mut writer = parquet::arrow::ArrowWriter::try_new(out, schema.clone(), None).unwrap();
    let mut row = 0;
    for batch in batches {
        let images = batch.column(0).as_struct();
        let bytes = images.column(0).as_binary::<i32>();
        let replaced: Vec<&[u8]> = (0..bytes.len())
            .map(|i| {
                if row + i == 3 {
                    &b"\xff\xd8 not really a jpeg"[..]
                } else {
                    bytes.value(i)
                }
            })
            .collect();
        row += bytes.len();
        let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
        columns[0] = Arc::new(StructArray::new(
            images.fields().clone(),
            vec![
                Arc::new(BinaryArray::from(replaced)),
                images.column(1).clone(),
            ],
            None,
        ));
        writer
            .write(&RecordBatch::try_new(schema.clone(), columns).unwrap())
            .unwrap();
    }
    writer.close().unwrap();
    assert_problem(&dataset, &[DATA_FILE, "row 3", "does not decode"]);
    // info reads metadata only; it must still work and not panic.
    assert!(grifdata(&["info", path_arg(&dataset)]).status.success());
}

#[test]
fn stale_stats_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    let stats_path = dataset.join("meta/stats.json");
    let mut stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&stats_path).unwrap()).unwrap();
    stats["observation.state"]["mean"][2] = serde_json::json!(42.0);
    std::fs::write(&stats_path, serde_json::to_vec(&stats).unwrap()).unwrap();
    assert_problem(
        &dataset,
        &["meta/stats.json", "observation.state.mean[2] is 42"],
    );
}

#[test]
fn broken_index_continuity_is_reported_with_every_problem() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    // Drop the manifest and corrupt the episode table's episode order: two different problems.
    let manifest = dataset.join("meta/grif/manifest.json");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    json["episodes"][1]["instruction"] = serde_json::json!("something else");
    json["episodes"][2]["length"] = serde_json::json!(99);
    std::fs::write(&manifest, serde_json::to_vec(&json).unwrap()).unwrap();
    let output = grifdata(&["validate", path_arg(&dataset)]);
    let (stdout, _) = texts(&output);
    assert_eq!(output.status.code(), Some(1));
    assert!(
        stdout.contains("episode 1 has instruction Some(\"something else\")"),
        "{stdout}"
    );
    assert!(stdout.contains("episode 2 has length 99 here"), "{stdout}");
}

#[test]
fn an_incomplete_dataset_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = sample(dir.path());
    std::fs::write(dataset.join(".grif-incomplete"), b"").unwrap();
    for verb in ["info", "validate"] {
        assert_one_line_error(
            &[verb, path_arg(&dataset)],
            &["incomplete", "rerun the command"],
        );
    }
}
