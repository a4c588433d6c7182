//! HDF5 episodes written by h5py in the layouts of the real writers
//! (`tests/interop/make_hdf5.py`: ALOHA/ACT uncompressed and JPEG-compressed, robomimic,
//! LIBERO, a file cut short, a demo without `actions`), ingested with no recipe. Each is
//! checked by content: the four-quadrant patch of the first frame (red, green / blue, white:
//! colour order and orientation), the first state and action rows with their names, the
//! instruction, the episode order and the lengths at the dataset's fps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use arrow_array::cast::AsArray;
use grifdata_format::reader::Dataset;
use grifdata_format::{Manifest, Progress, SourceFormat, SourceKind, SourceRange};

use grifdata_ingest::{Events, Hdf5Skip, IngestOptions, IngestReport, Skip, ingest};

use crate::bad_inputs::options;

#[derive(Default)]
struct Lines(Mutex<Vec<String>>);

impl Progress for Lines {
    fn line(&self, text: &str) {
        self.0.lock().unwrap().push(text.to_owned());
    }
}

impl Events for Lines {}

fn fixture(relative: &str) -> PathBuf {
    grifdata_testdata::path(&format!("hdf5/{relative}"))
}

fn at_fps(sources: Vec<PathBuf>, out: &Path, fps: u32) -> IngestOptions {
    let mut o = options(sources, out);
    o.fps = fps;
    o.image.width = 32;
    o.image.height = 24;
    o
}

fn run(options: &IngestOptions) -> (IngestReport, String) {
    let lines = Lines::default();
    let report = ingest(options, &lines).unwrap();
    let lines = lines.0.into_inner().unwrap().join("\n");
    (report, lines)
}

/// Per episode (by index): its first frame of camera 0, first state row and first action row.
struct First {
    frame: image::RgbImage,
    state: Vec<f32>,
    action: Vec<f32>,
}

fn firsts(out: &Path) -> BTreeMap<i64, First> {
    let dataset = Dataset::open(out).unwrap();
    let mut found = BTreeMap::new();
    for file in dataset.data_files().unwrap() {
        for batch in dataset.frames(&file, 512).unwrap() {
            let batch = batch.unwrap();
            let episodes = batch
                .column_by_name("episode_index")
                .unwrap()
                .as_primitive::<arrow_array::types::Int64Type>()
                .clone();
            let images = batch.column_by_name("observation.images.image_0").unwrap();
            let bytes = images.as_struct().column(0).as_binary::<i32>().clone();
            let row_of = |name: &str, row: usize| -> Vec<f32> {
                batch
                    .column_by_name(name)
                    .unwrap()
                    .as_fixed_size_list()
                    .value(row)
                    .as_primitive::<arrow_array::types::Float32Type>()
                    .values()
                    .to_vec()
            };
            for row in 0..batch.num_rows() {
                found.entry(episodes.value(row)).or_insert_with(|| First {
                    frame: image::load_from_memory(bytes.value(row))
                        .unwrap()
                        .into_rgb8(),
                    state: row_of("observation.state", row),
                    action: row_of("action", row),
                });
            }
        }
    }
    found
}

/// The quadrants of an upright frame: red top-left, green top-right, blue bottom-left, white
/// bottom-right (JPEG at quality 50 in the compressed ALOHA file, hence the tolerance).
fn assert_upright(frame: &image::RgbImage, what: &str) {
    let (w, h) = (frame.width(), frame.height());
    for ((x, y), want) in [
        ((w / 4, h / 4), [255, 0, 0]),
        ((3 * w / 4, h / 4), [0, 255, 0]),
        ((w / 4, 3 * h / 4), [0, 0, 255]),
        ((3 * w / 4, 3 * h / 4), [255, 255, 255]),
    ] {
        let got = frame.get_pixel(x, y).0;
        assert!(
            got.iter()
                .zip(want)
                .all(|(g, w)| (i32::from(*g) - w).abs() <= 48),
            "{what}: pixel ({x}, {y}) is {got:?}, expected {want:?}"
        );
    }
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?} vs {want:?}");
    assert!(
        got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-5),
        "{what}: {got:?}, expected {want:?}"
    );
}

/// `base + i + step * 0.01` for `width` components, as the generator writes rows.
fn row(width: usize, base: f32, step: usize) -> Vec<f32> {
    (0..width)
        .map(|i| base + i as f32 + step as f32 * 0.01)
        .collect()
}

