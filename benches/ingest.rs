//! Ingest throughput against its peers, side by side in one run.
//!
//! `cargo bench --bench ingest` (options: `--files 10 --jobs 2 --scale 5 --repeat 5
//! --sampling 420`; `--sampling 444` for camera frames without chroma subsampling).
//!
//! Input: `--files` one-episode ROS 2 MCAP logs of 20 s, a 15 Hz 640x480 `CompressedImage`
//! camera (noisy renders, JPEG q90 4:2:0 like a ROS camera's, about 40 kB a frame), 50 Hz pose,
//! 5 Hz twist and gripper commands; zstd chunks. 10 files = 3,000 camera frames, 1,000
//! frames at 5 Hz. Measured, at `--jobs` cores each:
//! - the ceiling: decode + resize + encode of exactly the frames ingest keeps, with the same
//!   code (`grifdata_ingest::frame::process`) on a thread pool, nothing else;
//! - `grifdata ingest` (the release binary, the whole job: hashing, MCAP, CDR, alignment,
//!   frames, Parquet, statistics, validate-ready metadata), with its peak RSS;
//! - the Python peer `bench/ingest_peer.py` (mcap + mcap-ros2-support + PIL draft + pyarrow),
//!   run with `GRIFDATA_PYTHON` or a venv made from `bench/requirements.txt`, and its own
//!   frame ceiling (PIL draft decode + LANCZOS + save of the kept frames only);
//! - `grifdata ingest` again on `--scale` times the input, to show peak RSS stays flat.
//!
//! `GRIFDATA_BENCH_KEEP=DIR` copies the 1x input to `DIR/x1` (to profile an ingest of it).
//! Every measurement runs with each JPEG decoder this build has (libjpeg-turbo when linked,
//! and the pure-Rust fallback). Rounds are interleaved (`--repeat`, 5): each round runs
//! every measurement once; the best and the median round of each are reported (a shared
//! 2-core VM's speed drifts by up to 1.5x over minutes), and all rounds are printed.
//! A second table times the frame pipelines alone (issue 20's table): Pillow with and
//! without draft, libjpeg-turbo at full size, 1/2 and 1/4 DCT scale, and the pure-Rust path.
#![allow(
    clippy::print_stdout,
    clippy::unwrap_used,
    clippy::too_many_lines,
    missing_docs,
    reason = "benchmark binary: one straight script"
)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use grifdata_format::EncodedImage;
use grifdata_ingest::ImageOptions;
use grifdata_ingest::frame::{FrameInput, decode_with, process_with, resize, resize_from};
use grifdata_ingest::jpeg::{Decoder, decode_into, encode_jpeg};
use rayon::prelude::*;

const T0: i64 = 1_715_000_000_000_000_000;
const SECONDS: i64 = 20;
const CAMERA_HZ: i64 = 15;
const POOL: usize = 300;

fn arg(args: &[String], name: &str, default: usize) -> usize {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A tabletop-like render with sensor noise, encoded as a camera would: JPEG q90 with 4:2:0
/// chroma subsampling (what `OpenCV`, `cv_bridge` and ROS `image_transport` write by default),
/// or 4:4:4 with `--sampling 444`.
fn camera_frame(k: usize, subsampled: bool) -> Vec<u8> {
    let (w, h) = (640_usize, 480_usize);
    let mut rgb = vec![0_u8; w * h * 3];
    let mut state = 0x2545_F491_u32.wrapping_mul(k as u32 + 7);
    let (cx, cy) = (
        120.0 + 400.0 * ((k as f64) * 0.021).sin().abs(),
        150.0 + 200.0 * ((k as f64) * 0.013).cos().abs(),
    );
    for y in 0..h {
        for x in 0..w {
            let table = [150.0 + 0.1 * y as f64, 120.0 + 0.05 * x as f64, 90.0];
            let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
            let object = d < 40.0;
            for c in 0..3 {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                let noise = f64::from(state % 13) - 6.0;
                let base = if object {
                    [200.0, 40.0, 40.0][c]
                } else {
                    table[c] + 20.0 * ((x / 40 + y / 40) % 2) as f64
                };
                rgb[(y * w + x) * 3 + c] = (base + noise).clamp(0.0, 255.0) as u8;
            }
        }
    }
    let mut out = Vec::new();
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, 90);
    encoder.set_sampling_factor(if subsampled {
        jpeg_encoder::SamplingFactor::F_2_2
    } else {
        jpeg_encoder::SamplingFactor::F_1_1
    });
    encoder
        .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    out
}

