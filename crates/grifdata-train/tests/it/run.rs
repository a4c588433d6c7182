//! Retrieval on constructed embeddings, and a short training run on a small dataset whose goal
//! images identify the instruction: it must beat chance by far, repeat exactly with the same
//! seed, and resume from its checkpoint.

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

use crate::common;

use common::colour_dataset;
use grifdata_train::eval::{chance, retrieval};
use grifdata_train::{TrainOptions, train};

#[test]
fn retrieval_on_constructed_embeddings() {
    // One-hot embeddings: text i matches image i exactly.
    let n = 6;
    let mut eye = vec![0.0f32; n * n];
    for i in 0..n {
        eye[i * n + i] = 1.0;
    }
    let classes: Vec<u32> = (0..n as u32).collect();
    let scenes = vec!["s".to_owned(); n];
    let r = retrieval(&eye, &eye, n, &classes, &scenes, 256);
    assert_eq!(
        (r.text_to_transition_top1, r.transition_to_text_top1),
        (1.0, 1.0)
    );
    // Images shifted by one: text i is closest to image i-1, so top-1 is 0 and top-5 counts
    // how often the right one is among the 5 best of 6 (ties rank against the model).
    let mut shifted = vec![0.0f32; n * n];
    for i in 0..n {
        shifted[i * n + (i + 1) % n] = 1.0;
    }
    let r = retrieval(&eye, &shifted, n, &classes, &scenes, 256);
    assert_eq!(r.text_to_transition_top1, 0.0);
    // The true image scores 0 like four other negatives, and one negative scores 1: five
    // negatives score at least as high, so ties counted against the model give a miss.
    assert_eq!(r.text_to_transition_top5, 0.0);
    // Duplicate instructions: items 0 and 1 share a class, so text 0 also accepts image 1.
    let classes = vec![0, 0, 1, 2, 3, 4];
    let mut swap = eye.clone();
    swap.swap(0, 1); // image 0 now looks like text 1 ...
    swap.swap(n, n + 1); // ... and image 1 like text 0
    let r = retrieval(&eye, &swap, n, &classes, &scenes, 256);
    assert_eq!(
        r.text_to_transition_top1, 1.0,
        "a positive of the same instruction counts"
    );
    // Chance: one positive among 256, top 5: 5/256.
    assert!((chance(256, 1, 5) - 5.0 / 256.0).abs() < 1e-12);
    assert!((chance(10, 2, 1) - 0.2).abs() < 1e-12);
    assert!((r.chance_top1 - (2.0 / 6.0 * 2.0 + 4.0 / 6.0) / 6.0).abs() < 1e-9);
}

