//! The policy run ([`train_policy`]) in its phases: open the run, load the data (the plan's
//! rows, the tokenizer and the alignment run's towers, the frames, the actions and states),
//! start or resume the model, the step loop, and the end-of-run writes ([`PolicyMetrics`]).

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use grifdata_format::{Dataset, Progress};
use grifdata_plan::Plan;
use serde::{Deserialize, Serialize};

use super::batch::{Data, Row, Shape, build_batch};
use super::heldout::action_error;
use super::model::{
    PolicyModel, apply_ema, load_ema, load_policy, optimized_sizes, optimized_tensors, save_parts,
    save_policy,
};
use super::options::{PolicyMethod, PolicyOptions};
use super::separation::TaskSeparation;
use super::state::StateCoding;
use super::step::{StepLosses, policy_step};
use crate::data::{FrameCache, feature_norm, first_camera, load_frames, load_vectors};
use crate::ema::Ema;
use crate::error::{Result, TrainError, io};
use crate::heldout::{HeldOut, heldout_set};
use crate::model::{Model, ModelConfig};
use crate::optim::{AdamW, OptimConfig};
use crate::policy::Policy;
use crate::run::{TrainOptions, ensure_plan};
use crate::run_dir::{RunDir, write_json};
use crate::target::ActionTarget;
use crate::tokenize::{TextTokenizer, dataset_tokenizer};

/// `policy.json`: what a finished policy run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyMetrics {
    /// Options.
    pub options: PolicyOptions,
    /// Training episodes of the plan.
    pub episodes: u64,
    /// Of them, with an instruction at this budget.
    pub labeled_episodes: u64,
    /// Goal rows to draw from (every frame with a hindsight goal).
    pub goal_rows: u64,
    /// Language rows to draw from (frames of labeled episodes).
    pub language_rows: u64,
    /// Mean goal-row loss over the last 50 steps (normalized-action MSE).
    pub final_goal_loss: Option<f32>,
    /// Mean language-row loss over the last 50 steps.
    pub final_language_loss: Option<f32>,
    /// Mean alignment loss over the last 50 steps.
    pub final_align_loss: Option<f32>,
    /// The policy's squared action error per component on every frame of the held-out
    /// episodes (never trained on), in normalized units (1: the error of predicting the
    /// mean), told the task as it is in a rollout (instruction, or GCBC's final frame).
    /// Beside the training losses it separates fitting from generalizing.
    #[serde(default)]
    pub heldout_action_error: Vec<f64>,
    /// How well the text tower tells the labeled instructions apart (language-following
    /// methods; `None` for GCBC or with fewer than two instructions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_separation: Option<TaskSeparation>,
    /// Parameters of the policy network (towers not counted).
    pub policy_parameters: usize,
    /// Seconds in the step loop (not deterministic).
    pub train_s: f64,
}

