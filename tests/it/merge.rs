//! `grifdata merge` and sharded ingest, through the binary: 4 shards ingested by 4 concurrent
//! processes and merged give the bytes one ingest writes; merging separately ingested
//! datasets equals ingesting their sources together; refusals, duplicates, a kill and rerun.
//!
//! Equivalence is byte-for-byte on every file of the dataset (data files, `stats.json`,
//! tasks, episodes, `info.json`, the manifest, the image histograms): no field needs
//! normalizing, because the merge puts a sharded run's episodes back into its source order
//! and the writer computes every statistic in that order.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

use grifdata_format::Manifest;

use crate::support::{self, files};

fn run(args: &[&str]) -> (Option<i32>, String) {
    let output = support::grifdata(args);
    let (stdout, stderr) = support::texts(&output);
    (output.status.code(), format!("{stdout}{stderr}"))
}

fn testdata(relative: &str) -> String {
    grifdata_testdata::path(relative)
        .to_string_lossy()
        .into_owned()
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A synthetic set of 200 episodes (MCAP logs and Bridge folders), its ingest in one run,
/// and its 4 shards, each ingested by its own process, all at the same time.
struct Sharded {
    _dir: tempfile::TempDir,
    root: PathBuf,
    one: PathBuf,
    shards: Vec<PathBuf>,
}

fn sharded() -> &'static Sharded {
    static FIXTURE: OnceLock<Sharded> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let src = root.join("src");
        let (code, text) = run(&[
            "synth",
            "--out",
            path(&src),
            "--episodes",
            "200",
            "--image-size",
            "64x48",
        ]);
        assert_eq!(code, Some(0), "{text}");
        let one = root.join("one");
        let (code, text) = run(&[
            "ingest",
            path(&src),
            "--out",
            path(&one),
            "--image-size",
            "32",
        ]);
        assert_eq!(code, Some(0), "{text}");
        let shards: Vec<PathBuf> = (0..4).map(|i| root.join(format!("shard{i}"))).collect();
        let children: Vec<_> = shards
            .iter()
            .enumerate()
            .map(|(i, out)| {
                Command::new(env!("CARGO_BIN_EXE_grifdata"))
                    .args([
                        "ingest",
                        path(&src),
                        "--out",
                        path(out),
                        "--image-size",
                        "32",
                    ])
                    .args(["--shard", &format!("{i}/4"), "--jobs", "1"])
                    .env("GRIFDATA_QUIET", "1")
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        for child in children {
            let output = child.wait_with_output().unwrap();
            assert!(
                output.status.success(),
                "{}",
                String::from_utf8_lossy(&output.stderr)
            );
        }
        Sharded {
            _dir: dir,
            root,
            one,
            shards,
        }
    })
}

#[test]
fn four_concurrent_shards_merged_equal_one_ingest_byte_for_byte() {
    let fixture = sharded();
    let manifests: Vec<Manifest> = fixture
        .shards
        .iter()
        .map(|s| Manifest::read(s).unwrap().unwrap())
        .collect();
    let one = Manifest::read(&fixture.one).unwrap().unwrap();
    assert_eq!(one.episodes.len(), 200);
    // Every source went to exactly one shard; each shard says which it is.
    assert_eq!(
        manifests.iter().map(|m| m.sources.len()).sum::<usize>(),
        one.sources.len()
    );
    for (i, m) in manifests.iter().enumerate() {
        let shard = m.shard.as_ref().unwrap();
        assert_eq!(
            (shard.count, shard.indices.as_slice()),
            (4, [i as u32].as_slice())
        );
        assert!(!m.sources.is_empty(), "shard {i} got no source");
        assert!(m.sources.iter().all(|s| s.order.is_some()));
    }
    let mut shard_args: Vec<&str> = vec!["merge"];
    // The shards in another order than their indices: the source order still wins.
    for s in fixture.shards.iter().rev() {
        shard_args.push(path(s));
    }
    for jobs in ["2", "1"] {
        let merged = fixture.root.join(format!("merged-jobs{jobs}"));
        let mut args = shard_args.clone();
        args.extend(["--out", path(&merged), "--jobs", jobs]);
        let (code, text) = run(&args);
        assert_eq!(code, Some(0), "{text}");
        assert!(text.contains("shards of one ingest"), "{text}");
        assert!(
            files(&merged) == files(&fixture.one),
            "jobs {jobs}: the merged dataset differs from one ingest"
        );
    }
    let (code, text) = run(&["validate", path(&fixture.root.join("merged-jobs2"))]);
    assert_eq!(code, Some(0), "{text}");
}

