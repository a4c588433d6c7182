//! `grifdata synth`: determinism, real Python clients read its files, ingest takes them, a
//! golden image, bad input.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use support::files;

use std::path::Path;

fn synth(out: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let mut args = vec!["synth", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let output = support::grifdata(&args);
    let (stdout, stderr) = support::texts(&output);
    (output.status.code(), format!("{stdout}{stderr}"))
}

const SMALL: [&str; 6] = [
    "--episodes",
    "16",
    "--image-size",
    "96x72",
    "--labeled-fraction",
    "0.5",
];

#[test]
fn the_same_seed_writes_the_same_bytes_and_another_seed_differs() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    assert_eq!(synth(&a, &SMALL).0, Some(0));
    assert_eq!(synth(&b, &SMALL).0, Some(0));
    let mut other = SMALL.to_vec();
    other.extend(["--seed", "7"]);
    assert_eq!(synth(&c, &other).0, Some(0));
    assert_eq!(files(&a), files(&b));
    assert_ne!(files(&a), files(&c));
}

#[test]
fn python_clients_read_every_file_and_ingest_takes_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("synth");
    let (code, text) = synth(&out, &SMALL);
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("8 teleop MCAP logs") && text.contains("8 scripted BridgeData"),
        "{text}"
    );
    let report: serde_json::Value =
        serde_json::from_str(support::run_python("check_synth.py", &[&out]).trim()).unwrap();
    assert_eq!(report["problems"], serde_json::json!([]), "{report}");
    assert_eq!(report["mcap_files"], 8);
    assert_eq!(report["trajectories"], 8);
    assert_eq!(report["metadata_scenes"], 8);
    for topic in [
        "/camera/color/image_raw/compressed",
        "/joint_states",
        "/eef_pose",
        "/cmd_twist",
        "/gripper_cmd",
    ] {
        assert!(
            report["topics"][topic].as_u64().unwrap() > 0,
            "{topic}: {report}"
        );
    }
    // Labeled: every other episode; the instruction appears only in labeled files.
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("synth_manifest.json")).unwrap()).unwrap();
    let episodes = manifest["episodes"].as_array().unwrap();
    let labeled_mcap = episodes
        .iter()
        .filter(|e| e["format"] == "mcap" && !e["instruction"].is_null())
        .count();
    let labeled_bridge = episodes
        .iter()
        .filter(|e| e["format"] == "bridge_raw" && !e["instruction"].is_null())
        .count();
    assert_eq!(
        report["instructions"].as_u64().unwrap() as usize,
        labeled_mcap
    );
    assert_eq!(
        report["lang_files"].as_u64().unwrap() as usize,
        labeled_bridge
    );
    for e in episodes.iter().filter(|e| e["instruction"].is_null()) {
        let path = out.join(e["path"].as_str().unwrap());
        let haystack: Vec<u8> = if path.is_dir() {
            files(&path).into_iter().flat_map(|(_, b)| b).collect()
        } else {
            std::fs::read(&path).unwrap()
        };
        assert!(
            !haystack.windows(9).any(|w| w == b"/task/ins"),
            "{}",
            path.display()
        );
    }

    let dataset = dir.path().join("ds");
    let output = support::grifdata(&[
        "ingest",
        out.to_str().unwrap(),
        "--out",
        dataset.to_str().unwrap(),
    ]);
    let (stdout, stderr) = support::texts(&output);
    assert_eq!(output.status.code(), Some(0), "{stdout}{stderr}");
    let m = grifdata_format::Manifest::read(&dataset).unwrap().unwrap();
    assert_eq!(m.episodes.len(), 16);
    assert_eq!(
        m.episodes
            .iter()
            .filter(|e| e.provenance.instruction.is_some())
            .count(),
        labeled_mcap + labeled_bridge
    );
    let scenes: std::collections::BTreeSet<_> = m
        .episodes
        .iter()
        .filter_map(|e| e.provenance.scene_id.clone())
        .collect();
    assert!(scenes.len() > 4, "{scenes:?}");
    let report = grifdata_format::validate(&dataset).unwrap();
    assert!(report.is_valid(), "{report:?}");
}

