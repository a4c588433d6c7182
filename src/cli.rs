//! Command-line definition. Each subcommand's logic lives in `commands/<verb>.rs`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

/// grifdata turns robot trajectories (ROS 2 MCAP logs, `BridgeData` raw folders, a built-in
/// synthetic world) into one LeRobot v3.0-compatible dataset and trains GRIF's task
/// alignment on it.
///
/// Exit codes: 0 ok, 1 error, 2 usage, 3 finished but skipped records.
#[derive(Debug, Parser)]
#[command(name = "grifdata", version, propagate_version = true)]
pub struct Cli {
    /// Hide progress bars (also `GRIFDATA_QUIET=1`).
    #[arg(long, short, global = true, env = "GRIFDATA_QUIET", value_parser = clap::builder::FalseyValueParser::new())]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

/// The verbs.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write source files from the built-in synthetic tabletop world (no download needed).
    ///
    /// 24 scenes (kitchen, sink, tabletop), 60+ object kinds, 14 skills, a software
    /// renderer. Teleop-like and play episodes become ROS 2 MCAP logs (`CompressedImage`
    /// camera, `JointState`, `PoseStamped`, `TwistStamped`, gripper command, instruction when
    /// labeled); scripted ones a BridgeData raw tree with numpy pickles. Ingest the folder
    /// with `grifdata ingest DIR --out DATASET`. Deterministic from --seed.
    Synth(SynthArgs),
    /// Turn ROS 2 MCAP logs and BridgeData raw folders into a dataset (or append to one).
    ///
    /// SOURCE may be .mcap files, directories of them, ROS 2 bag folders in the sqlite3
    /// storage (metadata.yaml + .db3), or BridgeData raw roots, mixed. Each MCAP file or bag
    /// folder is one episode unless the recipe names a boundary topic or metadata records. Without --config, the topic mapping is inferred from the message types
    /// (images are cameras, the end-effector pose plus a gripper scalar is the state; the
    /// action is a recorded command when there is one: a Float64/Float32MultiArray named
    /// like action/command/cmd, else a Twist command plus the gripper command, else joint
    /// commands; only without any are actions state deltas) and printed; --print-config
    /// writes it out as a recipe to edit (examples in datasets/). Instructions come from a
    /// String topic, MCAP metadata (`language_instruction`, `instruction`, `task`, ...) or a
    /// `{stem}.lang.txt` file; the run says which.
    ///
    /// Alignment: ticks every 1/fps s from the first camera frame; each stream contributes
    /// its latest sample at or before the tick (zero-order hold); a camera or state sample
    /// older than `max_staleness_s` (0.5 s) fails the episode as a dropout.
    ///
    /// Rerunning does no work for sources already in the dataset (same content hash); new
    /// sources are appended. The run is one transaction: if it is killed, the dataset is as
    /// before and a rerun gives the same result as an uninterrupted run. Skipped episodes
    /// or messages are listed and the run exits 3 (--strict: exit 1, nothing written).
    Ingest(IngestArgs),
    /// Join datasets into one: episodes re-indexed, tasks unified, statistics exact.
    ///
    /// Episodes follow the inputs' order, then each input's order; the shards of one
    /// sharded ingest (`ingest --shard I/N`) go back into the order of the run's sources, so
    /// merging every shard gives the bytes of an unsharded ingest. Frames are copied as
    /// stored. A source that an earlier input already holds (same content hash) is kept
    /// once and reported. Inputs with other cameras, image sizes, fps or state/action
    /// components are refused by name. Splits, plans and paraphrases are not carried over:
    /// run `grifdata split` on the result. One transaction: killed, --out is as before.
    Merge(MergeArgs),
    /// Choose the held-out evaluation set and nested annotation budgets.
    ///
    /// Writes meta/grif/splits.parquet (per episode: labeled, train / heldout, one column per
    /// budget) and a summary in the manifest. Only labeled episodes are held out, the same
    /// set for every budget; budgets count labeled training episodes and are nested (the
    /// 100 set is inside the 300 set ...). A labeled episode outside a budget is treated as
    /// unlabeled for it. Assignment hashes the stable episode id with --seed, so it is
    /// reproducible and appended episodes leave existing ones where they are. Prints how
    /// many held-out instructions also occur in training.
    Split(SplitArgs),
    /// Write 5 paraphrases per unique instruction (offline lexicon or an LLM API).
    ///
    /// One request set per unique instruction, not per episode. Replies are parsed from
    /// whatever list format the model uses, validated (not empty, not the original, no
    /// duplicates, sane length, no control characters) and topped up in further rounds when
    /// short. Every finished instruction is cached at once (keyed by provider, host, model,
    /// prompt hash, instruction, n, temperature), so a rerun or a resumed run sends nothing
    /// for it. Writes meta/grif/paraphrases.parquet. Exits 3 when an instruction ends short
    /// or a cap stopped the run; what was done is kept.
    ///
    /// The API key comes from `OPENAI_API_KEY` or `GRIFDATA_LLM_API_KEY`, never from a flag.
    /// Servers: OpenAI (default --base-url), vLLM (<http://HOST:8000/v1>), llama.cpp server
    /// (<http://HOST:8080/v1>), Ollama (<http://HOST:11434/v1>).
    Augment(AugmentArgs),
    /// Precompute GRIF's seeded contrastive batches and hindsight goals for one budget.
    ///
    /// Writes meta/grif/plans/budget-{B}-seed-{S}/: pairs.parquet (first frame, final frame,
    /// task of every labeled training episode of the budget), batches.parquet (per epoch,
    /// every pair exactly once; each batch is half fully shuffled and half scene-grouped,
    /// --scenes-per-group scenes interleaved, so same-scene hard negatives share batches;
    /// `positive_class` marks pairs sharing an instruction), goals.parquet (a goal frame for
    /// every training frame; the paper's rule: labeled episodes keep their final frame,
    /// unlabeled ones use it half the time and a uniformly drawn later frame otherwise),
    /// episodes.parquet and plan.json (parameters, counts, batch statistics, fingerprint).
    ///
    /// Same dataset, split, parameters and seed give byte-identical files. A plan stays
    /// valid when episodes are appended, and is refused as stale when its episodes or
    /// their split assignment change. `grifdata train` makes the plan itself when missing.
    Plan(PlanArgs),
    /// Train GRIF's task alignment (grif-small, CPU) on a budget's labeled episodes and report
    /// held-out retrieval accuracy.
    ///
    /// Uses the budget's plan (made when missing), trains a `WordPiece` tokenizer on the
    /// training instructions and their paraphrases, decodes the planned frames once on all
    /// cores, and builds augmented batches (random resized crop 0.8-1 and colour jitter, the
    /// same for start and goal; a random paraphrase per labeled sample) on a prefetch thread.
    /// Loss: symmetric multi-positive `InfoNCE` (pairs sharing an instruction are positives)
    /// with a learnable temperature (init 0.07, clipped to [0.01, 100]); `AdamW` with warmup and
    /// cosine decay; gradient clipping at norm 1. Writes to `RUN_DIR`: config.json,
    /// tokenizer.json, checkpoint.safetensors (with optimizer state; --resume continues),
    /// log.jsonl (one line per step), evals.jsonl, metrics.json (top-1 / top-5 retrieval both
    /// directions in batches of 256 and 64, chance, per scene) and run.json (timings).
    /// Same seed and thread count give the same metrics.json.
    Train(TrainArgs),
    /// Pretrain the transition tower h(s0, g) without language on every training episode,
    /// labeled or not (an option beyond the paper, for datasets that are mostly unlabeled).
    ///
    /// Two-view contrastive pretraining: each batch row is an episode outside the held-out
    /// set, its two views are two of its sub-transitions `(s_a, g)` and `(s_b, g)` (g its final
    /// frame, a and b from its first half), each augmented on its own; the batch's other
    /// episodes, drawn 64 per scene, are the negatives, and so is every episode played
    /// backwards, `(g, s_a)`, so the tower must encode the direction of the change. Writes to `RUN_DIR`: config.json,
    /// checkpoint.safetensors (--resume continues), log.jsonl (loss and the share of rows
    /// whose nearest other view is their own), pretrain.json and pretrained.safetensors,
    /// which `grifdata train --init-image-tower RUN_DIR/pretrained.safetensors` starts from
    /// before aligning as usual. `grifdata sweep --ablations pretrained` does both per seed.
    Pretrain(PretrainArgs),
    /// Train a policy that follows instructions (GRIF), or a baseline, by behaviour cloning.
    ///
    /// The policy: a conv encoder of the current 64x64 frame, FiLM-conditioned at every
    /// block on a task embedding z, and an MLP head predicting the normalized 7-D action
    /// (mean of a fixed-std Gaussian: a mean squared error; normalization from stats.json).
    /// z is GRIF's task representation, L2-normalized: h(s0, g) of the transition tower or
    /// f(l) of the language tower.
    ///
    /// --method grif: goal-conditioned BC on every training frame, labeled or not, with the
    /// plan's hindsight goals (z = h(s0, g)), language-conditioned BC on the budget's
    /// labeled frames (z = f(l)), and the alignment loss on its labeled pairs, all three
    /// weighted 1 in one objective (the paper's). With --align-run the towers start from a
    /// `grifdata train` run; --freeze-towers keeps them fixed and trains the policy alone.
    /// --method lcbc: language-conditioned BC on the labeled frames only (the paper's
    /// baseline). --method gcbc: goal-conditioned BC on every frame, told the task by a goal
    /// image at evaluation (a reference, not an instruction follower).
    ///
    /// Writes to `RUN_DIR`: config.json, tokenizer.json, checkpoint.safetensors (with optimizer
    /// state; --resume continues), log.jsonl (one line per step: each part's loss),
    /// policy.safetensors and policy.json. `grifdata rollout RUN_DIR` evaluates it.
    TrainPolicy(TrainPolicyArgs),
    /// Evaluate a policy in closed loop in the synthetic world: success rate per skill.
    ///
    /// Each episode resets the world to a fresh task from its own task sampler, on a seed
    /// stream no generated episode uses; the policy sees every tick's camera image through
    /// the preprocessing of the training frames (render at --camera-size, its JPEG, ingest's
    /// resize to --stored-size and JPEG, the trainer's decode), acts at 5 Hz, and succeeds the
    /// first tick the task's own test holds (it fails at --horizon). `RUN_DIR` may also be
    /// `expert` (the scripted plans: the harness's check, at least 95%) or `random` (the
    /// floor). Writes rollouts.json (overall, per skill, per scene, every episode, 95%
    /// Wilson intervals) into `RUN_DIR` or --out and prints the table; --video DIR writes the
    /// first --videos episodes as GIFs (green frame: success, red: failure).
    Rollout(RolloutArgs),
    /// Re-evaluate a training run's checkpoint on a dataset's held-out set.
    Eval(EvalArgs),
    /// The annotation-budget ablation: train and evaluate every budget x seed x variant.
    ///
    /// Each cell is a `grifdata train` run in SWEEP_DIR/cells/{variant}/budget-{B}-seed-{S}/,
    /// one after another (each uses every core), all scored on the same held-out set. Finished
    /// cells are skipped on rerun and an interrupted one restarts cleanly. Writes results.csv
    /// and results.json (one row per cell, every retrieval metric, chance, wall time),
    /// report.md (mean ± std per budget, the paper's figures for reference, the command) and
    /// sweep.png (retrieval vs annotations, error bars over seeds, one line per variant), and
    /// prints the table.
    Sweep(SweepArgs),
    /// Summarize a dataset: episodes, frames, cameras, labels, scenes, sources, size.
    ///
    /// Reads metadata only. `--json` prints the same facts as JSON on stdout.
    Info(InfoArgs),
    /// Check a dataset against every rule of the format and print each problem found.
    ///
    /// Checks the layout, that Parquet schemas match info.json, the totals, index continuity,
    /// timestamps, that every image decodes at its declared size, that stats.json agrees
    /// with the data, the tasks table and grifdata's manifest. Exits 1 if anything is wrong.
    Validate(ValidateArgs),
    /// Run the pipeline end to end on the built-in synthetic world and show the result.
    ///
    /// synth (5,000 episodes: teleop MCAP logs and scripted BridgeData folders, 90% labeled)
    /// into DIR/sources, ingest at 64x64 into DIR/dataset, validate, offline paraphrases,
    /// split (1,024 held out; budgets 3200/1600/800/400), then the budget sweep of GRIF and
    /// the No Start ablation into DIR/sweep (per cell: plan, 80 epochs of its own pairs and
    /// at least 300 steps, augmentation ranges 1.5x, the whole cosine schedule with no early
    /// stop, a validation share of its budget picking the best checkpoint, held-out
    /// evaluation of that checkpoint): the table and GRIF's lead over No Start on stdout,
    /// report.md, sweep.png, results.csv. About 8 minutes on 2 cores (495 s measured);
    /// --quick runs 300 episodes and 5 epochs per cell in about a minute.
    ///
    /// The table depends on the seed (0), the JPEG codecs of the ingest (the pure-Rust ones
    /// on every build, so it does not matter whether the build found libjpeg-turbo), the
    /// matrix-product kernel matrixmultiply picks for the CPU at run time (AVX-512 where the
    /// CPU has it, else FMA/AVX2: their sums differ in the last bits, so the checkpoints
    /// differ; forced to FMA/AVX2 on an AVX-512 CPU the demo printed the same table) and
    /// the number of threads. The demo prints those in a
    /// fingerprint line beside the table. The policy demo (--policy) ingests with the
    /// build's fastest codecs, so its table also depends on the build.
    Demo(DemoArgs),
}

