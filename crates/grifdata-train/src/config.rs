//! The shape of the two-tower model: grif-small's, or a CLIP checkpoint's ([`ClipShape`]);
//! and what its image tower is shown ([`TaskInput`]).

use serde::{Deserialize, Serialize};

use crate::nn::Activation;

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
    /// CLIP towers (`--clip`): a `ViT` image tower and CLIP's text tower instead of grif-small's.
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
    /// grif-small, the compact from-scratch model (its shape below), for a vocabulary of
    /// `vocab` tokens.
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

/// What the image tower sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskInput {
    /// Start and goal images stacked (GRIF).
    S0g,
    /// The goal image only (the paper's No Start ablation).
    G,
}
