//! Behaviour cloning of the policy: each method learns what its task input tells it, a run
//! repeats bit for bit, and a killed run resumes to the same weights.

use std::path::Path;

use crate::common::colour_dataset_with;
use crate::run::CrashAfter;
use grifdata_train::bc::{PolicyMethod, PolicyModel, PolicyOptions, train_policy};

/// Every frame of a colour-`c` episode has action x = c / 7 - 0.5 and gripper open: the
/// action can only be told from the instruction (or the goal image's colour).
fn action(c: usize) -> [f32; 7] {
    [c as f32 / 7.0 - 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
}

fn options(method: PolicyMethod) -> PolicyOptions {
    let mut o = PolicyOptions::new(method, 160);
    o.steps = 60;
    o.batch_size = 32;
    o.lr = 3e-3;
    o.checkpoint_every = 20;
    o.augment = false;
    o
}

/// The policy's tensors as bits, policy and towers.
fn weights(run: &Path) -> Vec<(String, Vec<u32>)> {
    let m = PolicyModel::load(run).unwrap();
    m.policy
        .params
        .iter()
        .chain(&m.towers.params)
        .map(|t| (t.name.clone(), t.data.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

/// What the policy predicts for each colour's instruction on the same grey frame (each
/// row: its chunk of actions).
fn predicted(m: &PolicyModel) -> Vec<Vec<f64>> {
    let names: Vec<String> = crate::common::COLORS
        .iter()
        .map(|(n, _)| format!("paint the block {n}"))
        .collect();
    let texts: Vec<&str> = names.iter().map(String::as_str).collect();
    let z = m.instruction_embeddings(&texts).unwrap();
    let frames: Vec<Vec<u8>> = names.iter().map(|_| vec![128u8; 16 * 16 * 3]).collect();
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    let states = vec![vec![0.0; 7]; refs.len()];
    m.act(&refs, &refs, 16, 16, &z, &states)
}

/// Predicted x-action for each colour's instruction.
fn predicted_x(run: &Path) -> Vec<f64> {
    predicted(&PolicyModel::load(run).unwrap())
        .iter()
        .map(|a| a[0])
        .collect()
}

#[test]
fn language_conditioned_policies_follow_the_instruction() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset_with(&root, 160, action);
    for method in [PolicyMethod::Lcbc, PolicyMethod::Grif] {
        let mut o = options(method);
        o.steps = 150;
        let run = dir.path().join(method.name());
        let m = train_policy(&root, &run, &o, false, &()).unwrap();
        assert_eq!(m.labeled_episodes, 160);
        if method == PolicyMethod::Grif {
            // Goal rows on every training frame but the last of each episode, language rows
            // on the labeled ones, and the alignment loss.
            assert_eq!(m.goal_rows, 2 * m.episodes);
            assert!(m.final_goal_loss.is_some() && m.final_align_loss.is_some());
        } else {
            assert!(m.final_goal_loss.is_none() && m.final_align_loss.is_none());
        }
        // On the held-out episodes (never trained on), told their instructions, the x-action
        // error is a fraction of always predicting the mean.
        assert_eq!(m.heldout_action_error.len(), 7);
        assert!(
            m.heldout_action_error[0] < 0.5,
            "{}: held-out error {:?}",
            method.name(),
            m.heldout_action_error
        );
        // The same grey frame, eight instructions: the predicted x-action follows the
        // colour named (its true value is c / 7 - 0.5, a spread of 1).
        let x = predicted_x(&run);
        let spread =
            x.iter().copied().fold(f64::MIN, f64::max) - x.iter().copied().fold(f64::MAX, f64::min);
        let err: f64 = x
            .iter()
            .enumerate()
            .map(|(c, v)| (v - f64::from(action(c)[0])).abs())
            .sum::<f64>()
            / 8.0;
        assert!(
            spread > 0.5 && err < 0.15,
            "{}: predicted {x:?} (mean error {err:.3})",
            method.name()
        );
        // The text tower tells the eight colours' instructions apart, and the closest pair's
        // cosine is the one the loaded model gives.
        let apart = m.task_separation.as_ref().unwrap();
        assert_eq!((apart.instructions, apart.pairs), (8, 28), "{apart:?}");
        assert_eq!(apart.alike_pairs, 0, "{apart:?}");
        let model = PolicyModel::load(&run).unwrap();
        let embedded = model
            .instruction_embeddings(&[apart.closest.0.as_str(), apart.closest.1.as_str()])
            .unwrap();
        let d = embedded.len() / 2;
        let cos: f64 = (0..d)
            .map(|k| f64::from(embedded[k]) * f64::from(embedded[d + k]))
            .sum();
        assert!(
            (cos - apart.closest.2).abs() < 1e-5,
            "{cos} against {apart:?}"
        );
        assert!(
            apart.mean_cosine <= apart.closest.2 && apart.closest.2 < grifdata_train::bc::ALIKE
        );
    }
}

#[test]
fn a_policy_run_repeats_and_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset_with(&root, 160, action);
    let o = options(PolicyMethod::Grif);
    train_policy(&root, &dir.path().join("a"), &o, false, &()).unwrap();
    train_policy(&root, &dir.path().join("b"), &o, false, &()).unwrap();
    assert_eq!(
        weights(&dir.path().join("a")),
        weights(&dir.path().join("b"))
    );
    let err = train_policy(&root, &dir.path().join("a"), &o, false, &()).unwrap_err();
    assert!(
        matches!(err, grifdata_train::TrainError::RunExists { .. }),
        "{err}"
    );
    // Continuing it with other options is refused, naming them.
    let mut other = o.clone();
    other.lr = 1e-2;
    let err = train_policy(&root, &dir.path().join("a"), &other, true, &()).unwrap_err();
    assert!(
        matches!(&err, grifdata_train::TrainError::RunChanged { fields, .. } if fields == "lr"),
        "{err}"
    );
    // Killed after step 45 (last checkpoint 40): resuming ends on the same weights and log.
    crash_then_resume(&root, &dir.path().join("c"), &o, 45);
    assert_eq!(
        weights(&dir.path().join("c")),
        weights(&dir.path().join("a"))
    );
    let log = |run: &str| std::fs::read_to_string(dir.path().join(run).join("log.jsonl")).unwrap();
    assert_eq!(log("c").lines().count(), 60);
    assert_eq!(log("c"), log("a"));
}

#[test]
fn out_of_range_policy_options_are_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let with = |ema: f32, strength: f32| {
        let mut o = options(PolicyMethod::Grif);
        o.ema = ema;
        o.augment_strength = strength;
        o
    };
    let bad = [
        ("ema", with(1.0, 1.0)),
        ("ema", with(-0.1, 1.0)),
        ("augment_strength", with(0.0, 0.0)),
        ("augment_strength", with(0.0, 5.0)),
    ];
    for (field, o) in bad {
        let err = train_policy(&dir.path().join("no-dataset"), &run, &o, false, &()).unwrap_err();
        assert!(err.to_string().contains(field), "{field}: {err}");
        assert!(!run.exists(), "{field}: the run directory was made");
    }
}

/// Runs `o` into `run` until a simulated crash after step `after`, then resumes it to the end.
fn crash_then_resume(root: &Path, run: &Path, o: &PolicyOptions, after: u64) {
    let crashed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        train_policy(root, run, o, false, &CrashAfter::new(after))
    }));
    assert!(crashed.is_err(), "the simulated crash did not happen");
    train_policy(root, run, o, true, &()).unwrap();
}

