//! The generality corpus: logs written by the real writers (`mcap-ros2-support`, `rosbags`
//! in its sqlite3 and mcap storages, `rosbags.rosbag1` ROS 1 bags) over raw and compressed image encodings, chunking,
//! compression, summaries, camera rates, jitter, a dropped frame, instruction sources and
//! action sources (`tests/interop/make_corpus.py`, listed in `corpus/expected.json`). Every
//! log ingests with no recipe; the test checks the counts, the labels, the lengths at 5 Hz,
//! the colours of a known patch (a BGR frame stored as RGB would swap red and blue) and where
//! the actions and instruction came from. A bug found on a real file becomes a row here.

use std::path::Path;
use std::sync::Mutex;

use arrow_array::Array;
use arrow_array::cast::AsArray;
use grifdata_format::reader::Dataset;
use grifdata_format::{Manifest, Progress};
use grifdata_ingest::{Events, ingest};
use serde_json::Value;

use crate::bad_inputs::{first_frames, options};

/// Keeps the lines a run prints.
#[derive(Default)]
struct Lines(Mutex<Vec<String>>);

impl Progress for Lines {
    fn line(&self, text: &str) {
        self.0.lock().unwrap().push(text.to_owned());
    }
}

impl Events for Lines {}

fn expected() -> Value {
    let text = std::fs::read_to_string(grifdata_testdata::path("corpus/expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The first stored frame of camera 0, decoded to RGB.
fn first_frame(out: &Path) -> image::RgbImage {
    let dataset = Dataset::open(out).unwrap();
    let file = &dataset.data_files().unwrap()[0];
    let batch = dataset.frames(file, 16).unwrap().next().unwrap().unwrap();
    let images = batch.column_by_name("observation.images.image_0").unwrap();
    let bytes = images.as_struct().column(0).as_binary::<i32>().clone();
    assert!(!bytes.is_empty());
    image::load_from_memory(bytes.value(0)).unwrap().into_rgb8()
}

/// The dataset's state names and its first stored state row.
fn first_state(out: &Path) -> (Vec<String>, Vec<f32>) {
    let dataset = Dataset::open(out).unwrap();
    let names = dataset.info.features["observation.state"]
        .names
        .clone()
        .unwrap();
    let file = &dataset.data_files().unwrap()[0];
    let batch = dataset.frames(file, 16).unwrap().next().unwrap().unwrap();
    let state = batch.column_by_name("observation.state").unwrap();
    let row = state.as_fixed_size_list().value(0);
    let values = row
        .as_primitive::<arrow_array::types::Float32Type>()
        .values()
        .to_vec();
    (names, values)
}

/// What is wrong with the state of a log's dataset: it is read by name, so it holds every
/// publisher's names, each value under its own name (that name's latest message at or
/// before the first tick), and the mapping says which publisher each came from.
fn state_problems(log: &Value, out: &Path, lines: &str) -> Vec<String> {
    let mut problems = Vec::new();
    let (names, row) = first_state(out);
    let want_names: Vec<&str> = log["state_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    if names != want_names {
        problems.push(format!("state names {names:?}, expected {want_names:?}"));
    }
    for (name, value) in names.iter().zip(&row) {
        let want = log["state_first_row"][name.as_str()].as_f64().unwrap();
        if (f64::from(*value) - want).abs() > 1e-6 {
            problems.push(format!(
                "state {name} at tick 0 is {value}, expected {want}"
            ));
        }
    }
    if want_names.len() > 7 {
        // A ROS 1 bag names each publisher's node (its connection's callerid); the other
        // formats record one channel per topic, so a publisher is the set of names it sends.
        let phrase = if log["storage"] == "rosbag1" {
            "state /joint_states: 15 components by name: [left_gripper] from publisher /gripper_driver; [left_joint1, left_joint2, left_joint3, left_joint4, left_joint5, left_joint6, left_joint7] from publisher /left_arm_driver"
        } else {
            "state /joint_states: 15 components by name: [left_gripper] from publisher 1 (messages naming 1); [left_joint1, left_joint2, left_joint3, left_joint4, left_joint5, left_joint6, left_joint7] from publisher 2 (messages naming 7)"
        };
        if !lines.contains(phrase) {
            problems.push(format!("the mapping does not say {phrase:?}: {lines}"));
        }
    }
    problems
}

/// Where the mapping line says a log's actions come from.
fn action_phrase(from: &str, topic: Option<&str>) -> String {
    match from {
        "state_deltas" => "action from state deltas".to_owned(),
        _ => format!("action (recorded commands) {}", topic.unwrap()),
    }
}

fn instruction_phrase(from: &str) -> &'static str {
    match from {
        "topic" => "instruction topic /task/instruction",
        "metadata" => "instruction metadata record 'episode', key 'language_instruction'",
        _ => "instruction none",
    }
}

#[test]
fn every_corpus_log_ingests_right_with_no_recipe() {
    let expected = expected();
    let tolerance = expected["colour_tolerance"].as_i64().unwrap();
    let logs = expected["logs"].as_array().unwrap();
    assert!(logs.len() >= 20, "the corpus lists {} logs", logs.len());
    let dir = tempfile::tempdir().unwrap();
    let mut failures = Vec::new();
    for (i, log) in logs.iter().enumerate() {
        let name = log["path"].as_str().unwrap();
        let source = grifdata_testdata::path(&format!("corpus/{name}"));
        let out = dir.path().join(format!("ds{i}"));
        let lines = Lines::default();
        let report = ingest(&options(vec![source], &out), &lines).unwrap();
        let lines = lines.0.into_inner().unwrap().join("\n");
        let mut fail = |what: String| failures.push(format!("{name}: {what}"));
        if !report.problems.is_empty() {
            fail(format!("problems {:?}", report.problems));
            continue;
        }
        let episodes = log["episodes"].as_u64().unwrap();
        if report.new_episodes != episodes {
            fail(format!(
                "{} episodes, expected {episodes}",
                report.new_episodes
            ));
            continue;
        }
        let manifest = Manifest::read(&out).unwrap().unwrap();
        let episode = &manifest.episodes[0];
        let frames = log["frames"].as_u64().unwrap();
        if episode.length != frames {
            fail(format!(
                "{} frames at 5 Hz, expected {frames}",
                episode.length
            ));
        }
        let instruction = log["instruction"].as_str();
        if episode.provenance.instruction.as_deref() != instruction {
            fail(format!(
                "instruction {:?}, expected {instruction:?}",
                episode.provenance.instruction
            ));
        }
        let action = action_phrase(
            log["action_from"].as_str().unwrap(),
            log["action_topic"].as_str(),
        );
        if !lines.contains(&action) {
            fail(format!("the mapping does not say {action:?}: {lines}"));
        }
        let origin = instruction_phrase(log["instruction_from"].as_str().unwrap());
        if !lines.contains(origin) {
            fail(format!("the mapping does not say {origin:?}: {lines}"));
        }
        let camera = format!("image_0={}", log["camera_topic"].as_str().unwrap());
        if !lines.contains(&camera) {
            fail(format!("the mapping does not say {camera:?}: {lines}"));
        }
        for what in state_problems(log, &out, &lines) {
            fail(what);
        }
        let frame = first_frame(&out);
        let (w, h) = (frame.width(), frame.height());
        for (quadrant, (x, y)) in [
            ("top_left", (w / 4, h / 4)),
            ("top_right", (3 * w / 4, h / 4)),
            ("bottom_left", (w / 4, 3 * h / 4)),
            ("bottom_right", (3 * w / 4, 3 * h / 4)),
        ] {
            let want: Vec<i64> = log["quadrants"][quadrant]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap())
                .collect();
            let got = frame.get_pixel(x, y).0;
            if got
                .iter()
                .zip(&want)
                .any(|(g, w)| (i64::from(*g) - w).abs() > tolerance)
            {
                fail(format!("{quadrant} is {got:?}, expected {want:?}"));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn one_and_two_camera_logs_keep_every_episode_in_any_order() {
    let expected = expected();
    let logs = expected["logs"].as_array().unwrap();
    let two_camera: Vec<&Value> = logs
        .iter()
        .filter(|l| l["extra_cameras"].as_array().is_some_and(|c| !c.is_empty()))
        .collect();
    assert!(two_camera.len() >= 2, "the corpus has two-camera logs");
    let dir = tempfile::tempdir().unwrap();
    for (k, two) in two_camera.iter().enumerate() {
        // Every one-camera log with the same camera topic and widths (7 joints, 7-D array).
        let mut group: Vec<&str> = logs
            .iter()
            .filter(|l| {
                l["camera_topic"] == two["camera_topic"]
                    && l["state_names"] == two["state_names"]
                    && l["action_from"] == "array"
                    && l["encoding"] != "mono8"
                    && l["extra_cameras"].as_array().is_some_and(Vec::is_empty)
            })
            .map(|l| l["path"].as_str().unwrap())
            .collect();
        assert!(
            !group.is_empty(),
            "a one-camera partner for {}",
            two["path"]
        );
        group.push(two["path"].as_str().unwrap());
        let extra = two["extra_cameras"][0]["topic"].as_str().unwrap();
        for (o, order) in [group.clone(), group.iter().rev().copied().collect()]
            .into_iter()
            .enumerate()
        {
            let sources = order
                .iter()
                .map(|p| grifdata_testdata::path(&format!("corpus/{p}")))
                .collect();
            let out = dir.path().join(format!("mixed{k}-{o}"));
            let lines = Lines::default();
            let report = ingest(&options(sources, &out), &lines).unwrap();
            let lines = lines.0.into_inner().unwrap().join("\n");
            assert!(
                report.problems.is_empty(),
                "{order:?}: {:?}",
                report.problems
            );
            assert_eq!(report.new_episodes, order.len() as u64, "{order:?}");
            assert!(
                lines.contains(&format!(
                    "cameras not ingested (not in every source): {extra}"
                )),
                "{lines}"
            );
            let dataset = Dataset::open(&out).unwrap();
            assert!(
                !dataset
                    .info
                    .features
                    .contains_key("observation.images.image_1")
            );
            // Every stored first frame is the shared camera's patch, not the solid extra one.
            for frame in first_frames(&out) {
                let (w, h) = (frame.width(), frame.height());
                let top_left = frame.get_pixel(w / 4, h / 4).0;
                let bottom_left = frame.get_pixel(w / 4, 3 * h / 4).0;
                assert!(
                    top_left[2] < 80 && bottom_left[2] > 170,
                    "{order:?}: a frame of the extra camera was stored: {top_left:?} {bottom_left:?}"
                );
            }
        }
    }
}
