//! `grifdata train` and `grifdata eval`: the options ([`TrainOptions`]), plan, tokenizer,
//! frame cache, prefetching batch builder, the step loop with logging, checkpoints,
//! periodic evaluation and validation, and re-evaluating a finished run ([`evaluate_run`]).
//! The run directory is a `RunDir` (`run_dir`); the held-out evaluation is
//! [`crate::heldout`]'s.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use grifdata_format::rng::Rng;
use grifdata_format::{BadOption, Dataset, Progress};
use grifdata_plan::{Plan, PlanError, PlanOptions, make_plan};
use serde::{Deserialize, Serialize};

use crate::checkpoint;
pub use crate::config::TaskInput;
use crate::data::{Augment, first_camera, load_frames, write_image_input};
use crate::error::{Result, TrainError, io};
use crate::eval::Retrieval;
use crate::heldout::{HeldOut, evaluate, heldout_set, validation_set};
use crate::model::{Dropout, Model, ModelConfig};
use crate::optim::OptimConfig;
pub use crate::run_dir::write_json;
use crate::run_dir::{RunDir, read_config};
use crate::step::{StepBatch, train_step};
use crate::tokenize::{TextTokenizer, dataset_tokenizer, pick_text, trim_tokens};

/// Options of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Annotation budget.
    pub budget: u64,
    /// Seed of the plan, the initialization, augmentation and paraphrase draws.
    pub seed: u64,
    /// Optimizer steps.
    pub steps: u64,
    /// Pairs per batch.
    pub batch_size: usize,
    /// Peak learning rate.
    pub lr: f32,
    /// Warmup steps (default a tenth of the steps, at most 2,000).
    pub warmup: Option<u64>,
    /// `AdamW` weight decay.
    pub weight_decay: f32,
    /// Image tower input.
    pub task_input: TaskInput,
    /// Sample paraphrases during training.
    pub paraphrases: bool,
    /// Augment images (random resized crop, colour jitter).
    pub augment: bool,
    /// Evaluate on the held-out set every this many steps (0: only at the end).
    pub eval_every: u64,
    /// Checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Tokenizer vocabulary size.
    pub vocab: usize,
    /// CLIP towers from this Hugging Face checkpoint directory instead of grif-small.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<PathBuf>,
    /// Train for this many epochs over the run's own pairs instead of `steps` (the step
    /// count is then epochs x the plan's batches per epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epochs: Option<u32>,
    /// With `epochs`: train at least this many steps (a small budget's epoch is one or two
    /// batches, and a few epochs of them are too few steps to learn from).
    #[serde(default)]
    pub min_steps: u64,
    /// Share of the budget's labeled episodes held back as a validation set (seeded; never
    /// the held-out set). 0: none. With one, the run evaluates on it as it trains, keeps
    /// the best checkpoint, and reports the held-out numbers of that checkpoint.
    #[serde(default)]
    pub validation: f64,
    /// Stop after this many validation evaluations without a new best (0: never stop
    /// early).
    #[serde(default)]
    pub patience: u64,
    /// With paraphrases: the chance that a labeled sample shows a paraphrase instead of
    /// its original instruction (`None`: uniform over the original and its paraphrases, 5
    /// of 6 with five).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paraphrase_rate: Option<f64>,
    /// Scale of the augmentation's ranges (1: crop area 0.8-1, jitter up to 20%).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub augment_strength: f32,
    /// Start the image tower from this pretrained checkpoint (`grifdata pretrain`'s
    /// `pretrained.safetensors`) instead of a random initialization.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_image_tower: Option<PathBuf>,
    /// Dropout in the text tower while training: the chance that a component of a token
    /// embedding or of the pooled sentence vector is zeroed ([`crate::model::Dropout`]).
    /// 0: none (the steps are then exactly those of a run without the option).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub text_dropout: f32,
}