/// `grifdata ingest`.
#[derive(Debug, Args)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
pub struct IngestArgs {
    /// MCAP files, directories of them, BridgeData raw roots.
    #[arg(required = true)]
    pub sources: Vec<PathBuf>,
    /// Dataset to create, or to append to when it exists.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// TOML recipe mapping topics to cameras, state, action, instruction, episodes, scene.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print where every source's cameras, state, actions and instruction come from (as `#`
    /// comment lines), then the recipe in use (the given one, or the one inferred from the
    /// first log) as TOML on stdout, and exit.
    #[arg(long)]
    pub print_config: bool,
    /// The dataset's cameras, by topic (logs) or folder (Bridge: `images0`), in column
    /// order. Default: the cameras every source has; a source's other cameras are listed
    /// as not ingested. A source without one of these is refused by name.
    #[arg(long, value_delimiter = ',', value_name = "TOPIC|FOLDER,...")]
    pub cameras: Vec<String>,
    /// Ingest one shard of the sources: `I/N` (0-based), or `auto` to read a scheduler's
    /// array index (`SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_COUNT`, or Kubernetes'
    /// `JOB_COMPLETION_INDEX` with `GRIFDATA_SHARD_COUNT`). Sources go to shards by a stable
    /// hash of their path below the SOURCE argument, so every shard agrees with no
    /// coordination; write each shard to its own --out, then `grifdata merge` them.
    #[arg(long, value_name = "I/N|auto")]
    pub shard: Option<String>,
    /// Print how many sources and bytes each of N shards would get, and exit.
    #[arg(long, value_name = "N")]
    pub plan_shards: Option<u32>,
    /// Control rate in Hz.
    #[arg(long, default_value_t = 5)]
    pub fps: u32,
    /// Stored frame size: N for `NxN` or `WxH`.
    #[arg(long, default_value = "128", value_name = "N|WxH")]
    pub image_size: String,
    /// Crop the centered region of the output aspect instead of squashing (Bridge squashes).
    #[arg(long)]
    pub center_crop: bool,
    /// Stored image encoding.
    #[arg(long, value_enum, default_value_t = CodecArg::Jpeg)]
    pub codec: CodecArg,
    /// Decode and encode JPEG frames with the pure-Rust codecs even when this build links
    /// libjpeg-turbo: slower, but the stored bytes are the same whatever the build found
    /// (the demo's data is made so). Without it the fastest codecs are used, which give
    /// frames about a grey level apart from the pure-Rust ones.
    #[arg(long)]
    pub portable_jpeg: bool,
    /// JPEG quality (1-100).
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Frame worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Replace an existing dataset at --out instead of appending to it.
    #[arg(long)]
    pub overwrite: bool,
    /// Exit 1 and write nothing when any episode or message would be skipped.
    #[arg(long)]
    pub strict: bool,
}

