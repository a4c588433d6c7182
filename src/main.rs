//! `grifdata`: robot trajectories to a curated, LeRobot-compatible dataset, and GRIF training
//! on it. This binary is glue: argument parsing, progress, output and exit codes; the work is
//! done by the `grifdata-*` library crates (see ARCHITECTURE.md).
//!
//! Exit codes: 0 ok, 1 error, 2 usage, 3 finished but skipped or dropped records.

mod cli;
mod commands;
mod exit;
mod output;
mod progress;

use clap::Parser;

// The trainer allocates its per-step buffers afresh; mimalloc keeps freed blocks for reuse
// where glibc unmaps large ones, which cost a page fault per page every step.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    grifdata_train::keep_freed_memory();
    let cli = cli::Cli::parse();
    let outcome = commands::run(cli);
    exit::report(outcome)
}