/// Trains a policy on the dataset at `root`; writes `RUN_DIR/{config.json,
/// tokenizer.json, checkpoint.safetensors, policy.safetensors, log.jsonl, policy.json}`.
pub fn train_policy(
    root: &Path,
    out: &Path,
    o: &PolicyOptions,
    resume: bool,
    progress: &dyn Progress,
) -> Result<PolicyMetrics> {
    // Open the run.
    o.check()?;
    let run = RunDir::open(out, resume)?;
    run.check_config(o)?;
    let dataset = Dataset::open(root)?;
    let mut plan_options = TrainOptions::new(o.budget);
    plan_options.seed = o.seed;
    let (plan, _, _) = ensure_plan(root, &plan_options, progress)?;
    // Load the data.
    let drawn = read_rows(root, &plan, o, progress)?;
    let (aligned, tokenizer) = tokenizer_and_towers(&run, o, &dataset.tasks, &drawn)?;
    let heldout = heldout_set(root)?;
    let (frames, episodes) = decode_frames(&dataset, &plan, &heldout, progress)?;
    progress.stage("reading actions and states", 0);
    let init = if run.resumes_checkpoint() {
        None
    } else {
        o.init_run
            .as_ref()
            .map(|dir| load_policy(&dir.join("policy.safetensors")))
            .transpose()?
            .map(|(m, _, _)| m)
    };
    let labels = read_labels(&dataset, &episodes, o, init.as_ref())?;
    let data = Data {
        rows: drawn.rows,
        labeled: drawn.labeled,
        pairs: drawn.pairs,
        frames,
        actions: labels.actions,
        action_mean: labels.action_mean,
        action_std: labels.action_std,
        states: labels.states,
        state: labels.state,
        chunk: init.as_ref().map_or(o.chunk.max(1), PolicyModel::chunk),
        tasks: &dataset.tasks,
        variants: drawn.variants,
    };
    // The model.
    let fresh = Fresh {
        aligned,
        init,
        tokenizer,
        target: labels.target,
        step_limit: labels.step_limit,
    };
    let mut learner = start_or_resume(&run, o, &data, fresh)?;
    // The loop.
    run.write_config(o)?;
    let mut log = StepLog::reopen(&run, learner.start)?;
    progress.stage("policy steps", o.steps);
    progress.set_done(learner.start);
    let started = Instant::now();
    step_loop(o, &data, &mut learner, &run, &mut log, progress)?;
    // The end-of-run writes: the averaged weights when the run keeps them.
    if let Some(e) = &learner.ema {
        apply_ema(&mut learner.model, o, e);
    }
    let model = &learner.model;
    save_policy(&run.file("policy.safetensors"), model, None, o.steps)?;
    progress.stage("held-out action error", 0);
    let heldout_action_error =
        action_error(model, &data.frames, &data.actions, &data.states, &heldout)?;
    let task_separation = if o.method.follows_language() {
        let texts: Vec<&str> = data
            .pairs
            .iter()
            .filter_map(|&(_, _, task)| data.tasks.get(task as usize).map(String::as_str))
            .collect();
        TaskSeparation::measure(model, &texts)?
    } else {
        None
    };
    let mut metrics = report(
        o,
        &plan,
        &data,
        model,
        &log.recent,
        heldout_action_error,
        started,
    );
    metrics.task_separation = task_separation;
    write_json(&run.file("policy.json"), &metrics)?;
    Ok(metrics)
}

/// What a run draws from, as the plan gives it: its goal rows, the labeled ones among them,
/// the alignment pairs, and the instructions' paraphrases.
struct Drawn {
    rows: Vec<Row>,
    labeled: Vec<Row>,
    /// One pair per labeled episode: (episode, final frame, task).
    pairs: Vec<(u64, u32, u64)>,
    variants: HashMap<u64, Vec<String>>,
}

/// Reads the plan's goal rows (the first goal sample of every frame that has one), the
/// labeled episodes' alignment pairs and (with `paraphrases`) the paraphrases.
fn read_rows(
    root: &Path,
    plan: &Plan,
    o: &PolicyOptions,
    progress: &dyn Progress,
) -> Result<Drawn> {
    let task_of: HashMap<u64, u64> = plan
        .episodes
        .iter()
        .filter(|e| e.labeled)
        .filter_map(|e| Some((e.episode_index, e.task_index?)))
        .collect();
    progress.stage("reading goals", 0);
    let mut rows = Vec::new();
    for g in plan.goals()? {
        let g = g?;
        if g.sample > 0 {
            continue;
        }
        rows.push(Row {
            episode: g.episode_index,
            frame: g.frame_index,
            goal: g.goal_frame_index,
            task: if g.labeled {
                task_of.get(&g.episode_index).copied()
            } else {
                None
            },
        });
    }
    let labeled: Vec<Row> = rows.iter().filter(|r| r.task.is_some()).copied().collect();
    if o.method.follows_language() && labeled.is_empty() {
        return Err(TrainError::Data(format!(
            "budget {} of {} has no labeled training frames: a language-following policy needs some",
            o.budget,
            root.display()
        )));
    }
    if rows.is_empty() {
        return Err(TrainError::Data(format!(
            "the plan of budget {} has no goal rows; rerun `grifdata plan`",
            o.budget
        )));
    }
    let pairs: Vec<(u64, u32, u64)> = plan
        .episodes
        .iter()
        .filter(|e| e.labeled && e.length >= 2)
        .filter_map(|e| Some((e.episode_index, (e.length - 1) as u32, e.task_index?)))
        .collect();
    let mut variants: HashMap<u64, Vec<String>> = HashMap::new();
    if o.paraphrases {
        for row in grifdata_format::paraphrases::read_paraphrases(root)?.unwrap_or_default() {
            variants.entry(row.task_index).or_default().push(row.text);
        }
    }
    Ok(Drawn {
        rows,
        labeled,
        pairs,
        variants,
    })
}

