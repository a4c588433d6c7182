//! `grifdata info DATASET`.

use grifdata_format::{Dataset, DatasetSummary};

use super::{human_bytes, thousands};
use crate::cli::InfoArgs;
use crate::exit::Outcome;
use crate::output;

pub fn run(args: &InfoArgs) -> anyhow::Result<Outcome> {
    // Library errors already name the file and the fix.
    let dataset = Dataset::open(&args.dataset)?;
    let summary = DatasetSummary::of(&dataset)?;
    if args.json {
        output::json(&summary)?;
    } else {
        for line in text_lines(&summary) {
            output::data_line(&line);
        }
    }
    Ok(Outcome::Clean)
}

pub fn text_lines(s: &DatasetSummary) -> Vec<String> {
    let minutes = (s.duration_secs / 60.0).floor();
    let seconds = s.duration_secs - minutes * 60.0;
    let cameras = if s.cameras.is_empty() {
        "none".to_owned()
    } else {
        s.cameras
            .iter()
            .map(|c| format!("{} {}x{}", c.name, c.width_px, c.height_px))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let counted = |map: &std::collections::BTreeMap<String, u64>| {
        map.iter()
            .map(|(k, v)| format!("{k} ({})", thousands(*v)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let format = if s.has_manifest {
        format!("LeRobot {}, with grifdata manifest", s.codebase_version)
    } else {
        format!(
            "LeRobot {} (no grifdata manifest: provenance unknown)",
            s.codebase_version
        )
    };
    let mut lines = vec![
        format!("dataset       {}", s.path.display()),
        format!("format        {format}"),
        format!(
            "episodes      {} ({} labeled, {} unlabeled)",
            thousands(s.episodes),
            thousands(s.labeled_episodes),
            thousands(s.unlabeled_episodes)
        ),
        format!(
            "frames        {} at {} fps ({minutes:.0} min {seconds:.1} s)",
            thousands(s.frames),
            s.fps
        ),
        format!(
            "instructions  {} distinct",
            thousands(s.distinct_instructions)
        ),
        format!("cameras       {cameras}"),
        format!("state/action  {}-D / {}-D", s.state_dim, s.action_dim),
    ];
    if let Some(robot) = &s.robot_type {
        lines.push(format!("robot         {robot}"));
    }
    if !s.scenes.is_empty() {
        lines.push(format!(
            "scenes        {}: {}",
            s.scenes.len(),
            counted(&s.scenes)
        ));
    }
    if !s.source_kinds.is_empty() {
        lines.push(format!(
            "sources       {} files; {}",
            thousands(s.sources),
            counted(&s.source_kinds)
        ));
    }
    lines.extend(paraphrase_lines(s));
    if let Some(split) = &s.split {
        lines.push(format!(
            "split         seed {}, by {}: {} held out, {} labeled for training, {} unlabeled; budgets {}{}",
            split.seed,
            split.holdout_by,
            thousands(split.heldout),
            thousands(split.train_labeled),
            thousands(split.unlabeled),
            split.budgets.iter().map(ToString::to_string).collect::<Vec<_>>().join(" > "),
            if split.current { "" } else { " (stale: episodes were added; rerun `grifdata split --force`)" }
        ));
        lines.push(format!(
            "held out      {}",
            counted(&split.heldout_per_scene)
        ));
    }
    lines.push(format!(
        "size          {} on disk, {} data files",
        human_bytes(s.size_on_disk_bytes),
        s.data_files
    ));
    lines
}

/// The paraphrase lines: how many, from what, and how many instructions have how many.
fn paraphrase_lines(s: &DatasetSummary) -> Vec<String> {
    let mut lines = Vec::new();
    if s.paraphrases == 0 {
        return lines;
    }
    lines.push(format!(
        "paraphrases   {} for {} of {} instructions ({})",
        thousands(s.paraphrases),
        thousands(s.paraphrased_instructions),
        thousands(s.distinct_instructions),
        s.paraphrase_sources.join(", ")
    ));
    let without = s
        .distinct_instructions
        .saturating_sub(s.paraphrased_instructions);
    let coverage: Vec<String> = s
        .paraphrase_coverage
        .iter()
        .rev()
        .map(|(count, instructions)| format!("{} with {count}", thousands(*instructions)))
        .chain((without > 0).then(|| format!("{} with none", thousands(without))))
        .collect();
    lines.push(format!("  coverage    {}", coverage.join(", ")));
    lines
}
