//! The text tower f(l): token + learned position embedding, pre-norm transformer layers
//! ([`crate::stack`]), a pooled sentence vector, linear to the embedding. grif-small pools
//! the mean of the real tokens; CLIP's tower attends causally and pools its end-of-text
//! position through a final layer norm ([`TextPool`]).

use crate::config::ModelConfig;
use crate::nn::{Activation, layer_norm_forward};
use crate::params::{Builder, Linear, Norm, Tensor};
use crate::stack::{self, Layer, LayerCache, StackShape};

/// How the tower turns its token rows into one sentence vector.
#[derive(Debug, Clone, Copy)]
enum TextPool {
    /// grif-small: the mean of the real tokens' rows.
    Mean,
    /// CLIP: the end-of-text position's row, layer-normed.
    EndOfText { norm: Norm, eos_token_id: u32 },
}

/// Where the text tower's tensors sit, and its stack's options.
#[derive(Debug, Clone)]
pub(crate) struct TextTower {
    token: usize,
    position: usize,
    layers: Vec<Layer>,
    pool: TextPool,
    proj: Linear,
    act: Activation,
}

/// Inverted dropout in the text tower ([`crate::model::Model::text_forward_with`]): each
/// component of the token embeddings (token plus position) and of the pooled sentence vector
/// is zeroed with probability `p` and the others scaled by `1 / (1 - p)`, so the expected
/// input of the next layer is unchanged and evaluation runs without it. The masks are drawn
/// from `seed`, so a step is as repeatable as its seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropout {
    /// Probability of zeroing a component, in `[0, 1)`.
    pub p: f32,
    /// Seed of the masks.
    pub seed: u64,
}

impl Dropout {
    /// `n` factors, each 0 (probability `p`) or `1 / (1 - p)`, from stream `stream`.
    fn mask(self, n: usize, stream: u64) -> Vec<f32> {
        let mut rng = grifdata_format::rng::Rng::new(self.seed, stream);
        let (p, keep) = (f64::from(self.p), 1.0 / (1.0 - self.p));
        (0..n)
            .map(|_| if rng.unit() < p { 0.0 } else { keep })
            .collect()
    }
}

/// Multiplies `x` by `mask` component by component (nothing when the mask is empty).
fn apply_mask(x: &mut [f32], mask: &[f32]) {
    if !mask.is_empty() {
        for (v, m) in x.iter_mut().zip(mask) {
            *v *= m;
        }
    }
}

/// Text tower forward cache.
#[derive(Debug, Default)]
pub struct TextCache {
    batch: usize,
    /// Row offsets of the packed sequences.
    offsets: Vec<usize>,
    tokens: Vec<u32>,
    layers: Vec<LayerCache>,
    /// CLIP: the pooled (end-of-text) position of each row and its final layer norm.
    eos: Vec<usize>,
    final_ln: (Vec<f32>, Vec<f32>, Vec<f32>),
    pooled: Vec<f32>,
    /// Dropout masks of the embeddings and of the pooled vectors (empty without dropout).
    embed_mask: Vec<f32>,
    pooled_mask: Vec<f32>,
}

/// Row offsets of `batch` sequences of `lens[i]` (at least 1, at most `l`) tokens each.
fn packed_offsets(lens: &[usize], l: usize) -> Vec<usize> {
    let mut out = vec![0];
    for n in lens {
        out.push(out[out.len() - 1] + n.clamp(&1, &l.max(1)));
    }
    out
}