/// The towers of the alignment run (when there is one) and the run's tokenizer: a resumed
/// run's own, else the alignment run's, else one trained on the budget's instructions and
/// their paraphrases; saved as the run's `tokenizer.json`.
fn tokenizer_and_towers(
    run: &RunDir,
    o: &PolicyOptions,
    tasks: &[String],
    drawn: &Drawn,
) -> Result<(Option<Model>, TextTokenizer)> {
    let tok_path = run.file("tokenizer.json");
    let aligned = o
        .align_run
        .as_ref()
        .map(|dir| crate::checkpoint::load(&dir.join("checkpoint.safetensors")))
        .transpose()?;
    let tokenizer = if run.resume() && tok_path.exists() {
        TextTokenizer::load(&tok_path, 16)?
    } else if let Some(dir) = &o.align_run {
        let max_len = aligned.as_ref().map_or(16, |a| a.model.config.max_len);
        let t = TextTokenizer::load(&dir.join("tokenizer.json"), max_len)?;
        t.save(&tok_path)?;
        t
    } else {
        let train_tasks: HashSet<u64> = drawn.pairs.iter().map(|p| p.2).collect();
        let t = dataset_tokenizer(tasks, &train_tasks, &drawn.variants, o.vocab)?;
        t.save(&tok_path)?;
        t
    };
    Ok((aligned.map(|a| a.model), tokenizer))
}

/// Decodes every frame of the plan's episodes and of the held-out ones; returns them with
/// those episodes.
fn decode_frames(
    dataset: &Dataset,
    plan: &Plan,
    heldout: &HeldOut,
    progress: &dyn Progress,
) -> Result<(FrameCache, HashSet<u64>)> {
    let mut episodes: HashSet<u64> = plan.episodes.iter().map(|e| e.episode_index).collect();
    let mut wanted: HashSet<(u64, u32)> = plan
        .episodes
        .iter()
        .flat_map(|e| (0..e.length as u32).map(move |f| (e.episode_index, f)))
        .collect();
    episodes.extend(heldout.episodes.iter().map(|(e, _)| *e));
    wanted.extend(heldout.every_frame());
    progress.stage("decoding frames", wanted.len() as u64);
    let frames = load_frames(dataset, &first_camera(dataset)?, &wanted, &|done, _| {
        progress.set_done(done);
    })?;
    Ok((frames, episodes))
}

/// What the policy regresses and sees beside the image, per frame, with their
/// normalization.
struct Labels {
    /// Per frame: the action, or (waypoint target) the next waypoint.
    actions: HashMap<(u64, u32), Vec<f32>>,
    /// Per frame: the raw state (empty when the policy takes none).
    states: HashMap<(u64, u32), Vec<f32>>,
    action_mean: Vec<f32>,
    action_std: Vec<f32>,
    state: StateCoding,
    target: ActionTarget,
    /// The model's step limit: the init run's, else the longest translation of one tick.
    step_limit: f32,
}

/// Reads the actions and (when the policy takes them, or the target is a waypoint) the
/// states of `episodes`, turns actions into waypoints for a waypoint target, and takes the
/// normalization of the init run when there is one, else the data's.
fn read_labels(
    dataset: &Dataset,
    episodes: &HashSet<u64>,
    o: &PolicyOptions,
    init: Option<&PolicyModel>,
) -> Result<Labels> {
    let target = init.map_or(o.target, |m| m.target);
    let mut actions = load_vectors(dataset, episodes, "action")?;
    let step_limit = crate::target::step_limit(&actions);
    // The states, read once: the policy's input, and the waypoints' positions.
    let mut states = if o.proprio || target == ActionTarget::Waypoint {
        load_vectors(dataset, episodes, "observation.state")?
    } else {
        HashMap::new()
    };
    if target == ActionTarget::Waypoint {
        // The gripper command: the component named so, else the last.
        let width = actions.values().next().map_or(7, Vec::len);
        let gripper = dataset
            .info
            .features
            .get("action")
            .and_then(|f| f.names.as_deref())
            .and_then(|n| n.iter().position(|s| s.to_lowercase().contains("gripper")))
            .unwrap_or(width.saturating_sub(1));
        crate::target::to_waypoints(&mut actions, &states, gripper);
    }
    let (action_mean, action_std) = match (init, target) {
        (Some(m), _) => (m.action_mean.clone(), m.action_std.clone()),
        (None, ActionTarget::Waypoint) => crate::target::moments(&actions),
        (None, ActionTarget::Delta) => feature_norm(dataset, "action")?,
    };
    let state = if o.proprio {
        let (m, s) = feature_norm(dataset, "observation.state")?;
        let names = dataset
            .info
            .features
            .get("observation.state")
            .and_then(|f| f.names.as_deref());
        StateCoding::new(m, s, names)
    } else {
        states.clear();
        StateCoding::default()
    };
    let state = init.map_or(state, |m| m.state.clone());
    Ok(Labels {
        actions,
        states,
        action_mean,
        action_std,
        state,
        target,
        step_limit: init.map_or(step_limit, |m| m.step_limit),
    })
}

