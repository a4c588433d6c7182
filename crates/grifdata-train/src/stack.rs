//! The pre-norm transformer stack that the text tower and CLIP's vision transformer share:
//! per layer, multi-head attention then a feed-forward block, each added to the residual
//! stream, over packed sequences (no padding rows).

use rayon::prelude::*;

use crate::nn::{Activation, attention_backward, attention_forward, layer_norm_forward};
use crate::params::{Builder, Linear, Norm, Tensor};

/// Where one transformer layer's tensors sit.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layer {
    pub(crate) ln1: Norm,
    pub(crate) qkv: Linear,
    pub(crate) out: Linear,
    pub(crate) ln2: Norm,
    pub(crate) ff1: Linear,
    pub(crate) ff2: Linear,
}

impl Layer {
    /// A fresh layer of width `d` and feed-forward width `ff`, its tensors named `{p}.*`.
    pub(crate) fn new(b: &mut Builder, p: &str, d: usize, ff: usize) -> Self {
        Layer {
            ln1: b.norm(&format!("{p}.ln1"), d),
            qkv: b.linear(&format!("{p}.attn.qkv"), d, 3 * d),
            out: b.linear(&format!("{p}.attn.out"), d, d),
            ln2: b.norm(&format!("{p}.ln2"), d),
            ff1: b.linear(&format!("{p}.ff1"), d, ff),
            ff2: b.linear(&format!("{p}.ff2"), ff, d),
        }
    }
}

/// What one transformer layer's backward pass needs.
#[derive(Debug, Default)]
pub(crate) struct LayerCache {
    ln1: (Vec<f32>, Vec<f32>, Vec<f32>),
    qkv: Vec<f32>,
    probs: Vec<f32>,
    attn: Vec<f32>,
    ln2: (Vec<f32>, Vec<f32>, Vec<f32>),
    u: Vec<f32>,
    g: Vec<f32>,
}

/// The shape of a transformer stack over packed sequences of width `d`: sequence `i` is rows
/// `offsets[i]..offsets[i + 1]`. The text tower packs only the real tokens, so padding costs
/// no row in any product (it is masked out of everything that is kept).
#[derive(Debug, Clone, Copy)]
pub(crate) struct StackShape<'a> {
    pub(crate) offsets: &'a [usize],
    pub(crate) d: usize,
    pub(crate) heads: usize,
    pub(crate) ff: usize,
    pub(crate) act: Activation,
    pub(crate) causal: bool,
}

impl StackShape<'_> {
    fn rows(&self) -> usize {
        self.offsets.last().copied().unwrap_or(0)
    }

    /// Offsets of each sequence's attention weights (`heads x len x len`).
    fn prob_offsets(&self) -> Vec<usize> {
        let mut out = vec![0];
        for w in self.offsets.windows(2) {
            let n = w[1] - w[0];
            out.push(out[out.len() - 1] + self.heads * n * n);
        }
        out
    }
}

/// `data` cut at `offsets` scaled by `width` values per row: one mutable slice per sequence.
fn split_rows<'a, T>(mut data: &'a mut [T], offsets: &[usize], width: usize) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(offsets.len().saturating_sub(1));
    for w in offsets.windows(2) {
        let (head, tail) = data.split_at_mut((w[1] - w[0]) * width);
        out.push(head);
        data = tail;
    }
    out
}

