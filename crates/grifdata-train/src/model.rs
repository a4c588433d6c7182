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
    Activation, GroupNormCache, attention_backward, attention_forward, col2im_ld, conv_forward,
    conv_out, group_norm_backward, group_norm_forward, im2col_ld, layer_norm_backward,
    layer_norm_forward,
};

/// Shape of the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Image input channels: 6 (start and goal stacked) or 3 (goal only, the No Start ablation).
    pub in_channels: usize,
    /// Image side in pixels.
    pub image_size: usize,
    /// Conv channels (grif-small; empty for CLIP).
    pub channels: Vec<usize>,
    /// Groups of the group norms.
    pub groups: usize,
    /// Vocabulary size.
    pub vocab: usize,
    /// Tokens per instruction (longer ones are cut).
    pub max_len: usize,
    /// Text transformer width.
    pub d_model: usize,
    /// Text attention heads.
    pub heads: usize,
    /// Text feed-forward width.
    pub ff: usize,
    /// Text transformer layers.
    pub layers: usize,
    /// Embedding size of both towers.
    pub embed: usize,
    /// CLIP towers (`--clip`): a ViT image tower and CLIP's text tower instead of grif-small's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<ClipShape>,
}

/// What a CLIP model adds to [`ModelConfig`]: the vision transformer's shape and the text
/// tower's differences (causal attention, end-of-text pooling, final layer norm, projections
/// without bias).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipShape {
    /// Vision transformer width.
    pub vision_width: usize,
    /// Vision transformer layers.
    pub vision_layers: usize,
    /// Vision attention heads.
    pub vision_heads: usize,
    /// Vision feed-forward width.
    pub vision_ff: usize,
    /// Patch side in pixels.
    pub patch: usize,
    /// Feed-forward nonlinearity of the vision tower.
    pub vision_act: Activation,
    /// Feed-forward nonlinearity of the text tower.
    pub text_act: Activation,
    /// The end-of-text token id whose position is pooled; Hugging Face's legacy value 2 means
    /// "the position of the largest id" (what old CLIP configs say).
    pub eos_token_id: u32,
    /// Per-channel pixel mean (of values in [0, 1]).
    pub pixel_mean: [f32; 3],
    /// Per-channel pixel standard deviation.
    pub pixel_std: [f32; 3],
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
            clip: None,
        }
    }

    /// Per-channel `(mean, std)` of pixel values in [0, 1] that the image tower expects, or
    /// `None` for grif-small's fixed map of [0, 255] to [-1, 1].
    #[must_use]
    pub fn pixel_norm(&self) -> Option<([f32; 3], [f32; 3])> {
        self.clip.as_ref().map(|c| (c.pixel_mean, c.pixel_std))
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

/// Number of values in `params`.
pub(crate) fn parameter_count(params: &[Tensor]) -> usize {
    params.iter().map(|t| t.data.len()).sum()
}

/// Zeroed gradients shaped like `params`.
pub(crate) fn zero_grads(params: &[Tensor]) -> Vec<Vec<f32>> {
    params.iter().map(|t| vec![0.0; t.data.len()]).collect()
}

/// Indices of the tensors of one transformer layer.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LayerIds {
    pub(crate) ln1: (usize, usize),
    pub(crate) qkv: (usize, usize),
    pub(crate) out: (usize, usize),
    pub(crate) ln2: (usize, usize),
    pub(crate) ff1: (usize, usize),
    pub(crate) ff2: (usize, usize),
}

/// The bias index of a linear map that has none (CLIP's projections).
pub(crate) const NO_BIAS: usize = usize::MAX;

/// Indices of a CLIP vision transformer's tensors.
#[derive(Debug, Clone)]
pub(crate) struct VitIds {
    /// Patch embedding, `in_channels * patch * patch x width` (no bias).
    pub(crate) patch: usize,
    /// Class token, `width`.
    pub(crate) class: usize,
    /// Position embedding, `(patches + 1) x width`.
    pub(crate) position: usize,
    pub(crate) pre_ln: (usize, usize),
    pub(crate) layers: Vec<LayerIds>,
    pub(crate) post_ln: (usize, usize),
    /// Projection, `width x embed` (no bias).
    pub(crate) proj: usize,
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
    pub(crate) token: usize,
    pub(crate) position: usize,
    pub(crate) layers: Vec<LayerIds>,
    /// CLIP's final text layer norm (applied to the pooled position).
    pub(crate) final_ln: Option<(usize, usize)>,
    pub(crate) text_proj: (usize, usize),
    /// CLIP's vision transformer.
    pub(crate) vit: Option<VitIds>,
    /// Zeros standing in for the biases of linear maps without one.
    zeros: Vec<f32>,
    /// Index of the log logit scale.
    pub logit_scale: usize,
}

