//! One optimizer step of a policy run ([`policy_step`]): the task embeddings, the policy's
//! action regression on goal and language rows, the alignment loss, and one `AdamW` update
//! of everything trained.

use super::batch::PolicyBatch;
use super::options::PolicyOptions;
use crate::loss::{info_nce, normalize_backward, normalize_rows};
use crate::model::Model;
use crate::optim::{AdamW, clamp_theta};
use crate::policy::Policy;

/// Losses of one step.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct StepLosses {
    pub(super) goal: Option<f32>,
    pub(super) language: Option<f32>,
    pub(super) align: Option<f32>,
    pub(super) grad_norm: f32,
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
pub(super) fn policy_step(
    tower_model: &mut Model,
    policy: &mut Policy,
    optim: &mut AdamW,
    b: &PolicyBatch,
    o: &PolicyOptions,
) -> StepLosses {
    let towers: &Model = tower_model;
    let embed = towers.config.embed;
    let train_towers = !o.freeze_towers;
    let train_image = o.trains_image_tower();
    let ng = b.goal_rows;
    let nl = b.lens.len();
    // Task embeddings.
    let (goal_u, goal_cache) = if ng > 0 {
        let (u, c) = towers.image_forward(&b.goal_pairs, ng, train_image);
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
            let (img, ic) = towers.image_forward(&b.align_pairs, na, train_image);
            let (txt, tc) = towers.text_forward(&b.align_tokens, &b.align_lens, na);
            let theta = towers.params[towers.logit_scale].data[0];
            let mut out = info_nce(&txt, &img, na, embed, &b.align_classes, theta);
            for v in out.d_image.iter_mut().chain(out.d_text.iter_mut()) {
                *v *= o.align_weight;
            }
            if train_image {
                towers.image_backward(&ic, &out.d_image, &mut tower_grads);
            }
            towers.text_backward(&tc, &out.d_text, &mut tower_grads);
            tower_grads[towers.logit_scale][0] += out.d_theta * o.align_weight;
            losses.align = Some(out.loss);
        }
    }
    drop((goal_cache, lang_cache));
    // One update of everything trained, in the order of `optimized_sizes`: the policy unless
    // fixed, then the tower tensors the options train.
    let (mut grads, mut decay, mut params) = (Vec::new(), Vec::new(), Vec::new());
    if o.trains_policy() {
        grads = policy_grads;
        decay.extend(policy.params.iter().map(|t| t.shape.len() > 1));
        params.extend(policy.params.iter_mut().map(|t| &mut t.data));
    }
    for (t, g) in tower_model.params.iter_mut().zip(tower_grads) {
        if o.trains_tower_tensor(&t.name) {
            grads.push(g);
            decay.push(t.shape.len() > 1);
            params.push(&mut t.data);
        }
    }
    losses.grad_norm = optim.step(&mut params, &mut grads, &decay);
    let ls = tower_model.logit_scale;
    tower_model.params[ls].data[0] = clamp_theta(tower_model.params[ls].data[0]);
    losses
}

/// A step's goal rows, GCBC's whole batch, as [`goal_step`] takes them.
#[derive(Debug)]
pub struct GoalRows(PolicyBatch);

impl GoalRows {
    /// `rows` goal rows: observations `s_t` (`rows x image_channels x size x size`, values
    /// about in [-1, 1]), coded states (`rows x state_dim`; empty without state),
    /// normalized action targets (`rows x action_dim`) and the `(s0, g)` pairs h embeds
    /// (`rows x 6 x size x size`).
    #[must_use]
    pub fn new(
        obs: Vec<f32>,
        states: Vec<f32>,
        actions: Vec<f32>,
        goal_pairs: Vec<f32>,
        rows: usize,
    ) -> Self {
        GoalRows(PolicyBatch {
            obs,
            states,
            actions,
            goal_rows: rows,
            goal_pairs,
            ..PolicyBatch::default()
        })
    }

    /// The observations, states, action targets and `(s0, g)` pairs, as given to
    /// [`GoalRows::new`].
    #[must_use]
    pub fn parts(&self) -> (&[f32], &[f32], &[f32], &[f32]) {
        let b = &self.0;
        (&b.obs, &b.states, &b.actions, &b.goal_pairs)
    }
}

/// One `train-policy` optimizer step on goal rows alone: the run's own step with no
/// language rows and no alignment pairs, which is a GCBC run's step (h(s0, g), the policy's
/// regression, one `AdamW` update of what `o` trains; `optim` made with
/// [`super::model::optimized_sizes`]). Returns the goal loss and the gradient norm before
/// clipping. For benchmarks (`benches/policy_step.rs`); a run builds its batches itself.
pub fn goal_step(
    towers: &mut Model,
    policy: &mut Policy,
    optim: &mut AdamW,
    rows: &GoalRows,
    o: &PolicyOptions,
) -> (f32, f32) {
    let l = policy_step(towers, policy, optim, &rows.0, o);
    (l.goal.unwrap_or(0.0), l.grad_norm)
}
