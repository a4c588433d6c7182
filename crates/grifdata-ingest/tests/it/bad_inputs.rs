//! Every bad input of the ingest issue, on files built here: each is reported with the file,
//! the record and a fix, the episode (or message) is skipped, the rest of the run is kept.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use grifdata_format::{Dataset, EncodedImage, ImageCodec, Manifest, validate};
use grifdata_ingest::frame::FrameError;
use grifdata_ingest::pickle::PickleError;
use grifdata_ingest::{ImageOptions, IngestOptions, IngestReport, Silent, Skip, ingest};

const T0: i64 = 1_700_000_000_000_000_000;
const MS: i64 = 1_000_000;

/// A little CDR writer (little endian).
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Self {
        Self(vec![0, 1, 0, 0])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn f32(&mut self, v: f32) -> &mut Self {
        self.align(4);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
        self
    }
    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.0.extend(b);
        self
    }
    fn header(&mut self, stamp: i64) -> &mut Self {
        self.u32((stamp / 1_000_000_000) as u32);
        self.u32((stamp % 1_000_000_000) as u32);
        self.string("frame")
    }
}

#[derive(Clone)]
struct Log {
    /// Camera stamps, ns after T0.
    camera: Vec<i64>,
    /// Raw encoding to use instead of JPEG.
    raw_encoding: Option<&'static str>,
    /// Map the camera under this topic.
    camera_topic: &'static str,
    instruction: Option<&'static str>,
    /// Stamps of pose messages (50 Hz by default).
    pose: Vec<i64>,
    /// Swap the header stamps (not the log times) of these two camera frames.
    swap_stamps: Option<(usize, usize)>,
    /// Metadata records: (name, key -> value).
    metadata: Vec<(&'static str, Vec<(&'static str, &'static str)>)>,
    /// A `Float64MultiArray` on `/action` at 5 Hz (7 values, these layout labels).
    action_array: Option<Vec<&'static str>>,
    /// Further compressed cameras, each showing a solid blue frame at the camera's stamps.
    extra_cameras: Vec<&'static str>,
    /// A `JointState` on `/joint_states` with this many joints instead of the pose.
    joints: Option<usize>,
}

impl Log {
    fn new(seconds: i64) -> Self {
        Self {
            camera: (0..seconds * 10).map(|k| k * 100 * MS).collect(),
            raw_encoding: None,
            camera_topic: "/camera/image/compressed",
            instruction: Some("push the block left"),
            pose: (0..seconds * 50).map(|k| k * 20 * MS).collect(),
            swap_stamps: None,
            metadata: Vec::new(),
            action_array: None,
            extra_cameras: Vec::new(),
            joints: None,
        }
    }

