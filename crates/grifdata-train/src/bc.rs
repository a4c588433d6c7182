//! `grifdata train-policy`: behaviour cloning of the policy ([`crate::policy`]) with
//! GRIF's task representations, and its two baselines.
//!
//! One step has up to three parts, each a mean over its rows, weighted 1 as in the paper:
//! - **goal rows** (GRIF, GCBC): a frame `s_t` of any training episode, labeled or not, with
//!   its hindsight goal g from the plan's `goals.parquet`; z = h(s0, g), s0 the episode's
//!   first frame; the policy regresses the frame's normalized action;
//! - **language rows** (GRIF, LCBC): a frame of a labeled episode of the budget; z = f(l),
//!   l its instruction or a paraphrase;
//! - **alignment** (GRIF with trained towers): the contrastive loss of `grifdata train` on
//!   the budget's labeled pairs.
//!
//! z is always L2-normalized (the space the alignment shapes). The towers start from an
//! alignment run (`align_run`) or from scratch, and are either trained by all parts
//! together or frozen ([`PolicyOptions::freeze_towers`]). A frozen GRIF run trains the
//! policy only: it needs an alignment run, and its language rows then see the same f(l)
//! the alignment learned.

use std::collections::{HashMap, HashSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use grifdata_format::rng::Rng;
use grifdata_format::{BadOption, Dataset, Progress};
use serde::{Deserialize, Serialize};

use crate::checkpoint::{Stored, save_tensors};
use crate::data::{Augment, FrameCache, feature_norm, first_camera, load_frames, load_vectors};
use crate::error::{Result, TrainError, io};
use crate::loss::{info_nce, normalize_backward, normalize_rows};
use crate::model::{Model, ModelConfig, Tensor};
use crate::optim::{AdamW, OptimConfig, clamp_theta};
use crate::policy::{Policy, PolicyConfig, Readout};
use crate::run::{
    HeldOut, TaskInput, TrainOptions, dataset_tokenizer, ensure_plan, heldout_set, pick_text,
    reopen_log, trim_tokens, write_image_input, write_json,
};
use crate::target::ActionTarget;
use crate::tokenize::TextTokenizer;

/// Which policy is trained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyMethod {
    /// GRIF: goal rows on every frame, language rows on the labeled ones, alignment.
    Grif,
    /// Language-conditioned BC on the budget's labeled frames only (the paper's baseline).
    Lcbc,
    /// Goal-conditioned BC on every frame, evaluated with goal images (told the goal by
    /// picture: an upper reference, not an instruction follower).
    Gcbc,
}

impl PolicyMethod {
    /// The name on the command line and in reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            PolicyMethod::Grif => "grif",
            PolicyMethod::Lcbc => "lcbc",
            PolicyMethod::Gcbc => "gcbc",
        }
    }

    /// Whether the policy is told the task by an instruction (else by a goal image).
    #[must_use]
    pub fn follows_language(self) -> bool {
        self != PolicyMethod::Gcbc
    }

    fn goal_rows(self) -> bool {
        self != PolicyMethod::Lcbc
    }
}

/// Options of a policy run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent switches of a run (frozen towers, augmentation, paraphrases, state)"
)]
pub struct PolicyOptions {
    /// Method.
    pub method: PolicyMethod,
    /// Annotation budget (the plan's labeled episodes).
    pub budget: u64,
    /// Seed of the plan, the initialization, the batches and the augmentation.
    pub seed: u64,
    /// Optimizer steps.
    pub steps: u64,
    /// Rows per part of a step (goal rows, language rows, alignment pairs).
    pub batch_size: usize,
    /// Peak learning rate (linear warmup over the first tenth, cosine decay).
    pub lr: f32,
    /// `AdamW` weight decay.
    pub weight_decay: f32,
    /// A `grifdata train` run whose towers (and tokenizer) the policy's task encoders
    /// start from.
    pub align_run: Option<PathBuf>,
    /// Keep the towers as they are: only the policy is trained.
    pub freeze_towers: bool,
    /// A finished `train-policy` run to start from (GRIF's recipe: GCBC on every episode,
    /// trained once, then per budget the language part and the alignment): its policy whole
    /// (shape, action target and normalization included) and every tower tensor whose name
    /// and shape match.
    #[serde(default)]
    pub init_run: Option<PathBuf>,
    /// Weight of the alignment loss (GRIF with trained towers; 0 turns it off).
    pub align_weight: f32,
    /// Random crop and colour jitter of the observations and goal pairs.
    pub augment: bool,
    /// Language rows show paraphrases as often as the original.
    pub paraphrases: bool,
    /// Give the policy the proprioceptive state (`observation.state`, normalized) beside
    /// the image.
    #[serde(default)]
    pub proprio: bool,
    /// How the policy's encoder reads out its last map.
    #[serde(default)]
    pub readout: Readout,
    /// Actions predicted per step (action chunking): the policy's output is the next `chunk`
    /// actions, and a rollout carries out several of them before it looks again.
    #[serde(default = "one_action")]
    pub chunk: usize,
    /// The policy encoder's channels per block (each block halves the side).
    #[serde(default = "default_channels")]
    pub channels: Vec<usize>,
    /// Start the policy's `FiLM` maps at identity (`PolicyConfig::film_identity`).
    #[serde(default)]
    pub film_identity: bool,
    /// Show the policy the episode's first frame beside the current one
    /// (`PolicyConfig::with_start`).
    #[serde(default)]
    pub with_start: bool,
    /// `CoordConv` planes at the policy's first convolution (`PolicyConfig::coords`).
    #[serde(default)]
    pub coords: bool,
    /// What the policy regresses: the recorded action, or the next waypoint
    /// (`crate::target`).
    #[serde(default)]
    pub target: ActionTarget,
    /// Checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Tokenizer vocabulary when no alignment run gives one.
    pub vocab: usize,
}

