//! One module per verb; `run` dispatches.

mod augment;
mod demo;
mod info;
mod ingest;
mod merge;
mod plan;
mod policy;
mod split;
mod sweep;
mod synth;
mod train;
mod validate;

use crate::cli::{Cli, Command};
use crate::exit::Outcome;

/// Runs the parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<Outcome> {
    match cli.command {
        Command::Ingest(args) => ingest::run(&args, cli.quiet),
        Command::Synth(args) => synth::run(&args, cli.quiet),
        Command::Merge(args) => merge::run(&args, cli.quiet),
        Command::Split(args) => split::run(&args),
        Command::Plan(args) => plan::run(&args, cli.quiet),
        Command::Train(args) => train::run(&args, cli.quiet),
        Command::Pretrain(args) => train::pretrain(&args, cli.quiet),
        Command::TrainPolicy(args) => policy::train(&args, cli.quiet),
        Command::Rollout(args) => policy::rollout(&args, cli.quiet),
        Command::Eval(args) => train::eval(&args),
        Command::Sweep(args) => sweep::run(&args, cli.quiet),
        Command::Info(args) => info::run(&args),
        Command::Validate(args) => validate::run(&args, cli.quiet),
        Command::Augment(args) => augment::run(&args, cli.quiet),
        Command::Demo(args) => demo::run(&args, cli.quiet),
    }
}

/// `1234567` as `1,234,567`.
pub fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, ch) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

/// Bytes as a short human string (`12.3 MB`).
/// `PATH: N episodes, N frames, N tasks, N data files (SIZE)`: what a written dataset holds,
/// as ingest and merge print it.
pub fn written_line(summary: &grifdata_format::WriteSummary) -> String {
    format!(
        "{}: {} episodes, {} frames, {} tasks, {} data files ({})",
        summary.path.display(),
        thousands(summary.episodes),
        thousands(summary.frames),
        summary.tasks,
        summary.data_files,
        human_bytes(grifdata_format::reader::directory_size(&summary.path).unwrap_or(0)),
    )
}

pub fn human_bytes(bytes: u64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1000.0 && unit + 1 < units.len() {
        value /= 1000.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{value:.1} {}", units[unit])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_numbers_for_people() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(1_234_567), "1,234,567");
        assert_eq!(thousands(100), "100");
        assert_eq!(human_bytes(999), "999 B");
        assert_eq!(human_bytes(12_345_678), "12.3 MB");
    }
}