    #[allow(clippy::too_many_lines, reason = "one log, stream by stream")]
    fn write(&self, path: &Path) {
        let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(64 * 1024))
            .create(file)
            .unwrap();
        let meta = BTreeMap::new();
        let schema =
            |w: &mut mcap::Writer<_>, name: &str| w.add_schema(name, "ros2msg", b"").unwrap();
        let image_type = if self.raw_encoding.is_some() {
            "sensor_msgs/msg/Image"
        } else {
            "sensor_msgs/msg/CompressedImage"
        };
        let s_img = schema(&mut w, image_type);
        let s_pose = schema(&mut w, "geometry_msgs/msg/PoseStamped");
        let s_twist = schema(&mut w, "geometry_msgs/msg/TwistStamped");
        let s_f32 = schema(&mut w, "std_msgs/msg/Float32");
        let s_str = schema(&mut w, "std_msgs/msg/String");
        let c_img = w
            .add_channel(s_img, self.camera_topic, "cdr", &meta)
            .unwrap();
        let c_pose = if self.joints.is_none() {
            w.add_channel(s_pose, "/eef_pose", "cdr", &meta).unwrap()
        } else {
            u16::MAX
        };
        let c_twist = w.add_channel(s_twist, "/cmd_twist", "cdr", &meta).unwrap();
        let c_grip = w.add_channel(s_f32, "/gripper_cmd", "cdr", &meta).unwrap();
        let c_lang = w
            .add_channel(s_str, "/task/instruction", "cdr", &meta)
            .unwrap();
        let mut messages: Vec<(i64, u16, Vec<u8>)> = Vec::new();
        let mut header_stamps = self.camera.clone();
        if let Some((a, b)) = self.swap_stamps {
            header_stamps.swap(a, b);
        }
        for (k, &t) in self.camera.iter().enumerate() {
            let mut m = Cdr::new();
            m.header(T0 + header_stamps[k]);
            let shade = (k * 7 % 250) as u8;
            let rgb: Vec<u8> = (0..32 * 24 * 3)
                .map(|i| shade.wrapping_add((i % 97) as u8))
                .collect();
            if let Some(encoding) = self.raw_encoding {
                m.u32(24).u32(32).string(encoding);
                m.0.push(0);
                m.u32(96).bytes(&rgb);
            } else {
                let jpeg = EncodedImage::encode_rgb(&rgb, 32, 24, ImageCodec::Jpeg { quality: 90 })
                    .unwrap();
                m.string("jpeg").bytes(&jpeg.bytes);
            }
            messages.push((t + 10 * MS, c_img, m.0));
        }
        for camera in &self.extra_cameras {
            let channel = w.add_channel(s_img, camera, "cdr", &meta).unwrap();
            let blue: Vec<u8> = (0..32 * 24).flat_map(|_| [0, 0, 255]).collect();
            let jpeg =
                EncodedImage::encode_rgb(&blue, 32, 24, ImageCodec::Jpeg { quality: 90 }).unwrap();
            for (k, &t) in self.camera.iter().enumerate() {
                let mut m = Cdr::new();
                m.header(T0 + header_stamps[k]);
                m.string("jpeg").bytes(&jpeg.bytes);
                messages.push((t + 11 * MS, channel, m.0));
            }
        }
        let c_joints = self.joints.map(|_| {
            let s_joints = schema(&mut w, "sensor_msgs/msg/JointState");
            w.add_channel(s_joints, "/joint_states", "cdr", &meta)
                .unwrap()
        });
        for (k, &t) in self.pose.iter().enumerate() {
            let mut m = Cdr::new();
            m.header(T0 + t);
            if let (Some(joints), Some(channel)) = (self.joints, c_joints) {
                m.u32(joints as u32);
                for j in 0..joints {
                    m.string(&format!("joint{j}"));
                }
                m.u32(joints as u32);
                for j in 0..joints {
                    m.f64(j as f64 + k as f64 * 1e-3);
                }
                m.u32(0).u32(0);
                messages.push((t.max(0) + MS / 2, channel, m.0));
                continue;
            }
            m.f64(0.3 + k as f64 * 1e-3).f64(0.0).f64(0.2);
            m.f64(1.0).f64(0.0).f64(0.0).f64(0.0);
            messages.push((t.max(0) + MS / 2, c_pose, m.0));
        }
        let end = self.camera.last().copied().unwrap_or(0);
        for k in 0..=end / (200 * MS) {
            let t = k * 200 * MS;
            let mut m = Cdr::new();
            m.header(T0 + t);
            for v in [0.01, 0.0, 0.0, 0.0, 0.0, 0.1] {
                m.f64(v);
            }
            messages.push((t + MS / 3, c_twist, m.0));
            let mut g = Cdr::new();
            g.f32(if k < 5 { 1.0 } else { 0.0 });
            messages.push((t + MS / 3, c_grip, g.0));
        }
        if let Some(text) = self.instruction {
            let mut m = Cdr::new();
            m.string(text);
            messages.push((10 * MS, c_lang, m.0));
        }
        if let Some(labels) = &self.action_array {
            let s_array = schema(&mut w, "std_msgs/msg/Float64MultiArray");
            let c_action = w.add_channel(s_array, "/action", "cdr", &meta).unwrap();
            for k in 0..=end / (200 * MS) {
                let mut m = Cdr::new();
                m.u32(labels.len() as u32);
                for label in labels {
                    m.string(label).u32(1).u32(1);
                }
                m.u32(0).u32(7);
                for v in [0.01, -0.02, 0.03, 0.0, 0.0, 0.05, 1.0] {
                    m.f64(v * (1.0 + k as f64 / 100.0));
                }
                messages.push((k * 200 * MS + MS / 4, c_action, m.0));
            }
        }
        for (name, entries) in &self.metadata {
            w.write_metadata(&mcap::records::Metadata {
                name: (*name).to_owned(),
                metadata: entries
                    .iter()
                    .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
                    .collect(),
            })
            .unwrap();
        }
        messages.sort_by_key(|(t, c, _)| (*t, *c));
        for (i, (t, channel, data)) in messages.iter().enumerate() {
            let time = (T0 + t) as u64;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: *channel,
                    sequence: i as u32,
                    log_time: time,
                    publish_time: time,
                },
                data,
            )
            .unwrap();
        }
        w.finish().unwrap();
    }
}

/// The tests' ingest options: 16x16 frames at 5 Hz, 2 jobs.
pub(crate) fn options(sources: Vec<PathBuf>, out: &Path) -> IngestOptions {
    IngestOptions {
        sources,
        out: out.to_path_buf(),
        recipe: None,
        fps: 5,
        image: ImageOptions {
            width: 16,
            height: 16,
            ..ImageOptions::default()
        },
        jobs: 2,
        overwrite: false,
        strict: false,
        cameras: Vec::new(),
        shard: None,
    }
}

