//! `grifdata sweep`: retrieval accuracy against the number of annotations, as in the GRIF
//! paper's appendix, for GRIF and its ablations, over budgets x seeds. Each cell is one
//! `grifdata train` run in `SWEEP_DIR/cells/{variant}/budget-{B}-seed-{S}/`; a cell with a
//! `cell.json` is finished and skipped on rerun, any other cell directory is cleared and
//! trained again, so an interrupted sweep resumes cleanly. Outputs `results.csv`,
//! `results.json`, `report.md` and `sweep.png` in the sweep folder.

mod chart;
mod plot;
pub mod policy;
mod report;

use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use grifdata_format::Progress;
use grifdata_train::{Metrics, PretrainMetrics, PretrainOptions, TaskInput, TrainOptions};
use serde::{Deserialize, Serialize};

pub use plot::plot;
pub use report::{Summary, lead_lines, markdown_report, summarize, table_lines};

/// What a sweep can go wrong on.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// Training failed.
    #[error(transparent)]
    Train(#[from] grifdata_train::TrainError),
    /// A file operation failed.
    #[error("cannot {action} {path}: {cause}")]
    Io {
        /// What.
        action: &'static str,
        /// Where.
        path: PathBuf,
        /// Why.
        cause: std::io::Error,
    },
    /// The plot could not be drawn.
    #[error("plot {path}: {message}")]
    Plot {
        /// The image.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// Bad options.
    #[error("{0}")]
    Options(String),
    /// A rollout failed.
    #[error(transparent)]
    Rollout(#[from] grifdata_rollout::RolloutError),
    /// The dataset could not be read.
    #[error(transparent)]
    Format(#[from] grifdata_format::FormatError),
    /// No budgets were given and the dataset has no split to take them from.
    #[error("{} has no split to take the budgets from; run `grifdata split` first", .0.display())]
    NoSplit(PathBuf),
}

/// Shorthand.
pub type Result<T, E = SweepError> = std::result::Result<T, E>;

fn io(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> SweepError + use<> {
    let path = path.to_path_buf();
    move |cause| SweepError::Io {
        action,
        path,
        cause,
    }
}

/// A model variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// GRIF: start and goal, paraphrases.
    Grif,
    /// Goal image only (the paper's No Start ablation).
    NoStart,
    /// Original instructions only.
    NoParaphrases,
    /// GRIF with its image tower pretrained self-supervised on every training episode,
    /// labeled or not (`grifdata pretrain`), before the alignment.
    Pretrained,
}

impl Variant {
    /// Name in files and tables.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Variant::Grif => "grif",
            Variant::NoStart => "no-start",
            Variant::NoParaphrases => "no-paraphrases",
            Variant::Pretrained => "pretrained",
        }
    }

    /// Label in the plot and report.
    #[must_use]
    pub fn label(self) -> &'static str {
        match self {
            Variant::Grif => "GRIF",
            Variant::NoStart => "No Start",
            Variant::NoParaphrases => "No Paraphrases",
            Variant::Pretrained => "GRIF + pretrained",
        }
    }
}

/// What to sweep.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// Budgets, in the order to run; empty means the dataset split's budgets.
    pub budgets: Vec<u64>,
    /// Seeds 0..seeds.
    pub seeds: u64,
    /// Variants (GRIF first).
    pub variants: Vec<Variant>,
    /// Training template (budget, seed and variant are set per cell).
    pub train: TrainOptions,
    /// Output folder.
    pub out: PathBuf,
    /// The command line that made the sweep, for the report.
    pub command: String,
    /// Scale each cell's peak learning rate by the square root of its budget over the
    /// largest budget (`train.lr` is the largest budget's): fewer pairs, a gentler rate.
    pub lr_sqrt_scaling: bool,
    /// The pretraining of the `Pretrained` variant's image tower (seed set per seed); run
    /// once per seed into `SWEEP_DIR/pretrain/seed-{S}/` and shared by that seed's cells.
    pub pretrain: PretrainOptions,
}

/// The peak learning rate of a cell at `budget`.
#[must_use]
pub fn cell_lr(o: &SweepOptions, budget: u64) -> f32 {
    let largest = o.budgets.iter().copied().max().unwrap_or(budget).max(1);
    if o.lr_sqrt_scaling && budget < largest {
        #[allow(
            clippy::cast_possible_truncation,
            clippy::cast_precision_loss,
            reason = "a ratio of budgets"
        )]
        let scale = (budget as f64 / largest as f64).sqrt() as f32;
        o.train.lr * scale
    } else {
        o.train.lr
    }
}

