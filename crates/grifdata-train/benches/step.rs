//! `cargo bench -p grifdata-train --bench step`: one grif-small training step at batch 256
//! (forward + backward + `AdamW`), timed on random inputs, with the PyTorch twin
//! (`bench/grif_small_torch.py`) in the same run when a Python with torch is available
//! (`GRIFDATA_TORCH_PYTHON`, default `target/tmp/torch-venv/bin/python`; install with
//! `bench/setup_torch.sh`). Prints the step-time ratio grifdata / PyTorch.
//!
//! The text tower computes real tokens only (the twin, like most PyTorch code, computes the
//! padding too); `GRIFDATA_BENCH_FULL_LENGTH=1` gives every instruction 16 tokens, so both do
//! the same arithmetic.
//!
//! `GRIFDATA_BENCH_CLIP_BATCH=N` times instead a `--clip` step with CLIP ViT-B/32's shape
//! (random weights, 224x224, 6 channels, 16 tokens) at batch N.
#![allow(clippy::print_stdout, clippy::unwrap_used, missing_docs)]

use std::time::Instant;

// The same allocator as the grifdata binary: it keeps freed blocks instead of unmapping them,
// so the per-step buffers do not page-fault every step.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use grifdata_format::rng::Rng;
use grifdata_train::model::{ClipShape, Model, ModelConfig};
use grifdata_train::nn::Activation;
use grifdata_train::optim::{AdamW, OptimConfig};
use grifdata_train::step::{StepBatch, train_step};

mod twin;

use twin::{median, print_ratio, twin_command, twin_round};

/// `mi_option_purge_delay` in mimalloc v3's `mi_option_t`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

#[allow(
    clippy::too_many_lines,
    reason = "set-up, then alternating rounds, in order"
)]
fn main() {
    // The binary's allocator setting (src/main.rs), so the step is timed as it runs there.
    // SAFETY: sets one integer option of mimalloc's before any thread starts.
    #[allow(unsafe_code, reason = "mimalloc's option setter is a C function")]
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
    }
    let batch = 256;
    let threads = std::env::var("GRIFDATA_BENCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(2);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .unwrap();
    if let Some(n) = std::env::var("GRIFDATA_BENCH_CLIP_BATCH")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        clip_step(n, threads);
        return;
    }
    let config = ModelConfig::grif_small(2000, 6);
    let mut model = Model::new(config.clone(), 0);
    let sizes: Vec<usize> = model.params.iter().map(|t| t.data.len()).collect();
    let mut optim = AdamW::new(
        OptimConfig {
            lr: 1e-3,
            warmup: 10,
            steps: 1000,
            weight_decay: 0.01,
            clip_norm: 1.0,
        },
        &sizes,
    );
    let mut rng = Rng::new(0, 0);
    let per = 6 * 64 * 64;
    let b = StepBatch {
        images: (0..batch * per)
            .map(|_| rng.unit() as f32 * 2.0 - 1.0)
            .collect(),
        tokens: (0..batch * 16).map(|_| rng.below(2000) as u32).collect(),
        // Instructions of 8-16 tokens, as in the twin; GRIFDATA_BENCH_FULL_LENGTH=1 makes every
        // row 16 tokens, so grifdata (which skips padding rows) does the twin's work exactly.
        lens: (0..batch)
            .map(|_| {
                let n = 8 + rng.below(9) as usize;
                if std::env::var_os("GRIFDATA_BENCH_FULL_LENGTH").is_some() {
                    16
                } else {
                    n
                }
            })
            .collect(),
        classes: (0..batch as u32).map(|i| i / 2).collect(),
        text_dropout: None,
    };
    println!(
        "grif-small: {} parameters, batch {batch}, {threads} threads",
        model.parameter_count()
    );
    if std::env::var_os("GRIFDATA_BENCH_PROFILE").is_some() {
        profile(&model, &b);
    }
    for _ in 0..3 {
        train_step(&mut model, &mut optim, &b);
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = std::env::var("GRIFDATA_TORCH_PYTHON").map_or_else(
        |_| root.join("target/tmp/torch-venv/bin/python"),
        std::path::PathBuf::from,
    );
    if !python.exists() {
        println!(
            "PyTorch twin skipped: no {} (run bench/setup_torch.sh)",
            python.display()
        );
    }
    // Rounds alternate grifdata and PyTorch, so that a shared machine's drift hits both;
    // the ratio reported is the median of the per-round ratios.
    let rounds: usize = std::env::var("GRIFDATA_BENCH_ROUNDS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(3);
    let mut ratios = Vec::new();
    for round in 1..=rounds {
        let (mut total, mut fwd, mut bwd, mut opt) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..10 {
            let t = Instant::now();
            let s = train_step(&mut model, &mut optim, &b);
            total.push(t.elapsed().as_secs_f64() * 1e3);
            fwd.push(s.forward_ms);
            bwd.push(s.backward_ms);
            opt.push(s.optimizer_ms);
        }
        let ours = median(total);
        println!(
            "round {round}: grifdata  step {ours:.1} ms (forward {:.1}, backward {:.1}, optimizer {:.1}); {:.1} steps/s",
            median(fwd),
            median(bwd),
            median(opt),
            1e3 / ours
        );
        if !python.exists() {
            continue;
        }
        let mut cmd = twin_command(
            &python,
            &root.join("bench/grif_small_torch.py"),
            threads,
            batch,
        );
        ratios.extend(twin_round(&mut cmd, round, ours));
    }
    print_ratio("step", &ratios);
}

/// Per-tower timings (`GRIFDATA_BENCH_PROFILE=1`).
#[allow(dead_code)]
pub fn profile(model: &Model, b: &StepBatch) {
    let n = b.len();
    let time = |f: &mut dyn FnMut()| {
        let mut v = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            f();
            v.push(t.elapsed().as_secs_f64() * 1e3);
        }
        median(v)
    };
    let fi = time(&mut || {
        std::hint::black_box(model.image_forward(&b.images, n, true));
    });
    let ft = time(&mut || {
        std::hint::black_box(model.text_forward(&b.tokens, &b.lens, n));
    });
    let (img, ic) = model.image_forward(&b.images, n, true);
    let (txt, tc) = model.text_forward(&b.tokens, &b.lens, n);
    let bi = time(&mut || {
        let mut g = model.zero_grads();
        model.image_backward(&ic, &img, &mut g);
    });
    let bt = time(&mut || {
        let mut g = model.zero_grads();
        model.text_backward(&tc, &txt, &mut g);
    });
    println!(
        "profile: image forward {fi:.1} ms, text forward {ft:.1} ms, image backward {bi:.1} ms, text backward {bt:.1} ms"
    );
}

