//! `grifdata split DATASET`.

use grifdata_format::ExistingOutput;
use grifdata_split::{HoldoutBy, HoldoutSize, SplitOptions};

use super::thousands;
use crate::cli::{HoldoutByArg, SplitArgs};
use crate::exit::Outcome;
use crate::output;

/// The library options of a `grifdata split` command line.
pub fn options(args: &SplitArgs) -> SplitOptions {
    SplitOptions {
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
    }
}

pub fn run(args: &SplitArgs) -> anyhow::Result<Outcome> {
    let existing = if args.force {
        ExistingOutput::Replace
    } else {
        ExistingOutput::Refuse
    };
    split_and_print(&args.dataset, &options(args), existing).map_err(|e| {
        match e.downcast_ref::<grifdata_split::SplitError>() {
            Some(grifdata_split::SplitError::AlreadySplit { .. }) => {
                crate::flags::with_fix(e, "pass --force to replace it")
            }
            _ => e,
        }
    })?;
    Ok(Outcome::Clean)
}

/// Splits the dataset and prints what the split holds; shared with `grifdata demo`.
pub fn split_and_print(
    dataset: &std::path::Path,
    options: &SplitOptions,
    existing: ExistingOutput,
) -> anyhow::Result<()> {
    let (table, report) = grifdata_split::apply(dataset, options, existing)?;
    output::note(&format!(
        "split {} (seed {}, by {}): {} labeled; {} held out, {} for training; {} unlabeled",
        dataset.display(),
        options.seed,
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
    Ok(())
}
