//! A trained policy with its task encoders ([`PolicyModel`]: what a rollout runs, with its
//! embeddings and actions) and its checkpoint: every tensor, policy first, with the method,
//! both configs and the action and state normalization in the metadata.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::options::{PolicyMethod, PolicyOptions};
use super::state::StateCoding;
use crate::checkpoint::{Stored, save_tensors};
use crate::data::Augment;
use crate::ema::Ema;
use crate::error::{Result, TrainError};
use crate::loss::normalize_rows;
use crate::model::{Model, ModelConfig, Tensor};
use crate::optim::AdamW;
use crate::policy::{Policy, PolicyConfig};
use crate::target::ActionTarget;
use crate::tokenize::{TextTokenizer, trim_tokens};

/// The stored form of a policy run's model: what [`PolicyModel::load`] needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct Stamp {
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

/// The tensors the optimizer updates under `o`, in its order: the policy's unless it is
/// fixed, then the tower tensors the options train.
pub(super) fn optimized_tensors<'a>(
    towers: &'a Model,
    policy: &'a Policy,
    o: &PolicyOptions,
) -> Vec<&'a Tensor> {
    let policy = policy.params.iter().filter(|_| o.trains_policy());
    let towers = towers
        .params
        .iter()
        .filter(|t| o.trains_tower_tensor(&t.name));
    policy.chain(towers).collect()
}

/// Sizes of the tensors the optimizer updates under `o`, in its order (that of
/// [`optimized_tensors`], which the step updates them in): what an `AdamW` for a policy run
/// is made with.
#[must_use]
pub fn optimized_sizes(towers: &Model, policy: &Policy, o: &PolicyOptions) -> Vec<usize> {
    optimized_tensors(towers, policy, o)
        .iter()
        .map(|t| t.data.len())
        .collect()
}

impl PolicyModel {
    /// The stored form of the model (its tensors aside).
    pub(super) fn stamp(&self) -> Stamp {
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

/// Writes a policy checkpoint from its parts: the towers, the policy, what
/// [`load_policy`] needs of the rest, the optimizer when given (over the tensors `o`
/// trains) with the moving average of those tensors when the run keeps one (as
/// `ema.<name>`), and the step.
pub(super) fn save_parts(
    path: &Path,
    towers: &Model,
    policy: &Policy,
    stamp: &Stamp,
    optim: Option<(&AdamW, &PolicyOptions, Option<&Ema>)>,
    step: u64,
) -> Result<()> {
    let mut meta = HashMap::from([(
        "policy_run".to_owned(),
        serde_json::to_string(stamp).unwrap_or_default(),
    )]);
    let optimized = optim.map(|(a, o, _)| (a, optimized_tensors(towers, policy, o)));
    let averaged: Vec<Tensor> = match (optim.and_then(|(_, _, e)| e), &optimized) {
        (Some(e), Some((_, trained))) => {
            meta.insert("ema_updates".to_owned(), e.updates.to_string());
            trained
                .iter()
                .zip(&e.shadow)
                .map(|(t, s)| Tensor {
                    name: format!("ema.{}", t.name),
                    shape: t.shape.clone(),
                    data: s.clone(),
                })
                .collect()
        }
        _ => Vec::new(),
    };
    let mut tensors = all_tensors(towers, policy);
    tensors.extend(&averaged);
    let optim = optimized.as_ref().map(|(a, t)| (*a, &t[..]));
    save_tensors(path, &tensors, optim, step, meta)
}

/// The moving average a checkpoint of an averaging run stores for `trained` (the tensors
/// the run's options train, in the optimizer's order), with `decay`.
pub(super) fn load_ema(path: &Path, trained: &[&Tensor], decay: f32) -> Result<Ema> {
    let stored = Stored::open(path)?;
    let shadow = trained
        .iter()
        .map(|t| {
            let name = format!("ema.{}", t.name);
            stored.optional(&name, &t.shape)?.ok_or_else(|| {
                stored.bad(format!(
                    "tensor {name} is missing: the run keeps a moving average of its weights and its checkpoint has none"
                ))
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let updates = stored
        .meta
        .get("ema_updates")
        .and_then(|u| u.parse().ok())
        .unwrap_or_else(|| stored.step());
    Ok(Ema {
        decay,
        shadow,
        updates,
    })
}

/// Puts the average `e` of the tensors `o` trains into `model`, in their place.
pub(super) fn apply_ema(model: &mut PolicyModel, o: &PolicyOptions, e: &Ema) {
    let names: Vec<String> = optimized_tensors(&model.towers, &model.policy, o)
        .iter()
        .map(|t| t.name.clone())
        .collect();
    let by_name: HashMap<&str, &Vec<f32>> =
        names.iter().map(String::as_str).zip(&e.shadow).collect();
    for t in model
        .policy
        .params
        .iter_mut()
        .chain(model.towers.params.iter_mut())
    {
        if let Some(s) = by_name.get(t.name.as_str()) {
            t.data.clone_from(s);
        }
    }
}

/// Writes `model`'s checkpoint (see [`save_parts`]).
pub(super) fn save_policy(
    path: &Path,
    model: &PolicyModel,
    optim: Option<(&AdamW, &PolicyOptions, Option<&Ema>)>,
    step: u64,
) -> Result<()> {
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
pub(super) fn load_policy(path: &Path) -> Result<(PolicyModel, Option<AdamW>, u64)> {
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
