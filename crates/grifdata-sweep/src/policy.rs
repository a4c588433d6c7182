//! `grifdata sweep --policy`: closed-loop success against the number of annotations. Each
//! cell trains a policy (`grifdata train-policy`) for one method, budget and seed in
//! `SWEEP_DIR/policy/{method}/budget-{B}-seed-{S}/` and rolls it out there; GCBC does not
//! read instructions, so it is trained once, at the largest budget, as the goal-image
//! reference. The scripted expert and random actions go through the same harness as the
//! reference levels. A cell with `cell.json` is finished and skipped on rerun; any other
//! cell directory is cleared and run again. Writes `policy_results.json`,
//! `policy_report.md` and `policy.png`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use grifdata_format::Progress;
use grifdata_rollout::{Agent, Failure, Rate, RolloutOptions, RolloutReport, diagnose};
use grifdata_train::TrainOptions;
use grifdata_train::bc::{PolicyMethod, PolicyModel, PolicyOptions};
use serde::{Deserialize, Serialize};

use crate::{CellProgress, Result, SweepError, io};

/// What a policy sweep runs.
#[derive(Debug, Clone)]
pub struct PolicySweepOptions {
    /// Budgets (largest first is the usual order).
    pub budgets: Vec<u64>,
    /// Seeds 0..seeds at every budget.
    pub seeds: u64,
    /// Seeds at the smallest budget, where the intervals matter most (at least `seeds`).
    pub smallest_seeds: u64,
    /// Instruction-following methods (GRIF, LCBC); GCBC is added once as the reference.
    pub methods: Vec<PolicyMethod>,
    /// Also train and roll out GCBC at the largest budget.
    pub gcbc_reference: bool,
    /// Optimizer steps of the GCBC reference (`None`: `train.steps`). GCBC reads every
    /// frame and no label, so it is trained once and may train longer than a cell.
    pub reference_steps: Option<u64>,
    /// GRIF cells start from the GCBC reference of seed 0 (`PolicyOptions::init_run`): the
    /// paper's recipe, the goal policy trained once on every episode, then per budget the
    /// language part and the alignment. Needs `gcbc_reference`.
    pub grif_from_reference: bool,
    /// Policy training template (method, budget and seed are set per cell).
    pub train: PolicyOptions,
    /// The paper's Frozen variant: each budget and seed first trains the task towers by
    /// the alignment alone (a `grifdata train` run of this template on the budget's
    /// labeled pairs, in `policy/align/budget-B-seed-S`), and its GRIF and LCBC cells
    /// start from those towers and keep them fixed (`PolicyOptions::align_run`,
    /// `freeze_towers`). A text tower trained by behaviour cloning alone keeps only what
    /// the policy already uses (on the blocks suite, the direction: its f(l) of two
    /// objects' instructions agree to a cosine of 0.996-1.000), so LCBC gets the same
    /// start. `None`: the towers are trained with the policy (Joint).
    pub align: Option<TrainOptions>,
    /// Rollout options (episodes, horizon, camera).
    pub rollout: RolloutOptions,
    /// Output folder.
    pub out: PathBuf,
    /// The command that reproduces the sweep, for the report.
    pub command: String,
}

/// One finished policy cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyCell {
    /// Method.
    pub method: PolicyMethod,
    /// Budget.
    pub budget: u64,
    /// Seed.
    pub seed: u64,
    /// Closed-loop success.
    pub success: Rate,
    /// Goal-row loss at the end of training.
    pub final_goal_loss: Option<f32>,
    /// Language-row loss at the end of training.
    pub final_language_loss: Option<f32>,
    /// Seconds training and rolling out.
    pub wall_s: f64,
    /// Failed rollouts per class (wrong object, no contact, wrong direction, other).
    #[serde(default)]
    pub failures: BTreeMap<Failure, u64>,
    /// GRIF only: the same policy told the task by its goal tower, z = h(s0, g) with the
    /// expert's final image, on the same evaluation tasks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle_goal: Option<Rate>,
    /// The oracle-goal rollouts' failures per class.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle_goal_failures: Option<BTreeMap<Failure, u64>>,
}

/// `policy_results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicySweep {
    /// Every cell.
    pub cells: Vec<PolicyCell>,
    /// The scripted expert through the harness.
    pub expert: Rate,
    /// Random actions through the harness.
    pub random: Rate,
    /// Rollout episodes per cell.
    pub episodes: u64,
}

