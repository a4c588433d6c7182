//! `grifdata ingest SOURCE... --out DATASET`.

use std::sync::Mutex;

use anyhow::{Context, bail};
use grifdata_format::ImageCodec;
use grifdata_format::Progress;
use grifdata_ingest::shard::Shard;
use grifdata_ingest::source::discover_for;
use grifdata_ingest::{
    Events, Fit, ImageOptions, IngestOptions, JpegPath, Problem, Recipe, Skip, ingest, plural,
};

use super::{human_bytes, thousands};
use crate::cli::{CodecArg, IngestArgs};
use crate::exit::Outcome;
use crate::{output, progress};

/// Problems printed one by one before they are only counted.
const PROBLEMS_SHOWN: usize = 30;

struct CliEvents {
    bar: progress::Bar,
    shown: Mutex<usize>,
}

impl Progress for CliEvents {
    fn stage(&self, name: &str, total: u64) {
        self.bar.stage(name, total);
    }
    fn set_done(&self, done: u64) {
        self.bar.set_done(done);
    }
    fn status(&self, text: &str) {
        self.bar.status(text);
    }
    fn line(&self, text: &str) {
        self.bar.line(text);
    }
}

impl Events for CliEvents {
    fn problem(&self, problem: &Problem) {
        let mut shown = self
            .shown
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        *shown += 1;
        if *shown <= PROBLEMS_SHOWN {
            let kind = if problem.episode_skipped {
                "skipped"
            } else if matches!(problem.reason, Skip::NotASource { .. }) {
                "not read"
            } else {
                "dropped message"
            };
            match flag_for(&problem.reason) {
                Some(flag) => self.bar.line(&format!("{kind}: {problem} ({flag})")),
                None => self.bar.line(&format!("{kind}: {problem}")),
            }
        }
    }
}

/// What a run skipped, in words: "2 episodes and 1 message", "1 file".
fn skipped_words(report: &grifdata_ingest::IngestReport) -> String {
    let mut parts = Vec::new();
    if report.skipped_files > 0 {
        parts.push(plural(report.skipped_files, "file"));
    }
    parts.push(plural(report.skipped_episodes, "episode"));
    parts.push(plural(report.skipped_messages, "message"));
    match parts.as_slice() {
        [one, two] => format!("{one} and {two}"),
        [one, two, three] => format!("{one}, {two} and {three}"),
        _ => parts.join(", "),
    }
}

/// The flag that carries out a skip reason's fix, where one does.
fn flag_for(reason: &Skip) -> Option<&'static str> {
    match reason {
        Skip::MissingCamera { .. } => Some("--cameras TOPIC,... names the dataset's cameras"),
        Skip::NoCameraTopic { .. } | Skip::NoStateTopic => {
            Some("--print-config writes the inferred recipe to edit")
        }
        _ => None,
    }
}

fn parse_size(text: &str) -> anyhow::Result<(u32, u32)> {
    let parse = |s: &str| -> anyhow::Result<u32> {
        let v: u32 = s
            .trim()
            .parse()
            .with_context(|| format!("--image-size {text:?}: expected N or WxH"))?;
        if !(8..=4096).contains(&v) {
            bail!("--image-size {text:?}: sides must be between 8 and 4096 pixels");
        }
        Ok(v)
    };
    if let Some((w, h)) = text.split_once(['x', 'X']) {
        Ok((parse(w)?, parse(h)?))
    } else {
        let n = parse(text)?;
        Ok((n, n))
    }
}

/// `--shard I/N`, or `auto`: the array index a scheduler sets.
fn parse_shard(text: &str) -> anyhow::Result<Shard> {
    if text != "auto" {
        return Shard::parse(text).map_err(|e| anyhow::anyhow!("--shard {e}"));
    }
    let var = |name: &str| std::env::var(name).ok().filter(|v| !v.trim().is_empty());
    let number = |name: &str, value: String| -> anyhow::Result<u32> {
        value
            .trim()
            .parse()
            .with_context(|| format!("--shard auto: {name}={value:?} is not a number"))
    };
    let (index, count) = if let Some(id) = var("SLURM_ARRAY_TASK_ID") {
        let Some(count) = var("SLURM_ARRAY_TASK_COUNT") else {
            bail!(
                "--shard auto: SLURM_ARRAY_TASK_ID is set but SLURM_ARRAY_TASK_COUNT is not; pass --shard I/N"
            );
        };
        // Arrays may start at any index (--array=1-8): count from the first.
        let min = var("SLURM_ARRAY_TASK_MIN")
            .map(|m| number("SLURM_ARRAY_TASK_MIN", m))
            .transpose()?
            .unwrap_or(0);
        let id = number("SLURM_ARRAY_TASK_ID", id)?;
        (
            id.saturating_sub(min),
            number("SLURM_ARRAY_TASK_COUNT", count)?,
        )
    } else if let Some(index) = var("JOB_COMPLETION_INDEX") {
        let Some(count) = var("GRIFDATA_SHARD_COUNT") else {
            bail!(
                "--shard auto: JOB_COMPLETION_INDEX is set but GRIFDATA_SHARD_COUNT is not; set it to the Job's completions"
            );
        };
        (
            number("JOB_COMPLETION_INDEX", index)?,
            number("GRIFDATA_SHARD_COUNT", count)?,
        )
    } else {
        bail!(
            "--shard auto: no scheduler index found (SLURM_ARRAY_TASK_ID with SLURM_ARRAY_TASK_COUNT, or JOB_COMPLETION_INDEX with GRIFDATA_SHARD_COUNT); pass --shard I/N"
        );
    };
    Shard::new(index, count).map_err(|e| anyhow::anyhow!("--shard auto: {e}"))
}

