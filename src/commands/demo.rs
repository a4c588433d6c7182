//! `grifdata demo`: the pipeline end to end on the embedded default, as far as it has landed:
//! synth (teleop MCAP logs and scripted BridgeData folders from the built-in world), ingest,
//! validate, paraphrase offline, summarize.

use std::time::Instant;

use anyhow::bail;
use grifdata_format::{Dataset, DatasetSummary};
use grifdata_ingest::{ImageOptions, IngestOptions};

use super::thousands;
use crate::cli::DemoArgs;
use crate::exit::Outcome;
use crate::{output, progress};

pub fn run(args: &DemoArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let (episodes, (width, height)) = if args.quick {
        (24, (320, 240))
    } else {
        (200, (640, 480))
    };
    let sources = args.out.join("sources");
    let dataset_path = args.out.join("dataset");
    if (dataset_path.exists() || sources.exists()) && !args.force {
        bail!(
            "{} holds a previous demo; pass --force to replace it or choose another --out",
            args.out.display()
        );
    }
    for old in [&sources, &dataset_path] {
        if old.exists() {
            std::fs::remove_dir_all(old)?;
        }
    }
    std::fs::create_dir_all(&sources)?;

    let mut synth = grifdata_sim::SynthOptions::new(&sources, episodes);
    synth.width = width;
    synth.height = height;
    let bar = progress::bar(episodes as u64, "episodes", quiet);
    bar.set_message("synth");
    let facts = grifdata_sim::synth(&synth, &|_| bar.inc(1)).map_err(|e| anyhow::anyhow!(e))?;
    bar.finish_and_clear();
    let frames: usize = facts.iter().map(|f| f.camera_frames).sum();
    output::note(&format!(
        "synth: {} episodes ({} MCAP logs, {} BridgeData trajectories), {} camera frames {width}x{height} in {}",
        facts.len(),
        facts.iter().filter(|f| f.format == "mcap").count(),
        facts.iter().filter(|f| f.format == "bridge_raw").count(),
        thousands(frames as u64),
        sources.display()
    ));

    let ingest_started = Instant::now();
    let options = IngestOptions {
        sources: vec![sources.clone()],
        out: dataset_path.clone(),
        recipe: None,
        fps: 5,
        image: ImageOptions::default(),
        jobs: std::thread::available_parallelism().map_or(1, usize::from),
        overwrite: false,
        strict: false,
    };
    let report = grifdata_ingest::ingest(&options, &grifdata_ingest::Silent)?;
    for problem in &report.problems {
        output::note(&format!("ingest problem: {problem}"));
    }
    output::note(&format!(
        "ingest: {} episodes ({} labeled), {} frames at 5 Hz, 128x128, in {:.1} s",
        report.new_episodes,
        report.labeled,
        thousands(report.new_frames),
        ingest_started.elapsed().as_secs_f64()
    ));
    let validation = grifdata_format::validate(&dataset_path)?;
    for problem in &validation.problems {
        output::data_line(&format!("problem: {problem}"));
    }
    if !validation.is_valid() {
        return Ok(Outcome::Failed);
    }
    output::note(&format!(
        "validate: valid ({} frames, {} images decoded)",
        validation.frames, validation.images
    ));
    let options =
        grifdata_augment::AugmentOptions::new(grifdata_augment::Provider::Offline, &dataset_path);
    let augmented = grifdata_augment::augment(&dataset_path, &options, &grifdata_augment::Silent)?;
    output::note(&format!(
        "augment (offline): {} paraphrases for {} instructions",
        augmented
            .results
            .iter()
            .map(|r| r.paraphrases.len())
            .sum::<usize>(),
        augmented.results.len()
    ));
    let summary = DatasetSummary::of(&Dataset::open(&dataset_path)?)?;
    for line in super::info::text_lines(&summary) {
        output::data_line(&line);
    }
    output::note(&format!(
        "demo finished in {:.1} s; inspect it with `grifdata info {}`",
        started.elapsed().as_secs_f64(),
        dataset_path.display()
    ));
    if report.skipped_episodes + report.skipped_messages > 0 {
        return Ok(Outcome::Partial {
            skipped: report.skipped_episodes + report.skipped_messages,
        });
    }
    Ok(Outcome::Clean)
}
