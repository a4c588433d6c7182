//! What the step benchmarks share: the median, one round of a PyTorch twin (its lines
//! echoed under the round, its `STEP_MS` read back as the round's ratio), and the summary.

use std::path::Path;
use std::process::Command;

/// The median of `v` (the upper one of an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The twin `script` run by `python` with `--threads` and `--batch` (a benchmark adds its
/// own arguments after them).
pub fn twin_command(python: &Path, script: &Path, threads: usize, batch: usize) -> Command {
    let mut cmd = Command::new(python);
    cmd.arg(script).args([
        "--threads",
        &threads.to_string(),
        "--batch",
        &batch.to_string(),
    ]);
    cmd
}

/// Runs the twin `cmd` once: echoes what it prints under `round`, and returns grifdata's
/// step time `ours_ms` over the twin's (`STEP_MS <ms>` on its output), printed as the
/// round's ratio; `None` when the twin printed no time.
pub fn twin_round(cmd: &mut Command, round: usize, ours_ms: f64) -> Option<f64> {
    let out = cmd.output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    for line in text.lines().filter(|l| !l.starts_with("STEP_MS")) {
        println!("round {round}: {line}");
    }
    print!("{}", String::from_utf8_lossy(&out.stderr));
    let ms = text
        .lines()
        .find_map(|l| l.strip_prefix("STEP_MS "))
        .and_then(|v| v.trim().parse::<f64>().ok())?;
    println!("round {round}: ratio {:.2}", ours_ms / ms);
    Some(ours_ms / ms)
}

/// Prints the median of the rounds' ratios for the step named `what`.
pub fn print_ratio(what: &str, ratios: &[f64]) {
    if !ratios.is_empty() {
        println!(
            "ratio grifdata / PyTorch {what} time: {:.2} (median of {} rounds; <= 1.0 means grifdata is at least as fast)",
            median(ratios.to_vec()),
            ratios.len()
        );
    }
}
