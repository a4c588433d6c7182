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
    options.structured = match args.structured {
        crate::cli::StructuredArg::Auto => grifdata_augment::Structured::Auto,
        crate::cli::StructuredArg::On => grifdata_augment::Structured::On,
        crate::cli::StructuredArg::Off => grifdata_augment::Structured::Off,
    };
    if let Some(path) = &args.vocabulary {
        options.vocabulary = grifdata_augment::Vocabulary::from_file(path)?;
    }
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
    if args.audit {
        return audit(args, &options);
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
    if args.json {
        output::json(&report_json(&report, &options))?;
    } else {
        for line in report_lines(&report, &options) {
            output::data_line(&line);
        }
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

/// Lines of shorts and failures listed before the rest are only counted.
const LISTED: usize = 20;

/// The report a person reads at the end of a run.
fn report_lines(report: &grifdata_augment::AugmentReport, options: &AugmentOptions) -> Vec<String> {
    let written: usize = report.results.iter().map(|r| r.paraphrases.len()).sum();
    let short = report.short();
    let c = &report.candidates;
    let mut lines = vec![
        format!(
            "augment ({} provider, model {}): {} unique instructions, {} from cache, {} fetched",
            options.provider.name(),
            options.provider.model(),
            thousands(report.unique_instructions as u64),
            thousands(report.from_cache() as u64),
            thousands((report.results.len() - report.from_cache()) as u64),
        ),
        format!(
            "instructions  done {} ({} with all {}, {} short), failed {}",
            thousands(report.results.len() as u64),
            thousands((report.results.len() - short.len()) as u64),
            report.n,
            thousands(short.len() as u64),
            thousands(report.not_done.len() as u64)
        ),
        format!(
            "candidates    seen {}, kept {}, rejected {}",
            thousands(c.seen),
            thousands(c.kept),
            thousands(c.rejected_total())
        ),
        format!(
            "requests      {}, tokens {} (prompt {}, completion {})",
            thousands(report.requests),
            thousands(report.usage.total()),
            thousands(report.usage.prompt_tokens),
            thousands(report.usage.completion_tokens)
        ),
    ];
    if !c.rejected.is_empty() {
        lines.push("rejected by reason:".into());
        let mut reasons: Vec<_> = c.rejected.iter().collect();
        reasons.sort_by(|a, b| b.1.count.cmp(&a.1.count).then(a.0.cmp(b.0)));
        for (name, r) in reasons {
            lines.push(format!("  {name:<22} {:>7}", thousands(r.count)));
            for (instruction, candidate, why) in &r.examples {
                lines.push(format!("      {instruction:?} -> {candidate:?} ({why})"));
            }
        }
    }
    if let Some(path) = &report.output {
        lines.push(format!(
            "wrote {} paraphrases to {}",
            thousands(written as u64),
            path.display()
        ));
    }
    for s in short.iter().take(LISTED) {
        lines.push(format!(
            "short: {:?} has {} of {} paraphrases (training uses the original and these)",
            s.instruction.text,
            s.paraphrases.len(),
            report.n
        ));
    }
    if short.len() > LISTED {
        lines.push(format!(
            "... and {} more short instructions",
            short.len() - LISTED
        ));
    }
    for (instruction, reason) in &report.not_done {
        lines.push(format!("not done: {instruction:?}: {reason}"));
    }
    lines
}

fn report_json(
    report: &grifdata_augment::AugmentReport,
    options: &AugmentOptions,
) -> serde_json::Value {
    serde_json::json!({
        "provider": options.provider.name(),
        "model": options.provider.model(),
        "unique_instructions": report.unique_instructions,
        "n": report.n,
        "done": report.results.len(),
        "from_cache": report.from_cache(),
        "short": report.short().iter().map(|r| serde_json::json!({
            "instruction": r.instruction.text, "paraphrases": r.paraphrases.len()
        })).collect::<Vec<_>>(),
        "failed": report.not_done.iter().map(|(i, why)| serde_json::json!({
            "instruction": i, "reason": why
        })).collect::<Vec<_>>(),
        "candidates": report.candidates,
        "requests": report.requests,
        "tokens": {"prompt": report.usage.prompt_tokens, "completion": report.usage.completion_tokens},
        "output": report.output,
        "stopped": report.stopped.as_ref().map(ToString::to_string),
    })
}

/// `grifdata augment --audit [--prune]`.
fn audit(args: &AugmentArgs, options: &AugmentOptions) -> anyhow::Result<Outcome> {
    let found = grifdata_augment::audit(&args.dataset, options, args.prune)?;
    if args.json {
        output::json(&serde_json::json!({
            "rows": found.rows,
            "rejected": found.rejected.iter().map(|(i, p, why)| serde_json::json!({
                "instruction": i, "paraphrase": p, "reason": why.name(), "detail": why.to_string()
            })).collect::<Vec<_>>(),
            "pruned": found.pruned,
        }))?;
    } else {
        output::data_line(&format!(
            "audit: {} of {} paraphrases would now be rejected",
            thousands(found.rejected.len() as u64),
            thousands(found.rows as u64)
        ));
        for (instruction, paraphrase, why) in &found.rejected {
            output::data_line(&format!("  {instruction:?} -> {paraphrase:?}: {why}"));
        }
        match &found.pruned {
            Some(path) => output::note(&format!("pruned: rewrote {}", path.display())),
            None if !found.rejected.is_empty() => {
                output::note("nothing changed; pass --prune to remove these rows");
            }
            None => {}
        }
    }
    Ok(if found.rejected.is_empty() || found.pruned.is_some() {
        Outcome::Clean
    } else {
        Outcome::Partial {
            skipped: found.rejected.len() as u64,
        }
    })
}
