//! Writer throughput and memory: frames/s and peak RSS at two dataset sizes.
//!
//! `cargo bench -p grifdata-format --bench write` (options: `--frames 10000,100000`).
//! Each size runs in its own child process so that its peak RSS (`VmHWM`) is its own. Frames
//! are one 128x128 JPEG camera plus 7-D state and action, 40 frames per episode; JPEGs are
//! encoded once up front, because encoding belongs to the producer (ingest), not the writer.
//! The same run writes the same frames with pyarrow, the way lerobot does
//! (`bench/write_peer.py`, run with `GRIFDATA_PYTHON` or the interop test venv), and prints
//! grifdata's frames/s over the peer's.
#![allow(
    clippy::print_stdout,
    clippy::unwrap_used,
    missing_docs,
    reason = "benchmark binary"
)]

use std::time::Instant;

use grifdata_format::{
    CameraSpec, DatasetConfig, DatasetWriter, EncodedImage, ExistingOutput, ImageCodec,
    SourceFormat, SourceRecord, content_hash, sample,
};

const FRAMES_PER_EPISODE: u64 = 40;

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn frame_pool() -> Vec<EncodedImage> {
    (0..64)
        .map(|i| {
            let mut rgb = sample::frame_pixels(i / 8, i % 8, 128, 128);
            // Sensor-like noise so JPEG sizes resemble camera frames, not flat renders.
            let mut state = 0x9E37_79B9_u32.wrapping_mul(i as u32 + 1);
            for px in &mut rgb {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                *px = px.saturating_add((state % 24) as u8);
            }
            EncodedImage::encode_rgb(&rgb, 128, 128, ImageCodec::Jpeg { quality: 90 }).unwrap()
        })
        .collect()
}

fn child(frames: u64) {
    let pool = frame_pool();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bench");
    let camera = CameraSpec {
        name: "cam0".into(),
        width_px: 128,
        height_px: 128,
    };
    let episodes = frames / FRAMES_PER_EPISODE;

    let started = Instant::now();
    let mut writer = DatasetWriter::create(
        &path,
        DatasetConfig::new(5, vec![camera]),
        ExistingOutput::Refuse,
    )
    .unwrap();
    let source = writer
        .add_source(&SourceRecord {
            path: "bench".into(),
            content_hash: content_hash(b"bench"),
            size_bytes: 0,
            format: SourceFormat::Generated,
            order: None,
        })
        .unwrap();
    let mut bytes = 0_u64;
    for e in 0..episodes {
        let mut episode = sample::episode(
            e,
            0,
            &[],
            ImageCodec::Png,
            source,
            (e % 8 == 0).then_some("open the drawer"),
        )
        .unwrap();
        let n = FRAMES_PER_EPISODE as usize;
        episode.states = (0..n * 7).map(|i| (i as f32 * 0.01).sin()).collect();
        episode.actions = episode.states.iter().map(|v| v * 0.5).collect();
        let frames: Vec<EncodedImage> = (0..n)
            .map(|f| pool[(e as usize * n + f) % 64].clone())
            .collect();
        bytes += frames.iter().map(|f| f.bytes.len() as u64).sum::<u64>();
        episode.images = vec![frames];
        writer.write_episode(&episode).unwrap();
    }
    let summary = writer.finish().unwrap();
    let secs = started.elapsed().as_secs_f64();
    let on_disk = grifdata_format::reader::directory_size(&path).unwrap();
    println!(
        "frames={} episodes={} data_files={} write_secs={secs:.2} frames_per_sec={:.0} image_MB_per_sec={:.1} on_disk_MB={:.1} peak_rss_MB={:.1}",
        summary.frames,
        summary.episodes,
        summary.data_files,
        summary.frames as f64 / secs,
        bytes as f64 / 1e6 / secs,
        on_disk as f64 / 1e6,
        peak_rss_mb(),
    );
}

fn python() -> Option<std::path::PathBuf> {
    if let Some(p) = std::env::var_os("GRIFDATA_PYTHON") {
        return Some(p.into());
    }
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../target/tmp/interop-venv/bin/python");
    venv.exists().then_some(venv)
}

fn peer(frames: u64) -> Option<f64> {
    let python = python()?;
    let dir = tempfile::tempdir().unwrap();
    let pool_dir = dir.path().join("pool");
    std::fs::create_dir_all(&pool_dir).unwrap();
    for (i, image) in frame_pool().iter().enumerate() {
        std::fs::write(pool_dir.join(format!("{i:03}.jpg")), &image.bytes).unwrap();
    }
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench/write_peer.py");
    let output = std::process::Command::new(python)
        .arg(script)
        .arg(&pool_dir)
        .arg(frames.to_string())
        .arg(dir.path().join("out"))
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&output.stdout).into_owned();
    print!("{text}");
    text.split_whitespace()
        .find_map(|w| w.strip_prefix("peer_frames_per_sec="))
        .and_then(|v| v.parse().ok())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--child") {
        child(args[i + 1].parse().unwrap());
        return;
    }
    let sizes = args
        .iter()
        .position(|a| a == "--frames")
        .map_or_else(|| "10000,100000".to_owned(), |i| args[i + 1].clone());
    println!(
        "grifdata-format writer benchmark: 1 camera 128x128 JPEG q90 + 7-D state/action, {FRAMES_PER_EPISODE} frames/episode"
    );
    for size in sizes.split(',') {
        let output = std::process::Command::new(&args[0])
            .args(["--child", size])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&output.stdout).into_owned();
        print!("{text}");
        if !output.status.success() {
            println!("child failed: {}", String::from_utf8_lossy(&output.stderr));
        }
        let ours: Option<f64> = text
            .split_whitespace()
            .find_map(|w| w.strip_prefix("frames_per_sec="))
            .and_then(|v| v.parse().ok());
        match (ours, peer(size.parse().unwrap())) {
            (Some(ours), Some(theirs)) => println!(
                "ratio grifdata/pyarrow frames_per_sec = {:.2}",
                ours / theirs
            ),
            _ => println!(
                "pyarrow peer not run: set GRIFDATA_PYTHON to a python with pyarrow (or run the interop tests once)"
            ),
        }
    }
}
