//! RLDS (TFDS `TFRecord`) datasets from a real writer: shards written by the Python `tfrecord`
//! package, with `dataset_info.json` and `features.json` modelled on TFDS's robotics dummy
//! data (`tests/interop/make_rlds.py`; `data/rlds/`). Every layout ingests with no recipe;
//! the tests check the episode counts and lengths at the dataset's rate, the labels, a
//! colour patch of the first frame (orientation and RGB order), the first state and action
//! rows with their names, the provenance, and that broken shards are named skips with the
//! rest ingested.

use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::Float32Type;
use grifdata_format::reader::Dataset;
use grifdata_format::{Manifest, SourceFormat, SourceRange};
use grifdata_ingest::shard::Shard;
use grifdata_ingest::{ImageOptions, IngestOptions, IngestReport, Recipe, Silent, Skip, ingest};

use crate::bad_inputs::first_frames;

fn rlds(relative: &str) -> PathBuf {
    grifdata_testdata::path(&format!("rlds/{relative}"))
}

/// Options at `fps`, frames stored at the fixtures' own 64x48.
fn options(source: PathBuf, out: &Path, fps: u32) -> IngestOptions {
    IngestOptions {
        sources: vec![source],
        out: out.to_path_buf(),
        recipe: None,
        fps,
        image: ImageOptions {
            width: 64,
            height: 48,
            ..ImageOptions::default()
        },
        jobs: 2,
        overwrite: false,
        strict: false,
        cameras: Vec::new(),
        shard: None,
    }
}

fn recipe(text: &str) -> Recipe {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("recipe.toml");
    std::fs::write(&path, text).unwrap();
    Recipe::read(&path).unwrap()
}

/// The quadrants of every fixture frame: top-left red, top-right green, bottom-left blue,
/// bottom-right white.
fn assert_quadrants(frame: &image::RgbImage, what: &str) {
    let (w, h) = frame.dimensions();
    for (x, y, want) in [
        (w / 4, h / 4, [255, 0, 0]),
        (3 * w / 4, h / 4, [0, 255, 0]),
        (w / 4, 3 * h / 4, [0, 0, 255]),
        (3 * w / 4, 3 * h / 4, [255, 255, 255]),
    ] {
        let got = frame.get_pixel(x, y).0;
        let close = got
            .iter()
            .zip(want)
            .all(|(g, w)| (i32::from(*g) - w).abs() <= 40);
        assert!(
            close,
            "{what}: pixel ({x}, {y}) is {got:?}, expected {want:?}"
        );
    }
}

/// The names and first row of a vector column.
fn first_row(out: &Path, column: &str) -> (Vec<String>, Vec<f32>) {
    let dataset = Dataset::open(out).unwrap();
    let names = dataset.info.features[column].names.clone().unwrap();
    let file = &dataset.data_files().unwrap()[0];
    let batch = dataset.frames(file, 16).unwrap().next().unwrap().unwrap();
    let row = batch
        .column_by_name(column)
        .unwrap()
        .as_fixed_size_list()
        .value(0);
    (names, row.as_primitive::<Float32Type>().values().to_vec())
}

fn assert_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (f64::from(*g) - w).abs() < 1e-5,
            "{what}: {got:?}, expected {want:?}"
        );
    }
}

