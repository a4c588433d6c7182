//! The augment run: one request set per unique instruction, cached results first, the rest
//! fetched with bounded concurrency, retries, rate and budget caps, then the table written.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use grifdata_format::paraphrases::{ParaphraseRow, write_paraphrases};
use grifdata_format::progress::Counter;
use grifdata_format::{Dataset, Progress, layout};

use crate::cache::{Cache, CacheKey, CachedParaphrases};
use crate::error::{AugmentError, Result};
use crate::meaning::{Rejection, Vocabulary};
use crate::offline::{self, OFFLINE_MODEL};
use crate::openai::{CallError, Client, OpenAiSettings, Usage};
use crate::parse::{Validator, parse_items, sanitize_for_report};
use crate::prompt::PromptTemplate;

/// Where paraphrases come from.
#[derive(Debug, Clone)]
pub enum Provider {
    /// The embedded lexicon paraphraser (no network).
    Offline,
    /// An OpenAI-compatible server.
    OpenAi(OpenAiSettings),
}

impl Provider {
    /// `offline` or `openai`.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Self::Offline => "offline",
            Self::OpenAi(_) => "openai",
        }
    }

    /// The model name recorded with each paraphrase.
    #[must_use]
    pub fn model(&self) -> &str {
        match self {
            Self::Offline => OFFLINE_MODEL,
            Self::OpenAi(s) => &s.model,
        }
    }
}

/// Whether to ask for constrained decoding (`response_format` with a JSON schema of
/// exactly `n` strings), which OpenAI, vLLM and llama.cpp's server support.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Structured {
    /// Try it; when the server answers HTTP 400, use the numbered-list prompt for the rest
    /// of the run.
    #[default]
    Auto,
    /// Always; a server without it fails the run.
    On,
    /// Never: the numbered-list prompt only.
    Off,
}

impl Structured {
    /// `auto`, `on` or `off`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::On => "on",
            Self::Off => "off",
        }
    }
}

/// Everything a run needs besides the dataset.
#[derive(Debug, Clone)]
pub struct AugmentOptions {
    /// The provider.
    pub provider: Provider,
    /// Paraphrases per instruction.
    pub n: usize,
    /// Requests in flight at once.
    pub concurrency: usize,
    /// Optional request rate limit.
    pub requests_per_second: Option<f64>,
    /// Stop starting requests after this many.
    pub max_requests: Option<u64>,
    /// Stop starting requests once this many tokens were used.
    pub max_tokens: Option<u64>,
    /// Rounds per instruction: the first asks for `n`, later ones for the missing count.
    pub max_rounds: u32,
    /// The prompt template.
    pub prompt: PromptTemplate,
    /// The cache directory.
    pub cache_dir: PathBuf,
    /// Ask again for instructions cached with fewer than `n` paraphrases.
    pub retry_incomplete: bool,
    /// Report every request and reply as a progress line (never the key).
    pub log_requests: bool,
    /// The words the meaning check knows (adapted to the dataset at run time).
    pub vocabulary: Vocabulary,
    /// Constrained decoding.
    pub structured: Structured,
}

impl AugmentOptions {
    /// Defaults: 5 paraphrases, concurrency 8, 3 rounds, the paper's prompt, the dataset's cache.
    #[must_use]
    pub fn new(provider: Provider, dataset: &Path) -> Self {
        Self {
            provider,
            n: 5,
            concurrency: 8,
            requests_per_second: None,
            max_requests: None,
            max_tokens: None,
            max_rounds: 3,
            prompt: PromptTemplate::paper_default(),
            cache_dir: default_cache_dir(dataset),
            retry_incomplete: false,
            log_requests: false,
            vocabulary: Vocabulary::embedded(),
            structured: Structured::Auto,
        }
    }

