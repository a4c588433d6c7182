//! grif-small's image tower: 4 x [3x3 conv stride 2, GroupNorm(8), `ReLU`], channels
//! 16/32/64/128, global average pool, linear to the embedding.
//!
//! Convolutions are im2col + GEMM over groups of samples, parallel over a fixed number of
//! sample chunks (so gradient sums do not depend on the thread count).

use rayon::prelude::*;

use crate::config::ModelConfig;
use crate::nn::{
    GroupNormCache, col2im_ld, conv_forward, conv_out, group_norm_backward, group_norm_forward,
    im2col_ld,
};
use crate::params::{Builder, Conv, Linear, Norm, Tensor};

/// One block: a convolution and its group norm's affine.
#[derive(Debug, Clone, Copy)]
struct Block {
    conv: Conv,
    norm: Norm,
}

/// Where the tower's tensors sit.
#[derive(Debug, Clone)]
pub(crate) struct ConvTower {
    blocks: Vec<Block>,
    proj: Linear,
}

/// What the image tower's backward pass needs of one sample: each layer's output (after
/// the `ReLU`) and group-norm statistics. The im2col matrices are rebuilt in the backward pass
/// from the layer inputs instead of being kept: they are 4x the activations and, kept for a
/// whole batch, would stream about 120 MB through memory every step.
#[derive(Debug, Default)]
pub struct ImageSample {
    norms: Vec<GroupNormCache>,
    acts: Vec<Vec<f32>>,
}

/// The conv tower's forward cache (borrows the input images, which the backward pass reads).
#[derive(Debug, Default)]
pub struct ConvCache<'a> {
    images: &'a [f32],
    samples: Vec<ImageSample>,
    pooled: Vec<f32>,
    batch: usize,
}

/// Fixed number of sample chunks, so gradient sums do not depend on the thread count.
const CHUNKS: usize = 16;

/// Output columns per conv product: layers with small feature maps put this many columns
/// (up to 16 samples' worth) side by side in one product, so that the weights are packed once
/// per group; layers with large maps (32x32, 16x16) stay one sample per product, which keeps
/// the im2col matrix in the core's L2 cache.
const GROUP_COLUMNS: usize = 256;

/// Consecutive sample groups of a chunk of `n` samples for a layer of `hw` output pixels.
fn group_ranges(n: usize, hw: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let per = (GROUP_COLUMNS / hw.max(1)).clamp(1, n.max(1));
    (0..n)
        .step_by(per)
        .map(move |start| start..(start + per).min(n))
}

/// Spatial side of each layer's input, then of the last output.
fn sides(c: &ModelConfig) -> Vec<usize> {
    let mut sides = vec![c.image_size];
    for _ in 0..c.channels.len() {
        let s = conv_out(*sides.last().unwrap_or(&1));
        sides.push(s);
    }
    sides
}

/// Input channels of conv layer `l`.
fn conv_in(c: &ModelConfig, l: usize) -> usize {
    if l == 0 {
        c.in_channels
    } else {
        c.channels[l - 1]
    }
}

/// The largest im2col matrix of one sample group ([`group_ranges`]) of a chunk of `n`
/// samples, in values.
fn max_group_col(c: &ModelConfig, n: usize) -> usize {
    let sides = sides(c);
    (0..c.channels.len())
        .map(|l| {
            let hw = sides[l + 1] * sides[l + 1];
            let per = group_ranges(n, hw).map(|g| g.len()).max().unwrap_or(0);
            conv_in(c, l) * 9 * hw * per
        })
        .max()
        .unwrap_or(0)
}

impl ConvTower {
    /// A fresh tower (He init for the convs, Xavier-like for the projection).
    pub(crate) fn new(b: &mut Builder, c: &ModelConfig) -> Self {
        let mut blocks = Vec::new();
        let mut cin = c.in_channels;
        for (i, &cout) in c.channels.iter().enumerate() {
            blocks.push(Block {
                conv: b.conv(&format!("image.conv{i}"), cin, cout),
                norm: b.norm(&format!("image.norm{i}"), cout),
            });
            cin = cout;
        }
        ConvTower {
            blocks,
            proj: b.linear("image.proj", cin, c.embed),
        }
    }

