//! Everything grifdata prints. stdout carries data (tables, JSON); diagnostics go to stderr.
#![allow(
    clippy::print_stdout,
    clippy::print_stderr,
    reason = "this module is the CLI's output"
)]

use std::io::Write;

/// Prints a line of data to stdout.
pub fn data_line(text: &str) {
    let mut out = std::io::stdout().lock();
    // A closed pipe (`grifdata info | head`) is not an error worth reporting.
    let _ = writeln!(out, "{text}");
}

/// Prints a value as pretty JSON to stdout.
pub fn json<T: serde::Serialize>(value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    data_line(&text);
    Ok(())
}

/// Prints a diagnostic line to stderr.
pub fn note(text: &str) {
    eprintln!("{text}");
}

/// Prints an error line to stderr.
pub fn error_line(text: &str) {
    eprintln!("{text}");
}
