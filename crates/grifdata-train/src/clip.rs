//! `--clip PATH`: loading CLIP towers from a Hugging Face checkpoint directory
//! (`config.json`, `model.safetensors` or a sharded `model.safetensors.index.json`,
//! `tokenizer.json`, and optionally `preprocessor_config.json`). The networks themselves are
//! [`crate::vit`] (the image tower) and [`crate::text`] with CLIP's options (causal
//! attention, end-of-text pooling, final layer norm).
//!
//! Loading maps Hugging Face's `CLIPModel` tensor names onto grifdata's layout: linear weights
//! are transposed (`out x in` to `in x out`), the query, key and value projections are fused
//! into one `qkv` map, and for the 6-channel task input (start and goal stacked) the patch
//! embedding is widened by the surgery of GRIF's code, `[W/2; W/2]`, so that at
//! initialization `h(s, s)` is exactly CLIP's image embedding of `s`. The logit scale starts
//! at ln(1 / 0.07) like grif-small's, not at CLIP's trained value.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors};
use serde::Deserialize;

use crate::config::{ClipShape, ModelConfig};
use crate::error::{Result, TrainError, io};
use crate::model::{ImageTower, Model};
use crate::nn::{Activation, NORM_EPS};
use crate::params::Linear;
use crate::stack::Layer;

/// OpenAI CLIP's pixel statistics (what `CLIPImageProcessor` uses by default).
const CLIP_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
const CLIP_STD: [f32; 3] = [0.268_629_54, 0.261_302_6, 0.275_777_1];

#[derive(Debug, Deserialize)]
#[serde(default)]
struct HfText {
    hidden_size: usize,
    intermediate_size: usize,
    num_attention_heads: usize,
    num_hidden_layers: usize,
    max_position_embeddings: usize,
    vocab_size: usize,
    eos_token_id: u32,
    hidden_act: String,
    layer_norm_eps: f64,
}

impl Default for HfText {
    fn default() -> Self {
        // transformers' CLIPTextConfig defaults.
        HfText {
            hidden_size: 512,
            intermediate_size: 2048,
            num_attention_heads: 8,
            num_hidden_layers: 12,
            max_position_embeddings: 77,
            vocab_size: 49408,
            eos_token_id: 49407,
            hidden_act: "quick_gelu".into(),
            layer_norm_eps: 1e-5,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(default)]
struct HfVision {
    hidden_size: usize,
    intermediate_size: usize,
    num_attention_heads: usize,
    num_hidden_layers: usize,
    num_channels: usize,
    image_size: usize,
    patch_size: usize,
    hidden_act: String,
    layer_norm_eps: f64,
}

impl Default for HfVision {
    fn default() -> Self {
        // transformers' CLIPVisionConfig defaults (ViT-B/32).
        HfVision {
            hidden_size: 768,
            intermediate_size: 3072,
            num_attention_heads: 12,
            num_hidden_layers: 12,
            num_channels: 3,
            image_size: 224,
            patch_size: 32,
            hidden_act: "quick_gelu".into(),
            layer_norm_eps: 1e-5,
        }
    }
}

fn default_projection() -> usize {
    512
}

#[derive(Debug, Deserialize)]
struct HfConfig {
    #[serde(default)]
    text_config: HfText,
    #[serde(default)]
    vision_config: HfVision,
    #[serde(default = "default_projection")]
    projection_dim: usize,
}

#[derive(Debug, Default, Deserialize)]
struct HfPreprocessor {
    image_mean: Option<[f32; 3]>,
    image_std: Option<[f32; 3]>,
}

fn bad(dir: &Path, message: impl std::fmt::Display) -> TrainError {
    TrainError::Checkpoint {
        path: dir.to_path_buf(),
        message: message.to_string(),
    }
}

/// The model config of the CLIP checkpoint in `dir` for `in_channels` (3 or 6) input channels.
pub fn clip_config(dir: &Path, in_channels: usize) -> Result<ModelConfig> {
    if in_channels != 3 && in_channels != 6 {
        return Err(bad(
            dir,
            format!("{in_channels} input channels; CLIP takes 3 or 6"),
        ));
    }
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        bad(
            dir,
            format!(
                "cannot read config.json ({e}); a CLIP checkpoint is a Hugging Face CLIP model directory \
                 (config.json, model.safetensors, tokenizer.json), as transformers' \
                 save_pretrained writes it"
            ),
        )
    })?;
    let hf: HfConfig = serde_json::from_str(&text).map_err(|e| bad(&path, e))?;
    let (t, v) = (&hf.text_config, &hf.vision_config);
    let act = |name: &str| {
        Activation::from_hf(name).ok_or_else(|| {
            bad(
                &path,
                format!("hidden_act {name:?} is not supported (quick_gelu, gelu, gelu_new, gelu_pytorch_tanh)"),
            )
        })
    };
    for eps in [t.layer_norm_eps, v.layer_norm_eps] {
        if (eps - f64::from(NORM_EPS)).abs() > 1e-12 {
            return Err(bad(
                &path,
                format!(
                    "layer_norm_eps {eps} is not supported; grifdata's layer norm uses {NORM_EPS}"
                ),
            ));
        }
    }
    if v.num_channels != 3 || v.patch_size == 0 || !v.image_size.is_multiple_of(v.patch_size) {
        return Err(bad(
            &path,
            format!(
                "vision_config needs 3 channels and an image_size ({}) that patch_size ({}) divides",
                v.image_size, v.patch_size
            ),
        ));
    }
    if !t.hidden_size.is_multiple_of(t.num_attention_heads.max(1))
        || !v.hidden_size.is_multiple_of(v.num_attention_heads.max(1))
    {
        return Err(bad(
            &path,
            "hidden_size must be a multiple of num_attention_heads",
        ));
    }
    let pre_path = dir.join("preprocessor_config.json");
    let pre: HfPreprocessor = match std::fs::read_to_string(&pre_path) {
        Ok(text) => serde_json::from_str(&text).map_err(|e| bad(&pre_path, e))?,
        Err(_) => HfPreprocessor::default(),
    };
    Ok(ModelConfig {
        in_channels,
        image_size: v.image_size,
        channels: Vec::new(),
        groups: 1,
        vocab: t.vocab_size,
        max_len: t.max_position_embeddings,
        d_model: t.hidden_size,
        heads: t.num_attention_heads,
        ff: t.intermediate_size,
        layers: t.num_hidden_layers,
        embed: hf.projection_dim,
        clip: Some(ClipShape {
            vision_width: v.hidden_size,
            vision_layers: v.num_hidden_layers,
            vision_heads: v.num_attention_heads,
            vision_ff: v.intermediate_size,
            patch: v.patch_size,
            vision_act: act(&v.hidden_act)?,
            text_act: act(&t.hidden_act)?,
            eos_token_id: t.eos_token_id,
            pixel_mean: pre.image_mean.unwrap_or(CLIP_MEAN),
            pixel_std: pre.image_std.unwrap_or(CLIP_STD),
        }),
    })
}

