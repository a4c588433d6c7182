//! `--clip`: a tiny randomly initialized CLIP checkpoint in Hugging Face's layout (the real
//! tensor names, `config.json`, a fast `tokenizer.json`), written by the test.
//! - At initialization, h(s, s) of the 6-channel model (patch embedding [W/2; W/2]) equals
//!   the 3-channel CLIP image embedding of s.
//! - Image and text embeddings, and token ids, equal what Hugging Face transformers computes
//!   from the same files (`tests/golden/clip_tiny_hf.json`, made by `tests/golden/clip_reference.py`).
//! - `train --clip` runs end to end, learns, resumes, and `eval` reproduces its metrics.

#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    clippy::cast_lossless,
    clippy::too_many_lines,
    clippy::needless_range_loop,
    clippy::many_single_char_names,
    clippy::doc_markdown,
    missing_docs,
    reason = "tests fail loudly on unexpected errors and compare exact values on purpose"
)]

use crate::common;

use std::collections::HashMap;
use std::path::Path;

use grifdata_train::model::Model;
use grifdata_train::tokenize::TextTokenizer;
use grifdata_train::{TrainOptions, evaluate_run, train};
use safetensors::tensor::{Dtype, TensorView};
use serde_json::json;

const WIDTH: usize = 16;
const TEXT: usize = 16;
const FF: usize = 32;
const PROJ: usize = 8;
const IMAGE: usize = 16;
const PATCH: usize = 8;
const POSITIONS: usize = 12;
const WORDS: [&str; 11] = [
    "paint", "the", "block", "red", "green", "blue", "yellow", "purple", "orange", "white", "black",
];

/// Token ids: `[UNK]` 0, the words 1..=11, start-of-text 12, end-of-text 13 (the largest, as
/// in CLIP's vocabulary).
fn vocab() -> usize {
    WORDS.len() + 3
}

/// Deterministic values in [-scale, scale).
struct Values(u64);

impl Values {
    fn next(&mut self, scale: f32) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale
    }
}