/// Deterministic Gaussian initializer (Box-Muller on SplitMix64).
pub(crate) struct Init(pub(crate) grifdata_format::rng::Rng);

impl Init {
    fn normal(&mut self, std: f32) -> f32 {
        let u1 = self.0.unit().max(1e-12);
        let u2 = self.0.unit();
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32 * std
    }
}

/// Parameters in the order they are added, each initialized as it is added.
pub(crate) struct Builder {
    pub(crate) params: Vec<Tensor>,
    pub(crate) init: Init,
}

impl Builder {
    fn add(
        &mut self,
        name: String,
        shape: Vec<usize>,
        f: &mut dyn FnMut(&mut Init) -> f32,
    ) -> usize {
        let n = shape.iter().product();
        let init = &mut self.init;
        self.params.push(Tensor {
            name,
            shape,
            data: (0..n).map(|_| f(init)).collect(),
        });
        self.params.len() - 1
    }

    pub(crate) fn normal(&mut self, name: String, shape: Vec<usize>, std: f32) -> usize {
        self.add(name, shape, &mut |i| i.normal(std))
    }

    pub(crate) fn constant(&mut self, name: String, shape: Vec<usize>, v: f32) -> usize {
        self.add(name, shape, &mut |_| v)
    }

    /// A linear map `i -> o` stored `i x o`, Xavier-like, bias zero.
    pub(crate) fn linear(&mut self, name: &str, i: usize, o: usize) -> (usize, usize) {
        let w = self.normal(
            format!("{name}.weight"),
            vec![i, o],
            (1.0 / i as f32).sqrt(),
        );
        (w, self.constant(format!("{name}.bias"), vec![o], 0.0))
    }

    pub(crate) fn layer_norm(&mut self, name: &str, d: usize) -> (usize, usize) {
        (
            self.constant(format!("{name}.weight"), vec![d], 1.0),
            self.constant(format!("{name}.bias"), vec![d], 0.0),
        )
    }

    /// One pre-norm transformer layer.
    fn transformer_layer(&mut self, p: &str, d: usize, ff: usize) -> LayerIds {
        LayerIds {
            ln1: self.layer_norm(&format!("{p}.ln1"), d),
            qkv: self.linear(&format!("{p}.attn.qkv"), d, 3 * d),
            out: self.linear(&format!("{p}.attn.out"), d, d),
            ln2: self.layer_norm(&format!("{p}.ln2"), d),
            ff1: self.linear(&format!("{p}.ff1"), d, ff),
            ff2: self.linear(&format!("{p}.ff2"), ff, d),
        }
    }
}