    fn key<'a>(&'a self, host: &'a str, instruction: &'a str) -> CacheKey<'a> {
        let temperature = match &self.provider {
            Provider::Offline => String::new(),
            Provider::OpenAi(s) => format!("{}", s.temperature),
        };
        CacheKey {
            provider: self.provider.name(),
            host,
            model: self.provider.model(),
            prompt_hash: self.prompt.hash(),
            instruction,
            n: self.n,
            temperature,
            structured: match self.provider {
                Provider::Offline => "",
                Provider::OpenAi(_) => self.structured.name(),
            },
        }
    }

    fn host(&self) -> String {
        match &self.provider {
            Provider::Offline => String::new(),
            Provider::OpenAi(s) => s.host(),
        }
    }
}

/// `DATASET/meta/grif/cache/paraphrases`: the cache travels with the dataset.
#[must_use]
pub fn default_cache_dir(dataset: &Path) -> PathBuf {
    dataset.join("meta/grif/cache/paraphrases")
}

/// A distinct instruction of the dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instruction {
    /// The text.
    pub text: String,
    /// Its row in `meta/tasks.parquet`.
    pub task_index: u64,
}

/// The labeled tasks of a dataset, in task order (the unlabeled task left out).
#[must_use]
pub fn unique_instructions(dataset: &Dataset) -> Vec<Instruction> {
    dataset
        .tasks
        .iter()
        .enumerate()
        .filter(|(_, t)| t.as_str() != layout::UNLABELED_TASK)
        .map(|(i, t)| Instruction {
            text: t.clone(),
            task_index: i as u64,
        })
        .collect()
}

/// What a run would do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DryRun {
    /// Distinct instructions.
    pub unique: usize,
    /// Already answered in the cache.
    pub cached: usize,
    /// Still to ask for.
    pub to_do: usize,
    /// Rough token estimate for the to-do part (4 characters a token).
    pub estimated_tokens: u64,
}

/// Counts cached and to-do instructions without sending anything.
#[must_use]
pub fn dry_run(instructions: &[Instruction], options: &AugmentOptions) -> DryRun {
    let cache = Cache::new(&options.cache_dir);
    let host = options.host();
    let mut cached = 0;
    let mut estimated_tokens = 0;
    for instruction in instructions {
        if cache
            .get(&options.key(&host, &instruction.text))
            .is_some_and(|e| usable(&e, options))
        {
            cached += 1;
        } else if matches!(options.provider, Provider::OpenAi(_)) {
            let prompt = options.prompt.render(&instruction.text, options.n).len() as u64;
            let reply = (options.n as u64) * (instruction.text.len() as u64 + 8);
            estimated_tokens += (prompt + reply).div_ceil(4);
        }
    }
    DryRun {
        unique: instructions.len(),
        cached,
        to_do: instructions.len() - cached,
        estimated_tokens,
    }
}

/// A cached entry is reused unless it is short and `--retry-incomplete` asks again.
fn usable(entry: &CachedParaphrases, options: &AugmentOptions) -> bool {
    entry.complete || !options.retry_incomplete
}

/// The result for one instruction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InstructionResult {
    /// The instruction.
    pub instruction: Instruction,
    /// Kept paraphrases.
    pub paraphrases: Vec<String>,
    /// Requests spent (0 when cached).
    pub attempts: u64,
    /// True when it came from the cache.
    pub from_cache: bool,
}

/// Why a run stopped before every instruction was done.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Stop {
    /// A cap of the options was reached (`max_requests`, `max_tokens`); a rerun continues.
    Cap {
        /// The options field.
        option: &'static str,
        /// Its value.
        limit: u64,
    },
    /// The server refused the credentials or the requests as a whole.
    Fatal(String),
}

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Cap { option, limit } => write!(f, "{option} = {limit} reached"),
            Self::Fatal(message) => f.write_str(message),
        }
    }
}

/// Examples kept per rejection reason.
const EXAMPLES_PER_REASON: usize = 2;

