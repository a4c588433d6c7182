//! `grifdata augment DATASET`.

use std::time::Duration;

use anyhow::bail;
use grifdata_augment::{
    ApiKey, AugmentOptions, OpenAiSettings, PromptTemplate, Provider, augment, dry_run,
    unique_instructions,
};
use grifdata_format::Dataset;

use super::thousands;
use crate::cli::{AugmentArgs, ProviderKind};
use crate::exit::Outcome;
use crate::{output, progress};

/// Environment variables read for the API key, in order.
pub const API_KEY_VARIABLES: [&str; 2] = ["GRIFDATA_LLM_API_KEY", "OPENAI_API_KEY"];

fn options(args: &AugmentArgs) -> anyhow::Result<AugmentOptions> {
    let provider = match args.provider {
        ProviderKind::Offline => Provider::Offline,
        ProviderKind::Openai => {
            let key = API_KEY_VARIABLES
                .iter()
                .find_map(|name| std::env::var(name).ok().and_then(|v| ApiKey::new(&v)));
            let mut settings = OpenAiSettings::new(&args.base_url, &args.model, key);
            settings.temperature = args.temperature;
            settings.max_completion_tokens = args.max_completion_tokens;
            if !(args.timeout_secs > 0.0 && args.timeout_secs.is_finite()) {
                bail!("--timeout-secs must be a positive number of seconds");
            }
            settings.timeout = Duration::from_secs_f64(args.timeout_secs);
            Provider::OpenAi(settings)
        }
    };
    let mut options = AugmentOptions::new(provider, &args.dataset);
    options.n = args.n;
    options.concurrency = args.concurrency;
    options.requests_per_second = args.rps;
    options.max_requests = args.max_requests;
    options.max_tokens = args.max_tokens;
    options.max_rounds = args.rounds;
    if let Some(prompt) = &args.prompt {
        options.prompt = PromptTemplate::from_file(prompt)?;
    }
    if let Some(dir) = &args.cache_dir {
        options.cache_dir.clone_from(dir);
    }
    options.retry_incomplete = args.retry_incomplete;
    options.log_requests = args.verbose;
    Ok(options)
}

pub fn run(args: &AugmentArgs, quiet: bool) -> anyhow::Result<Outcome> {
    let options = options(args)?;
    let dataset = Dataset::open(&args.dataset)?;
    let instructions = unique_instructions(&dataset);
    if args.verbose
        && let Provider::OpenAi(settings) = &options.provider
    {
        output::note(&format!(
            "provider openai: {} model {} (API key {})",
            settings.base_url,
            settings.model,
            if settings.api_key.is_some() {
                "set"
            } else {
                "not set"
            }
        ));
    }
    if args.dry_run {
        let plan = dry_run(&instructions, &options);
        output::data_line(&format!(
            "{} unique instructions: {} cached, {} to do; about {} tokens ({} provider)",
            thousands(plan.unique as u64),
            thousands(plan.cached as u64),
            thousands(plan.to_do as u64),
            thousands(plan.estimated_tokens),
            options.provider.name()
        ));
        return Ok(Outcome::Clean);
    }
    let bar = progress::Bar::new("instructions", quiet);
    let report = augment(&args.dataset, &options, &bar)?;
    bar.finish();
    let written: usize = report.results.iter().map(|r| r.paraphrases.len()).sum();
    output::data_line(&format!(
        "{} unique instructions: {} from cache, {} fetched, {} not done",
        thousands(report.unique_instructions as u64),
        thousands(report.from_cache() as u64),
        thousands((report.results.len() - report.from_cache()) as u64),
        thousands(report.not_done.len() as u64),
    ));
    output::data_line(&format!(
        "requests {}, tokens {} (prompt {}, completion {})",
        thousands(report.requests),
        thousands(report.usage.total()),
        thousands(report.usage.prompt_tokens),
        thousands(report.usage.completion_tokens)
    ));
    if let Some(path) = &report.output {
        output::data_line(&format!(
            "wrote {} paraphrases to {}",
            thousands(written as u64),
            path.display()
        ));
    }
    for short in report.short() {
        output::data_line(&format!(
            "short: {:?} has {} of {} paraphrases",
            short.instruction.text,
            short.paraphrases.len(),
            report.n
        ));
    }
    for (instruction, reason) in &report.not_done {
        output::data_line(&format!("not done: {instruction:?}: {reason}"));
    }
    match &report.stopped {
        Some(grifdata_augment::Stop::Fatal(reason)) => {
            bail!("augment stopped: {reason}; finished instructions are saved and cached");
        }
        Some(grifdata_augment::Stop::Cap { option, limit }) => {
            output::note(&format!(
                "stopped early: {} {limit} reached; rerun to continue from the cache",
                crate::flags::flag(option)
            ));
        }
        None => {}
    }
    let incomplete = (report.short().len() + report.not_done.len()) as u64;
    Ok(if incomplete > 0 {
        Outcome::Partial {
            skipped: incomplete,
        }
    } else {
        Outcome::Clean
    })
}
