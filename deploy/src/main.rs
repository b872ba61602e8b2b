//! `arcrl`: the user-facing command: in-process training and benchmarks (launch and monitoring as they land).

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bench;
mod train;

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
    /// Train a preset's policy in this one process (the reference for the multi-process pipeline).
    Train(train::TrainArgs),
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Bench { what } => bench::run(what),
        Command::Train(args) => train::run(args),
    }
}
