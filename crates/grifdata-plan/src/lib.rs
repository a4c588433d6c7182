//! `grifdata plan`: the seeded, precomputed inputs of GRIF training, written to
//! `meta/grif/plans/budget-{B}-seed-{S}/` so that a run is reproducible and its batches can be
//! audited (the official code draws them inside tf.data, out of sight).
//!
//! - `episodes.parquet`: the budget's training episodes (held-out ones never appear), with
//!   whether their instruction is visible at this budget;
//! - `pairs.parquet`: one contrastive pair (first frame, final frame, task) per labeled
//!   training episode of the budget;
//! - `batches.parquet`: per epoch, batches of pair ids. Each pair is used once per epoch;
//!   a `1 - grouped_fraction` share of every batch comes from a full shuffle, the rest from a
//!   scene-grouped order (see [`build_epoch`]); `positive_class` marks pairs sharing an
//!   instruction, the positives of the multi-positive `InfoNCE` loss;
//! - `goals.parquet`: a hindsight goal for every training frame of every episode
//!   ([`GoalStrategy`]);
//! - `plan.json`: parameters, the split they rest on, counts, a fingerprint of the episodes
//!   used (a plan whose episodes changed is refused as stale), and batch statistics.
//!
//! Frames are referenced by stable episode id plus frame index, so appending episodes to the
//! dataset leaves a plan valid. Memory grows with the number of episodes, not frames: goals
//! stream to Parquet in fixed-size row batches.

mod error;
mod reader;
mod write;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use grifdata_format::splits::{SplitParams, SplitTable, check_splits, read_splits};
use grifdata_format::{BadOption, Manifest, Progress};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

pub use error::{PlanError, Result};
use grifdata_format::rng::Rng;
pub use reader::{Batch, Batches, GoalRow, Goals, Plan};

/// Layout version of a plan directory.
pub const PLAN_FORMAT_VERSION: u32 = 1;
/// Where plans live, relative to the dataset root.
pub const PLANS_DIR: &str = "meta/grif/plans";

/// The directory of the plan for `budget` and `seed`.
#[must_use]
pub fn plan_dir(root: &Path, budget: u64, seed: u64) -> PathBuf {
    root.join(PLANS_DIR)
        .join(format!("budget-{budget}-seed-{seed}"))
}

/// How a training frame's goal is chosen (the final frame is `T - 1`, the current `t`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GoalStrategy {
    /// The paper's rule: labeled episodes keep their final frame; unlabeled ones use the final
    /// frame with probability 1/2, else a frame drawn uniformly from `t+1..=T-1`.
    Grif,
    /// Uniform over `t+1..=T-1` for unlabeled episodes.
    Uniform,
    /// `t + k`, `k` geometric with p = 0.2 (mean 5 ticks, 1 s at 5 Hz), capped at `T - 1`.
    Geometric,
    /// `t+1..=T-1` with weight proportional to the distance from `t`: later frames likelier.
    LastUpweighted,
}

impl GoalStrategy {
    /// The name used on the command line and in `plan.json`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            GoalStrategy::Grif => "grif",
            GoalStrategy::Uniform => "uniform",
            GoalStrategy::Geometric => "geometric",
            GoalStrategy::LastUpweighted => "last-upweighted",
        }
    }

    /// The goal frame for frame `t` of an episode of `length` frames (`t < length - 1`).
    /// Labeled episodes always get their final frame: their instruction describes it.
    pub fn sample(self, rng: &mut Rng, t: u64, length: u64, labeled: bool) -> u64 {
        let last = length - 1;
        debug_assert!(t < last);
        if labeled {
            return last;
        }
        let ahead = last - t; // >= 1
        match self {
            GoalStrategy::Grif => {
                if rng.next_u64() & 1 == 0 {
                    last
                } else {
                    t + 1 + rng.below(ahead)
                }
            }
            GoalStrategy::Uniform => t + 1 + rng.below(ahead),
            GoalStrategy::Geometric => {
                // Inverse CDF of the geometric distribution on 1, 2, ...
                let u = 1.0 - rng.unit(); // (0, 1]
                let k = (u.ln() / (0.8f64).ln()).floor() as u64 + 1;
                (t + k).min(last)
            }
            GoalStrategy::LastUpweighted => {
                // Weights 1..=ahead; pick by inverting the triangular cumulative sum.
                let total = ahead * (ahead + 1) / 2;
                let r = rng.below(total);
                // Smallest d with d(d+1)/2 > r.
                let mut d = (((8.0 * r as f64 + 1.0).sqrt() - 1.0) / 2.0).floor() as u64;
                while d * (d + 1) / 2 <= r {
                    d += 1;
                }
                while d > 1 && (d - 1) * d / 2 > r {
                    d -= 1;
                }
                t + d
            }
        }
    }
}