/// ROS 2 message definitions, concatenated the way rosbag2 stores them, so that readers that
/// decode from the schema text (mcap-ros2-support) can.
fn schema_text(root: &str, deps: &[&str]) -> Vec<u8> {
    let definition = |name: &str| -> &str {
        match name {
            "std_msgs/Header" => "builtin_interfaces/Time stamp\nstring frame_id\n",
            "builtin_interfaces/Time" => "int32 sec\nuint32 nanosec\n",
            "geometry_msgs/Pose" => "Point position\nQuaternion orientation\n",
            "geometry_msgs/Point" | "geometry_msgs/Vector3" => "float64 x\nfloat64 y\nfloat64 z\n",
            "geometry_msgs/Quaternion" => "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
            "geometry_msgs/Twist" => "Vector3 linear\nVector3 angular\n",
            _ => unreachable!("no definition for {name}"),
        }
    };
    let mut text = root.to_owned();
    for dep in deps {
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(dep);
        text.push('\n');
        text.push_str(definition(dep));
    }
    text.into_bytes()
}

fn cdr_header(out: &mut Vec<u8>, stamp: i64) {
    out.extend([0, 1, 0, 0]);
    out.extend(((stamp / 1_000_000_000) as u32).to_le_bytes());
    out.extend(((stamp % 1_000_000_000) as u32).to_le_bytes());
    let frame = b"camera_color_optical_frame\0";
    out.extend((frame.len() as u32).to_le_bytes());
    out.extend(frame);
}

fn align(out: &mut Vec<u8>, n: usize) {
    while !(out.len() - 4).is_multiple_of(n) {
        out.push(0);
    }
}

fn write_log(path: &Path, index: usize, pool: &[Vec<u8>]) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(4 << 20))
        .create(file)
        .unwrap();
    let none = BTreeMap::new();
    let header = ["std_msgs/Header", "builtin_interfaces/Time"];
    let image = schema_text(
        "std_msgs/Header header\nstring format\nuint8[] data\n",
        &header,
    );
    let pose = schema_text(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
        &[
            header[0],
            header[1],
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
        ],
    );
    let twist = schema_text(
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        &[
            header[0],
            header[1],
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ],
    );
    let s_img = w
        .add_schema("sensor_msgs/msg/CompressedImage", "ros2msg", &image)
        .unwrap();
    let s_pose = w
        .add_schema("geometry_msgs/msg/PoseStamped", "ros2msg", &pose)
        .unwrap();
    let s_twist = w
        .add_schema("geometry_msgs/msg/TwistStamped", "ros2msg", &twist)
        .unwrap();
    let s_f32 = w
        .add_schema("std_msgs/msg/Float32", "ros2msg", b"float32 data\n")
        .unwrap();
    let c_img = w
        .add_channel(s_img, "/camera/color/image_raw/compressed", "cdr", &none)
        .unwrap();
    let c_pose = w.add_channel(s_pose, "/eef_pose", "cdr", &none).unwrap();
    let c_twist = w.add_channel(s_twist, "/cmd_twist", "cdr", &none).unwrap();
    let c_grip = w.add_channel(s_f32, "/gripper_cmd", "cdr", &none).unwrap();
    let mut messages: Vec<(i64, u16, Vec<u8>)> = Vec::new();
    for k in 0..SECONDS * CAMERA_HZ {
        let stamp = T0 + k * 1_000_000_000 / CAMERA_HZ;
        let mut m = Vec::new();
        cdr_header(&mut m, stamp);
        align(&mut m, 4);
        m.extend(5_u32.to_le_bytes());
        m.extend(b"jpeg\0");
        align(&mut m, 4);
        let jpeg = &pool[(index * 37 + k as usize) % pool.len()];
        m.extend((jpeg.len() as u32).to_le_bytes());
        m.extend(jpeg);
        messages.push((stamp + 11_000_000, c_img, m));
    }
    for k in 0..SECONDS * 50 {
        let stamp = T0 + k * 20_000_000;
        let mut m = Vec::new();
        cdr_header(&mut m, stamp);
        for v in [0.4 + k as f64 * 1e-4, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0] {
            align(&mut m, 8);
            m.extend(v.to_le_bytes());
        }
        messages.push((stamp + 700_000, c_pose, m));
    }
    for k in 0..SECONDS * 5 {
        let stamp = T0 + k * 200_000_000;
        let mut m = Vec::new();
        cdr_header(&mut m, stamp);
        for v in [0.05, 0.0, -0.01, 0.0, 0.0, 0.1] {
            align(&mut m, 8);
            m.extend(f64::to_le_bytes(v));
        }
        messages.push((stamp + 300_000, c_twist, m));
        let mut g = vec![0, 1, 0, 0];
        g.extend(if k % 40 < 20 { 1.0_f32 } else { 0.0 }.to_le_bytes());
        messages.push((stamp + 350_000, c_grip, g));
    }
    messages.sort_by_key(|(t, c, _)| (*t, *c));
    for (i, (t, channel, data)) in messages.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: *channel,
            sequence: i as u32,
            log_time: *t as u64,
            publish_time: *t as u64,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.write_metadata(&mcap::records::Metadata {
        name: "bench".into(),
        metadata: BTreeMap::from([("file".to_owned(), index.to_string())]),
    })
    .unwrap();
    w.finish().unwrap();
}

