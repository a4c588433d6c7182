//! Properties of plans: the GRIF goal rule, every pair once per epoch, grouped batches
//! sharing scenes, determinism, staleness, and the reader.

#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    clippy::cast_lossless,
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::too_many_lines,
    clippy::needless_range_loop,
    missing_docs,
    reason = "tests fail loudly on unexpected errors and compare exact values on purpose"
)]

use std::collections::HashMap;
use std::path::Path;

use grifdata_format::rng::Rng;
use grifdata_format::splits::{SplitTable, write_splits};
use grifdata_format::{
    EpisodeProvenance, EpisodeRecord, ImageCodec, Manifest, SourceKind, SourceRange, sample,
};
use grifdata_plan::{
    GoalStrategy, Plan, PlanError, PlanOptions, build_epoch, make_pairs, make_plan, plan_dir,
    positive_classes, training_episodes,
};
use grifdata_split::{HoldoutBy, HoldoutSize, SplitOptions, split};

/// A random manifest: `n` episodes over `scenes` scenes, lengths 2..=40, a share labeled with
/// instructions from a pool of `instructions`.
fn random_manifest(
    rng: &mut Rng,
    n: u64,
    scenes: u64,
    instructions: u64,
    labeled: f64,
) -> (Manifest, Vec<String>) {
    let tasks: Vec<String> = (0..instructions)
        .map(|i| format!("task number {i}"))
        .collect();
    let episodes = (0..n)
        .map(|i| EpisodeRecord {
            episode_index: i,
            provenance: EpisodeProvenance {
                episode_id: format!("{i:016x}"),
                source: 0,
                range: SourceRange::Whole,
                source_kind: SourceKind::Teleop,
                scene_id: Some(format!("scene_{}", rng.below(scenes))),
                instruction: (rng.unit() < labeled)
                    .then(|| tasks[rng.below(instructions) as usize].clone()),
                instruction_variants: Vec::new(),
            },
            length: 2 + rng.below(39),
        })
        .collect();
    let manifest = Manifest {
        format_version: 1,
        grifdata_version: "test".into(),
        sources: Vec::new(),
        episodes,
        split: None,
        shard: None,
    };
    (manifest, tasks)
}

fn split_of(manifest: &Manifest, budgets: Option<Vec<u64>>) -> SplitTable {
    split(
        manifest,
        &SplitOptions {
            holdout: HoldoutSize::Default,
            budgets,
            seed: 0,
            by: HoldoutBy::Episode,
        },
    )
    .unwrap()
    .0
}

#[test]
fn grif_rule_frequencies() {
    let mut rng = Rng::new(3, 0);
    let (mut finals, mut total, mut expected) = (0u64, 0u64, 0.0);
    let mut offsets = vec![0u64; 10];
    for _ in 0..200_000 {
        let length = 2 + rng.below(30);
        let t = rng.below(length - 1);
        let g = GoalStrategy::Grif.sample(&mut rng, t, length, false);
        assert!(g > t && g < length, "goal {g} for frame {t} of {length}");
        total += 1;
        // Final with probability 1/2, plus the uniform draw landing on it.
        expected += 0.5 + 0.5 / (length - 1 - t) as f64;
        if g == length - 1 {
            finals += 1;
        }
        // Labeled episodes always keep the final frame.
        assert_eq!(
            GoalStrategy::Grif.sample(&mut rng, t, length, true),
            length - 1
        );
    }
    for _ in 0..50_000 {
        offsets[(GoalStrategy::Grif.sample(&mut rng, 0, 11, false) - 1) as usize] += 1;
    }
    // Final half the time, plus the uniform draws that land on the final frame.
    let share = finals as f64 / total as f64;
    let expected = expected / total as f64;
    assert!(
        (share - expected).abs() < 0.005,
        "final share {share}, expected {expected}"
    );
    // Intermediate goals are uniform over t+1..=T-1: for T = 11, t = 0 the frames 1..9
    // should each get about the same count.
    let mid = &offsets[..9];
    let mean = mid.iter().sum::<u64>() as f64 / 9.0;
    for c in mid {
        assert!((*c as f64 - mean).abs() < 0.1 * mean, "{offsets:?}");
    }
    // Exactly 1/2 + 1/2 * 1/10 for T = 11, t = 0.
    let final_11 = offsets[9] as f64 / offsets.iter().sum::<u64>() as f64;
    assert!((final_11 - 0.55).abs() < 0.05, "{final_11}");
}

