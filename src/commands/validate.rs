//! `grifdata validate DATASET`.

use super::thousands;
use crate::cli::ValidateArgs;
use crate::exit::Outcome;
use crate::{output, progress};

pub fn run(args: &ValidateArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let bar = progress::Bar::new("frames", quiet || args.json);
    let report = grifdata_format::validate_with_progress(&args.dataset, &bar)?;
    bar.finish();
    if args.json {
        let problems: Vec<String> = report.problems.iter().map(ToString::to_string).collect();
        let warnings: Vec<String> = report.warnings.iter().map(ToString::to_string).collect();
        output::json(&serde_json::json!({
            "dataset": args.dataset,
            "valid": report.is_valid(),
            "episodes": report.episodes,
            "frames": report.frames,
            "images": report.images,
            "problems": problems,
            "warnings": warnings,
        }))?;
    } else {
        for warning in &report.warnings {
            output::note(&format!("warning: {warning}"));
        }
        for problem in &report.problems {
            output::data_line(&format!("problem: {problem}"));
        }
        let verdict = if report.is_valid() {
            "valid".to_owned()
        } else {
            let n = report.problems.len();
            format!("{n} problem{}", if n == 1 { "" } else { "s" })
        };
        output::note(&format!(
            "{}: {verdict} ({} episodes, {} frames, {} images checked)",
            args.dataset.display(),
            thousands(report.episodes),
            thousands(report.frames),
            thousands(report.images)
        ));
    }
    Ok(if report.is_valid() {
        Outcome::Clean
    } else {
        Outcome::Failed
    })
}
