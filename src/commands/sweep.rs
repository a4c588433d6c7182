//! `grifdata sweep DATASET`.

use std::path::{Path, PathBuf};

use anyhow::bail;
use grifdata_sweep::{SweepOptions, SweepProgress, Variant, summarize, table_lines};
use grifdata_train::{TrainOptions, TrainProgress};
use indicatif::ProgressBar;

use crate::cli::{AblationArg, SweepArgs};
use crate::exit::Outcome;
use crate::{output, progress};

pub(crate) struct Bars {
    pub bar: ProgressBar,
}

impl TrainProgress for Bars {
    fn phase(&self, message: &str) {
        self.bar.set_message(message.to_owned());
    }
    fn frames(&self, _: u64, _: u64) {}
    fn step(&self, step: u64, total: u64, loss: f32, _: f32, samples_per_s: f64) {
        self.bar.set_message(format!(
            "step {step}/{total} loss {loss:.3} {samples_per_s:.0} samples/s"
        ));
    }
    fn eval(&self, _: u64, _: f64) {}
}

impl SweepProgress for Bars {
    fn cell(&self, index: usize, total: usize, label: &str, skipped: bool) {
        self.bar.set_length(total as u64);
        self.bar.set_position(index as u64 + u64::from(skipped));
        if skipped {
            self.bar.println(format!(
                "cell {}/{total} {label}: finished earlier, skipped",
                index + 1
            ));
        } else {
            self.bar.set_message(label.to_owned());
        }
    }
    fn train(&self) -> &dyn TrainProgress {
        self
    }
}

/// Runs a sweep and prints the table; shared with `grifdata demo`.
pub fn run_sweep(dataset: &Path, options: &SweepOptions, quiet: bool) -> anyhow::Result<()> {
    let bars = Bars {
        bar: progress::bar(1, "cells", quiet),
    };
    let results = grifdata_sweep::sweep(dataset, options, &bars)?;
    bars.bar.finish_and_clear();
    for line in table_lines(&summarize(&results)) {
        output::data_line(&line);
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

pub fn run(args: &SweepArgs, quiet: bool) -> anyhow::Result<Outcome> {
    super::train::set_threads(args.threads);
    let budgets = match &args.budgets {
        Some(b) => b.clone(),
        None => match grifdata_format::splits::read_splits(&args.dataset)? {
            Some(split) => split.params.budgets,
            None => bail!(
                "{} has no split; run `grifdata split` first",
                args.dataset.display()
            ),
        },
    };
    let mut variants = vec![Variant::Grif];
    for a in &args.ablations {
        let v = match a {
            AblationArg::NoStart => Variant::NoStart,
            AblationArg::NoParaphrases => Variant::NoParaphrases,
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
    let mut train = TrainOptions::new(budgets[0]);
    train.steps = args.steps;
    train.batch_size = args.batch_size;
    train.lr = args.lr;
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    let options = SweepOptions {
        budgets,
        seeds: args.seeds,
        variants,
        train,
        out,
        command,
    };
    run_sweep(&args.dataset, &options, quiet)?;
    Ok(Outcome::Clean)
}
