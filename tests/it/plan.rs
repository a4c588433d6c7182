//! `grifdata plan` through the binary: files, statistics, determinism, bad input.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let output = support::grifdata(args);
    let (stdout, stderr) = support::texts(&output);
    (output.status.code(), stdout, stderr)
}

#[test]
fn plan_writes_reproducible_files_and_explains_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    support::write_sample_dataset(&ds, 90, 4);
    let path = ds.to_str().unwrap();

    let (code, _, err) = run(&["plan", path, "--budget", "20"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("run `grifdata split` first"), "{err}");

    assert_eq!(run(&["split", path, "--budgets", "40,20"]).0, Some(0));
    let (code, _, err) = run(&["plan", path, "--budget", "30"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("budget 30 is not in the split (its budgets are [40, 20])"),
        "{err}"
    );
    let (code, _, err) = run(&["plan", path, "--budget", "20"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("batch size 256 is larger than the 20 contrastive pairs of budget 20"),
        "{err}"
    );
    let (code, _, err) = run(&[
        "plan",
        path,
        "--budget",
        "20",
        "--batch-size",
        "8",
        "--grouped-fraction",
        "2",
    ]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("--grouped-fraction 2: outside [0, 1]"),
        "{err}"
    );

    let args = [
        "plan",
        path,
        "--budget",
        "40",
        "--batch-size",
        "16",
        "--epochs",
        "2",
        "--json",
    ];
    let (code, out, err) = run(&args);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("40 pairs"), "{err}");
    assert!(
        err.contains("same-scene share of in-batch negatives"),
        "{err}"
    );
    let info: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(info["counts"]["pairs"], 40);
    assert_eq!(info["counts"]["batches_per_epoch"], 3);
    assert_eq!(info["params"]["goal_strategy"], "grif");
    let plan = ds.join("meta/grif/plans/budget-40-seed-0");
    let first = support::files(&plan);
    let names: Vec<String> = first
        .iter()
        .map(|(p, _)| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        [
            "batches.parquet",
            "episodes.parquet",
            "goals.parquet",
            "pairs.parquet",
            "plan.json"
        ]
    );
    assert_eq!(run(&args).0, Some(0));
    assert_eq!(
        support::files(&plan),
        first,
        "same inputs gave different bytes"
    );
    // The dataset with its plan still validates.
    assert_eq!(run(&["validate", path]).0, Some(0));
}