#[test]
fn a_short_run_beats_chance_repeats_exactly_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset(&root);
    let mut o = TrainOptions::new(160);
    o.steps = 60;
    o.batch_size = 64;
    // A budget below the batch size trains on all its pairs per batch.
    let mut small = o.clone();
    small.budget = 160;
    small.batch_size = 256;
    small.steps = 2;
    let m = train(&root, &dir.path().join("small"), &small, false, &()).unwrap();
    assert_eq!(m.train_pairs, 160);
    o.lr = 3e-3;
    o.checkpoint_every = 30;
    let a = train(&root, &dir.path().join("a"), &o, false, &()).unwrap();
    let r = &a.retrieval_256;
    assert!(r.rows >= 30, "{r:?}");
    // 8 instructions: top-1 chance is about 1/8; the colour of the goal gives the task away.
    assert!(
        r.text_to_transition_top1 > r.chance_top1 + 0.5,
        "top-1 {} vs chance {}",
        r.text_to_transition_top1,
        r.chance_top1
    );
    assert!(a.final_loss.is_finite());

    // Same seed, same threads: the same metrics.json, byte for byte.
    train(&root, &dir.path().join("b"), &o, false, &()).unwrap();
    let read = |run: &str| std::fs::read(dir.path().join(run).join("metrics.json")).unwrap();
    assert_eq!(read("a"), read("b"));

    // A run directory with a checkpoint refuses a fresh start; --resume of a finished run
    // trains nothing more, keeps its log, and reproduces its metrics from the checkpoint.
    let err = train(&root, &dir.path().join("a"), &o, false, &()).unwrap_err();
    assert!(
        matches!(err, grifdata_train::TrainError::RunExists { .. }),
        "{err}"
    );
    // Continuing it with other options is refused, naming them.
    let other = TrainOptions {
        lr: 1e-2,
        ..o.clone()
    };
    let err = train(&root, &dir.path().join("a"), &other, true, &()).unwrap_err();
    assert!(
        matches!(&err, grifdata_train::TrainError::RunChanged { fields, .. } if fields == "lr"),
        "{err}"
    );
    let again = train(&root, &dir.path().join("a"), &o, true, &()).unwrap();
    assert_eq!(again.retrieval_256, a.retrieval_256);
    assert_eq!(
        read("a"),
        read("b"),
        "resuming a finished run changed its metrics.json"
    );
    let log = std::fs::read_to_string(dir.path().join("a/log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 60);

    // A run that dies after step 45 (its last checkpoint is step 30) resumes from the
    // checkpoint and ends exactly where the uninterrupted run ended.
    let crashed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        train(
            &root,
            &dir.path().join("c"),
            &o,
            false,
            &CrashAfter::new(45),
        )
    }));
    assert!(crashed.is_err(), "the simulated crash did not happen");
    let log = std::fs::read_to_string(dir.path().join("c/log.jsonl")).unwrap();
    assert!(
        log.lines().count() >= 30,
        "{} log lines",
        log.lines().count()
    );
    train(&root, &dir.path().join("c"), &o, true, &()).unwrap();
    assert_eq!(read("c"), read("a"));
    let log = std::fs::read_to_string(dir.path().join("c/log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 60);
}

/// Progress that panics once step `last` of a step stage ("steps", "pretraining steps")
/// has finished, like a killed process.
pub(crate) struct CrashAfter {
    last: u64,
    stepping: std::sync::atomic::AtomicBool,
}

impl CrashAfter {
    pub(crate) fn new(last: u64) -> Self {
        Self {
            last,
            stepping: std::sync::atomic::AtomicBool::new(false),
        }
    }
}

impl grifdata_format::Progress for CrashAfter {
    fn stage(&self, name: &str, _: u64) {
        self.stepping
            .store(name.ends_with("steps"), std::sync::atomic::Ordering::SeqCst);
    }
    fn set_done(&self, done: u64) {
        if self.stepping.load(std::sync::atomic::Ordering::SeqCst) {
            assert!(done < self.last, "simulated crash after step {done}");
        }
    }
}

/// The per-budget protocol: epochs over the budget's own pairs, a validation share of its
/// labeled episodes held back, the best checkpoint kept, early stopping, and held-out
/// numbers that are the selected checkpoint's (checked by re-evaluating that file).
#[test]
fn validation_selects_the_best_checkpoint_and_stops_early() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset(&root);
    let mut o = TrainOptions::new(160);
    o.epochs = Some(30);
    o.batch_size = 64;
    o.lr = 3e-3;
    o.validation = 0.2;
    o.patience = 2;
    o.eval_every = 5;
    let run = dir.path().join("v");
    let m = train(&root, &run, &o, false, &()).unwrap();
    // 160 pairs in batches of 64 make 3 batches an epoch; 30 epochs plan 90 steps.
    assert_eq!(m.steps, 90, "{m:?}");
    assert!(m.validation_episodes >= 2, "{m:?}");
    assert!(
        m.train_pairs < 160,
        "validation pairs were trained on: {m:?}"
    );

    let evals: Vec<serde_json::Value> = std::fs::read_to_string(run.join("evals.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // evals.jsonl also holds the held-out evaluations of --eval-every; the validation
    // ones carry `validation_top5`.
    let scores: Vec<(u64, f64)> = evals
        .iter()
        .filter_map(|v| Some((v["step"].as_u64()? + 1, v["validation_top5"].as_f64()?)))
        .collect();
    assert!(!scores.is_empty());
    // The selected step is the first best validation score.
    let best = scores
        .iter()
        .fold(scores[0], |b, s| if s.1 > b.1 { *s } else { b });
    assert_eq!(m.selected_step, best.0, "{scores:?}");
    assert_eq!(m.validation_top5, Some(best.1));
    // Stopping early means `patience` evaluations after the best and fewer steps logged.
    let log_lines = std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap()
        .lines()
        .count() as u64;
    let after_best = scores.iter().filter(|s| s.0 > best.0).count() as u64;
    if m.stopped_early {
        assert_eq!(after_best, o.patience, "{scores:?}");
        assert!(log_lines < m.steps, "{log_lines} steps logged");
    } else {
        assert_eq!(log_lines, m.steps);
    }
    assert!(
        scores.len() >= 3,
        "too few evaluations to test the selection: {scores:?}"
    );

    // The held-out numbers are those of best.safetensors, not of the last step.
    let copy = dir.path().join("best-only");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["config.json", "tokenizer.json"] {
        std::fs::copy(run.join(f), copy.join(f)).unwrap();
    }
    std::fs::copy(
        run.join("best.safetensors"),
        copy.join("checkpoint.safetensors"),
    )
    .unwrap();
    let (r256, _, _) = grifdata_train::evaluate_run(&copy, &root).unwrap();
    assert_eq!(r256, m.retrieval_256);

    // Resuming the finished run trains nothing more and reports the same selection.
    let again = train(&root, &run, &o, true, &()).unwrap();
    assert_eq!(again.selected_step, m.selected_step);
    assert_eq!(again.retrieval_256, m.retrieval_256);
    assert_eq!(again.stopped_early, m.stopped_early);
}