impl Model {
    /// A freshly initialized model (He init for convs, Xavier-like for linears, N(0, 0.02)
    /// embeddings, logit scale ln(1 / 0.07)). A config with [`ClipShape`] gives CLIP's layout
    /// with random weights ([`Model::from_clip`] loads real ones).
    #[must_use]
    pub fn new(config: ModelConfig, seed: u64) -> Self {
        let mut b = Builder {
            params: Vec::new(),
            init: Init(grifdata_format::rng::Rng::new(seed, 0x696e_6974)),
        };
        let (mut conv, mut norm, mut vit) = (Vec::new(), Vec::new(), None);
        let image_proj;
        let d = config.d_model;
        if let Some(clip) = &config.clip {
            let w = clip.vision_width;
            let patches = (config.image_size / clip.patch).pow(2);
            let p = "vision";
            vit = Some(VitIds {
                patch: b.normal(
                    format!("{p}.patch.weight"),
                    vec![config.in_channels * clip.patch * clip.patch, w],
                    0.02,
                ),
                class: b.normal(format!("{p}.class"), vec![w], 0.02),
                position: b.normal(format!("{p}.position.weight"), vec![patches + 1, w], 0.02),
                pre_ln: b.layer_norm(&format!("{p}.pre_ln"), w),
                layers: (0..clip.vision_layers)
                    .map(|l| b.transformer_layer(&format!("{p}.layer{l}"), w, clip.vision_ff))
                    .collect(),
                post_ln: b.layer_norm(&format!("{p}.post_ln"), w),
                proj: b.normal(format!("{p}.proj.weight"), vec![w, config.embed], 0.02),
            });
            image_proj = (NO_BIAS, NO_BIAS);
        } else {
            let mut cin = config.in_channels;
            for (i, &cout) in config.channels.iter().enumerate() {
                let std = (2.0 / (cin * 9) as f32).sqrt();
                let w = b.normal(format!("image.conv{i}.weight"), vec![cout, cin, 3, 3], std);
                conv.push((
                    w,
                    b.constant(format!("image.conv{i}.bias"), vec![cout], 0.0),
                ));
                norm.push(b.layer_norm(&format!("image.norm{i}"), cout));
                cin = cout;
            }
            image_proj = b.linear("image.proj", cin, config.embed);
        }
        let token = b.normal("text.token.weight".into(), vec![config.vocab, d], 0.02);
        let position = b.normal("text.position.weight".into(), vec![config.max_len, d], 0.02);
        let layers = (0..config.layers)
            .map(|l| b.transformer_layer(&format!("text.layer{l}"), d, config.ff))
            .collect();
        let (final_ln, text_proj) = if config.clip.is_some() {
            let ln = b.layer_norm("text.final_ln", d);
            let w = b.normal("text.proj.weight".into(), vec![d, config.embed], 0.02);
            (Some(ln), (w, NO_BIAS))
        } else {
            (None, b.linear("text.proj", d, config.embed))
        };
        let logit_scale = b.constant("logit_scale".into(), vec![1], (1.0f32 / 0.07).ln());
        Model {
            zeros: vec![
                0.0;
                config
                    .embed
                    .max(config.clip.as_ref().map_or(0, |c| c.vision_width))
            ],
            config,
            params: b.params,
            conv,
            norm,
            image_proj,
            token,
            position,
            layers,
            final_ln,
            text_proj,
            vit,
            logit_scale,
        }
    }

    /// Number of parameters.
    #[must_use]
    pub fn parameter_count(&self) -> usize {
        parameter_count(&self.params)
    }

    /// Zeroed gradients shaped like the parameters.
    #[must_use]
    pub fn zero_grads(&self) -> Vec<Vec<f32>> {
        zero_grads(&self.params)
    }

    pub(crate) fn p(&self, i: usize) -> &[f32] {
        &self.params[i].data
    }

