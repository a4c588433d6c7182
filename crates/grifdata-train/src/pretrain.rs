//! `grifdata pretrain`: self-supervised pretraining of the transition tower h(s0, g) on every
//! training episode, labeled or not (an option beyond the paper, whose alignment sees
//! labeled pairs only).
//!
//! The objective is contrastive between two sub-transitions of one episode: each row of a
//! batch is an episode, and its two views are (`s_a`, g) and (`s_b`, g), with g the episode's
//! final frame, a and b drawn independently from its first half, and each view augmented
//! independently. The other episodes of the batch are the negatives; batches are drawn a
//! few scenes at a time, so most negatives share the scene, and (by default) every episode
//! also enters the batch played backwards, (g, `s_a`) and (g, `s_b`), as rows of their own, so
//! the hardest negative of a transition is the same frames in the other order. The held-out
//! episodes are never seen. A training run then starts its image tower from the result
//! (`TrainOptions::init_image_tower`) and aligns as before.

use std::collections::{BTreeMap, HashSet};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use grifdata_format::rng::Rng;
use grifdata_format::splits::read_splits;
use grifdata_format::{Dataset, Manifest, Progress};
use serde::{Deserialize, Serialize};

use crate::checkpoint;
pub use crate::checkpoint::load_image_tower;
use crate::config::TaskInput;
use crate::data::{Augment, first_camera, load_frames, write_image_input};
use crate::error::{Result, TrainError, io};
use crate::loss::info_nce;
use crate::model::{Model, ModelConfig};
use crate::optim::{AdamW, OptimConfig};
use crate::run_dir::{RunDir, write_json};
use crate::step::{add_grads, apply_update};

/// Episodes per scene group of a pretraining batch.
const GROUP: usize = 64;

/// Options of a pretraining run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainOptions {
    /// Seed of the initialization, the batches and the augmentation.
    pub seed: u64,
    /// Optimizer steps.
    pub steps: u64,
    /// Episodes per batch (rows: twice as many with `reversed_negatives`).
    pub batch_size: usize,
    /// Peak learning rate.
    pub lr: f32,
    /// `AdamW` weight decay.
    pub weight_decay: f32,
    /// Image tower input (the aligned run must use the same).
    pub task_input: TaskInput,
    /// Checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Add each episode's time-reversed views (g, `s_a`), (g, `s_b`) to the batch as rows of
    /// their own: the hardest negative of a transition is then itself played backwards,
    /// the same frames in the other order, so the tower must encode the direction of the
    /// change and not only what the scene looks like. Doubles the rows of a step.
    #[serde(default)]
    pub reversed_negatives: bool,
}

impl PretrainOptions {
    /// Refuses options that cannot work (before anything is read or written).
    pub(crate) fn check(&self) -> Result<()> {
        if self.batch_size < 2 {
            return Err(TrainError::Data(
                "a contrastive batch needs at least 2 episodes".into(),
            ));
        }
        Ok(())
    }
}

impl Default for PretrainOptions {
    fn default() -> Self {
        PretrainOptions {
            seed: 0,
            steps: 600,
            batch_size: 128,
            lr: 2e-3,
            weight_decay: 0.01,
            task_input: TaskInput::S0g,
            checkpoint_every: 200,
            reversed_negatives: true,
        }
    }
}

/// `pretrain.json`: what a finished pretraining run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainMetrics {
    /// Options.
    pub options: PretrainOptions,
    /// Episodes trained on (every episode not held out).
    pub episodes: u64,
    /// Of them, episodes without an instruction.
    pub unlabeled_episodes: u64,
    /// Frames decoded.
    pub frames: u64,
    /// Loss of the last step.
    pub final_loss: f32,
    /// Share of the last 20 steps' rows whose other view was its nearest neighbour.
    pub final_view_top1: f64,
    /// Seconds in the step loop (not deterministic).
    pub train_s: f64,
}

/// One episode the pretraining draws from.
#[derive(Debug, Clone, Copy)]
struct Episode {
    index: u64,
    /// Final frame.
    last: u32,
    /// Latest start frame a view may take.
    max_start: u32,
}

/// The episodes of every scene, outside the held-out set, with frames to draw from.
fn pretrain_episodes(root: &Path, manifest: &Manifest) -> Result<(Vec<Vec<Episode>>, u64)> {
    let split = read_splits(root)?.ok_or_else(|| {
        TrainError::Data(format!(
            "{} has no split; run `grifdata split` first (pretraining never sees the held-out set)",
            root.display()
        ))
    })?;
    let heldout: HashSet<u64> = split
        .rows
        .iter()
        .filter(|r| r.heldout)
        .map(|r| r.episode_index)
        .collect();
    let mut scenes: BTreeMap<String, Vec<Episode>> = BTreeMap::new();
    let mut unlabeled = 0;
    for e in &manifest.episodes {
        if heldout.contains(&e.episode_index) || e.length < 2 {
            continue;
        }
        let last = u32::try_from(e.length - 1).unwrap_or(u32::MAX);
        unlabeled += u64::from(e.provenance.instruction.is_none());
        scenes
            .entry(e.provenance.scene_id.clone().unwrap_or_default())
            .or_default()
            .push(Episode {
                index: e.episode_index,
                last,
                max_start: last / 2,
            });
    }
    Ok((scenes.into_values().collect(), unlabeled))
}