/// Writes a tiny CLIPModel checkpoint directory as `save_pretrained` lays it out.
fn write_tiny_clip(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    let mut v = Values(42);
    let mut add = |name: String, shape: Vec<usize>, kind: &str| {
        let n: usize = shape.iter().product();
        let data = (0..n)
            .map(|_| match kind {
                "ln_w" => 1.0 + v.next(0.2),
                "ln_b" | "bias" => v.next(0.1),
                _ => v.next(0.35),
            })
            .collect();
        tensors.push((name, shape, data));
    };
    let layer = |add: &mut dyn FnMut(String, Vec<usize>, &str), p: &str, d: usize| {
        for proj in ["q_proj", "k_proj", "v_proj", "out_proj"] {
            add(format!("{p}.self_attn.{proj}.weight"), vec![d, d], "w");
            add(format!("{p}.self_attn.{proj}.bias"), vec![d], "bias");
        }
        add(format!("{p}.layer_norm1.weight"), vec![d], "ln_w");
        add(format!("{p}.layer_norm1.bias"), vec![d], "ln_b");
        add(format!("{p}.mlp.fc1.weight"), vec![FF, d], "w");
        add(format!("{p}.mlp.fc1.bias"), vec![FF], "bias");
        add(format!("{p}.mlp.fc2.weight"), vec![d, FF], "w");
        add(format!("{p}.mlp.fc2.bias"), vec![d], "bias");
        add(format!("{p}.layer_norm2.weight"), vec![d], "ln_w");
        add(format!("{p}.layer_norm2.bias"), vec![d], "ln_b");
    };
    let v_ = "vision_model";
    add(
        format!("{v_}.embeddings.patch_embedding.weight"),
        vec![WIDTH, 3, PATCH, PATCH],
        "w",
    );
    add(format!("{v_}.embeddings.class_embedding"), vec![WIDTH], "w");
    let patches = (IMAGE / PATCH).pow(2) + 1;
    add(
        format!("{v_}.embeddings.position_embedding.weight"),
        vec![patches, WIDTH],
        "w",
    );
    add(format!("{v_}.pre_layrnorm.weight"), vec![WIDTH], "ln_w");
    add(format!("{v_}.pre_layrnorm.bias"), vec![WIDTH], "ln_b");
    for l in 0..2 {
        layer(&mut add, &format!("{v_}.encoder.layers.{l}"), WIDTH);
    }
    add(format!("{v_}.post_layernorm.weight"), vec![WIDTH], "ln_w");
    add(format!("{v_}.post_layernorm.bias"), vec![WIDTH], "ln_b");
    add("visual_projection.weight".into(), vec![PROJ, WIDTH], "w");
    let t_ = "text_model";
    add(
        format!("{t_}.embeddings.token_embedding.weight"),
        vec![vocab(), TEXT],
        "w",
    );
    add(
        format!("{t_}.embeddings.position_embedding.weight"),
        vec![POSITIONS, TEXT],
        "w",
    );
    for l in 0..2 {
        layer(&mut add, &format!("{t_}.encoder.layers.{l}"), TEXT);
    }
    add(format!("{t_}.final_layer_norm.weight"), vec![TEXT], "ln_w");
    add(format!("{t_}.final_layer_norm.bias"), vec![TEXT], "ln_b");
    add("text_projection.weight".into(), vec![PROJ, TEXT], "w");
    tensors.push(("logit_scale".into(), vec![], vec![2.659_26]));
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, s, d)| (n, s, d.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let mut views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .collect();
    // An integer buffer, as real checkpoints carry: not a weight, ignored.
    let ids: Vec<u8> = (0..POSITIONS as i64).flat_map(i64::to_le_bytes).collect();
    views.push((
        "text_model.embeddings.position_ids".into(),
        TensorView::new(Dtype::I64, vec![1, POSITIONS], &ids).unwrap(),
    ));
    let meta: HashMap<String, String> = [("format".to_owned(), "pt".to_owned())].into();
    std::fs::write(
        dir.join("model.safetensors"),
        safetensors::tensor::serialize(views, Some(meta)).unwrap(),
    )
    .unwrap();
    let eos = vocab() as u32 - 1;
    let config = json!({
        "architectures": ["CLIPModel"],
        "model_type": "clip",
        "projection_dim": PROJ,
        "logit_scale_init_value": 2.6592,
        "text_config": {
            "hidden_size": TEXT, "intermediate_size": FF, "num_attention_heads": 2,
            "num_hidden_layers": 2, "max_position_embeddings": POSITIONS, "vocab_size": vocab(),
            "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5, "projection_dim": PROJ,
            "bos_token_id": eos - 1, "eos_token_id": eos, "pad_token_id": eos
        },
        "vision_config": {
            "hidden_size": WIDTH, "intermediate_size": FF, "num_attention_heads": 2,
            "num_hidden_layers": 2, "image_size": IMAGE, "patch_size": PATCH,
            "num_channels": 3, "hidden_act": "quick_gelu", "layer_norm_eps": 1e-5,
            "projection_dim": PROJ
        }
    });
    std::fs::write(
        dir.join("config.json"),
        serde_json::to_string_pretty(&config).unwrap(),
    )
    .unwrap();
    let mut words: serde_json::Map<String, serde_json::Value> = serde_json::Map::new();
    words.insert("[UNK]".into(), json!(0));
    for (i, w) in WORDS.iter().enumerate() {
        words.insert((*w).into(), json!(i + 1));
    }
    words.insert("<|startoftext|>".into(), json!(eos - 1));
    words.insert("<|endoftext|>".into(), json!(eos));
    let special = |id: u32, content: &str| {
        json!({"id": id, "content": content, "single_word": false, "lstrip": false,
               "rstrip": false, "normalized": false, "special": true})
    };
    let tokenizer = json!({
        "version": "1.0",
        "truncation": null,
        "padding": null,
        "added_tokens": [special(0, "[UNK]"), special(eos - 1, "<|startoftext|>"), special(eos, "<|endoftext|>")],
        "normalizer": {"type": "Lowercase"},
        "pre_tokenizer": {"type": "Whitespace"},
        "post_processor": {
            "type": "TemplateProcessing",
            "single": [
                {"SpecialToken": {"id": "<|startoftext|>", "type_id": 0}},
                {"Sequence": {"id": "A", "type_id": 0}},
                {"SpecialToken": {"id": "<|endoftext|>", "type_id": 0}}
            ],
            "pair": [
                {"SpecialToken": {"id": "<|startoftext|>", "type_id": 0}},
                {"Sequence": {"id": "A", "type_id": 0}},
                {"Sequence": {"id": "B", "type_id": 0}},
                {"SpecialToken": {"id": "<|endoftext|>", "type_id": 0}}
            ],
            "special_tokens": {
                "<|startoftext|>": {"id": "<|startoftext|>", "ids": [eos - 1], "tokens": ["<|startoftext|>"]},
                "<|endoftext|>": {"id": "<|endoftext|>", "ids": [eos], "tokens": ["<|endoftext|>"]}
            }
        },
        "decoder": null,
        "model": {"type": "WordLevel", "vocab": words, "unk_token": "[UNK]"}
    });
    std::fs::write(
        dir.join("tokenizer.json"),
        serde_json::to_string_pretty(&tokenizer).unwrap(),
    )
    .unwrap();
}

/// The reference pixels (already normalized), `n x 3 x IMAGE x IMAGE`; the same formula is in
/// `tests/golden/clip_reference.py`.
fn pixels(n: usize) -> Vec<f32> {
    (0..n * 3 * IMAGE * IMAGE)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect()
}

/// The reference sentences of `tests/golden/clip_reference.py`.
const SENTENCES: [&str; 3] = [
    "paint the block red",
    "Paint the BLOCK blue",
    "the block the block the block the block the block the block",
];

/// The fixture directory: a temporary one, or `GRIFDATA_CLIP_FIXTURE` to keep it (that is how
/// the golden file is remade: see `tests/golden/clip_reference.py`).
fn fixture() -> (tempfile::TempDir, std::path::PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = std::env::var_os("GRIFDATA_CLIP_FIXTURE")
        .map_or_else(|| tmp.path().join("clip"), std::path::PathBuf::from);
    write_tiny_clip(&dir);
    (tmp, dir)
}

