//! The `arcrl` command: launch a run, train in-process, benchmark, monitor, draw figures; and the
//! process roles `arcrl up` starts. `main.rs` (and the system tests' copy of the command) call [`main`].

use anyhow::Result;
use arcrl_shared::exit::{exit_if_refused_write, INTERRUPTED};
use clap::{Parser, Subcommand};

pub mod analysis;
pub mod bench;
pub mod downstream;
pub mod experiment;
pub mod launch;
pub mod methods;
pub mod multihost;

use analysis::{figures, plot, render};
use downstream::{embed, source};
use launch::{monitor, train, up};
use multihost::{bridge, join};

/// arcrl: Actionable Representations for Control, as cooperating processes.
#[derive(Parser)]
#[command(name = "arcrl", version, about, long_about = None)]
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
    /// Launch a run: the learner, N actor processes and the representation server over iceoryx2 shared memory, supervised (`--resume` continues one).
    Up(up::UpArgs),
    /// One actor process (what `arcrl up` starts; also installed as `arcrl-actor`).
    Actor(arcrl_actor::ActorArgs),
    /// The learner process (what `arcrl up` starts; also installed as `arcrl-learner`).
    Learner(arcrl_learner::pipeline::LearnerArgs),
    /// The representation server (what `arcrl up` starts with `repr.enabled`; also `arcrl-repserver`).
    Repserver(arcrl_repserver::server::RepserverArgs),
    /// Add this host's actors to a run on another host whose `arcrl up` listens with `--listen <ENDPOINT>` (over Zenoh; supervised here).
    Join(join::JoinArgs),
    /// Carry a run's services between this host's shared memory and Zenoh (what `arcrl up --listen` and `arcrl join` start).
    Bridge(bridge::BridgeArgs),
    /// Make a finished GCP run a source for downstream runs: fit the baseline representations on its dataset, and with --out write a self-contained pretrained source.
    Source(source::SourceArgs),
    /// Embed states (CSV on stdin, one state a line) with a run's newest φ checkpoint; CSV on stdout.
    Embed(embed::EmbedArgs),
    /// Live terminal dashboard of a run (attaches to a running one, replays a finished one).
    Monitor(monitor::MonitorArgs),
    /// Learning-curve PNGs (return, success, KL, entropy, lag, φ loss) into each run's plots/.
    Plot(plot::PlotArgs),
    /// Draw a run's policy at work: deterministic evaluation episodes top-down (paths, starts, goal boxes, walls) as plots/render.png and an animated plots/render.gif.
    Render(render::RenderArgs),
    /// The paper's figures from a finished run, with their numbers: figure 4 (latent maps) for nav2d runs, figure 5 (perturbation analysis) for wheeled, ant and pusher runs.
    Figures(figures::FiguresArgs),
    /// Run a grid of runs (method × sweep value × seed) from an experiment file, resumably and in shards, and report it (best sweep value per method, mean ± sd over seeds, curves with bands).
    Experiment(experiment::ExperimentArgs),
}

/// Parses the command line and runs the command it names.
pub fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Bench { what } => bench::run(what),
        Command::Train(args) => train::run(args),
        Command::Up(args) => up::run(args).inspect_err(|e| {
            if let Some(stop) = e.downcast_ref::<up::Interrupted>() {
                eprintln!("arcrl up: {stop}");
                std::process::exit(INTERRUPTED);
            }
        }),
        Command::Actor(args) => arcrl_actor::run(args),
        Command::Learner(args) => exit_if_refused_write(arcrl_learner::pipeline::run(args)),
        Command::Repserver(args) => exit_if_refused_write(arcrl_repserver::server::run(args)),
        Command::Join(args) => join::run(args),
        Command::Bridge(args) => bridge::run(args),
        Command::Embed(args) => embed::run(args),
        Command::Source(args) => source::run(args),
        Command::Figures(args) => figures::run(args),
        Command::Monitor(args) => monitor::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Render(args) => render::run(args),
        Command::Experiment(args) => experiment::run(args),
    }
}
