//! ROS 1 bags (rosbag format 2.0) written by `rosbags.rosbag1.Writer`: the `w3_*.bag` logs
//! of the generality corpus (`tests/interop/make_corpus.py`). Their counts, lengths and
//! colours are checked with the rest of the corpus (`corpus.rs`); here: how they are found,
//! the decoded values under their names, a bag cut short or with a damaged chunk, and that
//! the output does not depend on the number of jobs.

use std::path::{Path, PathBuf};

use arrow_array::Array;
use arrow_array::cast::AsArray;
use grifdata_format::reader::Dataset;
use grifdata_format::{Manifest, SourceFormat};
use grifdata_ingest::source::discover;
use grifdata_ingest::{IngestError, Silent, Skip, ingest};

use crate::bad_inputs::options;

fn corpus(name: &str) -> PathBuf {
    grifdata_testdata::path(&format!("corpus/{name}"))
}

const BAGS: [&str; 4] = [
    "w3_raw_rgb8_bz2.bag",
    "w3_jpeg_lz4.bag",
    "w3_raw_bgr8_uncompressed_drop.bag",
    "w3_two_cameras_raw_lz4.bag",
];

/// The corpus's joint positions at `t` seconds after t0 (`q_at` in `make_corpus.py`).
fn q_at(t: f64) -> Vec<f64> {
    (0..7)
        .map(|i| {
            let i = f64::from(i);
            0.4 * (2.0 * std::f64::consts::PI * 0.25 * t + 0.6 * i).sin() + 0.1 * i
        })
        .collect()
}

/// `(start, end)` byte spans of the chunk records of a bag (op 0x05), by walking its records.
fn chunk_spans(bag: &[u8]) -> Vec<(usize, usize)> {
    let u32_at = |at: usize| u32::from_le_bytes(bag[at..at + 4].try_into().unwrap()) as usize;
    let mut spans = Vec::new();
    let mut at = 13;
    while at < bag.len() {
        let header_length = u32_at(at);
        let header = &bag[at + 4..at + 4 + header_length];
        let data_length = u32_at(at + 4 + header_length);
        let end = at + 8 + header_length + data_length;
        let is_chunk = header.windows(4).any(|w| w == b"op=\x05");
        if is_chunk {
            spans.push((at, end));
        }
        at = end;
    }
    spans
}

/// The `observation.state` rows of a dataset's first data file.
fn state_rows(out: &Path) -> Vec<Vec<f32>> {
    let dataset = Dataset::open(out).unwrap();
    let file = &dataset.data_files().unwrap()[0];
    let mut rows = Vec::new();
    for batch in dataset.frames(file, 64).unwrap() {
        let batch = batch.unwrap();
        let column = batch.column_by_name("observation.state").unwrap();
        let list = column.as_fixed_size_list();
        for i in 0..list.len() {
            let row = list.value(i);
            let values = row.as_primitive::<arrow_array::types::Float32Type>();
            rows.push(values.values().to_vec());
        }
    }
    rows
}

