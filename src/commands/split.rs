//! `grifdata split DATASET`.

use anyhow::bail;
use grifdata_format::splits::{SPLITS_PATH, write_splits};
use grifdata_format::{Dataset, SplitSummary};
use grifdata_split::{HoldoutBy, HoldoutSize, SplitOptions, split};

use super::thousands;
use crate::cli::{HoldoutByArg, SplitArgs};
use crate::exit::Outcome;
use crate::output;

pub fn run(args: &SplitArgs) -> anyhow::Result<Outcome> {
    let dataset = Dataset::open(&args.dataset)?;
    let Some(mut manifest) = dataset.manifest.clone() else {
        bail!(
            "{} has no grifdata manifest (no stable episode ids to split by); ingest it with grifdata",
            args.dataset.display()
        );
    };
    if args.dataset.join(SPLITS_PATH).exists() && !args.force {
        bail!(
            "{} already has a split ({SPLITS_PATH}); pass --force to replace it",
            args.dataset.display()
        );
    }
    let options = SplitOptions {
        holdout: match (args.holdout, args.holdout_fraction) {
            (Some(n), _) => HoldoutSize::Count(n),
            (None, Some(f)) => HoldoutSize::Fraction(f),
            (None, None) => HoldoutSize::Default,
        },
        budgets: args.budgets.clone(),
        seed: args.seed,
        by: match args.holdout_by {
            HoldoutByArg::Episode => HoldoutBy::Episode,
            HoldoutByArg::Scene => HoldoutBy::Scene,
            HoldoutByArg::Instruction => HoldoutBy::Instruction,
        },
    };
    let (table, report) = split(&manifest, &options)?;
    write_splits(&args.dataset, &table)?;
    manifest.split = Some(SplitSummary {
        seed: table.params.seed,
        holdout_by: table.params.holdout_by.clone(),
        holdout_fraction: table.params.holdout_fraction,
        labeled: report.labeled,
        heldout: report.heldout,
        train_labeled: report.pool,
        budgets: table.params.budgets.clone(),
        heldout_instructions: report.heldout_instructions,
        overlapping_instructions: report.overlapping_instructions,
    });
    manifest.write(&args.dataset)?;
    output::note(&format!(
        "split {} (seed {}, by {}): {} labeled; {} held out, {} for training; {} unlabeled",
        args.dataset.display(),
        args.seed,
        table.params.holdout_by,
        thousands(report.labeled),
        thousands(report.heldout),
        thousands(report.pool),
        thousands(table.rows.len() as u64 - report.labeled),
    ));
    output::note(&format!(
        "budgets (labeled training episodes, nested): {}",
        table
            .params
            .budgets
            .iter()
            .map(|b| thousands(*b))
            .collect::<Vec<_>>()
            .join(" > ")
    ));
    let scenes: Vec<String> = report
        .heldout_per_scene
        .iter()
        .map(|(s, n)| format!("{s} ({n})"))
        .collect();
    output::note(&format!("held out per scene: {}", scenes.join(", ")));
    output::note(&format!(
        "instruction overlap: {} of {} held-out instructions also occur in training (exact string); retrieval on the rest measures generalization to new phrasings",
        report.overlapping_instructions, report.heldout_instructions
    ));
    Ok(Outcome::Clean)
}