/// Stored image encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CodecArg {
    /// Baseline JPEG (small, fast; what most pipelines train on).
    Jpeg,
    /// Lossless PNG (what lerobot writes).
    Png,
}

/// `grifdata info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Dataset root (the folder holding data/ and meta/).
    pub dataset: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `grifdata merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// Datasets to merge, in order.
    #[arg(required = true, value_name = "DATASET")]
    pub inputs: Vec<PathBuf>,
    /// The merged dataset to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    pub overwrite: bool,
    /// Write nothing when a source would be dropped as a duplicate (exit 1).
    #[arg(long)]
    pub strict: bool,
    /// Threads that decode frames for the statistics (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
}

/// `grifdata validate`.
#[derive(Debug, Args)]
pub struct ValidateArgs {
    /// Dataset root.
    pub dataset: PathBuf,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `grifdata demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where to write the demo's outputs.
    #[arg(long, default_value = "grifdata-demo")]
    pub out: PathBuf,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
    /// A smaller run (seconds), as CI runs it.
    #[arg(long)]
    pub quick: bool,
    /// Policies instead of retrieval: a mostly unlabeled dataset (6,000 episodes of one
    /// skill, pushing a named object to a named side, 13% labeled as BridgeData). GCBC is
    /// trained once on every episode (it reads no label). Per budget (150/50/15, 3 seeds at
    /// 15), the paper's Frozen variant: an alignment run on the labeled pairs, then GRIF
    /// (every episode by h(s0, g), the labeled ones by f(l)) and LCBC (the labeled ones
    /// alone) on those fixed towers. Each policy is rolled out 200 times in closed loop
    /// beside GRIF told by goal image, the scripted expert and random actions; the table
    /// with failure classes, DIR/policy-sweep/policy_report.md, policy.png, and GIFs of each
    /// cell's first success and failure in its videos/ folder. About 45 minutes on 2 cores
    /// alone.
    #[arg(long)]
    pub policy: bool,
    /// With --policy: the world (`grifdata synth --suite`): `blocks` (Language-Table's
    /// scale: 8 objects, 16 push tasks), or `full` (24 scenes, 61 object kinds).
    #[arg(long, value_enum, default_value = "blocks")]
    pub suite: SuiteArg,
}