fn peak_rss_mb(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
}

fn name_of(decoder: Decoder) -> &'static str {
    match decoder {
        Decoder::Turbo => "libjpeg-turbo",
        Decoder::Rust => "pure Rust",
    }
}

/// Runs the release binary; returns (seconds, peak RSS MB).
fn run_grifdata(input: &Path, out: &Path, jobs: usize, decoder: Decoder) -> (f64, f64) {
    let started = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_grifdata"))
        .args([
            "ingest",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--jobs", &jobs.to_string()])
        .env("GRIFDATA_QUIET", "1")
        .env(
            "GRIFDATA_JPEG_DECODER",
            if decoder == Decoder::Rust { "rust" } else { "" },
        )
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut peak = 0.0_f64;
    loop {
        if let Some(rss) = peak_rss_mb(child.id()) {
            peak = peak.max(rss);
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let secs = started.elapsed().as_secs_f64();
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    (secs, peak)
}

fn python(root: &Path) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("GRIFDATA_PYTHON") {
        return Some(p.into());
    }
    let venv = root.join("target/tmp/bench-venv");
    let python = venv.join("bin/python");
    let stamp = venv.join(".requirements");
    let wanted = std::fs::read_to_string(root.join("bench/requirements.txt")).ok()?;
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
        println!("creating {} for the Python peer ...", venv.display());
        let ok = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .ok()?
            .success()
            && Command::new(&python)
                .args(["-m", "pip", "install", "-q", "-r"])
                .arg(root.join("bench/requirements.txt"))
                .status()
                .ok()?
                .success();
        if !ok {
            return None;
        }
        std::fs::write(&stamp, wanted).ok()?;
    }
    Some(python)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let files = arg(&args, "--files", 10);
    let jobs = arg(&args, "--jobs", 2);
    let scale = arg(&args, "--scale", 5);
    let repeat = arg(&args, "--repeat", 5).max(1);
    let subsampled = arg(&args, "--sampling", 420) != 444;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir_in(root.join("target")).unwrap();
    let threads = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs)
        .build()
        .unwrap();

    let pool: Vec<Vec<u8>> = threads.install(|| {
        (0..POOL)
            .into_par_iter()
            .map(|k| camera_frame(k, subsampled))
            .collect()
    });
    let average_kb = pool.iter().map(Vec::len).sum::<usize>() as f64 / pool.len() as f64 / 1000.0;
    let write_set = |name: &str, count: usize| -> PathBuf {
        let set = dir.path().join(name);
        std::fs::create_dir_all(&set).unwrap();
        threads.install(|| {
            (0..count)
                .into_par_iter()
                .for_each(|i| write_log(&set.join(format!("episode_{i:04}.mcap")), i, &pool));
        });
        set
    };
    let set = write_set("x1", files);
    let camera_frames = files as i64 * SECONDS * CAMERA_HZ;
    let kept = files as i64 * (SECONDS * 5);
    println!(
        "ingest benchmark: {files} MCAP files, {camera_frames} camera frames 640x480 at {CAMERA_HZ} Hz \
         (JPEG q90 {}, {average_kb:.0} kB avg), {kept} frames kept at 5 Hz, output 128x128 JPEG q90, {jobs} cores each",
        if subsampled { "4:2:0" } else { "4:4:4" }
    );

    // Ceiling: exactly the kept frames (every third: stamps fall on the ticks), same code.
    let pool_ref = &pool;
    let selected: Vec<&Vec<u8>> = (0..files)
        .flat_map(|i| {
            (0..(SECONDS * CAMERA_HZ) as usize)
                .step_by(3)
                .map(move |k| &pool_ref[(i * 37 + k) % pool_ref.len()])
        })
        .collect();
    let options = ImageOptions::default();
    let best = |runs: &[f64]| runs.iter().copied().fold(0.0, f64::max);
    let median = |runs: &[f64]| {
        let mut sorted = runs.to_vec();
        sorted.sort_by(f64::total_cmp);
        sorted.get(sorted.len() / 2).copied().unwrap_or(0.0)
    };
    let show = |runs: &[f64]| {
        runs.iter()
            .map(|r| format!("{r:.0}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let decoders: Vec<Decoder> = if Decoder::turbo_available() {
        vec![Decoder::Turbo, Decoder::Rust]
    } else {
        println!(
            "this build has no libjpeg-turbo (apt-get install libturbojpeg0-dev): pure Rust only"
        );
        vec![Decoder::Rust]
    };
    let ceiling_once = |decoder: Decoder| {
        let started = Instant::now();
        let done: usize = threads.install(|| {
            selected
                .par_iter()
                .map(|bytes| {
                    process_with(&FrameInput::Encoded((*bytes).clone()), &options, decoder)
                        .unwrap()
                        .bytes
                        .len()
                })
                .count()
        });
        done as f64 / started.elapsed().as_secs_f64()
    };
    // The frame pipelines of issue 20's table, each on exactly the kept frames at `jobs`
    // threads: decode (DCT-scaled to `target`, which picks the scale by the draft rule),
    // resize to 128x128, encode; no histogram (ingest's statistics: the ceiling has it).
    let pipeline_once = |decoder: Decoder, target: Option<(u32, u32)>| {
        thread_local! {
            static BUFFER: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        let started = Instant::now();
        let done: usize = threads.install(|| {
            selected
                .par_iter()
                .map(|bytes| {
                    BUFFER.with_borrow_mut(|buffer| {
                        let (w, h) = decode_into(bytes, target, decoder, buffer).unwrap();
                        let small = resize_from(w, h, buffer, &options).unwrap();
                        encode_jpeg(&small, 90, decoder).unwrap().len()
                    })
                })
                .count()
        });
        done as f64 / started.elapsed().as_secs_f64()
    };
    let run_peer = |frames_only: bool, no_draft: bool| {
        python(root).and_then(|python| {
            let mut mcaps: Vec<PathBuf> = std::fs::read_dir(&set)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            mcaps.sort();
            let output = Command::new(python)
                .env("PEER_FRAMES_ONLY", if frames_only { "1" } else { "0" })
                .env("PEER_NO_DRAFT", if no_draft { "1" } else { "0" })
                .arg(root.join("bench/ingest_peer.py"))
                .arg(dir.path().join("peer-out"))
                .arg(jobs.to_string())
                .args(&mcaps)
                .output()
                .ok()?;
            let text = String::from_utf8_lossy(&output.stdout).into_owned();
            if !output.status.success() {
                println!(
                    "python peer failed: {}",
                    String::from_utf8_lossy(&output.stderr)
                );
                return None;
            }
            let field = |name: &str| -> Option<f64> {
                text.split_whitespace()
                    .find_map(|w| w.strip_prefix(name))
                    .and_then(|v| v.parse().ok())
            };
            if frames_only {
                return Some((field("peer_frame_ceiling_per_sec=")?, 0.0));
            }
            Some((field("peer_frames_per_sec=")?, field("peer_peak_rss_MB=")?))
        })
    };

    // Where a frame's time goes: each stage alone, one thread, over the pool's frames.
    for &decoder in &decoders {
        let frames: Vec<FrameInput> = pool
            .iter()
            .map(|b| FrameInput::Encoded(b.clone()))
            .collect();
        let time = |f: &mut dyn FnMut()| {
            let started = Instant::now();
            f();
            started.elapsed().as_secs_f64() * 1000.0 / frames.len() as f64
        };
        let target = Some((options.width, options.height));
        // Into one reused buffer, as ingest decodes (a fresh 230 kB buffer a frame costs
        // its allocation, zeroing and page faults: 0.2-0.3 ms more than libjpeg-turbo's
        // decode); then once more into kept buffers for the resize below.
        let mut buffer = Vec::new();
        let decode_ms = time(&mut || {
            for f in &frames {
                if let FrameInput::Encoded(bytes) = f {
                    std::hint::black_box(decode_into(bytes, target, decoder, &mut buffer).unwrap());
                }
            }
        });
        let mut decoded: Vec<_> = frames
            .iter()
            .map(|f| decode_with(f, target, decoder).unwrap())
            .collect();
        let mut resized = Vec::new();
        let resize_ms = time(&mut || {
            resized = decoded
                .drain(..)
                .map(|rgb| resize(rgb, &options).unwrap())
                .collect();
        });
        let mut stored = Vec::new();
        let encode_ms = time(&mut || {
            stored = resized
                .iter()
                .map(|rgb| grifdata_ingest::jpeg::encode(rgb, options.codec, decoder).unwrap())
                .collect();
        });
        let reread_ms = time(&mut || {
            for image in &stored {
                std::hint::black_box(EncodedImage::from_encoded(image.bytes.clone()).unwrap());
            }
        });
        // The entropy-decoding floor: the smallest DCT scale leaves little but the Huffman
        // decoding (libjpeg-turbo only; the pure-Rust decoder does not scale).
        let floor_ms = time(&mut || {
            for f in &frames {
                if let FrameInput::Encoded(bytes) = f {
                    std::hint::black_box(
                        decode_into(bytes, Some((1, 1)), decoder, &mut buffer).unwrap(),
                    );
                }
            }
        });
        println!(
            "per frame, one thread, {}: decode {decode_ms:.3} ms{}, \
             resize {resize_ms:.3} ms, encode + histogram {encode_ms:.3} ms (of which \
             re-decoding the stored frame for the histogram {reread_ms:.3} ms)",
            name_of(decoder),
            if decoder == Decoder::Turbo {
                format!(" (at 1/8 scale, the entropy-decoding floor: {floor_ms:.3} ms)")
            } else {
                String::new()
            }
        );
    }

    // Interleaved rounds: every measurement once per round, so drift on a shared machine
    // hits all of them alike; the best round of each is reported.
    let mut ceilings: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let mut ours: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    let mut rss: BTreeMap<&str, f64> = BTreeMap::new();
    let (mut peer_runs, mut peer_ceilings, mut peer_rss) = (Vec::new(), Vec::new(), 0.0_f64);
    let mut peer_no_draft = Vec::new();
    let mut pipelines: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for r in 0..repeat {
        for &decoder in &decoders {
            let name = name_of(decoder);
            // (label, the decode target that picks the DCT scale); the DCT 1/2 pipeline
            // with the histogram is the ceiling, measured below.
            let rows = if decoder == Decoder::Turbo {
                vec![
                    (format!("{name}, full decode + resize + encode"), None),
                    (
                        format!("{name}, DCT scale 1/2 + resize + encode"),
                        Some((128, 128)),
                    ),
                    (
                        format!(
                            "{name}, DCT scale 1/4 (160x120: below 128 rows) + resize + encode"
                        ),
                        Some((160, 120)),
                    ),
                ]
            } else {
                vec![(
                    format!("{name} (zune-jpeg full decode + resize + jpeg-encoder)"),
                    None,
                )]
            };
            for (label, target) in rows {
                pipelines
                    .entry(label)
                    .or_default()
                    .push(pipeline_once(decoder, target));
            }
        }
        if let Some((fps, _)) = run_peer(true, true) {
            peer_no_draft.push(fps);
        }
        for &decoder in &decoders {
            let name = name_of(decoder);
            ceilings
                .entry(name)
                .or_default()
                .push(ceiling_once(decoder));
            let out = dir.path().join(format!("out-{name}-{r}"));
            let (secs, peak) = run_grifdata(&set, &out, jobs, decoder);
            ours.entry(name).or_default().push(kept as f64 / secs);
            let entry = rss.entry(name).or_default();
            *entry = entry.max(peak);
            std::fs::remove_dir_all(&out).unwrap();
        }
        if let Some((fps, peak)) = run_peer(false, false) {
            peer_runs.push(fps);
            peer_rss = peer_rss.max(peak);
        }
        if let Some((fps, _)) = run_peer(true, false) {
            peer_ceilings.push(fps);
        }
    }
    let peer = best(&peer_runs);
    let peer_ceiling = best(&peer_ceilings);
    println!();
    println!(
        "| frame pipeline on the kept frames ({jobs} threads) | frames/s (best) | median | rounds |"
    );
    println!("|---|---:|---:|---|");
    if !peer_ceilings.is_empty() {
        println!(
            "| Pillow: draft (DCT scale 1/2) + LANCZOS + save | {peer_ceiling:.0} | {:.0} | {} |",
            median(&peer_ceilings),
            show(&peer_ceilings)
        );
        println!(
            "| Pillow without draft | {:.0} | {:.0} | {} |",
            best(&peer_no_draft),
            median(&peer_no_draft),
            show(&peer_no_draft)
        );
    }
    for (label, runs) in &pipelines {
        println!(
            "| {label} | {:.0} | {:.0} | {} |",
            best(runs),
            median(runs),
            show(runs)
        );
    }
    println!();
    println!("| measurement ({jobs} cores each) | frames/s (best) | median | rounds |");
    println!("|---|---:|---:|---|");
    for &decoder in &decoders {
        let name = name_of(decoder);
        println!(
            "| grifdata frame ceiling, {name} (decode + resize + encode + histogram of the kept frames) | {:.0} | {:.0} | {} |",
            best(&ceilings[name]),
            median(&ceilings[name]),
            show(&ceilings[name])
        );
        println!(
            "| grifdata ingest, whole job, {name} (peak RSS {:.0} MB) | {:.0} | {:.0} | {} |",
            rss[name],
            best(&ours[name]),
            median(&ours[name]),
            show(&ours[name])
        );
    }
    if peer_runs.is_empty() {
        println!("python peer not run: set GRIFDATA_PYTHON or let the benchmark create its venv");
    } else {
        println!(
            "| Python peer, whole job, PIL draft (peak RSS {peer_rss:.0} MB) | {peer:.0} | {:.0} | {} |",
            median(&peer_runs),
            show(&peer_runs)
        );
        println!(
            "| Python peer's frame ceiling (PIL draft + LANCZOS + save) | {peer_ceiling:.0} | {:.0} | {} |",
            median(&peer_ceilings),
            show(&peer_ceilings)
        );
    }
    println!();
    for &decoder in &decoders {
        let name = name_of(decoder);
        let (o, c) = (best(&ours[name]), best(&ceilings[name]));
        let (om, cm, pm) = (
            median(&ours[name]),
            median(&ceilings[name]),
            median(&peer_runs),
        );
        println!(
            "{name}: ratio grifdata/ceiling = {:.2} best, {:.2} median (target >= 0.85){}",
            o / c,
            om / cm,
            if peer > 0.0 {
                format!(
                    ", ratio grifdata/python = {:.2} best, {:.2} median (target >= 2.5)",
                    o / peer,
                    om / pm
                )
            } else {
                String::new()
            }
        );
    }
    let rss = rss[name_of(decoders[0])];

    if let Some(keep) = std::env::var_os("GRIFDATA_BENCH_KEEP") {
        let kept_dir = Path::new(&keep).join("x1");
        std::fs::create_dir_all(&kept_dir).unwrap();
        for entry in std::fs::read_dir(&set).unwrap() {
            let path = entry.unwrap().path();
            std::fs::copy(&path, kept_dir.join(path.file_name().unwrap())).unwrap();
        }
        println!("input kept in {}", kept_dir.display());
    }
    if scale > 1 {
        let big = write_set("x_scaled", files * scale);
        let (secs, big_rss) = run_grifdata(&big, &dir.path().join("out-scaled"), jobs, decoders[0]);
        let frames = (files * scale) as f64 * (SECONDS * 5) as f64;
        println!(
            "grifdata ingest on {scale}x input: {:.0} frames/s, peak RSS {big_rss:.0} MB (1x: {rss:.0} MB)",
            frames / secs
        );
    }
}
