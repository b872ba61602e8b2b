//! `arcrl`: the user-facing command — benchmarks now; training, launch, monitoring as they land.

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bench;

/// arcrl: Actionable Representations for Control, as cooperating processes.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure the speed of parts of the system (one JSON object per line with --json).
    Bench {
        #[command(subcommand)]
        what: bench::BenchCommand,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Bench { what } => bench::run(what),
    }
}
