//! `grifdata demo`: the pipeline end to end on embedded data. For now the stages that exist:
//! write a dataset of sample episodes, validate it, paraphrase its instructions offline,
//! summarize it.

use std::time::Instant;

use anyhow::{Context, bail};
use grifdata_format::{
    CameraSpec, Dataset, DatasetConfig, DatasetSummary, DatasetWriter, ExistingOutput, ImageCodec,
    SourceFormat, SourceRecord, content_hash, sample,
};

use crate::cli::DemoArgs;
use crate::exit::Outcome;
use crate::{output, progress};

const INSTRUCTIONS: [&str; 4] = [
    "put the red cup in the sink",
    "open the drawer",
    "move the spoon to the left of the pot",
    "fold the towel",
];

pub fn run(args: &DemoArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let (episodes, frames) = if args.quick { (16, 20) } else { (200, 40) };
    let dataset_path = args.out.join("dataset");
    if dataset_path.exists() && !args.force {
        bail!(
            "{} exists already; pass --force to replace it or choose another --out",
            dataset_path.display()
        );
    }
    let camera = CameraSpec {
        name: "cam0".into(),
        width_px: 128,
        height_px: 128,
    };
    let mut config = DatasetConfig::new(5, vec![camera]);
    config.robot_type = Some("grifdata_sample".into());
    let mut writer = DatasetWriter::create(&dataset_path, config, ExistingOutput::Replace)
        .context("cannot start the demo dataset")?;
    let source = writer.add_source(&SourceRecord {
        path: "grifdata-format::sample".into(),
        content_hash: content_hash(b"grifdata sample"),
        size_bytes: 0,
        format: SourceFormat::Generated,
    })?;
    let bar = progress::bar(episodes, "episodes", quiet);
    bar.set_message("writing");
    for e in 0..episodes {
        // Every 7th episode labeled, close to the paper's 13%.
        let instruction = (e % 7 == 0).then(|| INSTRUCTIONS[(e / 7) as usize % INSTRUCTIONS.len()]);
        let episode = sample::episode(
            e,
            frames,
            &[(128, 128)],
            ImageCodec::Jpeg { quality: 90 },
            source,
            instruction,
        )?;
        writer.write_episode(&episode)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    let written = writer.finish()?;
    output::note(&format!(
        "wrote {} episodes, {} frames to {} in {:.1} s",
        written.episodes,
        written.frames,
        written.path.display(),
        started.elapsed().as_secs_f64()
    ));
    let report = grifdata_format::validate(&dataset_path)?;
    for problem in &report.problems {
        output::data_line(&format!("problem: {problem}"));
    }
    if !report.is_valid() {
        return Ok(Outcome::Failed);
    }
    output::note(&format!(
        "validate: valid ({} frames, {} images decoded)",
        report.frames, report.images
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
    Ok(Outcome::Clean)
}
