//! Self-supervised pretraining of the transition tower: it learns to tell episodes apart
//! without language, never sees the held-out set, repeats exactly, resumes after a crash to
//! the same weights, and a training run starts its image tower from it.

use std::path::Path;

use crate::common::colour_dataset;
use crate::run::CrashAfter;
use grifdata_train::model::Model;
use grifdata_train::pretrain::load_image_tower;
use grifdata_train::{PretrainOptions, TaskInput, TrainOptions, pretrain, train};

/// The image tower of a checkpoint, as the bits of each value.
fn image_tensors(path: &Path) -> Vec<(String, Vec<u32>)> {
    let mut model = Model::new(grifdata_train::model::ModelConfig::grif_small(2, 6), 99);
    load_image_tower(&mut model, path).unwrap();
    model
        .params
        .into_iter()
        .filter(|t| t.name.starts_with("image."))
        .map(|t| (t.name, t.data.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

#[test]
fn pretraining_tells_episodes_apart_repeats_resumes_and_starts_an_alignment() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    colour_dataset(&root);
    let o = PretrainOptions {
        steps: 40,
        batch_size: 64,
        lr: 3e-3,
        checkpoint_every: 20,
        ..PretrainOptions::default()
    };
    let a = pretrain(&root, &dir.path().join("a"), &o, false, &()).unwrap();
    // The held-out episodes are never decoded. Each of the others gives its first half
    // (frames 0 and 1 of 3) and its final frame.
    let split = grifdata_format::splits::read_splits(&root)
        .unwrap()
        .unwrap();
    let heldout = split.rows.iter().filter(|r| r.heldout).count() as u64;
    assert!(heldout >= 30, "{heldout} held out");
    let others = 240 - heldout;
    assert_eq!(
        (a.episodes, a.unlabeled_episodes, a.frames),
        (others, 0, 3 * others)
    );
    assert!(a.final_loss.is_finite());
    // Eight colours, so about 8 pixel-identical twins of each episode in a batch of 64: a
    // tower that sees the colour finds the own view about 1 time in 8; chance is 1 in 64.
    assert!(
        a.final_view_top1 > 3.0 / 64.0,
        "the other view is the nearest for {:.3} of rows (chance {:.3})",
        a.final_view_top1,
        1.0 / 64.0
    );

    // Same seed: the same weights, bit for bit (compared as tensors: the file's metadata
    // header is written from a hash map, in no fixed order).
    pretrain(&root, &dir.path().join("b"), &o, false, &()).unwrap();
    let weights = |run: &str| image_tensors(&dir.path().join(run).join("pretrained.safetensors"));
    assert_eq!(weights("a"), weights("b"));
    let err = pretrain(&root, &dir.path().join("a"), &o, false, &()).unwrap_err();
    assert!(
        matches!(err, grifdata_train::TrainError::RunExists { .. }),
        "{err}"
    );
    // Continuing it with other options is refused, naming them.
    let other = PretrainOptions {
        lr: 1e-2,
        ..o.clone()
    };
    let err = pretrain(&root, &dir.path().join("a"), &other, true, &()).unwrap_err();
    assert!(
        matches!(&err, grifdata_train::TrainError::RunChanged { fields, .. } if fields == "lr"),
        "{err}"
    );

    // Killed after step 30 (last checkpoint 20): resuming ends on the same weights.
    let crashed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        pretrain(
            &root,
            &dir.path().join("c"),
            &o,
            false,
            &CrashAfter::new(30),
        )
    }));
    assert!(crashed.is_err(), "the simulated crash did not happen");
    assert!(!dir.path().join("c/pretrained.safetensors").exists());
    pretrain(&root, &dir.path().join("c"), &o, true, &()).unwrap();
    assert_eq!(weights("c"), weights("a"));
    let log = std::fs::read_to_string(dir.path().join("c/log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 40);

    // An alignment run starts from the pretrained tower: at learning rate 0 its checkpoint
    // keeps every image tensor of the pretrained file, and differs from a fresh start.
    let pretrained = dir.path().join("a/pretrained.safetensors");
    let mut t = TrainOptions::new(160);
    t.steps = 2;
    t.batch_size = 64;
    t.lr = 0.0;
    t.weight_decay = 0.0;
    t.init_image_tower = Some(pretrained.clone());
    train(&root, &dir.path().join("aligned"), &t, false, &()).unwrap();
    let aligned = dir.path().join("aligned/checkpoint.safetensors");
    assert_eq!(image_tensors(&aligned), image_tensors(&pretrained));
    t.init_image_tower = None;
    train(&root, &dir.path().join("fresh"), &t, false, &()).unwrap();
    assert_ne!(
        image_tensors(&dir.path().join("fresh/checkpoint.safetensors")),
        image_tensors(&pretrained)
    );

    // A tower pretrained on the goal only does not fit a start + goal run: refused by name.
    let g = PretrainOptions {
        steps: 1,
        task_input: TaskInput::G,
        ..o.clone()
    };
    pretrain(&root, &dir.path().join("g"), &g, false, &()).unwrap();
    t.init_image_tower = Some(dir.path().join("g/pretrained.safetensors"));
    let err = train(&root, &dir.path().join("mismatch"), &t, false, &()).unwrap_err();
    assert!(err.to_string().contains("image.conv0.weight"), "{err}");
    assert!(err.to_string().contains("same task input"), "{err}");
}