/// The last step's weights of a finished run (its checkpoint), loaded as a policy.
fn last_weights(run: &Path, scratch: &Path) -> Vec<(String, Vec<u32>)> {
    std::fs::create_dir_all(scratch).unwrap();
    std::fs::copy(
        run.join("checkpoint.safetensors"),
        scratch.join("policy.safetensors"),
    )
    .unwrap();
    std::fs::copy(run.join("tokenizer.json"), scratch.join("tokenizer.json")).unwrap();
    weights(scratch)
}

#[test]
fn an_averaging_run_keeps_the_average_repeats_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset_with(&root, 160, action);
    let mut o = options(PolicyMethod::Grif);
    o.ema = 0.9;
    let a = dir.path().join("a");
    train_policy(&root, &a, &o, false, &()).unwrap();
    // The average does not change training: the last weights are those of the same run
    // without it, and the finished policy is not them.
    let mut plain = o.clone();
    plain.ema = 0.0;
    train_policy(&root, &dir.path().join("plain"), &plain, false, &()).unwrap();
    let last = last_weights(&a, &dir.path().join("last"));
    assert_eq!(last, weights(&dir.path().join("plain")));
    let kept = weights(&a);
    let differ = kept.iter().zip(&last).filter(|(k, l)| k.1 != l.1).count();
    assert!(
        differ * 2 > kept.len(),
        "only {differ} of {} tensors differ from the last step's",
        kept.len()
    );
    // Each averaged value lies within the span of the run: near the last weights, not at
    // the start (a decay of 0.9 remembers about 10 steps).
    let bits = |v: &[u32]| v.iter().map(|b| f32::from_bits(*b)).collect::<Vec<_>>();
    let (k, l) = (bits(&kept[0].1), bits(&last[0].1));
    let gap: f32 = k.iter().zip(&l).map(|(x, y)| (x - y).abs()).sum::<f32>() / k.len() as f32;
    let size: f32 = l.iter().map(|y| y.abs()).sum::<f32>() / l.len() as f32;
    assert!(
        gap > 0.0 && gap < 0.1 * size,
        "mean gap {gap} against mean size {size}"
    );
    // It repeats bit for bit, and a killed run resumes to the same average.
    train_policy(&root, &dir.path().join("b"), &o, false, &()).unwrap();
    assert_eq!(weights(&dir.path().join("b")), kept);
    crash_then_resume(&root, &dir.path().join("c"), &o, 45);
    assert_eq!(weights(&dir.path().join("c")), kept);
}

