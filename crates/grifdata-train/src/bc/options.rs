//! The options of a policy run ([`PolicyOptions`], checked by [`PolicyOptions::check`]) and
//! the methods it trains ([`PolicyMethod`]).

use std::path::PathBuf;

use grifdata_format::BadOption;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::policy::{PolicyConfig, Readout};
use crate::target::ActionTarget;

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

    /// Whether the method trains on goal rows (every frame with its hindsight goal).
    pub(crate) fn goal_rows(self) -> bool {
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
    /// Keep the policy and the image tower h as they are (from `init_run`): only the text
    /// tower f is trained, by language BC through the fixed policy and by the alignment to
    /// the fixed h(s0, g). GRIF's transfer step on a goal policy trained once: f learns to
    /// say what the policy already follows, and the policy cannot be pulled away by
    /// language rows whose z it has not seen.
    #[serde(default)]
    pub freeze_policy: bool,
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
    /// Scale of the augmentation's ranges (`crate::data::augment_ranges`; 1: crop area
    /// 0.8-1 and jitter by up to 20%).
    #[serde(default = "unit_strength")]
    pub augment_strength: f32,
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
    /// Decay of the moving average of the trained weights that the finished run keeps
    /// (`crate::ema`; 0: keep the last step's weights).
    #[serde(default)]
    pub ema: f32,
    /// Checkpoint every this many steps (and at the end).
    pub checkpoint_every: u64,
    /// Tokenizer vocabulary when no alignment run gives one.
    pub vocab: usize,
}

fn unit_strength() -> f32 {
    1.0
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
            freeze_policy: false,
            init_run: None,
            align_weight: 1.0,
            augment: true,
            augment_strength: 1.0,
            paraphrases: true,
            proprio: true,
            readout: Readout::Keypoints,
            chunk: 4,
            channels: default_channels(),
            film_identity: false,
            with_start: false,
            coords: false,
            target: ActionTarget::Delta,
            ema: 0.0,
            checkpoint_every: 500,
            vocab: 2000,
        }
    }

    /// The policy network a fresh run of these options builds, for task embeddings of
    /// `task_dim`, `action_width` components per action (the head predicts `chunk` of them)
    /// and a coded state of `state_width` (0: no state).
    #[must_use]
    pub fn policy_config(
        &self,
        task_dim: usize,
        action_width: usize,
        state_width: usize,
    ) -> PolicyConfig {
        PolicyConfig {
            channels: self.channels.clone(),
            readout: self.readout,
            film_identity: self.film_identity,
            with_start: self.with_start,
            coords: self.coords,
            ..PolicyConfig::small(task_dim, action_width * self.chunk.max(1), state_width)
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
        if self.freeze_policy {
            name.push_str("-frozen-policy");
        }
        PathBuf::from("runs").join(name)
    }

    /// Refuses options that cannot work (before anything is read or written).
    pub(crate) fn check(&self) -> Result<()> {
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
        crate::data::check_augment_strength(self.augment_strength)?;
        if !(0.0..1.0).contains(&self.ema) {
            return Err(BadOption::new(
                "ema",
                self.ema,
                "must be in [0, 1): 0 keeps the last weights, 0.999 averages about the last 1,000 steps",
            )
            .into());
        }
        if self.freeze_towers && self.align_run.is_none() {
            return Err(BadOption::new(
                "freeze_towers",
                true,
                "frozen towers must come from an alignment run (name one)",
            )
            .into());
        }
        if self.freeze_policy {
            let problem = if self.freeze_towers {
                Some("cannot be set with frozen towers: nothing would be trained")
            } else if self.init_run.is_none() {
                Some("a fixed policy must come from a finished policy run (name one to start from)")
            } else if !self.method.follows_language() {
                Some("trains the text tower, which only a language-following method has")
            } else {
                None
            };
            if let Some(problem) = problem {
                return Err(BadOption::new("freeze_policy", true, problem).into());
            }
        }
        Ok(())
    }

    /// Whether the step updates the policy network.
    #[must_use]
    pub fn trains_policy(&self) -> bool {
        !self.freeze_policy
    }

    /// Whether the step updates the image tower h.
    #[must_use]
    pub fn trains_image_tower(&self) -> bool {
        !self.freeze_towers && !self.freeze_policy
    }

    /// Whether the step updates the tower tensor `name`: the text tower's (`text.*`) and the
    /// logit scale unless the towers are frozen, the image tower's with it.
    #[must_use]
    pub fn trains_tower_tensor(&self, name: &str) -> bool {
        if name.starts_with("text.") || name == "logit_scale" {
            !self.freeze_towers
        } else {
            self.trains_image_tower()
        }
    }
}
