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
    /// Run the pipeline end to end on embedded sample data and show the result.
    ///
    /// Today this covers the dataset layer: it writes a sample dataset with real JPEG
    /// frames, validates it and summarizes it. Later stages join as they land.
    Demo(DemoArgs),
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
}