fn one_action() -> usize {
    1
}

fn default_channels() -> Vec<usize> {
    vec![16, 32, 64, 128]
}

impl PolicyOptions {
    /// Defaults for `method` at `budget`.
    #[must_use]
    pub fn new(method: PolicyMethod, budget: u64) -> Self {
        PolicyOptions {
            method,
            budget,
            seed: 0,
            steps: 2000,
            batch_size: 128,
            lr: 1e-3,
            weight_decay: 0.01,
            align_run: None,
            freeze_towers: false,
            init_run: None,
            align_weight: 1.0,
            augment: true,
            paraphrases: true,
            proprio: true,
            readout: Readout::Keypoints,
            chunk: 4,
            channels: default_channels(),
            film_identity: false,
            with_start: false,
            coords: false,
            target: ActionTarget::Delta,
            checkpoint_every: 500,
            vocab: 2000,
        }
    }

    /// The run directory when none is given: `runs/policy-{method}-budget-{B}-seed-{S}`.
    #[must_use]
    pub fn default_run_dir(&self) -> PathBuf {
        let mut name = format!(
            "policy-{}-budget-{}-seed-{}",
            self.method.name(),
            self.budget,
            self.seed
        );
        if self.freeze_towers {
            name.push_str("-frozen");
        }
        PathBuf::from("runs").join(name)
    }

    fn check(&self) -> Result<()> {
        if self.batch_size < 2 {
            return Err(BadOption::new("batch_size", self.batch_size, "must be at least 2").into());
        }
        if self.steps == 0 {
            return Err(BadOption::new("steps", 0, "must be at least 1").into());
        }
        if !(self.align_weight >= 0.0 && self.align_weight.is_finite()) {
            return Err(
                BadOption::new("align_weight", self.align_weight, "must be 0 or more").into(),
            );
        }
        if self.freeze_towers && self.align_run.is_none() {
            return Err(BadOption::new(
                "freeze_towers",
                true,
                "frozen towers must come from an alignment run (name one)",
            )
            .into());
        }
        Ok(())
    }
}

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
    /// Parameters of the policy network (towers not counted).
    pub policy_parameters: usize,
    /// Seconds in the step loop (not deterministic).
    pub train_s: f64,
}

/// The stored form of a policy run's model: what [`PolicyModel::load`] needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Stamp {
    method: PolicyMethod,
    towers: ModelConfig,
    policy: PolicyConfig,
    action_mean: Vec<f32>,
    action_std: Vec<f32>,
    #[serde(default)]
    state_mean: Vec<f32>,
    #[serde(default)]
    state_std: Vec<f32>,
    /// Which state components are angles (absent in runs before angles were coded).
    #[serde(default)]
    state_angles: Vec<bool>,
    #[serde(default)]
    target: ActionTarget,
    #[serde(default)]
    step_limit: f32,
}

/// How a raw proprioceptive state becomes the policy's input: each component standardized
/// by the dataset's statistics, except angles (components named roll, pitch or yaw), which
/// enter as their sine and cosine. An end effector pointing down has its roll at ±π, and a
/// standardized angle makes -π and π opposite inputs for the same pose.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateCoding {
    /// Per-component mean (empty: the policy sees no state).
    pub mean: Vec<f32>,
    /// Per-component standard deviation.
    pub std: Vec<f32>,
    /// Per component: an angle, coded as (sin, cos).
    pub angles: Vec<bool>,
}

impl StateCoding {
    /// The coding of a state whose components have `names` (none: no angles).
    #[must_use]
    pub fn new(mean: Vec<f32>, std: Vec<f32>, names: Option<&[String]>) -> Self {
        let angles = (0..mean.len())
            .map(|i| names.and_then(|n| n.get(i)).is_some_and(|n| is_angle(n)))
            .collect();
        StateCoding { mean, std, angles }
    }

    /// Width of the coded state.
    #[must_use]
    pub fn width(&self) -> usize {
        self.mean.len() + self.angles.iter().filter(|a| **a).count()
    }

    /// Appends the coding of `raw` (missing components read as 0).
    pub fn encode(&self, raw: &[f32], out: &mut Vec<f32>) {
        for (i, (m, s)) in self.mean.iter().zip(&self.std).enumerate() {
            let v = raw.get(i).copied().unwrap_or(0.0);
            if self.angles.get(i).copied().unwrap_or(false) {
                out.extend([v.sin(), v.cos()]);
            } else {
                out.push((v - m) / s);
            }
        }
    }
}

/// Whether a state component's name says it is an angle: its last word is roll, pitch or
/// yaw (`roll`, `eef_yaw`, `wrist.pitch`).
fn is_angle(name: &str) -> bool {
    let last = name
        .rsplit(|c: char| !c.is_ascii_alphanumeric())
        .next()
        .unwrap_or("")
        .to_ascii_lowercase();
    matches!(last.as_str(), "roll" | "pitch" | "yaw")
}

