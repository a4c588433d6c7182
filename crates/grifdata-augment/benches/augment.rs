//! Augment throughput against the loopback server: 500 unique instructions, 100 ms per
//! reply, concurrency 16; prints wall time against the ideal 500 x 0.1 s / 16 and the cost
//! of a rerun (requests and seconds). `cargo bench -p grifdata-augment --bench augment`.
#![allow(
    clippy::print_stdout,
    clippy::unwrap_used,
    missing_docs,
    reason = "benchmark binary"
)]

use std::time::{Duration, Instant};

use grifdata_augment::fake_server::FakeServer;
use grifdata_augment::{AugmentOptions, OpenAiSettings, Provider, augment};
use grifdata_format::Silent;
use grifdata_format::{ImageCodec, sample};

const INSTRUCTIONS: u64 = 500;
const CONCURRENCY: usize = 16;
const LATENCY: Duration = Duration::from_millis(100);

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("ds");
    let instructions: Vec<String> = (0..INSTRUCTIONS)
        .map(|e| format!("put the block number {e} in the bowl"))
        .collect();
    let episodes: Vec<(u64, Option<&str>)> =
        instructions.iter().map(|i| (1, Some(i.as_str()))).collect();
    sample::write_dataset(&dataset, (8, 8), &episodes, ImageCodec::Png).unwrap();

    let server = FakeServer::start(LATENCY);
    let mut options = AugmentOptions::new(
        Provider::OpenAi(OpenAiSettings::new(&server.base_url(), "fake", None)),
        &dataset,
    );
    options.concurrency = CONCURRENCY;
    let started = Instant::now();
    let report = augment(&dataset, &options, &Silent).unwrap();
    let secs = started.elapsed().as_secs_f64();
    let ideal = INSTRUCTIONS as f64 * LATENCY.as_secs_f64() / CONCURRENCY as f64;
    println!(
        "first run: {} instructions, {} requests, {secs:.2} s; ideal {ideal:.3} s; ratio {:.2} (target <= 1.30)",
        report.results.len(),
        server.requests(),
        secs / ideal
    );
    let before = server.requests();
    let started = Instant::now();
    let rerun = augment(&dataset, &options, &Silent).unwrap();
    println!(
        "rerun: {} from cache, {} requests, {:.3} s (target 0 requests, < 1 s)",
        rerun.from_cache(),
        server.requests() - before,
        started.elapsed().as_secs_f64()
    );
}
