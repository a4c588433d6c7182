//! `cargo bench -p grifdata-train --bench policy_step`: one `train-policy --method gcbc`
//! training step (the run's own step, [`goal_step`]: h(s0, g) by the image tower, the
//! policy's forward and backward, the tower's backward, one `AdamW` update) at the blocks
//! suite's configuration, timed on random inputs, with the PyTorch twin
//! (`bench/policy_torch.py`) in the same run when a Python with torch is available
//! (`GRIFDATA_TORCH_PYTHON`, default `target/tmp/torch-venv/bin/python`; install with
//! `bench/setup_torch.sh`). Prints each round's times and the median step-time ratio
//! grifdata / PyTorch.
//!
//! The network is the one `train-policy` builds from `PolicyOptions::new(Gcbc, _)` with
//! `--channels 32,64,128`: 64x64 observations, an 8x8 last map, keypoint readout, chunk 4
//! of 7-D actions (28 outputs), the 7-D end-effector state coded as a run codes it (its
//! three angles as sine and cosine: 10 inputs), `FiLM` by z, batch 128 goal rows, MSE,
//! `AdamW` over the policy and every tower tensor (a GCBC run updates the text tower too,
//! with zero gradients). The towers are grif-small with a 2,000-token vocabulary (the
//! `--vocab` default; a run's tokenizer trained on few instructions has fewer, which only
//! shrinks the embedding the optimizer walks; `GRIFDATA_BENCH_VOCAB` sets it).
//!
//! `GRIFDATA_BENCH_PROFILE=1` also times the step's parts through the public pieces
//! (tower forward, policy forward, policy backward, tower backward, optimizer), on both
//! sides.
#![allow(clippy::print_stdout, clippy::unwrap_used, missing_docs)]

use std::time::Instant;

// The same allocator as the grifdata binary: it keeps freed blocks instead of unmapping them,
// so the per-step buffers do not page-fault every step.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use grifdata_format::rng::Rng;
use grifdata_train::bc::{
    GoalRows, PolicyMethod, PolicyOptions, StateCoding, goal_step, optimized_sizes,
};
use grifdata_train::loss::{normalize_backward, normalize_rows};
use grifdata_train::model::{Model, ModelConfig};
use grifdata_train::optim::{AdamW, OptimConfig};
use grifdata_train::policy::Policy;

mod twin;

use twin::{median, print_ratio, twin_command, twin_round};