#[test]
fn six_channel_surgery_starts_as_clip_on_the_goal() {
    let (tmp, dir) = fixture();
    let three = Model::from_clip(&dir, 3).unwrap();
    let six = Model::from_clip(&dir, 6).unwrap();
    let n = 3;
    let s = pixels(n);
    let plane = 3 * IMAGE * IMAGE;
    let mut ss = Vec::new();
    for i in 0..n {
        ss.extend_from_slice(&s[i * plane..(i + 1) * plane]);
        ss.extend_from_slice(&s[i * plane..(i + 1) * plane]);
    }
    let (a, _) = three.image_forward(&s, n, false);
    let (b, _) = six.image_forward(&ss, n, false);
    assert_eq!(a.len(), n * PROJ);
    assert!(a.iter().any(|v| v.abs() > 0.1), "{a:?}");
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-5, "h(s, s) {y} vs CLIP(s) {x}");
    }
    // A different start changes the embedding: the start channels are live.
    let mut other = ss.clone();
    for v in &mut other[..plane] {
        *v = -*v;
    }
    let (c, _) = six.image_forward(&other, n, false);
    assert!(
        c[..PROJ]
            .iter()
            .zip(&b[..PROJ])
            .any(|(x, y)| (x - y).abs() > 1e-3),
        "the start image has no effect"
    );
    // Errors name the problem.
    let err = Model::from_clip(&dir.join("nowhere"), 6)
        .unwrap_err()
        .to_string();
    assert!(err.contains("config.json"), "{err}");
    let broken = tmp.path().join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::copy(dir.join("config.json"), broken.join("config.json")).unwrap();
    let err = Model::from_clip(&broken, 6).unwrap_err().to_string();
    assert!(err.contains("model.safetensors"), "{err}");
}

#[test]
fn embeddings_and_tokens_match_hugging_face_transformers() {
    let (_tmp, dir) = fixture();
    let golden: serde_json::Value =
        serde_json::from_str(include_str!("../golden/clip_tiny_hf.json"))
            .expect("tests/golden/clip_tiny_hf.json");
    let model = Model::from_clip(&dir, 3).unwrap();
    let n = 2;
    let (img, _) = model.image_forward(&pixels(n), n, false);
    assert_matches_golden(&img, &golden, "image_embeds");
    let tok = TextTokenizer::load(&dir.join("tokenizer.json"), POSITIONS).unwrap();
    let (mut tokens, mut lens) = (Vec::new(), Vec::new());
    for (s, row) in SENTENCES
        .iter()
        .zip(golden["input_ids"].as_array().unwrap())
    {
        let (ids, len) = tok.encode(s).unwrap();
        let hf: Vec<u32> = row
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        assert_eq!(&ids[..len], &hf[..], "token ids of {s:?}");
        tokens.extend(ids);
        lens.push(len);
    }
    let (txt, _) = model.text_forward_keep(&tokens, &lens, SENTENCES.len(), false);
    assert_matches_golden(&txt, &golden, "text_embeds");
}

/// `got` equals the golden file's rows under `key` within 1e-4 (relative above 1).
fn assert_matches_golden(got: &[f32], golden: &serde_json::Value, key: &str) {
    let want: Vec<f32> = golden[key]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
        })
        .collect();
    assert_eq!(got.len(), want.len(), "{key}");
    for (a, b) in got.iter().zip(&want) {
        assert!(
            (a - b).abs() < 1e-4 * b.abs().max(1.0),
            "{key}: {a} vs transformers {b}"
        );
    }
}

#[test]
fn train_with_clip_learns_resumes_and_evaluates() {
    let (tmp, clip) = fixture();
    let root = tmp.path().join("ds");
    common::colour_dataset(&root);
    let mut o = TrainOptions::new(160);
    o.clip = Some(clip.clone());
    o.steps = 40;
    o.batch_size = 32;
    o.lr = 1e-3;
    o.checkpoint_every = 20;
    let run = tmp.path().join("run");
    let m = train(&root, &run, &o, false, &()).unwrap();
    let r = &m.retrieval_256;
    assert!(m.final_loss.is_finite());
    assert!(
        r.text_to_transition_top1 > r.chance_top1 + 0.3,
        "top-1 {} vs chance {}",
        r.text_to_transition_top1,
        r.chance_top1
    );
    // The run keeps CLIP's tokenizer, and its checkpoint is a CLIP model.
    let saved = TextTokenizer::load(&run.join("tokenizer.json"), POSITIONS).unwrap();
    let original = TextTokenizer::load(&clip.join("tokenizer.json"), POSITIONS).unwrap();
    assert_eq!(
        saved.encode("paint the block red").unwrap(),
        original.encode("paint the block red").unwrap()
    );
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["clip"].as_str(), clip.to_str());
    let (r256, _, _) = evaluate_run(&run, &root).unwrap();
    assert_eq!(r256, m.retrieval_256);
    let again = train(&root, &run, &o, true, &()).unwrap();
    assert_eq!(again.retrieval_256, m.retrieval_256);
}