/// Ingests a good log plus `bad`, and checks that exactly the bad one is reported.
fn run_with_bad(dir: &Path, bad: &Path) -> IngestReport {
    let good = dir.join("a_good.mcap");
    Log::new(3).write(&good);
    let out = dir.join(format!("ds-{}", bad.file_stem().unwrap().to_string_lossy()));
    let report = ingest(&options(vec![good, bad.to_path_buf()], &out), &Silent).unwrap();
    assert_eq!(report.new_episodes, 1, "{:?}", report.problems);
    assert!(!report.problems.is_empty());
    for p in &report.problems {
        assert_eq!(p.file, bad, "{p}");
        assert!(
            !p.record.is_empty() && !p.message().is_empty() && !p.fix().is_empty(),
            "{p}"
        );
    }
    let valid = validate(&out).unwrap();
    assert!(valid.is_valid(), "{valid:?}");
    report
}

/// The reasons of a report's problems, in order.
fn reasons(report: &IngestReport) -> Vec<&Skip> {
    report.problems.iter().map(|p| &p.reason).collect()
}

fn problem_text(report: &IngestReport) -> String {
    report
        .problems
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_good_log_ingests_with_the_expected_frames() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("good.mcap");
    Log::new(4).write(&path);
    let out = dir.path().join("ds");
    let report = ingest(&options(vec![path], &out), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{}", problem_text(&report));
    let m = Manifest::read(&out).unwrap().unwrap();
    // Camera 0..3.9 s at 10 Hz: ticks 0, 0.2, ... 3.8 s.
    assert_eq!(m.episodes[0].length, 20);
    assert_eq!(
        m.episodes[0].provenance.instruction.as_deref(),
        Some("push the block left")
    );
    let dataset = Dataset::open(&out).unwrap();
    let state = &dataset.info.features["observation.state"];
    assert_eq!(
        state.names.as_deref().unwrap(),
        ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
    );
}

#[test]
fn a_camera_dropout_longer_than_the_staleness_skips_the_episode() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("dropout.mcap");
    let mut log = Log::new(4);
    log.camera.retain(|t| !(1000 * MS..2000 * MS).contains(t));
    log.write(&bad);
    let report = run_with_bad(dir.path(), &bad);
    assert!(
        matches!(
            reasons(&report).as_slice(),
            [Skip::Stale { what: "camera", gap_s, .. }] if *gap_s > 0.5
        ),
        "{}",
        problem_text(&report)
    );
    assert!(problem_text(&report).contains("max_staleness_s"));
    assert_eq!(report.skipped_episodes, 1);
}

#[test]
fn non_monotonic_timestamps_skip_the_episode() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("backwards.mcap");
    let mut log = Log::new(3);
    // Frames 10 and 11 arrive in order but carry each other's header stamps.
    log.swap_stamps = Some((10, 11));
    log.write(&bad);
    let report = run_with_bad(dir.path(), &bad);
    assert!(
        matches!(reasons(&report).as_slice(), [Skip::NotMonotonic { .. }]),
        "{}",
        problem_text(&report)
    );
}

#[test]
fn an_unknown_image_encoding_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("yuv.mcap");
    let mut log = Log::new(2);
    log.raw_encoding = Some("yuv422");
    log.camera_topic = "/camera/image_raw";
    log.write(&bad);
    let report = run_with_bad(dir.path(), &bad);
    let text = problem_text(&report);
    assert!(
        reasons(&report)
            .iter()
            .any(|r| matches!(r, Skip::BadImage(FrameError::UnknownEncoding(e)) if e == "yuv422")),
        "{text}"
    );
    assert!(
        text.contains("rgb8"),
        "the supported encodings are listed: {text}"
    );
}

#[test]
fn raw_encodings_ingest() {
    let dir = tempfile::tempdir().unwrap();
    for encoding in ["rgb8", "bgr8", "mono8"] {
        let path = dir.path().join(format!("{encoding}.mcap"));
        let mut log = Log::new(2);
        log.raw_encoding = Some(encoding);
        log.camera_topic = "/camera/image_raw";
        // mono8 carries a third of the bytes; the builder writes rgb-sized rows, still valid.
        log.write(&path);
        let out = dir.path().join(format!("ds-{encoding}"));
        let report = ingest(&options(vec![path], &out), &Silent).unwrap();
        assert_eq!(
            report.new_episodes,
            1,
            "{encoding}: {}",
            problem_text(&report)
        );
    }
}