impl TrainOptions {
    /// The run directory when none is given:
    /// `runs/budget-{B}-seed-{S}[-no-start][-no-paraphrases][-clip][-pretrained]`.
    #[must_use]
    pub fn default_run_dir(&self) -> PathBuf {
        let mut name = format!("budget-{}-seed-{}", self.budget, self.seed);
        if self.task_input == TaskInput::G {
            name.push_str("-no-start");
        }
        if !self.paraphrases {
            name.push_str("-no-paraphrases");
        }
        if self.clip.is_some() {
            name.push_str("-clip");
        }
        if self.init_image_tower.is_some() {
            name.push_str("-pretrained");
        }
        PathBuf::from("runs").join(name)
    }

    /// The augmentation's ranges: the crop's smallest share of the area and the largest
    /// relative colour jitter (0.8 and 0.2 at `augment_strength` 1).
    #[must_use]
    pub fn augment_ranges(&self) -> (f32, f32) {
        crate::data::augment_ranges(self.augment_strength)
    }

    /// Refuses options that cannot work (before anything is read or written).
    pub(crate) fn check(&self) -> Result<()> {
        if let Some(rate) = self.paraphrase_rate
            && !(0.0..=1.0).contains(&rate)
        {
            return Err(BadOption::new(
                "paraphrase_rate",
                rate,
                "outside [0, 1]: it is the chance that a sample shows a paraphrase",
            )
            .into());
        }
        crate::data::check_augment_strength(self.augment_strength)?;
        if !(0.0..0.9).contains(&self.text_dropout) {
            return Err(BadOption::new(
                "text_dropout",
                self.text_dropout,
                "use a chance in [0, 0.9): 0 is no dropout, 0.1 zeroes one component in ten",
            )
            .into());
        }
        Ok(())
    }

    /// Defaults for `budget`.
    #[must_use]
    pub fn new(budget: u64) -> Self {
        TrainOptions {
            budget,
            seed: 0,
            steps: 600,
            batch_size: 256,
            lr: 1e-3,
            warmup: None,
            weight_decay: 0.01,
            task_input: TaskInput::S0g,
            paraphrases: true,
            augment: true,
            eval_every: 0,
            checkpoint_every: 200,
            vocab: 2000,
            clip: None,
            epochs: None,
            min_steps: 0,
            validation: 0.0,
            patience: 0,
            init_image_tower: None,
            paraphrase_rate: None,
            augment_strength: 1.0,
            text_dropout: 0.0,
        }
    }
}

fn one() -> f32 {
    1.0
}

#[allow(
    clippy::trivially_copy_pass_by_ref,
    reason = "serde's skip_serializing_if signature"
)]
fn is_zero(v: &f32) -> bool {
    *v <= 0.0
}

#[allow(
    clippy::trivially_copy_pass_by_ref,
    reason = "serde's skip_serializing_if signature"
)]
fn is_one(v: &f32) -> bool {
    (*v - 1.0).abs() < f32::EPSILON
}

/// `metrics.json`: deterministic for a given seed and thread count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Budget.
    pub budget: u64,
    /// Seed.
    pub seed: u64,
    /// Image input.
    pub task_input: TaskInput,
    /// Paraphrases sampled.
    pub paraphrases: bool,
    /// Steps trained.
    pub steps: u64,
    /// Training pairs.
    pub train_pairs: u64,
    /// Held-out episodes evaluated.
    pub heldout_episodes: u64,
    /// Distinct held-out instructions.
    pub heldout_instructions: u64,
    /// Loss of the last step.
    pub final_loss: f32,
    /// Temperature at the end.
    pub temperature: f32,
    /// Retrieval in batches of 256 (paper protocol).
    pub retrieval_256: Retrieval,
    /// Retrieval in batches of 64 (official code).
    pub retrieval_64: Retrieval,
    /// Validation episodes carved out of the budget (0: no validation set).
    #[serde(default)]
    pub validation_episodes: u64,
    /// The step of the checkpoint the held-out numbers are from: the best on the
    /// validation set, or the last step without one.
    #[serde(default)]
    pub selected_step: u64,
    /// Validation top-5 text->transition of the selected checkpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_top5: Option<f64>,
    /// True when training stopped before its last step (no new best for `patience`
    /// evaluations).
    #[serde(default)]
    pub stopped_early: bool,
}