/// One `--clip` step with ViT-B/32's shape (openai/clip-vit-base-patch32) at batch `n`.
fn clip_step(n: usize, threads: usize) {
    let config = ModelConfig {
        in_channels: 6,
        image_size: 224,
        channels: Vec::new(),
        groups: 1,
        vocab: 49408,
        max_len: 77,
        d_model: 512,
        heads: 8,
        ff: 2048,
        layers: 12,
        embed: 512,
        clip: Some(ClipShape {
            vision_width: 768,
            vision_layers: 12,
            vision_heads: 12,
            vision_ff: 3072,
            patch: 32,
            vision_act: Activation::QuickGelu,
            text_act: Activation::QuickGelu,
            eos_token_id: 49407,
            pixel_mean: [0.5; 3],
            pixel_std: [0.25; 3],
        }),
    };
    let mut model = Model::new(config, 0);
    let sizes: Vec<usize> = model.params.iter().map(|t| t.data.len()).collect();
    let mut optim = AdamW::new(
        OptimConfig {
            lr: 1e-5,
            warmup: 1,
            steps: 100,
            weight_decay: 0.01,
            clip_norm: 1.0,
        },
        &sizes,
    );
    let mut rng = Rng::new(0, 1);
    let b = StepBatch {
        images: (0..n * 6 * 224 * 224)
            .map(|_| rng.unit() as f32 * 2.0 - 1.0)
            .collect(),
        tokens: (0..n * 16)
            .map(|i| {
                if i % 16 == 15 {
                    49407
                } else {
                    rng.below(49000) as u32
                }
            })
            .collect(),
        lens: vec![16; n],
        classes: (0..n as u32).collect(),
        text_dropout: None,
    };
    println!(
        "CLIP ViT-B/32 shape: {} parameters, batch {n}, {threads} threads",
        model.parameter_count()
    );
    let mut times = Vec::new();
    for _ in 0..3 {
        let s = train_step(&mut model, &mut optim, &b);
        times.push((s.forward_ms, s.backward_ms, s.optimizer_ms));
    }
    for (f, bw, o) in &times[1..] {
        println!(
            "clip step {:.0} ms (forward {f:.0}, backward {bw:.0}, optimizer {o:.0}): {:.1} pairs/s",
            f + bw + o,
            n as f64 / ((f + bw + o) / 1e3)
        );
    }
}