fn negated(v: Vec<f32>) -> Vec<f32> {
    v.into_iter().map(|x| -x).collect()
}

fn names(out: &Path, feature: &str) -> Vec<String> {
    Dataset::open(out).unwrap().info.features[feature]
        .names
        .clone()
        .unwrap()
}

fn assert_valid(out: &Path) {
    let report = grifdata_format::validate(out).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
}

#[test]
fn aloha_files_uncompressed_and_jpeg_ingest_with_no_recipe() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("aloha");
    let sources = vec![
        fixture("aloha_raw/episode_0.hdf5"),
        fixture("aloha_raw/episode_1.hdf5"),
        fixture("aloha_jpeg/episode_0.hdf5"),
    ];
    let (report, lines) = run(&at_fps(sources.clone(), &out, 50));
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 3);
    assert!(
        lines.contains("HDF5 ALOHA/ACT (one episode: /observations, /action) layout"),
        "{lines}"
    );
    assert!(lines.contains("rate 50 Hz from ALOHA's 50 Hz"), "{lines}");
    assert!(
        lines.contains("observations/images/top (JPEG, zero padding trimmed)"),
        "{lines}"
    );
    assert!(lines.contains("compress = True"), "{lines}");
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [12, 5, 12]);
    assert!(
        manifest
            .sources
            .iter()
            .all(|s| s.format == SourceFormat::Hdf5)
    );
    for e in &manifest.episodes {
        assert_eq!(e.provenance.range, SourceRange::Whole);
        assert_eq!(e.provenance.instruction, None);
        assert_eq!(e.provenance.source_kind, SourceKind::Scripted, "sim = True");
    }
    let state_names = names(&out, "observation.state");
    assert_eq!(state_names.len(), 14);
    assert_eq!(state_names[0], "left_waist");
    assert_eq!(state_names[13], "right_gripper");
    assert_eq!(names(&out, "action"), state_names);
    for (i, first) in firsts(&out) {
        assert_upright(&first.frame, &format!("ALOHA episode {i}"));
        assert_close(&first.state, &row(14, 0.0, 0), "qpos row 0");
        assert_close(&first.action, &negated(row(14, 0.0, 0)), "action row 0");
    }
    assert_valid(&out);

    // At 25 fps every 2nd step is kept: lengths halve (rounded up), tick 1 is step 2.
    let out25 = dir.path().join("aloha25");
    let (report, lines) = run(&at_fps(sources, &out25, 25));
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert!(lines.contains("one step in 2 kept at 25 fps"), "{lines}");
    let manifest = Manifest::read(&out25).unwrap().unwrap();
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [6, 3, 6]);
    assert_valid(&out25);
}

#[test]
fn robomimic_demos_ingest_in_natural_order_with_named_components() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("robomimic");
    let (report, lines) = run(&at_fps(
        vec![fixture("robomimic/lift_image.hdf5")],
        &out,
        20,
    ));
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 3);
    assert!(
        lines.contains("rate 20 Hz from data attr env_args env_kwargs.control_freq"),
        "{lines}"
    );
    assert!(
        lines.contains("cameras obs/agentview_image (32x24 RGB), obs/robot0_eye_in_hand_image"),
        "{lines}"
    );
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let got: Vec<(SourceRange, u64)> = manifest
        .episodes
        .iter()
        .map(|e| (e.provenance.range.clone(), e.length))
        .collect();
    let want: Vec<(SourceRange, u64)> = [
        ("data/demo_0", 12),
        ("data/demo_1", 16),
        ("data/demo_2", 10),
    ]
    .iter()
    .map(|(p, n)| (SourceRange::Group { path: (*p).into() }, *n))
    .collect();
    assert_eq!(got, want);
    assert!(
        manifest
            .episodes
            .iter()
            .all(|e| e.provenance.instruction.is_none())
    );
    assert_eq!(
        manifest.episodes[0].provenance.scene_id.as_deref(),
        Some("Lift")
    );
    assert_eq!(
        names(&out, "observation.state"),
        [
            "robot0_eef_pos.x",
            "robot0_eef_pos.y",
            "robot0_eef_pos.z",
            "robot0_eef_quat.qx",
            "robot0_eef_quat.qy",
            "robot0_eef_quat.qz",
            "robot0_eef_quat.qw",
            "robot0_gripper_qpos.0",
            "robot0_gripper_qpos.1"
        ]
    );
    assert_eq!(names(&out, "action")[6], "actions.gripper");
    for (i, first) in firsts(&out) {
        // demo_k's rows start at k (eef_pos), 10 + k (quat), 20 + k (gripper).
        let k = i as f32;
        let mut state = row(3, k, 0);
        state.extend(row(4, 10.0 + k, 0));
        state.extend(row(2, 20.0 + k, 0));
        assert_close(&first.state, &state, &format!("demo_{i} state row 0"));
        assert_close(&first.action, &negated(row(7, k, 0)), "actions row 0");
        assert_upright(&first.frame, &format!("robomimic demo_{i}"));
    }
    assert_valid(&out);

    let out10 = dir.path().join("robomimic10");
    let (report, _) = run(&at_fps(
        vec![fixture("robomimic/lift_image.hdf5")],
        &out10,
        10,
    ));
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    let manifest = Manifest::read(&out10).unwrap().unwrap();
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [6, 8, 5]);
}

