//! A policy step's batch ([`PolicyBatch`]), built from what the run draws from ([`Data`]):
//! goal rows, language rows and alignment pairs, each drawn from the step's own seeded
//! generator, so a resumed run repeats the same batches.

use std::collections::HashMap;

use grifdata_format::rng::Rng;

use super::options::PolicyOptions;
use super::state::StateCoding;
use crate::config::TaskInput;
use crate::data::{Augment, FrameCache, write_image_input};
use crate::error::{Result, TrainError};
use crate::model::ModelConfig;
use crate::tokenize::{TextTokenizer, pick_text, trim_tokens};

/// A training frame with its hindsight goal.
#[derive(Debug, Clone, Copy)]
pub(super) struct Row {
    pub(super) episode: u64,
    pub(super) frame: u32,
    pub(super) goal: u32,
    /// Task index when the episode is labeled at this budget.
    pub(super) task: Option<u64>,
}

/// One step's inputs.
#[derive(Debug, Default)]
pub(super) struct PolicyBatch {
    /// Policy rows, goal rows first, then language rows: observations, normalized states
    /// and actions, in the order the policy sees them in one forward pass.
    pub(super) obs: Vec<f32>,
    pub(super) states: Vec<f32>,
    pub(super) actions: Vec<f32>,
    /// How many leading rows are goal rows.
    pub(super) goal_rows: usize,
    /// Goal rows' `(s0, g)` images for h.
    pub(super) goal_pairs: Vec<f32>,
    /// Language rows' tokens for f.
    pub(super) tokens: Vec<u32>,
    pub(super) lens: Vec<usize>,
    /// Alignment pairs: `(s0, g)` images, tokens, positive classes.
    pub(super) align_pairs: Vec<f32>,
    pub(super) align_tokens: Vec<u32>,
    pub(super) align_lens: Vec<usize>,
    pub(super) align_classes: Vec<u32>,
}

/// What the data a run draws from holds.
pub(super) struct Data<'a> {
    pub(super) rows: Vec<Row>,
    pub(super) labeled: Vec<Row>,
    /// One pair per labeled episode: (episode, final frame, task).
    pub(super) pairs: Vec<(u64, u32, u64)>,
    pub(super) frames: FrameCache,
    pub(super) actions: HashMap<(u64, u32), Vec<f32>>,
    pub(super) action_mean: Vec<f32>,
    pub(super) action_std: Vec<f32>,
    /// Empty when the policy takes no state.
    pub(super) states: HashMap<(u64, u32), Vec<f32>>,
    pub(super) state: StateCoding,
    /// Actions per target (the frame's and the next ones; past the end, the last).
    pub(super) chunk: usize,
    pub(super) tasks: &'a [String],
    pub(super) variants: HashMap<u64, Vec<String>>,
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
pub(super) struct Shape<'a> {
    pub(super) towers: ModelConfig,
    pub(super) image_size: usize,
    /// The policy sees the episode's first frame beside the current one.
    pub(super) with_start: bool,
    pub(super) tokenizer: &'a TextTokenizer,
}

/// Builds step `step`'s batch (deterministic in the seed and the step).
#[allow(
    clippy::many_single_char_names,
    clippy::too_many_lines,
    reason = "the names follow the math (n, d, k, w, x, dx); one pass, in the order of the math"
)]
pub(super) fn build_batch(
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
            Augment::random_scaled(rng, o.augment_strength)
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
    // Goal rows train the policy and h: none when both are kept fixed.
    if o.method.goal_rows() && o.trains_policy() {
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
