//! `grifdata train` and `grifdata eval`.

use grifdata_train::eval::Retrieval;
use grifdata_train::{PretrainOptions, TaskInput, TrainOptions};

use crate::cli::{EvalArgs, PretrainArgs, TaskInputArg, TrainArgs};
use crate::exit::Outcome;
use crate::{output, progress};

/// The options of a `grifdata train` command line.
pub fn options(args: &TrainArgs) -> TrainOptions {
    let mut o = TrainOptions::new(args.budget);
    o.seed = args.seed;
    // train's own defaults (600 steps, no floor), then the shared flags over them: an
    // epochs run holds back a validation share unless told otherwise.
    o.validation = if args.training.epochs.is_some() {
        0.1
    } else {
        0.0
    };
    args.training.apply(&mut o);
    o.weight_decay = args.weight_decay;
    o.warmup = args.warmup;
    o.task_input = match args.task_input {
        TaskInputArg::S0g => TaskInput::S0g,
        TaskInputArg::G => TaskInput::G,
    };
    o.paraphrases = !args.no_paraphrases;
    o.augment = !args.no_augment;
    o.clip.clone_from(&args.clip);
    o.eval_every = args.eval_every;
    o.checkpoint_every = args.checkpoint_every;
    o.init_image_tower.clone_from(&args.init_image_tower);
    o.paraphrase_rate = args.paraphrase_rate;
    o
}

/// Prints a retrieval table.
pub fn print_retrieval(label: &str, r: &Retrieval) {
    output::data_line(&format!(
        "{label:<12} batch {:>3} ({} batches, {} rows): text->transition top-1 {:5.1}%  top-5 {:5.1}%  transition->text top-1 {:5.1}%  top-5 {:5.1}%  (chance top-1 {:.1}%, top-5 {:.1}%)",
        r.batch_size,
        r.batches,
        r.rows,
        100.0 * r.text_to_transition_top1,
        100.0 * r.text_to_transition_top5,
        100.0 * r.transition_to_text_top1,
        100.0 * r.transition_to_text_top5,
        100.0 * r.chance_top1,
        100.0 * r.chance_top5
    ));
}

/// Sets the compute threads once per process.
pub fn set_threads(threads: Option<usize>) {
    if let Some(n) = threads {
        // Fails only when the pool already exists, which keeps its size.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global();
    }
}

/// A run directory's refusal with the flags that fix it (train, pretrain and train-policy).
pub fn run_fix(e: grifdata_train::TrainError) -> anyhow::Error {
    match e {
        grifdata_train::TrainError::RunExists { .. } => {
            crate::flags::with_fix(e, "pass --resume to continue it, or choose another --out")
        }
        grifdata_train::TrainError::RunChanged { .. } => crate::flags::with_fix(
            e,
            "resume with the flags it was started with, or choose another --out",
        ),
        other => other.into(),
    }
}

pub fn run(args: &TrainArgs, quiet: bool) -> anyhow::Result<Outcome> {
    set_threads(args.training.threads);
    let o = options(args);
    let out = args.out.clone().unwrap_or_else(|| o.default_run_dir());
    let bar = progress::Bar::new("", quiet);
    let started = std::time::Instant::now();
    let m = grifdata_train::train(&args.dataset, &out, &o, args.resume, &bar).map_err(run_fix)?;
    bar.finish();
    output::note(&format!(
        "trained {} steps on {} pairs (budget {}, {}) in {:.0} s; final loss {:.3}, temperature {:.3}; held-out: {} episodes, {} instructions",
        m.steps,
        m.train_pairs,
        m.budget,
        if o.task_input == TaskInput::G {
            "goal only (No Start)"
        } else {
            "start + goal"
        },
        started.elapsed().as_secs_f64(),
        m.final_loss,
        m.temperature,
        m.heldout_episodes,
        m.heldout_instructions
    ));
    if let Some(v) = m.validation_top5 {
        output::note(&format!(
            "selected the checkpoint of step {} (validation top-5 text->transition {:.1}% on {} episodes of the budget){}; the held-out numbers are that checkpoint's",
            m.selected_step,
            100.0 * v,
            m.validation_episodes,
            if m.stopped_early {
                ", stopped early"
            } else {
                ""
            }
        ));
    }
    print_retrieval("held-out", &m.retrieval_256);
    print_retrieval("held-out", &m.retrieval_64);
    output::note(&format!("metrics: {}", out.join("metrics.json").display()));
    Ok(Outcome::Clean)
}

pub fn eval(args: &EvalArgs) -> anyhow::Result<Outcome> {
    let (r256, r64, _) = grifdata_train::evaluate_run(&args.run_dir, &args.dataset)?;
    if args.json {
        output::json(&serde_json::json!({"retrieval_256": r256, "retrieval_64": r64}))?;
    } else {
        print_retrieval("held-out", &r256);
        print_retrieval("held-out", &r64);
    }
    Ok(Outcome::Clean)
}

pub fn pretrain(args: &PretrainArgs, quiet: bool) -> anyhow::Result<Outcome> {
    set_threads(args.threads);
    let o = PretrainOptions {
        seed: args.seed,
        steps: args.steps,
        batch_size: args.batch_size,
        lr: args.lr,
        weight_decay: args.weight_decay,
        task_input: match args.task_input {
            TaskInputArg::S0g => TaskInput::S0g,
            TaskInputArg::G => TaskInput::G,
        },
        checkpoint_every: args.checkpoint_every,
        reversed_negatives: !args.no_reversed_negatives,
    };
    let bar = progress::Bar::new("", quiet);
    let m = grifdata_train::pretrain(&args.dataset, &args.out, &o, args.resume, &bar)
        .map_err(run_fix)?;
    bar.finish();
    output::note(&format!(
        "pretrained {} steps on {} episodes ({} unlabeled, {} frames) in {:.0} s; final loss {:.3}, the other view is the nearest for {:.0}% of rows",
        o.steps,
        m.episodes,
        m.unlabeled_episodes,
        m.frames,
        m.train_s,
        m.final_loss,
        100.0 * m.final_view_top1
    ));
    output::note(&format!(
        "start an alignment from it: grifdata train {} --budget B --init-image-tower {}",
        args.dataset.display(),
        args.out.join("pretrained.safetensors").display()
    ));
    Ok(Outcome::Clean)
}