/// What to plan (recorded as `params` in `plan.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanOptions {
    /// Annotation budget (one of the split's).
    pub budget: u64,
    /// Seed of every draw.
    pub seed: u64,
    /// Epochs of batches.
    pub epochs: u32,
    /// Pairs per batch (the last batches of an epoch may hold one fewer: an epoch's pairs are
    /// spread evenly over `ceil(pairs / batch_size)` batches).
    pub batch_size: usize,
    /// Share of each batch drawn from the scene-grouped order.
    pub grouped_fraction: f64,
    /// Scenes interleaved in the grouped part of a batch.
    pub scenes_per_group: usize,
    /// Goal relabeling rule.
    pub goal_strategy: GoalStrategy,
    /// Goal samples per training frame.
    pub goal_samples: u32,
}

impl PlanOptions {
    /// The defaults of `grifdata plan` for `budget`.
    #[must_use]
    pub fn new(budget: u64) -> Self {
        PlanOptions {
            budget,
            seed: 0,
            epochs: 1,
            batch_size: 256,
            grouped_fraction: 0.5,
            scenes_per_group: 4,
            goal_strategy: GoalStrategy::Grif,
            goal_samples: 1,
        }
    }
}

/// Counts of what the plan holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanCounts {
    /// Training episodes (labeled at this budget + unlabeled).
    pub episodes: u64,
    /// Of which their instruction is visible at this budget.
    pub labeled_episodes: u64,
    /// Of which unlabeled (including labeled episodes beyond the budget, whose instruction
    /// training must not see).
    pub unlabeled_episodes: u64,
    /// Labeled episodes with a single frame (no pair possible).
    pub single_frame_episodes: u64,
    /// Contrastive pairs.
    pub pairs: u64,
    /// Distinct instructions among the pairs.
    pub instructions: u64,
    /// Distinct scenes among the pairs.
    pub scenes: u64,
    /// Batches per epoch.
    pub batches_per_epoch: u64,
    /// Batches in all.
    pub batches: u64,
    /// Training frames (frames with a later frame to aim at).
    pub training_frames: u64,
    /// Rows of `goals.parquet`.
    pub goal_rows: u64,
}

/// Statistics of one part of the batches (means over batches).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct HalfStatistics {
    /// Pairs per batch in this part.
    pub mean_pairs: f64,
    /// Distinct scenes per batch.
    pub mean_distinct_scenes: f64,
    /// Of all in-batch negatives (ordered pairs of different instructions), the share whose
    /// two episodes come from the same scene: the hard negatives.
    pub same_scene_negative_share: f64,
    /// Pairs of the batch sharing an instruction (positives besides the diagonal).
    pub mean_duplicate_instruction_pairs: f64,
}

/// Batch statistics for the shuffled part, the grouped part and whole batches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct BatchStatistics {
    /// The fully shuffled part.
    pub shuffled: HalfStatistics,
    /// The scene-grouped part.
    pub grouped: HalfStatistics,
    /// Whole batches.
    pub whole: HalfStatistics,
}

/// Goal statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct GoalStatistics {
    /// Share of unlabeled-frame goals that are the final frame.
    pub unlabeled_final_share: f64,
    /// Mean distance from the frame to its goal, in frames, over unlabeled frames.
    pub unlabeled_mean_offset: f64,
}

/// `plan.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanInfo {
    /// [`PLAN_FORMAT_VERSION`].
    pub format_version: u32,
    /// Parameters.
    pub params: PlanOptions,
    /// The split the plan rests on.
    pub split: SplitParams,
    /// `sha256:` over the plan's episodes (id, row, length, labeled at this budget).
    pub fingerprint: String,
    /// Counts.
    pub counts: PlanCounts,
    /// Batch statistics.
    pub batch_statistics: BatchStatistics,
    /// Goal statistics.
    pub goal_statistics: GoalStatistics,
}