/// What a fresh model starts from (a resumed one is its checkpoint).
struct Fresh {
    /// The alignment run's towers.
    aligned: Option<Model>,
    /// The init run's policy and towers.
    init: Option<PolicyModel>,
    tokenizer: TextTokenizer,
    target: ActionTarget,
    step_limit: f32,
}

/// The model a run trains, its optimizer, the moving average of its trained weights (when
/// the run keeps one), and the step it starts at.
struct Learner {
    model: PolicyModel,
    optim: AdamW,
    ema: Option<Ema>,
    start: u64,
}

/// The run's average of `model`'s trained tensors: none without `--ema`, the checkpoint's
/// when resuming one, else a fresh one at the current weights.
fn start_ema(
    model: &PolicyModel,
    o: &PolicyOptions,
    checkpoint: Option<&Path>,
) -> Result<Option<Ema>> {
    if o.ema <= 0.0 {
        return Ok(None);
    }
    let trained = optimized_tensors(&model.towers, &model.policy, o);
    if let Some(path) = checkpoint {
        return load_ema(path, &trained, o.ema).map(Some);
    }
    let values: Vec<&[f32]> = trained.iter().map(|t| &t.data[..]).collect();
    Ok(Some(Ema::new(o.ema, &values)))
}

/// The checkpoint's model and optimizer when resuming one that exists (a fresh optimizer
/// when it has none), else a fresh model at step 0: the towers the alignment run's (or new
/// ones) with every tensor of the init run's towers whose name and shape match, and the init
/// run's policy (or a new one).
fn start_or_resume(
    run: &RunDir,
    o: &PolicyOptions,
    data: &Data<'_>,
    fresh: Fresh,
) -> Result<Learner> {
    let optim_config = OptimConfig {
        lr: o.lr,
        warmup: (o.steps / 10).clamp(1, 2000),
        steps: o.steps,
        weight_decay: o.weight_decay,
        clip_norm: 1.0,
    };
    if run.resumes_checkpoint() {
        let (model, optim, start) = load_policy(&run.checkpoint())?;
        let sizes = optimized_sizes(&model.towers, &model.policy, o);
        let optim = optim.unwrap_or_else(|| AdamW::new(optim_config, &sizes));
        let ema = start_ema(&model, o, Some(&run.checkpoint()))?;
        return Ok(Learner {
            model,
            optim,
            ema,
            start,
        });
    }
    let Fresh {
        aligned,
        init,
        tokenizer,
        target,
        step_limit,
    } = fresh;
    let mut towers = match aligned {
        Some(a) => a,
        None => Model::new(ModelConfig::grif_small(tokenizer.vocab_size(), 6), o.seed),
    };
    if let Some(m) = &init {
        for t in &mut towers.params {
            if let Some(from) = m
                .towers
                .params
                .iter()
                .find(|f| f.name == t.name && f.shape == t.shape)
            {
                t.data.clone_from(&from.data);
            }
        }
    }
    let policy = init.as_ref().map_or_else(
        || {
            Policy::new(
                o.policy_config(
                    towers.config.embed,
                    data.action_mean.len(),
                    data.state.width(),
                ),
                o.seed,
            )
        },
        |m| m.policy.clone(),
    );
    let model = PolicyModel {
        method: o.method,
        towers,
        policy,
        tokenizer,
        action_mean: data.action_mean.clone(),
        action_std: data.action_std.clone(),
        state: data.state.clone(),
        target,
        step_limit,
    };
    let sizes = optimized_sizes(&model.towers, &model.policy, o);
    let ema = start_ema(&model, o, None)?;
    Ok(Learner {
        model,
        optim: AdamW::new(optim_config, &sizes),
        ema,
        start: 0,
    })
}

/// The run's `log.jsonl`, open for writing, and the losses of every step logged so far.
struct StepLog {
    file: std::fs::File,
    path: PathBuf,
    recent: Vec<StepLosses>,
}

