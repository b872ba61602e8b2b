//! `arcrl-learner`: the TRPO learner process (normally started by `arcrl up`).

use clap::Parser;

/// The TRPO learner: assembles rollout batches from the actors and publishes new policy versions.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    args: arcrl_learner::pipeline::LearnerArgs,
}

fn main() -> anyhow::Result<()> {
    arcrl_shared::exit::exit_if_refused_write(arcrl_learner::pipeline::run(Cli::parse().args))
}
