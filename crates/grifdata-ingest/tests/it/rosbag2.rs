//! ROS 2 bag folders: the sqlite3 storage, written by the `rosbags` package
//! (`grifdata-testdata/data/gen/make_rosbag2.py`), and the mcap storage of a real
//! `ros2 bag record` folder.

use grifdata_format::reader::read_episodes;
use grifdata_ingest::source::discover;
use grifdata_ingest::{Silent, ingest};

#[test]
fn sqlite_bags_are_found_and_ingest_like_mcap_logs() {
    let root = grifdata_testdata::path("rosbag2");
    let units = discover(std::slice::from_ref(&root)).unwrap().units;
    assert_eq!(units.len(), 2, "{units:?}");
    assert!(
        units.iter().all(|u| u.kind() == "rosbag2 folder"),
        "{units:?}"
    );

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let options = crate::bad_inputs::options(vec![root], &out);
    let report = ingest(&options, &Silent).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.new_episodes, 2);
    let episodes = read_episodes(&out).unwrap();
    for e in &episodes {
        assert_eq!(e.tasks, vec!["push the red block to the right".to_owned()]);
    }
    // The split bag (two .db3 files) is one episode, as long as the whole bag: 3 s at 5 Hz
    // from the first camera frame (0.01 s) to the last (2.91 s).
    assert_eq!(episodes[0].length, episodes[1].length);
    assert_eq!(episodes[0].length, 15, "{episodes:?}");
    let manifest = grifdata_format::Manifest::read(&out).unwrap().unwrap();
    assert!(
        manifest
            .sources
            .iter()
            .all(|s| s.format == grifdata_format::SourceFormat::Rosbag2Sqlite)
    );
    // Colour order: a grey frame with a red square, so red stays above green and blue.
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/stats.json")).unwrap())
            .unwrap();
    let mean = &stats["observation.images.image_0"]["mean"];
    let channel = |c: usize| {
        mean[c]
            .as_array()
            .map_or_else(|| mean[c].as_f64(), |v| v[0][0].as_f64())
            .unwrap()
    };
    assert!(
        channel(0) > channel(1) + 0.02 && channel(0) > channel(2) + 0.02,
        "{mean}"
    );
    // A rerun finds both bags already ingested (content hash over metadata.yaml and .db3s).
    let again = ingest(&options, &Silent).unwrap();
    assert_eq!((again.new_episodes, again.sources_already_ingested), (0, 2));
}

#[test]
fn a_bag_in_the_mcap_storage_is_one_bag_folder() {
    // A real `ros2 bag record` folder (rosbag2's own test data): metadata.yaml names the
    // mcap storage, so the folder is the source, not its .mcap file alone.
    let root = grifdata_testdata::path("third_party/rosbag2/talker");
    let found = discover(std::slice::from_ref(&root)).unwrap();
    let units = &found.units;
    assert!(
        units.len() == 1
            && units[0].kind() == "rosbag2 folder (mcap storage)"
            && units[0].path == root,
        "{units:?}"
    );
    assert!(found.not_read.is_empty(), "{:?}", found.not_read);
}