impl StepLog {
    /// Opens the log with its lines of the steps before `start` (a resumed run writes again
    /// what came after its checkpoint) and reads their losses back.
    fn reopen(run: &RunDir, start: u64) -> Result<Self> {
        let path = run.file("log.jsonl");
        let (file, kept) = run.reopen_log("log.jsonl", start)?;
        let recent = kept
            .iter()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .map(|v| StepLosses {
                goal: v["goal_loss"].as_f64().map(|x| x as f32),
                language: v["language_loss"].as_f64().map(|x| x as f32),
                align: v["align_loss"].as_f64().map(|x| x as f32),
                grad_norm: v["grad_norm"].as_f64().unwrap_or(0.0) as f32,
            })
            .collect();
        Ok(StepLog { file, path, recent })
    }

    /// Records step `step`'s losses and writes its line.
    fn push(&mut self, step: u64, losses: StepLosses, lr: f32) -> Result<()> {
        self.recent.push(losses);
        let line = serde_json::json!({
            "step": step, "goal_loss": losses.goal, "language_loss": losses.language,
            "align_loss": losses.align, "grad_norm": losses.grad_norm,
            "lr": lr,
        });
        writeln!(self.file, "{line}").map_err(io("write", &self.path))
    }
}

/// The steps from the learner's start to the last: each step's batch is built while the
/// step before runs; every step is logged, and checkpointed every `checkpoint_every` and at
/// the end.
fn step_loop(
    o: &PolicyOptions,
    data: &Data<'_>,
    learner: &mut Learner,
    run: &RunDir,
    log: &mut StepLog,
    progress: &dyn Progress,
) -> Result<()> {
    let ckpt = run.checkpoint();
    let align = o.method == PolicyMethod::Grif && !o.freeze_towers && o.align_weight > 0.0;
    let stamp = learner.model.stamp();
    let Learner {
        model,
        optim,
        ema,
        start,
    } = learner;
    let start = *start;
    let PolicyModel {
        towers,
        policy,
        tokenizer,
        ..
    } = model;
    let shape = Shape {
        towers: towers.config.clone(),
        image_size: policy.config.image_size,
        with_start: policy.config.with_start,
        tokenizer,
    };
    let mut next = if start < o.steps {
        Some(build_batch(o, data, &shape, start, align)?)
    } else {
        None
    };
    for step in start..o.steps {
        let batch = next.take().unwrap_or_default();
        // The next batch is built while this step runs.
        let (losses, built) = rayon::join(
            || policy_step(towers, policy, optim, &batch, o),
            || (step + 1 < o.steps).then(|| build_batch(o, data, &shape, step + 1, align)),
        );
        next = built.transpose()?;
        if let Some(e) = ema.as_mut() {
            let trained = optimized_tensors(towers, policy, o);
            let values: Vec<&[f32]> = trained.iter().map(|t| &t.data[..]).collect();
            e.update(&values);
        }
        log.push(
            step,
            losses,
            crate::optim::learning_rate(&optim.config, step),
        )?;
        progress.set_done(step + 1);
        let show = |l: Option<f32>, name: &str| l.map(|v| format!("{name} {v:.3}"));
        let status: Vec<String> = [
            show(losses.goal, "goal BC"),
            show(losses.language, "language BC"),
            show(losses.align, "align"),
        ]
        .into_iter()
        .flatten()
        .collect();
        progress.status(&status.join(", "));
        let done = step + 1;
        if done % o.checkpoint_every.max(1) == 0 || done == o.steps {
            save_parts(
                &ckpt,
                towers,
                policy,
                &stamp,
                Some((&*optim, o, ema.as_ref())),
                done,
            )?;
        }
    }
    Ok(())
}

/// `policy.json` of a finished run: the final losses are means over the last 50 steps.
fn report(
    o: &PolicyOptions,
    plan: &Plan,
    data: &Data<'_>,
    model: &PolicyModel,
    recent: &[StepLosses],
    heldout_action_error: Vec<f64>,
    started: Instant,
) -> PolicyMetrics {
    let tail = &recent[recent.len().saturating_sub(50)..];
    let mean = |f: fn(&StepLosses) -> Option<f32>| -> Option<f32> {
        let v: Vec<f32> = tail.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
    };
    PolicyMetrics {
        options: o.clone(),
        episodes: plan.episodes.len() as u64,
        labeled_episodes: plan.episodes.iter().filter(|e| e.labeled).count() as u64,
        goal_rows: data.rows.len() as u64,
        language_rows: data.labeled.len() as u64,
        final_goal_loss: mean(|l| l.goal),
        final_language_loss: mean(|l| l.language),
        final_align_loss: mean(|l| l.align),
        heldout_action_error,
        task_separation: None,
        policy_parameters: model.policy.parameter_count(),
        train_s: started.elapsed().as_secs_f64(),
    }
}
