//! `grifdata ingest` on the real-client files of the test data (`grifdata_testdata`; counts from its
//! `expected.json`), through the binary: exit codes, reruns, appends, locks, kill and rerun.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use support::files;

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use grifdata_format::{Dataset, Manifest, SourceKind, validate};

fn testdata(relative: &str) -> String {
    grifdata_testdata::path(relative)
        .to_string_lossy()
        .into_owned()
}

fn ingest(sources: &[&str], out: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let mut args = vec!["ingest"];
    args.extend_from_slice(sources);
    args.extend_from_slice(&["--out", out.to_str().unwrap()]);
    args.extend_from_slice(extra);
    let output = support::grifdata(&args);
    let (stdout, stderr) = support::texts(&output);
    (output.status.code(), format!("{stdout}{stderr}"))
}

fn manifest(out: &Path) -> Manifest {
    Manifest::read(out).unwrap().unwrap()
}

fn expected() -> serde_json::Value {
    let text = std::fs::read_to_string(grifdata_testdata::path("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Distinct stored images per episode, in episode order.
fn distinct_images(out: &Path) -> Vec<usize> {
    let dataset = Dataset::open(out).unwrap();
    let mut per_episode: Vec<HashSet<Vec<u8>>> = vec![HashSet::new(); dataset.episodes.len()];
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
            for row in 0..batch.num_rows() {
                per_episode[episodes.value(row) as usize].insert(bytes.value(row).to_vec());
            }
        }
    }
    per_episode.iter().map(HashSet::len).collect()
}

fn assert_valid(out: &Path) {
    let report = validate(out).unwrap();
    assert!(report.is_valid(), "{report:?}");
}

#[test]
fn mcap_fixtures_give_the_expected_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(&[&testdata("mcap")], &out, &[]);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("inferred mapping"),
        "the chosen mapping is printed: {text}"
    );
    let expected = expected();
    let m = manifest(&out);
    let lengths: Vec<u64> = m.episodes.iter().map(|e| e.length).collect();
    // Sources in natural order: teleop_compressed, teleop_raw_unlabeled, two_episodes_one_file.
    let mcap = &expected["mcap"];
    let frames = |file: &str| mcap[file]["frames_at_5hz"].as_u64().unwrap();
    let per = &mcap["mcap/two_episodes_one_file.mcap"]["per_episode"];
    assert_eq!(
        lengths,
        [
            frames("mcap/teleop_compressed.mcap"),
            frames("mcap/teleop_raw_unlabeled.mcap"),
            per[0]["frames_at_5hz"].as_u64().unwrap(),
            per[1]["frames_at_5hz"].as_u64().unwrap(),
        ]
    );
    let instructions: Vec<Option<&str>> = m
        .episodes
        .iter()
        .map(|e| e.provenance.instruction.as_deref())
        .collect();
    assert_eq!(
        instructions,
        [
            Some("put the red cup in the sink"),
            None,
            Some("put the blue block on the white plate"),
            Some("put the yellow cup in the brown bowl"),
        ]
    );
    // The two episodes of one file keep their log-time ranges.
    for (episode, expected) in m.episodes[2..].iter().zip(per.as_array().unwrap()) {
        assert_eq!(
            episode.provenance.range,
            grifdata_format::SourceRange::Time {
                start_nanos: expected["start_ns"].as_u64().unwrap(),
                end_nanos: expected["end_ns"].as_u64().unwrap(),
            }
        );
    }
    assert!(
        m.episodes
            .iter()
            .all(|e| e.provenance.source_kind == SourceKind::Teleop)
    );
    // 40 distinct images, 38 for the episode with the camera gap, one per tick elsewhere.
    assert_eq!(distinct_images(&out), [40, 38, 20, 20]);
    assert_valid(&out);
}