    /// The bias at `i`, or zeros of length `n` when there is none.
    pub(crate) fn bias(&self, i: usize, n: usize) -> &[f32] {
        if i == NO_BIAS {
            &self.zeros[..n]
        } else {
            self.p(i)
        }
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
    /// CLIP's vision transformer cache (the conv fields are then empty).
    vit: Option<crate::clip::VitCache>,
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
        if self.vit.is_some() {
            let (emb, cache) = self.vit_forward(images, batch, keep);
            let cache = ImageCache {
                vit: Some(cache),
                ..ImageCache::default()
            };
            return (emb, cache);
        }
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
                vit: None,
                images: if keep { images } else { &[] },
                samples,
                pooled,
                batch,
            },
        )
    }

    /// Adds the image tower's gradients for `d_emb` to `grads`.
    pub fn image_backward(&self, cache: &ImageCache, d_emb: &[f32], grads: &mut [Vec<f32>]) {
        if let Some(v) = &cache.vit {
            self.vit_backward(v, d_emb, grads);
            return;
        }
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

/// Inverted dropout in the text tower ([`Model::text_forward_with`]): each component of the
/// token embeddings (token plus position) and of the pooled sentence vector is zeroed with
/// probability `p` and the others scaled by `1 / (1 - p)`, so the expected input of the next
/// layer is unchanged and evaluation runs without it. The masks are drawn from `seed`, so a
/// step is as repeatable as its seed.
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

/// Row offsets of `batch` sequences of `lens[i]` (at least 1, at most `l`) tokens each.
fn packed_offsets(lens: &[usize], l: usize) -> Vec<usize> {
    let mut out = vec![0];
    for n in lens {
        out.push(out[out.len() - 1] + n.clamp(&1, &l.max(1)));
    }
    out
}

impl Model {
    /// Pre-norm transformer layers over `x` (`batch * l x d`, updated in place): attention
    /// then feed-forward, each added to the residual stream. With `keep`, returns each layer's
    /// cache for [`Model::stack_backward`].
    pub(crate) fn stack_forward(
        &self,
        layers: &[LayerIds],
        s: &StackShape,
        x: &mut [f32],
        keep: bool,
    ) -> Vec<LayerCache> {
        let (d, rows) = (s.d, s.rows());
        let poff = s.prob_offsets();
        let mut caches = Vec::new();
        for ids in layers {
            let mut h = vec![0.0; rows * d];
            let (xhat1, rstd1) =
                layer_norm_forward(x, self.p(ids.ln1.0), self.p(ids.ln1.1), d, &mut h);
            let qkv = linear(&h, self.p(ids.qkv.0), self.p(ids.qkv.1), rows, d, 3 * d);
            let mut attn = vec![0.0; rows * d];
            let mut probs = vec![0.0; poff[poff.len() - 1]];
            split_rows(&mut attn, s.offsets, d)
                .into_par_iter()
                .zip(split_rows(&mut probs, &poff, 1))
                .enumerate()
                .for_each(|(i, (out, p))| {
                    let (a, n) = (s.offsets[i], s.offsets[i + 1] - s.offsets[i]);
                    attention_forward(
                        &qkv[a * 3 * d..(a + n) * 3 * d],
                        n,
                        d,
                        s.heads,
                        n,
                        s.causal,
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
                layer_norm_forward(x, self.p(ids.ln2.0), self.p(ids.ln2.1), d, &mut h2);
            let u = linear(&h2, self.p(ids.ff1.0), self.p(ids.ff1.1), rows, d, s.ff);
            let g = s.act.apply_all(&u);
            let f = linear(&g, self.p(ids.ff2.0), self.p(ids.ff2.1), rows, s.ff, d);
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

    /// Backward of [`Model::stack_forward`]: `dx` holds the gradient of the stack's output and
    /// becomes that of its input; parameter gradients are added to `grads`.
    pub(crate) fn stack_backward(
        &self,
        layers: &[LayerIds],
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
            self.linear_grads(grads, ids.ff2, &lc.g, dx, rows, s.ff, d, Some(&mut dg));
            s.act.scale_by_grad(&mut dg, &lc.u);
            let mut dh2 = vec![0.0; rows * d];
            self.linear_grads(
                grads,
                ids.ff1,
                &lc.ln2.0,
                &dg,
                rows,
                d,
                s.ff,
                Some(&mut dh2),
            );
            self.norm_grads(grads, ids.ln2, &dh2, &lc.ln2, d, dx);
            // x = x + out(attn(qkv(ln1(x))))
            let mut dattn = vec![0.0; rows * d];
            self.linear_grads(grads, ids.out, &lc.attn, dx, rows, d, d, Some(&mut dattn));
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
            self.norm_grads(grads, ids.ln1, &dh, &lc.ln1, d, dx);
        }
    }

    fn text_shape<'a>(&self, offsets: &'a [usize]) -> StackShape<'a> {
        let c = &self.config;
        StackShape {
            offsets,
            d: c.d_model,
            heads: c.heads,
            ff: c.ff,
            act: c.clip.as_ref().map_or(Activation::GeluTanh, |k| k.text_act),
            causal: c.clip.is_some(),
        }
    }

    /// CLIP's pooled position of each row: the first end-of-text token, or with the legacy
    /// id 2 the largest id (Hugging Face's rule); the last real token when there is none.
    fn eos_positions(&self, tokens: &[u32], lens: &[usize], l: usize) -> Vec<usize> {
        let eos = self.config.clip.as_ref().map_or(0, |c| c.eos_token_id);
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
    /// tokens each), keeping what [`Model::text_backward`] needs.
    ///
    /// # Panics
    /// When `L` exceeds the model's `max_len` (there is no position embedding for it).
    pub fn text_forward(
        &self,
        tokens: &[u32],
        lens: &[usize],
        batch: usize,
    ) -> (Vec<f32>, TextCache) {
        self.text_forward_keep(tokens, lens, batch, true)
    }

    /// [`Model::text_forward`], keeping the backward pass's cache only with `keep`.
    ///
    /// # Panics
    /// When `L` exceeds the model's `max_len`.
    pub fn text_forward_keep(
        &self,
        tokens: &[u32],
        lens: &[usize],
        batch: usize,
        keep: bool,
    ) -> (Vec<f32>, TextCache) {
        self.text_forward_with(tokens, lens, batch, keep, None)
    }

    /// [`Model::text_forward_keep`] with [`Dropout`] (training only; `None` is the plain
    /// forward pass).
    ///
    /// # Panics
    /// When `L` exceeds the model's `max_len`.
    pub fn text_forward_with(
        &self,
        tokens: &[u32],
        lens: &[usize],
        batch: usize,
        keep: bool,
        dropout: Option<Dropout>,
    ) -> (Vec<f32>, TextCache) {
        let c = &self.config;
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
        let (tok, pos) = (self.p(self.token), self.p(self.position));
        for s in 0..batch {
            for (p, r) in (offsets[s]..offsets[s + 1]).enumerate() {
                let t = tokens[s * l + p] as usize;
                for i in 0..d {
                    x[r * d + i] = tok[t * d + i] + pos[p * d + i];
                }
            }
        }
        let embed_mask = dropout.map_or_else(Vec::new, |drop| drop.mask(rows * d, 1));
        apply_mask(&mut x, &embed_mask);
        let shape = self.text_shape(&offsets);
        let layers = self.stack_forward(&self.layers, &shape, &mut x, keep);
        let mut pooled = vec![0.0; batch * d];
        let (mut eos, mut final_ln) = (Vec::new(), Default::default());
        if let Some(ln) = self.final_ln {
            eos = self.eos_positions(tokens, lens, l);
            let mut picked = vec![0.0; batch * d];
            for (s, &t) in eos.iter().enumerate() {
                picked[s * d..(s + 1) * d].copy_from_slice(&x[(offsets[s] + t) * d..][..d]);
            }
            let (xhat, rstd) =
                layer_norm_forward(&picked, self.p(ln.0), self.p(ln.1), d, &mut pooled);
            final_ln = (Vec::new(), xhat, rstd);
        } else {
            for s in 0..batch {
                let n = offsets[s + 1] - offsets[s];
                for r in offsets[s]..offsets[s + 1] {
                    for i in 0..d {
                        pooled[s * d + i] += x[r * d + i] / n as f32;
                    }
                }
            }
        }
        let pooled_mask = dropout.map_or_else(Vec::new, |drop| drop.mask(batch * d, 2));
        apply_mask(&mut pooled, &pooled_mask);
        let emb = linear(
            &pooled,
            self.p(self.text_proj.0),
            self.bias(self.text_proj.1, c.embed),
            batch,
            d,
            c.embed,
        );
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

    pub(crate) fn linear_grads(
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
        let mut gw = std::mem::take(&mut grads[ids.0]);
        let mut gb = if ids.1 == NO_BIAS {
            vec![0.0; n]
        } else {
            std::mem::take(&mut grads[ids.1])
        };
        linear_backward(x, self.p(ids.0), dy, rows, k, n, &mut gw, &mut gb, dx);
        grads[ids.0] = gw;
        if ids.1 != NO_BIAS {
            grads[ids.1] = gb;
        }
    }

    pub(crate) fn norm_grads(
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
    ///
    /// # Panics
    /// When `cache` came from a forward pass without `keep`.
    pub fn text_backward(&self, cache: &TextCache, d_emb: &[f32], grads: &mut [Vec<f32>]) {
        let c = &self.config;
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
        apply_mask(&mut d_pooled, &cache.pooled_mask);
        let mut dx = vec![0.0; rows * d];
        if let Some(ln) = self.final_ln {
            let mut d_picked = vec![0.0; batch * d];
            self.norm_grads(grads, ln, &d_pooled, &cache.final_ln, d, &mut d_picked);
            for (s, &t) in cache.eos.iter().enumerate() {
                dx[(offsets[s] + t) * d..][..d].copy_from_slice(&d_picked[s * d..(s + 1) * d]);
            }
        } else {
            for s in 0..batch {
                let n = offsets[s + 1] - offsets[s];
                for r in offsets[s]..offsets[s + 1] {
                    for i in 0..d {
                        dx[r * d + i] = d_pooled[s * d + i] / n as f32;
                    }
                }
            }
        }
        let shape = self.text_shape(offsets);
        self.stack_backward(&self.layers, &cache.layers, &shape, &mut dx, grads);
        apply_mask(&mut dx, &cache.embed_mask);
        let (gt, gp) = (self.token, self.position);
        for s in 0..batch {
            for (p, r) in (offsets[s]..offsets[s + 1]).enumerate() {
                let t = cache.tokens[s * l + p] as usize;
                for i in 0..d {
                    grads[gt][t * d + i] += dx[r * d + i];
                    grads[gp][p * d + i] += dx[r * d + i];
                }
            }
        }
    }
}