#[test]
fn libero_file_gives_its_instruction_upright_frames_and_demo_order() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("libero");
    let file = fixture("libero/KITCHEN_SCENE1_put_the_black_bowl_on_the_plate_demo.hdf5");
    let (report, lines) = run(&at_fps(vec![file], &out, 20));
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 3);
    assert!(
        lines.contains("HDF5 LIBERO (data/demo_N with problem_info) layout, an episode per data/demo_N, in natural order"),
        "{lines}"
    );
    assert!(
        lines.contains("instruction data attr problem_info language_instruction"),
        "{lines}"
    );
    assert!(
        lines.contains("(turned 180 degrees: stored upside down)"),
        "{lines}"
    );
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let got: Vec<(SourceRange, u64)> = manifest
        .episodes
        .iter()
        .map(|e| (e.provenance.range.clone(), e.length))
        .collect();
    // Natural order: demo_2 before demo_10.
    let want: Vec<(SourceRange, u64)> = [
        ("data/demo_0", 12),
        ("data/demo_2", 16),
        ("data/demo_10", 14),
    ]
    .iter()
    .map(|(p, n)| (SourceRange::Group { path: (*p).into() }, *n))
    .collect();
    assert_eq!(got, want);
    for e in &manifest.episodes {
        assert_eq!(
            e.provenance.instruction.as_deref(),
            Some("put the black bowl on the plate"),
            "from problem_info, not the file name"
        );
    }
    assert_eq!(
        names(&out, "observation.state"),
        [
            "ee_pos.x",
            "ee_pos.y",
            "ee_pos.z",
            "ee_ori.0",
            "ee_ori.1",
            "ee_ori.2",
            "gripper_states.0",
            "gripper_states.1"
        ]
    );
    let firsts = firsts(&out);
    for ((i, first), k) in firsts.iter().zip([0.0f32, 2.0, 10.0]) {
        let mut state = row(3, k, 0);
        state.extend(row(3, 10.0 + k, 0));
        state.extend(row(2, 20.0 + k, 0));
        assert_close(
            &first.state,
            &state,
            &format!("episode {i} (demo_{k}) state row 0"),
        );
        assert_close(&first.action, &negated(row(7, k, 0)), "actions row 0");
        assert_upright(&first.frame, &format!("LIBERO episode {i}"));
    }
    assert_valid(&out);
}

#[test]
fn a_file_cut_short_and_a_demo_without_actions_are_named_and_the_rest_ingested() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bad");
    let sources = vec![
        fixture("robomimic/lift_image.hdf5"),
        fixture("bad/cut_short.hdf5"),
        fixture("bad/missing_actions.hdf5"),
    ];
    let (report, _) = run(&at_fps(sources, &out, 20));
    // 3 demos of the good file and demo_0, demo_2 of the one missing demo_1's actions.
    assert_eq!(report.new_episodes, 5, "{:?}", report.problems);
    assert_eq!(report.problems.len(), 2, "{:?}", report.problems);
    let cut = report
        .problems
        .iter()
        .find(|p| p.file.ends_with("cut_short.hdf5"))
        .unwrap();
    assert!(
        matches!(cut.reason, Skip::Hdf5(Hdf5Skip::CutShort { .. })),
        "{cut}"
    );
    assert_eq!(cut.record, "file");
    let missing = report
        .problems
        .iter()
        .find(|p| p.file.ends_with("missing_actions.hdf5"))
        .unwrap();
    assert_eq!(
        missing.reason,
        Skip::Hdf5(Hdf5Skip::MissingKey {
            key: "data/demo_1/actions".into()
        })
    );
    assert!(missing.episode_skipped);
    assert!(missing.record.contains("data/demo_1"), "{}", missing.record);
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let lengths: Vec<u64> = manifest.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [12, 16, 10, 6, 4]);
    assert_valid(&out);
}