#[test]
fn bridge_fixtures_give_the_expected_trajectories() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(&[&testdata("bridge_raw")], &out, &[]);
    assert_eq!(code, Some(0), "{text}");
    let bridge = &expected()["bridge_raw"];
    let m = manifest(&out);
    assert_eq!(
        m.episodes.len() as u64,
        bridge["trajectories"].as_u64().unwrap()
    );
    let total: u64 = m.episodes.iter().map(|e| e.length).sum();
    assert_eq!(total, bridge["total_images"].as_u64().unwrap());
    assert_eq!(
        total - m.episodes.len() as u64,
        bridge["total_transitions"].as_u64().unwrap()
    );
    for (episode, want) in m
        .episodes
        .iter()
        .zip(bridge["per_trajectory"].as_array().unwrap())
    {
        assert_eq!(episode.length, want["T"].as_u64().unwrap());
        assert_eq!(
            episode.provenance.instruction.as_deref(),
            want["instruction"].as_str()
        );
        let scripted = want["policy_type"] == "ScriptedPolicy";
        assert_eq!(
            episode.provenance.source_kind == SourceKind::Scripted,
            scripted
        );
        let path = want["path"].as_str().unwrap();
        assert!(path.ends_with(match &episode.provenance.range {
            grifdata_format::SourceRange::Folder { path } => path.as_str(),
            other => panic!("{other:?}"),
        }));
        let scene = path.split('/').nth(2).unwrap();
        assert_eq!(episode.provenance.scene_id.as_deref(), Some(scene));
    }
    assert_valid(&out);
}

#[test]
fn broken_files_are_reported_skipped_and_exit_3() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, u64, &[&str]); 4] = [
        ("corrupt/truncated.mcap", 25, &["ends inside a record"]),
        (
            "corrupt/bad_jpeg.mcap",
            15,
            &[
                "frame 21 of the episode",
                "neither JPEG nor PNG",
                "reuses the previous frame",
            ],
        ),
        (
            "corrupt/bridge_truncated_pkl",
            13,
            &["traj1", "obs_dict.pkl", "truncated"],
        ),
        ("third_party", 0, &["no camera topic", "carries 30 bytes"]),
    ];
    for (i, (source, frames, needles)) in cases.iter().enumerate() {
        let out = dir.path().join(format!("ds{i}"));
        let (code, text) = ingest(&[&testdata(source)], &out, &[]);
        assert_eq!(code, Some(3), "{source}: {text}");
        for needle in *needles {
            assert!(
                text.contains(needle),
                "{source}: {needle:?} missing in {text}"
            );
        }
        if *frames == 0 {
            assert!(!out.exists(), "{source}: nothing to write");
            assert!(text.contains("nothing was written"), "{text}");
        } else {
            let m = manifest(&out);
            assert_eq!(m.episodes.len(), 1, "{source}");
            assert_eq!(m.episodes[0].length, *frames, "{source}");
            assert_valid(&out);
        }
        // --strict turns the same run into an error that writes nothing.
        let strict = dir.path().join(format!("strict{i}"));
        let (code, text) = ingest(&[&testdata(source)], &strict, &["--strict"]);
        assert_eq!(code, Some(1), "{source}: {text}");
        assert!(!strict.exists());
    }
}

#[test]
fn reruns_do_no_work_and_new_sources_append() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(&[&testdata("mcap")], &out, &[]);
    assert_eq!(code, Some(0), "{text}");
    let before: Vec<(PathBuf, Vec<u8>)> = files(&out);

    let (code, text) = ingest(&[&testdata("mcap")], &out, &[]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("already in the dataset"), "{text}");
    assert!(text.contains("nothing new to add"), "{text}");
    assert_eq!(files(&out), before, "a rerun changes nothing");

    // Mixed sources in one run: the MCAP files are skipped, the Bridge tree is appended.
    let (code, text) = ingest(&[&testdata("mcap"), &testdata("bridge_raw")], &out, &[]);
    assert_eq!(code, Some(0), "{text}");
    let m = manifest(&out);
    assert_eq!(m.episodes.len(), 9);
    assert_eq!(m.sources.len(), 3 + 5);
    let ids: HashSet<&str> = m
        .episodes
        .iter()
        .map(|e| e.provenance.episode_id.as_str())
        .collect();
    assert_eq!(ids.len(), 9, "episode ids are distinct");
    assert_valid(&out);
    // The old data file is kept as it was.
    let first = out.join("data/chunk-000/file-000.parquet");
    let old = before
        .iter()
        .find(|(p, _)| p.ends_with("data/chunk-000/file-000.parquet"))
        .unwrap();
    assert_eq!(std::fs::read(first).unwrap(), old.1);
}

#[test]
fn output_does_not_depend_on_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let one = dir.path().join("one");
    let many = dir.path().join("many");
    let sources = [testdata("mcap"), testdata("bridge_raw")];
    let sources: Vec<&str> = sources.iter().map(String::as_str).collect();
    assert_eq!(ingest(&sources, &one, &["--jobs", "1"]).0, Some(0));
    assert_eq!(ingest(&sources, &many, &["--jobs", "4"]).0, Some(0));
    assert_eq!(files(&one), files(&many));
}