/// The tokenizer file of a CLIP checkpoint directory.
pub fn clip_tokenizer(dir: &Path) -> Result<PathBuf> {
    let path = dir.join("tokenizer.json");
    if path.exists() {
        Ok(path)
    } else {
        Err(bad(
            dir,
            "no tokenizer.json; save the fast tokenizer next to the weights \
             (transformers: CLIPTokenizerFast.from_pretrained(NAME).save_pretrained(PATH))",
        ))
    }
}

/// The safetensors files of a checkpoint directory.
fn weight_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let single = dir.join("model.safetensors");
    if single.exists() {
        return Ok(vec![single]);
    }
    let index = dir.join("model.safetensors.index.json");
    let text = std::fs::read_to_string(&index).map_err(|_| {
        bad(
            dir,
            "neither model.safetensors nor model.safetensors.index.json is there; \
             a CLIP checkpoint is a Hugging Face CLIPModel directory (save_pretrained with safe_serialization)",
        )
    })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(&index, e))?;
    let files: BTreeSet<String> = v["weight_map"]
        .as_object()
        .ok_or_else(|| bad(&index, "no weight_map"))?
        .values()
        .filter_map(|f| f.as_str().map(str::to_owned))
        .collect();
    Ok(files.into_iter().map(|f| dir.join(f)).collect())
}

fn half_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let frac = u32::from(h & 0x3ff);
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, _) => {
            // Subnormal: normalize.
            let shift = frac.leading_zeros() - 21;
            sign | ((113 - shift) << 23) | ((frac << (shift + 1)) & 0x3ff) << 13
        }
        (31, 0) => sign | 0x7f80_0000,
        (31, _) => sign | 0x7fc0_0000,
        _ => sign | ((exp + 112) << 23) | (frac << 13),
    };
    f32::from_bits(bits)
}

/// A checkpoint's tensors by name: shape and values.
type Tensors = HashMap<String, (Vec<usize>, Vec<f32>)>;

/// Takes the tensor of a name, checking its shape.
type Take<'a> = dyn FnMut(&str, &[usize]) -> Result<Vec<f32>> + 'a;

