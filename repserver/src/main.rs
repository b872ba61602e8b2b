//! `arcrl-repserver`: the representation server process (normally started by `arcrl up`).

use clap::Parser;

/// The representation server: refits φ (ARC or a baseline) from fresh rollouts and serves φ(s).
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    args: arcrl_repserver::server::RepserverArgs,
}

fn main() -> anyhow::Result<()> {
    arcrl_shared::exit::exit_if_refused_write(arcrl_repserver::server::run(Cli::parse().args))
}
