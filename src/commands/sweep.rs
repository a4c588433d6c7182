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
    let (cw, ch) = super::policy::parse_wxh("--camera-size", &args.camera_size)?;
    let rollout = grifdata_rollout::RolloutOptions {
        episodes: args.rollouts,
        camera: (cw as usize, ch as usize, 90),
        suite: args.suite.suite(),
        skills: args.skills.clone(),
        scenes: args.scenes.clone(),
        ..grifdata_rollout::RolloutOptions::default()
    };
    let options = grifdata_sweep::policy::PolicySweepOptions {
        budgets,
        seeds: args.seeds,
        methods,
        gcbc_reference: !args.no_gcbc,
        train,
        rollout,
        out,
        command,
    };
    run_policy_sweep(&args.dataset, &options, quiet)?;
    Ok(Outcome::Clean)
}

pub fn run(args: &SweepArgs, quiet: bool) -> anyhow::Result<Outcome> {
    super::train::set_threads(args.threads);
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
    let mut train = TrainOptions::new(budgets.first().copied().unwrap_or(0));
    if let Some(steps) = args.steps {
        train.steps = steps;
    } else {
        train.epochs = Some(args.epochs);
        train.min_steps = args.min_steps;
    }
    train.validation = args.validation;
    train.patience = args.patience;
    train.augment_strength = args.augment_strength;
    train.text_dropout = args.text_dropout;
    train.batch_size = args.batch_size;
    train.lr = args.lr;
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
