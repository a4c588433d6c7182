//! CLIP's image tower, a vision transformer: patch embedding (no bias), class token and
//! learned positions, a pre layer norm, the shared transformer stack ([`crate::stack`]),
//! the class token's row through a post layer norm, and a projection without bias.
//! [`crate::clip`] fills it from a Hugging Face checkpoint.

use rayon::prelude::*;

use crate::config::{ClipShape, ModelConfig};
use crate::nn::layer_norm_forward;
use crate::params::{Builder, Linear, Norm, Tensor};
use crate::stack::{self, Layer, LayerCache, StackShape};

/// Where the vision transformer's tensors sit.
#[derive(Debug, Clone)]
pub(crate) struct Vit {
    /// Patch embedding, `in_channels * patch * patch x width` (no bias).
    pub(crate) patch: Linear,
    /// Class token, `width`.
    pub(crate) class: usize,
    /// Position embedding, `(patches + 1) x width`.
    pub(crate) position: usize,
    pub(crate) pre_ln: Norm,
    pub(crate) layers: Vec<Layer>,
    pub(crate) post_ln: Norm,
    /// Projection, `width x embed` (no bias).
    pub(crate) proj: Linear,
    /// The shape (the config's CLIP part).
    shape: ClipShape,
}

/// The vision transformer's forward cache.
#[derive(Debug, Default)]
pub struct VitCache {
    batch: usize,
    /// `batch * patches x in_channels * patch * patch`.
    patches: Vec<f32>,
    pre_ln: (Vec<f32>, Vec<f32>, Vec<f32>),
    layers: Vec<LayerCache>,
    post_ln: (Vec<f32>, Vec<f32>, Vec<f32>),
    pooled: Vec<f32>,
    offsets: Vec<usize>,
}

impl Vit {
    /// A vision transformer of shape `k` with random weights (N(0, 0.02) embeddings and
    /// projections).
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub(crate) fn new(b: &mut Builder, c: &ModelConfig, k: &ClipShape) -> Self {
        let w = k.vision_width;
        let patches = (c.image_size / k.patch).pow(2);
        let p = "vision";
        Vit {
            patch: b.linear_no_bias(
                &format!("{p}.patch"),
                c.in_channels * k.patch * k.patch,
                w,
                0.02,
            ),
            class: b.normal(format!("{p}.class"), vec![w], 0.02),
            position: b.normal(format!("{p}.position.weight"), vec![patches + 1, w], 0.02),
            pre_ln: b.norm(&format!("{p}.pre_ln"), w),
            layers: (0..k.vision_layers)
                .map(|l| Layer::new(b, &format!("{p}.layer{l}"), w, k.vision_ff))
                .collect(),
            post_ln: b.norm(&format!("{p}.post_ln"), w),
            proj: b.linear_no_bias(&format!("{p}.proj"), w, c.embed, 0.02),
            shape: k.clone(),
        }
    }

