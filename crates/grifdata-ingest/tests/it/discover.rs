//! What a run finds under a SOURCE folder, and what it says of the rest: every file no
//! format reads is listed once, grouped by kind; a recording that cannot be read where it
//! lies (a `.db3` without its `metadata.yaml`) is a skip with its fix; known sidecars are
//! passed over.

use std::path::Path;

use grifdata_ingest::source::{RecordingKind, discover};
use grifdata_ingest::{Skip, ingest};

use crate::bad_inputs::{Lines, options};

/// A folder with one good log, a real `.db3` taken out of its bag folder, two files of no
/// source format and two sidecars.
fn folder(dir: &Path) -> std::path::PathBuf {
    let root = dir.join("inputs");
    std::fs::create_dir_all(root.join("notes")).unwrap();
    std::fs::copy(
        grifdata_testdata::path("corpus/w1_raw_rgb8_zstd_chunked.mcap"),
        root.join("a.mcap"),
    )
    .unwrap();
    let bag = grifdata_testdata::path("corpus/w2_sqlite3_raw_rgb8");
    std::fs::copy(bag.join("w2_sqlite3_raw_rgb8.db3"), root.join("orphan.db3")).unwrap();
    std::fs::write(root.join("notes/todo.txt"), "re-record episode 3\n").unwrap();
    std::fs::write(root.join("calibration.json"), "{}\n").unwrap();
    std::fs::write(root.join("README.md"), "# the session\n").unwrap();
    std::fs::write(root.join("a.lang.txt"), "pick up the cup\n").unwrap();
    root
}

#[test]
fn every_file_no_format_reads_is_named_once_and_a_stray_db3_is_a_skip() {
    let dir = tempfile::tempdir().unwrap();
    let root = folder(dir.path());
    let found = discover(std::slice::from_ref(&root)).unwrap();
    assert_eq!(found.units.len(), 1);
    let names: Vec<String> = found
        .not_read
        .iter()
        .map(|p| p.strip_prefix(&root).unwrap().display().to_string())
        .collect();
    assert_eq!(names, ["calibration.json", "notes/todo.txt", "orphan.db3"]);
    let line = found.not_read_line().unwrap();
    assert!(
        line.starts_with("2 files not read (no source format): 1 .json, 1 .txt"),
        "{line}"
    );

    let out = dir.path().join("ds");
    let lines = Lines::default();
    let report = ingest(&options(vec![root.clone()], &out), &lines).unwrap();
    let lines = lines.0.into_inner().unwrap().join("\n");
    assert_eq!((report.new_episodes, report.skipped_files), (1, 1));
    assert!(lines.contains(&line), "{lines}");
    let [problem] = report.problems.as_slice() else {
        panic!("{:?}", report.problems)
    };
    assert_eq!(problem.file, root.join("orphan.db3"));
    assert!(matches!(
        problem.reason,
        Skip::NotASource {
            kind: RecordingKind::Db3
        }
    ));
    assert!(
        problem
            .reason
            .fix()
            .contains("the one that holds metadata.yaml"),
        "{}",
        problem.reason.fix()
    );
}

#[test]
fn a_file_given_by_name_that_no_format_reads_names_what_it_is_and_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let root = folder(dir.path());
    let error = discover(&[root.join("orphan.db3")])
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("a rosbag2 sqlite3 storage file")
            && error.contains("pass its bag folder, the one that holds metadata.yaml"),
        "{error}"
    );
    let error = discover(&[root.join("calibration.json")])
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("is no source grifdata reads")
            && error.contains("rosbag2 bag folders (metadata.yaml with .db3 or .mcap files)"),
        "{error}"
    );
    // A folder with nothing to read says what it found.
    std::fs::remove_file(root.join("a.mcap")).unwrap();
    let error = discover(&[root]).unwrap_err().to_string();
    assert!(error.contains("3 files of no source format"), "{error}");
}
