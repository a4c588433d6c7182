//! The one place that turns a command's outcome into an exit code and prints errors.

use std::process::ExitCode;

/// Documented exit codes (ARCHITECTURE.md, README.md).
pub mod code {
    /// Everything succeeded.
    pub const OK: u8 = 0;
    /// An error: nothing, or nothing more, was done.
    pub const ERROR: u8 = 1;
    /// Bad command-line usage (clap exits with this code itself).
    #[allow(dead_code, reason = "documents the code clap uses for usage errors")]
    pub const USAGE: u8 = 2;
    /// The command finished but skipped or dropped records; its report says which.
    pub const PARTIAL: u8 = 3;
}

/// How a command ended when it did not fail outright.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Finished, nothing lost.
    Clean,
    /// Finished, but `skipped` records were left out (exit 3).
    #[allow(
        dead_code,
        reason = "used by ingest and augment, which report skipped records"
    )]
    Partial {
        /// How many records were skipped.
        skipped: u64,
    },
    /// The command found problems and has already reported them (exit 1).
    Failed,
}

/// Prints the error chain (one line) and maps the outcome to the process exit code.
pub fn report(outcome: anyhow::Result<Outcome>) -> ExitCode {
    match outcome {
        Ok(Outcome::Clean) => ExitCode::from(code::OK),
        Ok(Outcome::Partial { .. }) => ExitCode::from(code::PARTIAL),
        Ok(Outcome::Failed) => ExitCode::from(code::ERROR),
        Err(error) => {
            crate::output::error_line(&format!("error: {}", crate::flags::render(&error)));
            ExitCode::from(code::ERROR)
        }
    }
}