#[test]
fn a_mapped_topic_missing_from_a_file_skips_it() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("other_camera.mcap");
    let mut log = Log::new(2);
    log.camera_topic = "/wrist/image/compressed";
    log.write(&bad);
    let good = dir.path().join("a_good.mcap");
    Log::new(2).write(&good);
    let recipe_text = r#"
[mcap]
[[mcap.cameras]]
name = "image_0"
topic = "/camera/image/compressed"
[[mcap.state]]
topic = "/eef_pose"
[[mcap.state]]
topic = "/gripper_cmd"
names = ["gripper"]
[[mcap.action]]
topic = "/cmd_twist"
[[mcap.action]]
topic = "/gripper_cmd"
names = ["gripper"]
"#;
    let recipe_path = dir.path().join("recipe.toml");
    std::fs::write(&recipe_path, recipe_text).unwrap();
    let mut opts = options(vec![good, bad.clone()], &dir.path().join("ds"));
    opts.recipe = Some(grifdata_ingest::Recipe::read(&recipe_path).unwrap());
    let report = ingest(&opts, &Silent).unwrap();
    assert_eq!(report.new_episodes, 1);
    assert!(
        matches!(
            reasons(&report).as_slice(),
            [Skip::NoCamera { topic }] if topic == "/camera/image/compressed"
        ),
        "{}",
        problem_text(&report)
    );
    assert_eq!(report.problems[0].file, bad);
}

#[test]
fn an_empty_episode_is_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("empty.mcap");
    let mut log = Log::new(0);
    log.instruction = None;
    log.write(&bad);
    let report = run_with_bad(dir.path(), &bad);
    assert!(
        matches!(
            reasons(&report).as_slice(),
            [Skip::NoCamera { .. } | Skip::NoCameraTopic { .. }]
        ),
        "{}",
        problem_text(&report)
    );
}

#[test]
fn a_corrupt_chunk_is_reported_and_the_other_files_are_kept() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("corrupt.mcap");
    Log::new(6).write(&bad);
    let mut bytes = std::fs::read(&bad).unwrap();
    // Scramble bytes inside the first compressed chunk (it starts right after the header).
    let middle = bytes.len() / 4;
    for b in &mut bytes[middle..middle + 64] {
        *b = b.wrapping_mul(31).wrapping_add(7);
    }
    std::fs::write(&bad, bytes).unwrap();
    let report = run_with_bad(dir.path(), &bad);
    assert!(
        reasons(&report).iter().all(|r| matches!(
            r,
            Skip::Corrupt { .. } | Skip::Truncated { .. } | Skip::Unreadable { .. }
        )),
        "{}",
        problem_text(&report)
    );
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_tree(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

fn bridge_copy(dir: &Path) -> (PathBuf, PathBuf) {
    let fixture = grifdata_testdata::path(
        "bridge_raw/bridge_data_v2/fixture_toykitchen1/put_cup_in_sink/01/2024-03-05_10-15-30",
    );
    let root = dir.join("bridge");
    let dated = root.join("coll/env1/task/00/2024-03-05_10-15-30");
    copy_tree(&fixture, &dated);
    (root, dated.join("raw/traj_group0/traj1"))
}

#[test]
fn a_trajectory_with_fewer_images_than_states_is_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let (root, traj1) = bridge_copy(dir.path());
    std::fs::remove_file(traj1.join("images0/im_13.jpg")).unwrap();
    let report = ingest(&options(vec![root], &dir.path().join("ds")), &Silent).unwrap();
    assert_eq!(report.new_episodes, 1);
    assert!(
        matches!(
            reasons(&report).as_slice(),
            [Skip::Incomplete { detail }] if detail == "images0/ holds 13 images but obs_dict.pkl has 14 states"
        ),
        "{}",
        problem_text(&report)
    );
    assert_eq!(report.problems[0].file, traj1);
}

#[test]
fn a_pickle_that_names_a_foreign_global_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (root, traj1) = bridge_copy(dir.path());
    // protocol 2: os.system("echo owned") -- must never run.
    let evil = b"\x80\x02cos\nsystem\nq\x00X\n\x00\x00\x00echo ownedq\x01\x85q\x02Rq\x03.";
    std::fs::write(traj1.join("obs_dict.pkl"), evil).unwrap();
    let report = ingest(&options(vec![root], &dir.path().join("ds")), &Silent).unwrap();
    assert_eq!(report.new_episodes, 1);
    assert!(
        matches!(
            reasons(&report).as_slice(),
            [Skip::Pickle(PickleError::ForbiddenGlobal { module, name })] if module == "os" && name == "system"
        ),
        "{}",
        problem_text(&report)
    );
    assert!(
        report.problems[0].fix().contains("re-save it"),
        "the fix fits the cause: {}",
        report.problems[0]
    );
}