#[test]
fn a_rate_the_source_rate_does_not_divide_is_a_named_skip() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rate");
    let sources = vec![
        fixture("robomimic/lift_image.hdf5"),
        fixture("aloha_raw/episode_0.hdf5"),
    ];
    // 10 fps divides robomimic's 20 Hz and ALOHA's 50 Hz; 20 fps does not divide 50.
    let (report, _) = run(&at_fps(sources, &out, 20));
    assert_eq!(report.problems.len(), 1, "{:?}", report.problems);
    assert!(matches!(
        report.problems[0].reason,
        Skip::Hdf5(Hdf5Skip::Rate {
            rate: 50,
            fps: 20,
            ..
        })
    ));
}

#[test]
fn hdf5_files_shard_by_file_and_merge() {
    let dir = tempfile::tempdir().unwrap();
    let sources = vec![
        fixture("aloha_raw/episode_0.hdf5"),
        fixture("aloha_raw/episode_1.hdf5"),
        fixture("aloha_jpeg/episode_0.hdf5"),
    ];
    let mut shards = Vec::new();
    let mut total = 0;
    for index in 0..2 {
        let out = dir.path().join(format!("shard{index}"));
        let mut o = at_fps(sources.clone(), &out, 50);
        o.shard = Some(grifdata_ingest::shard::Shard::new(index, 2).unwrap());
        let (report, _) = run(&o);
        assert!(report.problems.is_empty(), "{:?}", report.problems);
        total += report.new_episodes;
        if report.new_episodes > 0 {
            shards.push(out);
        }
    }
    assert_eq!(total, 3, "every file in exactly one shard");
    let merged = dir.path().join("merged");
    let report = grifdata_format::merge::merge(
        &grifdata_format::merge::MergeOptions {
            inputs: shards,
            out: merged.clone(),
            overwrite: false,
            strict: true,
            jobs: 2,
        },
        &grifdata_format::Silent,
    )
    .unwrap();
    assert_eq!(report.episodes, 3);
    assert_valid(&merged);
}

#[test]
fn hdf5_files_are_sources_in_discovery() {
    let found = grifdata_ingest::source::discover(&[grifdata_testdata::path("hdf5")]).unwrap();
    assert_eq!(found.units.len(), 7, "{:?}", found.units);
    assert!(found.units.iter().all(|u| u.kind() == "HDF5 file"));
    assert!(found.unreadable_recordings().is_empty());
}

#[test]
fn a_recipe_overrides_the_hdf5_keys_and_the_instruction() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("recipe");
    let recipe =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/hdf5-robomimic-overrides.toml");
    let mut o = at_fps(vec![fixture("robomimic/lift_image.hdf5")], &out, 20);
    o.recipe = Some(grifdata_ingest::Recipe::read(&recipe).unwrap());
    let (report, lines) = run(&o);
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert!(
        lines.contains("instruction the recipe's hdf5.instruction"),
        "{lines}"
    );
    let manifest = Manifest::read(&out).unwrap().unwrap();
    assert!(
        manifest
            .episodes
            .iter()
            .all(|e| e.provenance.instruction.as_deref() == Some("lift the cube"))
    );
    let dataset = Dataset::open(&out).unwrap();
    assert!(
        !dataset
            .info
            .features
            .contains_key("observation.images.image_1")
    );
    assert_eq!(
        names(&out, "observation.state"),
        [
            "robot0_eef_pos.x",
            "robot0_eef_pos.y",
            "robot0_eef_pos.z",
            "robot0_gripper_qpos.0",
            "robot0_gripper_qpos.1"
        ]
    );
    let first = &firsts(&out)[&0];
    let mut state = row(3, 0.0, 0);
    state.extend(row(2, 20.0, 0));
    assert_close(&first.state, &state, "overridden state row 0");
    // An unknown key in [hdf5] is refused.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[hdf5]\nstates = [\"obs/x\"]\n").unwrap();
    assert!(grifdata_ingest::Recipe::read(&bad).is_err());
}
