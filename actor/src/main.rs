//! `arcrl-actor`: one simulation actor process (normally started by `arcrl up`).

use clap::Parser;

/// A simulation actor: steps its environments with the newest policy and publishes trajectory batches.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    args: arcrl_actor::ActorArgs,
}

fn main() -> anyhow::Result<()> {
    arcrl_actor::run(Cli::parse().args)
}