fn names(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

fn run(source: PathBuf, out: &Path, fps: u32, recipe: Option<Recipe>) -> IngestReport {
    let mut options = options(source, out, fps);
    options.recipe = recipe;
    ingest(&options, &Silent).unwrap()
}

#[test]
fn bridge_layout_ingests_with_no_recipe() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let report = run(rlds("bridge_dataset"), &out, 5, None);
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    // The train split only: its 2 shards, not the val shard.
    assert_eq!(report.new_episodes, 3);
    assert_eq!(report.labeled, 3);
    let manifest = Manifest::read(&out).unwrap().unwrap();
    assert_eq!(manifest.sources.len(), 2);
    assert!(
        manifest
            .sources
            .iter()
            .all(|s| s.format == SourceFormat::Rlds)
    );
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [4, 5, 3]);
    let instructions: Vec<_> = manifest
        .episodes
        .iter()
        .map(|e| e.provenance.instruction.clone().unwrap())
        .collect();
    assert_eq!(
        instructions,
        [
            "put the cup in the sink 0",
            "put the cup in the sink 1",
            "put the cup in the sink 2"
        ]
    );
    let SourceRange::Record {
        index, file_path, ..
    } = &manifest.episodes[1].provenance.range
    else {
        panic!(
            "an RLDS episode's range is its record: {:?}",
            manifest.episodes[1].provenance.range
        )
    };
    assert_eq!(*index, 1);
    assert_eq!(file_path.as_deref(), Some("/raw/toykitchen1/put_cup/traj1"));
    let dataset = Dataset::open(&out).unwrap();
    assert_eq!(dataset.info.fps, 5);
    for (i, frame) in first_frames(&out).iter().enumerate() {
        assert_quadrants(frame, &format!("bridge episode {i}"));
    }
    let (state_names, state) = first_row(&out, "observation.state");
    assert_eq!(
        state_names,
        names(&["x", "y", "z", "roll", "pitch", "yaw", "gripper"])
    );
    assert_close(&state, &[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6], "first state");
    let (action_names, action) = first_row(&out, "action");
    assert_eq!(action_names, state_names);
    assert_close(
        &action,
        &[0.0, -0.01, -0.02, -0.03, -0.04, -0.05, -0.06],
        "first action",
    );
    let mapping = &report.mappings[0].mapping;
    for words in [
        "cameras observation/image_0 (jpeg)",
        "state observation/state (7-D",
        "action action (7-D",
        "instruction language_instruction (text per step)",
        "provenance episode_metadata/file_path",
        "rate 5 Hz from the known-datasets table (bridge_dataset: BridgeData V2",
    ] {
        assert!(mapping.contains(words), "{words:?} not in {mapping}");
    }
    let valid = grifdata_format::validate(&out).unwrap();
    assert!(valid.is_valid(), "{:?}", valid.problems);
}

#[test]
fn fractal_layout_concatenates_the_action_dict_and_sniffs_png() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let report = run(rlds("fractal20220817_data"), &out, 3, None);
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 2);
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [3, 4]);
    assert_eq!(
        manifest.episodes[0].provenance.instruction.as_deref(),
        Some("pick coke can 0")
    );
    for (i, frame) in first_frames(&out).iter().enumerate() {
        assert_quadrants(frame, &format!("fractal episode {i}"));
    }
    let (state_names, state) = first_row(&out, "observation.state");
    assert_eq!(state_names.len(), 7);
    assert_eq!(state_names[0], "base_pose_tool_reached_0");
    assert_close(&state, &[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6], "first state");
    let (action_names, action) = first_row(&out, "action");
    assert_eq!(
        action_names,
        names(&[
            "world_vector_0",
            "world_vector_1",
            "world_vector_2",
            "rotation_delta_0",
            "rotation_delta_1",
            "rotation_delta_2",
            "gripper_closedness_action",
        ])
    );
    assert_close(
        &action,
        &[0.0, -0.01, -0.02, -0.03, -0.04, -0.05, -0.06],
        "first action",
    );
    let mapping = &report.mappings[0].mapping;
    for words in [
        "observation/image (format sniffed per frame)",
        "action/world_vector + action/rotation_delta + action/gripper_closedness_action",
        "observation/natural_language_instruction",
        "rate 3 Hz from the known-datasets table (fractal20220817_data",
    ] {
        assert!(mapping.contains(words), "{words:?} not in {mapping}");
    }
    assert!(!mapping.contains("terminate_episode"), "{mapping}");
    let valid = grifdata_format::validate(&out).unwrap();
    assert!(valid.is_valid(), "{:?}", valid.problems);
}