/// `--plan-shards N`: sources and bytes per shard, so a user can size the array.
fn plan_shards(args: &IngestArgs, count: u32, recipe: Option<&Recipe>) -> anyhow::Result<Outcome> {
    if count == 0 {
        bail!("--plan-shards needs at least 1 shard");
    }
    let units = discover_for(&args.sources, recipe)?.units;
    let mut per: Vec<(u64, u64)> = vec![(0, 0); count as usize];
    for unit in &units {
        let shard = grifdata_ingest::shard::shard_of(unit, count) as usize;
        per[shard].0 += 1;
        per[shard].1 += grifdata_ingest::source::size_of(&unit.path);
    }
    output::data_line("| shard | sources | bytes |");
    output::data_line("|---:|---:|---:|");
    for (i, (sources, bytes)) in per.iter().enumerate() {
        output::data_line(&format!(
            "| {i}/{count} | {} | {} |",
            thousands(*sources),
            human_bytes(*bytes)
        ));
    }
    let empty = per.iter().filter(|(n, _)| *n == 0).count();
    output::note(&format!(
        "{} sources over {count} shards{}",
        thousands(units.len() as u64),
        if empty > 0 {
            format!("; {empty} shard(s) would get none: use fewer shards")
        } else {
            String::new()
        }
    ));
    Ok(Outcome::Clean)
}

/// Every source's mapping as `#` lines (what the run would print), then the recipe in use
/// as TOML: the given one, or the one inferred from the first log. The mapping comes from
/// each source's scan, the same call the run makes. A log the run would skip shows what was
/// inferred and what is missing; when no log maps whole, the recipe printed is the first
/// partial one, with the missing roles to fill in.
fn print_config(args: &IngestArgs, recipe: Option<&Recipe>) -> anyhow::Result<Outcome> {
    let discovery = discover_for(&args.sources, recipe)?;
    let mut first_log = None;
    let mut first_partial = None;
    for unit in &discovery.units {
        // The mapping does not depend on the hash: the default one.
        match unit.format.scan(
            unit,
            recipe,
            args.fps,
            grifdata_format::SourceHash::default(),
        ) {
            Ok(scanned) => {
                output::data_line(&format!("# {}: {}", unit.path.display(), scanned.mapping));
                if first_log.is_none()
                    && let Some(mapping) = scanned.recipe
                {
                    first_log = Some((unit.path.clone(), mapping));
                }
            }
            Err(reason) => {
                output::data_line(&format!(
                    "# {}: ingest would skip it: {reason}; {}",
                    unit.path.display(),
                    reason.fix()
                ));
                if let Some((words, partial)) = unit.format.partial_mapping(unit, recipe, args.fps)
                {
                    output::data_line(&format!("#   {words}"));
                    if first_partial.is_none() {
                        first_partial = Some((unit.path.clone(), partial));
                    }
                }
            }
        }
    }
    for (file, reason) in discovery.unreadable_recordings() {
        output::data_line(&format!(
            "# {}: not read: {reason}; {}",
            file.display(),
            reason.fix()
        ));
    }
    if let Some(line) = discovery.not_read_line() {
        output::data_line(&format!("# {line}"));
    }
    if let Some(recipe) = recipe.filter(|r| r.maps_mcap_topics()) {
        output::data_line("# the given recipe; edit and pass with --config");
        output::data_line(&recipe.to_toml());
        return Ok(Outcome::Clean);
    }
    let (header, (first, mapping)) = match (first_log, first_partial) {
        (Some(log), _) => ("inferred from", log),
        (None, Some(partial)) => (
            "INCOMPLETE (add the missing roles named above, e.g. [[mcap.cameras]] name and topic): inferred as far as it goes from",
            partial,
        ),
        (None, None) => {
            output::data_line(
                "# no source here has topics to map (BridgeData trajectories, RLDS datasets and HDF5 files need no recipe)",
            );
            return Ok(Outcome::Clean);
        }
    };
    output::data_line(&format!(
        "# {header} {}; edit and pass with --config",
        first.display()
    ));
    output::data_line(
        &Recipe {
            mcap: mapping,
            ..recipe.cloned().unwrap_or_default()
        }
        .to_toml(),
    );
    Ok(Outcome::Clean)
}