#[test]
fn every_strategy_aims_ahead() {
    let mut rng = Rng::new(9, 1);
    for strategy in [
        GoalStrategy::Grif,
        GoalStrategy::Uniform,
        GoalStrategy::Geometric,
        GoalStrategy::LastUpweighted,
    ] {
        let mut sum_offset = 0.0;
        for _ in 0..20_000 {
            let length = 2 + rng.below(50);
            let t = rng.below(length - 1);
            let g = strategy.sample(&mut rng, t, length, false);
            assert!(
                g > t && g < length,
                "{strategy:?}: goal {g} for frame {t} of {length}"
            );
            sum_offset += (g - t) as f64;
            assert_eq!(strategy.sample(&mut rng, t, length, true), length - 1);
        }
        assert!(sum_offset > 20_000.0);
    }
    // last-upweighted: offset d in 1..=4 has weight d, so P(d) = d / 10.
    let mut counts = [0u32; 4];
    for _ in 0..40_000 {
        counts[(GoalStrategy::LastUpweighted.sample(&mut rng, 0, 5, false) - 1) as usize] += 1;
    }
    for (d, c) in counts.iter().enumerate() {
        let expected = 40_000.0 * (d + 1) as f64 / 10.0;
        assert!(
            (f64::from(*c) - expected).abs() < 0.06 * expected,
            "{counts:?}"
        );
    }
}

#[test]
fn every_pair_exactly_once_per_epoch_on_random_datasets() {
    let mut rng = Rng::new(11, 0);
    for case in 0..40 {
        let n = 50 + rng.below(600);
        let (scenes, instructions, share) =
            (1 + rng.below(30), 1 + rng.below(60), 0.3 + 0.6 * rng.unit());
        let (manifest, tasks) = random_manifest(&mut rng, n, scenes, instructions, share);
        let table = split_of(&manifest, None);
        let budget = table.params.budgets[rng.below(table.params.budgets.len() as u64) as usize];
        let episodes = training_episodes(&manifest, &table, budget, &tasks).unwrap();
        // Held-out episodes never enter the plan; the budget's labeled count is exact.
        let heldout: std::collections::HashSet<&str> = table
            .rows
            .iter()
            .filter(|r| r.heldout)
            .map(|r| r.episode_id.as_str())
            .collect();
        assert!(
            episodes
                .iter()
                .all(|e| !heldout.contains(e.episode_id.as_str()))
        );
        assert_eq!(episodes.iter().filter(|e| e.labeled).count() as u64, budget);
        let (pairs, _) = make_pairs(&episodes);
        if pairs.len() < 2 {
            continue;
        }
        let mut options = PlanOptions::new(budget);
        options.seed = case;
        options.batch_size = 2 + rng.below(pairs.len() as u64 - 1) as usize;
        options.grouped_fraction = [0.0, 0.5, 1.0, rng.unit()][case as usize % 4];
        options.scenes_per_group = 1 + rng.below(6) as usize;
        for epoch in 0..3 {
            let batches = build_epoch(&pairs, &options, epoch);
            let mut seen = vec![0u32; pairs.len()];
            for (ids, lead) in &batches {
                assert!(
                    ids.len() <= options.batch_size,
                    "batch of {} > {}",
                    ids.len(),
                    options.batch_size
                );
                assert!(*lead <= ids.len());
                for id in ids {
                    seen[*id as usize] += 1;
                }
                // Positive classes are equal exactly when tasks are.
                let classes = positive_classes(&pairs, ids);
                for (a, ia) in ids.iter().enumerate() {
                    for (b, ib) in ids.iter().enumerate() {
                        let same = pairs[*ia as usize].task_index == pairs[*ib as usize].task_index;
                        assert_eq!(classes[a] == classes[b], same);
                    }
                }
            }
            assert!(
                seen.iter().all(|c| *c == 1),
                "case {case} epoch {epoch}: not every pair once"
            );
            let fewest = pairs.len().div_ceil(options.batch_size);
            assert!(
                batches.len() >= fewest && batches.len() <= fewest + options.scenes_per_group + 1
            );
        }
        // Epochs differ.
        if pairs.len() > 4 {
            assert_ne!(
                build_epoch(&pairs, &options, 0),
                build_epoch(&pairs, &options, 1)
            );
        }
    }
}