#[test]
fn language_table_reads_code_point_instructions_and_shards_without_of() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let report = run(rlds("language_table"), &out, 10, None);
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [3, 2]);
    assert_eq!(
        manifest.episodes[1].provenance.instruction.as_deref(),
        Some("push the red star to the blue cube 1")
    );
    for frame in first_frames(&out) {
        assert_quadrants(&frame, "language_table");
    }
    let (state_names, state) = first_row(&out, "observation.state");
    assert_eq!(
        state_names,
        names(&["effector_translation_0", "effector_translation_1"])
    );
    assert_close(&state, &[0.0, 0.1], "first state");
    let (_, action) = first_row(&out, "action");
    assert_close(&action, &[0.0, -0.01], "first action");
    assert!(
        report.mappings[0]
            .mapping
            .contains("observation/instruction (512 Unicode code points per step)"),
        "{}",
        report.mappings[0].mapping
    );
}

#[test]
fn broken_shards_are_named_skips_with_the_rest_ingested() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let report = run(rlds("bad/bridge_dataset"), &out, 5, None);
    // Shard 0: records 0 and 2 (record 1's CRC is broken); shard 1: record 0 (cut in
    // record 1); shard 2: record 1 (record 0's instruction changes).
    assert_eq!(report.new_episodes, 4, "{:?}", report.problems);
    assert_eq!(report.skipped_episodes, 3, "{:?}", report.problems);
    let reasons: Vec<(String, &Skip)> = report
        .problems
        .iter()
        .map(|p| {
            (
                format!(
                    "{} {}",
                    p.file.file_name().unwrap().to_string_lossy(),
                    p.record
                ),
                &p.reason,
            )
        })
        .collect();
    assert_eq!(reasons.len(), 3, "{reasons:?}");
    assert!(
        matches!(reasons[0].1, Skip::BadRecordCrc { part: "data", .. })
            && reasons[0].0 == "bridge_dataset-train.tfrecord-00000-of-00003 episode record 1",
        "{reasons:?}"
    );
    assert!(
        matches!(
            reasons[1].1,
            Skip::TruncatedShard {
                read: 1,
                expected: 2,
                ..
            }
        ) && reasons[1].0 == "bridge_dataset-train.tfrecord-00001-of-00003 episode record 1",
        "{reasons:?}"
    );
    let Skip::InstructionChanges { step, from, to } = reasons[2].1 else {
        panic!("{reasons:?}")
    };
    assert_eq!(
        (*step, from.as_str(), to.as_str()),
        (
            1,
            "put the cup in the sink 20",
            "put the spoon in the sink 20"
        )
    );
    for p in &report.problems {
        assert!(!p.message().is_empty() && !p.fix().is_empty(), "{p}");
    }
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let kept: Vec<String> = manifest
        .episodes
        .iter()
        .map(|e| e.provenance.instruction.clone().unwrap())
        .collect();
    assert_eq!(
        kept,
        [
            "put the cup in the sink 0",
            "put the cup in the sink 2",
            "put the cup in the sink 10",
            "put the cup in the sink 21"
        ]
    );
    let valid = grifdata_format::validate(&out).unwrap();
    assert!(valid.is_valid(), "{:?}", valid.problems);
}

#[test]
fn the_rate_comes_from_the_table_or_the_recipe_and_a_mismatch_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let report = run(rlds("bridge_dataset"), &dir.path().join("a"), 10, None);
    assert_eq!(report.new_episodes, 0);
    assert_eq!(
        report.problems.len(),
        2,
        "one per shard: {:?}",
        report.problems
    );
    assert!(
        report.problems.iter().all(|p| matches!(
            p.reason,
            Skip::RateDiffers {
                source_fps: 5,
                fps: 10,
                ..
            }
        )),
        "{:?}",
        report.problems
    );
    let given = recipe("[rlds]\nsource_fps = 10\n");
    let report = run(
        rlds("bridge_dataset"),
        &dir.path().join("b"),
        10,
        Some(given),
    );
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 3);
    assert!(
        report.mappings[0]
            .mapping
            .contains("rate 10 Hz from the recipe's rlds.source_fps"),
        "{}",
        report.mappings[0].mapping
    );
}