fn cell_dir(out: &Path, method: PolicyMethod, budget: u64, seed: u64) -> PathBuf {
    out.join("policy")
        .join(method.name())
        .join(format!("budget-{budget}-seed-{seed}"))
}

/// A reference rollout (expert or random), reused when its `rollouts.json` exists.
fn reference(out: &Path, agent: &Agent, o: &RolloutOptions) -> Result<Rate> {
    let dir = out.join("policy").join("reference").join(agent.name());
    let path = dir.join("rollouts.json");
    let mut o = o.clone();
    if o.examples {
        o.video_dir = Some(dir.join("videos"));
    }
    if let Ok(text) = std::fs::read_to_string(&path)
        && let Ok(r) = serde_json::from_str::<RolloutReport>(&text)
        && r.options == o
    {
        return Ok(r.overall);
    }
    std::fs::create_dir_all(o.video_dir.as_ref().unwrap_or(&dir)).map_err(io("create", &dir))?;
    let r = grifdata_rollout::rollout(agent, &o, &())?;
    grifdata_rollout::write_report(&path, &r)?;
    Ok(r.overall)
}

/// The cells in the order they run: the GCBC reference first (GRIF may start from it),
/// then per budget, largest first as given, its seeds and methods.
fn cell_list(o: &PolicySweepOptions) -> Vec<(PolicyMethod, u64, u64)> {
    let top = o.budgets.iter().copied().max().unwrap_or(0);
    let smallest = o.budgets.iter().copied().min().unwrap_or(0);
    let mut list: Vec<(PolicyMethod, u64, u64)> = Vec::new();
    if o.gcbc_reference {
        list.extend((0..o.seeds).map(|s| (PolicyMethod::Gcbc, top, s)));
    }
    for &b in &o.budgets {
        let seeds = if b == smallest {
            o.seeds.max(o.smallest_seeds)
        } else {
            o.seeds
        };
        for s in 0..seeds {
            for &m in &o.methods {
                list.push((m, b, s));
            }
        }
    }
    list
}

/// Runs (or resumes) the policy sweep's cells on the dataset at `root` and writes
/// `policy_results.json` and `policy_report.md` (`crate::policy_sweep` adds the plot).
pub(crate) fn run_cells(
    root: &Path,
    o: &PolicySweepOptions,
    progress: &dyn Progress,
) -> Result<PolicySweep> {
    if o.budgets.is_empty() || o.seeds == 0 || o.methods.is_empty() {
        return Err(SweepError::Options(
            "a policy sweep needs at least one budget, one seed and one method".into(),
        ));
    }
    if o.grif_from_reference && !o.gcbc_reference {
        return Err(SweepError::Options(
            "GRIF cells that start from the GCBC reference need the GCBC reference".into(),
        ));
    }
    if o.grif_from_reference && o.align.is_some() {
        return Err(SweepError::Options(
            "GRIF cells start either from the GCBC reference or from aligned, fixed towers, not both"
                .into(),
        ));
    }
    std::fs::create_dir_all(&o.out).map_err(io("create", &o.out))?;
    let list = cell_list(o);
    progress.stage("policy cells", list.len() as u64 + 2);
    progress.status("expert and random references");
    let expert = reference(&o.out, &Agent::Expert, &o.rollout)?;
    let random = reference(&o.out, &Agent::Random, &o.rollout)?;
    progress.set_done(2);
    let mut cells = Vec::new();
    for (i, &(method, budget, seed)) in list.iter().enumerate() {
        let dir = cell_dir(&o.out, method, budget, seed);
        let done = dir.join("cell.json");
        let label = format!("{} budget {budget} seed {seed}", method.name());
        if let Ok(text) = std::fs::read_to_string(&done)
            && let Ok(c) = serde_json::from_str::<PolicyCell>(&text)
        {
            progress.line(&format!(
                "policy cell {}/{} {label}: finished earlier, skipped",
                i + 1,
                list.len()
            ));
            cells.push(c);
            progress.set_done(i as u64 + 3);
            continue;
        }
        progress.status(&label);
        if dir.exists() {
            std::fs::remove_dir_all(&dir).map_err(io("clear the interrupted cell", &dir))?;
        }
        let cell = run_cell(
            root,
            o,
            (method, budget, seed),
            &dir,
            &CellProgress {
                sweep: progress,
                label: &label,
            },
        )?;
        grifdata_train::run::write_json(&done, &cell)?;
        let oracle = cell.oracle_goal.map_or_else(String::new, |r| {
            format!(
                "; told by the goal image {:.1}% [{:.1}, {:.1}]",
                100.0 * r.rate,
                100.0 * r.low,
                100.0 * r.high
            )
        });
        progress.line(&format!(
            "policy cell {}/{} {label}: {:.1}% success [{:.1}, {:.1}]{oracle} in {:.0} s; failures: {}",
            i + 1,
            list.len(),
            100.0 * cell.success.rate,
            100.0 * cell.success.low,
            100.0 * cell.success.high,
            cell.wall_s,
            diagnose::summary(&cell.failures)
        ));
        cells.push(cell);
        progress.set_done(i as u64 + 3);
    }
    let sweep = PolicySweep {
        cells,
        expert,
        random,
        episodes: o.rollout.episodes,
    };
    grifdata_train::run::write_json(&o.out.join("policy_results.json"), &sweep)?;
    let report = policy_report(&sweep, o);
    let path = o.out.join("policy_report.md");
    std::fs::write(&path, report).map_err(io("write", &path))?;
    Ok(sweep)
}

