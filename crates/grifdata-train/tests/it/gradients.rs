//! The explicit backward passes against finite differences, on a tiny grif-shaped model,
//! and the loss against a value computed by hand.

#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    clippy::cast_lossless,
    clippy::many_single_char_names,
    clippy::similar_names,
    clippy::too_many_lines,
    clippy::needless_range_loop,
    missing_docs,
    reason = "tests fail loudly on unexpected errors and compare exact values on purpose"
)]

use grifdata_train::loss::info_nce;
use grifdata_train::model::{ClipShape, Dropout, Model, ModelConfig};
use grifdata_train::nn::Activation;

fn tiny(in_channels: usize) -> Model {
    Model::new(
        ModelConfig {
            in_channels,
            image_size: 8,
            channels: vec![4, 8],
            groups: 2,
            vocab: 11,
            max_len: 5,
            d_model: 8,
            heads: 2,
            ff: 12,
            layers: 2,
            embed: 6,
            clip: None,
        },
        7,
    )
}

struct Batch {
    images: Vec<f32>,
    tokens: Vec<u32>,
    lens: Vec<usize>,
    classes: Vec<u32>,
    dropout: Option<Dropout>,
}

fn batch(model: &Model) -> Batch {
    let c = &model.config;
    let n = 5;
    let per = c.in_channels * c.image_size * c.image_size;
    let images = (0..n * per)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    let tokens = (0..n * c.max_len)
        .map(|i| ((i * 31 + 3) % c.vocab) as u32)
        .collect();
    Batch {
        images,
        tokens,
        lens: vec![5, 3, 4, 1, 2],
        classes: vec![0, 1, 0, 2, 3],
        dropout: None,
    }
}

fn loss_and_grads(model: &Model, b: &Batch) -> (f32, Vec<Vec<f32>>) {
    let n = b.lens.len();
    let (img, ic) = model.image_forward(&b.images, n, true);
    let (txt, tc) = model.text_forward_with(&b.tokens, &b.lens, n, true, b.dropout);
    let theta = model.params[model.logit_scale].data[0];
    let out = info_nce(&txt, &img, n, model.config.embed, &b.classes, theta);
    let mut grads = model.zero_grads();
    model.image_backward(&ic, &out.d_image, &mut grads);
    model.text_backward(&tc, &out.d_text, &mut grads);
    grads[model.logit_scale][0] += out.d_theta;
    (out.loss, grads)
}

fn loss_only(model: &Model, b: &Batch) -> f64 {
    let n = b.lens.len();
    let (img, _) = model.image_forward(&b.images, n, false);
    let (txt, _) = model.text_forward_with(&b.tokens, &b.lens, n, false, b.dropout);
    let theta = model.params[model.logit_scale].data[0];
    f64::from(info_nce(&txt, &img, n, model.config.embed, &b.classes, theta).loss)
}

