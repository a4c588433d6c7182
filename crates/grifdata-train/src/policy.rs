//! The policy network π(a | `s_t`, z): a conv encoder of the current observation, `FiLM`-
//! conditioned on a task embedding z at every block, and an MLP head that predicts the
//! mean of a fixed-std Gaussian over the normalized 7-D action (so its loss is a mean
//! squared error). z is GRIF's task representation: the transition tower's h(s0, g) or the
//! language tower's f(l), L2-normalized (the space the alignment shapes).
//!
//! Encoder: 4 x [3x3 conv stride 2, GroupNorm(8), `FiLM`, `ReLU`], channels 16/32/64/128 as
//! grif-small's image tower. `FiLM` scales and shifts each channel by `(1 + γ(z), β(z))`, one
//! linear map of z per block, so a fresh network starts close to unconditioned. The last
//! block's 4x4 map is kept whole (flattened), not pooled: where things are is what an
//! action depends on, and a global average pool of so small a network throws it away.
//! Head: `[features, z, state]` -> 256 -> 256 -> 7 with `ReLUs`; `state` is the normalized
//! proprioceptive state (the end effector's pose and gripper), or nothing.
//!
//! Every parameter's gradient is checked against finite differences in
//! `tests/it/gradients.rs`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::gemm::gemm;
use crate::nn::{
    GroupNormCache, col2im, conv_forward, conv_out, group_norm_backward, group_norm_forward, im2col,
};
use crate::params::{Builder, Conv, Linear, Norm, Tensor};

/// Shape of the policy network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Observation side in pixels (RGB, square).
    pub image_size: usize,
    /// Conv channels per block.
    pub channels: Vec<usize>,
    /// Groups of the group norms.
    pub groups: usize,
    /// Size of the task embedding z.
    pub task_dim: usize,
    /// Width of the head's hidden layers.
    pub hidden: usize,
    /// Action size.
    pub action_dim: usize,
    /// Proprioceptive state size given to the head (0: images only).
    #[serde(default)]
    pub state_dim: usize,
    /// How the last map becomes the head's image features.
    #[serde(default)]
    pub readout: Readout,
    /// Factor z is multiplied by on the way in (1 in runs from before it existed).
    #[serde(default = "unit_scale")]
    pub task_scale: f32,
    /// Start every `FiLM` map at zero, so a fresh network is exactly unconditioned (scale
    /// 1, shift 0) and z's influence is learned; otherwise the maps start random, and with
    /// z scaled by `sqrt(task_dim)` γ starts about N(0, 1).
    #[serde(default)]
    pub film_identity: bool,
    /// The observation is the current frame and the episode's first, stacked (6 channels:
    /// `s0`, then `s_t`), so how far the task has come is visible.
    #[serde(default)]
    pub with_start: bool,
    /// Two coordinate planes (x and y in [-1, 1]) join the image at the first convolution
    /// (`CoordConv`), so where a feature is can be told from what it is.
    #[serde(default)]
    pub coords: bool,
}

fn unit_scale() -> f32 {
    1.0
}

/// How the encoder's last map becomes the head's image features.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Readout {
    /// The whole map, flattened (`channels x side x side` features).
    #[default]
    Flatten,
    /// A spatial softmax per channel and its expected image coordinates (x, y in [-1, 1]):
    /// two features a channel, the keypoints of Levine et al. 2016 and robomimic.
    Keypoints,
    /// The keypoints, and [`ATTENTION_HEADS`] task-driven ones: each head's query, a linear
    /// map of z, scores every position's feature vector, and the softmax of the scores
    /// gives the expected coordinates of what z asks for.
    Attention,
}

/// Query heads of [`Readout::Attention`].
pub const ATTENTION_HEADS: usize = 8;

impl PolicyConfig {
    /// Width of the encoder's output: the last block's whole map, or two coordinates a
    /// channel (and a head).
    #[must_use]
    pub fn features(&self) -> usize {
        let side = self
            .channels
            .iter()
            .fold(self.image_size, |s, _| conv_out(s));
        let channels = *self.channels.last().unwrap_or(&0);
        match self.readout {
            Readout::Flatten => channels * side * side,
            Readout::Keypoints => 2 * channels,
            Readout::Attention => 2 * channels + 2 * ATTENTION_HEADS,
        }
    }