/// What a policy regresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TargetArg {
    /// The recorded per-tick action.
    Delta,
    /// The offset to the end of the current straight segment.
    Waypoint,
}

/// A synthetic world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SuiteArg {
    /// 24 scenes with fixtures, 61 object kinds, 14 skills.
    Full,
    /// 4 bare tables, 8 kinds (a block and a ball in red, blue, green, yellow), pushes.
    Blocks,
}

impl SuiteArg {
    /// The simulator's suite.
    #[must_use]
    pub fn suite(self) -> grifdata_sim::Suite {
        match self {
            SuiteArg::Full => grifdata_sim::Suite::Full,
            SuiteArg::Blocks => grifdata_sim::Suite::Blocks,
        }
    }
}

/// Where paraphrases come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProviderKind {
    /// Built-in lexicon paraphraser: deterministic, no network.
    Offline,
    /// Any OpenAI-compatible chat completions server.
    Openai,
}

/// `grifdata augment`.
#[derive(Debug, Args)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
pub struct AugmentArgs {
    /// Dataset root.
    pub dataset: PathBuf,
    /// Paraphrase source.
    #[arg(long, value_enum, default_value = "offline")]
    pub provider: ProviderKind,
    /// Base URL of the OpenAI-compatible API, up to /v1.
    #[arg(
        long,
        env = "GRIFDATA_LLM_BASE_URL",
        default_value = "https://api.openai.com/v1"
    )]
    pub base_url: String,
    /// Model name.
    #[arg(long, env = "GRIFDATA_LLM_MODEL", default_value = "gpt-4o-mini")]
    pub model: String,
    /// Paraphrases per instruction.
    #[arg(long, default_value_t = 5)]
    pub n: usize,
    /// Requests in flight at once.
    #[arg(long, default_value_t = 8)]
    pub concurrency: usize,
    /// Limit on requests per second (none by default).
    #[arg(long)]
    pub rps: Option<f64>,
    /// Stop starting requests after this many; what is done is saved.
    #[arg(long)]
    pub max_requests: Option<u64>,
    /// Stop starting requests once the server reports this many tokens used.
    #[arg(long)]
    pub max_tokens: Option<u64>,
    /// Sampling temperature.
    #[arg(long, default_value_t = 0.7)]
    pub temperature: f32,
    /// Completion token limit per request (the API's `max_tokens`).
    #[arg(long, default_value_t = 256)]
    pub max_completion_tokens: u32,
    /// Per-request timeout in seconds.
    #[arg(long, default_value_t = 30.0)]
    pub timeout_secs: f64,
    /// Requests per instruction (rounds): the first asks for n; later ones ask for the
    /// missing count and tell the model why its rejected candidates were rejected.
    #[arg(long, visible_alias = "max-attempts", default_value_t = 3)]
    pub rounds: u32,
    /// Vocabulary for the meaning check (colours, directions, objects, synonyms, antonyms;
    /// default: the embedded prompts/vocabulary.toml). Copy and edit it to teach the check
    /// new words.
    #[arg(long, value_name = "FILE")]
    pub vocabulary: Option<PathBuf>,
    /// Re-check the dataset's existing paraphrases with the current rules, send nothing, and
    /// list what would now be rejected (exit 3 when anything is).
    #[arg(long)]
    pub audit: bool,
    /// With --audit: remove the rejected rows from meta/grif/paraphrases.parquet.
    #[arg(long, requires = "audit")]
    pub prune: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Constrained decoding (`response_format` with a JSON schema of exactly n strings;
    /// OpenAI, vLLM and llama.cpp's server have it): auto tries it and falls back to the
    /// numbered-list prompt when the server answers 400.
    #[arg(long, value_enum, default_value = "auto")]
    pub structured: StructuredArg,
    /// Prompt template file with {n} and {instruction} (default: prompts/paraphrase.txt, the paper's).
    #[arg(long)]
    pub prompt: Option<PathBuf>,
    /// Cache directory (default: DATASET/meta/grif/cache/paraphrases).
    #[arg(long, env = "GRIFDATA_CACHE_DIR")]
    pub cache_dir: Option<PathBuf>,
    /// Ask again for instructions cached with fewer than n paraphrases.
    #[arg(long)]
    pub retry_incomplete: bool,
    /// Print unique instructions, cached vs to do and a token estimate; send nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Log retries and rejected items to stderr (the API key is never printed).
    #[arg(long, short)]
    pub verbose: bool,
}

/// `--structured`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StructuredArg {
    /// Try it, fall back when the server lacks it.
    Auto,
    /// Always (a server without it fails the run).
    On,
    /// Never.
    Off,
}

