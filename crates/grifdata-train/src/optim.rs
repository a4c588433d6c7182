//! `AdamW` with linear warmup and cosine decay, global-norm gradient clipping, and the clamp
//! of the logit scale to [0.01, 100] (temperature in [0.01, 100]).

use serde::{Deserialize, Serialize};

/// Optimizer settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimConfig {
    /// Peak learning rate.
    pub lr: f32,
    /// Warmup steps (linear from 0).
    pub warmup: u64,
    /// Total steps (cosine decay to 0 at the end).
    pub steps: u64,
    /// Decoupled weight decay, applied to matrices only (not biases, norms, the scale).
    pub weight_decay: f32,
    /// Global gradient-norm clip.
    pub clip_norm: f32,
}

/// Learning rate at `step` (0-based).
#[must_use]
pub fn learning_rate(c: &OptimConfig, step: u64) -> f32 {
    if step < c.warmup {
        return c.lr * (step + 1) as f32 / c.warmup as f32;
    }
    let span = c.steps.saturating_sub(c.warmup).max(1);
    let progress = ((step - c.warmup) as f32 / span as f32).min(1.0);
    c.lr * 0.5 * (1.0 + (std::f32::consts::PI * progress).cos())
}

/// Adam moments.
#[derive(Debug, Clone)]
pub struct AdamW {
    /// Settings.
    pub config: OptimConfig,
    /// First moments.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
    /// Steps taken.
    pub t: u64,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl AdamW {
    /// Fresh moments for parameters shaped like `shapes`.
    #[must_use]
    pub fn new(config: OptimConfig, sizes: &[usize]) -> Self {
        AdamW {
            config,
            m: sizes.iter().map(|n| vec![0.0; *n]).collect(),
            v: sizes.iter().map(|n| vec![0.0; *n]).collect(),
            t: 0,
        }
    }

    /// Clips `grads` to the global norm and applies one step; returns the norm before clipping.
    /// `decay[i]` says whether tensor `i` gets weight decay.
    pub fn step(
        &mut self,
        params: &mut [&mut Vec<f32>],
        grads: &mut [Vec<f32>],
        decay: &[bool],
    ) -> f32 {
        let norm = grads
            .iter()
            .flatten()
            .map(|g| f64::from(*g) * f64::from(*g))
            .sum::<f64>()
            .sqrt() as f32;
        let clip = if norm > self.config.clip_norm {
            self.config.clip_norm / norm
        } else {
            1.0
        };
        let lr = learning_rate(&self.config, self.t);
        self.t += 1;
        let bc1 = 1.0 - BETA1.powi(self.t as i32);
        let bc2 = 1.0 - BETA2.powi(self.t as i32);
        for (i, p) in params.iter_mut().enumerate() {
            let wd = if decay[i] {
                self.config.weight_decay
            } else {
                0.0
            };
            for ((w, g), (m, v)) in p
                .iter_mut()
                .zip(&grads[i])
                .zip(self.m[i].iter_mut().zip(self.v[i].iter_mut()))
            {
                let g = g * clip;
                *m = BETA1 * *m + (1.0 - BETA1) * g;
                *v = BETA2 * *v + (1.0 - BETA2) * g * g;
                let update = (*m / bc1) / ((*v / bc2).sqrt() + EPS);
                *w -= lr * (update + wd * *w);
            }
        }
        norm
    }
}

/// Bounds of the log logit scale: scale in [0.01, 100].
#[must_use]
pub fn clamp_theta(theta: f32) -> f32 {
    theta.clamp(0.01f32.ln(), 100f32.ln())
}
