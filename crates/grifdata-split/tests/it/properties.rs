//! Split rules on random datasets: nesting, disjointness, exact budgets, stratification,
//! determinism, stability under appending, and the bad-input messages.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use grifdata_format::splits::check_splits;
use grifdata_format::{EpisodeProvenance, EpisodeRecord, Manifest, SourceKind, SourceRange};
use grifdata_split::{HoldoutBy, HoldoutSize, SplitError, SplitOptions, split};

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 >> 33
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

fn episode(i: u64, rng: &mut Lcg, labeled_per_mille: u64) -> EpisodeRecord {
    let labeled = rng.below(1000) < labeled_per_mille;
    EpisodeRecord {
        episode_index: i,
        provenance: EpisodeProvenance {
            episode_id: format!("{:016x}", i.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xABCD),
            source: 0,
            range: SourceRange::Whole,
            source_kind: SourceKind::Teleop,
            scene_id: Some(format!("scene_{}", rng.below(9))),
            instruction: labeled.then(|| format!("task {}", rng.below(40))),
            instruction_variants: Vec::new(),
        },
        length: 10,
    }
}

fn manifest(episodes: Vec<EpisodeRecord>) -> Manifest {
    Manifest {
        format_version: 1,
        grifdata_version: "test".into(),
        sources: Vec::new(),
        episodes,
        split: None,
        shard: None,
    }
}

fn options(budgets: Option<Vec<u64>>) -> SplitOptions {
    SplitOptions {
        holdout: HoldoutSize::Default,
        budgets,
        seed: 0,
        by: HoldoutBy::Episode,
    }
}

#[test]
fn random_datasets_always_give_nested_disjoint_exact_stratified_splits() {
    let mut rng = Lcg(11);
    for case in 0..150 {
        let n = 20 + rng.below(600);
        let per_mille = 150 + rng.below(700);
        let m = manifest((0..n).map(|i| episode(i, &mut rng, per_mille)).collect());
        let labeled = m
            .episodes
            .iter()
            .filter(|e| e.provenance.instruction.is_some())
            .count();
        if labeled < 2 {
            continue;
        }
        let by = [HoldoutBy::Episode, HoldoutBy::Scene, HoldoutBy::Instruction][case % 3];
        let mut opts = options(None);
        opts.by = by;
        opts.seed = rng.below(5);
        let (table, report) = match split(&m, &opts) {
            Ok(result) => result,
            // Whole-scene / whole-instruction holdouts can legitimately swallow every label.
            Err(SplitError::Option(bad)) if by != HoldoutBy::Episode => {
                assert!(bad.problem.contains("labeled training"), "{bad}");
                continue;
            }
            Err(e) => panic!("case {case}: {e}"),
        };
        let problems = check_splits(&table, &m);
        assert!(problems.is_empty(), "case {case}: {problems:?}");
        assert_eq!(report.pool + report.heldout, report.labeled);
        if by == HoldoutBy::Episode {
            // Every scene with at least two labeled episodes has one held out.
            let mut scenes = std::collections::BTreeMap::<String, (u64, u64)>::new();
            for (e, r) in m.episodes.iter().zip(&table.rows) {
                if e.provenance.instruction.is_some() {
                    let entry = scenes
                        .entry(e.provenance.scene_id.clone().unwrap())
                        .or_default();
                    entry.0 += 1;
                    entry.1 += u64::from(r.heldout);
                }
            }
            for (scene, (labeled, held)) in scenes {
                assert!(
                    labeled < 2 || held > 0,
                    "case {case}: {scene} has {labeled} labeled, none held out"
                );
            }
        }
        if by == HoldoutBy::Scene {
            // A held-out scene is held out entirely.
            for (e, r) in m.episodes.iter().zip(&table.rows) {
                let scene_held = m
                    .episodes
                    .iter()
                    .zip(&table.rows)
                    .any(|(x, y)| x.provenance.scene_id == e.provenance.scene_id && y.heldout);
                if e.provenance.instruction.is_some() {
                    assert_eq!(r.heldout, scene_held, "case {case}");
                }
            }
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_split_and_another_differs() {
    let mut rng = Lcg(3);
    let m = manifest((0..400).map(|i| episode(i, &mut rng, 400)).collect());
    let a = split(&m, &options(None)).unwrap().0;
    let b = split(&m, &options(None)).unwrap().0;
    assert_eq!(a, b);
    let mut other = options(None);
    other.seed = 1;
    assert_ne!(split(&m, &other).unwrap().0.rows, a.rows);
}

#[test]
fn appending_episodes_leaves_existing_assignments_unchanged() {
    let mut rng = Lcg(5);
    let all: Vec<EpisodeRecord> = (0..900).map(|i| episode(i, &mut rng, 500)).collect();
    let before = manifest(all[..600].to_vec());
    let after = manifest(all.clone());
    let mut opts = options(Some(vec![150, 100, 50]));
    opts.holdout = HoldoutSize::Fraction(0.2);
    let (a, _) = split(&before, &opts).unwrap();
    let (b, _) = split(&after, &opts).unwrap();
    for (x, y) in a.rows.iter().zip(&b.rows) {
        assert_eq!(x.episode_id, y.episode_id);
        assert_eq!(x.heldout, y.heldout, "episode {} moved", x.episode_id);
        // A member of a budget stays a member, unless appended episodes ranked before it.
        for k in 0..3 {
            if y.in_budget[k] {
                assert!(
                    x.in_budget[k]
                        || !x.labeled
                        || x.heldout
                        || a.rows.iter().filter(|r| r.in_budget[k]).count() as u64
                            == a.params.budgets[k]
                );
            }
        }
    }
}

#[test]
fn bad_requests_state_the_counts_and_a_fix() {
    let mut rng = Lcg(9);
    let m = manifest((0..100).map(|i| episode(i, &mut rng, 300)).collect());
    let too_big = split(&m, &options(Some(vec![700, 500]))).unwrap_err();
    // Named by its options field, so the CLI can name its flag.
    assert!(
        matches!(&too_big, SplitError::Option(bad) if bad.option == "budgets" && bad.value == "700,500"),
        "{too_big:?}"
    );
    let too_big = too_big.to_string();
    assert!(
        too_big.contains("exceeds") && too_big.contains("labeled training episodes"),
        "{too_big}"
    );
    let ascending = split(&m, &options(Some(vec![10, 20])))
        .unwrap_err()
        .to_string();
    assert!(ascending.contains("strictly descending"), "{ascending}");
    let duplicate = split(&m, &options(Some(vec![20, 20])))
        .unwrap_err()
        .to_string();
    assert!(duplicate.contains("strictly descending"), "{duplicate}");
    let mut all_out = options(None);
    all_out.holdout = HoldoutSize::Fraction(1.0);
    assert!(
        split(&m, &all_out)
            .unwrap_err()
            .to_string()
            .contains("no training labels")
    );
    let unlabeled = manifest((0..10).map(|i| episode(i, &mut rng, 0)).collect());
    let none = split(&unlabeled, &options(None)).unwrap_err().to_string();
    assert!(none.contains("no labeled episodes (10 episodes"), "{none}");
}