#[test]
fn some_shards_merged_keep_their_shard_record() {
    let fixture = sharded();
    let partial = fixture.root.join("partial");
    let (code, text) = run(&[
        "merge",
        path(&fixture.shards[2]),
        path(&fixture.shards[0]),
        "--out",
        path(&partial),
    ]);
    assert_eq!(code, Some(0), "{text}");
    let m = Manifest::read(&partial).unwrap().unwrap();
    assert_eq!(m.shard.as_ref().unwrap().indices, [0, 2]);
    // Merged with the other two, the tree of merges gives the same bytes as one ingest.
    let rest = fixture.root.join("rest");
    let (code, text) = run(&[
        "merge",
        path(&fixture.shards[1]),
        path(&fixture.shards[3]),
        "--out",
        path(&rest),
    ]);
    assert_eq!(code, Some(0), "{text}");
    let all = fixture.root.join("tree");
    let (code, text) = run(&["merge", path(&rest), path(&partial), "--out", path(&all)]);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        files(&all) == files(&fixture.one),
        "a tree of merges differs from one ingest"
    );
}

#[test]
fn merging_separate_ingests_equals_one_ingest_of_their_sources() {
    let dir = tempfile::tempdir().unwrap();
    let (bridge, mcap) = (testdata("bridge_raw"), testdata("mcap"));
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    let both = dir.path().join("both");
    for (sources, out) in [
        (vec![bridge.as_str()], &a),
        (vec![mcap.as_str()], &b),
        (vec![bridge.as_str(), mcap.as_str()], &both),
    ] {
        let mut args = vec!["ingest"];
        args.extend(sources);
        args.extend(["--out", path(out), "--image-size", "32"]);
        let (code, text) = run(&args);
        assert_eq!(code, Some(0), "{text}");
    }
    let merged = dir.path().join("merged");
    let (code, text) = run(&["merge", path(&a), path(&b), "--out", path(&merged)]);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        files(&merged) == files(&both),
        "merge of a and b differs from ingest of both"
    );
}

#[test]
fn incompatible_inputs_are_refused_by_name_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small");
    let large = dir.path().join("large");
    for (out, size) in [(&small, "32"), (&large, "48")] {
        let (code, text) = run(&[
            "ingest",
            &testdata("mcap/teleop_compressed.mcap"),
            "--out",
            path(out),
            "--image-size",
            size,
        ]);
        assert_eq!(code, Some(0), "{text}");
    }
    let merged = dir.path().join("merged");
    let (code, text) = run(&["merge", path(&small), path(&large), "--out", path(&merged)]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains(path(&large))
            && text.contains("image_0 48x48")
            && text.contains("image_0 32x32"),
        "{text}"
    );
    assert!(!merged.exists());
    // Another state: joint positions against an end-effector pose, both 7-D.
    let joints = dir.path().join("joints");
    let (code, text) = run(&[
        "ingest",
        &testdata("corpus/w1_raw_rgb8_zstd_chunked.mcap"),
        "--out",
        path(&joints),
        "--image-size",
        "32",
    ]);
    assert_eq!(code, Some(0), "{text}");
    let (code, text) = run(&["merge", path(&small), path(&joints), "--out", path(&merged)]);
    assert_eq!(code, Some(1), "{text}");
    assert!(
        text.contains(path(&joints)) && text.contains("7-D state [joint1"),
        "{text}"
    );
    assert!(!merged.exists());
}

#[test]
fn a_source_in_two_inputs_is_kept_once_and_said() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let (code, text) = run(&[
        "ingest",
        &testdata("bridge_raw"),
        "--out",
        path(&a),
        "--image-size",
        "32",
    ]);
    assert_eq!(code, Some(0), "{text}");
    let merged = dir.path().join("merged");
    let (code, text) = run(&["merge", path(&a), path(&a), "--out", path(&merged)]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("already in an earlier input"), "{text}");
    let before = Manifest::read(&a).unwrap().unwrap();
    let after = Manifest::read(&merged).unwrap().unwrap();
    assert_eq!(after.episodes.len(), before.episodes.len());
    assert_eq!(after.sources, before.sources);
    let strict = dir.path().join("strict");
    let (code, text) = run(&[
        "merge",
        path(&a),
        path(&a),
        "--out",
        path(&strict),
        "--strict",
    ]);
    assert_eq!(code, Some(1), "{text}");
    assert!(!strict.exists());
}

#[test]
fn a_split_is_not_merged_silently() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    support::write_sample_dataset(&a, 12, 5);
    let (code, text) = run(&["split", path(&a), "--holdout", "2", "--budgets", "4"]);
    assert_eq!(code, Some(0), "{text}");
    let merged = dir.path().join("merged");
    let (code, text) = run(&["merge", path(&a), "--out", path(&merged)]);
    assert_eq!(code, Some(0), "{text}");
    assert!(text.contains("its split is not carried over"), "{text}");
    assert!(!merged.join(grifdata_format::splits::SPLITS_PATH).exists());
    assert!(Manifest::read(&merged).unwrap().unwrap().split.is_none());
}