/// The episodes of one batch: groups of up to [`GROUP`] episodes of one scene, each scene
/// drawn with a chance proportional to its episodes, no episode twice.
fn draw_batch(scenes: &[Vec<Episode>], batch: usize, rng: &mut Rng) -> Vec<Episode> {
    let total: usize = scenes.iter().map(Vec::len).sum();
    let batch = batch.min(total);
    let mut chosen: HashSet<u64> = HashSet::new();
    let mut out = Vec::with_capacity(batch);
    while out.len() < batch {
        let mut k = rng.below(total as u64) as usize;
        let scene = scenes
            .iter()
            .find(|s| {
                if k < s.len() {
                    true
                } else {
                    k -= s.len();
                    false
                }
            })
            .map_or(&[][..], Vec::as_slice);
        let mut order: Vec<usize> = (0..scene.len()).collect();
        rng.shuffle(&mut order);
        let mut room = (batch - out.len()).min(GROUP);
        for &i in &order {
            if room == 0 {
                break;
            }
            if chosen.insert(scene[i].index) {
                out.push(scene[i]);
                room -= 1;
            }
        }
    }
    out
}

/// Pretrains the transition tower on the dataset at `root`; writes `RUN_DIR/{config.json,
/// checkpoint.safetensors, pretrained.safetensors, log.jsonl, pretrain.json}`.
/// `pretrained.safetensors` is what `TrainOptions::init_image_tower` reads.
#[allow(
    clippy::many_single_char_names,
    clippy::too_many_lines,
    reason = "the names follow the math (n, d, k, w, x, dx); one pass, in the order of the math"
)]
pub fn pretrain(
    root: &Path,
    out: &Path,
    o: &PretrainOptions,
    resume: bool,
    progress: &dyn Progress,
) -> Result<PretrainMetrics> {
    o.check()?;
    let run = RunDir::open(out, resume)?;
    run.check_config(o)?;
    let ckpt = run.checkpoint();
    let dataset = Dataset::open(root)?;
    let manifest = dataset
        .manifest
        .as_ref()
        .ok_or_else(|| TrainError::Data(format!("{} has no grifdata manifest", root.display())))?;
    let (scenes, unlabeled) = pretrain_episodes(root, manifest)?;
    let episodes: u64 = scenes.iter().map(|s| s.len() as u64).sum();
    if episodes < 2 {
        return Err(TrainError::Data(format!(
            "{} has {episodes} episodes outside the held-out set; pretraining needs at least 2",
            root.display()
        )));
    }
    let mut wanted: HashSet<(u64, u32)> = HashSet::new();
    for e in scenes.iter().flatten() {
        wanted.extend((0..=e.max_start).map(|f| (e.index, f)));
        wanted.insert((e.index, e.last));
    }
    let camera = first_camera(&dataset)?;
    progress.stage("decoding frames", wanted.len() as u64);
    let frames = load_frames(&dataset, &camera, &wanted, &|done, _| {
        progress.set_done(done);
    })?;
    let in_channels = if o.task_input == TaskInput::S0g { 6 } else { 3 };
    // The text tower is not trained here; its vocabulary size only shapes unused tensors.
    let config = ModelConfig::grif_small(2, in_channels);
    let optim_config = OptimConfig {
        lr: o.lr,
        warmup: (o.steps / 10).clamp(1, 2000),
        steps: o.steps,
        weight_decay: o.weight_decay,
        clip_norm: 1.0,
    };
    let (mut model, mut optim, start) =
        run.start_or_resume(optim_config, || Ok(Model::new(config, o.seed)))?;
    run.write_config(o)?;
    let log_path = run.file("log.jsonl");
    let (mut log, kept) = run.reopen_log("log.jsonl", start)?;
    let mut recent: Vec<(f32, f64)> = kept
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| Some((v["loss"].as_f64()? as f32, v["view_top1"].as_f64()?)))
        .collect();
    // Each episode's views: forward, and (with reversed negatives) backwards as rows of
    // their own after the forward ones.
    let directions: &[bool] = if o.reversed_negatives && o.task_input == TaskInput::S0g {
        &[false, true]
    } else {
        &[false]
    };
    let per = in_channels * model.config.image_size * model.config.image_size;
    progress.stage("pretraining steps", o.steps);
    let started = Instant::now();
    for step in start..o.steps {
        let mut rng = Rng::new(o.seed, 0x5052_4554_0000_0000 ^ step);
        let rows = draw_batch(&scenes, o.batch_size, &mut rng);
        let batch: Vec<(Episode, bool)> = directions
            .iter()
            .flat_map(|&backwards| rows.iter().map(move |e| (*e, backwards)))
            .collect();
        let n = batch.len();
        let (mut a, mut b) = (vec![0.0; n * per], vec![0.0; n * per]);
        for (k, (e, backwards)) in batch.iter().enumerate() {
            for view in [&mut a, &mut b] {
                let s = rng.below(u64::from(e.max_start) + 1) as u32;
                let aug = Augment::random(&mut rng);
                let (from, to) = if *backwards { (e.last, s) } else { (s, e.last) };
                write_image_input(
                    &frames,
                    e.index,
                    from,
                    to,
                    o.task_input,
                    &model.config,
                    &aug,
                    &mut view[k * per..(k + 1) * per],
                )?;
            }
        }
        let (loss, top1, grad_norm) = contrastive_step(&mut model, &mut optim, &a, &b, n);
        recent.push((loss, top1));
        let line = serde_json::json!({
            "step": step, "loss": loss, "view_top1": top1, "grad_norm": grad_norm,
            "lr": crate::optim::learning_rate(&optim.config, step), "batch": n,
        });
        writeln!(log, "{line}").map_err(io("write", &log_path))?;
        progress.set_done(step + 1);
        progress.status(&format!(
            "loss {loss:.3}, other view nearest {:.0}%",
            100.0 * top1
        ));
        let done = step + 1;
        if done % o.checkpoint_every.max(1) == 0 || done == o.steps {
            checkpoint::save(&ckpt, &model, Some(&optim), done)?;
        }
    }
    checkpoint::save(&run.file("pretrained.safetensors"), &model, None, o.steps)?;
    let tail = &recent[recent.len().saturating_sub(20)..];
    let metrics = PretrainMetrics {
        options: o.clone(),
        episodes,
        unlabeled_episodes: unlabeled,
        frames: frames.len() as u64,
        final_loss: tail.last().map_or(f32::NAN, |t| t.0),
        final_view_top1: tail.iter().map(|t| t.1).sum::<f64>() / tail.len().max(1) as f64,
        train_s: started.elapsed().as_secs_f64(),
    };
    write_json(&run.file("pretrain.json"), &metrics)?;
    Ok(metrics)
}