#[test]
fn bags_are_found_by_name_and_in_folders_and_other_files_are_refused_by_format() {
    let one = discover(&[corpus("w3_jpeg_lz4.bag")]).unwrap().units;
    assert_eq!(one.len(), 1);
    assert_eq!(one[0].kind(), "ROS 1 bag");
    let all = discover(&[grifdata_testdata::path("corpus")])
        .unwrap()
        .units;
    let bags: Vec<String> = all
        .iter()
        .filter(|u| u.kind() == "ROS 1 bag")
        .map(|u| u.path().file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    // Every bag of the corpus, the shared-joint-state one (read by name) included.
    let mut want: Vec<String> = BAGS
        .iter()
        .chain(&["w3_shared_joint_states_bz2.bag"])
        .map(|b| (*b).to_owned())
        .collect();
    want.sort_by(|a, b| grifdata_ingest::source::natural_cmp(a, b));
    assert_eq!(bags, want);
    // A file no format takes: the message names the formats that are read.
    let dir = tempfile::tempdir().unwrap();
    let other = dir.path().join("notes.txt");
    std::fs::write(&other, b"not a log").unwrap();
    let err = discover(&[other]).unwrap_err();
    let IngestError::Source { message, .. } = &err else {
        panic!("{err:?}")
    };
    assert!(
        message.contains(".mcap") && message.contains(".bag") && message.contains("ROS 1"),
        "{message}"
    );
}

#[test]
fn a_bag_decodes_to_its_joint_positions_under_the_joint_names() {
    // w3_raw_rgb8_bz2.bag: camera at 10 Hz from t0 (no jitter), /joint_states at 50 Hz,
    // a 7-D /action array labelled "action", instruction on /task/instruction; bz2 chunks.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let report = ingest(&options(vec![corpus("w3_raw_rgb8_bz2.bag")], &out), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    let dataset = Dataset::open(&out).unwrap();
    let names = |feature: &str| -> Vec<String> {
        dataset.info.features[feature]
            .names
            .clone()
            .unwrap_or_default()
    };
    let joints: Vec<String> = (1..=7).map(|i| format!("joint{i}")).collect();
    assert_eq!(names("observation.state"), joints);
    assert_eq!(
        names("action"),
        (0..7).map(|i| format!("action_{i}")).collect::<Vec<_>>()
    );
    let rows = state_rows(&out);
    assert_eq!(rows.len(), 11, "2 s at 5 Hz, ticks 0..=2.0 s");
    for (k, row) in rows.iter().enumerate() {
        // Tick k is at t0 + 0.2 k s; the state there is the joint state of that instant
        // (within the 20 ms between two joint samples: at most 0.013 rad away).
        let want = q_at(0.2 * k as f64);
        for (j, (got, want)) in row.iter().zip(&want).enumerate() {
            assert!(
                (f64::from(*got) - want).abs() < 0.015,
                "tick {k} joint{}: {got} against {want}",
                j + 1
            );
        }
    }
    let manifest = Manifest::read(&out).unwrap().unwrap();
    assert_eq!(manifest.sources[0].format, SourceFormat::Rosbag1);
    assert_eq!(
        manifest.episodes[0].provenance.instruction.as_deref(),
        Some("put the apple in the bowl")
    );
}

#[test]
fn a_bag_cut_inside_a_chunk_keeps_its_whole_chunks_and_names_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["w3_raw_bgr8_uncompressed_drop.bag", "w3_raw_rgb8_bz2.bag"] {
        let bytes = std::fs::read(corpus(name)).unwrap();
        let spans = chunk_spans(&bytes);
        assert!(spans.len() >= 2, "{name}: {spans:?}");
        // Cut in the middle of the last chunk: the chunks before it are whole.
        let (start, end) = spans[spans.len() - 1];
        let cut = dir.path().join(format!("cut_{name}"));
        std::fs::write(&cut, &bytes[..start.midpoint(end)]).unwrap();
        let out = dir.path().join(format!("ds_{name}"));
        let report = ingest(&options(vec![cut.clone()], &out), &Silent).unwrap();
        // The run has a problem (the CLI exits 3) and keeps the episode.
        assert_eq!(report.problems.len(), 1, "{name}: {:?}", report.problems);
        let problem = &report.problems[0];
        assert_eq!(problem.file, cut);
        assert!(!problem.episode_skipped, "{problem}");
        let Skip::Truncated { offset, kept, .. } = &problem.reason else {
            panic!("{name}: {problem}")
        };
        assert_eq!(*offset, start as u64, "{name}: the cut chunk's start");
        assert!(*kept > 0, "{problem}");
        assert!(
            problem.message().contains("inside the chunk"),
            "{}",
            problem.message()
        );
        assert_eq!(report.new_episodes, 1, "{name}");
        let manifest = Manifest::read(&out).unwrap().unwrap();
        let length = manifest.episodes[0].length;
        assert!((2..11).contains(&length), "{name}: {length} frames kept");
        let valid = grifdata_format::validate(&out).unwrap();
        assert!(valid.is_valid(), "{valid:?}");
    }
}