    /// The default policy for 64x64 observations, 128-d task embeddings and 7-D actions.
    /// z, a unit vector, enters scaled by `sqrt(task_dim)`, so its components are about unit
    /// size like the state's and the image features'.
    #[must_use]
    pub fn small(task_dim: usize, action_dim: usize, state_dim: usize) -> Self {
        PolicyConfig {
            image_size: 64,
            channels: vec![16, 32, 64, 128],
            groups: 8,
            task_dim,
            hidden: 256,
            action_dim,
            state_dim,
            readout: Readout::Flatten,
            task_scale: (task_dim as f32).sqrt(),
            film_identity: false,
            with_start: false,
            coords: false,
        }
    }

    /// Channels of one observation as the caller gives it: 3 per frame (`s_t`, and `s0`
    /// before it with [`PolicyConfig::with_start`]).
    #[must_use]
    pub fn image_channels(&self) -> usize {
        3 * (1 + usize::from(self.with_start))
    }

    /// Channels into the first convolution: the image's, then the coordinate planes.
    #[must_use]
    pub fn in_channels(&self) -> usize {
        self.image_channels() + 2 * usize::from(self.coords)
    }
}

/// The two `CoordConv` planes of a `side x side` map: x, then y, each in [-1, 1].
fn coord_planes(side: usize) -> Vec<f32> {
    let at = |i: usize| -1.0 + 2.0 * (i as f32 + 0.5) / side as f32;
    let mut out = Vec::with_capacity(2 * side * side);
    for _ in 0..side {
        out.extend((0..side).map(at));
    }
    for y in 0..side {
        out.extend(std::iter::repeat_n(at(y), side));
    }
    out
}

/// One encoder block: convolution, its group norm's affine, its `FiLM` map.
#[derive(Debug, Clone, Copy)]
struct Block {
    conv: Conv,
    norm: Norm,
    film: Linear,
}

/// The policy: its config, its tensors (named `policy.*`) and where each one sits.
#[derive(Debug, Clone)]
pub struct Policy {
    /// Shape.
    pub config: PolicyConfig,
    /// Parameters, in a fixed order.
    pub params: Vec<Tensor>,
    blocks: Vec<Block>,
    /// The attention readout's query map (z to one query a head).
    query: Option<Linear>,
    head: Vec<Linear>,
}

/// Fixed number of sample chunks, so gradient sums do not depend on the thread count.
const CHUNKS: usize = 16;

/// What the backward pass needs of one sample's encoder.
#[derive(Debug, Default)]
struct Sample {
    norms: Vec<GroupNormCache>,
    /// Each block's output after the `ReLU`.
    acts: Vec<Vec<f32>>,
}

/// The forward pass's record (borrows the observations).
#[derive(Debug, Default)]
pub struct PolicyCache<'a> {
    images: &'a [f32],
    z: Vec<f32>,
    /// Per sample, every block's `[γ, β]`, blocks in order.
    film: Vec<f32>,
    samples: Vec<Sample>,
    /// Head inputs: `[features, z, state]`, then each hidden layer after its `ReLU`.
    head_in: Vec<Vec<f32>>,
    n: usize,
}

impl Policy {
    /// A freshly initialized policy (He init for convs, Xavier-like for linears).
    #[must_use]
    pub fn new(config: PolicyConfig, seed: u64) -> Self {
        let mut b = Builder::new(seed, 0x706f_6c69);
        let mut blocks = Vec::new();
        let mut cin = config.in_channels();
        for (i, &cout) in config.channels.iter().enumerate() {
            let conv = b.conv(&format!("policy.conv{i}"), cin, cout);
            let norm = b.norm(&format!("policy.norm{i}"), cout);
            let film = b.linear(&format!("policy.film{i}"), config.task_dim, 2 * cout);
            if config.film_identity {
                b.params[film.w].data.fill(0.0);
            }
            blocks.push(Block { conv, norm, film });
            cin = cout;
        }
        let query = (config.readout == Readout::Attention)
            .then(|| b.linear("policy.query", config.task_dim, ATTENTION_HEADS * cin));
        let mut head = Vec::new();
        let mut width = config.features() + config.task_dim + config.state_dim;
        for i in 0..2 {
            head.push(b.linear(&format!("policy.head{i}"), width, config.hidden));
            width = config.hidden;
        }
        head.push(b.linear("policy.out", width, config.action_dim));
        Policy {
            config,
            params: b.params,
            blocks,
            query,
            head,
        }
    }