/// Makes or reuses the plan for the run; returns it with the run's step count (from
/// `epochs` when given) and the plan's batches per epoch.
pub(crate) fn ensure_plan(
    root: &Path,
    o: &TrainOptions,
    progress: &dyn Progress,
) -> Result<(Plan, u64, u64)> {
    let steps_for = |per_epoch: u64| {
        o.epochs.map_or(o.steps, |e| {
            (u64::from(e) * per_epoch.max(1)).max(o.min_steps)
        })
    };
    match Plan::open(root, o.budget, o.seed) {
        Ok(p)
            if p.info.params.batch_size == o.batch_size.min(p.pairs.len())
                && p.info.counts.batches >= steps_for(p.info.counts.batches_per_epoch) =>
        {
            let per_epoch = p.info.counts.batches_per_epoch.max(1);
            return Ok((p, steps_for(per_epoch), per_epoch));
        }
        Ok(_) | Err(PlanError::Missing(_) | PlanError::Stale { .. }) => {}
        Err(e) => return Err(e.into()),
    }
    progress.stage("planning batches", 0);
    let mut options = PlanOptions::new(o.budget);
    options.seed = o.seed;
    options.batch_size = o.batch_size;
    options.epochs = 1;
    // A budget smaller than the batch trains on all its pairs in every batch.
    let info = match make_plan(root, &options, &()) {
        Err(PlanError::BatchTooLarge { pairs, .. }) if pairs >= 2 => {
            options.batch_size = pairs;
            make_plan(root, &options, &())?
        }
        other => other?,
    };
    let per_epoch = info.counts.batches_per_epoch.max(1);
    let steps = steps_for(per_epoch);
    options.epochs = u32::try_from(steps.div_ceil(per_epoch).max(1)).unwrap_or(u32::MAX);
    if options.epochs > 1 {
        make_plan(root, &options, &())?;
    }
    Ok((Plan::open(root, o.budget, o.seed)?, steps, per_epoch))
}

/// `run.json`: what the run cost (not deterministic, so kept out of `metrics.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunInfo {
    /// Options.
    pub options: TrainOptions,
    /// Threads used.
    pub threads: usize,
    /// Parameters.
    pub parameters: usize,
    /// Vocabulary size.
    pub vocab: usize,
    /// Seconds preparing (plan, tokenizer, frame decoding).
    pub prepare_s: f64,
    /// Seconds in the step loop.
    pub train_s: f64,
    /// Mean milliseconds per step.
    pub step_ms: f64,
    /// Mean milliseconds per step spent waiting for the batch builder.
    pub data_wait_ms: f64,
}

