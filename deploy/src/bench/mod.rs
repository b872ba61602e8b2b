//! `arcrl bench ...`: speed measurements printed as JSON lines, never asserted in tests; one
//! file per benchmark, the statistics they share here.

use anyhow::Result;
use clap::Subcommand;

mod checkpoint_io;
mod dact_matrix;
mod env_steps;
mod phi_service;
mod pipeline_rate;
mod trpo_update;
mod zenoh_link;

/// What to measure.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Environment steps per second on one core (random actions, resets included) and reset time.
    Envs {
        /// Print one JSON object per environment instead of a table.
        #[arg(long)]
        json: bool,
        /// Minimum wall time per environment (seconds).
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Only these environments (default: all presets).
        #[arg(long, value_delimiter = ',')]
        only: Vec<String>,
    },
    /// Wall time of one TRPO iteration (gradient, CG, line search, value fit) on the paper's
    /// nav2d batch (100 × 50) and Ant batch (250 × 200) with the 150-100-50 policy.
    Trpo {
        /// Print one JSON object per batch instead of a table.
        #[arg(long)]
        json: bool,
        /// Timed iterations per batch (after one warm-up).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// Wall time of the full D_act matrix: 2048 goals × 256 states with the Ant's dimensions
    /// (state 15, action 8) and the 150-100-50 policy: profile forward pass plus one GEMM.
    Dact {
        /// Print one JSON object instead of a sentence.
        #[arg(long)]
        json: bool,
        /// Goal states N.
        #[arg(long, default_value_t = 2048)]
        goals: usize,
        /// States M averaged over.
        #[arg(long, default_value_t = 256)]
        states: usize,
        /// Timed repeats (median reported, after one warm-up).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// Round trip of the `arcrl/phi` request-response service (server on its own thread and
    /// node, client here) for batches of states, next to evaluating the same φ in this process
    /// (the baseline: what the transport adds). φ has the Ant's state dimension by default.
    Phi {
        /// Print one JSON object per batch size instead of a table.
        #[arg(long)]
        json: bool,
        /// Batch sizes (states per request).
        #[arg(long, value_delimiter = ',', default_value = "1,16,256,4096,65536")]
        batches: Vec<usize>,
        /// State dimension.
        #[arg(long, default_value_t = 15)]
        state_dim: usize,
        /// Seconds of timed requests per batch size.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
    },
    /// Environment steps per second of the in-process trainer, of the actor → learner pipeline
    /// (`arcrl up` without the representation server: like with like, the GCP alone) and, when the
    /// preset interleaves ARC, of `arcrl up` with its representation server refitting beside it;
    /// the pipeline's ratio to the in-process trainer, the representation server's (interleaved
    /// over GCP-only), mean and spread over `--repeats` rounds run back to back, and the traffic
    /// through the rollout service. Evaluation is switched off in every run.
    Pipeline {
        /// Print one JSON object instead of a sentence.
        #[arg(long)]
        json: bool,
        /// Preset.
        #[arg(long, default_value = "nav2d-wall")]
        preset: String,
        /// Actor processes.
        #[arg(long, default_value_t = 2)]
        actors: usize,
        /// Iterations of each run.
        #[arg(long, default_value_t = 40)]
        iterations: usize,
        /// Rounds of the (two or three) runs, alternating, for the spread of each ratio.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Further config overrides for every run.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Rollout traffic from an actor's shared memory to the learner's, over `arcrl bridge`
    /// (spoke → Zenoh loopback TCP → hub, two real bridge processes) against a publisher on the
    /// learner's own shared memory, in one run: one-way latency of a batch sent alone
    /// (p50/p99) and throughput of batches sent back to back, with the preset's batch layout.
    Bridge {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Preset whose batch layout is sent.
        #[arg(long, default_value = "nav2d-wall")]
        preset: String,
        /// Batches per measurement (latency and throughput, each path).
        #[arg(long, default_value_t = 300)]
        batches: usize,
    },
    /// Wall time of the learner's per-iteration checkpoint (write, fsync, rename) for the
    /// nav2d-wall and ant presets, with its size; compare with `bench trpo`'s iteration time.
    Checkpoint {
        /// Print one JSON object per preset instead of a table.
        #[arg(long)]
        json: bool,
        /// Timed checkpoints per preset.
        #[arg(long, default_value_t = 20)]
        repeats: usize,
    },
}

/// Runs one benchmark command.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Envs { json, seconds, only } => env_steps::run(json, seconds, &only),
        BenchCommand::Trpo { json, repeats } => trpo_update::run(json, repeats),
        BenchCommand::Dact { json, goals, states, repeats } => dact_matrix::run(json, goals, states, repeats),
        BenchCommand::Phi { json, batches, state_dim, seconds } => {
            phi_service::run(json, &batches, state_dim, seconds)
        }
        BenchCommand::Pipeline { json, preset, actors, iterations, repeats, overrides } => {
            pipeline_rate::run(json, &preset, actors, iterations, repeats.max(1), overrides)
        }
        BenchCommand::Checkpoint { json, repeats } => checkpoint_io::run(json, repeats),
        BenchCommand::Bridge { json, preset, batches } => zenoh_link::run(json, &preset, batches.max(10)),
    }
}

/// Mean and sample standard deviation.
pub(super) fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

/// Median and 99th percentile of `v` (sorted in place), in µs.
pub(super) fn percentiles_us(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] * 1e6;
    (at(0.5), at(0.99))
}