    /// Number of parameters.
    #[must_use]
    pub fn parameter_count(&self) -> usize {
        crate::params::parameter_count(&self.params)
    }

    /// Zeroed gradients shaped like the parameters.
    #[must_use]
    pub fn zero_grads(&self) -> Vec<Vec<f32>> {
        crate::params::zero_grads(&self.params)
    }

    fn p(&self, i: usize) -> &[f32] {
        &self.params[i].data
    }

    fn sides(&self) -> Vec<usize> {
        let mut sides = vec![self.config.image_size];
        for _ in &self.config.channels {
            let s = conv_out(*sides.last().unwrap_or(&1));
            sides.push(s);
        }
        sides
    }

    /// Per sample: every block's `[γ, β]`, then the attention readout's queries.
    fn film_width(&self) -> usize {
        self.z_maps().iter().map(|(_, width)| width).sum()
    }

    /// The linear maps fed by z, in the order their outputs sit in the film vector: each
    /// block's `FiLM` map (`2 x` its channels), then the attention readout's query map.
    fn z_maps(&self) -> Vec<(Linear, usize)> {
        let films = self
            .blocks
            .iter()
            .zip(&self.config.channels)
            .map(|(blk, &cout)| (blk.film, 2 * cout));
        films
            .chain(self.query.map(|q| (q, self.query_width())))
            .collect()
    }

    fn query_width(&self) -> usize {
        if self.query.is_some() {
            ATTENTION_HEADS * self.config.channels.last().unwrap_or(&0)
        } else {
            0
        }
    }

    /// Width of the encoder's output: the last block's whole map, or two coordinates a
    /// channel.
    fn features(&self) -> usize {
        self.config.features()
    }