#[test]
fn a_bag_its_recorder_never_closed_reads_from_its_chunks() {
    // What a recorder that stopped before closing leaves: the bag header's index_pos is 0
    // and there is no index section, so the connections are only inside the chunks.
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(corpus("w3_jpeg_lz4.bag")).unwrap();
    let field = bytes.windows(10).position(|w| w == b"index_pos=").unwrap() + 10;
    let index_pos = u64::from_le_bytes(bytes[field..field + 8].try_into().unwrap());
    bytes[field..field + 8].fill(0);
    bytes.truncate(usize::try_from(index_pos).unwrap());
    let open = dir.path().join("unindexed.bag");
    std::fs::write(&open, &bytes).unwrap();
    let out = dir.path().join("ds");
    let report = ingest(&options(vec![open], &out), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    let reference = dir.path().join("reference");
    ingest(
        &options(vec![corpus("w3_jpeg_lz4.bag")], &reference),
        &Silent,
    )
    .unwrap();
    let length = |out: &Path| Manifest::read(out).unwrap().unwrap().episodes[0].length;
    assert_eq!(length(&out), length(&reference));
    assert_eq!(state_rows(&out), state_rows(&reference));
}

#[test]
fn a_damaged_compressed_chunk_is_named_corrupt_and_skips_the_episode() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["w3_raw_rgb8_bz2.bag", "w3_jpeg_lz4.bag"] {
        let mut bytes = std::fs::read(corpus(name)).unwrap();
        let (start, end) = chunk_spans(&bytes)[0];
        for b in &mut bytes[start.midpoint(end)..start.midpoint(end) + 32] {
            *b = b.wrapping_mul(31).wrapping_add(7);
        }
        let bad = dir.path().join(format!("bad_{name}"));
        std::fs::write(&bad, bytes).unwrap();
        let out = dir.path().join(format!("ds_{name}"));
        let report = ingest(&options(vec![bad], &out), &Silent).unwrap();
        assert_eq!(report.new_episodes, 0, "{name}");
        let corrupt: Vec<&Skip> = report
            .problems
            .iter()
            .map(|p| &p.reason)
            .filter(|r| matches!(r, Skip::Corrupt { .. }))
            .collect();
        assert!(
            corrupt
                .iter()
                .any(|r| r.to_string().contains(&format!("chunk at byte {start}"))),
            "{name}: {:?}",
            report.problems
        );
    }
}

#[test]
fn bags_ingest_byte_identically_whatever_the_jobs() {
    let dir = tempfile::tempdir().unwrap();
    // Sources of one dataset share widths: the 7-D /action bags with an MCAP log and a
    // rosbag2 folder of the same layout, then each other bag alone.
    let groups: [&[&str]; 3] = [
        &[
            "w3_raw_rgb8_bz2.bag",
            "w1_raw_rgb8_zstd_chunked.mcap",
            "w3_two_cameras_raw_lz4.bag",
            "w2_sqlite3_raw_rgb8",
        ],
        &["w3_jpeg_lz4.bag"],
        &["w3_raw_bgr8_uncompressed_drop.bag"],
    ];
    for (g, group) in groups.iter().enumerate() {
        let sources: Vec<PathBuf> = group.iter().map(|b| corpus(b)).collect();
        let mut outputs = Vec::new();
        for jobs in [1, 4] {
            let out = dir.path().join(format!("group{g}-jobs{jobs}"));
            let mut o = options(sources.clone(), &out);
            o.jobs = jobs;
            let report = ingest(&o, &Silent).unwrap();
            assert!(
                report.problems.is_empty(),
                "{group:?}: {:?}",
                report.problems
            );
            assert_eq!(report.new_episodes, group.len() as u64, "{group:?}");
            let mut files = Vec::new();
            for entry in walk(&out) {
                let bytes = std::fs::read(&entry).unwrap();
                files.push((entry.strip_prefix(&out).unwrap().to_path_buf(), bytes));
            }
            files.sort();
            outputs.push(files);
        }
        assert_eq!(
            outputs[0].iter().map(|(p, _)| p).collect::<Vec<_>>(),
            outputs[1].iter().map(|(p, _)| p).collect::<Vec<_>>()
        );
        for ((path, one), (_, four)) in outputs[0].iter().zip(&outputs[1]) {
            assert!(
                one == four,
                "{group:?}: {} differs between 1 and 4 jobs",
                path.display()
            );
        }
    }
}

#[test]
fn the_scan_says_where_every_part_of_a_bag_comes_from() {
    let units = discover(&[corpus("w3_two_cameras_raw_lz4.bag")])
        .unwrap()
        .units;
    let unit = &units[0];
    let scanned = unit
        .format
        .scan(unit, None, 5, grifdata_format::SourceHash::default())
        .unwrap();
    for part in [
        "cameras image_0=/camera/color/image_raw, image_1=/wrist/image_raw",
        "state /joint_states",
        "action (recorded commands) /action",
        "instruction topic /task/instruction",
    ] {
        assert!(
            scanned.mapping.contains(part),
            "{part}: {}",
            scanned.mapping
        );
    }
    assert_eq!(
        scanned.layout.state_names,
        Some((1..=7).map(|i| format!("joint{i}")).collect())
    );
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(walk(&path));
        } else {
            out.push(path);
        }
    }
    out
}