/// A trained policy with its task encoders: what a rollout runs.
pub struct PolicyModel {
    /// Method it was trained with.
    pub method: PolicyMethod,
    /// GRIF's towers: h(s0, g) and f(l).
    pub towers: Model,
    /// The policy network.
    pub policy: Policy,
    /// Tokenizer of the language tower.
    pub tokenizer: TextTokenizer,
    /// Per-component action mean of the training data.
    pub action_mean: Vec<f32>,
    /// Per-component action standard deviation.
    pub action_std: Vec<f32>,
    /// How the proprioceptive state is coded (empty: the policy sees no state).
    pub state: StateCoding,
    /// What the policy regresses (a waypoint's offset is turned into a move by [`PolicyModel::act`]).
    pub target: ActionTarget,
    /// The longest translation of one tick in the training data: how far a rollout moves
    /// toward a predicted waypoint per tick.
    pub step_limit: f32,
}

impl PolicyModel {
    /// Loads the policy of the run in `run_dir` (`policy.safetensors`, `tokenizer.json`).
    pub fn load(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join("policy.safetensors");
        if !path.exists() {
            return Err(TrainError::Data(format!(
                "{} has no policy.safetensors: not a finished policy run (train one with `grifdata train-policy`)",
                run_dir.display()
            )));
        }
        let (model, _, _) = load_policy(&path)?;
        Ok(model)
    }

    /// Side of the square images both networks take.
    #[must_use]
    pub fn image_size(&self) -> usize {
        self.policy.config.image_size
    }

    /// Normalized f(l) of `instructions`, `n x embed`.
    pub fn instruction_embeddings(&self, instructions: &[&str]) -> Result<Vec<f32>> {
        let mut tokens = Vec::new();
        let mut lens = Vec::new();
        for text in instructions {
            let (ids, len) = self.tokenizer.encode(text)?;
            tokens.extend(ids);
            lens.push(len);
        }
        trim_tokens(&mut tokens, &lens, self.tokenizer.max_len);
        let (mut e, _) = self.towers.text_forward(&tokens, &lens, instructions.len());
        normalize_rows(&mut e, self.towers.config.embed);
        Ok(e)
    }

    /// Normalized h(s0, g) of `n` (start, goal) pairs of RGB8 frames `w x h`.
    #[must_use]
    pub fn goal_embeddings(&self, pairs: &[(&[u8], &[u8])], w: usize, h: usize) -> Vec<f32> {
        let c = &self.towers.config;
        let size = c.image_size;
        let per = c.in_channels * size * size;
        let plane = 3 * size * size;
        let mut images = vec![0.0; pairs.len() * per];
        for (k, (s0, g)) in pairs.iter().enumerate() {
            let row = &mut images[k * per..(k + 1) * per];
            let norm = c.pixel_norm();
            if c.in_channels == 6 {
                crate::data::render_input(s0, w, h, size, &Augment::NONE, norm, &mut row[..plane]);
                crate::data::render_input(g, w, h, size, &Augment::NONE, norm, &mut row[plane..]);
            } else {
                crate::data::render_input(g, w, h, size, &Augment::NONE, norm, row);
            }
        }
        let (mut e, _) = self.towers.image_forward(&images, pairs.len(), false);
        normalize_rows(&mut e, c.embed);
        e
    }

    /// Actions predicted per call: the next [`PolicyModel::chunk`] actions, in order.
    #[must_use]
    pub fn chunk(&self) -> usize {
        (self.policy.config.action_dim / self.action_mean.len().max(1)).max(1)
    }

    /// Actions (in the dataset's units) for `n` RGB8 observations `w x h`, their
    /// episodes' first frames `starts` (read only by a policy that takes them,
    /// `PolicyConfig::with_start`), task embeddings `z` (`n x embed`) and states (the
    /// dataset's `observation.state` units; ignored when the policy takes none): per
    /// observation, the next [`PolicyModel::chunk`] actions one after the other.
    #[must_use]
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub fn act(
        &self,
        observations: &[&[u8]],
        starts: &[&[u8]],
        w: usize,
        h: usize,
        z: &[f32],
        states: &[Vec<f64>],
    ) -> Vec<Vec<f64>> {
        let mut out = self.predict(observations, starts, w, h, z, states);
        if self.target == ActionTarget::Waypoint {
            let a = self.action_mean.len().max(1);
            for row in &mut out {
                for step in row.chunks_mut(a) {
                    crate::target::toward(step, f64::from(self.step_limit));
                }
            }
        }
        out
    }

    /// What the policy regresses, in the dataset's units: [`PolicyModel::act`]'s actions
    /// before a waypoint's offset is turned into a move.
    #[must_use]
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub fn predict(
        &self,
        observations: &[&[u8]],
        starts: &[&[u8]],
        w: usize,
        h: usize,
        z: &[f32],
        states: &[Vec<f64>],
    ) -> Vec<Vec<f64>> {
        let size = self.image_size();
        let plane = 3 * size * size;
        let per = self.policy.config.image_channels() * size * size;
        let mut images = vec![0.0; observations.len() * per];
        for (k, obs) in observations.iter().enumerate() {
            let row = &mut images[k * per..(k + 1) * per];
            let frames: Vec<&[u8]> = if self.policy.config.with_start {
                vec![starts.get(k).copied().unwrap_or(obs), obs]
            } else {
                vec![obs]
            };
            for (frame, out) in frames.iter().zip(row.chunks_mut(plane)) {
                crate::data::render_input(frame, w, h, size, &Augment::NONE, None, out);
            }
        }
        let mut state = Vec::with_capacity(states.len() * self.state.width());
        for s in states {
            let raw: Vec<f32> = s.iter().map(|v| *v as f32).collect();
            self.state.encode(&raw, &mut state);
        }
        let (out, _) = self
            .policy
            .forward(&images, z, &state, observations.len(), false);
        let d = self.policy.config.action_dim;
        let a = self.action_mean.len().max(1);
        out.chunks(d)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .map(|(i, v)| f64::from(v * self.action_std[i % a] + self.action_mean[i % a]))
                    .collect()
            })
            .collect()
    }
}