#[allow(
    clippy::too_many_lines,
    reason = "options, run, then the summary lines, in order"
)]
pub fn run(args: &IngestArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let recipe = args.config.as_deref().map(Recipe::read).transpose()?;
    if let Some(count) = args.plan_shards {
        return plan_shards(args, count, recipe.as_ref());
    }
    if args.print_config {
        return print_config(args, recipe.as_ref());
    }
    let shard = args.shard.as_deref().map(parse_shard).transpose()?;
    crate::no_huge_pages();
    let Some(out) = &args.out else {
        bail!("--out DATASET is required (the dataset to create or append to)");
    };
    let (width, height) = parse_size(&args.image_size)?;
    if !(1..=100).contains(&args.jpeg_quality) {
        bail!("--jpeg-quality must be between 1 and 100");
    }
    let options = IngestOptions {
        sources: args.sources.clone(),
        out: out.clone(),
        recipe,
        fps: args.fps,
        image: ImageOptions {
            width,
            height,
            fit: if args.center_crop {
                Fit::CenterCrop
            } else {
                Fit::Squash
            },
            codec: match args.codec {
                CodecArg::Jpeg => ImageCodec::Jpeg {
                    quality: args.jpeg_quality,
                },
                CodecArg::Png => ImageCodec::Png,
            },
            jpeg: if args.portable_jpeg {
                JpegPath::Portable
            } else {
                JpegPath::Fastest
            },
        },
        jobs: args
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from)),
        overwrite: args.overwrite,
        strict: args.strict,
        cameras: args.cameras.clone(),
        shard,
    };
    let events = CliEvents {
        bar: progress::Bar::bytes(quiet),
        shown: Mutex::new(0),
    };
    let started = std::time::Instant::now();
    let report = ingest(&options, &events).map_err(|e| match e {
        grifdata_ingest::IngestError::NotADataset { .. } => {
            crate::flags::with_fix(e, "choose another --out, or pass --overwrite to replace it")
        }
        grifdata_ingest::IngestError::FpsMismatch { dataset_fps, .. } => {
            crate::flags::with_fix(e, &format!("pass --fps {dataset_fps} to append"))
        }
        other => other.into(),
    })?;
    events.bar.finish();
    let elapsed = started.elapsed().as_secs_f64();
    let problems = report.problems.len();
    if problems > PROBLEMS_SHOWN {
        output::note(&format!(
            "... and {} more problems",
            problems - PROBLEMS_SHOWN
        ));
    }
    let skipped = report.skipped_episodes + report.skipped_messages + report.skipped_files;
    if report.aborted_strict {
        output::error_line(&format!(
            "--strict: {} would be skipped; nothing was written ({} unchanged)",
            skipped_words(&report),
            out.display()
        ));
        return Ok(Outcome::Failed);
    }
    let fps = if elapsed > 0.0 {
        report.new_frames as f64 / elapsed
    } else {
        0.0
    };
    output::note(&format!(
        "ingested {} ({} labeled, {} unlabeled), {} frames from {} in {elapsed:.1} s ({fps:.0} frames/s){}",
        plural(report.new_episodes, "episode"),
        report.labeled,
        report.new_episodes - report.labeled,
        thousands(report.new_frames),
        plural(report.sources_read, "source"),
        if report.sources_already_ingested > 0 {
            format!(
                "; {} already in the dataset",
                plural(report.sources_already_ingested, "source")
            )
        } else {
            String::new()
        }
    ));
    match &report.written {
        Some(summary) => output::note(&super::written_line(summary)),
        None if report.new_episodes == 0 && report.sources_already_ingested > 0 && skipped == 0 => {
            output::note(&format!("{}: nothing new to add", out.display()));
        }
        None => output::note(&format!(
            "nothing was written to {}: no episode could be ingested",
            out.display()
        )),
    }
    if skipped > 0 {
        output::note(&format!(
            "skipped {} (listed above); exit code 3",
            skipped_words(&report)
        ));
        return Ok(Outcome::Partial { skipped });
    }
    Ok(Outcome::Clean)
}
