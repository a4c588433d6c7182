//! `grifdata demo`: the whole pipeline on the embedded default: synth (teleop MCAP logs and
//! scripted BridgeData folders from the built-in world) -> ingest -> validate -> split ->
//! augment (offline) -> plan + train + evaluate for every budget (the sweep, GRIF and No
//! Start) -> table, report and plot.

use std::time::Instant;

use anyhow::bail;
use grifdata_format::{Dataset, DatasetSummary};
use grifdata_ingest::{ImageOptions, IngestOptions};

use super::thousands;
use crate::cli::DemoArgs;
use crate::exit::Outcome;
use crate::{output, progress};

/// The demo's data: how many episodes, their camera, the labeled share, the split.
struct Recipe {
    episodes: usize,
    size: (usize, usize),
    labeled_fraction: f64,
    holdout: u64,
    budgets: Vec<u64>,
    /// The world.
    suite: grifdata_sim::Suite,
    /// Skills of the generated tasks (the suite's every skill when empty).
    skills: &'static [&'static str],
    /// The JPEG codecs of the ingest.
    jpeg: grifdata_ingest::JpegPath,
}

impl Recipe {
    /// The skills as the options' names.
    fn skill_names(&self) -> Vec<String> {
        self.skills.iter().map(|s| (*s).to_owned()).collect()
    }
}

/// synth -> ingest -> validate -> augment -> split into `args.out`; returns the dataset's
/// path and how many episodes or messages ingest skipped, or `None` when validation failed.
#[allow(
    clippy::too_many_lines,
    reason = "the pipeline's stages in order, each printing its line"
)]
fn prepare(
    args: &DemoArgs,
    recipe: &Recipe,
    started: Instant,
    quiet: bool,
) -> anyhow::Result<Option<(std::path::PathBuf, u64)>> {
    let (episodes, (width, height), holdout) = (recipe.episodes, recipe.size, recipe.holdout);
    let budgets = recipe.budgets.clone();
    let sources = args.out.join("sources");
    let dataset_path = args.out.join("dataset");
    if (dataset_path.exists() || sources.exists()) && !args.force {
        bail!(
            "{} holds a previous demo; pass --force to replace it or choose another --out",
            args.out.display()
        );
    }
    for old in [
        &sources,
        &dataset_path,
        &args.out.join("sweep"),
        &args.out.join("policy-sweep"),
    ] {
        if old.exists() {
            std::fs::remove_dir_all(old)?;
        }
    }
    std::fs::create_dir_all(&sources)?;

    let mut synth = grifdata_sim::SynthOptions::new(&sources, episodes);
    synth.width = width;
    synth.height = height;
    // Mostly labeled: the trainer aligns labeled pairs only, so the budgets, not the
    // unlabeled share, decide what the sweep shows; 10% unlabeled still exercise their path.
    synth.labeled_fraction = recipe.labeled_fraction;
    synth.camera_hz = 5;
    synth.filter = grifdata_sim::TaskFilter::from_names(recipe.suite, &[], &recipe.skill_names())?;
    let bar = progress::Bar::new("episodes", quiet);
    let facts = grifdata_sim::synth(&synth, &bar)?;
    bar.finish();
    let frames: usize = facts.iter().map(|f| f.camera_frames).sum();
    output::note(&format!(
        "synth: {} episodes ({} MCAP logs, {} BridgeData trajectories), {} camera frames {width}x{height} in {}, {:.1} s",
        facts.len(),
        facts.iter().filter(|f| f.format == "mcap").count(),
        facts.iter().filter(|f| f.format == "bridge_raw").count(),
        thousands(frames as u64),
        sources.display(),
        started.elapsed().as_secs_f64()
    ));

    let ingest_started = Instant::now();
    let options = IngestOptions {
        sources: vec![sources.clone()],
        out: dataset_path.clone(),
        recipe: None,
        fps: 5,
        image: ImageOptions {
            width: 64,
            height: 64,
            jpeg: recipe.jpeg,
            ..ImageOptions::default()
        },
        jobs: std::thread::available_parallelism().map_or(1, usize::from),
        overwrite: false,
        strict: false,
        cameras: Vec::new(),
        shard: None,
    };
    let report = grifdata_ingest::ingest(&options, &grifdata_ingest::Silent)?;
    for problem in &report.problems {
        output::note(&format!("ingest problem: {problem}"));
    }
    output::note(&format!(
        "ingest: {} episodes ({} labeled), {} frames at 5 Hz, 64x64 (the model's input), in {:.1} s",
        report.new_episodes,
        report.labeled,
        thousands(report.new_frames),
        ingest_started.elapsed().as_secs_f64()
    ));
    let validate_started = Instant::now();
    let validation = grifdata_format::validate(&dataset_path)?;
    for problem in &validation.problems {
        output::data_line(&format!("problem: {problem}"));
    }
    if !validation.is_valid() {
        return Ok(None);
    }
    output::note(&format!(
        "validate: valid ({} frames, {} images decoded), {:.1} s",
        validation.frames,
        validation.images,
        validate_started.elapsed().as_secs_f64()
    ));
    let augment_started = Instant::now();
    let options =
        grifdata_augment::AugmentOptions::new(grifdata_augment::Provider::Offline, &dataset_path);
    let augmented = grifdata_augment::augment(&dataset_path, &options, &grifdata_format::Silent)?;
    output::note(&format!(
        "augment (offline): {} paraphrases for {} instructions, {:.1} s",
        augmented
            .results
            .iter()
            .map(|r| r.paraphrases.len())
            .sum::<usize>(),
        augmented.results.len(),
        augment_started.elapsed().as_secs_f64()
    ));
    let split = grifdata_split::SplitOptions {
        holdout: grifdata_split::HoldoutSize::Count(holdout),
        budgets: Some(budgets.clone()),
        seed: 0,
        by: grifdata_split::HoldoutBy::Episode,
    };
    super::split::split_and_print(
        &dataset_path,
        &split,
        grifdata_format::ExistingOutput::Replace,
    )?;
    let summary = DatasetSummary::of(&Dataset::open(&dataset_path)?)?;
    for line in super::info::text_lines(&summary) {
        output::data_line(&line);
    }
    Ok(Some((
        dataset_path,
        report.skipped_episodes + report.skipped_messages + report.skipped_files,
    )))
}