/// Every tensor of a policy run, policy first, then the towers.
fn all_tensors<'a>(towers: &'a Model, policy: &'a Policy) -> Vec<&'a Tensor> {
    policy.params.iter().chain(&towers.params).collect()
}

impl PolicyModel {
    fn stamp(&self) -> Stamp {
        Stamp {
            method: self.method,
            towers: self.towers.config.clone(),
            policy: self.policy.config.clone(),
            action_mean: self.action_mean.clone(),
            action_std: self.action_std.clone(),
            state_mean: self.state.mean.clone(),
            state_std: self.state.std.clone(),
            state_angles: self.state.angles.clone(),
            target: self.target,
            step_limit: self.step_limit,
        }
    }
}

fn save_parts(
    path: &Path,
    towers: &Model,
    policy: &Policy,
    stamp: &Stamp,
    optim: Option<&AdamW>,
    step: u64,
) -> Result<()> {
    let meta = HashMap::from([(
        "policy_run".to_owned(),
        serde_json::to_string(stamp).unwrap_or_default(),
    )]);
    save_tensors(path, &all_tensors(towers, policy), optim, step, meta)
}

fn save_policy(path: &Path, model: &PolicyModel, optim: Option<&AdamW>, step: u64) -> Result<()> {
    save_parts(
        path,
        &model.towers,
        &model.policy,
        &model.stamp(),
        optim,
        step,
    )
}

/// Reads a policy checkpoint: the model (its tokenizer from the same folder), the
/// optimizer when stored, and the step.
fn load_policy(path: &Path) -> Result<(PolicyModel, Option<AdamW>, u64)> {
    let stored = Stored::open(path)?;
    let stamp: Stamp = stored.json("policy_run")?;
    let mut towers = Model::new(stamp.towers, 0);
    let mut policy = Policy::new(stamp.policy, 0);
    let mut tensors: Vec<&mut Tensor> =
        policy.params.iter_mut().chain(&mut towers.params).collect();
    let optim = stored.fill(&mut tensors)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let tokenizer = TextTokenizer::load(&dir.join("tokenizer.json"), towers.config.max_len)?;
    Ok((
        PolicyModel {
            method: stamp.method,
            towers,
            policy,
            tokenizer,
            action_mean: stamp.action_mean,
            action_std: stamp.action_std,
            state: StateCoding {
                mean: stamp.state_mean,
                std: stamp.state_std,
                angles: stamp.state_angles,
            },
            target: stamp.target,
            step_limit: stamp.step_limit,
        },
        optim,
        stored.step(),
    ))
}

/// A training frame with its hindsight goal.
#[derive(Debug, Clone, Copy)]
struct Row {
    episode: u64,
    frame: u32,
    goal: u32,
    /// Task index when the episode is labeled at this budget.
    task: Option<u64>,
}

/// One step's inputs.
#[derive(Debug, Default)]
struct PolicyBatch {
    /// Policy rows, goal rows first, then language rows: observations, normalized states
    /// and actions, in the order the policy sees them in one forward pass.
    obs: Vec<f32>,
    states: Vec<f32>,
    actions: Vec<f32>,
    /// How many leading rows are goal rows.
    goal_rows: usize,
    /// Goal rows' `(s0, g)` images for h.
    goal_pairs: Vec<f32>,
    /// Language rows' tokens for f.
    tokens: Vec<u32>,
    lens: Vec<usize>,
    /// Alignment pairs: `(s0, g)` images, tokens, positive classes.
    align_pairs: Vec<f32>,
    align_tokens: Vec<u32>,
    align_lens: Vec<usize>,
    align_classes: Vec<u32>,
}

/// What the data a run draws from holds.
struct Data<'a> {
    rows: Vec<Row>,
    labeled: Vec<Row>,
    /// One pair per labeled episode: (episode, final frame, task).
    pairs: Vec<(u64, u32, u64)>,
    frames: FrameCache,
    actions: HashMap<(u64, u32), Vec<f32>>,
    action_mean: Vec<f32>,
    action_std: Vec<f32>,
    /// Empty when the policy takes no state.
    states: HashMap<(u64, u32), Vec<f32>>,
    state: StateCoding,
    /// Actions per target (the frame's and the next ones; past the end, the last).
    chunk: usize,
    tasks: &'a [String],
    variants: HashMap<u64, Vec<String>>,
}

impl Data<'_> {
    /// Appends the frame's normalized action and (when the policy takes one) state.
    fn targets(
        &self,
        episode: u64,
        frame: u32,
        actions: &mut Vec<f32>,
        states: &mut Vec<f32>,
    ) -> Result<()> {
        let missing =
            |what: &str| TrainError::Data(format!("episode {episode} frame {frame} has no {what}"));
        let mut action = self
            .actions
            .get(&(episode, frame))
            .ok_or_else(|| missing("action"))?;
        for k in 0..self.chunk as u32 {
            if let Some(next) = self.actions.get(&(episode, frame + k)) {
                action = next;
            }
            actions.extend(
                action
                    .iter()
                    .zip(self.action_mean.iter().zip(&self.action_std))
                    .map(|(v, (m, s))| (v - m) / s),
            );
        }
        if !self.state.mean.is_empty() {
            let state = self
                .states
                .get(&(episode, frame))
                .ok_or_else(|| missing("state"))?;
            self.state.encode(state, states);
        }
        Ok(())
    }
}