/// `grifdata synth`.
#[derive(Debug, Args)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
pub struct SynthArgs {
    /// Folder to write the source files into (MCAP logs and a BridgeData raw tree).
    #[arg(long, required_unless_present_any = ["list_skills", "list_scenes"])]
    pub out: Option<PathBuf>,
    /// Episodes in all (even ones are teleop MCAP logs, odd ones scripted Bridge folders).
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// Seed: the same seed writes the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Share of labeled episodes (default: the paper's 7k of 54k).
    #[arg(long, default_value_t = 7.0 / 54.0)]
    pub labeled_fraction: f64,
    /// Camera image size, `WxH`.
    #[arg(long, default_value = "640x480", value_name = "WxH")]
    pub image_size: String,
    /// Camera rate of the MCAP logs, a multiple of the 5 Hz control rate.
    #[arg(long, default_value_t = 10)]
    pub camera_hz: u32,
    /// Replace a non-empty --out.
    #[arg(long)]
    pub force: bool,
    /// The world: `full` (24 scenes with fixtures, 61 object kinds, 14 skills) or `blocks`
    /// (Language-Table's scale for policies: 4 bare tables, a block and a ball in 4
    /// colours, pushes to the left or right: 16 tasks).
    #[arg(long, value_enum, default_value = "full")]
    pub suite: SuiteArg,
    /// Only episodes in these scenes (numbers within the suite, see --list-scenes)
    /// [default: every scene].
    #[arg(long, value_delimiter = ',')]
    pub scenes: Vec<usize>,
    /// Only tasks of these skills (see --list-skills) [default: every skill]; play
    /// episodes wander as always.
    #[arg(long, value_delimiter = ',')]
    pub skills: Vec<String>,
    /// Print the skills with an example instruction each, and exit.
    #[arg(long)]
    pub list_skills: bool,
    /// Print the scenes with their fixtures, and exit.
    #[arg(long)]
    pub list_scenes: bool,
}

/// `grifdata split`.
#[derive(Debug, Args)]
pub struct SplitArgs {
    /// Dataset root.
    pub dataset: PathBuf,
    /// Hold out about this many labeled episodes (default: a fifth of the labels, at least
    /// 256 once there are 1,280).
    #[arg(long, conflicts_with = "holdout_fraction")]
    pub holdout: Option<u64>,
    /// Hold out this share of labeled units instead; with the same seed, appended episodes
    /// never move existing ones.
    #[arg(long)]
    pub holdout_fraction: Option<f64>,
    /// Annotation budgets, strictly descending (default: 700,500,300,100, or scaled to the
    /// labeled training pool when it is smaller).
    #[arg(long, value_delimiter = ',')]
    pub budgets: Option<Vec<u64>>,
    /// Seed of the assignment hash.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Hold out single episodes (stratified by scene), whole scenes, or whole instructions.
    #[arg(long, value_enum, default_value_t = HoldoutByArg::Episode)]
    pub holdout_by: HoldoutByArg,
    /// Replace an existing split.
    #[arg(long)]
    pub force: bool,
}

/// `grifdata plan`.
#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Dataset root (split already).
    pub dataset: PathBuf,
    /// Annotation budget: one of the split's budgets (`grifdata info` lists them).
    #[arg(long)]
    pub budget: u64,
    /// Seed of every draw (batches and goals).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Epochs of batches to plan.
    #[arg(long, default_value_t = 1)]
    pub epochs: u32,
    /// Pairs per batch (the paper: 256).
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Share of each batch drawn from the scene-grouped order (the paper: two loaders of 128).
    #[arg(long, default_value_t = 0.5)]
    pub grouped_fraction: f64,
    /// Scenes interleaved in the grouped part of a batch.
    #[arg(long, default_value_t = 4)]
    pub scenes_per_group: usize,
    /// Goal relabeling rule for the policy stage.
    #[arg(long, value_enum, default_value_t = GoalStrategyArg::Grif)]
    pub goal_strategy: GoalStrategyArg,
    /// Goal samples per training frame.
    #[arg(long, default_value_t = 1)]
    pub goal_samples: u32,
    /// Print plan.json to stdout when done.
    #[arg(long)]
    pub json: bool,
}

/// `grifdata train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Dataset root (split already).
    pub dataset: PathBuf,
    /// Annotation budget (one of the split's).
    #[arg(long)]
    pub budget: u64,
    /// Seed of the plan, initialization, augmentation and paraphrase draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The training flags `train` shares with `sweep`.
    #[command(flatten)]
    pub training: TrainingFlags,
    /// Run directory (default: runs/budget-{B}-seed-{S}[-no-start][-no-paraphrases]).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Image tower input: start and goal stacked (GRIF), or the goal only (No Start ablation).
    #[arg(long, value_enum, default_value_t = TaskInputArg::S0g)]
    pub task_input: TaskInputArg,
    /// Train on the original instructions only.
    #[arg(long)]
    pub no_paraphrases: bool,
    /// Train without image augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// Chance that a labeled sample shows a paraphrase instead of its original instruction
    /// (default: uniform over the original and its paraphrases, 5 in 6 with five).
    #[arg(long, value_name = "P")]
    pub paraphrase_rate: Option<f64>,
    /// Fine-tune CLIP towers instead of grif-small: a Hugging Face CLIP model directory
    /// (config.json, model.safetensors, tokenizer.json; e.g. openai/clip-vit-base-patch32
    /// as transformers saves it). The 6-channel input gets the patch embedding [W/2; W/2],
    /// so h(s, s) starts as CLIP's embedding of s. ViT-B/32 at 224x224 is about 4 GFLOP per
    /// image: on a 2-core CPU use a small --batch-size.
    #[arg(long, value_name = "PATH")]
    pub clip: Option<PathBuf>,
    /// Warmup steps (default: a tenth of --steps, at most 2,000).
    #[arg(long)]
    pub warmup: Option<u64>,
    /// `AdamW` weight decay.
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f32,
    /// Evaluate on the held-out set every N steps (0: only at the end).
    #[arg(long, default_value_t = 0)]
    pub eval_every: u64,
    /// Checkpoint every N steps (and at the end).
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: u64,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start the image tower from a pretrained one (`grifdata pretrain`'s
    /// `RUN_DIR/pretrained.safetensors`, the same --task-input) instead of a random one.
    #[arg(long, value_name = "PATH", conflicts_with = "clip")]
    pub init_image_tower: Option<PathBuf>,
}