#[test]
fn a_rendered_scene_matches_its_golden_image() {
    use grifdata_sim::world::{Rng, World, scene};
    let world = World::random(4, &mut Rng::new(42, 0));
    let rgb = grifdata_sim::render::render(&world, &scene(4), 64, 48, 1);
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/synth_scene4_64x48.png");
    if std::env::var_os("GRIFDATA_UPDATE_GOLDEN").is_some() {
        std::fs::create_dir_all(golden.parent().unwrap()).unwrap();
        image::RgbImage::from_raw(64, 48, rgb.clone())
            .unwrap()
            .save(&golden)
            .unwrap();
    }
    let expected = image::open(&golden).unwrap().into_rgb8().into_raw();
    assert_eq!(expected.len(), rgb.len());
    // Allow last-bit differences from other platforms' libm; nothing visible.
    let off = expected
        .iter()
        .zip(&rgb)
        .filter(|(a, b)| a.abs_diff(**b) > 2)
        .count();
    assert!(
        off * 200 < rgb.len(),
        "{off} of {} values differ; regenerate with GRIFDATA_UPDATE_GOLDEN=1 if the renderer changed on purpose",
        rgb.len()
    );
}

#[test]
fn bad_input_is_refused_and_nothing_is_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let (code, text) = synth(&out, &["--episodes", "0"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("--episodes"), "{text}");
    assert!(!out.exists());
    let (code, text) = synth(&out, &["--image-size", "10x5"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("out of range"), "{text}");
    let (code, text) = synth(&out, &["--image-size", "big"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("WxH"), "{text}");
    let (code, text) = synth(&out, &["--camera-hz", "12"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("multiple of the 5 Hz"), "{text}");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("keep.txt"), b"mine").unwrap();
    let (code, text) = synth(&out, &["--episodes", "2", "--image-size", "64x48"]);
    assert_eq!(code, Some(1));
    assert!(text.contains("--force"), "{text}");
    assert_eq!(std::fs::read(out.join("keep.txt")).unwrap(), b"mine");
    let (code, text) = synth(
        &out,
        &["--episodes", "2", "--image-size", "64x48", "--force"],
    );
    assert_eq!(code, Some(0), "{text}");
    assert!(!out.join("keep.txt").exists());
}

#[test]
fn the_lists_show_the_world_counts() {
    let output = support::grifdata(&["synth", "--list-skills"]);
    let (stdout, _) = support::texts(&output);
    assert!(stdout.starts_with("14 skills:"), "{stdout}");
    let output = support::grifdata(&["synth", "--list-scenes"]);
    let (stdout, _) = support::texts(&output);
    assert!(
        stdout.starts_with("24 scenes, 61 object kinds:"),
        "{stdout}"
    );
}

#[test]
fn the_skill_and_scene_filters_choose_what_is_generated() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut args = SMALL.to_vec();
    args.extend(["--skills", "push_to_side,knock_over", "--scenes", "3,17"]);
    let (code, text) = synth(&out, &args);
    assert_eq!(code, Some(0), "{text}");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("synth_manifest.json")).unwrap()).unwrap();
    let episodes = manifest["episodes"].as_array().unwrap();
    let mut scenes = std::collections::BTreeSet::new();
    let mut skills = std::collections::BTreeSet::new();
    for e in episodes {
        scenes.insert(e["scene"].as_str().unwrap().to_owned());
        if let Some(s) = e["skill"].as_str() {
            skills.insert(s.to_owned());
        }
    }
    assert_eq!(scenes.len(), 2, "{scenes:?}");
    assert!(
        skills
            .iter()
            .all(|s| s == "push_to_side" || s == "knock_over")
            && !skills.is_empty(),
        "{skills:?}"
    );
    // Labeled episodes say the skill's words.
    for e in episodes.iter().filter(|e| !e["instruction"].is_null()) {
        let text = e["instruction"].as_str().unwrap();
        assert!(
            text.starts_with("push ") || text.starts_with("knock over "),
            "{text}"
        );
    }
    let (code, text) = synth(&dir.path().join("bad"), &["--skills", "juggle"]);
    assert_eq!(code, Some(1));
    assert!(
        text.contains("--skills") && text.contains("push_to_side"),
        "{text}"
    );
    let (code, text) = synth(&dir.path().join("bad"), &["--scenes", "24"]);
    assert_eq!(code, Some(1));
    assert!(
        text.contains("--scenes") && text.contains("0 to 23"),
        "{text}"
    );
}