/// What building a batch needs of the model (not its weights, which the step changes).
struct Shape<'a> {
    towers: ModelConfig,
    image_size: usize,
    /// The policy sees the episode's first frame beside the current one.
    with_start: bool,
    tokenizer: &'a TextTokenizer,
}

/// Builds step `step`'s batch (deterministic in the seed and the step).
#[allow(
    clippy::many_single_char_names,
    clippy::too_many_lines,
    reason = "the names follow the math (n, d, k, w, x, dx); one pass, in the order of the math"
)]
fn build_batch(
    o: &PolicyOptions,
    data: &Data<'_>,
    shape: &Shape<'_>,
    step: u64,
    align: bool,
) -> Result<PolicyBatch> {
    let mut rng = Rng::new(o.seed, 0x504f_4c49_0000_0000 ^ step);
    let towers = &shape.towers;
    let size = shape.image_size;
    let obs_channels = if shape.with_start { 6 } else { 3 };
    let (pair_per, obs_per) = (
        towers.in_channels * towers.image_size.pow(2),
        obs_channels * size * size,
    );
    let input = if towers.in_channels == 6 {
        TaskInput::S0g
    } else {
        TaskInput::G
    };
    let mut aug = |rng: &mut Rng| {
        if o.augment {
            Augment::random(rng)
        } else {
            Augment::NONE
        }
    };
    let obs_config = ModelConfig {
        in_channels: obs_channels,
        image_size: size,
        clip: None,
        ..towers.clone()
    };
    let mut b = PolicyBatch::default();
    let observe = |rng: &mut Rng,
                   aug: &mut dyn FnMut(&mut Rng) -> Augment,
                   e: u64,
                   f: u32,
                   out: &mut Vec<f32>|
     -> Result<()> {
        let at = out.len();
        out.resize(at + obs_per, 0.0);
        let a = aug(rng);
        // With the start frame: `s0` then `s_t`, under the same crop and jitter.
        let (start, input) = if shape.with_start {
            (0, TaskInput::S0g)
        } else {
            (f, TaskInput::G)
        };
        write_image_input(
            &data.frames,
            e,
            start,
            f,
            input,
            &obs_config,
            &a,
            &mut out[at..],
        )
    };
    if o.method.goal_rows() {
        for _ in 0..o.batch_size {
            let r = data.rows[rng.below(data.rows.len() as u64) as usize];
            let at = b.goal_pairs.len();
            b.goal_pairs.resize(at + pair_per, 0.0);
            let a = aug(&mut rng);
            write_image_input(
                &data.frames,
                r.episode,
                0,
                r.goal,
                input,
                towers,
                &a,
                &mut b.goal_pairs[at..],
            )?;
            observe(&mut rng, &mut aug, r.episode, r.frame, &mut b.obs)?;
            data.targets(r.episode, r.frame, &mut b.actions, &mut b.states)?;
        }
        b.goal_rows = o.batch_size;
    }
    let text = |rng: &mut Rng, task: u64| -> Result<(Vec<u32>, usize)> {
        let original = &data.tasks[task as usize];
        let variants = if o.paraphrases {
            data.variants.get(&task).map_or(&[][..], Vec::as_slice)
        } else {
            &[]
        };
        shape
            .tokenizer
            .encode(pick_text(original, variants, None, rng))
    };
    if o.method.follows_language() && !data.labeled.is_empty() {
        for _ in 0..o.batch_size {
            let r = data.labeled[rng.below(data.labeled.len() as u64) as usize];
            let (ids, len) = text(&mut rng, r.task.unwrap_or(0))?;
            b.tokens.extend(ids);
            b.lens.push(len);
            observe(&mut rng, &mut aug, r.episode, r.frame, &mut b.obs)?;
            data.targets(r.episode, r.frame, &mut b.actions, &mut b.states)?;
        }
        trim_tokens(&mut b.tokens, &b.lens, shape.tokenizer.max_len);
    }
    if align && data.pairs.len() >= 2 {
        let n = o.batch_size.min(data.pairs.len());
        let mut order: Vec<usize> = (0..data.pairs.len()).collect();
        rng.shuffle(&mut order);
        let mut classes: HashMap<u64, u32> = HashMap::new();
        for &i in &order[..n] {
            let (e, last, task) = data.pairs[i];
            let at = b.align_pairs.len();
            b.align_pairs.resize(at + pair_per, 0.0);
            let a = aug(&mut rng);
            write_image_input(
                &data.frames,
                e,
                0,
                last,
                input,
                towers,
                &a,
                &mut b.align_pairs[at..],
            )?;
            let (ids, len) = text(&mut rng, task)?;
            b.align_tokens.extend(ids);
            b.align_lens.push(len);
            let next = classes.len() as u32;
            b.align_classes.push(*classes.entry(task).or_insert(next));
        }
        trim_tokens(&mut b.align_tokens, &b.align_lens, shape.tokenizer.max_len);
    }
    Ok(b)
}

/// Losses of one step.
#[derive(Debug, Clone, Copy, Default)]
struct StepLosses {
    goal: Option<f32>,
    language: Option<f32>,
    align: Option<f32>,
    grad_norm: f32,
}

/// Mean squared error of `pred` against `target` and its gradient, scaled by `weight`.
fn mse(pred: &[f32], target: &[f32], weight: f32) -> (f32, Vec<f32>) {
    let n = pred.len().max(1) as f32;
    let mut loss = 0.0;
    let grad = pred
        .iter()
        .zip(target)
        .map(|(p, t)| {
            let d = p - t;
            loss += d * d;
            weight * 2.0 * d / n
        })
        .collect();
    (loss / n, grad)
}