/// A tiny CLIP-shaped model (a vision transformer with 2x2 patches of 4 pixels, causal text tower pooled at the
/// end-of-text id 10) with weights large enough that every path moves the loss.
fn tiny_clip(in_channels: usize) -> Model {
    let mut model = Model::new(
        ModelConfig {
            in_channels,
            image_size: 8,
            channels: Vec::new(),
            groups: 1,
            vocab: 11,
            max_len: 5,
            d_model: 8,
            heads: 2,
            ff: 12,
            layers: 2,
            embed: 6,
            clip: Some(ClipShape {
                vision_width: 8,
                vision_layers: 2,
                vision_heads: 2,
                vision_ff: 12,
                patch: 4,
                vision_act: Activation::QuickGelu,
                text_act: Activation::Gelu,
                eos_token_id: 10,
                pixel_mean: [0.5; 3],
                pixel_std: [0.25; 3],
            }),
        },
        3,
    );
    let mut k = 1_u64;
    for t in &mut model.params {
        if t.name == "logit_scale" || t.name.contains("ln") {
            continue;
        }
        for v in &mut t.data {
            k = k
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            *v = ((k >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.8;
        }
    }
    model
}

fn check(in_channels: usize) {
    check_model(tiny(in_channels));
}

fn check_model(model: Model) {
    check_model_with(model, None);
}

fn check_model_with(mut model: Model, dropout: Option<Dropout>) {
    let b = Batch {
        dropout,
        ..batch(&model)
    };
    let (_, grads) = loss_and_grads(&model, &b);
    let mut worst = 0.0f64;
    for t in 0..model.params.len() {
        let len = model.params[t].data.len();
        let name = model.params[t].name.clone();
        // Every tensor gets a gradient (the token table only on the rows in use).
        assert!(
            grads[t].iter().any(|g| *g != 0.0),
            "{name} received no gradient"
        );
        let picks: Vec<usize> = (0..6).map(|k| (k * 7 + t) * 2_654_435_761 % len).collect();
        for i in picks {
            if name == "text.token.weight" && grads[t][i] == 0.0 {
                continue;
            }
            // Small enough for the curvature of the tiny model, large enough for f32 loss noise.
            let eps = 1e-3f32;
            let orig = model.params[t].data[i];
            model.params[t].data[i] = orig + eps;
            let up = loss_only(&model, &b);
            model.params[t].data[i] = orig - eps;
            let down = loss_only(&model, &b);
            model.params[t].data[i] = orig;
            let numeric = (up - down) / (2.0 * f64::from(eps));
            let analytic = f64::from(grads[t][i]);
            let err = (numeric - analytic).abs() / (numeric.abs().max(analytic.abs()) + 0.02);
            worst = worst.max(err);
            assert!(
                err < 0.05,
                "{name}[{i}]: analytic {analytic}, numeric {numeric}"
            );
        }
    }
    assert!(worst < 0.05);
}

#[test]
fn gradients_match_finite_differences() {
    check(6);
}

#[test]
fn text_dropout_gradients_match_finite_differences() {
    let dropout = Dropout { p: 0.3, seed: 11 };
    // The masks are drawn from the seed: the same seed zeroes the same components (so the
    // finite differences see the function the gradients are of), and they do change the
    // embeddings.
    let model = tiny(6);
    let b = batch(&model);
    let n = b.lens.len();
    let (plain, _) = model.text_forward(&b.tokens, &b.lens, n);
    let (a, _) = model.text_forward_with(&b.tokens, &b.lens, n, false, Some(dropout));
    let (again, _) = model.text_forward_with(&b.tokens, &b.lens, n, false, Some(dropout));
    assert_eq!(a, again);
    assert_ne!(a, plain);
    check_model_with(tiny(6), Some(dropout));
    check_model_with(tiny_clip(6), Some(dropout));
}

#[test]
fn gradients_match_for_the_goal_only_model() {
    check(3);
}

#[test]
fn clip_towers_gradients_match_finite_differences() {
    let model = tiny_clip(6);
    // Rows with and without the end-of-text id: pooled at its first position, else the last.
    let b = batch(&model);
    let has_eos = (0..b.lens.len())
        .filter(|&s| b.tokens[s * 5..s * 5 + b.lens[s]].contains(&10))
        .count();
    assert!(has_eos > 0 && has_eos < b.lens.len(), "{has_eos}");
    check_model(model);
    check_model(tiny_clip(3));
}

#[test]
fn loss_matches_a_hand_computed_value_with_duplicate_instructions() {
    // Unit embeddings, scale 1: similarities [[1, 0, .6], [0, 1, .8], [1, 0, .6]]; texts 0
    // and 2 share an instruction, so each has two positives (transitions 0 and 2).
    let text = [1.0, 0.0, 0.0, 1.0, 1.0, 0.0];
    let image = [1.0, 0.0, 0.0, 1.0, 0.6, 0.8];
    let out = info_nce(&text, &image, 3, 2, &[0, 1, 0], 0.0);
    assert!(
        (f64::from(out.loss) - 0.864_957_089_610_022_5).abs() < 1e-5,
        "{}",
        out.loss
    );
    // The temperature receives a gradient.
    assert!(out.d_theta.abs() > 1e-4, "{}", out.d_theta);
    // Scaling the raw embeddings changes nothing (they are normalized).
    let scaled: Vec<f32> = image.iter().map(|v| v * 3.0).collect();
    let again = info_nce(&text, &scaled, 3, 2, &[0, 1, 0], 0.0);
    assert!((again.loss - out.loss).abs() < 1e-6);
}

/// The image tower batches a chunk's samples into one matrix product per layer; a batch of
/// 40 (chunks of 3, the last one shorter) must give each sample's embedding and the sum of
/// the per-sample gradients, as if every sample went through alone.
#[test]
fn chunked_image_batches_equal_samples_one_at_a_time() {
    let model = tiny(6);
    let c = &model.config;
    let n = 40;
    let per = c.in_channels * c.image_size * c.image_size;
    let images: Vec<f32> = (0..n * per)
        .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
        .collect();
    let d_emb: Vec<f32> = (0..n * c.embed)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let (emb, cache) = model.image_forward(&images, n, true);
    let mut grads = model.zero_grads();
    model.image_backward(&cache, &d_emb, &mut grads);
    let mut want = model.zero_grads();
    for s in 0..n {
        let one = &images[s * per..(s + 1) * per];
        let (e, cache) = model.image_forward(one, 1, true);
        for (a, b) in e.iter().zip(&emb[s * c.embed..(s + 1) * c.embed]) {
            assert!((a - b).abs() < 1e-5, "sample {s}: {a} vs {b}");
        }
        model.image_backward(&cache, &d_emb[s * c.embed..(s + 1) * c.embed], &mut want);
    }
    let mut touched = 0;
    for (t, (g, w)) in grads.iter().zip(&want).enumerate() {
        for (a, b) in g.iter().zip(w) {
            assert!(
                (a - b).abs() <= 1e-4 * b.abs().max(1.0),
                "{}: {a} vs {b}",
                model.params[t].name
            );
        }
        touched += usize::from(w.iter().any(|v| *v != 0.0));
    }
    assert!(touched >= 10, "only {touched} tensors got a gradient");
}

mod policy {
    use grifdata_train::policy::{Policy, PolicyConfig, Readout};

    fn tiny() -> Policy {
        tiny_with(Readout::Flatten)
    }

    fn tiny_with(readout: Readout) -> Policy {
        Policy::new(tiny_config(readout), 3)
    }

    fn tiny_config(readout: Readout) -> PolicyConfig {
        PolicyConfig {
            image_size: 8,
            channels: vec![4, 8],
            groups: 2,
            task_dim: 6,
            hidden: 10,
            action_dim: 7,
            state_dim: 3,
            readout,
            task_scale: 1.7,
            film_identity: false,
            with_start: false,
            coords: false,
        }
    }

    struct Inputs {
        images: Vec<f32>,
        z: Vec<f32>,
        state: Vec<f32>,
        target: Vec<f32>,
        n: usize,
    }

    fn inputs(p: &Policy) -> Inputs {
        let n = 5;
        let per = p.config.image_channels() * p.config.image_size.pow(2);
        Inputs {
            images: (0..n * per)
                .map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0)
                .collect(),
            z: (0..n * p.config.task_dim)
                .map(|i| ((i * 131 % 97) as f32 / 48.0) - 1.0)
                .collect(),
            state: (0..n * 3).map(|i| (i as f32 / 7.0) - 1.0).collect(),
            target: (0..n * p.config.action_dim)
                .map(|i| ((i * 37 % 23) as f32 / 11.0) - 1.0)
                .collect(),
            n,
        }
    }

    /// Mean squared error against the target, in f64.
    fn loss(p: &Policy, x: &Inputs) -> f64 {
        let (out, _) = p.forward(&x.images, &x.z, &x.state, x.n, false);
        out.iter()
            .zip(&x.target)
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum::<f64>()
            / out.len() as f64
    }

    fn numeric(f: &mut dyn FnMut(f32) -> f64, orig: f32) -> f64 {
        let eps = 1e-3f32;
        (f(orig + eps) - f(orig - eps)) / (2.0 * f64::from(eps))
    }

    fn close(name: &str, analytic: f64, numeric: f64) {
        let err = (numeric - analytic).abs() / (numeric.abs().max(analytic.abs()) + 0.02);
        assert!(err < 0.05, "{name}: analytic {analytic}, numeric {numeric}");
    }

    #[test]
    fn policy_gradients_match_finite_differences_for_every_tensor_and_the_task_embedding() {
        check_every_gradient(tiny());
    }

    #[test]
    fn keypoint_readout_gradients_match_finite_differences() {
        check_every_gradient(tiny_with(Readout::Keypoints));
    }

    #[test]
    fn attention_readout_gradients_match_finite_differences() {
        check_every_gradient(tiny_with(Readout::Attention));
    }

    /// The start frame's channels and the coordinate planes enter the first convolution,
    /// whose every weight (those reading the start frame and the planes included) is
    /// checked; after one step away from identity the `FiLM` maps are checked too.
    #[test]
    fn start_frame_and_coordinate_plane_gradients_match_finite_differences() {
        let p = Policy::new(
            PolicyConfig {
                with_start: true,
                coords: true,
                ..tiny_config(Readout::Keypoints)
            },
            3,
        );
        assert_eq!(p.config.in_channels(), 8);
        let conv0 = p
            .params
            .iter()
            .find(|t| t.name == "policy.conv0.weight")
            .unwrap();
        assert_eq!(conv0.shape, vec![4, 8, 3, 3]);
        check_every_gradient(p);
    }

    #[test]
    fn film_at_identity_starts_unconditioned_and_its_gradients_match() {
        let mut p = Policy::new(
            PolicyConfig {
                film_identity: true,
                ..tiny_config(Readout::Keypoints)
            },
            3,
        );
        assert!(
            p.params
                .iter()
                .filter(|t| t.name.starts_with("policy.film"))
                .all(|t| t.data.iter().all(|v| *v == 0.0))
        );
        // Zero maps still learn: their weights get a gradient at the start.
        let x = inputs(&p);
        let (out, cache) = p.forward(&x.images, &x.z, &x.state, x.n, true);
        let d_out: Vec<f32> = out.iter().zip(&x.target).map(|(a, b)| a - b).collect();
        let mut grads = p.zero_grads();
        p.backward(&cache, &d_out, &mut grads);
        drop(cache);
        for (t, g) in p.params.iter().zip(&grads) {
            if t.name.starts_with("policy.film") && t.name.ends_with("weight") {
                assert!(g.iter().any(|v| *v != 0.0), "{} gets no gradient", t.name);
            }
        }
        // A nudge away from zero, so the check also covers z's path through FiLM.
        for t in p
            .params
            .iter_mut()
            .filter(|t| t.name.starts_with("policy.film"))
        {
            for (i, v) in t.data.iter_mut().enumerate() {
                *v = ((i * 31 % 17) as f32 / 17.0 - 0.5) * 0.2;
            }
        }
        check_every_gradient(p);
    }

    fn check_every_gradient(mut p: Policy) {
        let x = inputs(&p);
        let (out, cache) = p.forward(&x.images, &x.z, &x.state, x.n, true);
        let d_out: Vec<f32> = out
            .iter()
            .zip(&x.target)
            .map(|(a, b)| 2.0 * (a - b) / out.len() as f32)
            .collect();
        let mut grads = p.zero_grads();
        let d_z = p.backward(&cache, &d_out, &mut grads);
        drop(cache);
        for t in 0..p.params.len() {
            let name = p.params[t].name.clone();
            assert!(
                grads[t].iter().any(|g| *g != 0.0),
                "{name} received no gradient"
            );
            let len = p.params[t].data.len();
            for k in 0..6 {
                let i = (k * 7 + t) * 2_654_435_761 % len;
                let orig = p.params[t].data[i];
                let n = numeric(
                    &mut |v| {
                        p.params[t].data[i] = v;
                        let l = loss(&p, &x);
                        p.params[t].data[i] = orig;
                        l
                    },
                    orig,
                );
                close(&format!("{name}[{i}]"), f64::from(grads[t][i]), n);
            }
        }
        let mut x = x;
        for i in [0, 5, 11, 17, 23, 29] {
            let orig = x.z[i];
            let n = numeric(
                &mut |v| {
                    x.z[i] = v;
                    let l = loss(&p, &x);
                    x.z[i] = orig;
                    l
                },
                orig,
            );
            close(&format!("z[{i}]"), f64::from(d_z[i]), n);
        }
    }

    #[test]
    fn the_task_embedding_changes_the_action() {
        let p = tiny();
        let x = inputs(&p);
        let (a, _) = p.forward(&x.images, &x.z, &x.state, x.n, false);
        let z: Vec<f32> = x.z.iter().map(|v| -v).collect();
        let (b, _) = p.forward(&x.images, &z, &x.state, x.n, false);
        assert!(a.iter().zip(&b).any(|(u, v)| (u - v).abs() > 1e-4));
    }
}