/// Every tensor of the checkpoint as f32, by name.
fn read_tensors(dir: &Path) -> Result<Tensors> {
    let mut out = HashMap::new();
    for file in weight_files(dir)? {
        let data = std::fs::read(&file).map_err(io("read", &file))?;
        let st = SafeTensors::deserialize(&data).map_err(|e| bad(&file, e))?;
        for (name, t) in st.tensors() {
            let b = t.data();
            let values: Vec<f32> = match t.dtype() {
                Dtype::F32 => b
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                Dtype::F16 => b
                    .chunks_exact(2)
                    .map(|c| half_to_f32(u16::from_le_bytes([c[0], c[1]])))
                    .collect(),
                Dtype::BF16 => b
                    .chunks_exact(2)
                    .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
                    .collect(),
                // Integer buffers (position_ids) are not weights.
                _ => continue,
            };
            out.insert(name, (t.shape().to_vec(), values));
        }
    }
    Ok(out)
}

/// `rows x cols` row-major to `cols x rows`.
fn transpose(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; x.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = x[r * cols + c];
        }
    }
    t
}

impl Model {
    /// Loads the CLIP checkpoint directory `dir` (Hugging Face `CLIPModel` names) for
    /// `in_channels` 3 (goal only) or 6 (start and goal, with the `[W/2; W/2]` surgery).
    pub fn from_clip(dir: &Path, in_channels: usize) -> Result<Model> {
        Model::from_clip_config(dir, clip_config(dir, in_channels)?)
    }