/// One optimizer step of every part of the objective.
#[allow(
    clippy::many_single_char_names,
    reason = "the names follow the math (n, d, k, w, x, dx)"
)]
fn policy_step(
    tower_model: &mut Model,
    policy: &mut Policy,
    optim: &mut AdamW,
    b: &PolicyBatch,
    o: &PolicyOptions,
) -> StepLosses {
    let towers: &Model = tower_model;
    let embed = towers.config.embed;
    let train_towers = !o.freeze_towers;
    let ng = b.goal_rows;
    let nl = b.lens.len();
    // Task embeddings.
    let (goal_u, goal_cache) = if ng > 0 {
        let (u, c) = towers.image_forward(&b.goal_pairs, ng, train_towers);
        (u, Some(c))
    } else {
        (Vec::new(), None)
    };
    let (lang_u, lang_cache) = if nl > 0 {
        let (u, c) = towers.text_forward(&b.tokens, &b.lens, nl);
        (u, Some(c))
    } else {
        (Vec::new(), None)
    };
    let mut z = goal_u;
    z.extend_from_slice(&lang_u);
    let norms = normalize_rows(&mut z, embed);
    let n = ng + nl;
    let (pred, pcache) = policy.forward(&b.obs, &z, &b.states, n, true);
    let d = policy.config.action_dim;
    let mut losses = StepLosses::default();
    let mut d_pred = Vec::with_capacity(n * d);
    if ng > 0 {
        let (l, g) = mse(&pred[..ng * d], &b.actions[..ng * d], 1.0);
        losses.goal = Some(l);
        d_pred.extend(g);
    }
    if nl > 0 {
        let (l, g) = mse(&pred[ng * d..], &b.actions[ng * d..], 1.0);
        losses.language = Some(l);
        d_pred.extend(g);
    }
    let mut policy_grads = policy.zero_grads();
    let d_z = policy.backward(&pcache, &d_pred, &mut policy_grads);
    drop(pcache);
    let mut tower_grads = towers.zero_grads();
    if train_towers {
        let mut d_u = d_z;
        normalize_backward(&mut d_u, &z, &norms, embed);
        if let Some(c) = &goal_cache {
            towers.image_backward(c, &d_u[..ng * embed], &mut tower_grads);
        }
        if let Some(c) = &lang_cache {
            towers.text_backward(c, &d_u[ng * embed..], &mut tower_grads);
        }
        let na = b.align_lens.len();
        if na >= 2 && o.align_weight > 0.0 {
            let (img, ic) = towers.image_forward(&b.align_pairs, na, true);
            let (txt, tc) = towers.text_forward(&b.align_tokens, &b.align_lens, na);
            let theta = towers.params[towers.logit_scale].data[0];
            let mut out = info_nce(&txt, &img, na, embed, &b.align_classes, theta);
            for v in out.d_image.iter_mut().chain(out.d_text.iter_mut()) {
                *v *= o.align_weight;
            }
            towers.image_backward(&ic, &out.d_image, &mut tower_grads);
            towers.text_backward(&tc, &out.d_text, &mut tower_grads);
            tower_grads[towers.logit_scale][0] += out.d_theta * o.align_weight;
            losses.align = Some(out.loss);
        }
    }
    drop((goal_cache, lang_cache));
    // One update of everything trained: the policy, then the towers unless frozen.
    let mut grads = policy_grads;
    let mut decay: Vec<bool> = policy.params.iter().map(|t| t.shape.len() > 1).collect();
    let mut params: Vec<&mut Vec<f32>> = policy.params.iter_mut().map(|t| &mut t.data).collect();
    if train_towers {
        grads.extend(tower_grads);
        decay.extend(tower_model.params.iter().map(|t| t.shape.len() > 1));
        params.extend(tower_model.params.iter_mut().map(|t| &mut t.data));
    }
    losses.grad_norm = optim.step(&mut params, &mut grads, &decay);
    let ls = tower_model.logit_scale;
    tower_model.params[ls].data[0] = clamp_theta(tower_model.params[ls].data[0]);
    losses
}