/// One step of the two-view loss: both views through the image tower, symmetric `InfoNCE`
/// with each row's positive its own other view, gradients of both summed, `AdamW`. Returns
/// the loss, the share of rows whose nearest other-view row is their own, and the
/// gradient norm.
#[allow(
    clippy::many_single_char_names,
    reason = "the names follow the math (n, d, k, w, x, dx)"
)]
fn contrastive_step(
    model: &mut Model,
    optim: &mut AdamW,
    a: &[f32],
    b: &[f32],
    n: usize,
) -> (f32, f64, f32) {
    let m: &Model = model;
    let ((ea, ca), (eb, cb)) = rayon::join(
        || m.image_forward(a, n, true),
        || m.image_forward(b, n, true),
    );
    let classes: Vec<u32> = (0..n as u32).collect();
    let theta = m.params[m.logit_scale].data[0];
    let d = m.config.embed;
    let out = info_nce(&ea, &eb, n, d, &classes, theta);
    let top1 = nearest_is_own(&ea, &eb, n, d);
    let (mut grads, mut gb) = (m.zero_grads(), m.zero_grads());
    rayon::join(
        || m.image_backward(&ca, &out.d_text, &mut grads),
        || m.image_backward(&cb, &out.d_image, &mut gb),
    );
    add_grads(&mut grads, gb);
    grads[m.logit_scale][0] += out.d_theta;
    drop((ca, cb));
    (out.loss, top1, apply_update(model, optim, &mut grads))
}

/// Share of rows of `a` whose most similar row of `b` (cosine) is the same row.
fn nearest_is_own(a: &[f32], b: &[f32], n: usize, d: usize) -> f64 {
    let (mut a, mut b) = (a.to_vec(), b.to_vec());
    crate::loss::normalize_rows(&mut a, d);
    crate::loss::normalize_rows(&mut b, d);
    let mut sim = vec![0.0; n * n];
    crate::gemm::gemm(n, d, n, &a, false, &b, true, &mut sim, 0.0);
    let hits = (0..n)
        .filter(|&i| {
            let row = &sim[i * n..(i + 1) * n];
            row.iter().all(|&s| s <= row[i])
        })
        .count();
    hits as f64 / n.max(1) as f64
}
