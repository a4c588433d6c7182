//! Render + JPEG encode throughput of the synthetic world, at 640x480 and 320x240, on one
//! thread and on all cores; then the wall time of a whole `synth` run of `--episodes`.
//!
//! `cargo bench -p grifdata-sim --bench render` (options: `--frames 200 --episodes 200`).
#![allow(
    clippy::print_stdout,
    clippy::unwrap_used,
    missing_docs,
    reason = "benchmark binary"
)]

use std::time::Instant;

use grifdata_sim::render::render;
use grifdata_sim::world::{Rng, World, scene};
use rayon::prelude::*;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn frame(i: usize, w: usize, h: usize) -> usize {
    let world = World::random(i % 24, &mut Rng::new(i as u64, 0));
    let rgb = render(&world, &scene(i % 24), w, h, i as u64);
    let mut out = Vec::new();
    jpeg_encoder::Encoder::new(&mut out, 90)
        .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    out.len()
}

fn main() {
    let frames = arg("--frames", 200);
    let episodes = arg("--episodes", 200);
    let cores = rayon::current_num_threads();
    for (w, h) in [(640, 480), (320, 240)] {
        let started = Instant::now();
        let bytes: usize = (0..frames).map(|i| frame(i, w, h)).sum();
        let one = frames as f64 / started.elapsed().as_secs_f64();
        let started = Instant::now();
        let _: usize = (0..frames).into_par_iter().map(|i| frame(i, w, h)).sum();
        let all = frames as f64 / started.elapsed().as_secs_f64();
        println!(
            "render+encode {w}x{h}: {one:.0} frames/s on 1 thread, {all:.0} frames/s on {cores} ({:.0} kB/frame)",
            bytes as f64 / frames as f64 / 1000.0
        );
    }
    for (w, h) in [(640, 480), (320, 240)] {
        let dir = tempfile::tempdir().unwrap();
        let mut options = grifdata_sim::SynthOptions::new(dir.path(), episodes);
        options.width = w;
        options.height = h;
        let started = Instant::now();
        let facts = grifdata_sim::synth(&options, &grifdata_format::Silent).unwrap();
        let frames: usize = facts.iter().map(|f| f.camera_frames).sum();
        let secs = started.elapsed().as_secs_f64();
        println!(
            "synth {episodes} episodes at {w}x{h}: {secs:.1} s ({frames} camera frames, {:.0} frames/s)",
            frames as f64 / secs
        );
    }
}
