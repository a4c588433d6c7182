//! CDR decoding of every message in the real-client MCAP fixtures (written by the official
//! Python MCAP ROS 2 writer) and the third-party sample bags.
#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    reason = "tests fail loudly; the gripper command is exactly 0.0 or 1.0"
)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use grifdata_ingest::cdr::{RosMessage, decode};

/// Decoded messages per topic, with their log times.
type Topics = BTreeMap<String, Vec<(u64, Option<RosMessage>)>>;

fn fixture(relative: &str) -> PathBuf {
    grifdata_testdata::path(relative)
}

/// (topic -> decoded messages), plus how many messages were read before any error.
fn decode_file(relative: &str) -> (Topics, usize, bool) {
    let bytes = std::fs::read(fixture(relative)).unwrap();
    let mut topics: Topics = BTreeMap::new();
    let mut read = 0;
    let mut failed = false;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let Ok(message) = message else {
            failed = true;
            break;
        };
        read += 1;
        let schema = message
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        // Decoding may fail on a malformed payload but must never panic.
        let decoded = decode(&schema, &message.data).ok().flatten();
        topics
            .entry(message.channel.topic.clone())
            .or_default()
            .push((message.log_time, decoded));
    }
    (topics, read, failed)
}

#[test]
fn teleop_compressed_decodes_every_message() {
    let (topics, _, failed) = decode_file("mcap/teleop_compressed.mcap");
    assert!(!failed);
    let counts: BTreeMap<&str, usize> = topics.iter().map(|(t, m)| (t.as_str(), m.len())).collect();
    assert_eq!(
        counts,
        BTreeMap::from([
            ("/camera/color/image_raw/compressed", 120),
            ("/cmd_twist", 40),
            ("/eef_pose", 400),
            ("/gripper_cmd", 40),
            ("/joint_states", 400),
            ("/task/instruction", 1),
        ])
    );
    for (log_time, message) in &topics["/camera/color/image_raw/compressed"] {
        let Some(RosMessage::CompressedImage {
            stamp_nanos,
            format,
            data,
        }) = message
        else {
            panic!("{message:?}")
        };
        assert_eq!(format, "jpeg");
        assert_eq!(&data[..2], &[0xFF, 0xD8]);
        // The header stamp is the acquisition time, 8-14 ms before log_time.
        let latency = *log_time as i64 - stamp_nanos;
        assert!((8_000_000..=14_000_000).contains(&latency), "{latency}");
    }
    let Some(RosMessage::JointState {
        names, position, ..
    }) = &topics["/joint_states"][0].1
    else {
        panic!()
    };
    assert_eq!(
        names,
        &(1..=7)
            .map(|i| format!("panda_joint{i}"))
            .collect::<Vec<_>>()
    );
    assert_eq!(position.len(), 7);
    let Some(RosMessage::Pose { orientation, .. }) = &topics["/eef_pose"][0].1 else {
        panic!()
    };
    assert!(
        (orientation.iter().map(|q| q * q).sum::<f64>() - 1.0).abs() < 1e-6,
        "unit quaternion"
    );
    assert!(matches!(
        topics["/cmd_twist"][0].1,
        Some(RosMessage::Twist { .. })
    ));
    assert!(
        matches!(topics["/gripper_cmd"][0].1, Some(RosMessage::Float32(v)) if v == 0.0 || v == 1.0)
    );
    assert_eq!(
        topics["/task/instruction"][0].1,
        Some(RosMessage::Text("put the red cup in the sink".into()))
    );
}

#[test]
fn raw_rgb8_images_decode_with_their_geometry() {
    let (topics, _, failed) = decode_file("mcap/teleop_raw_unlabeled.mcap");
    assert!(!failed);
    let frames = &topics["/camera/color/image_raw"];
    assert_eq!(frames.len(), 75);
    let Some(RosMessage::Image {
        width,
        height,
        encoding,
        step,
        data,
        ..
    }) = &frames[0].1
    else {
        panic!()
    };
    assert_eq!(
        (*width, *height, encoding.as_str(), *step),
        (320, 240, "rgb8", 960)
    );
    assert_eq!(data.len(), 960 * 240);
    assert!(!topics.contains_key("/task/instruction"));
}

#[test]
fn a_truncated_file_yields_its_whole_chunks_then_an_error() {
    let (topics, read, failed) = decode_file("corrupt/truncated.mcap");
    assert!(failed, "the cut chunk is reported");
    assert_eq!(read, 622);
    assert_eq!(topics["/camera/color/image_raw/compressed"].len(), 75);
    assert_eq!(topics["/task/instruction"].len(), 1);
}

#[test]
fn third_party_bags_decode_without_panicking() {
    for bag in [
        "third_party/rosbag2/talker/talker.mcap",
        "third_party/rosbag2/cdr_test/cdr_test_0.mcap",
        "third_party/rosbags-rs/test_bag_mcap/test_bag_mcap.mcap",
    ] {
        let (topics, read, failed) = decode_file(bag);
        assert!(!failed, "{bag}");
        assert!(read > 0, "{bag}");
        if bag.ends_with("talker.mcap") {
            assert!(topics["/topic"].iter().all(|(_, m)| matches!(m, Some(RosMessage::Text(t)) if t.starts_with("Hello, world! "))), "{:?}", topics["/topic"][0]);
        }
    }
}