/// `grifdata pretrain`.
#[derive(Debug, Args)]
pub struct PretrainArgs {
    /// Dataset root (split already: the held-out episodes are left out).
    pub dataset: PathBuf,
    /// Run directory.
    #[arg(long, default_value = "runs/pretrain-seed-0")]
    pub out: PathBuf,
    /// Seed of the initialization, batches and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Optimizer steps.
    #[arg(long, default_value_t = 600)]
    pub steps: u64,
    /// Episodes per batch (each gives two rows, forward and reversed, unless
    /// --no-reversed-negatives).
    #[arg(long, default_value_t = 128)]
    pub batch_size: usize,
    /// Leave out the time-reversed rows: the negatives are then only the other episodes,
    /// which the tower tells apart by the scene's look alone (measured: no lift).
    #[arg(long)]
    pub no_reversed_negatives: bool,
    /// Peak learning rate (warmup a tenth of the steps, cosine decay).
    #[arg(long, default_value_t = 2e-3)]
    pub lr: f32,
    /// `AdamW` weight decay.
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f32,
    /// Image tower input; the aligned run must use the same.
    #[arg(long, value_enum, default_value_t = TaskInputArg::S0g)]
    pub task_input: TaskInputArg,
    /// Checkpoint every N steps (and at the end).
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: u64,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Compute threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// `grifdata train-policy`.
#[derive(Debug, Args)]
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
pub struct TrainPolicyArgs {
    /// Dataset root (split already).
    pub dataset: PathBuf,
    /// Annotation budget: the labeled episodes the language parts may use.
    #[arg(long)]
    pub budget: u64,
    /// What to train.
    #[arg(long, value_enum, default_value_t = PolicyMethodArg::Grif)]
    pub method: PolicyMethodArg,
    /// A `grifdata train` run (same budget and seed) whose towers and tokenizer the task
    /// encoders start from.
    #[arg(long)]
    pub align_run: Option<PathBuf>,
    /// Keep the towers from --align-run fixed; train the policy alone (no alignment loss).
    #[arg(long)]
    pub freeze_towers: bool,
    /// Keep the policy and the image tower of --init-run fixed; train the text tower alone,
    /// by language BC through the fixed policy and by the alignment to the fixed h(s0, g).
    /// GRIF's transfer step on a goal policy trained once (GCBC): f learns to say what the
    /// policy already follows.
    #[arg(long, requires = "init_run")]
    pub freeze_policy: bool,
    /// Weight of the alignment loss in the GRIF objective (0 turns it off).
    #[arg(long, default_value_t = 1.0)]
    pub align_weight: f32,
    /// Optimizer steps.
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// Rows per part of a step (goal rows, language rows, alignment pairs).
    #[arg(long, default_value_t = 128)]
    pub batch_size: usize,
    /// Peak learning rate (warmup a tenth of the steps, cosine decay).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f32,
    /// Seed of the plan, initialization, batches and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// No random crop and colour jitter.
    #[arg(long)]
    pub no_augment: bool,
    /// Scale the augmentation's ranges: 1 crops 0.8-1 of the area and jitters brightness,
    /// contrast and saturation by up to 20%; 2 crops 0.6-1 and jitters by up to 40%.
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub augment_strength: f32,
    /// Predict the next N actions at once (action chunking, an auxiliary target); a rollout
    /// carries out the first and looks again (see `rollout --execute`).
    #[arg(long, default_value_t = 4)]
    pub chunk: usize,
    /// How the policy's encoder turns its last feature map into the head's input.
    #[arg(long, value_enum, default_value_t = ReadoutArg::Keypoints)]
    pub readout: ReadoutArg,
    /// The policy encoder's conv channels per block, each block a 3x3 stride-2 conv
    /// (4 blocks: a 4x4 last map at 64x64; 3 blocks: 8x8).
    #[arg(long, value_delimiter = ',', default_value = "16,32,64,128")]
    pub channels: Vec<usize>,
    /// Start the `FiLM` maps at identity (zero weights: scale 1, shift 0), so the fresh
    /// network is unconditioned and learns how much z matters.
    #[arg(long)]
    pub film_identity: bool,
    /// Show the policy the episode's first frame beside the current one (6 channels), so
    /// how far the task has come is visible.
    #[arg(long)]
    pub with_start: bool,
    /// Give the policy's first convolution two coordinate planes (`CoordConv`).
    #[arg(long)]
    pub coords: bool,
    /// Start from a finished train-policy run (GRIF's recipe: a GCBC run on every episode,
    /// trained once, then per budget the language part and the alignment): its policy whole,
    /// with its shape, action target and normalization (those flags are then not read), and
    /// every tower tensor whose name and shape match.
    #[arg(long, value_name = "RUN_DIR")]
    pub init_run: Option<PathBuf>,
    /// What the policy regresses: `delta`, the recorded per-tick action, or `waypoint`,
    /// the offset to the end of the current straight segment of the trajectory (the
    /// rollout moves toward it at the data's speed cap and asks again every tick).
    #[arg(long, value_enum, default_value = "delta")]
    pub target: TargetArg,
    /// Keep a moving average of the trained weights with this decay, and make it the
    /// finished policy (0.999: about the last 1,000 steps; 0: the last step's weights).
    /// The checkpoint holds both, so a resumed run averages on.
    #[arg(long, default_value_t = 0.0, value_name = "DECAY")]
    pub ema: f32,
    /// Run directory [default: runs/policy-{method}-budget-{B}-seed-{S}].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Checkpoint every N steps (and at the end).
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u64,
    /// Compute threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// How the policy encoder's last map becomes features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReadoutArg {
    /// The whole map, flattened.
    Flatten,
    /// A spatial softmax per channel, read as its expected (x, y): where each feature is.
    Keypoints,
    /// The keypoints, and 8 more that the task embedding points: each scores every
    /// position against a query made from z, so the policy reads where the thing the
    /// instruction (or goal) names is.
    Attention,
}

/// Policy training methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyMethodArg {
    /// GRIF: goal BC on all frames + language BC on labeled frames + alignment.
    Grif,
    /// Language-conditioned BC on the labeled frames only.
    Lcbc,
    /// Goal-conditioned BC on all frames (evaluated with goal images).
    Gcbc,
}

