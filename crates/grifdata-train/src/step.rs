//! One training step of the model on a prepared batch: forward, loss, backward, `AdamW`.

use crate::loss::info_nce;
use crate::model::{Dropout, Model};
use crate::optim::{AdamW, clamp_theta};

/// A batch ready for the model.
#[derive(Debug, Clone, Default)]
pub struct StepBatch {
    /// `n x in_channels x size x size`, normalized.
    pub images: Vec<f32>,
    /// `n x max_len` token ids.
    pub tokens: Vec<u32>,
    /// Real tokens per row.
    pub lens: Vec<usize>,
    /// Positive classes.
    pub classes: Vec<u32>,
    /// Dropout in the text tower for this step.
    pub text_dropout: Option<Dropout>,
}

impl StepBatch {
    /// Rows.
    #[must_use]
    pub fn len(&self) -> usize {
        self.lens.len()
    }

    /// No rows.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.lens.is_empty()
    }
}

/// What one step measured.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepStats {
    /// Loss before the update.
    pub loss: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
    /// Milliseconds in forward + loss.
    pub forward_ms: f64,
    /// Milliseconds in backward.
    pub backward_ms: f64,
    /// Milliseconds in the optimizer.
    pub optimizer_ms: f64,
}

/// Applies one step to `model` and `optim`.
pub fn train_step(model: &mut Model, optim: &mut AdamW, batch: &StepBatch) -> StepStats {
    let n = batch.len();
    let t0 = std::time::Instant::now();
    // The towers run side by side: the text tower's serial stretches (norms, attention of
    // short sequences, embedding sums) then overlap the image tower's parallel products.
    let m: &Model = model;
    let ((img, ic), (txt, tc)) = rayon::join(
        || m.image_forward(&batch.images, n, true),
        || m.text_forward_with(&batch.tokens, &batch.lens, n, true, batch.text_dropout),
    );
    let theta = model.params[model.logit_scale].data[0];
    let out = info_nce(&txt, &img, n, model.config.embed, &batch.classes, theta);
    let t1 = std::time::Instant::now();
    let m: &Model = model;
    // The towers touch disjoint tensors, so the text gradients are added into the image ones.
    let (mut grads, mut gt) = (m.zero_grads(), m.zero_grads());
    rayon::join(
        || m.image_backward(&ic, &out.d_image, &mut grads),
        || m.text_backward(&tc, &out.d_text, &mut gt),
    );
    add_grads(&mut grads, gt);
    grads[m.logit_scale][0] += out.d_theta;
    drop((ic, tc));
    let t2 = std::time::Instant::now();
    let grad_norm = apply_update(model, optim, &mut grads);
    let t3 = std::time::Instant::now();
    StepStats {
        loss: out.loss,
        grad_norm,
        forward_ms: (t1 - t0).as_secs_f64() * 1e3,
        backward_ms: (t2 - t1).as_secs_f64() * 1e3,
        optimizer_ms: (t3 - t2).as_secs_f64() * 1e3,
    }
}

/// Adds `other` into `grads` (two passes that touched the same or disjoint tensors).
pub(crate) fn add_grads(grads: &mut [Vec<f32>], other: Vec<Vec<f32>>) {
    for (g, t) in grads.iter_mut().zip(other) {
        for (x, y) in g.iter_mut().zip(t) {
            *x += y;
        }
    }
}

/// One `AdamW` update of every parameter (weight decay on matrices only), then the logit
/// scale clamped; returns the gradient norm before clipping.
pub(crate) fn apply_update(model: &mut Model, optim: &mut AdamW, grads: &mut [Vec<f32>]) -> f32 {
    let decay: Vec<bool> = model.params.iter().map(|t| t.shape.len() > 1).collect();
    let mut params: Vec<&mut Vec<f32>> = model.params.iter_mut().map(|t| &mut t.data).collect();
    let grad_norm = optim.step(&mut params, grads, &decay);
    let ls = model.logit_scale;
    model.params[ls].data[0] = clamp_theta(model.params[ls].data[0]);
    grad_norm
}