    /// Predicted normalized actions (`n x action_dim`) for `n` observations (`n x 3 x
    /// size x size`, values about in [-1, 1]), task embeddings `z` (`n x task_dim`) and
    /// states (`n x state_dim`). With `keep`, also what [`Policy::backward`] needs.
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub fn forward<'a>(
        &self,
        images: &'a [f32],
        z: &[f32],
        state: &[f32],
        n: usize,
        keep: bool,
    ) -> (Vec<f32>, PolicyCache<'a>) {
        let c = &self.config;
        let t = c.task_dim;
        let scaled: Vec<f32>;
        let z = if (c.task_scale - 1.0).abs() > 0.0 {
            scaled = z.iter().map(|v| v * c.task_scale).collect();
            &scaled[..]
        } else {
            z
        };
        // FiLM parameters of every block, one product each.
        let fw = self.film_width();
        let mut film = vec![0.0; n * fw];
        let mut offset = 0;
        for (map, width) in self.z_maps() {
            let out = map.forward(&self.params, z, n, t, width);
            for (row, o) in film.chunks_mut(fw).zip(out.chunks(width)) {
                row[offset..offset + width].copy_from_slice(o);
            }
            offset += width;
        }
        let feat = self.features();
        let sd = c.state_dim;
        let mut pooled = vec![0.0; n * feat];
        let per_chunk = n.div_ceil(CHUNKS).max(1);
        let samples: Vec<Sample> = pooled
            .par_chunks_mut(per_chunk * feat)
            .enumerate()
            .map(|(chunk, pool)| {
                let start = chunk * per_chunk;
                pool.chunks_mut(feat)
                    .enumerate()
                    .map(|(k, p)| {
                        let s = start + k;
                        self.encode(images, &film[s * fw..(s + 1) * fw], s, keep, p)
                    })
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>()
            .into_iter()
            .flatten()
            .collect();
        let mut x = Vec::with_capacity(n * (feat + t + sd));
        for s in 0..n {
            x.extend_from_slice(&pooled[s * feat..(s + 1) * feat]);
            x.extend_from_slice(&z[s * t..(s + 1) * t]);
            x.extend_from_slice(&state[s * sd..(s + 1) * sd]);
        }
        let mut head_in = vec![x];
        let mut width = feat + t + sd;
        let last = self.head.len() - 1;
        let mut out = Vec::new();
        for (i, lin) in self.head.iter().enumerate() {
            let o = if i == last { c.action_dim } else { c.hidden };
            let mut y = lin.forward(
                &self.params,
                head_in.last().map_or(&[][..], Vec::as_slice),
                n,
                width,
                o,
            );
            if i == last {
                out = y;
            } else {
                for v in &mut y {
                    *v = v.max(0.0);
                }
                head_in.push(y);
            }
            width = o;
        }
        let cache = if keep {
            PolicyCache {
                images,
                z: z.to_vec(),
                film,
                samples,
                head_in,
                n,
            }
        } else {
            PolicyCache::default()
        };
        (out, cache)
    }

    /// The encoder of sample `s`: writes its last map, flattened, into `pool`.
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    /// Sample `s`'s input to the first convolution: its image channels, then the
    /// coordinate planes.
    fn first_input(&self, images: &[f32], s: usize) -> Vec<f32> {
        let c = &self.config;
        let per = c.image_channels() * c.image_size * c.image_size;
        let mut input = images[s * per..(s + 1) * per].to_vec();
        if c.coords {
            input.extend(coord_planes(c.image_size));
        }
        input
    }

    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (s, c, z, y, g, b)"
    )]
    fn encode(
        &self,
        images: &[f32],
        film: &[f32],
        s: usize,
        keep: bool,
        pool: &mut [f32],
    ) -> Sample {
        let c = &self.config;
        let sides = self.sides();
        let mut sample = Sample::default();
        let mut input = self.first_input(images, s);
        let mut cin = c.in_channels();
        let mut offset = 0;
        for (l, (blk, &cout)) in self.blocks.iter().zip(&c.channels).enumerate() {
            let (side, hw) = (sides[l], sides[l + 1] * sides[l + 1]);
            let mut col = vec![0.0; cin * 9 * hw];
            im2col(&input, cin, side, side, &mut col);
            let mut z = vec![0.0; cout * hw];
            conv_forward(
                &col,
                self.p(blk.conv.w),
                self.p(blk.conv.b),
                cin,
                cout,
                hw,
                &mut z,
            );
            let mut y = vec![0.0; cout * hw];
            let norm = group_norm_forward(
                &z,
                self.p(blk.norm.weight),
                self.p(blk.norm.bias),
                cout,
                hw,
                c.groups,
                &mut y,
            );
            let (gamma, beta) = film[offset..offset + 2 * cout].split_at(cout);
            for (ch, row) in y.chunks_mut(hw).enumerate() {
                let (g, b) = (1.0 + gamma[ch], beta[ch]);
                for v in row {
                    *v = (*v * g + b).max(0.0);
                }
            }
            offset += 2 * cout;
            if keep {
                sample.norms.push(norm);
                sample.acts.push(y.clone());
            }
            input = y;
            cin = cout;
        }
        let side = *sides.last().unwrap_or(&1);
        match c.readout {
            Readout::Flatten => pool.copy_from_slice(&input[..pool.len()]),
            Readout::Keypoints => keypoints(&input, side, pool),
            Readout::Attention => {
                let (kp, att) = pool.split_at_mut(2 * cin);
                keypoints(&input, side, kp);
                attention_points(&input, cin, side, &film[offset..], att);
            }
        }
        sample
    }

    /// Adds the gradients of the loss whose gradient at the output is `d_out` (`n x
    /// action_dim`) to `grads`; returns the gradient with respect to z (`n x task_dim`).
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub fn backward(&self, cache: &PolicyCache, d_out: &[f32], grads: &mut [Vec<f32>]) -> Vec<f32> {
        let c = &self.config;
        let (n, t) = (cache.n, c.task_dim);
        let feat = self.features();
        let sd = c.state_dim;
        // Head, last layer first.
        let mut d = d_out.to_vec();
        let mut d_x = Vec::new();
        for (i, lin) in self.head.iter().enumerate().rev() {
            let x = &cache.head_in[i];
            let k = x.len() / n;
            let o = d.len() / n;
            let mut dx = vec![0.0; n * k];
            lin.backward(&self.params, grads, x, &d, n, k, o, Some(&mut dx));
            if i > 0 {
                for (g, v) in dx.iter_mut().zip(x) {
                    if *v <= 0.0 {
                        *g = 0.0;
                    }
                }
                d = dx;
            } else {
                d_x = dx;
            }
        }
        let mut d_z = vec![0.0; n * t];
        let mut d_pooled = vec![0.0; n * feat];
        for s in 0..n {
            let row = &d_x[s * (feat + t + sd)..(s + 1) * (feat + t + sd)];
            d_pooled[s * feat..(s + 1) * feat].copy_from_slice(&row[..feat]);
            d_z[s * t..(s + 1) * t].copy_from_slice(&row[feat..feat + t]);
        }
        // Encoder, in fixed chunks summed in order.
        let fw = self.film_width();
        let ids: Vec<usize> = self
            .blocks
            .iter()
            .flat_map(|b| [b.conv.w, b.conv.b, b.norm.weight, b.norm.bias])
            .collect();
        let per_chunk = n.div_ceil(CHUNKS).max(1);
        let partials: Vec<(Vec<Vec<f32>>, Vec<f32>)> = (0..n.div_ceil(per_chunk))
            .into_par_iter()
            .map(|chunk| {
                let mut local: Vec<Vec<f32>> =
                    ids.iter().map(|i| vec![0.0; self.p(*i).len()]).collect();
                let range = chunk * per_chunk..((chunk + 1) * per_chunk).min(n);
                let mut d_film = vec![0.0; range.len() * fw];
                for (k, s) in range.enumerate() {
                    self.encode_backward(
                        cache,
                        s,
                        &d_pooled[s * feat..(s + 1) * feat],
                        &mut local,
                        &mut d_film[k * fw..(k + 1) * fw],
                    );
                }
                (local, d_film)
            })
            .collect();
        let mut d_film = Vec::with_capacity(n * fw);
        for (local, df) in partials {
            for (slot, g) in ids.iter().zip(local) {
                for (a, b) in grads[*slot].iter_mut().zip(g) {
                    *a += b;
                }
            }
            d_film.extend(df);
        }
        // The z-fed maps (FiLM, queries): their gradients and their share of d_z.
        let mut offset = 0;
        for (map, width) in self.z_maps() {
            let dy: Vec<f32> = d_film
                .chunks(fw)
                .flat_map(|r| r[offset..offset + width].iter().copied())
                .collect();
            let mut dz = vec![0.0; n * t];
            map.backward(
                &self.params,
                grads,
                &cache.z,
                &dy,
                n,
                t,
                width,
                Some(&mut dz),
            );
            for (a, b) in d_z.iter_mut().zip(dz) {
                *a += b;
            }
            offset += width;
        }
        if (c.task_scale - 1.0).abs() > 0.0 {
            for v in &mut d_z {
                *v *= c.task_scale;
            }
        }
        d_z
    }

    /// Backward of sample `s`'s encoder: adds to `local` (conv weight, conv bias, norm
    /// weight, norm bias per block) and writes the `FiLM` gradient `d_film`.
    #[allow(clippy::too_many_lines, reason = "one pass, in the order of the math")]
    fn encode_backward(
        &self,
        cache: &PolicyCache,
        s: usize,
        d_pool: &[f32],
        local: &mut [Vec<f32>],
        d_film: &mut [f32],
    ) {
        let c = &self.config;
        let sides = self.sides();
        let blocks = c.channels.len();
        let first = self.first_input(cache.images, s);
        let sample = &cache.samples[s];
        let fw = self.film_width();
        let film = &cache.film[s * fw..(s + 1) * fw];
        let last = sample.acts.last().map_or(&[][..], Vec::as_slice);
        let top = *c.channels.last().unwrap_or(&0);
        let mut d_act: Vec<f32> = match c.readout {
            Readout::Flatten => d_pool.to_vec(),
            Readout::Keypoints => keypoints_backward(last, sides[blocks], d_pool),
            Readout::Attention => {
                let mut d = keypoints_backward(last, sides[blocks], &d_pool[..2 * top]);
                let at = fw - self.query_width();
                attention_points_backward(
                    last,
                    top,
                    sides[blocks],
                    &film[at..],
                    &d_pool[2 * top..],
                    &mut d,
                    &mut d_film[at..],
                );
                d
            }
        };
        let offsets: Vec<usize> = c
            .channels
            .iter()
            .scan(0, |o, ch| {
                let at = *o;
                *o += 2 * ch;
                Some(at)
            })
            .collect();
        for l in (0..blocks).rev() {
            let blk = self.blocks[l];
            let cout = c.channels[l];
            let cin = if l == 0 {
                c.in_channels()
            } else {
                c.channels[l - 1]
            };
            let (side, hw) = (sides[l], sides[l + 1] * sides[l + 1]);
            let (gamma, _) = film[offsets[l]..offsets[l] + 2 * cout].split_at(cout);
            let (dgamma, dbeta) = d_film[offsets[l]..offsets[l] + 2 * cout].split_at_mut(cout);
            let norm = &sample.norms[l];
            let (ng, nb) = (self.p(blk.norm.weight), self.p(blk.norm.bias));
            let act = &sample.acts[l];
            let mut dy = vec![0.0; cout * hw];
            for ch in 0..cout {
                let (mut sg, mut sb) = (0.0f32, 0.0f32);
                for i in ch * hw..(ch + 1) * hw {
                    if act[i] > 0.0 {
                        let df = d_act[i];
                        let y = norm.xhat[i] * ng[ch] + nb[ch];
                        sg += df * y;
                        sb += df;
                        dy[i] = df * (1.0 + gamma[ch]);
                    }
                }
                dgamma[ch] = sg;
                dbeta[ch] = sb;
            }
            let mut dz = vec![0.0; cout * hw];
            let (conv_grads, norm_grads) = local[4 * l..4 * l + 4].split_at_mut(2);
            let (gng, gnb) = norm_grads.split_at_mut(1);
            group_norm_backward(
                &dy,
                norm,
                ng,
                cout,
                hw,
                c.groups,
                &mut dz,
                &mut gng[0],
                &mut gnb[0],
            );
            for (co, row) in dz.chunks(hw).enumerate() {
                conv_grads[1][co] += row.iter().sum::<f32>();
            }
            let input: &[f32] = if l == 0 { &first } else { &sample.acts[l - 1] };
            let mut col = vec![0.0; cin * 9 * hw];
            im2col(input, cin, side, side, &mut col);
            gemm(
                cout,
                hw,
                cin * 9,
                &dz,
                false,
                &col,
                true,
                &mut conv_grads[0],
                1.0,
            );
            if l > 0 {
                gemm(
                    cin * 9,
                    cout,
                    hw,
                    self.p(blk.conv.w),
                    true,
                    &dz,
                    false,
                    &mut col,
                    0.0,
                );
                let mut dx = vec![0.0; cin * side * side];
                col2im(&col, cin, side, side, &mut dx);
                d_act = dx;
            }
        }
    }
}

