//! `grifdata demo --quick`: the README's first command, end to end.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

#[test]
fn the_quick_demo_runs_the_whole_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let output = support::grifdata(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stdout}{stderr}");
    assert!(stderr.contains("validate: valid ("), "{stderr}");
    assert!(
        stdout.contains("episodes      300 (225 labeled, 75 unlabeled)"),
        "{stdout}"
    );
    assert!(stdout.contains("budgets 150 > 75"), "{stdout}");
    // What the table depends on, beside it.
    assert!(
        stdout.contains("fingerprint: seed 0; frames by the pure-Rust JPEG codecs")
            && stdout.contains("matrix kernel"),
        "{stdout}"
    );
    // The mapping inferred for 150 MCAP logs is printed once per distinct mapping.
    assert!(stderr.matches("inferred mapping").count() <= 2, "{stderr}");
    // The table, the report and the plot.
    assert!(
        stdout.contains("| annotations | GRIF top-5 t→v @256 (%) | No Start top-5 t→v @256 (%) |"),
        "{stdout}"
    );
    let sweep = out.join("sweep");
    let report = std::fs::read_to_string(sweep.join("report.md")).unwrap();
    assert!(
        report.contains("| 150 |") && report.contains("| 75 |"),
        "{report}"
    );
    assert!(report.contains("grifdata sweep"), "{report}");
    assert!(
        report.contains("Protocol: each cell trains 5 epochs")
            && report.contains("held back as its validation set")
            && report.contains("| selected step |"),
        "{report}"
    );
    let png = std::fs::read(sweep.join("sweep.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(png.len() > 10_000, "the plot is {} bytes", png.len());
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sweep.join("results.json")).unwrap()).unwrap();
    let cells = results.as_array().unwrap();
    assert_eq!(cells.len(), 4, "2 budgets x 1 seed x (GRIF, No Start)");
    for cell in cells {
        // The per-budget protocol: a validation set carved out of the cell's budget, and the
        // held-out numbers from the checkpoint it selected.
        let m = &cell["metrics"];
        assert!(m["validation_episodes"].as_u64().unwrap() >= 2, "{cell}");
        let (selected, steps) = (
            m["selected_step"].as_u64().unwrap(),
            m["steps"].as_u64().unwrap(),
        );
        assert!(selected >= 1 && selected <= steps, "{cell}");
        assert!(m["validation_top5"].as_f64().is_some(), "{cell}");
        for size in ["retrieval_256", "retrieval_64"] {
            let r = &cell["metrics"][size];
            for key in [
                "text_to_transition_top1",
                "text_to_transition_top5",
                "transition_to_text_top1",
                "transition_to_text_top5",
                "chance_top1",
                "chance_top5",
            ] {
                let v = r[key].as_f64().unwrap();
                assert!((0.0..=1.0).contains(&v), "{size}.{key} = {v}");
            }
        }
    }
    let csv = std::fs::read_to_string(sweep.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    // A second run refuses to overwrite without --force.
    let again = support::grifdata(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    assert_eq!(again.status.code(), Some(1));
    assert!(support::texts(&again).1.contains("pass --force"));
}

#[test]
fn the_quick_policy_demo_trains_and_rolls_out_every_method() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let output = support::grifdata(&[
        "demo",
        "--policy",
        "--quick",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert!(output.status.success(), "{stdout}{stderr}");
    assert!(stdout.contains("budgets 30 > 15"), "{stdout}");
    // The table: a row per budget, the GCBC, expert and random references.
    assert!(
        stdout.contains("grif success") && stdout.contains("lcbc success"),
        "{stdout}"
    );
    assert!(
        stdout.contains("gcbc (goal images, all frames):"),
        "{stdout}"
    );
    assert!(stdout.contains("scripted expert:"), "{stdout}");
    // The smallest budget's two seeds: pooled in its row, each seed's rate below.
    assert!(
        stdout.contains("15  pooled over seeds; per seed: grif ") && stdout.contains(", lcbc "),
        "{stdout}"
    );
    let sweep = out.join("policy-sweep");
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(sweep.join("policy_results.json")).unwrap()).unwrap();
    let cells = results["cells"].as_array().unwrap();
    assert_eq!(
        cells.len(),
        7,
        "GCBC + (GRIF, LCBC) at 30 + (GRIF, LCBC) x 2 seeds at the smallest budget, 15"
    );
    for cell in cells {
        assert_eq!(cell["success"]["episodes"], 20, "{cell}");
    }
    frozen_cells_and_videos(&sweep, cells);
    // The expert goes through the same harness and succeeds almost always.
    assert!(
        results["expert"]["rate"].as_f64().unwrap() >= 0.9,
        "{results}"
    );
    // Every cell is a finished policy run with its rollouts.
    for m in ["grif", "lcbc"] {
        for b in [30, 15] {
            let cell = sweep.join(format!("policy/{m}/budget-{b}-seed-0"));
            assert!(
                cell.join("policy.safetensors").exists(),
                "{}",
                cell.display()
            );
            let r: serde_json::Value =
                serde_json::from_slice(&std::fs::read(cell.join("rollouts.json")).unwrap())
                    .unwrap();
            assert_eq!(r["agent"], m);
            assert_eq!(r["episodes"].as_array().unwrap().len(), 20);
            // The demo's world is one skill, and its policies are judged on that skill only.
            for e in r["episodes"].as_array().unwrap() {
                assert_eq!(e["skill"], "push_to_side", "{e}");
            }
        }
    }
    // Its training episodes are that skill's, or play (no skill, no instruction).
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("sources/synth_manifest.json")).unwrap())
            .unwrap();
    for e in manifest["episodes"].as_array().unwrap() {
        assert!(
            e["skill"] == "push_to_side" || (e["skill"].is_null() && e["policy"] == "play"),
            "{e}"
        );
    }
    let png = std::fs::read(sweep.join("policy.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let report = std::fs::read_to_string(sweep.join("policy_report.md")).unwrap();
    assert!(
        report.contains("grifdata sweep") && report.contains("--policy"),
        "{report}"
    );
}

/// The quick policy demo's sweep layout: GCBC first and longer; every GRIF and LCBC cell on
/// its budget and seed's alignment run, towers fixed; the GIFs of first failures and of the
/// expert's first success.
fn frozen_cells_and_videos(sweep: &std::path::Path, cells: &[serde_json::Value]) {
    // GCBC is trained once, first, for longer; every GRIF and LCBC cell starts from its
    // budget and seed's alignment run and keeps those towers fixed (the Frozen variant).
    assert_eq!(cells[0]["method"], "gcbc");
    let gcbc = sweep.join("policy/gcbc/budget-30-seed-0");
    let options = |cell: &std::path::Path| -> serde_json::Value {
        serde_json::from_slice::<serde_json::Value>(
            &std::fs::read(cell.join("policy.json")).unwrap(),
        )
        .unwrap()["options"]
            .clone()
    };
    assert_eq!(options(&gcbc)["steps"], 40);
    assert!(options(&gcbc)["align_run"].is_null());
    for (b, s) in [(30, 0), (15, 0), (15, 1)] {
        let aligned = sweep.join(format!("policy/align/budget-{b}-seed-{s}"));
        let metrics: serde_json::Value =
            serde_json::from_slice(&std::fs::read(aligned.join("metrics.json")).unwrap()).unwrap();
        assert_eq!(metrics["budget"], b, "{metrics}");
        assert_eq!(metrics["seed"], s, "{metrics}");
        for m in ["grif", "lcbc"] {
            let o = options(&sweep.join(format!("policy/{m}/budget-{b}-seed-{s}")));
            assert_eq!(o["steps"], 30);
            assert_eq!(
                (o["budget"].as_u64(), o["seed"].as_u64()),
                (Some(b), Some(s))
            );
            assert_eq!(
                std::path::Path::new(o["align_run"].as_str().unwrap()),
                aligned.as_path()
            );
            assert_eq!(o["freeze_towers"], true);
            assert!(o["init_run"].is_null(), "{o}");
            assert_eq!(o["channels"], serde_json::json!([32, 64, 128]));
        }
    }
    // Each cell films its first failure (20 rollouts of a 30-step policy all fail); the
    // expert's reference films a success.
    for cell in [
        "gcbc/budget-30-seed-0",
        "grif/budget-15-seed-1",
        "lcbc/budget-30-seed-0",
    ] {
        let videos: Vec<String> = std::fs::read_dir(sweep.join("policy").join(cell).join("videos"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(
            videos.iter().any(|v| v.contains("-failure-episode-")
                && std::path::Path::new(v)
                    .extension()
                    .is_some_and(|e| e == "gif")),
            "{cell}: {videos:?}"
        );
    }
    let expert: Vec<String> = std::fs::read_dir(sweep.join("policy/reference/expert/videos"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        expert
            .iter()
            .any(|v| v.starts_with("expert-success-episode-")),
        "{expert:?}"
    );
}