/// How a rejection reason was hit.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ReasonCount {
    /// Candidates rejected for it.
    pub count: u64,
    /// Up to two (instruction, candidate, full reason).
    pub examples: Vec<(String, String, String)>,
}

/// Candidates seen, kept and rejected by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct CandidateStats {
    /// Candidates checked.
    pub seen: u64,
    /// Candidates kept.
    pub kept: u64,
    /// Reason name -> count and examples, sorted by name.
    pub rejected: std::collections::BTreeMap<String, ReasonCount>,
}

impl CandidateStats {
    /// Counts one rejection.
    pub fn reject(&mut self, instruction: &str, candidate: &str, reason: &Rejection) {
        let entry = self.rejected.entry(reason.name()).or_default();
        entry.count += 1;
        if entry.examples.len() < EXAMPLES_PER_REASON {
            entry.examples.push((
                sanitize_for_report(instruction),
                sanitize_for_report(candidate),
                reason.to_string(),
            ));
        }
    }

    /// Adds another run's counts.
    pub fn merge(&mut self, other: CandidateStats) {
        self.seen += other.seen;
        self.kept += other.kept;
        for (name, theirs) in other.rejected {
            let ours = self.rejected.entry(name).or_default();
            ours.count += theirs.count;
            for example in theirs.examples {
                if ours.examples.len() < EXAMPLES_PER_REASON {
                    ours.examples.push(example);
                }
            }
        }
    }

    /// Candidates rejected in all.
    #[must_use]
    pub fn rejected_total(&self) -> u64 {
        self.rejected.values().map(|r| r.count).sum()
    }
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct AugmentReport {
    /// Candidates seen, kept and rejected by reason (cached items are checked again).
    pub candidates: CandidateStats,
    /// Distinct instructions of the dataset.
    pub unique_instructions: usize,
    /// Finished instructions, in task order.
    pub results: Vec<InstructionResult>,
    /// Instructions not finished (cap reached, server gave up, fatal error), with the reason.
    pub not_done: Vec<(String, String)>,
    /// HTTP requests sent.
    pub requests: u64,
    /// Tokens the server reported.
    pub usage: Usage,
    /// Why the run stopped early, if it did.
    pub stopped: Option<Stop>,
    /// The table written.
    pub output: Option<PathBuf>,
    /// Paraphrases requested per instruction.
    pub n: usize,
}

impl AugmentReport {
    /// Finished instructions with fewer than `n` paraphrases.
    #[must_use]
    pub fn short(&self) -> Vec<&InstructionResult> {
        self.results
            .iter()
            .filter(|r| r.paraphrases.len() < self.n)
            .collect()
    }

