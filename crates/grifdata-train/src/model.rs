//! grif-small: the image tower h(s0, g) and the text tower f(l) of GRIF-METHOD.md, with a
//! learnable logit scale, as named tensors with explicit forward and backward passes.
//!
//! Image tower: 4 x [3x3 conv stride 2, GroupNorm(8), ReLU], channels 16/32/64/128, global
//! average pool, linear to the embedding. Text tower: token + learned position embedding,
//! pre-norm transformer layers (multi-head attention, GELU feed-forward), mean pool over the
//! real tokens, linear to the embedding.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::gemm::{linear, linear_backward};
use crate::nn::{
    GroupNormCache, attention_backward, attention_forward, col2im_ld, conv_forward, conv_out, gelu,
    gelu_grad, group_norm_backward, group_norm_forward, im2col_ld, layer_norm_backward,
    layer_norm_forward,
};

/// Shape of the model.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Image input channels: 6 (start and goal stacked) or 3 (goal only, the No Start ablation).
    pub in_channels: usize,
    /// Image side in pixels.
    pub image_size: usize,
    /// Conv channels.
    pub channels: Vec<usize>,
    /// Groups of the group norms.
    pub groups: usize,
    /// Vocabulary size.
    pub vocab: usize,
    /// Tokens per instruction (longer ones are cut).
    pub max_len: usize,
    /// Transformer width.
    pub d_model: usize,
    /// Attention heads.
    pub heads: usize,
    /// Feed-forward width.
    pub ff: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Embedding size of both towers.
    pub embed: usize,
}

impl ModelConfig {
    /// grif-small (GRIF-METHOD.md) for a vocabulary of `vocab` tokens.
    #[must_use]
    pub fn grif_small(vocab: usize, in_channels: usize) -> Self {
        ModelConfig {
            in_channels,
            image_size: 64,
            channels: vec![16, 32, 64, 128],
            groups: 8,
            vocab,
            max_len: 16,
            d_model: 128,
            heads: 4,
            ff: 256,
            layers: 2,
            embed: 128,
        }
    }
}

/// A named tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Name (also the safetensors key).
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// Indices of the tensors of one transformer layer.
#[derive(Debug, Clone, Copy)]
struct LayerIds {
    ln1: (usize, usize),
    qkv: (usize, usize),
    out: (usize, usize),
    ln2: (usize, usize),
    ff1: (usize, usize),
    ff2: (usize, usize),
}

/// The model: its config, its tensors, and where each one sits.
#[derive(Debug, Clone)]
pub struct Model {
    /// Shape.
    pub config: ModelConfig,
    /// Parameters, in a fixed order.
    pub params: Vec<Tensor>,
    conv: Vec<(usize, usize)>,
    norm: Vec<(usize, usize)>,
    image_proj: (usize, usize),
    token: usize,
    position: usize,
    layers: Vec<LayerIds>,
    text_proj: (usize, usize),
    /// Index of the log logit scale.
    pub logit_scale: usize,
}

/// Deterministic Gaussian initializer (Box-Muller on SplitMix64).
struct Init(grifdata_plan::rng::Rng);

impl Init {
    fn normal(&mut self, std: f32) -> f32 {
        let u1 = self.0.unit().max(1e-12);
        let u2 = self.0.unit();
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32 * std
    }
}