#[test]
fn grouped_part_concentrates_scenes() {
    let mut rng = Rng::new(5, 0);
    let (manifest, tasks) = random_manifest(&mut rng, 8000, 24, 400, 0.5);
    let table = split_of(&manifest, Some(vec![3000]));
    let episodes = training_episodes(&manifest, &table, 3000, &tasks).unwrap();
    let (pairs, _) = make_pairs(&episodes);
    let options = PlanOptions::new(3000);
    let (mut shuffled_scenes, mut grouped_scenes, mut n) = (0usize, 0usize, 0usize);
    let (mut shuffled_same, mut grouped_same, mut neg_s, mut neg_g) = (0u64, 0u64, 0u64, 0u64);
    let count = |ids: &[u32], same: &mut u64, neg: &mut u64| {
        let mut scenes: Vec<u32> = ids.iter().map(|i| pairs[*i as usize].scene).collect();
        for a in ids {
            for b in ids {
                let (a, b) = (&pairs[*a as usize], &pairs[*b as usize]);
                if a.task_index != b.task_index {
                    *neg += 1;
                    *same += u64::from(a.scene == b.scene);
                }
            }
        }
        scenes.sort_unstable();
        scenes.dedup();
        scenes.len()
    };
    for (ids, lead) in build_epoch(&pairs, &options, 0) {
        shuffled_scenes += count(&ids[..lead], &mut shuffled_same, &mut neg_s);
        grouped_scenes += count(&ids[lead..], &mut grouped_same, &mut neg_g);
        n += 1;
    }
    let shuffled_share = shuffled_same as f64 / neg_s as f64;
    let grouped_share = grouped_same as f64 / neg_g as f64;
    // 24 scenes: a shuffled half of 128 sees nearly all; 4 interleaved streams see about 4-8.
    assert!(shuffled_scenes as f64 / n as f64 > 20.0);
    assert!(
        (grouped_scenes as f64 / n as f64) < 10.0,
        "{}",
        grouped_scenes as f64 / n as f64
    );
    assert!(
        grouped_share > 3.0 * shuffled_share,
        "grouped {grouped_share} shuffled {shuffled_share}"
    );
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

fn sample_dataset(path: &Path, episodes: u64) {
    let instructions = [
        "pick up the red block",
        "open the drawer",
        "wipe the table",
        "close the drawer",
    ];
    let plan: Vec<(u64, Option<&str>)> = (0..episodes)
        .map(|e| {
            (
                3 + e % 5,
                (e % 4 != 3).then(|| instructions[(e as usize / 2) % 4]),
            )
        })
        .collect();
    sample::write_dataset(path, (8, 8), &plan, ImageCodec::Png).unwrap();
}

fn split_on_disk(root: &Path, seed: u64) {
    let manifest = Manifest::read(root).unwrap().unwrap();
    let table = split(
        &manifest,
        &SplitOptions {
            holdout: HoldoutSize::Count(6),
            budgets: Some(vec![20, 10]),
            seed,
            by: HoldoutBy::Episode,
        },
    )
    .unwrap()
    .0;
    write_splits(root, &table).unwrap();
}

#[test]
fn plans_are_deterministic_and_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    sample_dataset(&root, 48);
    split_on_disk(&root, 0);
    let mut options = PlanOptions::new(20);
    options.batch_size = 8;
    options.epochs = 3;
    options.goal_samples = 2;
    let info = make_plan(&root, &options, &()).unwrap();
    let first = files(&plan_dir(&root, 20, 0));
    assert_eq!(first.len(), 5);
    make_plan(&root, &options, &()).unwrap();
    assert_eq!(
        first,
        files(&plan_dir(&root, 20, 0)),
        "same inputs, different bytes"
    );
    options.seed = 1;
    make_plan(&root, &options, &()).unwrap();
    let other = files(&plan_dir(&root, 20, 1));
    let batches = |f: &[(String, Vec<u8>)]| {
        f.iter()
            .find(|(n, _)| n == "batches.parquet")
            .unwrap()
            .1
            .clone()
    };
    assert_ne!(
        batches(&first),
        batches(&other),
        "seeds 0 and 1 gave the same batches"
    );

    let plan = Plan::open(&root, 20, 0).unwrap();
    assert_eq!(plan.info, info);
    assert_eq!(plan.pairs.len(), 20);
    let mut per_epoch: HashMap<u32, Vec<u32>> = HashMap::new();
    for b in plan.batches().unwrap() {
        let b = b.unwrap();
        assert_eq!(b.pair_ids.len(), b.positive_class.len());
        per_epoch.entry(b.epoch).or_default().extend(&b.pair_ids);
    }
    assert_eq!(per_epoch.len(), 3);
    for ids in per_epoch.values_mut() {
        ids.sort_unstable();
        assert_eq!(*ids, (0..20).collect::<Vec<u32>>());
    }
    let goals: Vec<_> = plan.goals().unwrap().map(Result::unwrap).collect();
    assert_eq!(goals.len() as u64, info.counts.goal_rows);
    assert_eq!(info.counts.goal_rows, 2 * info.counts.training_frames);
    let length: HashMap<&str, u64> = plan
        .episodes
        .iter()
        .map(|e| (e.episode_id.as_str(), e.length))
        .collect();
    for g in &goals {
        let len = length[g.episode_id.as_str()];
        assert!(u64::from(g.goal_frame_index) > u64::from(g.frame_index));
        assert!(u64::from(g.goal_frame_index) < len);
        if g.labeled {
            assert!(g.goal_is_final);
        }
    }
}