#[test]
fn a_second_ingest_into_the_same_dataset_is_locked_out() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    // Hold the dataset's writer lock the way a running ingest does.
    let config = grifdata_format::DatasetConfig::new(5, Vec::new());
    let _writer = grifdata_format::DatasetWriter::create(
        &out,
        config,
        grifdata_format::ExistingOutput::Refuse,
    )
    .unwrap();
    let (code, text) = ingest(&[&testdata("bridge_raw")], &out, &[]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("another grifdata process"), "{text}");
}

#[test]
fn a_killed_ingest_leaves_the_dataset_as_it_was_and_a_rerun_matches() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("reference");
    let out = dir.path().join("killed");
    let sources = [testdata("bridge_raw"), testdata("mcap")];
    // A first, complete ingest of part of the input, so that the kill hits an append.
    assert_eq!(
        ingest(&[&sources[0]], &reference, &["--jobs", "1"]).0,
        Some(0)
    );
    assert_eq!(ingest(&[&sources[0]], &out, &["--jobs", "1"]).0, Some(0));
    let before = files(&out);
    assert_eq!(
        ingest(&[&sources[0], &sources[1]], &reference, &["--jobs", "1"]).0,
        Some(0)
    );

    let staging = dir.path().join(".killed.grif-tmp");
    let mut killed_mid_run = false;
    for delay_ms in [0_u64, 50, 150, 400] {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_grifdata"))
            .args([
                "ingest",
                &sources[0],
                &sources[1],
                "--out",
                out.to_str().unwrap(),
                "--jobs",
                "1",
            ])
            .env("GRIFDATA_QUIET", "1")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let started = std::time::Instant::now();
        while !staging.exists() && started.elapsed().as_secs() < 20 {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        let finished = child.try_wait().unwrap().is_some();
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        if finished {
            break;
        }
        killed_mid_run = true;
        // The dataset is exactly the previous version, readable, and valid.
        assert_eq!(files(&out), before, "killed after {delay_ms} ms");
        assert_valid(&out);
    }
    assert!(
        killed_mid_run,
        "the ingest finished before it could be killed"
    );
    assert_eq!(
        ingest(&[&sources[0], &sources[1]], &out, &["--jobs", "1"]).0,
        Some(0)
    );
    assert_eq!(files(&out), files(&reference));
}