#[test]
fn frozen_towers_need_an_alignment_run_keep_its_towers_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset_with(&root, 160, action);
    let mut o = options(PolicyMethod::Grif);
    o.freeze_towers = true;
    let err = train_policy(&root, &dir.path().join("f"), &o, false, &()).unwrap_err();
    assert!(err.to_string().contains("alignment run"), "{err}");
    // With one: the towers stay the alignment run's, and a killed run resumes to the same
    // weights (the optimizer covers the policy only).
    let mut t = grifdata_train::TrainOptions::new(160);
    t.steps = 10;
    t.batch_size = 64;
    let align = dir.path().join("align");
    grifdata_train::train(&root, &align, &t, false, &()).unwrap();
    o.align_run = Some(align.clone());
    train_policy(&root, &dir.path().join("f"), &o, false, &()).unwrap();
    let stored = PolicyModel::load(&dir.path().join("f")).unwrap();
    let before = std::fs::read(align.join("checkpoint.safetensors")).unwrap();
    let tensors = safetensors::SafeTensors::deserialize(&before).unwrap();
    for t in &stored.towers.params {
        let bytes: Vec<u8> = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(
            tensors.tensor(&t.name).unwrap().data(),
            &bytes[..],
            "{}",
            t.name
        );
    }
    crash_then_resume(&root, &dir.path().join("g"), &o, 45);
    assert_eq!(
        weights(&dir.path().join("g")),
        weights(&dir.path().join("f"))
    );
}

#[test]
fn a_frozen_policy_run_teaches_the_text_tower_alone_what_the_goal_policy_follows() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset_with(&root, 160, action);
    let mut o = options(PolicyMethod::Grif);
    o.steps = 150;
    o.freeze_policy = true;
    let err = train_policy(&root, &dir.path().join("f"), &o, false, &()).unwrap_err();
    assert!(err.to_string().contains("finished policy run"), "{err}");
    // The goal policy, trained once on goal images alone: its text tower is untrained.
    let base = dir.path().join("base");
    let mut g = options(PolicyMethod::Gcbc);
    g.steps = 150;
    let gm = train_policy(&root, &base, &g, false, &()).unwrap();
    // A goal policy is told no words: there is no text tower's separation to report.
    assert!(gm.task_separation.is_none());
    let error = |x: &[f64]| -> f64 {
        x.iter()
            .enumerate()
            .map(|(c, v)| (v - f64::from(action(c)[0])).abs())
            .sum::<f64>()
            / 8.0
    };
    let before = error(&predicted_x(&base));
    o.init_run = Some(base.clone());
    let m = train_policy(&root, &dir.path().join("f"), &o, false, &()).unwrap();
    // No goal rows (they would train the fixed parts); language rows and the alignment.
    assert!(m.final_goal_loss.is_none(), "{m:?}");
    assert!(m.final_language_loss.is_some() && m.final_align_loss.is_some());
    // The policy and h are the base's, bit for bit; the text tower is not.
    let (was, now) = (weights(&base), weights(&dir.path().join("f")));
    assert_eq!(was.len(), now.len());
    let mut text_changed = 0;
    for ((name, a), (name2, b)) in was.iter().zip(&now) {
        assert_eq!(name, name2);
        if name.starts_with("text.") || name == "logit_scale" {
            text_changed += usize::from(a != b);
        } else {
            assert!(a == b, "{name} changed in a frozen-policy run");
        }
    }
    assert!(text_changed > 0, "the text tower did not train");
    // Told by words, the fixed goal policy now acts on the colour named.
    let after = error(&predicted_x(&dir.path().join("f")));
    assert!(
        after < 0.15 && after < before / 2.0,
        "mean x error by words {before:.3} before, {after:.3} after"
    );
    // A killed run resumes to the same weights (the optimizer covers the text tower only).
    crash_then_resume(&root, &dir.path().join("r"), &o, 100);
    assert_eq!(weights(&dir.path().join("r")), now);
}

#[test]
fn a_chunking_policy_predicts_the_next_actions_each_following_the_instruction() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset_with(&root, 160, action);
    let mut o = options(PolicyMethod::Lcbc);
    o.steps = 150;
    o.chunk = 3;
    let run = dir.path().join("chunked");
    train_policy(&root, &run, &o, false, &()).unwrap();
    let m = PolicyModel::load(&run).unwrap();
    assert_eq!(m.chunk(), 3);
    let chunks = predicted(&m);
    for (c, chunk) in chunks.iter().enumerate() {
        assert_eq!(chunk.len(), 21);
        // Every action of an episode is its colour's, so each of the three is too (the
        // third of the last frame's chunk lies past the end: it repeats the last action).
        for (k, a) in chunk.chunks(7).enumerate() {
            let want = f64::from(action(c)[0]);
            assert!(
                (a[0] - want).abs() < 0.2,
                "colour {c}, action {k}: x {:.3}, want {want:.3} ({chunk:?})",
                a[0]
            );
            assert!((a[6] - 1.0).abs() < 0.2, "gripper {:.3}", a[6]);
        }
    }
}