#[test]
fn bridge_latency_fix_applies_to_old_folders() {
    let dir = tempfile::tempdir().unwrap();
    let (root, _) = bridge_copy(dir.path());
    let old = root.join("coll/env1/task/00/2021-01-01_00-00-00");
    std::fs::rename(root.join("coll/env1/task/00/2024-03-05_10-15-30"), &old).unwrap();
    let out = dir.path().join("ds");
    let report = ingest(&options(vec![root], &out), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{}", problem_text(&report));
    let m = Manifest::read(&out).unwrap().unwrap();
    // T = 16 and 14, minus the dropped first observation.
    let lengths: Vec<u64> = m.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [15, 13]);
}

#[test]
fn a_trajectory_re_saved_by_numpy_2_with_protocol_5_ingests_to_the_same_data() {
    let dir = tempfile::tempdir().unwrap();
    let (root, _) = bridge_copy(dir.path());
    let before = dir.path().join("ds-numpy1");
    let report = ingest(&options(vec![root.clone()], &before), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{}", problem_text(&report));
    // traj0's pickles as numpy 2.4 writes them with protocol 5 (_frombuffer, BYTEARRAY8).
    let traj0 = root.join("coll/env1/task/00/2024-03-05_10-15-30/raw/traj_group0/traj0");
    let resaved = grifdata_testdata::path("pickles/numpy2_protocol5_traj0");
    for name in ["obs_dict.pkl", "policy_out.pkl", "agent_data.pkl"] {
        std::fs::copy(resaved.join(name), traj0.join(name)).unwrap();
    }
    let after = dir.path().join("ds-numpy2");
    let report = ingest(&options(vec![root], &after), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{}", problem_text(&report));
    assert_eq!(report.new_episodes, 2);
    let data = "data/chunk-000/file-000.parquet";
    assert_eq!(
        std::fs::read(before.join(data)).unwrap(),
        std::fs::read(after.join(data)).unwrap(),
        "the same states, actions and frames"
    );
}

/// Collects the lines a run prints.
#[derive(Default)]
pub(crate) struct Lines(pub(crate) std::sync::Mutex<Vec<String>>);

impl grifdata_format::Progress for Lines {
    fn line(&self, text: &str) {
        self.0.lock().unwrap().push(text.to_owned());
    }
}

impl grifdata_ingest::Events for Lines {}

/// Ingests one log; returns the episode's tasks and the printed lines.
fn tasks_and_lines(
    dir: &Path,
    log: &Log,
    recipe: Option<grifdata_ingest::Recipe>,
) -> (Vec<String>, String) {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("log.mcap");
    log.write(&path);
    let out = dir.join("ds");
    let mut opts = options(vec![path], &out);
    opts.recipe = recipe;
    let lines = Lines::default();
    let report = ingest(&opts, &lines).unwrap();
    assert_eq!(report.new_episodes, 1, "{}", problem_text(&report));
    let episodes = grifdata_format::reader::read_episodes(&out).unwrap();
    let text = lines.0.lock().unwrap().join("\n");
    (episodes[0].tasks.clone(), text)
}

#[test]
fn an_instruction_in_mcap_metadata_labels_the_episode_and_says_where_it_came_from() {
    let dir = tempfile::tempdir().unwrap();
    let mut log = Log::new(3);
    log.instruction = None;
    log.metadata = vec![
        ("robot", vec![("name", "widowx")]),
        (
            "episode",
            vec![("Language_Instruction", "put the cup in the sink")],
        ),
    ];
    let (tasks, lines) = tasks_and_lines(dir.path(), &log, None);
    assert_eq!(tasks, vec!["put the cup in the sink".to_owned()]);
    assert!(
        lines.contains("instructions from metadata record 'episode', key 'Language_Instruction'"),
        "{lines}"
    );
}

#[test]
fn a_recipe_names_the_metadata_record_and_key_of_the_instruction() {
    let dir = tempfile::tempdir().unwrap();
    let mut log = Log::new(3);
    log.instruction = None;
    log.metadata = vec![
        ("other", vec![("goal", "not this one")]),
        (
            "meta",
            vec![("goal", "open the drawer"), ("task", "a task name")],
        ),
    ];
    let mut recipe = grifdata_ingest::Recipe::default();
    recipe.mcap.instruction.metadata_key = Some("goal".into());
    recipe.mcap.instruction.metadata_record = Some("meta".into());
    let (tasks, lines) = tasks_and_lines(dir.path(), &log, Some(recipe));
    assert_eq!(tasks, vec!["open the drawer".to_owned()]);
    assert!(lines.contains("record 'meta', key 'goal'"), "{lines}");
}

#[test]
fn text_metadata_that_is_not_used_is_said_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut log = Log::new(3);
    log.instruction = None;
    log.metadata = vec![(
        "episode",
        vec![("description", "wipe the table"), ("scene", "kitchen")],
    )];
    let (tasks, lines) = tasks_and_lines(dir.path(), &log, None);
    assert!(tasks.iter().all(String::is_empty), "unlabeled: {tasks:?}");
    assert!(
        lines
            .contains("no instruction found, but its metadata has text under episode/description;"),
        "{lines}"
    );
    assert!(!lines.contains("episode/scene"), "{lines}");
    // With the instruction on its topic, the topic wins and says so.
    let (tasks, lines) = tasks_and_lines(&dir.path().join("b"), &Log::new(3), None);
    assert_eq!(tasks, vec!["push the block left".to_owned()]);
    assert!(
        lines.contains("instructions from topic /task/instruction"),
        "{lines}"
    );
}

#[test]
fn a_recorded_action_array_is_the_action_not_state_deltas() {
    let dir = tempfile::tempdir().unwrap();
    let mut log = Log::new(3);
    let labels = vec!["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"];
    log.action_array = Some(labels.clone());
    let (_, lines) = tasks_and_lines(dir.path(), &log, None);
    assert!(
        lines.contains("action (recorded commands) /action"),
        "{lines}"
    );
    let out = dir.path().join("ds");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/info.json")).unwrap())
            .unwrap();
    let names: Vec<&str> = info["features"]["action"]["names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(names, labels, "the layout's labels name the action");
    // The commanded values themselves: dz is 0.03 and up, where state deltas would be 0.
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/stats.json")).unwrap())
            .unwrap();
    let max = stats["action"]["max"].as_array().unwrap();
    // (The log writes v * (1 + k / 100) at tick k, 15 ticks.)
    let at = |i: usize| max[i].as_f64().unwrap();
    assert!(at(2) > 0.03 && at(2) < 0.035, "{max:?}");
    assert!(at(6) > 1.1 && at(6) < 1.15, "{max:?}");
    // Without it, the twist command is the action; with neither, state deltas, said so.
    let (_, lines) = tasks_and_lines(&dir.path().join("twist"), &Log::new(3), None);
    assert!(
        lines.contains("action (recorded commands) /cmd_twist + /gripper_cmd"),
        "{lines}"
    );
}

/// Each episode's first stored frame of camera 0, in episode order.
pub(crate) fn first_frames(out: &Path) -> Vec<image::RgbImage> {
    use arrow_array::cast::AsArray;
    let dataset = Dataset::open(out).unwrap();
    let mut frames = std::collections::BTreeMap::new();
    for file in dataset.data_files().unwrap() {
        for batch in dataset.frames(&file, 512).unwrap() {
            let batch = batch.unwrap();
            let episodes = batch
                .column_by_name("episode_index")
                .unwrap()
                .as_primitive::<arrow_array::types::Int64Type>()
                .clone();
            let images = batch.column_by_name("observation.images.image_0").unwrap();
            let bytes = images.as_struct().column(0).as_binary::<i32>().clone();
            for row in 0..batch.num_rows() {
                frames.entry(episodes.value(row)).or_insert_with(|| {
                    image::load_from_memory(bytes.value(row))
                        .unwrap()
                        .into_rgb8()
                });
            }
        }
    }
    frames.into_values().collect()
}

/// The mean colour of the first stored frame of every episode, in episode order.
fn first_frame_colours(out: &Path) -> Vec<[f64; 3]> {
    first_frames(out)
        .iter()
        .map(|rgb| {
            let n = f64::from(rgb.width() * rgb.height());
            let mut sum = [0.0; 3];
            for p in rgb.pixels() {
                for (total, value) in sum.iter_mut().zip(p.0) {
                    *total += f64::from(value) / n;
                }
            }
            sum
        })
        .collect()
}

#[test]
fn one_and_two_camera_logs_keep_every_episode_in_any_order() {
    let dir = tempfile::tempdir().unwrap();
    let one = dir.path().join("one.mcap");
    Log::new(2).write(&one);
    let two = dir.path().join("two.mcap");
    let mut log = Log::new(2);
    // Sorted by topic, the wrist camera comes first: matching by position would store it.
    log.extra_cameras = vec!["/a_wrist/image/compressed"];
    log.instruction = Some("pick up the block");
    log.write(&two);
    for (k, order) in [[&one, &two], [&two, &one]].iter().enumerate() {
        let out = dir.path().join(format!("ds{k}"));
        let lines = CollectLines::default();
        let report = ingest(
            &options(order.iter().map(|p| (*p).clone()).collect(), &out),
            &lines,
        )
        .unwrap();
        assert_eq!(report.new_episodes, 2, "{}", problem_text(&report));
        assert!(report.problems.is_empty(), "{}", problem_text(&report));
        let text = lines.0.into_inner().unwrap().join("\n");
        assert!(
            text.contains("cameras not ingested (not in every source): /a_wrist/image/compressed in 1 source(s)"),
            "{text}"
        );
        let dataset = Dataset::open(&out).unwrap();
        assert!(
            dataset
                .info
                .features
                .contains_key("observation.images.image_0")
        );
        assert!(
            !dataset
                .info
                .features
                .contains_key("observation.images.image_1")
        );
        // The stored camera is the shared one in both episodes, not the blue wrist camera.
        for colour in first_frame_colours(&out) {
            assert!(
                colour[2] < colour[0] + 60.0,
                "a blue frame was stored: {colour:?}"
            );
        }
    }
}

#[test]
fn a_state_of_another_width_is_refused_by_name_in_any_order() {
    let dir = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    for (name, joints, instruction) in [
        ("a7.mcap", 7, "push the block left"),
        ("b6.mcap", 6, "push the block left"),
        ("c7.mcap", 7, "push the block right"),
    ] {
        let path = dir.path().join(name);
        let mut log = Log::new(2);
        log.joints = Some(joints);
        log.instruction = Some(instruction);
        log.write(&path);
        paths.push(path);
    }
    for (k, order) in [paths.clone(), paths.iter().rev().cloned().collect()]
        .into_iter()
        .enumerate()
    {
        let out = dir.path().join(format!("ds{k}"));
        let report = ingest(&options(order, &out), &Silent).unwrap();
        assert_eq!(report.new_episodes, 2, "{}", problem_text(&report));
        assert_eq!(report.problems.len(), 1, "{}", problem_text(&report));
        let p = &report.problems[0];
        assert!(p.file.ends_with("b6.mcap"), "{p}");
        assert!(
            matches!(
                &p.reason,
                Skip::WidthMismatch {
                    what: "state",
                    got: 7,
                    want: 8,
                    ..
                }
            ),
            "{p}"
        );
        assert!(p.fix().contains("recipe"), "{p}");
        // Every source read is accounted to a mapping: the two 7-joint logs share one.
        assert_eq!(
            report
                .mappings
                .iter()
                .map(|m| m.sources)
                .collect::<Vec<_>>(),
            [2]
        );
    }
}

#[test]
fn a_log_without_a_named_camera_is_refused_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let one = dir.path().join("one.mcap");
    Log::new(2).write(&one);
    let two = dir.path().join("two.mcap");
    let mut log = Log::new(2);
    log.extra_cameras = vec!["/wrist/image/compressed"];
    log.write(&two);
    let mut opts = options(vec![one.clone(), two], &dir.path().join("ds"));
    opts.cameras = vec![
        "/camera/image/compressed".into(),
        "/wrist/image/compressed".into(),
    ];
    let report = ingest(&opts, &Silent).unwrap();
    assert_eq!(report.new_episodes, 1, "{}", problem_text(&report));
    let p = &report.problems[0];
    assert_eq!(p.file, one);
    assert!(
        matches!(&p.reason, Skip::MissingCamera { camera, identity, .. }
            if camera == "image_1" && identity == "/wrist/image/compressed"),
        "{p}"
    );
    assert!(
        p.fix().contains("name only cameras every source has"),
        "{p}"
    );
    let dataset = Dataset::open(&dir.path().join("ds")).unwrap();
    assert!(
        dataset
            .info
            .features
            .contains_key("observation.images.image_1")
    );
}

/// Keeps the lines a run prints.
#[derive(Default)]
struct CollectLines(std::sync::Mutex<Vec<String>>);

impl grifdata_format::Progress for CollectLines {
    fn line(&self, text: &str) {
        self.0.lock().unwrap().push(text.to_owned());
    }
}

impl grifdata_ingest::Events for CollectLines {}

#[test]
fn no_complete_tick_names_each_streams_span() {
    // The camera's frames all lie 1.23 s before the first state sample (a recorder that
    // started the state late): the message gives each stream's first and last stamp and the
    // span the ticks were taken from, so a log problem shows as one.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("late_state.mcap");
    let mut log = Log::new(2);
    log.pose = (0..100).map(|k| 3130 * MS + k * 20 * MS).collect();
    log.write(&bad);
    let report = run_with_bad(dir.path(), &bad);
    let [Skip::NoCompleteTick { ticks_s, streams }] = reasons(&report).as_slice() else {
        panic!("{}", problem_text(&report));
    };
    assert!((ticks_s.1 - 1.8).abs() < 1e-9, "{ticks_s:?}");
    let span = |topic: &str| {
        streams
            .iter()
            .find(|s| s.topic == topic)
            .and_then(|s| s.seconds)
            .unwrap()
    };
    let (first, last) = span("/camera/image/compressed");
    assert!(first.abs() < 1e-9 && (last - 1.9).abs() < 1e-9);
    let (first, _) = span("/eef_pose");
    assert!((first - 3.13).abs() < 1e-9, "{first}");
    let text = problem_text(&report);
    assert!(
        text.contains("the ticks span 0.000..1.800 s") && text.contains("/eef_pose 3.130..5.110 s"),
        "{text}"
    );
}

/// Every stored frame of the first camera, in the order of the data files and rows.
pub(crate) fn stored_frames(out: &Path) -> Vec<Vec<u8>> {
    use arrow_array::Array;
    use arrow_array::cast::AsArray;
    let dataset = grifdata_format::reader::Dataset::open(out).unwrap();
    let mut frames = Vec::new();
    for file in dataset.data_files().unwrap() {
        for batch in dataset.frames(&file, 64).unwrap() {
            let batch = batch.unwrap();
            let schema = batch.schema();
            let (index, _) = schema
                .fields()
                .iter()
                .enumerate()
                .find(|(_, f)| f.name().starts_with("observation.images."))
                .unwrap();
            let images = batch
                .column(index)
                .as_struct()
                .column(0)
                .as_binary::<i32>()
                .clone();
            frames.extend((0..images.len()).map(|i| images.value(i).to_vec()));
        }
    }
    frames
}

/// A Bridge frame cut at 60% of its scan goes the way of every undecodable frame, on
/// whichever decoder this process uses (`GRIFDATA_JPEG_DECODER=rust` for the pure-Rust
/// one): it is reported with its file, counted as a dropped message (exit 3), and its tick
/// stores the previous frame, not a half-grey one.
#[test]
fn a_frame_cut_short_is_reported_and_its_tick_keeps_the_previous_frame() {
    use grifdata_ingest::jpeg::{Decoder, JpegError};
    let dir = tempfile::tempdir().unwrap();
    let (root, traj1) = bridge_copy(dir.path());
    let clean = dir.path().join("clean");
    let report = ingest(&options(vec![root.clone()], &clean), &Silent).unwrap();
    assert!(report.problems.is_empty(), "{}", problem_text(&report));
    let victim = traj1.join("images0/im_6.jpg");
    let bytes = std::fs::read(&victim).unwrap();
    let (scan, end) = crate::decoders::scan_span(&bytes);
    std::fs::write(&victim, &bytes[..scan + (end - scan) * 6 / 10]).unwrap();
    let cut = dir.path().join("cut");
    let report = ingest(&options(vec![root], &cut), &Silent).unwrap();
    assert_eq!(report.new_episodes, 2, "{}", problem_text(&report));
    assert_eq!(
        (report.skipped_messages, report.skipped_episodes),
        (1, 0),
        "{}",
        problem_text(&report)
    );
    let [problem] = report.problems.as_slice() else {
        panic!("{}", problem_text(&report))
    };
    assert!(
        matches!(
            &problem.reason,
            Skip::UndecodableFrame {
                cause: FrameError::Jpeg(JpegError::Truncated { decoder, len, .. })
            } if *decoder == Decoder::active() && *len == scan + (end - scan) * 6 / 10
        ),
        "{problem}"
    );
    assert_eq!(problem.file, traj1);
    assert_eq!(problem.record, "images0/im_6.jpg");
    assert!(!problem.episode_skipped);
    assert!(
        problem.fix().contains("reuses the previous frame"),
        "{problem}"
    );
    assert!(valid_dataset(&cut));
    // The stored frames: the same as the clean run's but at one tick, which repeats the
    // frame before it.
    let (before, after) = (stored_frames(&clean), stored_frames(&cut));
    assert_eq!(before.len(), after.len());
    let changed: Vec<usize> = (0..before.len())
        .filter(|&i| before[i] != after[i])
        .collect();
    let [tick] = changed.as_slice() else {
        panic!("frames {changed:?} differ from the clean run")
    };
    assert!(*tick > 0);
    assert_eq!(after[*tick], after[tick - 1]);
    let decoded = |b: &[u8]| image::load_from_memory(b).unwrap().into_rgb8().into_raw();
    assert_eq!(decoded(&after[*tick]), decoded(&after[tick - 1]));
    assert_ne!(decoded(&after[*tick]), decoded(&before[*tick]));
}

fn valid_dataset(out: &Path) -> bool {
    validate(out).unwrap().is_valid()
}