impl TextTower {
    /// A fresh grif-small text tower (N(0, 0.02) embeddings, Xavier-like linears), or CLIP's
    /// layout when the config has a [`crate::config::ClipShape`].
    pub(crate) fn new(b: &mut Builder, c: &ModelConfig) -> Self {
        let d = c.d_model;
        let token = b.normal("text.token.weight".into(), vec![c.vocab, d], 0.02);
        let position = b.normal("text.position.weight".into(), vec![c.max_len, d], 0.02);
        let layers = (0..c.layers)
            .map(|l| Layer::new(b, &format!("text.layer{l}"), d, c.ff))
            .collect();
        let (pool, proj, act) = match &c.clip {
            Some(k) => {
                let norm = b.norm("text.final_ln", d);
                let proj = b.linear_no_bias("text.proj", d, c.embed, 0.02);
                let pool = TextPool::EndOfText {
                    norm,
                    eos_token_id: k.eos_token_id,
                };
                (pool, proj, k.text_act)
            }
            None => (
                TextPool::Mean,
                b.linear("text.proj", d, c.embed),
                Activation::GeluTanh,
            ),
        };
        TextTower {
            token,
            position,
            layers,
            pool,
            proj,
            act,
        }
    }

    /// The token and position embeddings' indices.
    pub(crate) fn embeddings(&self) -> (usize, usize) {
        (self.token, self.position)
    }

    /// The transformer layers.
    pub(crate) fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// The projection to the embedding.
    pub(crate) fn proj(&self) -> Linear {
        self.proj
    }

    /// The final layer norm of an end-of-text pooling tower (CLIP's).
    pub(crate) fn final_norm(&self) -> Option<Norm> {
        match self.pool {
            TextPool::Mean => None,
            TextPool::EndOfText { norm, .. } => Some(norm),
        }
    }