#[test]
fn the_split_and_the_keys_come_from_the_recipe() {
    let dir = tempfile::tempdir().unwrap();
    let given = recipe(
        "[rlds]\nsplit = \"val\"\nstate = [\"observation/state\"]\naction = [\"action\"]\ncameras = [\"observation/image_0\"]\ninstruction = \"language_instruction\"\n",
    );
    let out = dir.path().join("val");
    let report = run(rlds("bridge_dataset"), &out, 5, Some(given));
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 1);
    let manifest = Manifest::read(&out).unwrap().unwrap();
    assert_eq!(
        manifest.episodes[0].provenance.instruction.as_deref(),
        Some("put the cup in the sink 3")
    );
    // A key the features do not describe is named, and unknown recipe fields are refused.
    let wrong = recipe("[rlds]\nstate = [\"observation/joints\"]\n");
    let report = run(
        rlds("bridge_dataset"),
        &dir.path().join("w"),
        5,
        Some(wrong),
    );
    assert_eq!(report.new_episodes, 0);
    assert!(
        report.problems[0].message().contains("observation/joints"),
        "{}",
        report.problems[0]
    );
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[rlds]\nfps = 5\n").unwrap();
    assert!(Recipe::read(&path).is_err());
}

#[test]
fn sharded_ingest_and_merge_give_the_unsharded_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    run(rlds("bridge_dataset"), &whole, 5, None);
    let mut parts = Vec::new();
    let mut episodes = 0;
    for index in 0..2 {
        let out = dir.path().join(format!("shard{index}"));
        let mut options = options(rlds("bridge_dataset"), &out, 5);
        options.shard = Some(Shard::new(index, 2).unwrap());
        let report = ingest(&options, &Silent).unwrap();
        assert!(report.problems.is_empty(), "{:?}", report.problems);
        episodes += report.new_episodes;
        if report.new_episodes > 0 {
            parts.push(out);
        }
    }
    assert_eq!(episodes, 3);
    let merged = dir.path().join("merged");
    grifdata_format::merge::merge(
        &grifdata_format::merge::MergeOptions {
            inputs: parts,
            out: merged.clone(),
            overwrite: false,
            strict: false,
            jobs: 2,
        },
        &Silent,
    )
    .unwrap();
    let ids = |root: &Path| -> Vec<String> {
        Manifest::read(root)
            .unwrap()
            .unwrap()
            .episodes
            .iter()
            .map(|e| e.provenance.episode_id.clone())
            .collect()
    };
    assert_eq!(ids(&merged), ids(&whole));
}

#[test]
fn a_stray_shard_outside_a_tfds_folder_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let stray = dir.path().join("loose-train.tfrecord-00000-of-00001");
    std::fs::copy(
        rlds("bridge_dataset/1.0.0/bridge_dataset-train.tfrecord-00001-of-00002"),
        &stray,
    )
    .unwrap();
    let error = grifdata_ingest::source::discover(&[stray])
        .unwrap_err()
        .to_string();
    assert!(error.contains("outside a TFDS dataset folder"), "{error}");
    // In its folder, the val shard is not read by a train run but listed.
    let found = grifdata_ingest::source::discover(&[rlds("bridge_dataset")]).unwrap();
    assert_eq!(found.units.len(), 2);
    assert!(found.unreadable_recordings().is_empty());
    assert!(
        found.not_read.iter().any(|p| p
            .to_string_lossy()
            .ends_with("bridge_dataset-val.tfrecord-00000-of-00001")),
        "{:?}",
        found.not_read
    );
}
