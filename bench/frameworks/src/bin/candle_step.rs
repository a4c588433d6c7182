//! grif-small in candle: the same model, batch and step as
//! `crates/grifdata-train/benches/step.rs` and `bench/grif_small_torch.py` (654,385
//! parameters), timed per step. Layer norm and softmax are written with differentiable tensor
//! ops: candle's fused `ops::layer_norm` and `softmax_last_dim` pass no gradient back
//! (bench/results/2026-12-15-frameworks.md), and the step checks that every parameter received one.
//!
//! usage: candle_step THREADS   (set RAYON_NUM_THREADS=THREADS too)

use std::time::Instant;

use candle_core::{D, DType, Device, Result, Tensor, Var};
use candle_nn::{
    AdamW, Conv2d, Conv2dConfig, Embedding, GroupNorm, Linear, Module, Optimizer, ParamsAdamW,
    VarBuilder, VarMap,
};

const BATCH: usize = 256;
const L: usize = 16;
const D_MODEL: usize = 128;
const HEADS: usize = 4;
const VOCAB: usize = 2000;

struct Layer {
    ln1: (Tensor, Tensor),
    qkv: Linear,
    out: Linear,
    ln2: (Tensor, Tensor),
    ff1: Linear,
    ff2: Linear,
}

struct GrifSmall {
    convs: Vec<(Conv2d, GroupNorm)>,
    image_proj: Linear,
    token: Embedding,
    position: Tensor,
    layers: Vec<Layer>,
    text_proj: Linear,
    logit_scale: Tensor,
}

fn layer_norm_params(vb: &VarBuilder, d: usize) -> Result<(Tensor, Tensor)> {
    Ok((
        vb.get_with_hints(d, "weight", candle_nn::Init::Const(1.0))?,
        vb.get_with_hints(d, "bias", candle_nn::Init::Const(0.0))?,
    ))
}

/// Layer norm from differentiable ops.
fn layer_norm(x: &Tensor, (w, b): &(Tensor, Tensor)) -> Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?
        .broadcast_mul(w)?
        .broadcast_add(b)
}

impl GrifSmall {
    fn new(vb: &VarBuilder) -> Result<Self> {
        let mut convs = Vec::new();
        let mut cin = 6;
        for (i, cout) in [16, 32, 64, 128].into_iter().enumerate() {
            let cfg = Conv2dConfig {
                padding: 1,
                stride: 2,
                ..Default::default()
            };
            let conv = candle_nn::conv2d(cin, cout, 3, cfg, vb.pp(format!("conv{i}")))?;
            let norm = candle_nn::group_norm(8, cout, 1e-5, vb.pp(format!("norm{i}")))?;
            convs.push((conv, norm));
            cin = cout;
        }
        let mut layers = Vec::new();
        for l in 0..2 {
            let p = vb.pp(format!("layer{l}"));
            layers.push(Layer {
                ln1: layer_norm_params(&p.pp("ln1"), D_MODEL)?,
                qkv: candle_nn::linear(D_MODEL, 3 * D_MODEL, p.pp("qkv"))?,
                out: candle_nn::linear(D_MODEL, D_MODEL, p.pp("out"))?,
                ln2: layer_norm_params(&p.pp("ln2"), D_MODEL)?,
                ff1: candle_nn::linear(D_MODEL, 256, p.pp("ff1"))?,
                ff2: candle_nn::linear(256, D_MODEL, p.pp("ff2"))?,
            });
        }
        Ok(GrifSmall {
            convs,
            image_proj: candle_nn::linear(128, 128, vb.pp("image_proj"))?,
            token: candle_nn::embedding(VOCAB, D_MODEL, vb.pp("token"))?,
            position: vb.get_with_hints(
                (L, D_MODEL),
                "position",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            layers,
            text_proj: candle_nn::linear(D_MODEL, 128, vb.pp("text_proj"))?,
            logit_scale: vb.get_with_hints(
                1,
                "logit_scale",
                candle_nn::Init::Const((1.0f64 / 0.07).ln()),
            )?,
        })
    }

    fn image(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        for (conv, norm) in &self.convs {
            x = norm.forward(&conv.forward(&x)?)?.relu()?;
        }
        self.image_proj.forward(&x.mean((2, 3))?)
    }

    /// `tokens` `B x L`, `key_mask` `B x 1 x 1 x L` (0 or -1e9), `pool` `B x L x 1` (1 / len
    /// on real tokens).
    fn text(&self, tokens: &Tensor, key_mask: &Tensor, pool: &Tensor) -> Result<Tensor> {
        let mut x = self.token.forward(tokens)?.broadcast_add(&self.position)?;
        let dh = D_MODEL / HEADS;
        for layer in &self.layers {
            let h = layer_norm(&x, &layer.ln1)?;
            let qkv = layer
                .qkv
                .forward(&h)?
                .reshape((BATCH, L, 3, HEADS, dh))?
                .permute((2, 0, 3, 1, 4))?;
            let (q, k, v) = (
                qkv.get(0)?.contiguous()?,
                qkv.get(1)?.contiguous()?,
                qkv.get(2)?.contiguous()?,
            );
            let scores = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?.broadcast_add(key_mask)?;
            // Softmax from differentiable ops (the fused one passes no gradient).
            let e = scores.exp()?;
            let p = e.broadcast_div(&e.sum_keepdim(D::Minus1)?)?;
            let a = p
                .matmul(&v)?
                .transpose(1, 2)?
                .reshape((BATCH, L, D_MODEL))?;
            x = (x + layer.out.forward(&a)?)?;
            let h = layer_norm(&x, &layer.ln2)?;
            x = (x + layer.ff2.forward(&layer.ff1.forward(&h)?.gelu()?)?)?;
        }
        self.text_proj.forward(&x.broadcast_mul(pool)?.sum(1)?)
    }
}

fn normalize(x: &Tensor) -> Result<Tensor> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(1)?.sqrt()?)
}