/// Trains a policy on the dataset at `root`; writes `RUN_DIR/{config.json,
/// tokenizer.json, checkpoint.safetensors, policy.safetensors, log.jsonl, policy.json}`.
#[allow(
    clippy::too_many_lines,
    clippy::similar_names,
    reason = "the run in order: prepare, loop, finish; paired names of the math (x and dx, gw and gb)"
)]
pub fn train_policy(
    root: &Path,
    out: &Path,
    o: &PolicyOptions,
    resume: bool,
    progress: &dyn Progress,
) -> Result<PolicyMetrics> {
    o.check()?;
    std::fs::create_dir_all(out).map_err(io("create", out))?;
    let ckpt = out.join("checkpoint.safetensors");
    if ckpt.exists() && !resume {
        return Err(TrainError::RunExists {
            path: out.to_path_buf(),
        });
    }
    let dataset = Dataset::open(root)?;
    let mut plan_options = TrainOptions::new(o.budget);
    plan_options.seed = o.seed;
    let (plan, _, _) = ensure_plan(root, &plan_options, progress)?;
    let tasks = &dataset.tasks;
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
    // Tokenizer and towers: the alignment run's, or new ones.
    let tok_path = out.join("tokenizer.json");
    let aligned = o
        .align_run
        .as_ref()
        .map(|dir| crate::checkpoint::load(&dir.join("checkpoint.safetensors")))
        .transpose()?;
    let tokenizer = if resume && tok_path.exists() {
        TextTokenizer::load(&tok_path, 16)?
    } else if let Some(dir) = &o.align_run {
        let max_len = aligned.as_ref().map_or(16, |a| a.model.config.max_len);
        let t = TextTokenizer::load(&dir.join("tokenizer.json"), max_len)?;
        t.save(&tok_path)?;
        t
    } else {
        let train_tasks: HashSet<u64> = pairs.iter().map(|p| p.2).collect();
        let t = dataset_tokenizer(tasks, &train_tasks, &variants, o.vocab)?;
        t.save(&tok_path)?;
        t
    };
    let heldout = heldout_set(root)?;
    let mut episodes: HashSet<u64> = plan.episodes.iter().map(|e| e.episode_index).collect();
    let mut wanted: HashSet<(u64, u32)> = plan
        .episodes
        .iter()
        .flat_map(|e| (0..e.length as u32).map(move |f| (e.episode_index, f)))
        .collect();
    for &(e, last) in &heldout.episodes {
        episodes.insert(e);
        wanted.extend((0..=last).map(|f| (e, f)));
    }
    progress.stage("decoding frames", wanted.len() as u64);
    let frames = load_frames(&dataset, &first_camera(&dataset)?, &wanted, &|done, _| {
        progress.set_done(done);
    })?;
    progress.stage("reading actions and states", 0);
    let init = if resume && ckpt.exists() {
        None
    } else {
        o.init_run
            .as_ref()
            .map(|dir| load_policy(&dir.join("policy.safetensors")))
            .transpose()?
            .map(|(m, _, _)| m)
    };
    let target = init.as_ref().map_or(o.target, |m| m.target);
    let mut actions = load_vectors(&dataset, &episodes, "action")?;
    let step_limit = crate::target::step_limit(&actions);
    // The states, read once: the policy's input, and the waypoints' positions.
    let mut states = if o.proprio || target == ActionTarget::Waypoint {
        load_vectors(&dataset, &episodes, "observation.state")?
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
    let (action_mean, action_std) = match (&init, target) {
        (Some(m), _) => (m.action_mean.clone(), m.action_std.clone()),
        (None, ActionTarget::Waypoint) => crate::target::moments(&actions),
        (None, ActionTarget::Delta) => feature_norm(&dataset, "action")?,
    };
    let state = if o.proprio {
        let (m, s) = feature_norm(&dataset, "observation.state")?;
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
    let state = init.as_ref().map_or(state, |m| m.state.clone());
    let data = Data {
        rows,
        labeled,
        pairs,
        frames,
        actions,
        action_mean: action_mean.clone(),
        action_std: action_std.clone(),
        states,
        state: state.clone(),
        chunk: init.as_ref().map_or(o.chunk.max(1), PolicyModel::chunk),
        tasks,
        variants,
    };
    let optim_config = OptimConfig {
        lr: o.lr,
        warmup: (o.steps / 10).clamp(1, 2000),
        steps: o.steps,
        weight_decay: o.weight_decay,
        clip_norm: 1.0,
    };
    let (mut model, mut optim, start) = if resume && ckpt.exists() {
        let (m, optim, step) = load_policy(&ckpt)?;
        let sizes = optimized_sizes(&m, o);
        let optim = optim.unwrap_or_else(|| AdamW::new(optim_config, &sizes));
        (m, optim, step)
    } else {
        let mut towers = match aligned {
            Some(a) => a.model,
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
                    PolicyConfig {
                        channels: o.channels.clone(),
                        readout: o.readout,
                        film_identity: o.film_identity,
                        with_start: o.with_start,
                        coords: o.coords,
                        ..PolicyConfig::small(
                            towers.config.embed,
                            action_mean.len() * o.chunk.max(1),
                            state.width(),
                        )
                    },
                    o.seed,
                )
            },
            |m| m.policy.clone(),
        );
        let m = PolicyModel {
            method: o.method,
            towers,
            policy,
            tokenizer,
            action_mean,
            action_std,
            state,
            target,
            step_limit: init.as_ref().map_or(step_limit, |m| m.step_limit),
        };
        let sizes = optimized_sizes(&m, o);
        (m, AdamW::new(optim_config, &sizes), 0)
    };
    write_json(&out.join("config.json"), o)?;
    let log_path = out.join("log.jsonl");
    let (mut log, kept) = reopen_log(&log_path, start)?;
    let mut recent: Vec<StepLosses> = kept
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| StepLosses {
            goal: v["goal_loss"].as_f64().map(|x| x as f32),
            language: v["language_loss"].as_f64().map(|x| x as f32),
            align: v["align_loss"].as_f64().map(|x| x as f32),
            grad_norm: v["grad_norm"].as_f64().unwrap_or(0.0) as f32,
        })
        .collect();
    let align = o.method == PolicyMethod::Grif && !o.freeze_towers && o.align_weight > 0.0;
    let stamp = model.stamp();
    progress.stage("policy steps", o.steps);
    progress.set_done(start);
    let started = Instant::now();
    let PolicyModel {
        towers,
        policy,
        tokenizer,
        ..
    } = &mut model;
    let shape = Shape {
        towers: towers.config.clone(),
        image_size: policy.config.image_size,
        with_start: policy.config.with_start,
        tokenizer,
    };
    let mut next = if start < o.steps {
        Some(build_batch(o, &data, &shape, start, align)?)
    } else {
        None
    };
    for step in start..o.steps {
        let batch = next.take().unwrap_or_default();
        // The next batch is built while this step runs.
        let (losses, built) = rayon::join(
            || policy_step(towers, policy, &mut optim, &batch, o),
            || (step + 1 < o.steps).then(|| build_batch(o, &data, &shape, step + 1, align)),
        );
        next = built.transpose()?;
        recent.push(losses);
        let line = serde_json::json!({
            "step": step, "goal_loss": losses.goal, "language_loss": losses.language,
            "align_loss": losses.align, "grad_norm": losses.grad_norm,
            "lr": crate::optim::learning_rate(&optim.config, step),
        });
        writeln!(log, "{line}").map_err(io("write", &log_path))?;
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
            save_parts(&ckpt, towers, policy, &stamp, Some(&optim), done)?;
        }
    }
    drop(shape);
    save_policy(&out.join("policy.safetensors"), &model, None, o.steps)?;
    progress.stage("held-out action error", 0);
    let heldout_action_error = heldout_error(&model, &data, &heldout)?;
    let tail = &recent[recent.len().saturating_sub(50)..];
    let mean = |f: fn(&StepLosses) -> Option<f32>| -> Option<f32> {
        let v: Vec<f32> = tail.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
    };
    let metrics = PolicyMetrics {
        options: o.clone(),
        episodes: plan.episodes.len() as u64,
        labeled_episodes: plan.episodes.iter().filter(|e| e.labeled).count() as u64,
        goal_rows: data.rows.len() as u64,
        language_rows: data.labeled.len() as u64,
        final_goal_loss: mean(|l| l.goal),
        final_language_loss: mean(|l| l.language),
        final_align_loss: mean(|l| l.align),
        heldout_action_error,
        policy_parameters: model.policy.parameter_count(),
        train_s: started.elapsed().as_secs_f64(),
    };
    write_json(&out.join("policy.json"), &metrics)?;
    Ok(metrics)
}

