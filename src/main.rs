//! `grifdata`: robot trajectories to a curated, LeRobot-compatible dataset, and GRIF training
//! on it. This binary is glue: argument parsing, progress, output and exit codes; the work is
//! done by the `grifdata-*` library crates (see ARCHITECTURE.md).
//!
//! Exit codes: 0 ok, 1 error, 2 usage, 3 finished but skipped or dropped records.

mod cli;
mod commands;
mod exit;
mod flags;
mod output;
mod progress;

use clap::{CommandFactory, FromArgMatches};

// The trainer allocates its per-step buffers afresh; mimalloc keeps freed blocks for reuse
// where glibc unmaps large ones, which cost a page fault per page every step.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc v3's `mi_option_t`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc never to hand freed memory back to the OS: a training step frees and
/// reallocates the same ~100 MB, and each purge made those pages fault and be zeroed again
/// (a quarter of a step in the profile). A process-wide setting, so the binary makes it.
fn keep_freed_memory() {
    // SAFETY: sets one integer option of mimalloc's before any thread starts; no memory is
    // touched.
    #[allow(unsafe_code, reason = "mimalloc's option setter is a C function")]
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
    }
}

/// Turns transparent huge pages off for this process (Linux; a no-op elsewhere or if the
/// kernel refuses). An ingest is short and touches its memory once: with THP every first
/// touch of a 2 MiB region zeroes all of it, and mimalloc commits about 86 MiB for the
/// ingest benchmark's 1,000 frames where 4 KiB pages touch 27 MiB. On this 2-core VM that
/// zeroing was 6-7% of an ingest's CPU in a profile (`clear_page_erms`); without THP, 20
/// interleaved runs each gave a median 8% less wall time and 5% less CPU
/// (`bench/results/2026-12-22-ingest-pipeline.md`). Training keeps THP (its buffers live
/// for the whole run).
pub(crate) fn no_huge_pages() {
    #[cfg(target_os = "linux")]
    // SAFETY: prctl(PR_SET_THP_DISABLE, 1, 0, 0, 0) only sets a flag of this process.
    #[allow(unsafe_code, reason = "prctl is a C function")]
    unsafe {
        libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0);
    }
}

fn main() -> std::process::ExitCode {
    keep_freed_memory();
    // `--version` names the JPEG decoder of this build, which decides ingest's speed.
    let long_version = format!(
        "{}\nJPEG decoder: {}",
        env!("CARGO_PKG_VERSION"),
        grifdata_ingest::jpeg::Decoder::active().describe()
    );
    // Leaked once: clap keeps its version text for the whole process.
    let long_version: &'static str = Box::leak(long_version.into_boxed_str());
    let matches = cli::Cli::command().long_version(long_version).get_matches();
    let cli = cli::Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let outcome = commands::run(cli);
    exit::report(outcome)
}