    /// Cached results used.
    #[must_use]
    pub fn from_cache(&self) -> usize {
        self.results.iter().filter(|r| r.from_cache).count()
    }
}

/// Runs augment on the dataset at `root` and writes `meta/grif/paraphrases.parquet`.
pub fn augment(
    root: &Path,
    options: &AugmentOptions,
    progress: &dyn Progress,
) -> Result<AugmentReport> {
    for (option, value) in [
        ("n", options.n as u64),
        ("concurrency", options.concurrency as u64),
        ("max_rounds", u64::from(options.max_rounds)),
    ] {
        if value == 0 {
            return Err(
                grifdata_format::BadOption::new(option, value, "must be at least 1").into(),
            );
        }
    }
    let dataset = Dataset::open(root)?;
    let instructions = unique_instructions(&dataset);
    let vocabulary = options
        .vocabulary
        .for_dataset(instructions.iter().map(|i| i.text.as_str()));
    let cache = Cache::new(&options.cache_dir);
    let host = options.host();
    let mut report = AugmentReport {
        unique_instructions: instructions.len(),
        n: options.n,
        ..AugmentReport::default()
    };
    let finished = Counter::start(progress, "paraphrasing", instructions.len() as u64);
    let mut to_fetch = Vec::new();
    for instruction in instructions {
        match cache
            .get(&options.key(&host, &instruction.text))
            .filter(|e| usable(e, options))
        {
            Some(entry) => {
                // Checked again: the rules or the vocabulary may have changed since.
                let validator = Validator::new(&instruction.text, &vocabulary);
                let mut kept = Vec::new();
                for (item, why) in validator.extend(&mut kept, entry.paraphrases, options.n) {
                    report.candidates.reject(&instruction.text, &item, &why);
                }
                report.results.push(InstructionResult {
                    instruction,
                    paraphrases: kept,
                    attempts: entry.attempts,
                    from_cache: true,
                });
                finished.add(1);
            }
            None => to_fetch.push(instruction),
        }
    }
    match &options.provider {
        Provider::Offline => {
            for instruction in to_fetch {
                let made = offline::paraphrase(&instruction.text, options.n, &vocabulary);
                report.candidates.seen += made.candidates;
                report.candidates.kept += made.kept.len() as u64;
                for (item, why) in &made.rejected {
                    report.candidates.reject(&instruction.text, item, why);
                }
                report.results.push(InstructionResult {
                    instruction,
                    paraphrases: made.kept,
                    attempts: 1,
                    from_cache: false,
                });
                finished.add(1);
            }
        }
        Provider::OpenAi(settings) => {
            let client = Client::new(settings.clone())?;
            let run = Fetch {
                options,
                cache: &cache,
                host: &host,
                vocabulary: &vocabulary,
                progress,
                finished: &finished,
            };
            fetch_remote(client, to_fetch, &run, &mut report)?;
        }
    }
    report.results.sort_by_key(|r| r.instruction.task_index);
    report.output = Some(write_paraphrases(root, &table_rows(&report, options))?);
    Ok(report)
}

/// The paraphrase table's rows of a finished run, in task order.
fn table_rows(report: &AugmentReport, options: &AugmentOptions) -> Vec<ParaphraseRow> {
    report
        .results
        .iter()
        .flat_map(|r| {
            r.paraphrases
                .iter()
                .enumerate()
                .map(|(i, text)| ParaphraseRow {
                    instruction: r.instruction.text.clone(),
                    task_index: r.instruction.task_index,
                    paraphrase_index: i as u64,
                    text: text.clone(),
                    provider: options.provider.name().to_owned(),
                    model: options.provider.model().to_owned(),
                    prompt_hash: options.prompt.hash().to_owned(),
                    attempts: r.attempts,
                })
        })
        .collect()
}

struct Shared {
    /// Cleared once the server refused constrained decoding (auto mode).
    structured_works: AtomicBool,
    requests: AtomicU64,
    prompt_tokens: AtomicU64,
    completion_tokens: AtomicU64,
    stopped: Mutex<Option<Stop>>,
    stop_flag: AtomicBool,
    next_slot: tokio::sync::Mutex<Instant>,
}

impl Shared {
    fn stop(&self, reason: Stop) {
        if let Ok(mut stopped) = self.stopped.lock() {
            stopped.get_or_insert(reason);
        }
        self.stop_flag.store(true, Ordering::SeqCst);
    }

    fn tokens(&self) -> u64 {
        self.prompt_tokens.load(Ordering::SeqCst) + self.completion_tokens.load(Ordering::SeqCst)
    }
}

/// What the remote fetch works with.
#[derive(Clone, Copy)]
struct Fetch<'a> {
    options: &'a AugmentOptions,
    cache: &'a Cache,
    host: &'a str,
    vocabulary: &'a Vocabulary,
    progress: &'a dyn Progress,
    finished: &'a Counter<'a>,
}

