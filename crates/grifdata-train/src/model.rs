//! grif-small and CLIP's two-tower model: the image tower h(s0, g) ([`ImageTower`]: grif-
//! small's conv tower or CLIP's vision transformer), the text tower f(l) ([`crate::text`])
//! and a learnable logit scale, as one list of named tensors with explicit forward and
//! backward passes. Each tower is its own module; this one only holds them together.

use crate::conv_tower::{ConvCache, ConvTower};
use crate::params::{Builder, parameter_count, zero_grads};
use crate::text::TextTower;
use crate::vit::{Vit, VitCache};

pub use crate::config::{ClipShape, ModelConfig};
pub use crate::params::Tensor;
pub use crate::text::{Dropout, TextCache};

/// The image tower of a model.
#[derive(Debug, Clone)]
pub(crate) enum ImageTower {
    /// grif-small's conv tower.
    Conv(ConvTower),
    /// CLIP's vision transformer.
    Vit(Vit),
}

/// The image tower's forward cache, one variant per [`ImageTower`].
#[derive(Debug)]
pub enum ImageCache<'a> {
    /// The conv tower's (borrows the input images, which the backward pass reads).
    Conv(ConvCache<'a>),
    /// The vision transformer's.
    Vit(VitCache),
}

/// The model: its config, its tensors, and where each one sits.
#[derive(Debug, Clone)]
pub struct Model {
    /// Shape.
    pub config: ModelConfig,
    /// Parameters, in a fixed order.
    pub params: Vec<Tensor>,
    pub(crate) image: ImageTower,
    pub(crate) text: TextTower,
    /// Index of the log logit scale.
    pub logit_scale: usize,
}

impl Model {
    /// A freshly initialized model (He init for convs, Xavier-like for linears, N(0, 0.02)
    /// embeddings, logit scale ln(1 / 0.07)). A config with [`ClipShape`] gives CLIP's layout
    /// with random weights ([`Model::from_clip`] loads real ones).
    #[must_use]
    pub fn new(config: ModelConfig, seed: u64) -> Self {
        let mut b = Builder::new(seed, 0x696e_6974);
        let image = match &config.clip {
            Some(k) => ImageTower::Vit(Vit::new(&mut b, &config, k)),
            None => ImageTower::Conv(ConvTower::new(&mut b, &config)),
        };
        let text = TextTower::new(&mut b, &config);
        let logit_scale = b.constant("logit_scale".into(), vec![1], (1.0f32 / 0.07).ln());
        Model {
            config,
            params: b.params,
            image,
            text,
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

    /// Embeds `batch` images (`batch x in_channels x size x size`; grif-small's values about
    /// in [-1, 1], CLIP's normalized with the checkpoint's pixel statistics). With `keep`,
    /// the cache holds what [`Model::image_backward`] needs.
    #[must_use]
    pub fn image_forward<'a>(
        &self,
        images: &'a [f32],
        batch: usize,
        keep: bool,
    ) -> (Vec<f32>, ImageCache<'a>) {
        match &self.image {
            ImageTower::Conv(t) => {
                let (emb, cache) = t.forward(&self.params, &self.config, images, batch, keep);
                (emb, ImageCache::Conv(cache))
            }
            ImageTower::Vit(v) => {
                let (emb, cache) = v.forward(&self.params, &self.config, images, batch, keep);
                (emb, ImageCache::Vit(cache))
            }
        }
    }

    /// Adds the image tower's gradients for `d_emb` to `grads`.
    ///
    /// # Panics
    /// When `cache` came from another kind of image tower.
    pub fn image_backward(&self, cache: &ImageCache, d_emb: &[f32], grads: &mut [Vec<f32>]) {
        match (&self.image, cache) {
            (ImageTower::Conv(t), ImageCache::Conv(c)) => {
                t.backward(&self.params, &self.config, c, d_emb, grads);
            }
            (ImageTower::Vit(v), ImageCache::Vit(c)) => {
                v.backward(&self.params, &self.config, c, d_emb, grads);
            }
            _ => panic!("an image cache from another kind of image tower"),
        }
    }

    /// Embeds `batch` token sequences (`batch x L` ids with `L <= max_len`, `lens[i]` real
    /// tokens each), keeping what [`Model::text_backward`] needs.
    ///
    /// # Panics
    /// When `L` exceeds the model's `max_len` (there is no position embedding for it).
    #[must_use]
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
    #[must_use]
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
    #[must_use]
    pub fn text_forward_with(
        &self,
        tokens: &[u32],
        lens: &[usize],
        batch: usize,
        keep: bool,
        dropout: Option<Dropout>,
    ) -> (Vec<f32>, TextCache) {
        self.text.forward(
            &self.params,
            &self.config,
            tokens,
            lens,
            batch,
            keep,
            dropout,
        )
    }

    /// Adds the text tower's gradients for `d_emb` to `grads`.
    ///
    /// # Panics
    /// When `cache` came from a forward pass without `keep`.
    pub fn text_backward(&self, cache: &TextCache, d_emb: &[f32], grads: &mut [Vec<f32>]) {
        self.text
            .backward(&self.params, &self.config, cache, d_emb, grads);
    }
}