/// Centre of cell `i` of `side` along an axis, in [-1, 1].
fn coordinate(i: usize, side: usize) -> f32 {
    -1.0 + (2 * i + 1) as f32 / side as f32
}

/// The expected `(x, y)` of a distribution `p` over the `side x side` positions.
fn expected_xy(p: &[f32], side: usize) -> (f32, f32) {
    let (mut x, mut y) = (0.0, 0.0);
    for (i, pi) in p.iter().enumerate() {
        x += pi * coordinate(i % side, side);
        y += pi * coordinate(i / side, side);
    }
    (x, y)
}

/// Each channel's softmax over the `side x side` positions of `map` (`channels x side x
/// side`), written as its expected `(x, y)` into `out` (`2 x channels`).
fn keypoints(map: &[f32], side: usize, out: &mut [f32]) {
    let hw = side * side;
    for (row, xy) in map.chunks(hw).zip(out.chunks_mut(2)) {
        let p = softmax(row);
        (xy[0], xy[1]) = expected_xy(&p, side);
    }
}

/// The gradient at `map` of [`keypoints`] given the gradient `d_out` at its output:
/// `p_i ((x_i - x̄) dx̄ + (y_i - ȳ) dȳ)`.
fn keypoints_backward(map: &[f32], side: usize, d_out: &[f32]) -> Vec<f32> {
    let hw = side * side;
    let mut d = vec![0.0; map.len()];
    for ((row, dxy), drow) in map.chunks(hw).zip(d_out.chunks(2)).zip(d.chunks_mut(hw)) {
        let p = softmax(row);
        let (x, y) = expected_xy(&p, side);
        for (i, (g, pi)) in drow.iter_mut().zip(&p).enumerate() {
            *g = pi
                * ((coordinate(i % side, side) - x) * dxy[0]
                    + (coordinate(i / side, side) - y) * dxy[1]);
        }
    }
    d
}