impl Model {
    /// A freshly initialized model (He init for convs, Xavier-like for linears, N(0, 0.02)
    /// embeddings, logit scale ln(1 / 0.07)).
    #[must_use]
    pub fn new(config: ModelConfig, seed: u64) -> Self {
        let mut init = Init(grifdata_plan::rng::Rng::new(seed, 0x696e_6974));
        let mut params: Vec<Tensor> = Vec::new();
        let mut add = |name: String, shape: Vec<usize>, f: &mut dyn FnMut() -> f32| {
            let n = shape.iter().product();
            params.push(Tensor {
                name,
                shape,
                data: (0..n).map(|_| f()).collect(),
            });
            params.len() - 1
        };
        let mut conv = Vec::new();
        let mut norm = Vec::new();
        let mut cin = config.in_channels;
        for (i, &cout) in config.channels.iter().enumerate() {
            let std = (2.0 / (cin * 9) as f32).sqrt();
            let w = add(
                format!("image.conv{i}.weight"),
                vec![cout, cin, 3, 3],
                &mut || init.normal(std),
            );
            let b = add(format!("image.conv{i}.bias"), vec![cout], &mut || 0.0);
            conv.push((w, b));
            let g = add(format!("image.norm{i}.weight"), vec![cout], &mut || 1.0);
            let b = add(format!("image.norm{i}.bias"), vec![cout], &mut || 0.0);
            norm.push((g, b));
            cin = cout;
        }
        let linear = |add: &mut dyn FnMut(String, Vec<usize>, &mut dyn FnMut() -> f32) -> usize,
                      init: &mut Init,
                      name: &str,
                      i: usize,
                      o: usize| {
            let std = (1.0 / i as f32).sqrt();
            let w = add(format!("{name}.weight"), vec![i, o], &mut || {
                init.normal(std)
            });
            let b = add(format!("{name}.bias"), vec![o], &mut || 0.0);
            (w, b)
        };
        let image_proj = linear(&mut add, &mut init, "image.proj", cin, config.embed);
        let d = config.d_model;
        let token = add(
            "text.token.weight".into(),
            vec![config.vocab, d],
            &mut || init.normal(0.02),
        );
        let position = add(
            "text.position.weight".into(),
            vec![config.max_len, d],
            &mut || init.normal(0.02),
        );
        let mut layers = Vec::new();
        for l in 0..config.layers {
            let p = format!("text.layer{l}");
            let ln1 = (
                add(format!("{p}.ln1.weight"), vec![d], &mut || 1.0),
                add(format!("{p}.ln1.bias"), vec![d], &mut || 0.0),
            );
            let qkv = linear(&mut add, &mut init, &format!("{p}.attn.qkv"), d, 3 * d);
            let out = linear(&mut add, &mut init, &format!("{p}.attn.out"), d, d);
            let ln2 = (
                add(format!("{p}.ln2.weight"), vec![d], &mut || 1.0),
                add(format!("{p}.ln2.bias"), vec![d], &mut || 0.0),
            );
            let ff1 = linear(&mut add, &mut init, &format!("{p}.ff1"), d, config.ff);
            let ff2 = linear(&mut add, &mut init, &format!("{p}.ff2"), config.ff, d);
            layers.push(LayerIds {
                ln1,
                qkv,
                out,
                ln2,
                ff1,
                ff2,
            });
        }
        let text_proj = linear(&mut add, &mut init, "text.proj", d, config.embed);
        let logit_scale = add("logit_scale".into(), vec![1], &mut || (1.0f32 / 0.07).ln());
        Model {
            config,
            params,
            conv,
            norm,
            image_proj,
            token,
            position,
            layers,
            text_proj,
            logit_scale,
        }
    }

    /// Number of parameters.
    #[must_use]
    pub fn parameter_count(&self) -> usize {
        self.params.iter().map(|t| t.data.len()).sum()
    }

    /// Zeroed gradients shaped like the parameters.
    #[must_use]
    pub fn zero_grads(&self) -> Vec<Vec<f32>> {
        self.params
            .iter()
            .map(|t| vec![0.0; t.data.len()])
            .collect()
    }

    fn p(&self, i: usize) -> &[f32] {
        &self.params[i].data
    }
}

/// What the image tower's backward pass needs of one sample: each layer's output (after
/// the ReLU) and group-norm statistics. The im2col matrices are rebuilt in the backward pass
/// from the layer inputs instead of being kept: they are 4x the activations and, kept for a
/// whole batch, would stream about 120 MB through memory every step.
#[derive(Debug, Default)]
pub struct ImageSample {
    norms: Vec<GroupNormCache>,
    acts: Vec<Vec<f32>>,
}

/// Image tower forward cache (borrows the input images, which the backward pass reads).
#[derive(Debug, Default)]
pub struct ImageCache<'a> {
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

impl Model {
    /// Spatial side of each layer's input, then of the last output.
    fn sides(&self) -> Vec<usize> {
        let mut sides = vec![self.config.image_size];
        for _ in 0..self.config.channels.len() {
            let s = conv_out(*sides.last().unwrap_or(&1));
            sides.push(s);
        }
        sides
    }

    /// Input channels of conv layer `l`.
    fn conv_in(&self, l: usize) -> usize {
        if l == 0 {
            self.config.in_channels
        } else {
            self.config.channels[l - 1]
        }
    }

    /// The largest im2col matrix of one sample group ([`group_ranges`]) of a chunk of `n`
    /// samples, in values.
    fn max_group_col(&self, n: usize) -> usize {
        let sides = self.sides();
        (0..self.config.channels.len())
            .map(|l| {
                let hw = sides[l + 1] * sides[l + 1];
                let per = group_ranges(n, hw).map(|g| g.len()).max().unwrap_or(0);
                self.conv_in(l) * 9 * hw * per
            })
            .max()
            .unwrap_or(0)
    }

