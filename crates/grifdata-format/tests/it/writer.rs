//! The writer's guarantees: round trip, file rollover, crash safety, locking, replacing.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use std::path::Path;

use arrow_array::cast::AsArray;

use grifdata_format::{
    CameraSpec, Dataset, DatasetConfig, DatasetWriter, ExistingOutput, FormatError, ImageCodec,
    SourceFormat, SourceRecord, content_hash, sample, validate,
};

fn config() -> DatasetConfig {
    DatasetConfig::new(
        5,
        vec![CameraSpec {
            name: "front".into(),
            width_px: 32,
            height_px: 24,
        }],
    )
}

fn source() -> SourceRecord {
    SourceRecord {
        path: "sample".into(),
        content_hash: content_hash(b"grifdata sample"),
        size_bytes: 0,
        format: SourceFormat::Generated,
        order: None,
    }
}

fn write(path: &Path, config: DatasetConfig, episodes: u64, frames: u64, codec: ImageCodec) {
    let cameras: Vec<(u32, u32)> = config
        .cameras
        .iter()
        .map(|c| (c.width_px, c.height_px))
        .collect();
    let mut writer = DatasetWriter::create(path, config, ExistingOutput::Refuse).unwrap();
    let src = writer.add_source(&source()).unwrap();
    for e in 0..episodes {
        let instruction = (e % 2 == 0).then_some("stack the blocks");
        writer
            .write_episode(&sample::episode(e, frames, &cameras, codec, src, instruction).unwrap())
            .unwrap();
    }
    writer.finish().unwrap();
}

#[test]
fn round_trip_keeps_everything() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    write(&path, config(), 5, 6, ImageCodec::Png);
    let dataset = Dataset::open(&path).unwrap();
    assert_eq!(dataset.info.total_episodes, 5);
    assert_eq!(dataset.info.total_frames, 30);
    assert_eq!(
        dataset.tasks,
        vec!["stack the blocks".to_owned(), String::new()]
    );
    assert_eq!(dataset.episodes[3].dataset_from_index, 18);
    assert_eq!(dataset.episodes[3].tasks, vec![String::new()]);
    let manifest = dataset.manifest.as_ref().unwrap();
    assert_eq!(manifest.episodes.len(), 5);
    assert_eq!(manifest.episodes[1].provenance.instruction, None);
    assert_eq!(
        manifest.sources[0].content_hash,
        content_hash(b"grifdata sample")
    );
    let report = validate(&path).unwrap();
    assert!(report.is_valid(), "{:?}", report.problems);
    assert_eq!(report.images, 30);
    // PNG is lossless: the frame read back equals the frame written.
    let file = &dataset.data_files().unwrap()[0];
    let batch = dataset.frames(file, 64).unwrap().next().unwrap().unwrap();
    let bytes = batch
        .column(0)
        .as_struct()
        .column(0)
        .as_binary::<i32>()
        .value(7)
        .to_vec();
    let decoded = grifdata_format::decode_rgb(&bytes).unwrap();
    assert_eq!(decoded.as_raw(), &sample::frame_pixels(1, 1, 32, 24));
    // No temporary leftovers next to the dataset.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["ds".to_owned()]);
}

#[test]
fn same_input_gives_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["a", "b"] {
        write(
            &dir.path().join(name),
            config(),
            4,
            5,
            ImageCodec::Jpeg { quality: 80 },
        );
    }
    for file in [
        "data/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
    ] {
        let a = std::fs::read(dir.path().join("a").join(file)).unwrap();
        let b = std::fs::read(dir.path().join("b").join(file)).unwrap();
        assert!(a == b, "{file} differs between two identical writes");
    }
}