#[test]
fn print_config_writes_a_recipe_that_ingest_accepts() {
    let dir = tempfile::tempdir().unwrap();
    let output = support::grifdata(&[
        "ingest",
        &testdata("mcap/two_episodes_one_file.mcap"),
        "--print-config",
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stdout.contains("boundary_topic = \"/episode_boundary\""),
        "{stdout}"
    );
    let recipe = dir.path().join("recipe.toml");
    std::fs::write(&recipe, &stdout).unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(
        &[&testdata("mcap/two_episodes_one_file.mcap")],
        &out,
        &["--config", recipe.to_str().unwrap()],
    );
    assert_eq!(code, Some(0), "{text}");
    assert!(!text.contains("inferred mapping"), "{text}");
    assert_eq!(manifest(&out).episodes.len(), 2);
}

#[test]
fn print_config_states_every_sources_mapping() {
    let output = support::grifdata(&[
        "ingest",
        &testdata("mcap/teleop_raw_unlabeled.mcap"),
        &testdata("corpus/w2_sqlite3_raw_bgr8"),
        &testdata("bridge_raw"),
        "--print-config",
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stderr}");
    let comments: Vec<&str> = stdout.lines().filter(|l| l.starts_with("# ")).collect();
    // One line per source (the log, the bag, the five Bridge trajectories), then the recipe's.
    assert_eq!(comments.len(), 8, "{stdout}");
    let of = |needle: &str| comments.iter().find(|l| l.contains(needle)).unwrap();
    let log = of("teleop_raw_unlabeled.mcap");
    assert!(
        log.contains("cameras image_0=/camera/color/image_raw")
            && log.contains("state /eef_pose")
            && log.contains("action (recorded commands) /cmd_twist")
            && log.contains("instruction none"),
        "{log}"
    );
    let bag = of("w2_sqlite3_raw_bgr8");
    assert!(
        bag.contains("image_0=/wrist/image_raw") && bag.contains("/cmd_vel"),
        "{bag}"
    );
    let trajectory = of("traj0");
    assert!(
        trajectory.contains("cameras images0") && trajectory.contains("policy_out.pkl actions"),
        "{trajectory}"
    );
    assert!(stdout.contains("[[mcap.cameras]]"), "{stdout}");
}

#[test]
fn ros1_bags_state_their_mapping_and_a_bag_cut_short_exits_3() {
    let output = support::grifdata(&[
        "ingest",
        &testdata("corpus/w3_two_cameras_raw_lz4.bag"),
        &testdata("corpus/w3_jpeg_lz4.bag"),
        "--print-config",
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stderr}");
    let comments: Vec<&str> = stdout.lines().filter(|l| l.starts_with("# ")).collect();
    let of = |needle: &str| *comments.iter().find(|l| l.contains(needle)).unwrap();
    for (bag, parts) in [
        (
            "w3_two_cameras_raw_lz4.bag",
            [
                "cameras image_0=/camera/color/image_raw, image_1=/wrist/image_raw",
                "state /joint_states",
                "action (recorded commands) /action",
                "instruction topic /task/instruction",
            ],
        ),
        (
            "w3_jpeg_lz4.bag",
            [
                "cameras image_0=/camera/color/image_raw/compressed",
                "state /joint_states",
                "action (recorded commands) /cmd_vel",
                "instruction none",
            ],
        ),
    ] {
        let line = of(bag);
        for part in parts {
            assert!(line.contains(part), "{part}: {line}");
        }
    }

    // Cut inside its chunks: the whole chunks ingest, the cut is named, exit status 3.
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(testdata("corpus/w3_raw_bgr8_uncompressed_drop.bag")).unwrap();
    let cut = dir.path().join("cut.bag");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(&[cut.to_str().unwrap()], &out, &[]);
    assert_eq!(code, Some(3), "{text}");
    assert!(
        text.contains("cut.bag") && text.contains("ends inside"),
        "{text}"
    );
    let m = manifest(&out);
    assert_eq!(m.episodes.len(), 1, "{text}");
    assert!((2..11).contains(&m.episodes[0].length), "{:?}", m.episodes);
    assert_eq!(m.sources[0].format, grifdata_format::SourceFormat::Rosbag1);
    assert!(validate(&out).unwrap().is_valid());
    let strict = dir.path().join("strict");
    let (code, text) = ingest(&[cut.to_str().unwrap()], &strict, &["--strict"]);
    assert_eq!(code, Some(1), "{text}");
    assert!(!strict.exists());
}

#[test]
fn rlds_folders_state_their_mapping_and_rate_and_broken_shards_exit_3() {
    let output = support::grifdata(&[
        "ingest",
        &testdata("rlds/bridge_dataset/1.0.0"),
        "--print-config",
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stderr}");
    let shards: Vec<&str> = stdout
        .lines()
        .filter(|l| l.contains("RLDS mapping"))
        .collect();
    assert_eq!(shards.len(), 2, "one line per train shard: {stdout}");
    for part in [
        "cameras observation/image_0",
        "state observation/state",
        "action action",
        "instruction language_instruction",
        "rate 5 Hz from the known-datasets table",
    ] {
        assert!(shards[0].contains(part), "{part}: {}", shards[0]);
    }
    assert!(
        stdout.contains("shard of an RLDS split not read"),
        "{stdout}"
    );

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bad");
    let (code, text) = ingest(&[&testdata("rlds/bad")], &out, &["--fps", "5"]);
    assert_eq!(code, Some(3), "{text}");
    for words in [
        "broken data CRC32C",
        "the shard ends at byte",
        "the instruction changes at step 1",
    ] {
        assert!(text.contains(words), "{words}: {text}");
    }
    assert_eq!(manifest(&out).episodes.len(), 4, "{text}");
    assert!(validate(&out).unwrap().is_valid());

    // One shard file per shard: two shards and their merge give the unsharded dataset.
    let whole = dir.path().join("whole");
    let source = testdata("rlds/bridge_dataset");
    assert_eq!(ingest(&[&source], &whole, &[]).0, Some(0));
    let mut parts = Vec::new();
    for i in 0..2 {
        let part = dir.path().join(format!("part{i}"));
        let (code, text) = ingest(&[&source], &part, &["--shard", &format!("{i}/2")]);
        assert_eq!(code, Some(0), "{text}");
        if part.exists() {
            parts.push(part.to_string_lossy().into_owned());
        }
    }
    let merged = dir.path().join("merged");
    let mut args = vec!["merge"];
    args.extend(parts.iter().map(String::as_str));
    args.extend(["--out", merged.to_str().unwrap()]);
    let output = support::grifdata(&args);
    assert!(output.status.success(), "{:?}", support::texts(&output));
    let ids = |root: &Path| -> Vec<String> {
        manifest(root)
            .episodes
            .iter()
            .map(|e| e.provenance.episode_id.clone())
            .collect()
    };
    assert_eq!(ids(&merged), ids(&whole));
}

#[test]
fn bad_arguments_name_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(&[dir.path().join("missing").to_str().unwrap()], &out, &[]);
    assert_eq!(code, Some(1));
    assert!(text.contains("does not exist"), "{text}");
    let recipe = dir.path().join("bad.toml");
    std::fs::write(&recipe, "[mcap]\nmax_staleness = 3\n").unwrap();
    let (code, text) = ingest(
        &[&testdata("mcap")],
        &out,
        &["--config", recipe.to_str().unwrap()],
    );
    assert_eq!(code, Some(1));
    assert!(
        text.contains("bad.toml") && text.contains("max_staleness"),
        "{text}"
    );
    let (code, text) = ingest(&[&testdata("bridge_raw")], &out, &["--fps", "10"]);
    assert_eq!(code, Some(3));
    assert!(text.contains("ingest BridgeData at 5 fps"), "{text}");
}

#[test]
fn every_example_recipe_parses_and_the_teleop_one_matches_inference() {
    let datasets = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets");
    let mut count = 0;
    for entry in std::fs::read_dir(&datasets).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            grifdata_ingest::Recipe::read(&path).unwrap_or_else(|e| panic!("{e}"));
            count += 1;
        }
    }
    assert!(count >= 3);
    let dir = tempfile::tempdir().unwrap();
    let recipe = datasets.join("ros2-teleop-eef.toml");
    let out = dir.path().join("ds");
    let source = testdata("mcap/teleop_compressed.mcap");
    let (code, text) = ingest(&[&source], &out, &["--config", recipe.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{text}");
    let inferred = dir.path().join("inferred");
    assert_eq!(ingest(&[&source], &inferred, &[]).0, Some(0));
    assert_eq!(files(&out), files(&inferred));
}

#[test]
fn print_config_works_on_a_source_ingest_would_skip_and_says_what_is_missing() {
    // rosbag2's own talker bag: String and Log topics, no camera, no state.
    let output = support::grifdata(&[
        "ingest",
        &testdata("third_party/rosbag2/talker"),
        "--print-config",
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stderr}");
    for needle in [
        "ingest would skip it: no camera topic (sensor_msgs/Image or CompressedImage) among 3 topics",
        "inferred as far as the topics allow: cameras none; state none",
        "missing: no camera topic",
        "no state topic (geometry_msgs/PoseStamped or sensor_msgs/JointState)",
        "# INCOMPLETE (add the missing roles named above",
    ] {
        assert!(stdout.contains(needle), "{needle:?} missing in {stdout}");
    }
}

#[test]
fn counts_are_plural_only_where_they_should_be() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let (code, text) = ingest(
        &[&testdata("corpus/w1_raw_rgb8_zstd_chunked.mcap")],
        &out,
        &[],
    );
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("ingested 1 episode (1 labeled, 0 unlabeled)")
            && text.contains("from 1 source in"),
        "{text}"
    );
}

/// A tmpfs of `kib` KiB mounted at `path` until dropped.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(path: &Path, kib: u32) -> Self {
        std::fs::create_dir_all(path).unwrap();
        let status = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(path)
            .status()
            .unwrap();
        assert!(
            status.success(),
            "mounting a {kib} KiB tmpfs needs root (CI runs as root); run the tests as root"
        );
        Self(path.to_path_buf())
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_is_named_as_one_and_the_dataset_is_left_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let disk = SmallDisk::mount(&dir.path().join("disk"), 256);
    let out = disk.0.join("ds");
    // A first dataset that fits, then an append that does not: PNG frames of real photos.
    let small = testdata("corpus/w1_raw_rgb8_zstd_chunked.mcap");
    let (code, text) = ingest(&[&small], &out, &["--codec", "png"]);
    assert_eq!(code, Some(0), "{text}");
    let before = files(&out);
    let (code, text) = ingest(&[&testdata("bridge_raw")], &out, &["--codec", "png"]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains("no space left on device while writing")
            && text.contains(&out.display().to_string())
            && text.contains("MB free, about")
            && text.contains("MB needed")
            && !text.contains("truncated or not Parquet"),
        "{text}"
    );
    assert_eq!(files(&out), before, "the dataset changed");
    drop(disk);
}