    fn shape<'a>(&self, c: &ModelConfig, offsets: &'a [usize]) -> StackShape<'a> {
        StackShape {
            offsets,
            d: c.d_model,
            heads: c.heads,
            ff: c.ff,
            act: self.act,
            causal: matches!(self.pool, TextPool::EndOfText { .. }),
        }
    }

    /// CLIP's pooled position of each row: the first end-of-text token, or with the legacy
    /// id 2 the largest id (Hugging Face's rule); the last real token when there is none.
    fn eos_positions(eos: u32, tokens: &[u32], lens: &[usize], l: usize) -> Vec<usize> {
        lens.iter()
            .enumerate()
            .map(|(s, &n)| {
                let row = &tokens[s * l..s * l + n.clamp(1, l)];
                let found = if eos == 2 {
                    row.iter()
                        .enumerate()
                        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
                        .map(|(i, _)| i)
                } else {
                    row.iter().position(|t| *t == eos)
                };
                found.unwrap_or(row.len() - 1)
            })
            .collect()
    }

    /// Embeds `batch` token sequences (`batch x L` ids with `L <= max_len`, `lens[i]` real
    /// tokens each); the cache holds what [`TextTower::backward`] needs when `keep`.
    ///
    /// # Panics
    /// When `L` exceeds the model's `max_len` (there is no position embedding for it).
    #[allow(
        clippy::too_many_arguments,
        clippy::many_single_char_names,
        reason = "the tokens, their shape and the options; the names follow the math (n, d, k, w, x, dx)"
    )]
    pub(crate) fn forward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        tokens: &[u32],
        lens: &[usize],
        batch: usize,
        keep: bool,
        dropout: Option<Dropout>,
    ) -> (Vec<f32>, TextCache) {
        let p = |i: usize| params[i].data.as_slice();
        // Sequences may be shorter than max_len (a batch is padded to its longest row only).
        let (l, d) = (tokens.len() / batch.max(1), c.d_model);
        assert!(
            l <= c.max_len,
            "{l} tokens per row exceed max_len {}",
            c.max_len
        );
        // Only the real tokens become rows (`packed_offsets`).
        let offsets = packed_offsets(lens, l);
        let rows = offsets[batch];
        let mut x = vec![0.0; rows * d];
        let (tok, pos) = (p(self.token), p(self.position));
        for s in 0..batch {
            for (q, r) in (offsets[s]..offsets[s + 1]).enumerate() {
                let t = tokens[s * l + q] as usize;
                for i in 0..d {
                    x[r * d + i] = tok[t * d + i] + pos[q * d + i];
                }
            }
        }
        let embed_mask = dropout.map_or_else(Vec::new, |drop| drop.mask(rows * d, 1));
        apply_mask(&mut x, &embed_mask);
        let shape = self.shape(c, &offsets);
        let layers = stack::forward(params, &self.layers, &shape, &mut x, keep);
        let mut pooled = vec![0.0; batch * d];
        let (mut eos, mut final_ln) = (Vec::new(), Default::default());
        match self.pool {
            TextPool::EndOfText { norm, eos_token_id } => {
                eos = Self::eos_positions(eos_token_id, tokens, lens, l);
                let mut picked = vec![0.0; batch * d];
                for (s, &t) in eos.iter().enumerate() {
                    picked[s * d..(s + 1) * d].copy_from_slice(&x[(offsets[s] + t) * d..][..d]);
                }
                let (xhat, rstd) =
                    layer_norm_forward(&picked, p(norm.weight), p(norm.bias), d, &mut pooled);
                final_ln = (Vec::new(), xhat, rstd);
            }
            TextPool::Mean => {
                for s in 0..batch {
                    let n = offsets[s + 1] - offsets[s];
                    for r in offsets[s]..offsets[s + 1] {
                        for i in 0..d {
                            pooled[s * d + i] += x[r * d + i] / n as f32;
                        }
                    }
                }
            }
        }
        let pooled_mask = dropout.map_or_else(Vec::new, |drop| drop.mask(batch * d, 2));
        apply_mask(&mut pooled, &pooled_mask);
        let emb = self.proj.forward(params, &pooled, batch, d, c.embed);
        let cache = TextCache {
            batch,
            offsets,
            tokens: if keep { tokens.to_vec() } else { Vec::new() },
            layers,
            eos,
            final_ln,
            pooled,
            embed_mask,
            pooled_mask,
        };
        (emb, cache)
    }

    /// Adds the text tower's gradients for `d_emb` to `grads`.
    ///
    /// # Panics
    /// When `cache` came from a forward pass without `keep`.
    pub(crate) fn backward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        cache: &TextCache,
        d_emb: &[f32],
        grads: &mut [Vec<f32>],
    ) {
        assert!(
            cache.layers.len() == self.layers.len(),
            "text_backward needs a forward pass with keep"
        );
        let (l, d, batch) = (
            cache.tokens.len() / cache.batch.max(1),
            c.d_model,
            cache.batch,
        );
        let offsets = &cache.offsets;
        let rows = offsets[batch];
        let mut d_pooled =
            self.proj
                .backward_to_input(params, grads, &cache.pooled, d_emb, batch, d, c.embed);
        apply_mask(&mut d_pooled, &cache.pooled_mask);
        let mut dx = vec![0.0; rows * d];
        match self.pool {
            TextPool::EndOfText { norm, .. } => {
                let mut d_picked = vec![0.0; batch * d];
                norm.layer_backward(params, grads, &d_pooled, &cache.final_ln, d, &mut d_picked);
                for (s, &t) in cache.eos.iter().enumerate() {
                    dx[(offsets[s] + t) * d..][..d].copy_from_slice(&d_picked[s * d..(s + 1) * d]);
                }
            }
            TextPool::Mean => {
                for s in 0..batch {
                    let n = offsets[s + 1] - offsets[s];
                    for r in offsets[s]..offsets[s + 1] {
                        for i in 0..d {
                            dx[r * d + i] = d_pooled[s * d + i] / n as f32;
                        }
                    }
                }
            }
        }
        let shape = self.shape(c, offsets);
        stack::backward(params, &self.layers, &cache.layers, &shape, &mut dx, grads);
        apply_mask(&mut dx, &cache.embed_mask);
        let (gt, gp) = (self.token, self.position);
        for s in 0..batch {
            for (q, r) in (offsets[s]..offsets[s + 1]).enumerate() {
                let t = cache.tokens[s * l + q] as usize;
                for i in 0..d {
                    grads[gt][t * d + i] += dx[r * d + i];
                    grads[gp][q * d + i] += dx[r * d + i];
                }
            }
        }
    }
}