pub fn run(args: &DemoArgs, quiet: bool) -> anyhow::Result<Outcome> {
    if args.policy {
        return policy(args, quiet);
    }
    let started = Instant::now();
    // Sized for the 2-core reference machine: the full demo under 10 minutes after the
    // build, --quick in about a minute (CI runs it).
    // Each cell trains `epochs` epochs over its own pairs (so the top budget gets the most
    // steps), keeps its best checkpoint on a validation share of its labeled episodes and
    // stops early when that stops improving.
    // 1,024 held out (not 256) halves a cell's standard error, so GRIF's lead over No
    // Start at the small budgets can be told from noise; 5,000 episodes leave the top
    // budget its 3,200 labeled training episodes (bench/results/2026-12-21-heldout-1024.md).
    let (episodes, (width, height), holdout, budgets, epochs, min_steps, batch) = if args.quick {
        (300, (96, 72), 48, vec![150, 75], 5, 0, 64)
    } else {
        (
            5000,
            (160, 120),
            1024,
            vec![3200, 1600, 800, 400],
            80,
            300,
            256,
        )
    };
    // The settings the trials on this dataset picked (bench/results/
    // 2026-12-18-train-protocol-trials.md, 2026-12-21-budget-curve.md): 4e-3 lifts the top
    // budget from 36.7% to 51.6%, and smaller budgets do better with less, so a budget B gets
    // 4e-3 x sqrt(B / 3200); 80 epochs (not 50) with the augmentation's ranges 1.5x lift it
    // to 61.7% (validation 70.3% against 61.9% at 1x).
    // No early stopping (patience 0): every cell runs its whole cosine schedule and the
    // validation share picks the checkpoint. With patience 4 the top budget stopped at step
    // 650 of 1,040 (seed 0: 53.6% held out) while the held-out accuracy went on rising to
    // 60-61% at the schedule's end (bench/results/2026-12-25-demo-seeds.md); it costs the
    // demo about 100 s.
    let (val_share, patience, lr) = (0.1, 0, 4e-3);
    let augment_strength = if args.quick { 1.0 } else { 1.5 };
    let recipe = Recipe {
        episodes,
        size: (width, height),
        // Mostly labeled: the trainer aligns labeled pairs only, so the budgets, not the
        // unlabeled share, decide what the sweep shows; 10% unlabeled still exercise their
        // path.
        labeled_fraction: if args.quick { 0.75 } else { 0.9 },
        holdout,
        budgets: budgets.clone(),
        suite: grifdata_sim::Suite::Full,
        skills: &[],
        // The pure-Rust codecs on every build, so the table does not depend on whether
        // the build found libjpeg-turbo (its frames are about a grey level apart, and
        // training amplifies that).
        jpeg: grifdata_ingest::JpegPath::Portable,
    };
    let Some((dataset_path, skipped)) = prepare(args, &recipe, started, quiet)? else {
        return Ok(Outcome::Failed);
    };
    let sweep_dir = args.out.join("sweep");
    let prepared = started.elapsed().as_secs_f64();
    let mut train = grifdata_train::TrainOptions::new(budgets[0]);
    train.epochs = Some(epochs);
    train.min_steps = min_steps;
    train.lr = lr;
    train.validation = val_share;
    train.patience = patience;
    train.batch_size = batch;
    train.augment_strength = augment_strength;
    let command = format!(
        "grifdata demo{} --out {}\n# the sweep step alone, on the dataset the demo wrote:\ngrifdata sweep {} --budgets {} --seeds 1 --epochs {epochs} --min-steps {min_steps} --lr {lr}{} --validation {val_share} --patience {patience} --batch-size {batch}{} --ablations no-start --out {}",
        if args.quick { " --quick" } else { "" },
        args.out.display(),
        dataset_path.display(),
        budgets
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(","),
        if args.quick { "" } else { " --lr-scaling sqrt" },
        if args.quick {
            String::new()
        } else {
            format!(" --augment-strength {augment_strength}")
        },
        sweep_dir.display()
    );
    let options = grifdata_sweep::SweepOptions {
        budgets,
        seeds: 1,
        variants: vec![
            grifdata_sweep::Variant::Grif,
            grifdata_sweep::Variant::NoStart,
        ],
        train,
        out: sweep_dir.clone(),
        command,
        lr_sqrt_scaling: !args.quick,
        pretrain: grifdata_train::PretrainOptions::default(),
    };
    super::sweep::run_sweep(&dataset_path, &options, quiet)?;
    output::data_line(&fingerprint());
    output::note(&format!(
        "demo finished in {:.1} s (data {:.1} s, sweep {:.1} s); the report is {}, the plot {}",
        started.elapsed().as_secs_f64(),
        prepared,
        started.elapsed().as_secs_f64() - prepared,
        sweep_dir.join("report.md").display(),
        sweep_dir.join("sweep.png").display()
    ));
    if skipped > 0 {
        return Ok(Outcome::Partial { skipped });
    }
    Ok(Outcome::Clean)
}