#[test]
fn a_killed_merge_leaves_out_as_it_was_and_a_rerun_matches() {
    let fixture = sharded();
    let out = fixture.root.join("killed");
    let staging = fixture.root.join(".killed.grif-tmp");
    let mut killed_mid_run = false;
    for delay_ms in [0_u64, 30, 100, 300] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_grifdata"))
            .arg("merge")
            .args(fixture.shards.iter().map(|s| path(s)))
            .args(["--out", path(&out), "--jobs", "1"])
            .env("GRIFDATA_QUIET", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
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
        assert!(!out.exists(), "killed after {delay_ms} ms, --out appeared");
    }
    assert!(
        killed_mid_run,
        "the merge finished before it could be killed"
    );
    let mut args = vec!["merge"];
    args.extend(fixture.shards.iter().map(|s| path(s)));
    args.extend(["--out", path(&out)]);
    let (code, text) = run(&args);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        files(&out) == files(&fixture.one),
        "the rerun differs from one ingest"
    );
}

#[test]
fn shard_options_say_what_is_wrong() {
    let (code, text) = run(&[
        "ingest",
        &testdata("bridge_raw"),
        "--out",
        "/nonexistent/x",
        "--shard",
        "4/4",
    ]);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("0-based"), "{text}");
    let output = Command::new(env!("CARGO_BIN_EXE_grifdata"))
        .args([
            "ingest",
            &testdata("bridge_raw"),
            "--out",
            "/nonexistent/x",
            "--shard",
            "auto",
        ])
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&output.stderr).contains("no scheduler index found"));
    let output = Command::new(env!("CARGO_BIN_EXE_grifdata"))
        .args(["ingest", &testdata("bridge_raw"), "--plan-shards", "2"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{text}");
    let counts: u64 = text
        .lines()
        .filter(|l| l.starts_with("| 0/2") || l.starts_with("| 1/2"))
        .map(|l| l.split('|').nth(2).unwrap().trim().parse::<u64>().unwrap())
        .sum();
    assert_eq!(counts, 5, "{text}");
}

#[test]
fn python_tools_load_a_merged_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    for (source, out) in [(testdata("bridge_raw"), &a), (testdata("mcap"), &b)] {
        let (code, text) = run(&["ingest", &source, "--out", path(out), "--image-size", "32"]);
        assert_eq!(code, Some(0), "{text}");
    }
    let merged = dir.path().join("merged");
    let (code, text) = run(&["merge", path(&a), path(&b), "--out", path(&merged)]);
    assert_eq!(code, Some(0), "{text}");
    let stdout = support::run_python("check_dataset.py", &[&merged]);
    let seen: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let manifest = Manifest::read(&merged).unwrap().unwrap();
    let frames: u64 = manifest.episodes.iter().map(|e| e.length).sum();
    assert_eq!(seen["episodes"], manifest.episodes.len() as u64);
    assert_eq!(seen["rows"], frames);
    assert_eq!(seen["hf_rows"], seen["rows"]);
}

#[test]
fn inputs_that_name_sources_by_different_hashes_are_merged_with_a_note() {
    let dir = tempfile::tempdir().unwrap();
    let new = dir.path().join("new");
    let source = testdata("mcap/teleop_compressed.mcap");
    let (code, text) = run(&["ingest", &source, "--out", path(&new), "--image-size", "32"]);
    assert_eq!(code, Some(0), "{text}");
    // The same dataset as written before BLAKE3: its source named by SHA-256.
    let old = dir.path().join("old");
    let (code, text) = run(&["ingest", &source, "--out", path(&old), "--image-size", "32"]);
    assert_eq!(code, Some(0), "{text}");
    let manifest_path = old.join("meta/grif/manifest.json");
    let manifest = Manifest::read(&old).unwrap().unwrap();
    let sha = grifdata_format::content_hash(&std::fs::read(&source).unwrap());
    let text = std::fs::read_to_string(&manifest_path).unwrap();
    std::fs::write(
        &manifest_path,
        text.replace(&manifest.sources[0].content_hash, &sha),
    )
    .unwrap();

    let merged = dir.path().join("merged");
    let (code, text) = run(&["merge", path(&new), path(&old), "--out", path(&merged)]);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("identify their sources by different hashes (blake3 and sha256)"),
        "{text}"
    );
    let after = Manifest::read(&merged).unwrap().unwrap();
    assert_eq!(after.episodes.len(), 2 * manifest.episodes.len());
}