/// Pre-norm transformer layers over `x` (`rows x d`, updated in place): attention then
/// feed-forward, each added to the residual stream. With `keep`, returns each layer's cache
/// for [`backward`].
#[allow(
    clippy::many_single_char_names,
    reason = "the names follow the math (n, d, k, w, x, dx)"
)]
pub(crate) fn forward(
    params: &[Tensor],
    layers: &[Layer],
    s: &StackShape,
    x: &mut [f32],
    keep: bool,
) -> Vec<LayerCache> {
    let p = |i: usize| params[i].data.as_slice();
    let (d, rows) = (s.d, s.rows());
    let poff = s.prob_offsets();
    let mut caches = Vec::new();
    for ids in layers {
        let mut h = vec![0.0; rows * d];
        let (xhat1, rstd1) = layer_norm_forward(x, p(ids.ln1.weight), p(ids.ln1.bias), d, &mut h);
        let qkv = ids.qkv.forward(params, &h, rows, d, 3 * d);
        let mut attn = vec![0.0; rows * d];
        let mut probs = vec![0.0; poff[poff.len() - 1]];
        split_rows(&mut attn, s.offsets, d)
            .into_par_iter()
            .zip(split_rows(&mut probs, &poff, 1))
            .enumerate()
            .for_each(|(i, (out, pr))| {
                let (a, n) = (s.offsets[i], s.offsets[i + 1] - s.offsets[i]);
                attention_forward(
                    &qkv[a * 3 * d..(a + n) * 3 * d],
                    n,
                    d,
                    s.heads,
                    n,
                    s.causal,
                    out,
                    pr,
                );
            });
        let o = ids.out.forward(params, &attn, rows, d, d);
        for (a, b) in x.iter_mut().zip(&o) {
            *a += b;
        }
        let mut h2 = vec![0.0; rows * d];
        let (xhat2, rstd2) = layer_norm_forward(x, p(ids.ln2.weight), p(ids.ln2.bias), d, &mut h2);
        let u = ids.ff1.forward(params, &h2, rows, d, s.ff);
        let g = s.act.apply_all(&u);
        let f = ids.ff2.forward(params, &g, rows, s.ff, d);
        for (a, b) in x.iter_mut().zip(&f) {
            *a += b;
        }
        if keep {
            caches.push(LayerCache {
                ln1: (h, xhat1, rstd1),
                qkv,
                probs,
                attn,
                ln2: (h2, xhat2, rstd2),
                u,
                g,
            });
        }
    }
    caches
}

/// Backward of [`forward`]: `dx` holds the gradient of the stack's output and becomes that
/// of its input; parameter gradients are added to `grads`.
pub(crate) fn backward(
    params: &[Tensor],
    layers: &[Layer],
    caches: &[LayerCache],
    s: &StackShape,
    dx: &mut [f32],
    grads: &mut [Vec<f32>],
) {
    let (d, rows) = (s.d, s.rows());
    let poff = s.prob_offsets();
    for (ids, lc) in layers.iter().zip(caches).rev() {
        // x = x + ff2(act(ff1(ln2(x))))
        let mut dg = vec![0.0; rows * s.ff];
        ids.ff2
            .backward(params, grads, &lc.g, dx, rows, s.ff, d, Some(&mut dg));
        s.act.scale_by_grad(&mut dg, &lc.u);
        let mut dh2 = vec![0.0; rows * d];
        ids.ff1
            .backward(params, grads, &lc.ln2.0, &dg, rows, d, s.ff, Some(&mut dh2));
        ids.ln2.layer_backward(params, grads, &dh2, &lc.ln2, d, dx);
        // x = x + out(attn(qkv(ln1(x))))
        let mut dattn = vec![0.0; rows * d];
        ids.out
            .backward(params, grads, &lc.attn, dx, rows, d, d, Some(&mut dattn));
        let mut dqkv = vec![0.0; rows * 3 * d];
        split_rows(&mut dqkv, s.offsets, 3 * d)
            .into_par_iter()
            .enumerate()
            .for_each(|(i, dq)| {
                let (a, n) = (s.offsets[i], s.offsets[i + 1] - s.offsets[i]);
                attention_backward(
                    &lc.qkv[a * 3 * d..(a + n) * 3 * d],
                    &lc.probs[poff[i]..poff[i + 1]],
                    &dattn[a * d..(a + n) * d],
                    n,
                    d,
                    s.heads,
                    n,
                    dq,
                );
            });
        let mut dh = vec![0.0; rows * d];
        ids.qkv.backward(
            params,
            grads,
            &lc.ln1.0,
            &dqkv,
            rows,
            d,
            3 * d,
            Some(&mut dh),
        );
        ids.ln1.layer_backward(params, grads, &dh, &lc.ln1, d, dx);
    }
}