/// `mi_option_purge_delay` in mimalloc v3's `mi_option_t`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Components of one action (the end effector's 7).
const ACTION_WIDTH: usize = 7;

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
    let threads: usize = env_or("GRIFDATA_BENCH_THREADS", 2);
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .unwrap();
    // The blocks-suite GCBC run's options.
    let mut o = PolicyOptions::new(PolicyMethod::Gcbc, 0);
    o.channels = vec![32, 64, 128];
    let batch = o.batch_size;
    let vocab: usize = env_or("GRIFDATA_BENCH_VOCAB", o.vocab);
    // The towers and the policy as `train-policy` builds them (bc/train.rs).
    let mut towers = Model::new(ModelConfig::grif_small(vocab, 6), o.seed);
    let names = grifdata_format::end_effector_axis_names();
    let state = StateCoding::new(vec![0.0; names.len()], vec![1.0; names.len()], Some(&names));
    let mut policy = Policy::new(
        o.policy_config(towers.config.embed, ACTION_WIDTH, state.width()),
        o.seed,
    );
    let mut optim = AdamW::new(
        OptimConfig {
            lr: o.lr,
            warmup: (o.steps / 10).clamp(1, 2000),
            steps: o.steps,
            weight_decay: o.weight_decay,
            clip_norm: 1.0,
        },
        &optimized_sizes(&towers, &policy, &o),
    );
    let c = policy.config.clone();
    let side = c.image_size;
    let mut rng = Rng::new(0, 0);
    let mut values = |n: usize, scale: f32| -> Vec<f32> {
        (0..n)
            .map(|_| (rng.unit() as f32 * 2.0 - 1.0) * scale)
            .collect()
    };
    let rows = GoalRows::new(
        values(batch * c.image_channels() * side * side, 1.0),
        values(batch * c.state_dim, 1.5),
        values(batch * c.action_dim, 1.5),
        values(batch * 6 * side * side, 1.0),
        batch,
    );
    let tower_params = towers.parameter_count();
    let policy_params = policy.parameter_count();
    let optimized: usize = optimized_sizes(&towers, &policy, &o).iter().sum();
    println!(
        "policy (gcbc, channels {:?}, {:?} readout, {}x{side}, state {}, actions {} = chunk {} x {ACTION_WIDTH}, hidden {}): {policy_params} parameters; towers (grif-small, vocab {vocab}): {tower_params} parameters, {} in the image tower; {optimized} optimized; batch {batch}, {threads} threads",
        c.channels,
        c.readout,
        side,
        c.state_dim,
        c.action_dim,
        o.chunk,
        c.hidden,
        image_tower_parameters(&towers),
    );
    if std::env::var_os("GRIFDATA_BENCH_PROFILE").is_some() {
        profile(&towers, &policy, &mut optim.clone(), &o, &rows, batch);
    }
    for _ in 0..3 {
        goal_step(&mut towers, &mut policy, &mut optim, &rows, &o);
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let python = std::env::var("GRIFDATA_TORCH_PYTHON").map_or_else(
        |_| root.join("target/tmp/torch-venv/bin/python"),
        std::path::PathBuf::from,
    );
    if !python.exists() {
        println!(
            "PyTorch twin skipped: no {} (run bench/setup_torch.sh, or set GRIFDATA_TORCH_PYTHON)",
            python.display()
        );
    }
    // Rounds alternate grifdata and PyTorch, so that a shared machine's drift hits both;
    // the ratio reported is the median of the per-round ratios.
    let rounds: usize = env_or("GRIFDATA_BENCH_ROUNDS", 3);
    let mut ratios = Vec::new();
    for round in 1..=rounds {
        let mut total = Vec::new();
        let mut loss = 0.0;
        for _ in 0..10 {
            let t = Instant::now();
            (loss, _) = goal_step(&mut towers, &mut policy, &mut optim, &rows, &o);
            total.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let ours = median(total);
        println!(
            "round {round}: grifdata  step {ours:.1} ms; {:.1} steps/s (loss {loss:.3})",
            1e3 / ours
        );
        if !python.exists() {
            continue;
        }
        let mut cmd = twin_command(&python, &root.join("bench/policy_torch.py"), threads, batch);
        cmd.args(["--vocab", &vocab.to_string()]);
        if std::env::var_os("GRIFDATA_BENCH_PROFILE").is_some() && round == 1 {
            cmd.arg("--profile");
        }
        ratios.extend(twin_round(&mut cmd, round, ours));
    }
    print_ratio("policy step", &ratios);
}

/// Parameters of the image tower h (`image.*`).
fn image_tower_parameters(towers: &Model) -> usize {
    towers
        .params
        .iter()
        .filter(|t| t.name.starts_with("image."))
        .map(|t| t.data.len())
        .sum()
}

/// The step's parts, timed one by one through the public pieces `goal_step` is made of
/// (`GRIFDATA_BENCH_PROFILE=1`): medians of 5.
fn profile(
    towers: &Model,
    policy: &Policy,
    optim: &mut AdamW,
    options: &PolicyOptions,
    rows: &GoalRows,
    n: usize,
) {
    let time = |f: &mut dyn FnMut()| {
        let mut v = Vec::new();
        for _ in 0..5 {
            let t = Instant::now();
            f();
            v.push(t.elapsed().as_secs_f64() * 1e3);
        }
        median(v)
    };
    let (obs, states, actions, pairs) = rows.parts();
    let embed = towers.config.embed;
    let tower_forward = time(&mut || {
        std::hint::black_box(towers.image_forward(pairs, n, true));
    });
    let (mut z, tower_cache) = towers.image_forward(pairs, n, true);
    let embeddings = z.clone();
    let norms = normalize_rows(&mut z, embed);
    let policy_forward = time(&mut || {
        std::hint::black_box(policy.forward(obs, &z, states, n, true));
    });
    let (pred, policy_cache) = policy.forward(obs, &z, states, n, true);
    let d_pred: Vec<f32> = pred
        .iter()
        .zip(actions)
        .map(|(p, t)| 2.0 * (p - t) / pred.len() as f32)
        .collect();
    let mut d_z = Vec::new();
    let policy_backward = time(&mut || {
        let mut g = policy.zero_grads();
        d_z = policy.backward(&policy_cache, &d_pred, &mut g);
    });
    normalize_backward(&mut d_z, &embeddings, &norms, embed);
    let tower_backward = time(&mut || {
        let mut g = towers.zero_grads();
        towers.image_backward(&tower_cache, &d_z, &mut g);
    });
    let (mut policy_copy, mut towers_copy) = (policy.clone(), towers.clone());
    let opt = time(&mut || {
        let mut grads = policy_copy.zero_grads();
        let mut decay: Vec<bool> = policy_copy
            .params
            .iter()
            .map(|t| t.shape.len() > 1)
            .collect();
        let mut params: Vec<&mut Vec<f32>> =
            policy_copy.params.iter_mut().map(|t| &mut t.data).collect();
        for (tensor, g) in towers_copy.params.iter_mut().zip(towers.zero_grads()) {
            if options.trains_tower_tensor(&tensor.name) {
                grads.push(g);
                decay.push(tensor.shape.len() > 1);
                params.push(&mut tensor.data);
            }
        }
        std::hint::black_box(optim.step(&mut params, &mut grads, &decay));
    });
    println!(
        "profile: tower forward {tower_forward:.1} ms, policy forward {policy_forward:.1} ms, policy backward {policy_backward:.1} ms, tower backward {tower_backward:.1} ms, optimizer {opt:.1} ms (gradient buffers included); sum {:.1} ms",
        tower_forward + policy_forward + policy_backward + tower_backward + opt
    );
}