/// The aligned towers of `budget` and `seed` (the Frozen variant's first stage), trained
/// unless a finished run is there (its `metrics.json`); an interrupted one is cleared and
/// run again.
fn ensure_aligned(
    root: &Path,
    out: &Path,
    template: &TrainOptions,
    budget: u64,
    seed: u64,
    progress: &dyn Progress,
) -> Result<PathBuf> {
    let dir = out
        .join("policy")
        .join("align")
        .join(format!("budget-{budget}-seed-{seed}"));
    if dir.join("metrics.json").exists() {
        return Ok(dir);
    }
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io("clear the interrupted alignment run", &dir))?;
    }
    let mut t = template.clone();
    t.budget = budget;
    t.seed = seed;
    grifdata_train::train(root, &dir, &t, false, progress)?;
    Ok(dir)
}

/// Trains one cell's policy in `dir` and rolls it out (GRIF also with the oracle goal).
fn run_cell(
    root: &Path,
    o: &PolicySweepOptions,
    (method, budget, seed): (PolicyMethod, u64, u64),
    dir: &Path,
    progress: &dyn Progress,
) -> Result<PolicyCell> {
    let started = Instant::now();
    let mut t = o.train.clone();
    t.method = method;
    t.budget = budget;
    t.seed = seed;
    if method == PolicyMethod::Gcbc {
        t.steps = o.reference_steps.unwrap_or(t.steps);
    } else if method == PolicyMethod::Grif && o.grif_from_reference {
        let top = o.budgets.iter().copied().max().unwrap_or(0);
        t.init_run = Some(cell_dir(&o.out, PolicyMethod::Gcbc, top, 0));
    }
    if method.follows_language()
        && let Some(align) = &o.align
    {
        t.align_run = Some(ensure_aligned(root, &o.out, align, budget, seed, progress)?);
        t.freeze_towers = true;
    }
    let m = grifdata_train::bc::train_policy(root, dir, &t, false, progress)?;
    let model = PolicyModel::load(dir)?;
    let mut rollout = o.rollout.clone();
    if rollout.examples {
        let videos = dir.join("videos");
        std::fs::create_dir_all(&videos).map_err(io("create", &videos))?;
        rollout.video_dir = Some(videos);
    }
    let r = grifdata_rollout::rollout(&Agent::Policy(&model), &rollout, progress)?;
    grifdata_rollout::write_report(&dir.join("rollouts.json"), &r)?;
    let oracle = if method == PolicyMethod::Grif {
        let r = grifdata_rollout::rollout(&Agent::OracleGoal(&model), &rollout, progress)?;
        grifdata_rollout::write_report(&dir.join("rollouts-oracle-goal.json"), &r)?;
        Some(r)
    } else {
        None
    };
    Ok(PolicyCell {
        method,
        budget,
        seed,
        success: r.overall,
        final_goal_loss: m.final_goal_loss,
        final_language_loss: m.final_language_loss,
        wall_s: started.elapsed().as_secs_f64(),
        failures: r.failures.clone(),
        oracle_goal: oracle.as_ref().map(|r| r.overall),
        oracle_goal_failures: oracle.map(|r| r.failures),
    })
}

