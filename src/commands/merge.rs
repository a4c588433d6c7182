//! `grifdata merge DATASET... --out DATASET`.

use grifdata_format::merge::{MergeOptions, merge};

use crate::cli::MergeArgs;
use crate::exit::Outcome;
use crate::{output, progress};

pub fn run(args: &MergeArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let options = MergeOptions {
        inputs: args.inputs.clone(),
        out: args.out.clone(),
        overwrite: args.overwrite,
        strict: args.strict,
        jobs: args
            .jobs
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from)),
    };
    let bar = progress::Bar::new("frames", quiet);
    let started = std::time::Instant::now();
    let report = merge(&options, &bar).map_err(|e| match e {
        grifdata_format::FormatError::Exists { .. } => {
            crate::flags::with_fix(e, "choose another --out, or pass --overwrite to replace it")
        }
        other => other.into(),
    })?;
    bar.finish();
    for note in &report.notes {
        output::note(note);
    }
    for (input, source) in &report.duplicates {
        output::note(&format!(
            "{}: source {source} is already in an earlier input (same content hash); its episodes are kept once",
            input.display()
        ));
    }
    if report.aborted_strict {
        output::error_line(&format!(
            "--strict: {} sources would be kept once instead of twice; nothing was written ({} unchanged)",
            report.duplicates.len(),
            args.out.display()
        ));
        return Ok(Outcome::Failed);
    }
    if report.shard_order {
        output::note(
            "the inputs are shards of one ingest: episodes follow the order of its sources",
        );
    }
    if let Some(summary) = &report.written {
        output::note(&format!(
            "merged {} datasets in {:.1} s: {}",
            args.inputs.len(),
            started.elapsed().as_secs_f64(),
            super::written_line(summary)
        ));
    }
    Ok(Outcome::Clean)
}