#[test]
fn data_files_roll_over_at_the_size_limit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    let mut config = config();
    config.data_file_size_mb = 1;
    config.chunks_size = 2;
    config.cameras[0].width_px = 160;
    config.cameras[0].height_px = 120;
    // PNG frames of a few kB: 1 MB takes a few hundred frames.
    write(&path, config, 24, 40, ImageCodec::Jpeg { quality: 100 });
    let dataset = Dataset::open(&path).unwrap();
    let files = dataset.data_files().unwrap();
    let sizes: Vec<u64> = files
        .iter()
        .map(|f| std::fs::metadata(f).unwrap().len())
        .collect();
    assert!(files.len() >= 2, "{files:?} {sizes:?}");
    // chunks_size 2: the third file opens chunk 1.
    if files.len() >= 3 {
        assert!(
            files[2].ends_with("data/chunk-001/file-000.parquet"),
            "{files:?}"
        );
    }
    for file in &files {
        // An episode is never split, so a file passes the limit by at most one episode.
        assert!(std::fs::metadata(file).unwrap().len() < 1_500_000);
    }
    assert!(
        dataset
            .episodes
            .iter()
            .any(|e| e.data_file_index == 1 || e.data_chunk_index == 1)
    );
    let report = validate(&path).unwrap();
    assert!(report.is_valid(), "{:?}", report.problems);
}

#[test]
fn a_killed_writer_leaves_no_dataset_and_the_next_one_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    let mut writer = DatasetWriter::create(&path, config(), ExistingOutput::Refuse).unwrap();
    let src = writer.add_source(&source()).unwrap();
    writer
        .write_episode(&sample::episode(0, 3, &[(32, 24)], ImageCodec::Png, src, None).unwrap())
        .unwrap();
    // A SIGKILL runs no destructor: forget the writer to leave what a killed process leaves.
    std::mem::forget(writer);
    assert!(!path.exists());
    let error = Dataset::open(&path).unwrap_err();
    assert!(matches!(error, FormatError::Incomplete { .. }), "{error}");
    assert!(error.to_string().contains("rerun the command"), "{error}");
    let staging = dir.path().join(".ds.grif-tmp");
    assert!(matches!(
        validate(&staging).unwrap_err(),
        FormatError::Incomplete { .. }
    ));
    // The forgotten writer still holds its lock in this process; a real kill releases it.
    let _ = std::fs::remove_file(dir.path().join(".ds.grif-lock"));
    write(&path, config(), 2, 3, ImageCodec::Png);
    assert!(validate(&path).unwrap().is_valid());
    assert!(!staging.exists());
}

#[test]
fn a_second_writer_is_locked_out() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    let first = DatasetWriter::create(&path, config(), ExistingOutput::Refuse).unwrap();
    let error = DatasetWriter::create(&path, config(), ExistingOutput::Replace)
        .err()
        .unwrap();
    assert!(matches!(error, FormatError::Locked { .. }), "{error}");
    drop(first);
    assert!(!path.exists(), "an abandoned writer leaves nothing");
    assert!(DatasetWriter::create(&path, config(), ExistingOutput::Refuse).is_ok());
}

#[test]
fn existing_output_is_kept_unless_replace_is_asked() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    write(&path, config(), 2, 3, ImageCodec::Png);
    let error = DatasetWriter::create(&path, config(), ExistingOutput::Refuse)
        .err()
        .unwrap();
    assert!(matches!(error, FormatError::Exists { .. }));
    // A replacing writer that fails midway leaves the old dataset intact.
    {
        let mut writer = DatasetWriter::create(&path, config(), ExistingOutput::Replace).unwrap();
        let src = writer.add_source(&source()).unwrap();
        let mut bad = sample::episode(0, 3, &[(32, 24)], ImageCodec::Png, src, None).unwrap();
        bad.actions.pop();
        let error = writer.write_episode(&bad).unwrap_err();
        assert!(
            error.to_string().contains("20 action values for 3 frames"),
            "{error}"
        );
    }
    assert_eq!(Dataset::open(&path).unwrap().info.total_episodes, 2);
    let mut writer = DatasetWriter::create(&path, config(), ExistingOutput::Replace).unwrap();
    let src = writer.add_source(&source()).unwrap();
    writer
        .write_episode(&sample::episode(0, 4, &[(32, 24)], ImageCodec::Png, src, None).unwrap())
        .unwrap();
    writer.finish().unwrap();
    assert_eq!(Dataset::open(&path).unwrap().info.total_frames, 4);
}