/// Each head's scores `q_h · F[:, i]` over the positions of `map` (`channels x side x
/// side`), softmaxed, written as their expected `(x, y)` into `out` (`2 x heads`).
fn attention_points(map: &[f32], channels: usize, side: usize, queries: &[f32], out: &mut [f32]) {
    let hw = side * side;
    for (q, xy) in queries.chunks(channels).zip(out.chunks_mut(2)) {
        let p = softmax(&scores(map, q, hw));
        (xy[0], xy[1]) = expected_xy(&p, side);
    }
}

/// `q · F[:, i]` for every position `i`.
fn scores(map: &[f32], q: &[f32], hw: usize) -> Vec<f32> {
    let mut s = vec![0.0; hw];
    for (row, qc) in map.chunks(hw).zip(q) {
        for (si, f) in s.iter_mut().zip(row) {
            *si += qc * f;
        }
    }
    s
}

/// Backward of [`attention_points`]: adds the gradient at `map` to `d_map` and writes the
/// queries' gradient into `d_queries`.
fn attention_points_backward(
    map: &[f32],
    channels: usize,
    side: usize,
    queries: &[f32],
    d_out: &[f32],
    d_map: &mut [f32],
    d_queries: &mut [f32],
) {
    let hw = side * side;
    for ((q, dxy), dq) in queries
        .chunks(channels)
        .zip(d_out.chunks(2))
        .zip(d_queries.chunks_mut(channels))
    {
        let d_scores = keypoints_backward(&scores(map, q, hw), side, dxy);
        for (c, (row, drow)) in map.chunks(hw).zip(d_map.chunks_mut(hw)).enumerate() {
            let mut g = 0.0;
            for ((f, d), ds) in row.iter().zip(drow.iter_mut()).zip(&d_scores) {
                *d += q[c] * ds;
                g += f * ds;
            }
            dq[c] = g;
        }
    }
}