    /// [`Model::from_clip`] with the config [`clip_config`] already read from `dir`.
    #[allow(
        clippy::many_single_char_names,
        clippy::too_many_lines,
        reason = "the names follow the math (n, d, k, w, x, dx); one pass, in the order of the math"
    )]
    pub fn from_clip_config(dir: &Path, config: ModelConfig) -> Result<Model> {
        let in_channels = config.in_channels;
        let mut tensors = read_tensors(dir)?;
        let mut model = Model::new(config, 0);
        let mut take = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let (s, v) = tensors.remove(name).ok_or_else(|| {
                bad(
                    dir,
                    format!(
                        "tensor {name} is missing; is this a Hugging Face CLIPModel checkpoint?"
                    ),
                )
            })?;
            if s != shape {
                return Err(bad(
                    dir,
                    format!("tensor {name} is {s:?}, the config implies {shape:?}"),
                ));
            }
            Ok(v)
        };
        // Our index -> values, filled below, then checked against the layout's shapes.
        let mut fill: Vec<(usize, Vec<f32>)> = Vec::new();
        let c = model.config.clone();
        let k = c
            .clip
            .clone()
            .unwrap_or_else(|| unreachable!("clip_config sets clip"));
        let ImageTower::Vit(vit) = model.image.clone() else {
            unreachable!("a CLIP config has a vision transformer")
        };
        // A linear map's weight (Hugging Face's `out x in`, transposed) and its bias when our
        // layout has one.
        let put = |fill: &mut Vec<(usize, Vec<f32>)>, l: Linear, w: Vec<f32>, b: Vec<f32>| {
            fill.push((l.w, w));
            if let Some(i) = l.b {
                fill.push((i, b));
            }
        };
        let linear_t = |take: &mut Take, name: &str, i: usize, o: usize| -> Result<Vec<f32>> {
            Ok(transpose(&take(name, &[o, i])?, o, i))
        };
        let layer = |take: &mut Take,
                     fill: &mut Vec<(usize, Vec<f32>)>,
                     p: &str,
                     ids: &Layer,
                     d: usize,
                     ff: usize|
         -> Result<()> {
            let (q, kk, v) = (
                take(&format!("{p}.self_attn.q_proj.weight"), &[d, d])?,
                take(&format!("{p}.self_attn.k_proj.weight"), &[d, d])?,
                take(&format!("{p}.self_attn.v_proj.weight"), &[d, d])?,
            );
            let mut qkv = vec![0.0; d * 3 * d];
            for (part, w) in [q, kk, v].iter().enumerate() {
                for o in 0..d {
                    for i in 0..d {
                        qkv[i * 3 * d + part * d + o] = w[o * d + i];
                    }
                }
            }
            let mut bias = take(&format!("{p}.self_attn.q_proj.bias"), &[d])?;
            bias.extend(take(&format!("{p}.self_attn.k_proj.bias"), &[d])?);
            bias.extend(take(&format!("{p}.self_attn.v_proj.bias"), &[d])?);
            put(fill, ids.qkv, qkv, bias);
            let out = linear_t(take, &format!("{p}.self_attn.out_proj.weight"), d, d)?;
            let out_b = take(&format!("{p}.self_attn.out_proj.bias"), &[d])?;
            put(fill, ids.out, out, out_b);
            for (norm, hf) in [(ids.ln1, "layer_norm1"), (ids.ln2, "layer_norm2")] {
                fill.push((norm.weight, take(&format!("{p}.{hf}.weight"), &[d])?));
                fill.push((norm.bias, take(&format!("{p}.{hf}.bias"), &[d])?));
            }
            let fc1 = linear_t(take, &format!("{p}.mlp.fc1.weight"), d, ff)?;
            let fc1_b = take(&format!("{p}.mlp.fc1.bias"), &[ff])?;
            put(fill, ids.ff1, fc1, fc1_b);
            let fc2 = linear_t(take, &format!("{p}.mlp.fc2.weight"), ff, d)?;
            let fc2_b = take(&format!("{p}.mlp.fc2.bias"), &[d])?;
            put(fill, ids.ff2, fc2, fc2_b);
            Ok(())
        };
        // Vision tower.
        let (w, p) = (k.vision_width, k.patch);
        let hf_patch = take(
            "vision_model.embeddings.patch_embedding.weight",
            &[w, 3, p, p],
        )?;
        let share = if in_channels == 6 { 0.5 } else { 1.0 };
        let mut patch = vec![0.0; in_channels * p * p * w];
        for ch in 0..in_channels {
            for t in 0..p * p {
                for o in 0..w {
                    patch[(ch * p * p + t) * w + o] =
                        hf_patch[(o * 3 + ch % 3) * p * p + t] * share;
                }
            }
        }
        put(&mut fill, vit.patch, patch, Vec::new());
        fill.push((
            vit.class,
            take("vision_model.embeddings.class_embedding", &[w])?,
        ));
        let positions = (c.image_size / p).pow(2) + 1;
        fill.push((
            vit.position,
            take(
                "vision_model.embeddings.position_embedding.weight",
                &[positions, w],
            )?,
        ));
        for (norm, hf) in [
            (vit.pre_ln, "vision_model.pre_layrnorm"),
            (vit.post_ln, "vision_model.post_layernorm"),
        ] {
            fill.push((norm.weight, take(&format!("{hf}.weight"), &[w])?));
            fill.push((norm.bias, take(&format!("{hf}.bias"), &[w])?));
        }
        for (l, ids) in vit.layers.iter().enumerate() {
            layer(
                &mut take,
                &mut fill,
                &format!("vision_model.encoder.layers.{l}"),
                ids,
                w,
                k.vision_ff,
            )?;
        }
        let proj = linear_t(&mut take, "visual_projection.weight", w, c.embed)?;
        put(&mut fill, vit.proj, proj, Vec::new());
        // Text tower.
        let d = c.d_model;
        let (token, position) = model.text.embeddings();
        fill.push((
            token,
            take(
                "text_model.embeddings.token_embedding.weight",
                &[c.vocab, d],
            )?,
        ));
        fill.push((
            position,
            take(
                "text_model.embeddings.position_embedding.weight",
                &[c.max_len, d],
            )?,
        ));
        for (l, ids) in model.text.layers().iter().enumerate() {
            layer(
                &mut take,
                &mut fill,
                &format!("text_model.encoder.layers.{l}"),
                ids,
                d,
                c.ff,
            )?;
        }
        let ln = model
            .text
            .final_norm()
            .unwrap_or_else(|| unreachable!("a CLIP text tower has a final norm"));
        fill.push((ln.weight, take("text_model.final_layer_norm.weight", &[d])?));
        fill.push((ln.bias, take("text_model.final_layer_norm.bias", &[d])?));
        let proj = linear_t(&mut take, "text_projection.weight", d, c.embed)?;
        put(&mut fill, model.text.proj(), proj, Vec::new());
        let mut filled = vec![false; model.params.len()];
        for (i, values) in fill {
            debug_assert_eq!(
                values.len(),
                model.params[i].data.len(),
                "{}",
                model.params[i].name
            );
            model.params[i].data = values;
            filled[i] = true;
        }
        filled[model.logit_scale] = true;
        if let Some(i) = filled.iter().position(|f| !f) {
            return Err(bad(
                dir,
                format!("nothing in the checkpoint fills {}", model.params[i].name),
            ));
        }
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_precision_converts_exactly() {
        for (h, f) in [
            (0x3c00_u16, 1.0_f32),
            (0xc000, -2.0),
            (0x3555, 0.333_251_95),
            (0x0001, 5.960_464_5e-8),
            (0x0000, 0.0),
            (0x7bff, 65504.0),
        ] {
            assert_eq!(half_to_f32(h).to_bits(), f.to_bits(), "{h:#x}");
        }
        assert!(half_to_f32(0x7c00).is_infinite());
        assert!(half_to_f32(0x7e00).is_nan());
    }
}