enum Fetched {
    /// The result, whether it is complete, and how the replies were asked for.
    Done(InstructionResult, bool, &'static str),
    NotDone(Instruction, String),
}

/// At most this many reasons go back to the model when asking again.
const HINTS_PER_REASK: usize = 6;

/// The prompt of a round: the template, then (after a round whose candidates were
/// rejected) what was wrong with them.
fn round_prompt(
    prompt: &PromptTemplate,
    instruction: &str,
    missing: usize,
    hints: &[String],
) -> String {
    let text = prompt.render(instruction, missing);
    if hints.is_empty() {
        text
    } else {
        format!(
            "{text}\n\nYour previous answer could not be used. Fix this: {}.",
            hints.join("; ")
        )
    }
}

#[allow(
    clippy::too_many_lines,
    reason = "the retry loop reads best as one piece"
)]
fn fetch_remote(
    client: Client,
    to_fetch: Vec<Instruction>,
    run: &Fetch<'_>,
    report: &mut AugmentReport,
) -> Result<()> {
    let Fetch {
        options,
        cache,
        host,
        vocabulary,
        progress,
        finished,
    } = *run;
    if to_fetch.is_empty() {
        return Ok(());
    }
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| AugmentError::Config(format!("cannot start the async runtime: {e}")))?;
    let shared = Arc::new(Shared {
        structured_works: AtomicBool::new(options.structured != Structured::Off),
        requests: AtomicU64::new(0),
        prompt_tokens: AtomicU64::new(0),
        completion_tokens: AtomicU64::new(0),
        stopped: Mutex::new(None),
        stop_flag: AtomicBool::new(false),
        next_slot: tokio::sync::Mutex::new(Instant::now()),
    });
    let client = Arc::new(client);
    let semaphore = Arc::new(tokio::sync::Semaphore::new(options.concurrency));
    let interval = options
        .requests_per_second
        .filter(|r| *r > 0.0)
        .map(|r| Duration::from_secs_f64(1.0 / r));
    let vocabulary = Arc::new(vocabulary.clone());
    let outcomes: Vec<(Fetched, CandidateStats)> = runtime.block_on(async {
        let mut set = tokio::task::JoinSet::new();
        for (position, instruction) in to_fetch.into_iter().enumerate() {
            let (client, shared, semaphore) = (client.clone(), shared.clone(), semaphore.clone());
            let vocabulary = vocabulary.clone();
            let prompt = options.prompt.clone();
            let (n, max_rounds, max_requests, max_tokens, structured) = (
                options.n,
                options.max_rounds,
                options.max_requests,
                options.max_tokens,
                options.structured,
            );
            set.spawn(async move {
                let mut stats = CandidateStats::default();
                let Ok(_permit) = semaphore.acquire_owned().await else {
                    return (
                        Fetched::NotDone(instruction, "cancelled".into()),
                        Vec::new(),
                        stats,
                    );
                };
                let mut log = Vec::new();
                let validator = Validator::new(&instruction.text, &vocabulary);
                let mut kept: Vec<String> = Vec::new();
                let mut hints: Vec<String> = Vec::new();
                let mut attempts = 0_u64;
                let mut reply_mode = "numbered_list";
                for _round in 0..max_rounds {
                    let missing = n - kept.len();
                    if missing == 0 {
                        break;
                    }
                    let text = round_prompt(&prompt, &instruction.text, missing, &hints);
                    let mut failures = 0_u32;
                    let reply = loop {
                        if shared.stop_flag.load(Ordering::SeqCst) {
                            return (Fetched::NotDone(instruction, "run stopped".into()), log, stats);
                        }
                        if max_tokens.is_some_and(|cap| shared.tokens() >= cap) {
                            shared.stop(Stop::Cap {
                                option: "max_tokens",
                                limit: max_tokens.unwrap_or(0),
                            });
                            continue;
                        }
                        let requests_before = shared.requests.fetch_add(1, Ordering::SeqCst);
                        if max_requests.is_some_and(|cap| requests_before >= cap) {
                            shared.requests.fetch_sub(1, Ordering::SeqCst);
                            shared.stop(Stop::Cap {
                                option: "max_requests",
                                limit: max_requests.unwrap_or(0),
                            });
                            continue;
                        }
                        if let Some(interval) = interval {
                            let slot = {
                                let mut next = shared.next_slot.lock().await;
                                let slot = (*next).max(Instant::now());
                                *next = slot + interval;
                                slot
                            };
                            tokio::time::sleep_until(slot.into()).await;
                        }
                        attempts += 1;
                        let schema = shared
                            .structured_works
                            .load(Ordering::SeqCst)
                            .then_some(missing);
                        match client.chat_once(&text, schema).await {
                            Ok((reply, usage)) => {
                                reply_mode = if schema.is_some() {
                                    "json_schema"
                                } else {
                                    "numbered_list"
                                };
                                shared
                                    .prompt_tokens
                                    .fetch_add(usage.prompt_tokens, Ordering::SeqCst);
                                shared
                                    .completion_tokens
                                    .fetch_add(usage.completion_tokens, Ordering::SeqCst);
                                break Some(reply);
                            }
                            Err(CallError::Retryable {
                                reason,
                                retry_after,
                            }) => {
                                failures += 1;
                                let seed = (position as u64).wrapping_mul(0x9E37_79B9)
                                    ^ u64::from(failures);
                                let wait = client.backoff(failures, retry_after, seed);
                                log.push(format!(
                                    "{:?}: try {failures} failed ({reason}); retrying in {:.2} s",
                                    crate::parse::sanitize_for_report(&instruction.text),
                                    wait.as_secs_f64()
                                ));
                                if failures >= client.settings().max_attempts {
                                    break None;
                                }
                                tokio::time::sleep(wait).await;
                            }
                            Err(CallError::NoStructuredOutput(message))
                                if structured == Structured::Auto =>
                            {
                                // Not a failure: ask again with the prompt alone.
                                if shared.structured_works.swap(false, Ordering::SeqCst) {
                                    log.push(format!(
                                        "the server has no constrained decoding ({}); using the numbered-list prompt",
                                        crate::parse::sanitize_for_report(&message)
                                    ));
                                }
                                shared.requests.fetch_sub(1, Ordering::SeqCst);
                                attempts -= 1;
                            }
                            Err(CallError::NoStructuredOutput(message)) => {
                                let message = format!(
                                    "the server refused constrained decoding (HTTP 400: {message}); run with structured output off or auto"
                                );
                                shared.stop(Stop::Fatal(message.clone()));
                                return (Fetched::NotDone(instruction, message), log, stats);
                            }
                            Err(CallError::Fatal(message)) => {
                                shared.stop(Stop::Fatal(message.clone()));
                                return (Fetched::NotDone(instruction, message), log, stats);
                            }
                        }
                    };
                    let Some(reply) = reply else {
                        let reason = format!("gave up after {failures} failed tries");
                        return (Fetched::NotDone(instruction, reason), log, stats);
                    };
                    let items = if reply_mode == "json_schema" {
                        crate::parse::parse_json_items(&reply)
                    } else {
                        parse_items(&reply)
                    };
                    let before = kept.len();
                    stats.seen += items.len() as u64;
                    hints.clear();
                    for (item, why) in validator.extend(&mut kept, items, n) {
                        log.push(format!("{:?}: rejected {item:?} ({why})", instruction.text));
                        stats.reject(&instruction.text, &item, &why);
                        let hint = why.hint();
                        if !hints.contains(&hint) && hints.len() < HINTS_PER_REASK {
                            hints.push(hint);
                        }
                    }
                    stats.kept += (kept.len() - before) as u64;
                }
                let complete = kept.len() >= n;
                (
                    Fetched::Done(
                        InstructionResult {
                            instruction,
                            paraphrases: kept,
                            attempts,
                            from_cache: false,
                        },
                        complete,
                        reply_mode,
                    ),
                    log,
                    stats,
                )
            });
        }
        let mut outcomes = Vec::new();
        while let Some(joined) = set.join_next().await {
            if let Ok((outcome, log, stats)) = joined {
                if options.log_requests {
                    for line in log {
                        progress.line(&line);
                    }
                }
                if let Fetched::Done(result, complete, reply_mode) = &outcome {
                    // Written as it arrives: a killed run resumes from here.
                    let key = options.key(host, &result.instruction.text);
                    let entry = CachedParaphrases {
                        instruction: result.instruction.text.clone(),
                        paraphrases: result.paraphrases.clone(),
                        complete: *complete,
                        attempts: result.attempts,
                        provider: options.provider.name().to_owned(),
                        model: options.provider.model().to_owned(),
                        prompt_hash: options.prompt.hash().to_owned(),
                        reply_mode: (*reply_mode).to_owned(),
                    };
                    if let Err(e) = cache.put(&key, &entry) {
                        progress.line(&format!("warning: {e}"));
                    }
                    finished.add(1);
                }
                outcomes.push((outcome, stats));
            }
        }
        outcomes
    });
    for (outcome, stats) in outcomes {
        report.candidates.merge(stats);
        match outcome {
            Fetched::Done(result, _, _) => report.results.push(result),
            Fetched::NotDone(instruction, reason) => {
                report.not_done.push((instruction.text, reason));
            }
        }
    }
    report.not_done.sort();
    report.requests = shared.requests.load(Ordering::SeqCst);
    report.usage = Usage {
        prompt_tokens: shared.prompt_tokens.load(Ordering::SeqCst),
        completion_tokens: shared.completion_tokens.load(Ordering::SeqCst),
    };
    if let Ok(stopped) = shared.stopped.lock() {
        report.stopped.clone_from(&stopped);
    }
    Ok(())
}