    /// Forward pass of samples `range` (one chunk): per layer, the chunk's im2col matrices
    /// side by side and one matrix product for all of them, so that the weights are packed
    /// once per chunk rather than once per sample; normalization per sample.
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    fn chunk_forward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        images: &[f32],
        range: std::ops::Range<usize>,
        keep: bool,
        pooled: &mut [f32],
    ) -> Vec<ImageSample> {
        let p = |i: usize| params[i].data.as_slice();
        let sides = sides(c);
        let per = c.in_channels * c.image_size * c.image_size;
        let n = range.len();
        let mut samples: Vec<ImageSample> = (0..n).map(|_| ImageSample::default()).collect();
        let mut col = vec![0.0; max_group_col(c, n)];
        let (mut z, mut gathered) = (Vec::new(), Vec::new());
        for (l, (&cout, block)) in c.channels.iter().zip(&self.blocks).enumerate() {
            let (cin, side) = (conv_in(c, l), sides[l]);
            let hw = sides[l + 1] * sides[l + 1];
            for group in group_ranges(n, hw) {
                let ld = group.len() * hw;
                for (k, j) in group.clone().enumerate() {
                    let sample = range.start + j;
                    let input: &[f32] = if l == 0 {
                        &images[sample * per..(sample + 1) * per]
                    } else {
                        &samples[j].acts[l - 1]
                    };
                    im2col_ld(input, cin, side, side, &mut col[k * hw..], ld);
                }
                z.resize(cout * ld, 0.0);
                conv_forward(
                    &col[..cin * 9 * ld],
                    p(block.conv.w),
                    p(block.conv.b),
                    cin,
                    cout,
                    ld,
                    &mut z,
                );
                for (k, j) in group.enumerate() {
                    let cache = &mut samples[j];
                    // This sample's pre-norm output, gathered unless it is alone in the product.
                    let zs: &[f32] = if ld == hw {
                        &z[..cout * hw]
                    } else {
                        gathered.clear();
                        for co in 0..cout {
                            gathered.extend_from_slice(&z[co * ld + k * hw..][..hw]);
                        }
                        &gathered
                    };
                    let mut y = vec![0.0; cout * hw];
                    let norm = group_norm_forward(
                        zs,
                        p(block.norm.weight),
                        p(block.norm.bias),
                        cout,
                        hw,
                        c.groups,
                        &mut y,
                    );
                    for v in &mut y {
                        *v = v.max(0.0);
                    }
                    if keep {
                        cache.norms.push(norm);
                    } else if l > 0 {
                        cache.acts[l - 1] = Vec::new();
                    }
                    cache.acts.push(y);
                }
            }
        }
        let layers = c.channels.len();
        let hw = sides[layers] * sides[layers];
        let feat = c.channels[layers - 1];
        for (cache, pool) in samples.iter_mut().zip(pooled.chunks_mut(feat)) {
            let last = &cache.acts[layers - 1];
            for (ci, p) in pool.iter_mut().enumerate() {
                *p = last[ci * hw..(ci + 1) * hw].iter().sum::<f32>() / hw as f32;
            }
            if !keep {
                cache.acts.clear();
            }
        }
        samples
    }

    /// Embeds `batch` images (`batch x in_channels x size x size`, values about in [-1, 1]).
    /// With `keep`, the cache holds what [`ConvTower::backward`] needs.
    pub(crate) fn forward<'a>(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        images: &'a [f32],
        batch: usize,
        keep: bool,
    ) -> (Vec<f32>, ConvCache<'a>) {
        let feat = *c.channels.last().unwrap_or(&0);
        let mut pooled = vec![0.0; batch * feat];
        let per_chunk = batch.div_ceil(CHUNKS).max(1);
        let samples: Vec<ImageSample> = pooled
            .par_chunks_mut(per_chunk * feat)
            .enumerate()
            .map(|(chunk, pool)| {
                let start = chunk * per_chunk;
                self.chunk_forward(
                    params,
                    c,
                    images,
                    start..start + pool.len() / feat,
                    keep,
                    pool,
                )
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect();
        let emb = self.proj.forward(params, &pooled, batch, feat, c.embed);
        (
            emb,
            ConvCache {
                images: if keep { images } else { &[] },
                samples,
                pooled,
                batch,
            },
        )
    }

    /// Adds the tower's gradients for `d_emb` to `grads`.
    pub(crate) fn backward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        cache: &ConvCache,
        d_emb: &[f32],
        grads: &mut [Vec<f32>],
    ) {
        let feat = *c.channels.last().unwrap_or(&0);
        let batch = cache.batch;
        let d_pooled =
            self.proj
                .backward_to_input(params, grads, &cache.pooled, d_emb, batch, feat, c.embed);
        let layer_ids: Vec<usize> = self
            .blocks
            .iter()
            .flat_map(|b| [b.conv.w, b.conv.b, b.norm.weight, b.norm.bias])
            .collect();
        let per_chunk = batch.div_ceil(CHUNKS).max(1);
        let partials: Vec<Vec<Vec<f32>>> = (0..batch.div_ceil(per_chunk))
            .into_par_iter()
            .map(|chunk| {
                let mut local: Vec<Vec<f32>> = layer_ids
                    .iter()
                    .map(|i| vec![0.0; params[*i].data.len()])
                    .collect();
                let range = chunk * per_chunk..((chunk + 1) * per_chunk).min(batch);
                self.chunk_backward(params, c, cache, range, &d_pooled, &mut local);
                local
            })
            .collect();
        for local in partials {
            for (slot, g) in layer_ids.iter().zip(local) {
                for (a, b) in grads[*slot].iter_mut().zip(g) {
                    *a += b;
                }
            }
        }
    }

    /// Backward pass of samples `range` (one chunk), adding to `local` (conv weight, conv
    /// bias, norm weight, norm bias per layer): per layer, the chunk's output gradients side
    /// by side, one product for the weight gradient and one for the input gradient.
    #[allow(clippy::too_many_lines, reason = "one pass, in the order of the math")]
    fn chunk_backward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        cache: &ConvCache,
        range: std::ops::Range<usize>,
        d_pooled: &[f32],
        local: &mut [Vec<f32>],
    ) {
        let p = |i: usize| params[i].data.as_slice();
        let layers = c.channels.len();
        let sides = sides(c);
        let per = c.in_channels * c.image_size * c.image_size;
        let n = range.len();
        let last_hw = sides[layers] * sides[layers];
        let feat = c.channels[layers - 1];
        let mut d_acts: Vec<Vec<f32>> = range
            .clone()
            .map(|s| {
                let mut d = vec![0.0; feat * last_hw];
                for ci in 0..feat {
                    d[ci * last_hw..(ci + 1) * last_hw]
                        .fill(d_pooled[s * feat + ci] / last_hw as f32);
                }
                d
            })
            .collect();
        let mut col = vec![0.0; max_group_col(c, n)];
        let mut dz = Vec::new();
        for l in (0..layers).rev() {
            let block = self.blocks[l];
            let (cout, cin) = (c.channels[l], conv_in(c, l));
            let (side, hw) = (sides[l], sides[l + 1] * sides[l + 1]);
            let (conv_grads, norm_grads) = local[4 * l..4 * l + 4].split_at_mut(2);
            let (dgamma, dbeta) = norm_grads.split_at_mut(1);
            let mut dzs = vec![0.0; cout * hw];
            for group in group_ranges(n, hw) {
                let ld = group.len() * hw;
                dz.resize(cout * ld, 0.0);
                for (k, j) in group.clone().enumerate() {
                    let sample = range.start + j;
                    let sc = &cache.samples[sample];
                    let d_act = &mut d_acts[j];
                    for (d, a) in d_act.iter_mut().zip(&sc.acts[l]) {
                        if *a <= 0.0 {
                            *d = 0.0;
                        }
                    }
                    // Straight into the product's matrix when the sample is alone in it.
                    let alone = ld == hw;
                    let target: &mut [f32] = if alone {
                        &mut dz[..cout * hw]
                    } else {
                        &mut dzs
                    };
                    group_norm_backward(
                        d_act,
                        &sc.norms[l],
                        p(block.norm.weight),
                        cout,
                        hw,
                        c.groups,
                        target,
                        &mut dgamma[0],
                        &mut dbeta[0],
                    );
                    for (co, row) in target.chunks(hw).enumerate() {
                        conv_grads[1][co] += row.iter().sum::<f32>();
                    }
                    if !alone {
                        for (co, row) in dzs.chunks(hw).enumerate() {
                            dz[co * ld + k * hw..][..hw].copy_from_slice(row);
                        }
                    }
                    let input: &[f32] = if l == 0 {
                        &cache.images[sample * per..(sample + 1) * per]
                    } else {
                        &sc.acts[l - 1]
                    };
                    im2col_ld(input, cin, side, side, &mut col[k * hw..], ld);
                }
                let col = &mut col[..cin * 9 * ld];
                crate::gemm::gemm(
                    cout,
                    ld,
                    cin * 9,
                    &dz,
                    false,
                    col,
                    true,
                    &mut conv_grads[0],
                    1.0,
                );
                if l > 0 {
                    crate::gemm::gemm(
                        cin * 9,
                        cout,
                        ld,
                        p(block.conv.w),
                        true,
                        &dz,
                        false,
                        col,
                        0.0,
                    );
                    for (k, j) in group.enumerate() {
                        let mut dx = vec![0.0; cin * side * side];
                        col2im_ld(&col[k * hw..], cin, side, side, ld, &mut dx);
                        d_acts[j] = dx;
                    }
                }
            }
        }
    }
}
