//! `grifdata sweep DATASET`.

use std::path::{Path, PathBuf};

use grifdata_sweep::{SweepOptions, Variant, lead_lines, summarize, table_lines};
use grifdata_train::bc::{PolicyMethod, PolicyOptions};
use grifdata_train::{PretrainOptions, TrainOptions};

use crate::cli::{AblationArg, LrScalingArg, SweepArgs};
use crate::exit::Outcome;
use crate::{output, progress};

/// Runs a sweep and prints the table; shared with `grifdata demo`.
pub fn run_sweep(dataset: &Path, options: &SweepOptions, quiet: bool) -> anyhow::Result<()> {
    let bar = progress::Bar::new("cells", quiet);
    let results = grifdata_sweep::sweep(dataset, options, &bar)?;
    bar.finish();
    let summary = summarize(&results);
    for line in table_lines(&summary) {
        output::data_line(&line);
    }
    for line in lead_lines(&summary) {
        output::note(&line);
    }
    output::note(&format!(
        "sweep: {} cells; report {}, plot {}, results {}",
        results.len(),
        options.out.join("report.md").display(),
        options.out.join("sweep.png").display(),
        options.out.join("results.csv").display()
    ));
    Ok(())
}

/// Runs a policy sweep and prints its table; shared with `grifdata demo --policy`.
pub fn run_policy_sweep(
    dataset: &Path,
    options: &grifdata_sweep::policy::PolicySweepOptions,
    quiet: bool,
) -> anyhow::Result<grifdata_sweep::policy::PolicySweep> {
    let bar = progress::Bar::new("cells", quiet);
    let result = grifdata_sweep::policy_sweep(dataset, options, &bar)?;
    bar.finish();
    for line in grifdata_sweep::policy::policy_table(&result) {
        output::data_line(&line);
    }
    output::note(&format!(
        "policy sweep: {} cells; report {}, plot {}, results {}",
        result.cells.len(),
        options.out.join("policy_report.md").display(),
        options.out.join("policy.png").display(),
        options.out.join("policy_results.json").display()
    ));
    Ok(result)
}

fn policy(args: &SweepArgs, out: PathBuf, command: String, quiet: bool) -> anyhow::Result<Outcome> {
    let budgets = match &args.budgets {
        Some(b) => b.clone(),
        None => {
            grifdata_format::splits::read_splits(&args.dataset)?
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "{} has no split to take the budgets from; run `grifdata split` first or pass --budgets",
                        args.dataset.display()
                    )
                })?
                .params
                .budgets
        }
    };
    let mut methods: Vec<PolicyMethod> = Vec::new();
    for m in &args.methods {
        let m = super::policy::method(*m);
        if m != PolicyMethod::Gcbc && !methods.contains(&m) {
            methods.push(m);
        }
    }
    let mut train = PolicyOptions::new(PolicyMethod::Grif, 0);
    train.steps = args.policy_steps;
    train.lr = args.policy_lr;
    train.channels.clone_from(&args.policy_channels);
    let (cw, ch) = super::policy::parse_wxh("--camera-size", &args.camera_size)?;
    let rollout = grifdata_rollout::RolloutOptions {
        episodes: args.rollouts,
        camera: (cw as usize, ch as usize, 90),
        suite: args.suite.suite(),
        skills: args.skills.clone(),
        scenes: args.scenes.clone(),
        examples: args.examples,
        ..grifdata_rollout::RolloutOptions::default()
    };
    let options = grifdata_sweep::policy::PolicySweepOptions {
        budgets,
        seeds: args.seeds,
        smallest_seeds: args.smallest_seeds.unwrap_or(args.seeds),
        methods,
        gcbc_reference: !args.no_gcbc,
        reference_steps: args.reference_steps,
        grif_from_reference: args.grif_from_gcbc,
        align: args
            .frozen
            .then(|| align_options(args.align_steps, TrainOptions::new(0).batch_size)),
        train,
        rollout,
        out,
        command,
    };
    run_policy_sweep(&args.dataset, &options, quiet)?;
    Ok(Outcome::Clean)
}

/// The Frozen variant's alignment runs: `grifdata train`'s defaults for `steps` steps of
/// `batch` pairs.
pub fn align_options(steps: u64, batch: usize) -> TrainOptions {
    let mut t = TrainOptions::new(0);
    t.steps = steps;
    t.batch_size = batch;
    t
}

/// The options of every cell before its budget and seed: the sweep's own defaults (50 epochs
/// a cell with a floor of 300 steps, unless --steps asks for the fixed-length protocol; a
/// validation share of 0.1), then the shared training flags over them.
pub fn train_options(args: &SweepArgs, budget: u64) -> TrainOptions {
    let mut train = TrainOptions::new(budget);
    if args.training.steps.is_none() {
        train.epochs = Some(50);
        train.min_steps = 300;
    }
    train.validation = 0.1;
    args.training.apply(&mut train);
    train
}

