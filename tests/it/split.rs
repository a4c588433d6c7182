//! `grifdata split` through the binary: determinism, --force, info, validate, bad input.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use grifdata_format::splits::{SPLITS_PATH, read_splits, write_splits};

fn run(args: &[&str]) -> (Option<i32>, String) {
    let output = support::grifdata(args);
    let (stdout, stderr) = support::texts(&output);
    (output.status.code(), format!("{stdout}{stderr}"))
}

#[test]
fn split_is_reproducible_reported_and_validated() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 60, 4);
    let path = ds.to_str().unwrap();
    let (code, text) = run(&["split", path, "--budgets", "20,10,5"]);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("budgets (labeled training episodes, nested): 20 > 10 > 5"),
        "{text}"
    );
    assert!(text.contains("instruction overlap:"), "{text}");
    let first = std::fs::read(ds.join(SPLITS_PATH)).unwrap();

    let (code, text) = run(&["split", path, "--budgets", "20,10,5"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("pass --force"), "{text}");
    assert_eq!(
        run(&["split", path, "--budgets", "20,10,5", "--force"]).0,
        Some(0)
    );
    assert_eq!(
        std::fs::read(ds.join(SPLITS_PATH)).unwrap(),
        first,
        "same seed, same bytes"
    );
    assert_eq!(
        run(&[
            "split",
            path,
            "--budgets",
            "20,10,5",
            "--force",
            "--seed",
            "4"
        ])
        .0,
        Some(0)
    );
    assert_ne!(std::fs::read(ds.join(SPLITS_PATH)).unwrap(), first);

    let (code, text) = run(&["info", path]);
    assert_eq!(code, Some(0));
    assert!(
        text.contains("split         seed 4, by episode:") && text.contains("budgets 20 > 10 > 5"),
        "{text}"
    );
    let manifest = grifdata_format::Manifest::read(&ds).unwrap().unwrap();
    assert_eq!(manifest.split.unwrap().budgets, vec![20, 10, 5]);
    let (code, text) = run(&["validate", path]);
    assert_eq!(code, Some(0), "{text}");

    // A split whose budgets are not nested is caught.
    let mut table = read_splits(&ds).unwrap().unwrap();
    let member = table.rows.iter().position(|r| r.in_budget[2]).unwrap();
    table.rows[member].in_budget[1] = false;
    write_splits(&ds, &table).unwrap();
    let (code, text) = run(&["validate", path]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("nested"), "{text}");
}

#[test]
fn bad_budgets_and_unsplittable_datasets_are_explained() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 30, 4);
    let path = ds.to_str().unwrap();
    let (code, text) = run(&["split", path, "--budgets", "700,500,300,100"]);
    assert_eq!(code, Some(1));
    assert!(
        text.contains("exceeds the")
            && text.contains("labeled training episodes")
            && text.contains("--budgets"),
        "{text}"
    );
    let (code, text) = run(&["split", path, "--budgets", "5,10"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("strictly descending"), "{text}");
    let (code, text) = run(&["split", path, "--holdout-fraction", "1"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("no training labels"), "{text}");
    assert!(
        !ds.join(SPLITS_PATH).exists(),
        "nothing written on bad input"
    );
}