/// One training episode of the plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlanEpisode {
    /// Stable id.
    pub episode_id: String,
    /// Row in the dataset's episode table when planned.
    pub episode_index: u64,
    /// Frames.
    pub length: u64,
    /// Scene id (`""` when unknown).
    pub scene_id: String,
    /// Its instruction is visible at this budget.
    pub labeled: bool,
    /// Task index of the instruction when labeled.
    pub task_index: Option<u64>,
}

/// One contrastive pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pair {
    /// Row of the plan's episode list.
    pub episode: u32,
    /// Dataset episode row.
    pub episode_index: u64,
    /// Start frame (0).
    pub start_frame: u32,
    /// Goal frame (the final one).
    pub goal_frame: u32,
    /// Task index of the instruction.
    pub task_index: u64,
    /// Scene number (first-appearance order among the plan's episodes).
    pub scene: u32,
}

/// The fingerprint of a plan's episodes on top of a split.
#[must_use]
pub fn fingerprint(episodes: &[PlanEpisode], split: &SplitParams) -> String {
    let mut h = Sha256::new();
    h.update(serde_json::to_vec(split).unwrap_or_default());
    for e in episodes {
        h.update(
            format!(
                "\n{}\t{}\t{}\t{}",
                e.episode_id, e.episode_index, e.length, e.labeled
            )
            .as_bytes(),
        );
    }
    grifdata_format::manifest::hash_string(&h.finalize())
}

/// The training episodes of `budget`: every non-held-out episode, labeled when its
/// instruction is inside the budget.
pub fn training_episodes(
    manifest: &Manifest,
    split: &SplitTable,
    budget: u64,
    tasks: &[String],
) -> Result<Vec<PlanEpisode>> {
    let problems = check_splits(split, manifest);
    if !problems.is_empty() {
        return Err(PlanError::SplitStale(problems.join("; ")));
    }
    let Some(k) = split.params.budgets.iter().position(|b| *b == budget) else {
        return Err(PlanError::BudgetNotInSplit {
            budget,
            budgets: split.params.budgets.clone(),
        });
    };
    let task_of: HashMap<&str, u64> = tasks
        .iter()
        .enumerate()
        .map(|(i, t)| (t.as_str(), i as u64))
        .collect();
    let by_id: HashMap<&str, &grifdata_format::EpisodeRecord> = manifest
        .episodes
        .iter()
        .map(|e| (e.provenance.episode_id.as_str(), e))
        .collect();
    let mut out = Vec::new();
    for row in &split.rows {
        if row.heldout {
            continue;
        }
        let Some(record) = by_id.get(row.episode_id.as_str()) else {
            return Err(PlanError::SplitStale(format!(
                "split row {} names episode {}, which the manifest lacks",
                row.episode_index, row.episode_id
            )));
        };
        let labeled = row.in_budget.get(k).copied().unwrap_or(false);
        let task_index = if labeled {
            let instruction = record.provenance.instruction.as_deref().unwrap_or_default();
            Some(*task_of.get(instruction).ok_or_else(|| {
                PlanError::SplitStale(format!(
                    "episode {}'s instruction {instruction:?} is not in meta/tasks.parquet",
                    record.provenance.episode_id
                ))
            })?)
        } else {
            None
        };
        out.push(PlanEpisode {
            episode_id: record.provenance.episode_id.clone(),
            episode_index: record.episode_index,
            length: record.length,
            scene_id: record.provenance.scene_id.clone().unwrap_or_default(),
            labeled,
            task_index,
        });
    }
    Ok(out)
}

/// The pairs of the labeled episodes, and how many labeled episodes had a single frame.
#[must_use]
pub fn make_pairs(episodes: &[PlanEpisode]) -> (Vec<Pair>, u64) {
    let mut scenes: HashMap<&str, u32> = HashMap::new();
    let mut pairs = Vec::new();
    let mut single = 0;
    for (i, e) in episodes.iter().enumerate() {
        let next = scenes.len() as u32;
        let scene = *scenes.entry(e.scene_id.as_str()).or_insert(next);
        let Some(task_index) = e.task_index else {
            continue;
        };
        if e.length < 2 {
            single += 1;
            continue;
        }
        pairs.push(Pair {
            episode: i as u32,
            episode_index: e.episode_index,
            start_frame: 0,
            goal_frame: (e.length - 1) as u32,
            task_index,
            scene,
        });
    }
    (pairs, single)
}

