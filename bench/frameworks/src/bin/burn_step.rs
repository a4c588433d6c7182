//! grif-small in burn (Flex CPU backend with autodiff): the same model, batch and step as
//! `crates/grifdata-train/benches/step.rs` and `bench/grif_small_torch.py`, timed per step.
//!
//! usage: burn_step THREADS   (set RAYON_NUM_THREADS=THREADS too)

use std::time::Instant;

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    Embedding, EmbeddingConfig, GroupNorm, GroupNormConfig, LayerNorm, LayerNormConfig, Linear,
    LinearConfig, PaddingConfig2d,
};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::activation::{gelu, relu, softmax};
use burn::tensor::{Device, Int, Tensor, TensorData};

const BATCH: usize = 256;
const L: usize = 16;
const D_MODEL: usize = 128;
const HEADS: usize = 4;
const VOCAB: usize = 2000;

#[derive(Module, Debug)]
struct Layer {
    ln1: LayerNorm,
    qkv: Linear,
    out: Linear,
    ln2: LayerNorm,
    ff1: Linear,
    ff2: Linear,
}

#[derive(Module, Debug)]
struct GrifSmall {
    convs: Vec<Conv2d>,
    norms: Vec<GroupNorm>,
    image_proj: Linear,
    token: Embedding,
    position: Param<Tensor<2>>,
    layers: Vec<Layer>,
    text_proj: Linear,
    logit_scale: Param<Tensor<1>>,
}

impl GrifSmall {
    fn new(device: &Device) -> Self {
        let mut convs = Vec::new();
        let mut norms = Vec::new();
        let mut cin = 6;
        for cout in [16, 32, 64, 128] {
            convs.push(
                Conv2dConfig::new([cin, cout], [3, 3])
                    .with_stride([2, 2])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device),
            );
            norms.push(GroupNormConfig::new(8, cout).init(device));
            cin = cout;
        }
        let layers = (0..2)
            .map(|_| Layer {
                ln1: LayerNormConfig::new(D_MODEL).init(device),
                qkv: LinearConfig::new(D_MODEL, 3 * D_MODEL).init(device),
                out: LinearConfig::new(D_MODEL, D_MODEL).init(device),
                ln2: LayerNormConfig::new(D_MODEL).init(device),
                ff1: LinearConfig::new(D_MODEL, 256).init(device),
                ff2: LinearConfig::new(256, D_MODEL).init(device),
            })
            .collect();
        GrifSmall {
            convs,
            norms,
            image_proj: LinearConfig::new(128, 128).init(device),
            token: EmbeddingConfig::new(VOCAB, D_MODEL).init(device),
            position: Param::from_tensor(Tensor::zeros([L, D_MODEL], device)),
            layers,
            text_proj: LinearConfig::new(D_MODEL, 128).init(device),
            logit_scale: Param::from_tensor(Tensor::from_floats([(1.0f32 / 0.07).ln()], device)),
        }
    }

    fn image(&self, x: Tensor<4>) -> Tensor<2> {
        let mut x = x;
        for (conv, norm) in self.convs.iter().zip(&self.norms) {
            x = relu(norm.forward(conv.forward(x)));
        }
        let [b, c, _, _] = x.dims();
        self.image_proj
            .forward(x.reshape([b, c, 16]).mean_dim(2).reshape([b, c]))
    }

    fn text(&self, tokens: Tensor<2, Int>, key_mask: Tensor<4>, pool: Tensor<3>) -> Tensor<2> {
        let mut x = self.token.forward(tokens) + self.position.val().unsqueeze::<3>();
        let dh = D_MODEL / HEADS;
        for layer in &self.layers {
            let h = layer.ln1.forward(x.clone());
            let qkv = layer
                .qkv
                .forward(h)
                .reshape([BATCH, L, 3, HEADS, dh])
                .permute([2, 0, 3, 1, 4]);
            let q = qkv.clone().narrow(0, 0, 1).reshape([BATCH, HEADS, L, dh]);
            let k = qkv.clone().narrow(0, 1, 1).reshape([BATCH, HEADS, L, dh]);
            let v = qkv.narrow(0, 2, 1).reshape([BATCH, HEADS, L, dh]);
            let scores = q.matmul(k.swap_dims(2, 3)) / (dh as f32).sqrt() + key_mask.clone();
            let a = softmax(scores, 3)
                .matmul(v)
                .swap_dims(1, 2)
                .reshape([BATCH, L, D_MODEL]);
            x = x + layer.out.forward(a);
            let h = layer.ln2.forward(x.clone());
            x = x + layer.ff2.forward(gelu(layer.ff1.forward(h)));
        }
        self.text_proj
            .forward((x * pool).sum_dim(1).reshape([BATCH, D_MODEL]))
    }
}