/// `rates` as one rate (their successes over their episodes), `None` when there are none.
fn pool(rates: impl IntoIterator<Item = Rate>) -> Option<Rate> {
    let (mut k, mut n, mut any) = (0, 0, false);
    for r in rates {
        (k, n, any) = (k + r.successes, n + r.episodes, true);
    }
    any.then(|| Rate::new(k, n))
}

/// The oracle-goal reference of `method`'s cells at `budget`, pooled over seeds.
fn pooled_oracle(s: &PolicySweep, method: PolicyMethod, budget: u64) -> Option<Rate> {
    pool(
        s.cells
            .iter()
            .filter(|c| c.method == method && c.budget == budget)
            .filter_map(|c| c.oracle_goal),
    )
}

/// Failures per class of `method`'s cells at `budget` (the oracle-goal rollouts' with
/// `oracle`), summed over seeds.
fn pooled_failures(
    s: &PolicySweep,
    method: PolicyMethod,
    budget: u64,
    oracle: bool,
) -> Option<BTreeMap<Failure, u64>> {
    let mut total: Option<BTreeMap<Failure, u64>> = None;
    for c in s
        .cells
        .iter()
        .filter(|c| c.method == method && c.budget == budget)
    {
        let counts = if oracle {
            c.oracle_goal_failures.as_ref()
        } else {
            Some(&c.failures)
        };
        if let Some(counts) = counts {
            let t = total.get_or_insert_with(BTreeMap::new);
            for (f, n) in counts {
                *t.entry(*f).or_default() += n;
            }
        }
    }
    total
}

/// Success of `method` at `budget`, pooled over seeds.
pub(crate) fn pooled(s: &PolicySweep, method: PolicyMethod, budget: u64) -> Option<Rate> {
    pool(
        s.cells
            .iter()
            .filter(|c| c.method == method && c.budget == budget)
            .map(|c| c.success),
    )
}

impl PolicySweep {
    /// The instruction-following methods of the cells, in the order they first appear.
    #[must_use]
    pub fn language_methods(&self) -> Vec<PolicyMethod> {
        let mut methods: Vec<PolicyMethod> = Vec::new();
        for c in &self.cells {
            if c.method.follows_language() && !methods.contains(&c.method) {
                methods.push(c.method);
            }
        }
        methods
    }
}

/// Where a budget has several seeds, the table's row pools them; these lines give each
/// seed's own rate, the spread.
fn seed_lines(s: &PolicySweep, budgets: &[u64], methods: &[PolicyMethod]) -> Vec<String> {
    let mut lines = Vec::new();
    for &b in budgets {
        let mut parts = Vec::new();
        for m in methods {
            let seeds: Vec<String> = s
                .cells
                .iter()
                .filter(|c| c.method == *m && c.budget == b)
                .map(|c| format!("{:.1}", 100.0 * c.success.rate))
                .collect();
            if seeds.len() > 1 {
                parts.push(format!("{} {}%", m.name(), seeds.join(" / ")));
            }
        }
        if !parts.is_empty() {
            lines.push(format!(
                "{b:>8}  pooled over seeds; per seed: {}",
                parts.join(", ")
            ));
        }
    }
    lines
}

