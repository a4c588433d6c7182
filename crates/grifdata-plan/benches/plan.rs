//! `cargo bench -p grifdata-plan`: planning a synthetic index of 50k episodes / 1M frames (no
//! images; the largest budget, a twelfth of the episodes, 10 epochs of batches of 256), with wall time and peak memory, and the same episodes at 2M frames and half the
//! episodes at 1M frames to show that memory follows episodes, not frames.
//!
//! Each size runs in a fresh process (the bench re-executes itself), so peak RSS is its own.
#![allow(clippy::print_stdout, clippy::unwrap_used, missing_docs)]

use std::time::Instant;

use grifdata_format::rng::Rng;
use grifdata_format::{EpisodeProvenance, EpisodeRecord, Manifest, SourceKind, SourceRange};
use grifdata_plan::{PlanOptions, make_plan_from};
use grifdata_split::{HoldoutBy, HoldoutSize, SplitOptions, split};

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

fn run(episodes: u64, frames: u64) {
    let mut rng = Rng::new(1, 0);
    let tasks: Vec<String> = (0..2000).map(|i| format!("instruction {i}")).collect();
    let mean = frames / episodes;
    let records: Vec<EpisodeRecord> = (0..episodes)
        .map(|i| EpisodeRecord {
            episode_index: i,
            provenance: EpisodeProvenance {
                episode_id: format!("{:016x}", rng.next_u64()),
                source: 0,
                range: SourceRange::Whole,
                source_kind: SourceKind::Teleop,
                scene_id: Some(format!("scene_{:02}", rng.below(24))),
                // The paper's share: 7k of 54k labeled.
                instruction: (rng.below(54) < 7).then(|| tasks[rng.below(2000) as usize].clone()),
                instruction_variants: Vec::new(),
            },
            length: mean / 2 + rng.below(mean + 1),
        })
        .collect();
    let total: u64 = records.iter().map(|e| e.length).sum();
    let manifest = Manifest {
        format_version: 1,
        grifdata_version: "bench".into(),
        sources: Vec::new(),
        episodes: records,
        split: None,
        shard: None,
    };
    let table = split(
        &manifest,
        &SplitOptions {
            holdout: HoldoutSize::Default,
            budgets: Some(vec![episodes / 12, episodes / 20, episodes / 50]),
            seed: 0,
            by: HoldoutBy::Episode,
        },
    )
    .unwrap()
    .0;
    let budget = table.params.budgets[0];
    let dir = tempfile::tempdir().unwrap();
    let before = peak_rss_mb();
    let start = Instant::now();
    let info = make_plan_from(
        dir.path(),
        &manifest,
        &table,
        &tasks,
        &PlanOptions {
            epochs: 10,
            ..PlanOptions::new(budget)
        },
        &(),
    )
    .unwrap();
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "{episodes:>7} episodes {total:>9} frames: plan {seconds:.2} s; {} pairs, {} batches, {} goal rows; peak RSS {:.0} MB (index and split alone {before:.0} MB)",
        info.counts.pairs,
        info.counts.batches,
        info.counts.goal_rows,
        peak_rss_mb()
    );
}

fn main() {
    if let (Ok(e), Ok(f)) = (
        std::env::var("PLAN_BENCH_EPISODES"),
        std::env::var("PLAN_BENCH_FRAMES"),
    ) {
        run(e.parse().unwrap(), f.parse().unwrap());
        return;
    }
    let exe = std::env::current_exe().unwrap();
    for (e, f) in [
        (50_000u64, 1_000_000u64),
        (50_000, 2_000_000),
        (25_000, 1_000_000),
    ] {
        let status = std::process::Command::new(&exe)
            .env("PLAN_BENCH_EPISODES", e.to_string())
            .env("PLAN_BENCH_FRAMES", f.to_string())
            .status()
            .unwrap();
        assert!(status.success());
    }
}
