//! `grifdata plan DATASET --budget B`.

use grifdata_plan::{GoalStrategy, PlanOptions, make_plan, plan_dir};

use super::thousands;
use crate::cli::{GoalStrategyArg, PlanArgs};
use crate::exit::Outcome;
use crate::{output, progress};

/// Options from the command line.
pub fn options(args: &PlanArgs) -> PlanOptions {
    PlanOptions {
        budget: args.budget,
        seed: args.seed,
        epochs: args.epochs,
        batch_size: args.batch_size,
        grouped_fraction: args.grouped_fraction,
        scenes_per_group: args.scenes_per_group,
        goal_strategy: match args.goal_strategy {
            GoalStrategyArg::Grif => GoalStrategy::Grif,
            GoalStrategyArg::Uniform => GoalStrategy::Uniform,
            GoalStrategyArg::Geometric => GoalStrategy::Geometric,
            GoalStrategyArg::LastUpweighted => GoalStrategy::LastUpweighted,
        },
        goal_samples: args.goal_samples,
    }
}

pub fn run(args: &PlanArgs, quiet: bool) -> anyhow::Result<Outcome> {
    grifdata_format::reader::check_complete(&args.dataset)?;
    let bar = progress::Bar::new("", quiet);
    let info = make_plan(&args.dataset, &options(args), &bar)?;
    bar.finish();
    let c = &info.counts;
    let s = &info.batch_statistics;
    output::note(&format!(
        "plan {}: budget {} seed {}: {} pairs ({} instructions, {} scenes) from {} labeled of {} training episodes",
        plan_dir(&args.dataset, args.budget, args.seed).display(),
        args.budget,
        args.seed,
        thousands(c.pairs),
        c.instructions,
        c.scenes,
        thousands(c.labeled_episodes),
        thousands(c.episodes),
    ));
    output::note(&format!(
        "batches: {} per epoch x {} epochs of about {:.0} pairs ({:.0} shuffled + {:.0} scene-grouped)",
        c.batches_per_epoch,
        info.params.epochs,
        s.whole.mean_pairs,
        s.shuffled.mean_pairs,
        s.grouped.mean_pairs
    ));
    output::note(&format!(
        "same-scene share of in-batch negatives: shuffled {:.1}%, grouped {:.1}%; distinct scenes per batch part: {:.1} vs {:.1}; duplicate-instruction pairs per batch: {:.1}",
        100.0 * s.shuffled.same_scene_negative_share,
        100.0 * s.grouped.same_scene_negative_share,
        s.shuffled.mean_distinct_scenes,
        s.grouped.mean_distinct_scenes,
        s.whole.mean_duplicate_instruction_pairs
    ));
    output::note(&format!(
        "goals: {} rows for {} training frames ({}); unlabeled frames aim at the final frame {:.1}% of the time, {:.1} frames ahead on average",
        thousands(c.goal_rows),
        thousands(c.training_frames),
        info.params.goal_strategy.name(),
        100.0 * info.goal_statistics.unlabeled_final_share,
        info.goal_statistics.unlabeled_mean_offset
    ));
    if args.json {
        output::json(&info)?;
    }
    Ok(Outcome::Clean)
}