/// The table: one row per budget, a column per method; the references below.
#[must_use]
pub fn policy_table(s: &PolicySweep) -> Vec<String> {
    let methods = s.language_methods();
    let mut budgets: Vec<u64> = s.cells.iter().map(|c| c.budget).collect();
    budgets.sort_unstable_by(|a, b| b.cmp(a));
    budgets.dedup();
    let cell = |r: Option<Rate>| {
        r.map_or_else(
            || format!("{:>22}", "-"),
            |r| {
                format!(
                    "{:>6.1}% [{:>4.1}, {:>4.1}]",
                    100.0 * r.rate,
                    100.0 * r.low,
                    100.0 * r.high
                )
            },
        )
    };
    let oracle = s.cells.iter().any(|c| c.oracle_goal.is_some());
    let mut head = format!("{:>8}", "budget");
    for m in &methods {
        let _ = write!(head, "  {:>22}", format!("{} success", m.name()));
    }
    if oracle {
        let _ = write!(head, "  {:>22}", "grif told by goal image");
    }
    let mut lines = vec![head];
    for &b in &budgets {
        let mut line = format!("{b:>8}");
        for m in &methods {
            let _ = write!(line, "  {}", cell(pooled(s, *m, b)));
        }
        if oracle {
            let _ = write!(line, "  {}", cell(pooled_oracle(s, PolicyMethod::Grif, b)));
        }
        lines.push(line);
    }
    lines.extend(seed_lines(s, &budgets, &methods));
    let gcbc: Vec<&PolicyCell> = s
        .cells
        .iter()
        .filter(|c| c.method == PolicyMethod::Gcbc)
        .collect();
    if let Some(c) = gcbc.first() {
        lines.push(format!(
            "gcbc (goal images, all frames): {}",
            cell(pooled(s, PolicyMethod::Gcbc, c.budget)).trim_start()
        ));
    }
    lines.push(format!(
        "scripted expert: {}   random actions: {}   ({} rollouts per cell, 95% Wilson intervals)",
        cell(Some(s.expert)).trim_start(),
        cell(Some(s.random)).trim_start(),
        s.episodes
    ));
    lines.push("failures (wrong object / no contact / wrong direction / other):".to_owned());
    let mut rows: Vec<(String, BTreeMap<Failure, u64>)> = Vec::new();
    for &b in &budgets {
        for m in &methods {
            if let Some(f) = pooled_failures(s, *m, b, false) {
                rows.push((format!("{} {b}", m.name()), f));
            }
            if *m == PolicyMethod::Grif
                && let Some(f) = pooled_failures(s, *m, b, true)
            {
                rows.push((format!("grif {b}, goal image"), f));
            }
        }
    }
    if let Some(c) = gcbc.first()
        && let Some(f) = pooled_failures(s, PolicyMethod::Gcbc, c.budget, false)
    {
        rows.push(("gcbc".to_owned(), f));
    }
    for (name, f) in rows {
        let n = |k: Failure| f.get(&k).copied().unwrap_or(0);
        lines.push(format!(
            "  {name:<22} {:>4} / {:>4} / {:>4} / {:>4}",
            n(Failure::WrongObject),
            n(Failure::NoContact),
            n(Failure::WrongDirection),
            n(Failure::Other)
        ));
    }
    lines
}

fn policy_report(s: &PolicySweep, o: &PolicySweepOptions) -> String {
    let mut md = String::from("# Closed-loop success against the number of annotations\n\n");
    let _ = writeln!(
        md,
        "Each cell trains a policy for {} steps (batch {} per part, lr {}, encoder channels \
         {:?}) and rolls it out {} times in the synthetic world (horizon {} ticks, tasks \
         from the world's own sampler on a seed stream no training episode uses).{}{}\n",
        o.train.steps,
        o.train.batch_size,
        o.train.lr,
        o.train.channels,
        o.rollout.episodes,
        o.rollout.horizon,
        o.reference_steps
            .filter(|_| o.gcbc_reference)
            .map_or_else(String::new, |n| format!(
                " The GCBC reference trains {n} steps on every frame."
            )),
        if o.grif_from_reference {
            " GRIF cells start from it (its policy and goal tower) and add the language \
             part and the alignment."
        } else {
            ""
        }
    );
    if o.rollout.examples {
        md.push_str(
            "Each cell's `videos/` folder holds its first success and first failure as \
             GIFs (green frame: success, red: failure).\n\n",
        );
    }
    md.push_str("```\n");
    for l in policy_table(s) {
        md.push_str(&l);
        md.push('\n');
    }
    md.push_str("```\n\n![success vs annotations](policy.png)\n\n");
    md.push_str(
        "\"grif told by goal image\" is the same GRIF policy rolled out with z = h(s0, g), \
         g the expert's final image for the same task, instead of z = f(l): where it is \
         high and GRIF is low, the policy can reach the goal but the words are not \
         grounded. A failure is *wrong object* when another object moved more (over 1 cm) \
         than the one the instruction names, *no contact* when the named object was never \
         pushed or grasped, *wrong direction* when it moved over 1 cm more than 60 degrees \
         off the task's way, and *other* otherwise (touched but not far enough, still \
         held). Every episode's diagnosis is in the cell's `rollouts.json`.\n\nReproduce:\n\n```\n",
    );
    md.push_str(&o.command);
    md.push_str("\n```\n");
    md
}