#[test]
fn stale_plans_are_refused_and_appends_are_not() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    sample_dataset(&root, 48);
    split_on_disk(&root, 0);
    let mut options = PlanOptions::new(10);
    options.batch_size = 4;
    make_plan(&root, &options, &()).unwrap();
    Plan::open(&root, 10, 0).unwrap();

    // Remaking the split with another seed moves episodes: the plan is stale.
    split_on_disk(&root, 7);
    let err = Plan::open(&root, 10, 0).unwrap_err();
    assert!(matches!(err, PlanError::Stale { .. }), "{err}");
    assert!(err.to_string().contains("rerun `grifdata plan`"), "{err}");

    // A dataset rewritten with other episodes under the same rows is stale too.
    split_on_disk(&root, 0);
    make_plan(&root, &options, &()).unwrap();
    let plans = root.join("meta/grif/plans");
    let saved = dir.path().join("plans");
    std::fs::rename(&plans, &saved).unwrap();
    std::fs::remove_dir_all(&root).unwrap();
    sample_dataset(&root, 20);
    std::fs::rename(&saved, &plans).unwrap();
    let err = Plan::open(&root, 10, 0).unwrap_err();
    assert!(err.to_string().contains("is stale"), "{err}");
}

#[test]
fn bad_parameters_name_the_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    sample_dataset(&root, 48);
    let err = make_plan(&root, &PlanOptions::new(10), &()).unwrap_err();
    assert!(
        err.to_string().contains("run `grifdata split` first"),
        "{err}"
    );
    split_on_disk(&root, 0);
    let err = make_plan(&root, &PlanOptions::new(15), &()).unwrap_err();
    assert!(
        err.to_string()
            .contains("budget 15 is not in the split (its budgets are [20, 10])"),
        "{err}"
    );
    let err = make_plan(&root, &PlanOptions::new(10), &()).unwrap_err();
    assert!(
        err.to_string()
            .contains("batch size 256 is larger than the 10 contrastive pairs"),
        "{err}"
    );
    let mut options = PlanOptions::new(10);
    options.grouped_fraction = -0.1;
    assert!(
        make_plan(&root, &options, &())
            .unwrap_err()
            .to_string()
            .contains("outside [0, 1]")
    );
    // A split made before the dataset changed.
    let manifest = Manifest::read(&root).unwrap().unwrap();
    let mut fewer = manifest.clone();
    fewer.episodes.pop();
    let table = split_of(&fewer, Some(vec![10]));
    write_splits(&root, &table).unwrap();
    let err = make_plan(&root, &PlanOptions::new(10), &()).unwrap_err();
    assert!(
        err.to_string()
            .contains("covers 47 episodes but the dataset has 48"),
        "{err}"
    );
}