/// Symmetric multi-positive InfoNCE; `neg` is 0 on positives and -1e9 elsewhere. Logits are
/// bounded by the clipped scale, so log-sum-exp needs no shift.
fn info_nce(text: &Tensor, image: &Tensor, neg: &Tensor, logit_scale: &Tensor) -> Result<Tensor> {
    let logits = normalize(text)?
        .matmul(&normalize(image)?.t()?)?
        .broadcast_mul(&logit_scale.exp()?)?;
    let lse = |x: &Tensor, dim: usize| x.exp()?.sum(dim)?.log();
    let masked = (&logits + neg)?;
    let t = (lse(&logits, 1)? - lse(&masked, 1)?)?.mean_all()?;
    let i = (lse(&logits, 0)? - lse(&masked, 0)?)?.mean_all()?;
    (t + i)? / 2.0
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn main() -> Result<()> {
    let threads: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(2);
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let model = GrifSmall::new(&vb)?;
    let vars: Vec<Var> = varmap.all_vars();
    let params: usize = vars.iter().map(|v| v.elem_count()).sum();
    let mut opt = AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: 1e-3,
            weight_decay: 0.01,
            ..Default::default()
        },
    )?;
    let mut rng = Rng(1);
    let images: Vec<f32> = (0..BATCH * 6 * 64 * 64)
        .map(|_| rng.unit() * 2.0 - 1.0)
        .collect();
    let images = Tensor::from_vec(images, (BATCH, 6, 64, 64), &dev)?;
    let tokens: Vec<u32> = (0..BATCH * L)
        .map(|_| (rng.next() % VOCAB as u64) as u32)
        .collect();
    let tokens = Tensor::from_vec(tokens, (BATCH, L), &dev)?;
    let lens: Vec<usize> = (0..BATCH).map(|_| 8 + (rng.next() % 9) as usize).collect();
    let mut key_mask = vec![0.0f32; BATCH * L];
    let mut pool = vec![0.0f32; BATCH * L];
    for (s, &n) in lens.iter().enumerate() {
        for t in 0..L {
            if t < n {
                pool[s * L + t] = 1.0 / n as f32;
            } else {
                key_mask[s * L + t] = -1e9;
            }
        }
    }
    let key_mask = Tensor::from_vec(key_mask, (BATCH, 1, 1, L), &dev)?;
    let pool = Tensor::from_vec(pool, (BATCH, L, 1), &dev)?;
    // Pairs 2i and 2i+1 share an instruction, as in the grifdata benchmark.
    let mut neg = vec![-1e9f32; BATCH * BATCH];
    for i in 0..BATCH {
        for j in 0..BATCH {
            if i / 2 == j / 2 {
                neg[i * BATCH + j] = 0.0;
            }
        }
    }
    let neg = Tensor::from_vec(neg, (BATCH, BATCH), &dev)?;
    println!("candle 0.11.1 grif-small: {params} parameters, batch {BATCH}, {threads} threads");
    let (mut fw, mut bw, mut st) = (Vec::new(), Vec::new(), Vec::new());
    for step in 0..8 {
        let t0 = Instant::now();
        let loss = info_nce(
            &model.text(&tokens, &key_mask, &pool)?,
            &model.image(&images)?,
            &neg,
            &model.logit_scale,
        )?;
        let _ = loss.to_scalar::<f32>()?;
        let t1 = Instant::now();
        let grads = loss.backward()?;
        let t2 = Instant::now();
        if step == 0 {
            let missing = vars
                .iter()
                .filter(|v| {
                    grads.get(v.as_tensor()).is_none_or(|g| {
                        g.abs()
                            .and_then(|a| a.sum_all())
                            .and_then(|s| s.to_scalar::<f32>())
                            .map_or(true, |s| s == 0.0)
                    })
                })
                .count();
            println!("tensors without a gradient: {missing} of {}", vars.len());
        }
        opt.step(&grads)?;
        let t3 = Instant::now();
        if step >= 2 {
            fw.push((t1 - t0).as_secs_f64() * 1e3);
            bw.push((t2 - t1).as_secs_f64() * 1e3);
            st.push((t3 - t0).as_secs_f64() * 1e3);
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "candle step {:.0} ms (forward {:.0}, backward {:.0}), median of {} steps, {threads} threads",
        median(st.clone()),
        median(fw),
        median(bw),
        st.len()
    );
    Ok(())
}