/// Trains and evaluates; writes `RUN_DIR/{config.json, tokenizer.json, checkpoint.safetensors,
/// log.jsonl, evals.jsonl, metrics.json, run.json}`.
#[allow(
    clippy::too_many_lines,
    clippy::similar_names,
    reason = "the run in order: prepare, loop, finish; paired names of the math (x and dx, gw and gb)"
)]
pub fn train(
    root: &Path,
    out: &Path,
    o: &TrainOptions,
    resume: bool,
    progress: &dyn Progress,
) -> Result<Metrics> {
    let started = Instant::now();
    o.check()?;
    let run = RunDir::open(out, resume)?;
    let ckpt = run.checkpoint();
    let dataset = Dataset::open(root)?;
    let (plan, steps, per_epoch) = ensure_plan(root, o, progress)?;
    let resolved = TrainOptions { steps, ..o.clone() };
    let o = &resolved;
    run.check_config(o)?;
    let heldout = heldout_set(root)?;
    let tasks = &dataset.tasks;
    let validation = match &dataset.manifest {
        Some(manifest) => validation_set(manifest, &plan, tasks, o.validation, o.seed)?,
        None if o.validation > 0.0 => {
            return Err(TrainError::Data(format!(
                "{} has no grifdata manifest",
                root.display()
            )));
        }
        None => HeldOut::default(),
    };
    let held_back: HashSet<u64> = validation.episodes.iter().map(|(e, _)| *e).collect();
    // Validation every epoch, but not more often than every 25 steps (a small budget's
    // epoch is one or two steps), unless --eval-every says otherwise.
    let validate_every = if o.eval_every > 0 {
        o.eval_every
    } else {
        per_epoch.max(25)
    };
    let mut variants: HashMap<u64, Vec<String>> = HashMap::new();
    if o.paraphrases {
        for row in grifdata_format::paraphrases::read_paraphrases(root)?.unwrap_or_default() {
            variants.entry(row.task_index).or_default().push(row.text);
        }
    }
    let train_tasks: HashSet<u64> = plan.pairs.iter().map(|p| p.task_index).collect();
    progress.stage("training the tokenizer", 0);
    let tok_path = run.file("tokenizer.json");
    let in_channels = if o.task_input == TaskInput::S0g { 6 } else { 3 };
    let clip_config = o
        .clip
        .as_deref()
        .map(|dir| crate::clip::clip_config(dir, in_channels))
        .transpose()?;
    let max_len = clip_config.as_ref().map_or(16, |c| c.max_len);
    let tokenizer = if run.resume() && tok_path.exists() {
        TextTokenizer::load(&tok_path, max_len)?
    } else if let Some(dir) = &o.clip {
        let t = TextTokenizer::load(&crate::clip::clip_tokenizer(dir)?, max_len)?;
        t.save(&tok_path)?;
        t
    } else {
        let t = dataset_tokenizer(tasks, &train_tasks, &variants, o.vocab)?;
        t.save(&tok_path)?;
        t
    };

    let mut wanted: HashSet<(u64, u32)> = HashSet::new();
    for p in plan
        .pairs
        .iter()
        .filter(|p| !held_back.contains(&p.episode_index))
    {
        wanted.insert((p.episode_index, p.start_frame));
        wanted.insert((p.episode_index, p.goal_frame));
    }
    wanted.extend(heldout.frames());
    wanted.extend(validation.frames());
    let camera = first_camera(&dataset)?;
    progress.stage("decoding frames", wanted.len() as u64);
    let frames = load_frames(&dataset, &camera, &wanted, &|done, _| {
        progress.set_done(done);
    })?;
    let config =
        clip_config.unwrap_or_else(|| ModelConfig::grif_small(tokenizer.vocab_size(), in_channels));
    let optim_config = OptimConfig {
        lr: o.lr,
        warmup: o.warmup.unwrap_or((o.steps / 10).min(2000)).max(1),
        steps: o.steps,
        weight_decay: o.weight_decay,
        clip_norm: 1.0,
    };
    let (mut model, mut optim, start) = run.start_or_resume(optim_config, || {
        let mut m = match &o.clip {
            Some(dir) => Model::from_clip_config(dir, config)?,
            None => Model::new(config, o.seed),
        };
        if let Some(path) = &o.init_image_tower {
            checkpoint::load_image_tower(&mut m, path)?;
        }
        Ok(m)
    })?;
    let cfg_text = serde_json::to_string_pretty(o).unwrap_or_default();
    std::fs::write(run.file("config.json"), cfg_text)
        .map_err(io("write", &run.file("config.json")))?;
    // Logs keep only the steps before the resume point.
    let keep_before = |name: &str| run.reopen_log(name, start).map(|(f, _)| f);
    // The loss of the last step before the resume point: the final loss of a finished run
    // that is resumed (and trains nothing more) stays what it was.
    let resumed_loss = std::fs::read_to_string(run.file("log.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| start > 0 && v["step"].as_u64() == Some(start - 1))
        .and_then(|v| v["loss"].as_f64())
        .map_or(f32::NAN, |l| l as f32);
    // The validation record before the resume point: the best score and step so far, and
    // how many evaluations since it.
    let mut select = Selection::from_step(o.min_steps);
    for v in std::fs::read_to_string(run.file("evals.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["step"].as_u64().is_some_and(|s| s < start))
    {
        if let (Some(step), Some(score)) = (v["step"].as_u64(), v["validation_top5"].as_f64()) {
            select.record(step + 1, score);
        }
    }
    let mut log = keep_before("log.jsonl")?;
    let mut evals = keep_before("evals.jsonl")?;
    let best_path = run.file("best.safetensors");
    let prepare_s = started.elapsed().as_secs_f64();
    let stopped_before = !validation.episodes.is_empty() && select.exhausted(o.patience);

    // Batch builder on its own thread, one step ahead.
    let (tx, rx) = crossbeam_channel::bounded::<Result<(u64, StepBatch)>>(2);
    progress.stage("steps", o.steps);
    let loop_started = Instant::now();
    let (mut wait_ms, mut step_ms_total, mut last_loss) = (0.0, 0.0, resumed_loss);
    let mut stopped_early = stopped_before && start < o.steps;
    let model_config = model.config.clone();
    std::thread::scope(|scope| -> Result<()> {
        // Owned here, so that an early return or a panic below drops the receiver before the
        // scope joins the builder, whose next send then fails and ends it (instead of it
        // blocking forever on a full channel).
        let rx = rx;
        let plan = &plan;
        let frames = &frames;
        let tokenizer = &tokenizer;
        let variants = &variants;
        let model_config = &model_config;
        let held_back = &held_back;
        scope.spawn(move || {
            let batches = match plan.batches() {
                Ok(b) => b,
                Err(e) => {
                    let _ = tx.send(Err(e.into()));
                    return;
                }
            };
            for (step, batch) in (0..o.steps).zip(batches) {
                if step < start {
                    continue;
                }
                let built = batch.map_err(TrainError::from).and_then(|b| {
                    let mut rng = Rng::new(o.seed, 0x5354_4550_0000_0000 ^ step);
                    let per = in_channels * model_config.image_size * model_config.image_size;
                    // The validation episodes' pairs are not trained on.
                    let kept: Vec<(u32, u32)> = b
                        .pair_ids
                        .iter()
                        .zip(&b.positive_class)
                        .filter(|(id, _)| {
                            !held_back.contains(&plan.pairs[**id as usize].episode_index)
                        })
                        .map(|(id, class)| (*id, *class))
                        .collect();
                    let mut sb = StepBatch {
                        images: vec![0.0; kept.len() * per],
                        ..StepBatch::default()
                    };
                    for (k, (id, _)) in kept.iter().enumerate() {
                        let p = plan.pairs[*id as usize];
                        let aug = if o.augment {
                            Augment::random_scaled(&mut rng, o.augment_strength)
                        } else {
                            Augment::NONE
                        };
                        write_image_input(
                            frames,
                            p.episode_index,
                            p.start_frame,
                            p.goal_frame,
                            o.task_input,
                            model_config,
                            &aug,
                            &mut sb.images[k * per..(k + 1) * per],
                        )?;
                        let original = &tasks[p.task_index as usize];
                        let text = pick_text(
                            original,
                            variants.get(&p.task_index).map_or(&[][..], Vec::as_slice),
                            o.paraphrase_rate,
                            &mut rng,
                        );
                        let (ids, len) = tokenizer.encode(text)?;
                        sb.tokens.extend(ids);
                        sb.lens.push(len);
                    }
                    sb.classes = kept.iter().map(|(_, class)| *class).collect();
                    trim_tokens(&mut sb.tokens, &sb.lens, tokenizer.max_len);
                    // Drawn last, and only with dropout: a run without it draws as before.
                    if o.text_dropout > 0.0 {
                        sb.text_dropout = Some(Dropout {
                            p: o.text_dropout,
                            seed: rng.next_u64(),
                        });
                    }
                    Ok((step, sb))
                });
                if tx.send(built).is_err() {
                    return;
                }
            }
        });
        for _ in start..o.steps {
            if stopped_before {
                break;
            }
            let t = Instant::now();
            let Ok(msg) = rx.recv() else {
                return Err(TrainError::Data(
                    "the plan ran out of batches; rerun `grifdata plan` with more epochs".into(),
                ));
            };
            let (step, batch) = msg?;
            let waited = t.elapsed().as_secs_f64() * 1e3;
            wait_ms += waited;
            let t = Instant::now();
            let s = train_step(&mut model, &mut optim, &batch);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            step_ms_total += ms;
            last_loss = s.loss;
            let temperature = (-model.params[model.logit_scale].data[0]).exp();
            let sps = batch.len() as f64 / ((ms + waited) / 1e3);
            let line = serde_json::json!({
                "step": step, "loss": s.loss, "temperature": temperature, "lr": crate::optim::learning_rate(&optim.config, step),
                "grad_norm": s.grad_norm, "batch": batch.len(), "step_ms": ms, "data_wait_ms": waited,
            });
            writeln!(log, "{line}").map_err(io("write", &run.file("log.jsonl")))?;
            progress.set_done(step + 1);
            progress.status(&format!(
                "loss {:.3} temp {temperature:.3} {sps:.0} samples/s",
                s.loss
            ));
            let done = step + 1;
            if o.eval_every > 0 && done % o.eval_every == 0 && done < o.steps {
                let (r256, _) = evaluate(&model, tokenizer, frames, &heldout, o.task_input)?;
                let line = serde_json::json!({"step": step, "text_to_transition_top5": r256.text_to_transition_top5, "text_to_transition_top1": r256.text_to_transition_top1});
                writeln!(evals, "{line}").map_err(io("write", &run.file("evals.jsonl")))?;
                progress.line(&format!(
                    "step {done}: held-out top-5 text->transition {:.1}%",
                    100.0 * r256.text_to_transition_top5
                ));
            }
            let mut stop = false;
            if !validation.episodes.is_empty() && (done % validate_every == 0 || done == o.steps) {
                let (v, _) = evaluate(&model, tokenizer, frames, &validation, o.task_input)?;
                let score = v.text_to_transition_top5;
                if select.record(done, score) {
                    checkpoint::save(&best_path, &model, None, done)?;
                }
                let line = serde_json::json!({"step": step, "validation_top5": score, "validation_top1": v.text_to_transition_top1, "best_step": select.best_step});
                writeln!(evals, "{line}").map_err(io("write", &run.file("evals.jsonl")))?;
                stop = select.exhausted(o.patience);
                if stop {
                    progress.line(&format!(
                        "step {done}: no better validation top-5 for {} evaluations; stopping (best {:.1}% at step {})",
                        o.patience,
                        100.0 * select.best_score,
                        select.best_step
                    ));
                }
            }
            if stop || done % o.checkpoint_every.max(1) == 0 || done == o.steps {
                checkpoint::save(&ckpt, &model, Some(&optim), done)?;
            }
            if stop {
                stopped_early = done < o.steps;
                break;
            }
        }
        drop(rx);
        Ok(())
    })?;
    let train_s = loop_started.elapsed().as_secs_f64();
    progress.stage("evaluating", 0);
    // The held-out numbers come from the selected checkpoint only: the best on the
    // validation set when there is one, else the last step.
    let (selected, selected_step) = if validation.episodes.is_empty() || !best_path.exists() {
        (None, o.steps)
    } else {
        let best = checkpoint::load(&best_path)?;
        let step = best.step;
        (Some(best.model), step)
    };
    let chosen = selected.as_ref().unwrap_or(&model);
    let (r256, r64) = evaluate(chosen, &tokenizer, &frames, &heldout, o.task_input)?;
    let metrics = Metrics {
        budget: o.budget,
        seed: o.seed,
        task_input: o.task_input,
        paraphrases: o.paraphrases,
        steps: o.steps,
        train_pairs: plan
            .pairs
            .iter()
            .filter(|p| !held_back.contains(&p.episode_index))
            .count() as u64,
        heldout_episodes: heldout.episodes.len() as u64,
        heldout_instructions: heldout.instructions.iter().collect::<HashSet<_>>().len() as u64,
        final_loss: last_loss,
        temperature: (-chosen.params[chosen.logit_scale].data[0]).exp(),
        retrieval_256: r256,
        retrieval_64: r64,
        validation_episodes: validation.episodes.len() as u64,
        selected_step,
        validation_top5: (!validation.episodes.is_empty()).then_some(select.best_score),
        stopped_early,
    };
    write_json(&run.file("metrics.json"), &metrics)?;
    let trained = (o.steps - start).max(1) as f64;
    write_json(
        &run.file("run.json"),
        &RunInfo {
            options: o.clone(),
            threads: rayon::current_num_threads(),
            parameters: model.parameter_count(),
            vocab: tokenizer.vocab_size(),
            prepare_s,
            train_s,
            step_ms: step_ms_total / trained,
            data_wait_ms: wait_ms / trained,
        },
    )?;
    Ok(metrics)
}

/// Checkpoint selection on the validation set: the best score, its step, and how many
/// evaluations have passed since it. Evaluations before the run's floor of steps
/// (`min_steps`) are logged but neither selected nor counted against the patience, so no
/// cell selects or stops before its floor.
#[derive(Debug, Default, Clone, Copy)]
struct Selection {
    floor: u64,
    best_score: f64,
    best_step: u64,
    evaluations: u64,
    since_best: u64,
}

impl Selection {
    /// A selection that considers evaluations from `floor` steps on.
    fn from_step(floor: u64) -> Self {
        Self {
            floor,
            ..Self::default()
        }
    }

    /// Records an evaluation after `step` steps; true when it is a new best (ties keep the
    /// earlier, shorter-trained checkpoint). An evaluation before the floor is not one.
    fn record(&mut self, step: u64, score: f64) -> bool {
        if step < self.floor {
            return false;
        }
        self.evaluations += 1;
        if self.evaluations == 1 || score > self.best_score {
            self.best_score = score;
            self.best_step = step;
            self.since_best = 0;
            true
        } else {
            self.since_best += 1;
            false
        }
    }

    /// True when `patience` evaluations in a row brought no new best.
    fn exhausted(&self, patience: u64) -> bool {
        patience > 0 && self.since_best >= patience
    }
}

/// Re-evaluates the checkpoint in `run_dir` on the held-out set of the dataset at `root`.
pub fn evaluate_run(run_dir: &Path, root: &Path) -> Result<(Retrieval, Retrieval, TrainOptions)> {
    let o: TrainOptions = read_config(run_dir)?;
    let loaded = checkpoint::load(&run_dir.join("checkpoint.safetensors"))?;
    let tokenizer =
        TextTokenizer::load(&run_dir.join("tokenizer.json"), loaded.model.config.max_len)?;
    let dataset = Dataset::open(root)?;
    let heldout = heldout_set(root)?;
    let wanted: HashSet<(u64, u32)> = heldout.frames().collect();
    let frames = load_frames(&dataset, &first_camera(&dataset)?, &wanted, &|_, _| {})?;
    let (a, b) = evaluate(&loaded.model, &tokenizer, &frames, &heldout, o.task_input)?;
    Ok((a, b, o))
}

#[cfg(test)]
mod tests {
    use super::Selection;

    #[test]
    fn nothing_before_the_floor_is_selected_or_counted_against_the_patience() {
        let mut select = Selection::from_step(300);
        // A high score at step 25, then worse ones: before the floor none of them counts.
        assert!(!select.record(25, 0.9));
        for step in [50, 75, 100, 125, 150] {
            assert!(!select.record(step, 0.1));
        }
        assert!(!select.exhausted(4), "stopped before the floor");
        assert!(
            select.record(300, 0.2),
            "the first evaluation at the floor is the best"
        );
        assert_eq!(select.best_step, 300);
        for step in [325, 350, 375] {
            assert!(!select.record(step, 0.15));
        }
        assert!(!select.exhausted(4));
        assert!(!select.record(400, 0.15));
        assert!(select.exhausted(4));
        // Without a floor the early peak wins, as before.
        let mut select = Selection::from_step(0);
        assert!(select.record(25, 0.9));
        assert!(!select.record(300, 0.2));
        assert_eq!(select.best_step, 25);
    }
}