/// `grifdata rollout`.
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
#[derive(Debug, Args)]
pub struct RolloutArgs {
    /// A `grifdata train-policy` run directory, or `expert`, or `random`.
    pub run_dir: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 200)]
    pub episodes: u64,
    /// Seed of the evaluation tasks (a stream no generated episode uses).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Control ticks (5 Hz) before an episode counts as failed.
    #[arg(long, default_value_t = 60)]
    pub horizon: u64,
    /// The world to roll out in (`grifdata synth --suite`).
    #[arg(long, value_enum, default_value = "full")]
    pub suite: SuiteArg,
    /// Only these scene numbers (within the suite: 0-23 for full, 0-3 for blocks).
    #[arg(long, value_delimiter = ',')]
    pub scenes: Vec<usize>,
    /// Only these skills (`put_in`, `sweep`, `open_drawer`, ...).
    #[arg(long, value_delimiter = ',')]
    pub skills: Vec<String>,
    /// The source camera the dataset was made from, `WxH` (`grifdata synth --image-size`).
    #[arg(long, default_value = "160x120")]
    pub camera_size: String,
    /// The stored frame size, `WxH` (`grifdata ingest --image-size`).
    #[arg(long, default_value = "64x64")]
    pub stored_size: String,
    /// Write the first --videos episodes as animated GIFs here.
    #[arg(long)]
    pub video: Option<PathBuf>,
    /// Episodes written by --video.
    #[arg(long, default_value_t = 4)]
    pub videos: usize,
    /// With --video: also write the first success and the first failure, wherever they
    /// fall (`AGENT-success-episode-N.gif`, `AGENT-failure-episode-N.gif`); keeps every
    /// episode's frames until the end, about 150 MB for 200 episodes at 64x64.
    #[arg(long, requires = "video")]
    pub examples: bool,
    /// Diagnostic: drive the world with the scripted expert and report the policy's
    /// action error against it per component (normalized units; 1 = predicting the mean),
    /// to set beside its training loss.
    #[arg(long)]
    pub open_loop: bool,
    /// Reference: tell a GRIF policy the task by its goal tower, z = h(s0, g) with g the
    /// expert's final image for the same task, instead of z = f(l). Set beside the plain
    /// rollout, it separates "cannot reach the goal" from "cannot ground the words".
    #[arg(long)]
    pub oracle_goal: bool,
    /// A chunking policy (`train-policy --chunk N`) carries out this many actions of each
    /// chunk before it looks again (0: the whole chunk). Looking every tick measured 21.5%
    /// against 12.0% for the whole chunk of 4 (blocks suite, GCBC).
    #[arg(long, default_value_t = 1)]
    pub execute: u64,
    /// Where rollouts.json goes [default: `RUN_DIR`, or rollouts/{expert,random}].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print rollouts.json's summary as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// Compute threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Image tower inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TaskInputArg {
    /// Start and goal images stacked, 6 channels.
    S0g,
    /// Goal image only, 3 channels (No Start).
    G,
}

/// The training flags of `train` and `sweep`, declared once and flattened into both. Where
/// the two commands' defaults differ (the run's length, its floor and its validation share),
/// the flag is optional here: each command first puts its own default into the
/// `TrainOptions`, and [`TrainingFlags::apply`] puts in what the command line gave.
#[derive(Debug, Args)]
pub struct TrainingFlags {
    /// Optimizer steps of a run, instead of --epochs (the fixed-length protocol) [train's
    /// default: 600].
    #[arg(long, value_name = "N", conflicts_with = "epochs")]
    pub steps: Option<u64>,
    /// Epochs over the budget's own pairs, so each budget gets the steps its pair count
    /// needs; with a validation share each run reports its best checkpoint [sweep's default:
    /// 50; train's: --steps].
    #[arg(long, value_name = "N")]
    pub epochs: Option<u32>,
    /// With --epochs: at least this many steps (a small budget's epoch is a batch or two);
    /// validation evaluations before it are neither selected nor counted against the
    /// patience [default: 300 in sweep, 0 in train].
    #[arg(long, value_name = "N", requires = "epochs")]
    pub min_steps: Option<u64>,
    /// Share of the budget's labeled episodes held back for validation (never the held-out
    /// set): the run evaluates on it, keeps the best checkpoint and reports the held-out
    /// numbers of that one; 0: none, the last step is reported [default: 0.1 in sweep and
    /// with train --epochs, else 0].
    #[arg(long, value_name = "SHARE")]
    pub validation: Option<f64>,
    /// Stop after N validation evaluations without a new best (0: never stop early; the
    /// demo's choice, so every run ends its cosine schedule).
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub patience: u64,
    /// Pairs per batch (smaller budgets get at most their pair count).
    #[arg(long, default_value_t = 256)]
    pub batch_size: usize,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f32,
    /// Scale of the augmentation's ranges: 1 is a crop of 0.8-1 of the area and colour
    /// jitter by up to 20%; 1.5 (the demo's) 0.7-1 and 30%; 2 doubles both.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub augment_strength: f32,
    /// Dropout in the text tower while training: the chance that a component of a token
    /// embedding or of the pooled sentence vector is zeroed (0: none).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub text_dropout: f32,
    /// Compute threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl TrainingFlags {
    /// Puts the flags into `o`, over the command's own defaults already there: a flag left
    /// out keeps the command's length, floor and validation share.
    pub fn apply(&self, o: &mut grifdata_train::TrainOptions) {
        if let Some(steps) = self.steps {
            o.steps = steps;
            o.epochs = None;
        }
        if let Some(epochs) = self.epochs {
            o.epochs = Some(epochs);
        }
        if let Some(n) = self.min_steps {
            o.min_steps = n;
        }
        if let Some(share) = self.validation {
            o.validation = share;
        }
        o.patience = self.patience;
        o.batch_size = self.batch_size;
        o.lr = self.lr;
        o.augment_strength = self.augment_strength;
        o.text_dropout = self.text_dropout;
    }
}