fn normalize(x: Tensor<2>) -> Tensor<2> {
    let n = x.clone().powf_scalar(2.0).sum_dim(1).sqrt();
    x / n
}

fn info_nce(text: Tensor<2>, image: Tensor<2>, neg: Tensor<2>, scale: Tensor<1>) -> Tensor<1> {
    let logits =
        normalize(text).matmul(normalize(image).transpose()) * scale.exp().unsqueeze::<2>();
    let masked = logits.clone() + neg;
    let lse = |x: Tensor<2>, dim: usize| x.exp().sum_dim(dim).log();
    let t = (lse(logits.clone(), 1) - lse(masked.clone(), 1)).mean();
    let i = (lse(logits, 0) - lse(masked, 0)).mean();
    (t + i) / 2.0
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

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(2);
    let device = Device::flex().autodiff();
    let mut model = GrifSmall::new(&device);
    let params = model.num_params();
    let mut optim = AdamWConfig::new().with_weight_decay(0.01).init();
    let mut rng = Rng(1);
    let images: Vec<f32> = (0..BATCH * 6 * 64 * 64)
        .map(|_| rng.unit() * 2.0 - 1.0)
        .collect();
    let images = Tensor::<4>::from_data(TensorData::new(images, [BATCH, 6, 64, 64]), &device);
    let tokens: Vec<i64> = (0..BATCH * L)
        .map(|_| (rng.next() % VOCAB as u64) as i64)
        .collect();
    let tokens = Tensor::<2, Int>::from_data(TensorData::new(tokens, [BATCH, L]), &device);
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
    let key_mask = Tensor::<4>::from_data(TensorData::new(key_mask, [BATCH, 1, 1, L]), &device);
    let pool = Tensor::<3>::from_data(TensorData::new(pool, [BATCH, L, 1]), &device);
    let mut neg = vec![-1e9f32; BATCH * BATCH];
    for i in 0..BATCH {
        for j in 0..BATCH {
            if i / 2 == j / 2 {
                neg[i * BATCH + j] = 0.0;
            }
        }
    }
    let neg = Tensor::<2>::from_data(TensorData::new(neg, [BATCH, BATCH]), &device);
    println!(
        "burn 0.22 (Flex + autodiff) grif-small: {params} parameters, batch {BATCH}, {threads} threads"
    );
    let (mut fw, mut bw, mut st) = (Vec::new(), Vec::new(), Vec::new());
    for step in 0..6 {
        let t0 = Instant::now();
        let loss = info_nce(
            model.text(tokens.clone(), key_mask.clone(), pool.clone()),
            model.image(images.clone()),
            neg.clone(),
            model.logit_scale.val(),
        );
        let _: f32 = loss.clone().into_scalar();
        let t1 = Instant::now();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        let t2 = Instant::now();
        if step == 0 {
            println!("parameter tensors with a gradient: {}", grads.len());
        }
        model = optim.step(1e-3, model, grads);
        let _: f32 = model.logit_scale.val().into_scalar();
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
        "burn step {:.0} ms (forward {:.0}, backward {:.0}), median of {} steps, {threads} threads",
        median(st.clone()),
        median(fw),
        median(bw),
        st.len()
    );
}