/// One epoch's batches: the pair ids of each batch with the number of leading entries that
/// came from the shuffled order.
///
/// The rule: shuffle all pairs; the first `round(P * (1 - grouped_fraction))` form the shuffled
/// pool, the rest the grouped pool. The grouped pool is ordered by scene (scenes in a random
/// order, pairs in shuffled order within a scene) and cut into `scenes_per_group` contiguous
/// segments; batch `b` takes the `b`-th of `n` even parts of the shuffled pool and of every
/// segment, `n` being the smallest count from `ceil(P / batch_size)` up for which no batch
/// exceeds `batch_size`. So every pair appears exactly once, batches differ in size by at
/// most `1 + scenes_per_group`, and the grouped part of a batch reads
/// `scenes_per_group` streams that each advance through the scenes, like the official
/// loader's interleave of a few storage-order files.
#[must_use]
#[allow(
    clippy::many_single_char_names,
    reason = "p, n, k, a, z follow the rule's description above"
)]
pub fn build_epoch(pairs: &[Pair], options: &PlanOptions, epoch: u32) -> Vec<(Vec<u32>, usize)> {
    let p = pairs.len();
    if p == 0 {
        return Vec::new();
    }
    let mut rng = Rng::new(options.seed, 0x6261_7463_6800_0000 | u64::from(epoch));
    let mut order: Vec<u32> = (0..p as u32).collect();
    rng.shuffle(&mut order);
    let shuffled_n = ((p as f64) * (1.0 - options.grouped_fraction)).round() as usize;
    let shuffled_n = shuffled_n.min(p);
    let (shuffled, grouped) = order.split_at(shuffled_n);
    let scene_count = pairs
        .iter()
        .map(|x| x.scene)
        .max()
        .map_or(0, |m| m as usize + 1);
    let mut scene_rank: Vec<u32> = (0..scene_count as u32).collect();
    rng.shuffle(&mut scene_rank);
    let mut grouped = grouped.to_vec();
    grouped.sort_by_key(|id| scene_rank[pairs[*id as usize].scene as usize]);
    // More streams than batch slots cannot all be served; the loop below then terminates
    // at n = P at the latest, where every part holds at most one pair.
    let shuffled_slots = usize::from(!shuffled.is_empty());
    let k = options
        .scenes_per_group
        .clamp(1, (options.batch_size - shuffled_slots).max(1));
    let segment_lens: Vec<usize> = (0..k)
        .map(|s| (s + 1) * grouped.len() / k - s * grouped.len() / k)
        .collect();
    // The smallest batch count for which even the largest batch fits.
    let mut n = p.div_ceil(options.batch_size);
    while shuffled.len().div_ceil(n) + segment_lens.iter().map(|l| l.div_ceil(n)).sum::<usize>()
        > options.batch_size
    {
        n += 1;
    }
    let part = |len: usize, b: usize| (b * len / n, (b + 1) * len / n);
    let segments: Vec<&[u32]> = (0..k)
        .map(|s| {
            let (a, z) = (s * grouped.len() / k, (s + 1) * grouped.len() / k);
            &grouped[a..z]
        })
        .collect();
    (0..n)
        .map(|b| {
            let (a, z) = part(shuffled.len(), b);
            let mut ids = shuffled[a..z].to_vec();
            let lead = ids.len();
            for seg in &segments {
                let (a, z) = part(seg.len(), b);
                ids.extend_from_slice(&seg[a..z]);
            }
            (ids, lead)
        })
        .collect()
}

/// Dense positive classes of a batch: entries sharing a task get the same class, numbered in
/// order of first appearance.
#[must_use]
pub fn positive_classes(pairs: &[Pair], ids: &[u32]) -> Vec<u32> {
    let mut classes: HashMap<u64, u32> = HashMap::new();
    ids.iter()
        .map(|id| {
            let next = classes.len() as u32;
            *classes
                .entry(pairs[*id as usize].task_index)
                .or_insert(next)
        })
        .collect()
}