/// What the table depends on besides the code, in one line, so a user whose table differs
/// from the README's can tell why: the seed, the JPEG codecs of the ingest (the pure-Rust
/// ones on every build), the matrix-product kernel `matrixmultiply` picks for this CPU at run
/// time (its AVX-512 and FMA/AVX2 kernels sum in another order, so their last bits differ and
/// training carries that on), and the threads (the trainer's sums are fixed per thread count).
fn fingerprint() -> String {
    format!(
        "fingerprint: seed 0; frames by the pure-Rust JPEG codecs (the same on every build); matrix kernel {}; {} threads",
        gemm_kernel(),
        rayon::current_num_threads()
    )
}

/// The `sgemm` kernel `matrixmultiply` 0.3 selects on this CPU (its own order of checks).
fn gemm_kernel() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512 (this CPU has AVX-512F)";
        }
        if std::arch::is_x86_feature_detected!("fma") && std::arch::is_x86_feature_detected!("avx2")
        {
            return "fma-avx2 (this CPU has no AVX-512F)";
        }
    }
    "another than avx512 / fma-avx2"
}

/// The one skill of the policy demo's world. On the whole world (14 skills) every learned
/// policy stays at the random floor at this CPU budget (ARCHITECTURE.md, "Policy demo");
/// pushing a named object to a named side asks for both halves of instruction following,
/// which object and which way, and is where closed-loop success is measurable.
/// The policy cells' peak learning rate: every closed-loop measurement off the floor
/// (`bench/results/2026-12-21-policy-levers.md`) used it.
const POLICY_LR: f32 = 3e-3;