    /// Forward pass of samples `range` (one chunk): per layer, the chunk's im2col matrices
    /// side by side and one matrix product for all of them, so that the weights are packed
    /// once per chunk rather than once per sample; normalization per sample.
    fn image_chunk_forward(
        &self,
        images: &[f32],
        range: std::ops::Range<usize>,
        keep: bool,
        pooled: &mut [f32],
    ) -> Vec<ImageSample> {
        let c = &self.config;
        let sides = self.sides();
        let per = c.in_channels * c.image_size * c.image_size;
        let n = range.len();
        let mut samples: Vec<ImageSample> = (0..n).map(|_| ImageSample::default()).collect();
        let mut col = vec![0.0; self.max_group_col(n)];
        let (mut z, mut gathered) = (Vec::new(), Vec::new());
        for (l, &cout) in c.channels.iter().enumerate() {
            let (cin, side) = (self.conv_in(l), sides[l]);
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
                    self.p(self.conv[l].0),
                    self.p(self.conv[l].1),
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
                        self.p(self.norm[l].0),
                        self.p(self.norm[l].1),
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
    /// With `keep`, returns what [`Model::image_backward`] needs.
    pub fn image_forward<'a>(
        &self,
        images: &'a [f32],
        batch: usize,
        keep: bool,
    ) -> (Vec<f32>, ImageCache<'a>) {
        let c = &self.config;
        let feat = *c.channels.last().unwrap_or(&0);
        let mut pooled = vec![0.0; batch * feat];
        let per_chunk = batch.div_ceil(CHUNKS).max(1);
        let samples: Vec<ImageSample> = pooled
            .par_chunks_mut(per_chunk * feat)
            .enumerate()
            .map(|(chunk, pool)| {
                let start = chunk * per_chunk;
                self.image_chunk_forward(images, start..start + pool.len() / feat, keep, pool)
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect();
        let emb = linear(
            &pooled,
            self.p(self.image_proj.0),
            self.p(self.image_proj.1),
            batch,
            feat,
            c.embed,
        );
        (
            emb,
            ImageCache {
                images: if keep { images } else { &[] },
                samples,
                pooled,
                batch,
            },
        )
    }

    /// Adds the image tower's gradients for `d_emb` to `grads`.
    pub fn image_backward(&self, cache: &ImageCache, d_emb: &[f32], grads: &mut [Vec<f32>]) {
        let c = &self.config;
        let feat = *c.channels.last().unwrap_or(&0);
        let batch = cache.batch;
        let mut d_pooled = vec![0.0; batch * feat];
        {
            let (w, b) = self.image_proj;
            let (mut gw, mut gb) = (std::mem::take(&mut grads[w]), std::mem::take(&mut grads[b]));
            linear_backward(
                &cache.pooled,
                self.p(w),
                d_emb,
                batch,
                feat,
                c.embed,
                &mut gw,
                &mut gb,
                Some(&mut d_pooled),
            );
            grads[w] = gw;
            grads[b] = gb;
        }
        let layer_ids: Vec<usize> = (0..c.channels.len())
            .flat_map(|l| {
                [
                    self.conv[l].0,
                    self.conv[l].1,
                    self.norm[l].0,
                    self.norm[l].1,
                ]
            })
            .collect();
        let per_chunk = batch.div_ceil(CHUNKS).max(1);
        let partials: Vec<Vec<Vec<f32>>> = (0..batch.div_ceil(per_chunk))
            .into_par_iter()
            .map(|chunk| {
                let mut local: Vec<Vec<f32>> = layer_ids
                    .iter()
                    .map(|i| vec![0.0; self.params[*i].data.len()])
                    .collect();
                let range = chunk * per_chunk..((chunk + 1) * per_chunk).min(batch);
                self.image_chunk_backward(cache, range, &d_pooled, &mut local);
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
    fn image_chunk_backward(
        &self,
        cache: &ImageCache,
        range: std::ops::Range<usize>,
        d_pooled: &[f32],
        local: &mut [Vec<f32>],
    ) {
        let c = &self.config;
        let layers = c.channels.len();
        let sides = self.sides();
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
        let mut col = vec![0.0; self.max_group_col(n)];
        let mut dz = Vec::new();
        for l in (0..layers).rev() {
            let (cout, cin) = (c.channels[l], self.conv_in(l));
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
                        self.p(self.norm[l].0),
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
                        self.p(self.conv[l].0),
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

/// Text tower forward cache.
#[derive(Debug, Default)]
pub struct TextCache {
    batch: usize,
    tokens: Vec<u32>,
    lens: Vec<usize>,
    layers: Vec<TextLayerCache>,
    pooled: Vec<f32>,
}

#[derive(Debug, Default)]
struct TextLayerCache {
    ln1: (Vec<f32>, Vec<f32>, Vec<f32>),
    qkv: Vec<f32>,
    probs: Vec<f32>,
    attn: Vec<f32>,
    ln2: (Vec<f32>, Vec<f32>, Vec<f32>),
    u: Vec<f32>,
    g: Vec<f32>,
}

impl Model {
    /// Embeds `batch` token sequences (`batch x L` ids with `L <= max_len`, `lens[i]` real
    /// tokens each).
    ///
    /// # Panics
    /// When `L` exceeds the model's `max_len` (there is no position embedding for it).
    pub fn text_forward(
        &self,
        tokens: &[u32],
        lens: &[usize],
        batch: usize,
    ) -> (Vec<f32>, TextCache) {
        let c = &self.config;
        // Sequences may be shorter than max_len (a batch is padded to its longest row only).
        let (l, d) = (tokens.len() / batch.max(1), c.d_model);
        assert!(
            l <= c.max_len,
            "{l} tokens per row exceed max_len {}",
            c.max_len
        );
        let rows = batch * l;
        let mut x = vec![0.0; rows * d];
        let (tok, pos) = (self.p(self.token), self.p(self.position));
        for r in 0..rows {
            let t = tokens[r] as usize;
            let p = r % l;
            for i in 0..d {
                x[r * d + i] = tok[t * d + i] + pos[p * d + i];
            }
        }
        let mut cache = TextCache {
            batch,
            tokens: tokens.to_vec(),
            lens: lens.to_vec(),
            ..TextCache::default()
        };
        for ids in &self.layers {
            let mut h = vec![0.0; rows * d];
            let (xhat1, rstd1) =
                layer_norm_forward(&x, self.p(ids.ln1.0), self.p(ids.ln1.1), d, &mut h);
            let qkv = linear(&h, self.p(ids.qkv.0), self.p(ids.qkv.1), rows, d, 3 * d);
            let mut attn = vec![0.0; rows * d];
            let mut probs = vec![0.0; batch * c.heads * l * l];
            attn.par_chunks_mut(l * d)
                .zip(probs.par_chunks_mut(c.heads * l * l))
                .enumerate()
                .for_each(|(s, (out, p))| {
                    attention_forward(
                        &qkv[s * l * 3 * d..(s + 1) * l * 3 * d],
                        l,
                        d,
                        c.heads,
                        lens[s].clamp(1, l),
                        out,
                        p,
                    );
                });
            let o = linear(&attn, self.p(ids.out.0), self.p(ids.out.1), rows, d, d);
            for (a, b) in x.iter_mut().zip(&o) {
                *a += b;
            }
            let mut h2 = vec![0.0; rows * d];
            let (xhat2, rstd2) =
                layer_norm_forward(&x, self.p(ids.ln2.0), self.p(ids.ln2.1), d, &mut h2);
            let u = linear(&h2, self.p(ids.ff1.0), self.p(ids.ff1.1), rows, d, c.ff);
            let g: Vec<f32> = u.iter().map(|v| gelu(*v)).collect();
            let f = linear(&g, self.p(ids.ff2.0), self.p(ids.ff2.1), rows, c.ff, d);
            for (a, b) in x.iter_mut().zip(&f) {
                *a += b;
            }
            cache.layers.push(TextLayerCache {
                ln1: (h, xhat1, rstd1),
                qkv,
                probs,
                attn,
                ln2: (h2, xhat2, rstd2),
                u,
                g,
            });
        }
        let mut pooled = vec![0.0; batch * d];
        for s in 0..batch {
            let n = lens[s].clamp(1, l);
            for t in 0..n {
                for i in 0..d {
                    pooled[s * d + i] += x[(s * l + t) * d + i] / n as f32;
                }
            }
        }
        let emb = linear(
            &pooled,
            self.p(self.text_proj.0),
            self.p(self.text_proj.1),
            batch,
            d,
            c.embed,
        );
        cache.pooled = pooled;
        (emb, cache)
    }

    fn linear_grads(
        &self,
        grads: &mut [Vec<f32>],
        ids: (usize, usize),
        x: &[f32],
        dy: &[f32],
        rows: usize,
        k: usize,
        n: usize,
        dx: Option<&mut [f32]>,
    ) {
        let (mut gw, mut gb) = (
            std::mem::take(&mut grads[ids.0]),
            std::mem::take(&mut grads[ids.1]),
        );
        linear_backward(x, self.p(ids.0), dy, rows, k, n, &mut gw, &mut gb, dx);
        grads[ids.0] = gw;
        grads[ids.1] = gb;
    }

    fn norm_grads(
        &self,
        grads: &mut [Vec<f32>],
        ids: (usize, usize),
        dy: &[f32],
        cache: &(Vec<f32>, Vec<f32>, Vec<f32>),
        d: usize,
        dx: &mut [f32],
    ) {
        let (mut gg, mut gb) = (
            std::mem::take(&mut grads[ids.0]),
            std::mem::take(&mut grads[ids.1]),
        );
        layer_norm_backward(
            dy,
            &cache.1,
            &cache.2,
            self.p(ids.0),
            d,
            dx,
            &mut gg,
            &mut gb,
        );
        grads[ids.0] = gg;
        grads[ids.1] = gb;
    }

    /// Adds the text tower's gradients for `d_emb` to `grads`.
    pub fn text_backward(&self, cache: &TextCache, d_emb: &[f32], grads: &mut [Vec<f32>]) {
        let c = &self.config;
        let (l, d, batch) = (
            cache.tokens.len() / cache.batch.max(1),
            c.d_model,
            cache.batch,
        );
        let rows = batch * l;
        let mut d_pooled = vec![0.0; batch * d];
        self.linear_grads(
            grads,
            self.text_proj,
            &cache.pooled,
            d_emb,
            batch,
            d,
            c.embed,
            Some(&mut d_pooled),
        );
        let mut dx = vec![0.0; rows * d];
        for s in 0..batch {
            let n = cache.lens[s].clamp(1, l);
            for t in 0..n {
                for i in 0..d {
                    dx[(s * l + t) * d + i] = d_pooled[s * d + i] / n as f32;
                }
            }
        }
        for (ids, lc) in self.layers.iter().zip(&cache.layers).rev() {
            // x = x + ff2(gelu(ff1(ln2(x))))
            let mut dg = vec![0.0; rows * c.ff];
            self.linear_grads(grads, ids.ff2, &lc.g, &dx, rows, c.ff, d, Some(&mut dg));
            for (g, u) in dg.iter_mut().zip(&lc.u) {
                *g *= gelu_grad(*u);
            }
            let mut dh2 = vec![0.0; rows * d];
            self.linear_grads(
                grads,
                ids.ff1,
                &lc.ln2.0,
                &dg,
                rows,
                d,
                c.ff,
                Some(&mut dh2),
            );
            self.norm_grads(grads, ids.ln2, &dh2, &lc.ln2, d, &mut dx);
            // x = x + out(attn(qkv(ln1(x))))
            let mut dattn = vec![0.0; rows * d];
            self.linear_grads(grads, ids.out, &lc.attn, &dx, rows, d, d, Some(&mut dattn));
            let mut dqkv = vec![0.0; rows * 3 * d];
            dqkv.par_chunks_mut(l * 3 * d)
                .enumerate()
                .for_each(|(s, dq)| {
                    attention_backward(
                        &lc.qkv[s * l * 3 * d..(s + 1) * l * 3 * d],
                        &lc.probs[s * c.heads * l * l..(s + 1) * c.heads * l * l],
                        &dattn[s * l * d..(s + 1) * l * d],
                        l,
                        d,
                        c.heads,
                        cache.lens[s].clamp(1, l),
                        dq,
                    );
                });
            let mut dh = vec![0.0; rows * d];
            self.linear_grads(
                grads,
                ids.qkv,
                &lc.ln1.0,
                &dqkv,
                rows,
                d,
                3 * d,
                Some(&mut dh),
            );
            self.norm_grads(grads, ids.ln1, &dh, &lc.ln1, d, &mut dx);
        }
        let (gt, gp) = (self.token, self.position);
        for r in 0..rows {
            let t = cache.tokens[r] as usize;
            let p = r % l;
            for i in 0..d {
                grads[gt][t * d + i] += dx[r * d + i];
                grads[gp][p * d + i] += dx[r * d + i];
            }
        }
    }
}