fn softmax(row: &[f32]) -> Vec<f32> {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = row.iter().map(|v| (v - max).exp()).collect();
    let sum: f32 = e.iter().sum();
    e.into_iter().map(|v| v / sum).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_keypoint_is_where_its_channel_peaks() {
        // Channel 0 peaks at row 0, column 3 of a 4x4 map; channel 1 is flat.
        let mut map = vec![0.0; 2 * 16];
        map[3] = 30.0;
        let mut out = [0.0; 4];
        keypoints(&map, 4, &mut out);
        assert!((out[0] - 0.75).abs() < 1e-4, "x {}", out[0]);
        assert!((out[1] + 0.75).abs() < 1e-4, "y {}", out[1]);
        assert!(out[2].abs() < 1e-6 && out[3].abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn a_peaked_keypoint_has_no_gradient_and_a_flat_one_moves_toward_the_push() {
        let mut map = vec![0.0; 2 * 16];
        map[3] = 30.0;
        // Asking both keypoints to move right.
        let d = keypoints_backward(&map, 4, &[1.0, 0.0, 1.0, 0.0]);
        assert!(d[..16].iter().all(|g| g.abs() < 1e-6));
        // A flat channel raises its right column and lowers its left one.
        assert!(d[16 + 3] > 0.0 && d[16] < 0.0);
    }
}