const POLICY_SKILLS: &[&str] = &["push_to_side"];

/// Episodes of the full policy demo, 13% of them labeled. GCBC on 6,000 episodes of the
/// blocks suite reached 62.5% where 1,500 gave 57.0%
/// (`bench/results/2026-12-25-policy-text-collapse.md`).
const POLICY_EPISODES: usize = 6000;

/// Optimizer steps of a full demo's GRIF or LCBC cell (on aligned, fixed towers).
const POLICY_STEPS: u64 = 1000;

/// Optimizer steps of a full demo's alignment run per budget and seed.
const ALIGN_STEPS: u64 = 500;

/// Optimizer steps of the full demo's GCBC reference: the blocks suite's best goal policy
/// (57.0%, `bench/results/2026-12-25-policy-language-ceiling.md`) trained 3,000.
const POLICY_REFERENCE_STEPS: u64 = 3000;

/// The policy demo's sizes: the data, and what each cell trains and rolls out.
struct PolicyPlan {
    recipe: Recipe,
    /// Optimizer steps of a GRIF or LCBC cell.
    steps: u64,
    /// Optimizer steps of the GCBC reference, trained once on every frame.
    reference_steps: u64,
    batch: usize,
    rollouts: u64,
    /// Seeds at the smallest budget (1 at the others).
    smallest_seeds: u64,
    /// The policy encoder's channels (3 blocks: an 8x8 last map at 64x64).
    channels: Vec<usize>,
    /// Optimizer steps of each alignment run (the Frozen variant's first stage).
    align_steps: u64,
}

/// The policy encoder of every measured run on the blocks suite
/// (`bench/results/2026-12-24-policy-suite-variants.md`): 3 blocks, an 8x8 last map.
const POLICY_CHANNELS: [usize; 3] = [32, 64, 128];

impl PolicyPlan {
    /// Sized for the 2-core reference machine: the full run under an hour, `quick` under
    /// two minutes (CI runs it).
    fn new(quick: bool, suite: grifdata_sim::Suite) -> Self {
        let recipe = |episodes, size, labeled_fraction, holdout, budgets| Recipe {
            episodes,
            size,
            labeled_fraction,
            holdout,
            budgets,
            suite,
            skills: POLICY_SKILLS,
            // The build's fastest codecs, as the README's policy table was made (its
            // rollouts preprocess observations through the same path).
            jpeg: grifdata_ingest::JpegPath::Fastest,
        };
        if quick {
            PolicyPlan {
                recipe: recipe(240, (96, 72), 0.25, 8, vec![30, 15]),
                steps: 30,
                reference_steps: 40,
                batch: 32,
                rollouts: 20,
                smallest_seeds: 2,
                channels: POLICY_CHANNELS.to_vec(),
                align_steps: 20,
            }
        } else {
            PolicyPlan {
                recipe: recipe(POLICY_EPISODES, (160, 120), 0.13, 32, vec![150, 50, 15]),
                steps: POLICY_STEPS,
                reference_steps: POLICY_REFERENCE_STEPS,
                batch: 128,
                rollouts: 200,
                smallest_seeds: 3,
                channels: POLICY_CHANNELS.to_vec(),
                align_steps: ALIGN_STEPS,
            }
        }
    }
}