    fn stack_shape<'a>(&self, offsets: &'a [usize]) -> StackShape<'a> {
        let k = &self.shape;
        StackShape {
            offsets,
            d: k.vision_width,
            heads: k.vision_heads,
            ff: k.vision_ff,
            act: k.vision_act,
            causal: false,
        }
    }

    /// Embeds `batch` images (`batch x in_channels x size x size`, normalized with the
    /// checkpoint's pixel statistics).
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub(crate) fn forward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        images: &[f32],
        batch: usize,
        keep: bool,
    ) -> (Vec<f32>, VitCache) {
        let pr = |i: usize| params[i].data.as_slice();
        let k = &self.shape;
        let (size, p, w) = (c.image_size, k.patch, k.vision_width);
        let g = size / p;
        let np = g * g;
        let cpp = c.in_channels * p * p;
        let per = c.in_channels * size * size;
        let mut patches = vec![0.0; batch * np * cpp];
        patches
            .par_chunks_mut(np * cpp)
            .enumerate()
            .for_each(|(s, out)| {
                let img = &images[s * per..(s + 1) * per];
                for py in 0..g {
                    for px in 0..g {
                        let row = &mut out[(py * g + px) * cpp..][..cpp];
                        for ch in 0..c.in_channels {
                            for ky in 0..p {
                                let src =
                                    &img[ch * size * size + (py * p + ky) * size + px * p..][..p];
                                row[(ch * p + ky) * p..][..p].copy_from_slice(src);
                            }
                        }
                    }
                }
            });
        let embedded = self.patch.forward(params, &patches, batch * np, cpp, w);
        let l = np + 1;
        let (class, pos) = (pr(self.class), pr(self.position));
        let mut x = vec![0.0; batch * l * w];
        for s in 0..batch {
            for t in 0..l {
                let src = if t == 0 {
                    class
                } else {
                    &embedded[(s * np + t - 1) * w..][..w]
                };
                let dst = &mut x[(s * l + t) * w..][..w];
                for i in 0..w {
                    dst[i] = src[i] + pos[t * w + i];
                }
            }
        }
        let mut stream = vec![0.0; x.len()];
        let (xhat, rstd) = layer_norm_forward(
            &x,
            pr(self.pre_ln.weight),
            pr(self.pre_ln.bias),
            w,
            &mut stream,
        );
        drop(x);
        let offsets: Vec<usize> = (0..=batch).map(|s| s * l).collect();
        let shape = self.stack_shape(&offsets);
        let layers = stack::forward(params, &self.layers, &shape, &mut stream, keep);
        let mut picked = vec![0.0; batch * w];
        for s in 0..batch {
            picked[s * w..(s + 1) * w].copy_from_slice(&stream[s * l * w..][..w]);
        }
        let mut pooled = vec![0.0; batch * w];
        let (pxhat, prstd) = layer_norm_forward(
            &picked,
            pr(self.post_ln.weight),
            pr(self.post_ln.bias),
            w,
            &mut pooled,
        );
        let emb = self.proj.forward(params, &pooled, batch, w, c.embed);
        let cache = if keep {
            VitCache {
                batch,
                patches,
                pre_ln: (Vec::new(), xhat, rstd),
                layers,
                post_ln: (Vec::new(), pxhat, prstd),
                pooled,
                offsets,
            }
        } else {
            VitCache::default()
        };
        (emb, cache)
    }

    /// Adds the vision transformer's gradients for `d_emb` to `grads`.
    #[allow(
        clippy::many_single_char_names,
        reason = "the names follow the math (n, d, k, w, x, dx)"
    )]
    pub(crate) fn backward(
        &self,
        params: &[Tensor],
        c: &ModelConfig,
        cache: &VitCache,
        d_emb: &[f32],
        grads: &mut [Vec<f32>],
    ) {
        let k = &self.shape;
        let batch = cache.batch;
        let (w, p) = (k.vision_width, k.patch);
        let np = (c.image_size / p).pow(2);
        let (l, cpp) = (np + 1, c.in_channels * p * p);
        let d_pooled =
            self.proj
                .backward_to_input(params, grads, &cache.pooled, d_emb, batch, w, c.embed);
        let mut d_picked = vec![0.0; batch * w];
        self.post_ln
            .layer_backward(params, grads, &d_pooled, &cache.post_ln, w, &mut d_picked);
        let mut dx = vec![0.0; batch * l * w];
        for s in 0..batch {
            dx[s * l * w..][..w].copy_from_slice(&d_picked[s * w..(s + 1) * w]);
        }
        let shape = self.stack_shape(&cache.offsets);
        stack::backward(params, &self.layers, &cache.layers, &shape, &mut dx, grads);
        let mut d_in = vec![0.0; batch * l * w];
        self.pre_ln
            .layer_backward(params, grads, &dx, &cache.pre_ln, w, &mut d_in);
        let mut d_embedded = vec![0.0; batch * np * w];
        for s in 0..batch {
            for t in 0..l {
                let g = &d_in[(s * l + t) * w..][..w];
                for i in 0..w {
                    grads[self.position][t * w + i] += g[i];
                }
                if t == 0 {
                    for i in 0..w {
                        grads[self.class][i] += g[i];
                    }
                } else {
                    d_embedded[(s * np + t - 1) * w..][..w].copy_from_slice(g);
                }
            }
        }
        self.patch.backward(
            params,
            grads,
            &cache.patches,
            &d_embedded,
            batch * np,
            cpp,
            w,
            None,
        );
    }
}