pub fn run(args: &SweepArgs, quiet: bool) -> anyhow::Result<Outcome> {
    super::train::set_threads(args.training.threads);
    let budgets = args.budgets.clone().unwrap_or_default();
    let mut variants = vec![Variant::Grif];
    for a in &args.ablations {
        let v = match a {
            AblationArg::NoStart => Variant::NoStart,
            AblationArg::NoParaphrases => Variant::NoParaphrases,
            AblationArg::Pretrained => Variant::Pretrained,
        };
        if !variants.contains(&v) {
            variants.push(v);
        }
    }
    let name = args
        .dataset
        .file_name()
        .map_or_else(|| "dataset".into(), |n| n.to_string_lossy().into_owned());
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("sweeps").join(name));
    let train = train_options(args, budgets.first().copied().unwrap_or(0));
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    if args.policy {
        return policy(args, out, command, quiet);
    }
    let options = SweepOptions {
        budgets,
        seeds: args.seeds,
        variants,
        train,
        out,
        command,
        lr_sqrt_scaling: args.lr_scaling == LrScalingArg::Sqrt,
        pretrain: PretrainOptions {
            steps: args.pretrain_steps,
            lr: args.pretrain_lr,
            ..PretrainOptions::default()
        },
    };
    run_sweep(&args.dataset, &options, quiet)?;
    Ok(Outcome::Clean)
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use crate::cli::{Cli, Command};

    fn parse(line: &str) -> Command {
        Cli::try_parse_from(line.split_whitespace())
            .unwrap_or_else(|e| panic!("{line}: {e}"))
            .command
    }

    /// (steps, epochs, `min_steps`, validation, patience, batch, lr, augmentation, dropout).
    type Seen = (u64, Option<u32>, u64, f64, u64, usize, f32, f32, f32);

    fn seen(o: &grifdata_train::TrainOptions) -> Seen {
        (
            o.steps,
            o.epochs,
            o.min_steps,
            o.validation,
            o.patience,
            o.batch_size,
            o.lr,
            o.augment_strength,
            o.text_dropout,
        )
    }

    fn train(line: &str) -> Seen {
        let Command::Train(args) = parse(line) else {
            panic!("{line} is not train")
        };
        seen(&super::super::train::options(&args))
    }

    fn sweep(line: &str) -> Seen {
        let Command::Sweep(args) = parse(line) else {
            panic!("{line} is not sweep")
        };
        seen(&super::train_options(&args, 3200))
    }

    #[test]
    fn the_shared_training_flags_keep_each_commands_defaults() {
        // train: 600 fixed steps, no floor, no validation; with --epochs a 0.1 share.
        assert_eq!(
            train("grifdata train d --budget 100"),
            (600, None, 0, 0.0, 5, 256, 1e-3, 1.0, 0.0)
        );
        assert_eq!(
            train("grifdata train d --budget 100 --epochs 80"),
            (600, Some(80), 0, 0.1, 5, 256, 1e-3, 1.0, 0.0)
        );
        // sweep: 50 epochs, a floor of 300, a 0.1 share; --steps is the fixed-length
        // protocol, with no floor.
        assert_eq!(
            sweep("grifdata sweep d"),
            (600, Some(50), 300, 0.1, 5, 256, 1e-3, 1.0, 0.0)
        );
        assert_eq!(
            sweep("grifdata sweep d --steps 400"),
            (400, None, 0, 0.1, 5, 256, 1e-3, 1.0, 0.0)
        );
        // A flag given is the same flag in both commands.
        let given = "--epochs 80 --min-steps 300 --lr 0.004 --validation 0.2 --patience 0 --batch-size 128 --augment-strength 1.5 --text-dropout 0.1";
        let want = (600, Some(80), 300, 0.2, 0, 128, 4e-3, 1.5, 0.1);
        assert_eq!(
            train(&format!("grifdata train d --budget 100 {given}")),
            want
        );
        assert_eq!(sweep(&format!("grifdata sweep d {given}")), want);
    }

    #[test]
    fn the_floor_needs_epochs_and_steps_exclude_epochs() {
        for line in [
            "grifdata train d --budget 100 --min-steps 300",
            "grifdata sweep d --min-steps 300",
            "grifdata train d --budget 100 --steps 10 --epochs 5",
            "grifdata sweep d --steps 10 --epochs 5",
        ] {
            assert!(
                Cli::try_parse_from(line.split_whitespace()).is_err(),
                "{line} parsed"
            );
        }
    }
}