/// `grifdata demo --policy`: the paper's regime (13% labeled, as BridgeData). GCBC is
/// trained once on every episode (it reads no label) and is the goal-image reference. Per
/// budget and seed, the paper's Frozen variant: the task towers are aligned on the labeled
/// pairs first and kept fixed; GRIF's policy learns from every episode's goal rows
/// (z = h(s0, g)) and the labeled ones' language rows, LCBC's from the language rows alone. Each is rolled out in closed loop beside the
/// oracle goal (GRIF told by image), the scripted expert and random actions.
fn policy(args: &DemoArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let started = Instant::now();
    let suite = args.suite.suite();
    let plan = PolicyPlan::new(args.quick, suite);
    let recipe = &plan.recipe;
    let (steps, rollouts) = (plan.steps, plan.rollouts);
    let Some((dataset_path, skipped)) = prepare(args, recipe, started, quiet)? else {
        return Ok(Outcome::Failed);
    };
    let prepared = started.elapsed().as_secs_f64();
    let out = args.out.join("policy-sweep");
    let mut train =
        grifdata_train::bc::PolicyOptions::new(grifdata_train::bc::PolicyMethod::Grif, 0);
    train.steps = steps;
    train.batch_size = plan.batch;
    train.lr = POLICY_LR;
    train.channels.clone_from(&plan.channels);
    let skills = recipe.skill_names();
    let rollout = grifdata_rollout::RolloutOptions {
        episodes: rollouts,
        camera: (recipe.size.0, recipe.size.1, 90),
        suite,
        skills: skills.clone(),
        examples: true,
        ..grifdata_rollout::RolloutOptions::default()
    };
    let budgets: Vec<String> = recipe.budgets.iter().map(u64::to_string).collect();
    let channels: Vec<String> = plan.channels.iter().map(usize::to_string).collect();
    let command = format!(
        "grifdata demo --policy --suite {}{} --out {}\n# the policy sweep alone, on the dataset the demo wrote:\ngrifdata sweep {} --policy --budgets {} --seeds 1 --smallest-seeds {} --frozen --align-steps {} --reference-steps {} --policy-steps {steps} --policy-lr {POLICY_LR} --policy-channels {} --rollouts {rollouts} --examples --suite {} --skills {} --camera-size {}x{} --out {}",
        suite.name(),
        if args.quick { " --quick" } else { "" },
        args.out.display(),
        dataset_path.display(),
        budgets.join(","),
        plan.smallest_seeds,
        plan.align_steps,
        plan.reference_steps,
        channels.join(","),
        suite.name(),
        skills.join(","),
        recipe.size.0,
        recipe.size.1,
        out.display()
    );
    let options = grifdata_sweep::policy::PolicySweepOptions {
        budgets: recipe.budgets.clone(),
        seeds: 1,
        smallest_seeds: plan.smallest_seeds,
        methods: vec![
            grifdata_train::bc::PolicyMethod::Grif,
            grifdata_train::bc::PolicyMethod::Lcbc,
        ],
        gcbc_reference: true,
        reference_steps: Some(plan.reference_steps),
        grif_from_reference: false,
        align: Some(super::sweep::align_options(
            plan.align_steps,
            if args.quick { 32 } else { 256 },
        )),
        train,
        rollout,
        out: out.clone(),
        command,
    };
    super::sweep::run_policy_sweep(&dataset_path, &options, quiet)?;
    output::note(&format!(
        "demo finished in {:.1} s (data {prepared:.1} s, policies {:.1} s); the report is {}, the plot {}",
        started.elapsed().as_secs_f64(),
        started.elapsed().as_secs_f64() - prepared,
        out.join("policy_report.md").display(),
        out.join("policy.png").display()
    ));
    if skipped > 0 {
        return Ok(Outcome::Partial { skipped });
    }
    Ok(Outcome::Clean)
}