/// One finished cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// Budget.
    pub budget: u64,
    /// Seed.
    pub seed: u64,
    /// Variant.
    pub variant: Variant,
    /// Steps.
    pub steps: u64,
    /// Seconds of training and evaluation.
    pub wall_s: f64,
    /// Training pairs.
    pub train_pairs: u64,
    /// The run's metrics.
    pub metrics: Metrics,
}

/// A cell's training progress shown inside the sweep's: stage "cells" keeps the bar, and
/// the cell's own stages, status and lines are labeled with the cell.
struct CellProgress<'a> {
    sweep: &'a dyn Progress,
    label: &'a str,
}

impl Progress for CellProgress<'_> {
    fn stage(&self, name: &str, _total: u64) {
        self.sweep.status(&format!("{}: {name}", self.label));
    }
    fn status(&self, text: &str) {
        self.sweep.status(&format!("{}: {text}", self.label));
    }
    fn line(&self, text: &str) {
        self.sweep.line(&format!("{}: {text}", self.label));
    }
}

/// The cell list in run order.
#[must_use]
pub fn cells(o: &SweepOptions) -> Vec<(u64, u64, Variant)> {
    let mut out = Vec::new();
    for &b in &o.budgets {
        for s in 0..o.seeds {
            for &v in &o.variants {
                out.push((b, s, v));
            }
        }
    }
    out
}

fn cell_dir(out: &Path, budget: u64, seed: u64, v: Variant) -> PathBuf {
    out.join("cells")
        .join(v.name())
        .join(format!("budget-{budget}-seed-{seed}"))
}

/// Runs (or resumes) the sweep on the dataset at `root` and writes its outputs.
pub fn sweep(root: &Path, o: &SweepOptions, progress: &dyn Progress) -> Result<Vec<CellResult>> {
    let split_budgets;
    let o = if o.budgets.is_empty() {
        split_budgets = SweepOptions {
            budgets: grifdata_format::splits::read_splits(root)?
                .ok_or_else(|| SweepError::NoSplit(root.to_path_buf()))?
                .params
                .budgets,
            ..o.clone()
        };
        &split_budgets
    } else {
        o
    };
    if o.budgets.is_empty() || o.seeds == 0 || o.variants.is_empty() {
        return Err(SweepError::Options(
            "a sweep needs at least one budget, one seed and one variant".into(),
        ));
    }
    std::fs::create_dir_all(&o.out).map_err(io("create", &o.out))?;
    let list = cells(o);
    progress.stage("cells", list.len() as u64);
    let mut results = Vec::new();
    for (i, &(budget, seed, variant)) in list.iter().enumerate() {
        let dir = cell_dir(&o.out, budget, seed, variant);
        let done = dir.join("cell.json");
        let label = format!("{} budget {budget} seed {seed}", variant.label());
        if let Ok(text) = std::fs::read_to_string(&done)
            && let Ok(r) = serde_json::from_str::<CellResult>(&text)
        {
            progress.line(&format!(
                "cell {}/{} {label}: finished earlier, skipped",
                i + 1,
                list.len()
            ));
            progress.set_done(i as u64 + 1);
            results.push(r);
            continue;
        }
        progress.set_done(i as u64);
        progress.status(&label);
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io("clear the interrupted cell", &dir))?;
        }
        let mut t = o.train.clone();
        t.budget = budget;
        t.seed = seed;
        t.task_input = if variant == Variant::NoStart {
            TaskInput::G
        } else {
            TaskInput::S0g
        };
        t.paraphrases = variant != Variant::NoParaphrases;
        t.lr = cell_lr(o, budget);
        let cell_progress = CellProgress {
            sweep: progress,
            label: &label,
        };
        if variant == Variant::Pretrained {
            let dir = ensure_pretrained(root, o, seed, &cell_progress)?;
            t.init_image_tower = Some(dir.join("pretrained.safetensors"));
        }
        let started = Instant::now();
        let metrics = grifdata_train::train(root, &dir, &t, false, &cell_progress)?;
        let r = CellResult {
            budget,
            seed,
            variant,
            steps: metrics.steps,
            wall_s: started.elapsed().as_secs_f64(),
            train_pairs: metrics.train_pairs,
            metrics,
        };
        grifdata_train::run::write_json(&done, &r)?;
        results.push(r);
    }
    write_outputs(root, o, &results)?;
    Ok(results)
}