#[test]
fn inconsistent_episodes_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let mut writer =
        DatasetWriter::create(&dir.path().join("ds"), config(), ExistingOutput::Refuse).unwrap();
    let src = writer.add_source(&source()).unwrap();
    let mut episode = sample::episode(0, 3, &[(32, 24)], ImageCodec::Png, src, None).unwrap();
    episode.images[0].pop();
    let error = writer.write_episode(&episode).unwrap_err().to_string();
    assert!(
        error.contains("camera front has 2 frames, the state has 3"),
        "{error}"
    );
    let mut episode = sample::episode(0, 3, &[(16, 16)], ImageCodec::Png, src, None).unwrap();
    episode.meta.episode_id = "abc".into();
    let error = writer.write_episode(&episode).unwrap_err().to_string();
    assert!(
        error.contains("episode abc") && error.contains("16x16, the dataset declares 32x24"),
        "{error}"
    );
    let mut episode = sample::episode(0, 3, &[(32, 24)], ImageCodec::Png, src, None).unwrap();
    episode.states[4] = f32::NAN;
    assert!(
        writer
            .write_episode(&episode)
            .unwrap_err()
            .to_string()
            .contains("NaN")
    );
    let episode = sample::episode(0, 3, &[(32, 24)], ImageCodec::Png, 7, None).unwrap();
    assert!(
        writer
            .write_episode(&episode)
            .unwrap_err()
            .to_string()
            .contains("never added")
    );
}

#[test]
fn append_extends_a_dataset_and_keeps_it_valid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    write(&path, config(), 3, 4, ImageCodec::Jpeg { quality: 85 });
    let before = Dataset::open(&path).unwrap();
    let first_data_file = before.data_files().unwrap()[0].clone();
    let first_bytes = std::fs::read(&first_data_file).unwrap();

    let mut writer = DatasetWriter::append(&path).unwrap();
    assert_eq!(writer.episodes_written(), 3);
    let other = SourceRecord {
        path: "more".into(),
        content_hash: content_hash(b"more"),
        ..source()
    };
    let src = writer.add_source(&other).unwrap();
    assert_eq!(src, 1, "the existing source keeps index 0");
    let cameras = [(32, 24)];
    for e in 10..12 {
        let codec = ImageCodec::Jpeg { quality: 85 };
        let instruction = (e == 10).then_some("open the drawer");
        writer
            .write_episode(&sample::episode(e, 5, &cameras, codec, src, instruction).unwrap())
            .unwrap();
    }
    // Until finish, the old version is what readers see.
    assert_eq!(Dataset::open(&path).unwrap().info.total_episodes, 3);
    let summary = writer.finish().unwrap();
    assert_eq!((summary.episodes, summary.frames), (5, 22));

    let after = Dataset::open(&path).unwrap();
    assert_eq!(after.info.total_episodes, 5);
    assert_eq!(after.tasks[..2], before.tasks[..]);
    assert!(after.tasks.contains(&"open the drawer".to_owned()));
    assert_eq!(
        after.data_files().unwrap().len(),
        2,
        "new episodes go to a new file"
    );
    assert_eq!(std::fs::read(&first_data_file).unwrap(), first_bytes);
    let manifest = after.manifest.unwrap();
    assert_eq!(manifest.sources.len(), 2);
    assert_eq!(manifest.episodes.len(), 5);
    assert_eq!(manifest.episodes[4].provenance.source, 1);
    let report = validate(&path).unwrap();
    assert!(report.is_valid(), "{report:?}");
}

#[test]
fn append_refuses_a_dataset_from_another_tool() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ds");
    write(&path, config(), 1, 3, ImageCodec::Png);
    std::fs::remove_file(path.join("meta/grif/manifest.json")).unwrap();
    let error = DatasetWriter::append(&path).err().unwrap().to_string();
    assert!(error.contains("manifest"), "{error}");
}
