//! `cargo bench -p grifdata-train --bench step`: one grif-small training step at batch 256
//! (forward + backward + `AdamW`), timed on random inputs, with the PyTorch twin
//! (`bench/grif_small_torch.py`) in the same run when a Python with torch is available
//! (`GRIFDATA_TORCH_PYTHON`, default `target/tmp/torch-venv/bin/python`; install with
//! `bench/setup_torch.sh`). Prints the step-time ratio grifdata / PyTorch.
#![allow(clippy::print_stdout, clippy::unwrap_used, missing_docs)]

use std::time::Instant;

// The same allocator as the grifdata binary: it keeps freed blocks instead of unmapping them,
// so the per-step buffers do not page-fault every step.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use grifdata_plan::rng::Rng;
use grifdata_train::model::{Model, ModelConfig};
use grifdata_train::optim::{AdamW, OptimConfig};
use grifdata_train::step::{StepBatch, train_step};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[allow(
    clippy::too_many_lines,
    reason = "set-up, then alternating rounds, in order"
)]
fn main() {
    grifdata_train::keep_freed_memory();
    let batch = 256;
    let threads = std::env::var("GRIFDATA_BENCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(2);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .unwrap();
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
        lens: (0..batch).map(|_| 8 + rng.below(9) as usize).collect(),
        classes: (0..batch as u32).map(|i| i / 2).collect(),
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
        let out = std::process::Command::new(&python)
            .arg(root.join("bench/grif_small_torch.py"))
            .args([
                "--threads",
                &threads.to_string(),
                "--batch",
                &batch.to_string(),
            ])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        for line in text.lines().filter(|l| !l.starts_with("STEP_MS")) {
            println!("round {round}: {line}");
        }
        print!("{}", String::from_utf8_lossy(&out.stderr));
        if let Some(ms) = text
            .lines()
            .find_map(|l| l.strip_prefix("STEP_MS "))
            .and_then(|v| v.trim().parse::<f64>().ok())
        {
            println!("round {round}: ratio {:.2}", ours / ms);
            ratios.push(ours / ms);
        }
    }
    if !ratios.is_empty() {
        println!(
            "ratio grifdata / PyTorch step time: {:.2} (median of {} rounds; <= 1.0 means grifdata is at least as fast)",
            median(ratios.clone()),
            ratios.len()
        );
    }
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
        model.image_forward(&b.images, n, true);
    });
    let ft = time(&mut || {
        model.text_forward(&b.tokens, &b.lens, n);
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