/// Runs (or resumes) the policy sweep on the dataset at `root` (`policy` module) and writes
/// its outputs: `policy_results.json`, `policy_report.md` and `policy.png`.
pub fn policy_sweep(
    root: &Path,
    o: &policy::PolicySweepOptions,
    progress: &dyn Progress,
) -> Result<policy::PolicySweep> {
    let sweep = policy::run_cells(root, o, progress)?;
    plot::plot_policy(&sweep, &o.out.join("policy.png"))?;
    Ok(sweep)
}

/// The pretraining folder of `seed`.
#[must_use]
pub fn pretrain_dir(out: &Path, seed: u64) -> PathBuf {
    out.join("pretrain").join(format!("seed-{seed}"))
}

/// Pretrains the image tower of `seed` once (a folder with `pretrain.json` is finished; any
/// other resumes from its checkpoint) and returns its folder.
fn ensure_pretrained(
    root: &Path,
    o: &SweepOptions,
    seed: u64,
    progress: &dyn Progress,
) -> Result<PathBuf> {
    let dir = pretrain_dir(&o.out, seed);
    let options = PretrainOptions {
        seed,
        task_input: TaskInput::S0g,
        ..o.pretrain.clone()
    };
    let finished = std::fs::read_to_string(dir.join("pretrain.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<PretrainMetrics>(&t).ok())
        .is_some_and(|m| m.options == options);
    if !finished {
        progress.line(&format!(
            "pretraining the image tower of seed {seed} on every training episode ({} steps)",
            options.steps
        ));
        let resume = std::fs::read_to_string(dir.join("config.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<PretrainOptions>(&t).ok())
            .is_some_and(|c| c == options);
        if !resume && dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io("clear the pretraining", &dir))?;
        }
        grifdata_train::pretrain(root, &dir, &options, resume, progress)?;
    }
    Ok(dir)
}

/// The training protocol of every cell, in words, for the report.
#[must_use]
pub fn protocol(t: &TrainOptions) -> String {
    let length = t.epochs.map_or_else(
        || format!("{} steps", t.steps),
        |e| {
            format!(
                "{e} epochs over its own pairs, and at least {} steps (so a larger budget trains more steps)",
                t.min_steps
            )
        },
    );
    let selection = if t.validation > 0.0 {
        format!(
            "{:.0}% of the cell's labeled episodes are held back as its validation set (never the held-out set) and their pairs are not trained on; the cell is validated every epoch (at least every 25 steps), keeps its best checkpoint by validation top-5{}, and the held-out numbers are that checkpoint's",
            100.0 * t.validation,
            if t.patience > 0 {
                format!(
                    ", and stops after {} evaluations without a new best",
                    t.patience
                )
            } else {
                String::new()
            }
        )
    } else {
        "no validation set: the held-out numbers are the last step's".to_owned()
    };
    format!(
        "each cell trains {length} at batch {}, peak learning rate {}, weight decay {}{}, image augmentation {}; {selection}.",
        t.batch_size,
        t.lr,
        t.weight_decay,
        if t.text_dropout > 0.0 {
            format!(", text-tower dropout {}", t.text_dropout)
        } else {
            String::new()
        },
        if t.augment {
            let (area, jitter) = t.augment_ranges();
            format!(
                "on{} (crop area {area:.2}-1, colour jitter up to {:.0}%)",
                if (t.augment_strength - 1.0).abs() < f32::EPSILON {
                    String::new()
                } else {
                    format!(", its ranges scaled {}x", t.augment_strength)
                },
                100.0 * jitter
            )
        } else {
            "off".to_owned()
        }
    )
}

/// Writes `results.csv`, `results.json`, `report.md` and `sweep.png`.
pub fn write_outputs(root: &Path, o: &SweepOptions, results: &[CellResult]) -> Result<()> {
    grifdata_train::run::write_json(&o.out.join("results.json"), &results)?;
    let mut csv = String::from(
        "budget,seed,variant,steps,selected_step,wall_s,train_pairs,heldout_episodes,t2v_top1_256,t2v_top5_256,v2t_top1_256,v2t_top5_256,chance_top1_256,chance_top5_256,t2v_top1_64,t2v_top5_64,v2t_top1_64,v2t_top5_64,chance_top1_64,chance_top5_64,final_loss,temperature\n",
    );
    for r in results {
        let (a, b) = (&r.metrics.retrieval_256, &r.metrics.retrieval_64);
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{:.1},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
            r.budget,
            r.seed,
            r.variant.name(),
            r.steps,
            r.metrics.selected_step,
            r.wall_s,
            r.train_pairs,
            r.metrics.heldout_episodes,
            a.text_to_transition_top1,
            a.text_to_transition_top5,
            a.transition_to_text_top1,
            a.transition_to_text_top5,
            a.chance_top1,
            a.chance_top5,
            b.text_to_transition_top1,
            b.text_to_transition_top5,
            b.transition_to_text_top1,
            b.transition_to_text_top5,
            b.chance_top1,
            b.chance_top5,
            r.metrics.final_loss,
            r.metrics.temperature
        );
    }
    let path = o.out.join("results.csv");
    std::fs::write(&path, csv).map_err(io("write", &path))?;
    let summary = summarize(results);
    let dataset = grifdata_format::Dataset::open(root).map_err(grifdata_train::TrainError::from)?;
    let mut protocol = protocol(&o.train);
    if o.lr_sqrt_scaling {
        let _ = write!(
            protocol,
            " The peak learning rate is the largest budget's; a smaller budget B gets it times sqrt(B / {}) ({}).",
            o.budgets.iter().max().copied().unwrap_or(0),
            o.budgets
                .iter()
                .map(|b| format!("{b}: {:.2e}", cell_lr(o, *b)))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if o.variants.contains(&Variant::Pretrained) {
        let _ = write!(
            protocol,
            " {}: before the alignment, the image tower is pretrained without language on every episode outside the held-out set, labeled or not: {} steps of a two-view contrastive loss (two sub-transitions (s_a, g), (s_b, g) of one episode are positives, the batch's other episodes, mostly of the same scene, negatives{}) at {} episodes a batch, peak learning rate {}, once per seed{}.",
            Variant::Pretrained.label(),
            o.pretrain.steps,
            if o.pretrain.reversed_negatives {
                ", and so is each episode played backwards, (g, s_a)"
            } else {
                ""
            },
            o.pretrain.batch_size,
            o.pretrain.lr,
            pretrain_cost(o)
        );
    }
    let report = markdown_report(&summary, results, &dataset, &protocol, &o.command);
    let path = o.out.join("report.md");
    std::fs::write(&path, report).map_err(io("write", &path))?;
    plot(&summary, &o.out.join("sweep.png"))
}

/// What the pretraining of each seed cost, in words (`""` when no record is readable).
fn pretrain_cost(o: &SweepOptions) -> String {
    let records: Vec<PretrainMetrics> = (0..o.seeds)
        .filter_map(|s| std::fs::read_to_string(pretrain_dir(&o.out, s).join("pretrain.json")).ok())
        .filter_map(|t| serde_json::from_str(&t).ok())
        .collect();
    let Some(first) = records.first() else {
        return String::new();
    };
    let seconds: Vec<String> = records
        .iter()
        .map(|m| format!("{:.0} s", m.train_s))
        .collect();
    format!(
        " ({} episodes, {} of them unlabeled; {} of pretraining per seed)",
        first.episodes,
        first.unlabeled_episodes,
        seconds.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_scaling_gives_the_largest_budget_the_rate_and_smaller_ones_less() {
        let mut train = TrainOptions::new(3200);
        train.lr = 4e-3;
        let mut o = SweepOptions {
            budgets: vec![3200, 800, 400],
            seeds: 1,
            variants: vec![Variant::Grif],
            train,
            out: PathBuf::from("unused"),
            command: String::new(),
            lr_sqrt_scaling: true,
            pretrain: PretrainOptions::default(),
        };
        assert!((cell_lr(&o, 3200) - 4e-3).abs() < 1e-9);
        assert!((cell_lr(&o, 800) - 2e-3).abs() < 1e-7);
        assert!((cell_lr(&o, 400) - 4e-3 * 0.125_f32.sqrt()).abs() < 1e-7);
        o.lr_sqrt_scaling = false;
        assert!((cell_lr(&o, 400) - 4e-3).abs() < 1e-9);
    }
}