/// Sizes of the tensors the optimizer updates: the policy's, then the towers' unless
/// frozen.
fn optimized_sizes(m: &PolicyModel, o: &PolicyOptions) -> Vec<usize> {
    let mut sizes: Vec<usize> = m.policy.params.iter().map(|t| t.data.len()).collect();
    if !o.freeze_towers {
        sizes.extend(m.towers.params.iter().map(|t| t.data.len()));
    }
    sizes
}

/// The policy's squared action error per component over every frame but the last of the
/// held-out episodes, normalized by the action's standard deviation.
fn heldout_error(model: &PolicyModel, data: &Data<'_>, heldout: &HeldOut) -> Result<Vec<f64>> {
    let d = model.action_mean.len();
    let mut sums = vec![0.0f64; d];
    let mut count = 0u64;
    let (w, h) = (data.frames.width, data.frames.height);
    for (k, &(e, last)) in heldout.episodes.iter().enumerate() {
        let get = |f: u32| {
            data.frames.get(e, f).ok_or_else(|| {
                TrainError::Data(format!("frame {f} of held-out episode {e} was not loaded"))
            })
        };
        let z = if model.method.follows_language() {
            model.instruction_embeddings(&[heldout.instructions[k].as_str()])?
        } else {
            model.goal_embeddings(&[(get(0)?, get(last)?)], w, h)
        };
        let frames: Vec<&[u8]> = (0..last).map(get).collect::<Result<_>>()?;
        if frames.is_empty() {
            continue;
        }
        let states: Vec<Vec<f64>> = (0..last)
            .map(|f| {
                data.states
                    .get(&(e, f))
                    .map(|s| s.iter().map(|v| f64::from(*v)).collect())
                    .unwrap_or_default()
            })
            .collect();
        let z: Vec<f32> = std::iter::repeat_n(z, frames.len()).flatten().collect();
        let starts = vec![get(0)?; frames.len()];
        let predicted = model.predict(&frames, &starts, w, h, &z, &states);
        for (f, p) in predicted.iter().enumerate() {
            let truth = data.actions.get(&(e, f as u32)).ok_or_else(|| {
                TrainError::Data(format!("held-out episode {e} frame {f} has no action"))
            })?;
            for i in 0..d {
                let std = f64::from(model.action_std[i]);
                sums[i] += ((p[i] - f64::from(truth[i])) / std).powi(2);
            }
            count += 1;
        }
    }
    Ok(sums.iter().map(|s| s / count.max(1) as f64).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_are_told_by_their_names_and_coded_so_that_minus_pi_is_pi() {
        let names: Vec<String> = ["x", "eef_roll", "wrist.Pitch", "yaw", "gripper", "yawn"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect();
        let c = StateCoding::new(vec![0.0; 6], vec![2.0; 6], Some(&names));
        assert_eq!(c.angles, [false, true, true, true, false, false]);
        assert_eq!(c.width(), 9);
        let code = |roll: f32| {
            let mut out = Vec::new();
            c.encode(&[1.0, roll, 0.0, 0.0, 0.5, 4.0], &mut out);
            out
        };
        let (a, b) = (code(std::f32::consts::PI), code(-std::f32::consts::PI));
        assert!(
            a.iter().zip(&b).all(|(u, v)| (u - v).abs() < 1e-5),
            "{a:?} {b:?}"
        );
        // Standardized components stay standardized: (1 - 0) / 2, (0.5 - 0) / 2, 4 / 2.
        assert_eq!((a[0], a[7], a[8]), (0.5, 0.25, 2.0));
        assert!(StateCoding::new(vec![0.0; 2], vec![1.0; 2], None).angles == [false, false]);
    }
}