/// What [`audit`] found in an existing `meta/grif/paraphrases.parquet`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Audit {
    /// Rows read.
    pub rows: usize,
    /// Rows the current rules reject: (instruction, paraphrase, reason), in table order.
    pub rejected: Vec<(String, String, Rejection)>,
    /// The table rewritten without them (`prune`), if it was.
    pub pruned: Option<PathBuf>,
}

/// Checks the dataset's paraphrase table with the current rules and `options.vocabulary`,
/// sending nothing. With `prune`, rewrites the table without the rejected rows (staged, then
/// renamed: a killed run leaves the old table).
pub fn audit(root: &Path, options: &AugmentOptions, prune: bool) -> Result<Audit> {
    let dataset = Dataset::open(root)?;
    let instructions = unique_instructions(&dataset);
    let vocabulary = options
        .vocabulary
        .for_dataset(instructions.iter().map(|i| i.text.as_str()));
    let Some(rows) = grifdata_format::paraphrases::read_paraphrases(root)? else {
        return Ok(Audit::default());
    };
    let mut report = Audit {
        rows: rows.len(),
        ..Audit::default()
    };
    let mut keep: Vec<ParaphraseRow> = Vec::new();
    let mut validators: std::collections::HashMap<String, (Validator<'_>, Vec<String>)> =
        std::collections::HashMap::new();
    for row in rows {
        let (validator, kept) = validators
            .entry(row.instruction.clone())
            .or_insert_with(|| (Validator::new(&row.instruction, &vocabulary), Vec::new()));
        match validator.check(&row.text, kept) {
            Ok(()) => {
                kept.push(row.text.clone());
                keep.push(row);
            }
            Err(why) => report.rejected.push((row.instruction, row.text, why)),
        }
    }
    if prune && !report.rejected.is_empty() {
        // Indices stay dense per instruction.
        let mut next: std::collections::HashMap<String, u64> = std::collections::HashMap::new();
        for row in &mut keep {
            let index = next.entry(row.instruction.clone()).or_insert(0);
            row.paraphrase_index = *index;
            *index += 1;
        }
        report.pruned = Some(write_paraphrases(root, &keep)?);
    }
    Ok(report)
}