/// `grifdata sweep`.
#[allow(
    clippy::struct_excessive_bools,
    reason = "independent command-line switches"
)]
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Dataset root (split already).
    pub dataset: PathBuf,
    /// Budgets (default: the split's).
    #[arg(long, value_delimiter = ',')]
    pub budgets: Option<Vec<u64>>,
    /// Seeds per budget (0, 1, ...).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// The training flags `sweep` shares with `train` (each cell is a `train` run).
    #[command(flatten)]
    pub training: TrainingFlags,
    /// How the peak learning rate (--lr, the largest budget's) changes with the budget:
    /// `sqrt` gives budget B the rate times sqrt(B / largest budget), `none` the same rate
    /// to every cell.
    #[arg(long, value_enum, default_value_t = LrScalingArg::None)]
    pub lr_scaling: LrScalingArg,
    /// Ablations besides GRIF: no-start, no-paraphrases, pretrained (empty: GRIF only).
    #[arg(long, value_delimiter = ',', default_value = "no-start")]
    pub ablations: Vec<AblationArg>,
    /// Output folder (default: sweeps/<dataset folder name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// With --ablations pretrained: pretraining steps of each seed's image tower.
    #[arg(long, value_name = "N", default_value_t = 600)]
    pub pretrain_steps: u64,
    /// With --ablations pretrained: the pretraining's peak learning rate.
    #[arg(long, value_name = "LR", default_value_t = 2e-3)]
    pub pretrain_lr: f32,
    /// Measure closed-loop success instead of retrieval: per cell, `grifdata train-policy`
    /// of each --methods entry, then --rollouts episodes of `grifdata rollout`; GCBC once at
    /// the largest budget, the scripted expert and random actions as references. Writes
    /// `policy_results.json`, `policy_report.md` and `policy.png`.
    #[arg(long)]
    pub policy: bool,
    /// Policy methods per budget (with --policy).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "grif,lcbc")]
    pub methods: Vec<PolicyMethodArg>,
    /// Rollout episodes per policy cell (200 gives a 95% interval of at most 7 points).
    #[arg(long, value_name = "N", default_value_t = 200)]
    pub rollouts: u64,
    /// Optimizer steps per policy cell.
    #[arg(long, value_name = "N", default_value_t = 2000)]
    pub policy_steps: u64,
    /// Peak learning rate of the policy cells.
    #[arg(long, value_name = "LR", default_value_t = 1e-3)]
    pub policy_lr: f32,
    /// Leave out the GCBC reference cell.
    #[arg(long)]
    pub no_gcbc: bool,
    /// With --policy: seeds at the smallest budget, where the intervals matter most
    /// [default: --seeds].
    #[arg(long, value_name = "N")]
    pub smallest_seeds: Option<u64>,
    /// With --policy: optimizer steps of the GCBC reference, trained once on every frame
    /// [default: --policy-steps].
    #[arg(long, value_name = "N")]
    pub reference_steps: Option<u64>,
    /// With --policy: GRIF cells start from the GCBC reference (seed 0), as the paper's
    /// recipe: the goal policy once on every episode, then per budget the language part and
    /// the alignment for --policy-steps.
    #[arg(long, requires = "policy", conflicts_with = "no_gcbc")]
    pub grif_from_gcbc: bool,
    /// With --policy: the paper's Frozen variant. Each budget and seed first trains the
    /// task towers by the alignment alone (a `grifdata train` run of --align-steps on the
    /// budget's labeled pairs), and its GRIF and LCBC cells start from them and keep them
    /// fixed. Without it the towers are trained with the policy (Joint).
    #[arg(long, requires = "policy", conflicts_with = "grif_from_gcbc")]
    pub frozen: bool,
    /// With --frozen: optimizer steps of each alignment run.
    #[arg(long, value_name = "N", default_value_t = 1000, requires = "frozen")]
    pub align_steps: u64,
    /// With --policy: the policy encoder's conv channels per block (`train-policy
    /// --channels`; 3 blocks give an 8x8 last map at 64x64).
    #[arg(long, value_delimiter = ',', default_value = "16,32,64,128")]
    pub policy_channels: Vec<usize>,
    /// With --policy: write each cell's first success and first failure as GIFs into its
    /// `videos/` folder (keeps every rollout's frames in memory until the end: about 150
    /// MB for 200 rollouts).
    #[arg(long)]
    pub examples: bool,
    /// With --policy: roll out only tasks of these skills (a dataset made with `grifdata
    /// synth --skills` is judged on those) [default: every skill].
    #[arg(long, value_delimiter = ',')]
    pub skills: Vec<String>,
    /// With --policy: roll out only in these scenes [default: every scene].
    #[arg(long, value_delimiter = ',')]
    pub scenes: Vec<usize>,
    /// With --policy: the world the dataset was made in (`grifdata synth --suite`).
    #[arg(long, value_enum, default_value = "full")]
    pub suite: SuiteArg,
    /// The source camera the dataset was made from, `WxH` (for the rollouts).
    #[arg(long, default_value = "160x120")]
    pub camera_size: String,
}

/// Learning rate against the budget.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LrScalingArg {
    /// The same rate for every budget.
    None,
    /// Rate times sqrt(budget / largest budget).
    Sqrt,
}

/// Ablations of the sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AblationArg {
    /// Goal image only.
    NoStart,
    /// Original instructions only.
    NoParaphrases,
    /// GRIF whose image tower is first pretrained without language on every training
    /// episode, labeled or not (`grifdata pretrain`, once per seed, --pretrain-steps).
    Pretrained,
}

/// `grifdata eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A run directory written by `grifdata train`.
    pub run_dir: PathBuf,
    /// Dataset root whose held-out set to score.
    pub dataset: PathBuf,
    /// Print the metrics as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Goal relabeling rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GoalStrategyArg {
    /// Labeled: final frame; unlabeled: final half the time, else uniform over later frames.
    Grif,
    /// Uniform over later frames.
    Uniform,
    /// Geometric offset, mean 5 frames, capped at the final frame.
    Geometric,
    /// Later frames likelier (weight proportional to the distance).
    LastUpweighted,
}

/// Units of holding out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HoldoutByArg {
    /// Single episodes, every scene with labels represented.
    Episode,
    /// Whole scenes (generalization to new scenes).
    Scene,
    /// Whole instruction strings (generalization to new instructions).
    Instruction,
}