/// Accumulates [`HalfStatistics`].
#[derive(Debug, Default)]
pub(crate) struct HalfAccumulator {
    batches: u64,
    pairs: u64,
    scenes: u64,
    negatives: u64,
    same_scene_negatives: u64,
    duplicates: u64,
}

impl HalfAccumulator {
    pub(crate) fn add(&mut self, pairs: &[Pair], ids: &[u32]) {
        if ids.is_empty() {
            return;
        }
        self.batches += 1;
        self.pairs += ids.len() as u64;
        let mut scenes: Vec<u32> = ids.iter().map(|i| pairs[*i as usize].scene).collect();
        scenes.sort_unstable();
        scenes.dedup();
        self.scenes += scenes.len() as u64;
        for (x, a) in ids.iter().enumerate() {
            let a = &pairs[*a as usize];
            for b in &ids[x + 1..] {
                let b = &pairs[*b as usize];
                if a.task_index == b.task_index {
                    self.duplicates += 1;
                } else {
                    self.negatives += 2;
                    if a.scene == b.scene {
                        self.same_scene_negatives += 2;
                    }
                }
            }
        }
    }

    pub(crate) fn finish(&self) -> HalfStatistics {
        let per = |v: u64| {
            if self.batches == 0 {
                0.0
            } else {
                v as f64 / self.batches as f64
            }
        };
        HalfStatistics {
            mean_pairs: per(self.pairs),
            mean_distinct_scenes: per(self.scenes),
            same_scene_negative_share: if self.negatives == 0 {
                0.0
            } else {
                self.same_scene_negatives as f64 / self.negatives as f64
            },
            mean_duplicate_instruction_pairs: per(self.duplicates),
        }
    }
}

/// Validates the options that do not need the data.
pub fn check_options(options: &PlanOptions) -> Result<()> {
    let bad = |option, value: &dyn std::fmt::Display, problem: &str| {
        Err(PlanError::from(BadOption::new(option, value, problem)))
    };
    if !(0.0..=1.0).contains(&options.grouped_fraction) {
        return bad(
            "grouped_fraction",
            &options.grouped_fraction,
            "outside [0, 1]: it is the share of each batch drawn from the scene-grouped order (0.5 = the paper's two loaders of 128)",
        );
    }
    if options.batch_size < 2 {
        return bad(
            "batch_size",
            &options.batch_size,
            "leaves no in-batch negatives; use at least 2 (the paper uses 256)",
        );
    }
    if options.epochs == 0 {
        return bad("epochs", &0, "plans no batches; use 1 or more");
    }
    if options.scenes_per_group == 0 {
        return bad("scenes_per_group", &0, "use 1 or more");
    }
    if options.goal_samples == 0 {
        return bad("goal_samples", &0, "use 1 or more");
    }
    Ok(())
}

/// Makes the plan for `options` on the dataset at `root` and writes it to
/// [`plan_dir`], replacing an earlier one only once the new one is complete.
pub fn make_plan(root: &Path, options: &PlanOptions, progress: &dyn Progress) -> Result<PlanInfo> {
    check_options(options)?;
    let manifest =
        Manifest::read(root)?.ok_or_else(|| PlanError::NoManifest(root.to_path_buf()))?;
    let split = read_splits(root)?.ok_or_else(|| PlanError::NoSplit(root.to_path_buf()))?;
    let tasks = grifdata_format::reader::read_tasks(root)?;
    make_plan_from(root, &manifest, &split, &tasks, options, progress)
}

/// [`make_plan`] on a manifest, split and task list already in memory (benchmarks, tests).
pub fn make_plan_from(
    root: &Path,
    manifest: &Manifest,
    split: &SplitTable,
    tasks: &[String],
    options: &PlanOptions,
    progress: &dyn Progress,
) -> Result<PlanInfo> {
    check_options(options)?;
    let episodes = training_episodes(manifest, split, options.budget, tasks)?;
    let (pairs, single) = make_pairs(&episodes);
    if options.batch_size > pairs.len() {
        return Err(PlanError::BatchTooLarge {
            batch_size: options.batch_size,
            pairs: pairs.len(),
            budget: options.budget,
        });
    }
    write::write_plan(
        root,
        options,
        &split.params,
        &episodes,
        &pairs,
        single,
        progress,
    )
}
