//! `arcrl bench ...`: speed measurements printed as JSON lines, never asserted in tests.

use anyhow::Result;
use arcrl_shared::env::{make_env, EnvConfig, ENV_NAMES};
use arcrl_shared::rng::Rng;
use clap::Subcommand;
use std::time::Instant;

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
        BenchCommand::Envs { json, seconds, only } => bench_envs(json, seconds, &only),
        BenchCommand::Trpo { json, repeats } => bench_trpo(json, repeats),
        BenchCommand::Dact { json, goals, states, repeats } => bench_dact(json, goals, states, repeats),
        BenchCommand::Phi { json, batches, state_dim, seconds } => {
            bench_phi(json, &batches, state_dim, seconds)
        }
        BenchCommand::Pipeline { json, preset, actors, iterations, repeats, overrides } => {
            bench_pipeline(json, &preset, actors, iterations, repeats.max(1), overrides)
        }
        BenchCommand::Checkpoint { json, repeats } => bench_checkpoint(json, repeats),
        BenchCommand::Bridge { json, preset, batches } => bench_bridge(json, &preset, batches.max(10)),
    }
}

fn bench_checkpoint(json: bool, repeats: usize) -> Result<()> {
    use arcrl_learner::checkpoint::{save_learner, Counters};
    let dir = tempfile::tempdir()?;
    for preset in ["nav2d-wall", "ant"] {
        let cfg = arcrl_shared::config::load(preset, &[])?;
        let learner = arcrl_learner::update::Learner::new(cfg.clone())?;
        let evaluator = arcrl_learner::update::Evaluator::new(&cfg, cfg.eval_episodes)?;
        let path = dir.path().join(format!("{preset}.safetensors"));
        let counters = Counters { last_record: Some("{}".into()), ..Counters::default() };
        save_learner(&path, &learner, &evaluator, &counters)?; // warm-up
        let mut ms: Vec<f64> = (0..repeats.max(1))
            .map(|_| {
                let t = Instant::now();
                save_learner(&path, &learner, &evaluator, &counters).map(|_| t.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<_, _>>()?;
        ms.sort_by(f64::total_cmp);
        let (p50, max) = (ms[ms.len() / 2], ms[ms.len() - 1]);
        let bytes = std::fs::metadata(&path)?.len();
        if json {
            println!(
                "{}",
                serde_json::json!({"preset": preset, "bytes": bytes, "p50_ms": p50, "max_ms": max})
            );
        } else {
            println!("{preset:<12} learner checkpoint {bytes} bytes: p50 {p50:.2} ms, max {max:.2} ms");
        }
    }
    Ok(())
}

fn bench_envs(json: bool, seconds: f64, only: &[String]) -> Result<()> {
    let names: Vec<&str> =
        if only.is_empty() { ENV_NAMES.to_vec() } else { only.iter().map(String::as_str).collect() };
    if !json {
        println!("{:<14} {:>14} {:>10}", "env", "steps/s", "reset µs");
    }
    for name in names {
        let mut env = make_env(name, &EnvConfig::default())?;
        let spec = env.spec().clone();
        let mut rng = Rng::new(0);
        let mut s = vec![0.0; spec.state_dim];
        let mut g = vec![0.0; spec.goal_dim];
        let mut a = vec![0.0; spec.action_dim];
        // Steps/s: whole episodes of random actions, sampled resets included.
        let (mut steps, start) = (0u64, Instant::now());
        while start.elapsed().as_secs_f64() < seconds {
            env.reset(&mut rng, &mut s);
            env.sample_goal(&mut rng, &mut g);
            for _ in 0..spec.horizon {
                for (i, x) in a.iter_mut().enumerate() {
                    *x = rng.range(spec.action_low[i], spec.action_high[i]);
                }
                env.step(&a, &g, &mut s)?;
            }
            steps += spec.horizon as u64;
        }
        let steps_per_sec = steps as f64 / start.elapsed().as_secs_f64();
        // Reset time: reset_to a state reached mid-episode (restore snapshot + set state).
        let target = s.clone();
        let n_resets = 2000;
        let t = Instant::now();
        for _ in 0..n_resets {
            env.reset_to(&target)?;
        }
        let reset_us = t.elapsed().as_secs_f64() * 1e6 / n_resets as f64;
        if json {
            println!(
                "{}",
                serde_json::json!({"env": name, "steps_per_sec": steps_per_sec, "reset_us": reset_us,
                    "state_dim": spec.state_dim, "action_dim": spec.action_dim, "threads": 1})
            );
        } else {
            println!("{name:<14} {steps_per_sec:>14.0} {reset_us:>10.2}");
        }
    }
    Ok(())
}

fn bench_trpo(json: bool, repeats: usize) -> Result<()> {
    use arcrl_learner::trpo::{PolicyBatch, Trpo};
    use arcrl_learner::value::ValueFunction;
    use arcrl_shared::config::{TrpoConfig, ValueConfig};
    use arcrl_shared::nn::{Dense, MlpWork, Parts, Policy};
    // (name, trajectories, steps, state dim = goal dim, action dim): the paper's settings.
    for (name, n_traj, steps, sd, ad) in [("nav2d", 100, 50, 2, 2), ("ant", 250, 200, 15, 8)] {
        let rows = n_traj * steps;
        let din = 2 * sd;
        let mut rng = Rng::new(1);
        let policy = Policy::gaussian(din, ad, &[150, 100, 50]);
        let params0 = policy.init(&mut rng);
        let inputs: Vec<f32> = (0..rows * din).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut mean = vec![0.0; rows * ad];
        policy.forward(&params0, &inputs, rows, &mut MlpWork::default(), &mut mean);
        let actions: Vec<f32> = mean.iter().map(|m| m + rng.normal()).collect();
        let advantages: Vec<f32> = (0..rows).map(|_| rng.normal()).collect();
        let returns: Vec<f32> = (0..rows).map(|_| rng.normal()).collect();
        let input_rows = Dense::new(&inputs, din);
        let batch = PolicyBatch {
            inputs: &input_rows,
            actions: Parts::single(&actions, ad),
            advantages: &advantages,
            behaviour_log_prob: None,
        };
        let cfg = TrpoConfig::default();
        let mut value = ValueFunction::new(din, &ValueConfig::default(), &mut rng);
        let mut trpo = Trpo::default();
        let (mut iter_ms, mut trpo_ms, mut fvp_ms, mut value_ms) = (vec![], vec![], vec![], vec![]);
        for r in 0..=repeats {
            let mut params = params0.clone();
            let t0 = Instant::now();
            let stats = trpo.step(&policy, &mut params, &batch, &cfg);
            let t1 = Instant::now();
            value.fit(&input_rows, &returns, &mut rng);
            let t2 = Instant::now();
            if r > 0 {
                iter_ms.push((t2 - t0).as_secs_f64() * 1e3);
                trpo_ms.push((t1 - t0).as_secs_f64() * 1e3);
                value_ms.push((t2 - t1).as_secs_f64() * 1e3);
                // stats.fvp_ms sums the CG's products; report one product.
                fvp_ms.push(stats.fvp_ms / cfg.cg_iters as f64);
            }
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (it, tr, fv, va) = (med(&mut iter_ms), med(&mut trpo_ms), med(&mut fvp_ms), med(&mut value_ms));
        if json {
            println!(
                "{}",
                serde_json::json!({"batch": name, "samples": rows, "iteration_ms": it, "trpo_step_ms": tr,
                    "value_fit_ms": va, "fvp_ms": fv, "threads": rayon::current_num_threads(), "repeats": repeats})
            );
        } else {
            println!("{name:<6} {rows:>6} samples: iteration {it:.1} ms (TRPO {tr:.1}, value fit {va:.1}), FVP {fv:.2} ms");
        }
    }
    Ok(())
}

/// What one `arcrl up` run of the pipeline bench measured.
struct UpRun {
    steps_per_sec: f64,
    learner_clock_steps_per_sec: f64,
    wall_s: f64,
    batches: usize,
    /// φ refits the representation server published during the run.
    refits: usize,
}

/// One `arcrl up` of `preset` with `overrides` in a fresh directory under `tmp`.
fn bench_up_run(preset: &str, actors: usize, overrides: &[String], dir: &std::path::Path) -> Result<UpRun> {
    use arcrl_shared::metrics::read_records;
    use arcrl_shared::run_dir::RunDir;
    let args = crate::up::UpArgs {
        preset: Some(preset.into()),
        resume: None,
        actors: Some(actors),
        phi_from: None,
        overrides: overrides.to_vec(),
        listen: None,
        run_dir: Some(dir.to_path_buf()),
        verify_zero_copy: false,
        quiet: true,
        check: false,
    };
    let cfg_up = crate::up::resolve(&args)?;
    let t = Instant::now();
    crate::up::run_resolved(cfg_up, dir, false, true)?;
    let wall_s = t.elapsed().as_secs_f64();
    let recs = read_records(&RunDir::new(dir).metrics());
    let last = recs.iter().rev().find(|r| r.is("learner", "iteration"));
    let learner_s = last.and_then(|r| r.f64("elapsed_s")).unwrap_or(f64::NAN);
    let steps = last.and_then(|r| r.f64("env_steps")).unwrap_or(f64::NAN);
    Ok(UpRun {
        steps_per_sec: steps / wall_s,
        learner_clock_steps_per_sec: steps / learner_s,
        wall_s,
        batches: recs.iter().filter(|r| r.kind == "batch").count(),
        refits: recs.iter().filter(|r| r.is("repserver", "refit")).count(),
    })
}

/// Mean and sample standard deviation.
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 { v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (m, var.sqrt())
}

fn bench_pipeline(
    json: bool,
    preset: &str,
    actors: usize,
    iterations: usize,
    repeats: usize,
    mut overrides: Vec<String>,
) -> Result<()> {
    use arcrl_learner::trainer::Trainer;
    overrides.extend([
        format!("iterations={iterations}"),
        "eval_every=0".into(),
        format!("pipeline.actors={actors}"),
    ]);
    let cfg = arcrl_shared::config::load(preset, &overrides)?;
    let interleaved = cfg.repr.enabled;
    let mut gcp_only = overrides.clone();
    gcp_only.push("repr.enabled=false".into());
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    let steps = (iterations * cfg.trajectories_per_iteration * spec.horizon) as f64;
    let (mut pipeline_ratio, mut repserver_ratio, mut repserver_learner_ratio) = (vec![], vec![], vec![]);
    let mut refits = vec![];
    let (mut inproc_sps, mut pipe_sps, mut with_sps) = (vec![], vec![], vec![]);
    let mut last = None;
    for round in 0..repeats {
        let tmp = tempfile::tempdir()?;
        let t = Instant::now();
        // The in-process trainer has no representation server: GCP-only in every case.
        let inproc_cfg = arcrl_shared::config::load(preset, &gcp_only)?;
        Trainer::new(inproc_cfg)?.run(&tmp.path().join("inproc"), |_| {})?;
        let inproc = steps / t.elapsed().as_secs_f64();
        let pipe = bench_up_run(preset, actors, &gcp_only, &tmp.path().join("up"))?;
        pipeline_ratio.push(pipe.steps_per_sec / inproc);
        inproc_sps.push(inproc);
        pipe_sps.push(pipe.steps_per_sec);
        if interleaved {
            let with = bench_up_run(preset, actors, &overrides, &tmp.path().join("up-arc"))?;
            repserver_ratio.push(with.steps_per_sec / pipe.steps_per_sec);
            // The GCP's own rate: env steps over the learner's clock, without start-up and the
            // wait for the final refit after the last iteration.
            repserver_learner_ratio.push(with.learner_clock_steps_per_sec / pipe.learner_clock_steps_per_sec);
            refits.push(with.refits as f64);
            with_sps.push(with.steps_per_sec);
        }
        if !json {
            let arc = repserver_ratio
                .last()
                .zip(repserver_learner_ratio.last())
                .map(|(r, l)| {
                    format!(
                        ", with ARC refits / GCP-only {r:.3} (learner clock {l:.3}, {} refits)",
                        refits[round]
                    )
                })
                .unwrap_or_default();
            eprintln!(
                "round {}/{repeats}: pipeline / in-process {:.3}{arc}",
                round + 1,
                pipeline_ratio[round]
            );
        }
        last = Some(pipe);
    }
    let pipe = last.expect("at least one round");
    let layout = arcrl_shared::rollout::RolloutLayout::for_spec(&spec, cfg.envs_per_actor());
    let bytes = pipe.batches as f64 * (layout.len() * 4) as f64;
    let (ratio, ratio_sd) = mean_sd(&pipeline_ratio);
    let with_ratio = (!repserver_ratio.is_empty()).then(|| mean_sd(&repserver_ratio));
    let with_learner_ratio = (!repserver_learner_ratio.is_empty()).then(|| mean_sd(&repserver_learner_ratio));
    let out = serde_json::json!({
        "preset": preset, "actors": actors, "iterations": iterations, "repeats": repeats,
        "inprocess_steps_per_sec": mean_sd(&inproc_sps).0, "pipeline_steps_per_sec": mean_sd(&pipe_sps).0,
        "ratio": ratio, "ratio_sd": ratio_sd, "ratios": pipeline_ratio,
        "interleaved_steps_per_sec": (!with_sps.is_empty()).then(|| mean_sd(&with_sps).0),
        "interleaved_over_gcp_only": with_ratio.map(|r| r.0), "interleaved_over_gcp_only_sd": with_ratio.map(|r| r.1),
        "interleaved_ratios": repserver_ratio,
        "interleaved_over_gcp_only_learner_clock": with_learner_ratio.map(|r| r.0),
        "interleaved_over_gcp_only_learner_clock_sd": with_learner_ratio.map(|r| r.1),
        "interleaved_refits": refits,
        "pipeline_steps_per_sec_learner_clock": pipe.learner_clock_steps_per_sec,
        "pipeline_wall_s": pipe.wall_s,
        "rollout_messages_per_sec": pipe.batches as f64 / pipe.wall_s, "rollout_bytes_per_sec": bytes / pipe.wall_s,
        "message_bytes": layout.len() * 4,
    });
    if json {
        println!("{out}");
    } else {
        let arc = with_ratio
            .zip(with_learner_ratio)
            .map(|((m, sd), (lm, lsd))| {
                format!(
                    "; with the representation server refitting beside it {:.0} steps/s, {m:.3} ± {sd:.3} of GCP-only \
                     (learner clock {lm:.3} ± {lsd:.3}; {:.1} refits a run)",
                    mean_sd(&with_sps).0,
                    mean_sd(&refits).0
                )
            })
            .unwrap_or_default();
        println!(
            "{preset}: in-process {:.0} steps/s, pipeline ({actors} actors, GCP only) {:.0} steps/s, ratio {ratio:.3} ± {ratio_sd:.3} over {repeats}{arc}; rollouts {:.1} msg/s, {:.1} MB/s",
            mean_sd(&inproc_sps).0,
            mean_sd(&pipe_sps).0,
            pipe.batches as f64 / pipe.wall_s,
            bytes / pipe.wall_s / 1e6
        );
    }
    Ok(())
}

/// Median and 99th percentile of `v` (sorted in place), in µs.
fn percentiles_us(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] * 1e6;
    (at(0.5), at(0.99))
}

/// Side of the square products [`gemm_rate`] times: large enough for the kernel's full
/// speed, small enough to stay in cache.
const PEAK_GEMM_SIDE: usize = 256;

/// This machine's f32 GEMM rate (GFLOP/s) on one thread for `seconds`: 256³ products through
/// `matrixmultiply`, or through [`arcrl_shared::nn::dense`] if `dense` (W packed every product,
/// as φ's layers do).
fn gemm_rate(seconds: f64, dense: bool) -> f64 {
    use arcrl_shared::nn::{dense as kernel, gemm::gemm};
    let n = PEAK_GEMM_SIDE;
    let a: Vec<f32> = (0..n * n).map(|i| (i % 7) as f32 * 0.1).collect();
    let bias = vec![0.0f32; n];
    let (mut c, mut packed) = (vec![0.0f32; n * n], Vec::new());
    let mut product = |c: &mut [f32]| {
        if dense {
            kernel::layer(n, n, n, &a, &a, &bias, c, &mut packed);
        } else {
            gemm(n, n, n, &a, false, &a, false, c, 0.0);
        }
    };
    product(&mut c); // warm-up
    let (t0, mut products) = (Instant::now(), 0u64);
    while t0.elapsed().as_secs_f64() < seconds {
        product(&mut c);
        std::hint::black_box(&c);
        products += 1;
    }
    products as f64 * 2.0 * (n * n * n) as f64 / t0.elapsed().as_secs_f64() / 1e9
}

/// [`gemm_rate`] on every rayon thread at once, one product each: the all-core ceiling.
fn gemm_rate_all(seconds: f64, dense: bool) -> f64 {
    rayon::broadcast(|_| gemm_rate(seconds, dense)).into_iter().sum()
}

/// Rounds of [`bench_phi`]: each times the GEMM peak right beside each φ measurement, so that the
/// fractions compare numbers taken under the same load of this shared host.
const PHI_ROUNDS: usize = 5;

/// Seconds of each call of `call`, called for at least `seconds` and at least 3 times.
fn time_calls(seconds: f64, mut call: impl FnMut() -> Result<()>) -> Result<Vec<f64>> {
    let mut took = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds || took.len() < 3 {
        let t = Instant::now();
        call()?;
        took.push(t.elapsed().as_secs_f64());
    }
    Ok(took)
}

/// The median of `v`.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench_phi(json: bool, batches: &[usize], sd: usize, seconds: f64) -> Result<()> {
    use arcrl_repserver::service::{PhiModel, PhiService};
    use arcrl_shared::ipc::{Limits, Transport};
    use arcrl_shared::nn::InferScratch;
    use arcrl_shared::phi::PhiClient;
    use arcrl_shared::repr::{phi_network, ReprConfig};
    use rayon::prelude::*;
    use std::time::Duration;
    let cfg = ReprConfig { max_request_states: *batches.iter().max().unwrap_or(&1), ..ReprConfig::default() };
    let net = phi_network(sd, &cfg);
    let params = net.init(&mut Rng::new(5), 1.0);
    let prefix = format!("arcrlbench{}_", std::process::id());
    let limits = Limits { actors: 1 };
    let model = PhiModel { version: 1, net: net.clone(), params: params.clone() };
    let service = PhiService::start(
        &prefix,
        limits,
        arcrl_shared::ipc::Mapping::Phi,
        sd,
        cfg.max_request_states,
        model,
    )?;
    let t = Transport::new(&prefix, "bench-client", limits)?;
    let mut client = PhiClient::new(&t, sd, &cfg)?;
    let timeout = Duration::from_secs(10);
    // The server starts asynchronously: wait for its first answer.
    let start = Instant::now();
    while client.query(&vec![0.0; sd], Duration::from_millis(200)).is_err() {
        anyhow::ensure!(start.elapsed() < Duration::from_secs(10), "the φ server did not come up");
    }
    // The ceiling: the faster kernel φ's layers may run on, so that a faster kernel raises the bar
    // with it.
    let dense = arcrl_shared::nn::dense::available();
    let mm_rate = gemm_rate(0.5, false);
    let dense_rate = if dense { gemm_rate(0.5, true) } else { 0.0 };
    let (peak_dense, peak_kernel) =
        if dense_rate > mm_rate { (true, "dense AVX2") } else { (false, "matrixmultiply") };
    // φ's forward pass: 2 · d_in · d_out per layer and state (biases and ReLUs are noise beside it).
    let flops_per_state: f64 = net.sizes.windows(2).map(|w| 2.0 * (w[0] * w[1]) as f64).sum();
    let threads = rayon::current_num_threads();
    if !json {
        println!(
            "f32 GEMM on one core ({PEAK_GEMM_SIDE}³ products): matrixmultiply {mm_rate:.1} GFLOP/s{}; the \
             peak is {peak_kernel}'s, timed beside each measurement ({PHI_ROUNDS} rounds, medians); φ costs \
             {:.1} kFLOP a state",
            if dense { format!(", dense AVX2 {dense_rate:.1}") } else { String::new() },
            flops_per_state / 1e3
        );
        println!(
            "{:>7} {:>10} {:>10} {:>14} {:>14} {:>8}  fraction of the GEMM peak: served (all cores), in-process on one core, in-process on all {threads}",
            "batch", "p50 µs", "p99 µs", "states/s", "local states/s", "ratio"
        );
    }
    let mut rng = Rng::new(6);
    let gflops = |states: usize, secs: &[f64]| {
        states as f64 * secs.len() as f64 / secs.iter().sum::<f64>() * flops_per_state / 1e9
    };
    for &b in batches {
        let states: Vec<f32> = (0..b * sd).map(|_| rng.range(-1.0, 1.0)).collect();
        let (mut rtt, mut local, mut parallel) = (Vec::new(), Vec::new(), Vec::new());
        let (mut served_frac, mut local_frac, mut parallel_frac) = (Vec::new(), Vec::new(), Vec::new());
        let mut peaks_all = Vec::new();
        let mut out = vec![0.0; b * net.output_dim()];
        let mut scratch = InferScratch::default();
        // The server's own split over every core, in this process: what the transport adds to it.
        let rows = b.div_ceil(threads);
        let mut scratches = vec![InferScratch::default(); threads];
        for _ in 0..20 {
            client.query(&states, timeout)?; // warm-up: segments sized, caches hot
        }
        let slice = seconds / PHI_ROUNDS as f64;
        for _ in 0..PHI_ROUNDS {
            let peak_all = gemm_rate_all(0.15, peak_dense);
            let round = time_calls(slice, || {
                std::hint::black_box(client.query(&states, timeout))?;
                Ok(())
            })?;
            served_frac.push(gflops(b, &round) / peak_all);
            rtt.extend(round);
            let round = time_calls(slice / 2.0, || {
                states
                    .par_chunks(rows * sd)
                    .zip(out.par_chunks_mut(rows * net.output_dim()))
                    .zip(scratches.par_iter_mut())
                    .for_each(|((x, o), s)| net.infer(&params, x, o, s));
                std::hint::black_box(&out);
                Ok(())
            })?;
            parallel_frac.push(gflops(b, &round) / peak_all);
            parallel.extend(round);
            peaks_all.push(peak_all);
            let peak_one = gemm_rate(0.1, peak_dense);
            let round = time_calls(slice / 2.0, || {
                net.infer(&params, &states, &mut out, &mut scratch);
                std::hint::black_box(&out);
                Ok(())
            })?;
            local_frac.push(gflops(b, &round) / peak_one);
            local.extend(round);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (sps, lsps, psps) = (b as f64 / mean(&rtt), b as f64 / mean(&local), b as f64 / mean(&parallel));
        let (p50, p99) = percentiles_us(&mut rtt);
        let (lp50, _) = percentiles_us(&mut local);
        let (frac, lfrac, pfrac) = (median(served_frac), median(local_frac), median(parallel_frac));
        if json {
            println!(
                "{}",
                serde_json::json!({"bench": "phi", "batch": b, "state_dim": sd, "latent_dim": net.output_dim(),
                    "hidden": cfg.hidden, "requests": rtt.len(), "p50_us": p50, "p99_us": p99,
                    "states_per_sec": sps, "local_p50_us": lp50, "local_states_per_sec": lsps,
                    "local_all_cores_states_per_sec": psps,
                    "ratio_to_local": sps / lsps, "server": "own thread pool and node of this process",
                    "flops_per_state": flops_per_state, "gflops": sps * flops_per_state / 1e9,
                    "gemm_one_core_gflops_matrixmultiply": mm_rate, "gemm_one_core_gflops_dense": dense_rate,
                    "gemm_peak_kernel": peak_kernel, "gemm_peak_all_cores_gflops_median": median(peaks_all),
                    "fraction_of_all_cores_peak": frac, "local_fraction_of_one_core_peak": lfrac,
                    "local_all_cores_fraction_of_all_cores_peak": pfrac, "rounds": PHI_ROUNDS})
            );
        } else {
            println!(
                "{b:>7} {p50:>10.1} {p99:>10.1} {sps:>14.0} {lsps:>14.0} {:>8.2}  {frac:.2} / {lfrac:.2} / {pfrac:.2}",
                sps / lsps
            );
        }
    }
    drop(client);
    service.stop();
    drop(t);
    for f in crate::shm::leftover_files(&prefix) {
        let _ = std::fs::remove_file(f);
    }
    Ok(())
}

fn bench_dact(json: bool, n_goals: usize, n_states: usize, repeats: usize) -> Result<()> {
    use arcrl_shared::nn::Policy;
    let (sd, ad) = (15, 8);
    let mut rng = Rng::new(3);
    let policy = Policy::gaussian(2 * sd, ad, &[150, 100, 50]);
    let params = policy.init(&mut rng);
    let goals: Vec<f32> = (0..n_goals * sd).map(|_| rng.range(-1.0, 1.0)).collect();
    let states: Vec<f32> = (0..n_states * sd).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut times = vec![];
    let mut profile_ms = vec![];
    for r in 0..=repeats {
        let t = Instant::now();
        let p = arcrl_repserver::dact::action_profiles(&policy, &params, &states, &goals);
        std::hint::black_box(&p);
        let tp = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let d = arcrl_repserver::dact::dact(&policy, &params, &states, &goals);
        std::hint::black_box(&d);
        if r > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
            profile_ms.push(tp);
        }
    }
    times.sort_by(f64::total_cmp);
    profile_ms.sort_by(f64::total_cmp);
    let (ms, pms) = (times[times.len() / 2], profile_ms[profile_ms.len() / 2]);
    if json {
        println!(
            "{}",
            serde_json::json!({"goals": n_goals, "states": n_states, "state_dim": sd, "act_dim": ad,
                "dact_ms": ms, "profiles_ms": pms, "threads": rayon::current_num_threads(), "repeats": repeats})
        );
    } else {
        println!("D_act {n_goals} × {n_goals} over {n_states} states: {ms:.0} ms (profiles {pms:.0} ms)");
    }
    Ok(())
}

/// One path's rollout traffic, as [`BenchCommand::Bridge`] measures it.
#[derive(serde::Serialize)]
struct Traffic {
    latency_p50_us: f64,
    latency_p99_us: f64,
    batches_per_s: f64,
    mb_per_s: f64,
}

/// A rollout publisher of benchmark batches of `layout` (fixed payload, sequence numbers as asked).
struct BatchSender {
    publisher: arcrl_shared::ipc::RolloutPublisher,
    ready: arcrl_shared::ipc::EventNotifier,
    layout: arcrl_shared::rollout::RolloutLayout,
    payload: Vec<f32>,
}

impl BatchSender {
    fn new(t: &arcrl_shared::ipc::Transport, layout: arcrl_shared::rollout::RolloutLayout) -> Result<Self> {
        Ok(Self {
            publisher: t.rollout_publisher(layout.len())?,
            ready: t.notifier("arcrl/rollouts/ready")?,
            layout,
            payload: (0..layout.len()).map(|i| (i % 13) as f32 * 0.25).collect(),
        })
    }

    /// Publishes batch `seq` and wakes the subscribers.
    fn send(&self, seq: u64) -> Result<()> {
        use anyhow::anyhow;
        let loan = self.publisher.loan_slice_uninit(self.layout.len()).map_err(|e| anyhow!("loan: {e:?}"))?;
        let mut sample = loan.write_from_slice(&self.payload);
        *sample.user_header_mut() = arcrl_shared::ipc::RolloutHeader::new(1, seq, 0, &self.layout);
        sample.send().map_err(|e| anyhow!("send: {e:?}"))?;
        self.ready.notify().map_err(|e| anyhow!("notify: {e:?}"))?;
        Ok(())
    }
}

/// Sends `n` batches of `layout` on `prefix`'s rollout service from a thread of its own (and
/// node), as fast as back-pressure lets it.
fn send_stream(
    prefix: String,
    layout: arcrl_shared::rollout::RolloutLayout,
    n: usize,
) -> std::thread::JoinHandle<Result<()>> {
    use arcrl_shared::ipc::{Limits, Transport};
    std::thread::spawn(move || {
        let t = Transport::new(&prefix, "bench-sender", Limits { actors: 2 })?;
        let sender = BatchSender::new(&t, layout)?;
        (0..n as u64).try_for_each(|seq| sender.send(seq))
    })
}

fn bench_bridge(json: bool, preset: &str, n: usize) -> Result<()> {
    use anyhow::{anyhow, bail};
    use arcrl_shared::ipc::{Limits, Transport, Waiter};
    use arcrl_shared::rollout::RolloutLayout;
    use std::time::Duration;
    let cfg = arcrl_shared::config::load(preset, &[])?;
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    let layout = RolloutLayout::for_spec(&spec, cfg.envs_per_actor());
    let batch_mb = (4 * layout.len()) as f64 / 1e6;
    let tmp = tempfile::tempdir()?;
    let (learner_side, actor_side) =
        (format!("arcrlbench{}h_", std::process::id()), format!("arcrlbench{}s_", std::process::id()));
    let limits = Limits { actors: 2 };
    // This process holds a node of each prefix for the whole run, as `arcrl up` / `join` would.
    let t_learner = Transport::new(&learner_side, "bench", limits)?;
    let t_actor = Transport::new(&actor_side, "bench", limits)?;
    let subscriber = t_learner.rollout_subscriber()?;
    let waiter = Waiter::new(t_learner.listener("arcrl/rollouts/ready")?)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let exe = std::env::current_exe()?;
    let bridge = |prefix: &str, dir: &str, extra: &[String]| -> Result<std::process::Child> {
        let mut c = std::process::Command::new(&exe);
        c.args(["bridge", "--config", preset, "--run-dir"]).arg(tmp.path().join(dir));
        for set in
            [format!("pipeline.prefix={}", toml::Value::String(prefix.into())), "pipeline.actors=2".into()]
        {
            c.args(["--set", &set]);
        }
        Ok(c.args(extra).stderr(std::process::Stdio::null()).spawn()?)
    };
    let listen = format!("pipeline.listen={}", toml::Value::String(endpoint.clone()));
    let hub = bridge(&learner_side, "hub", &["--set".into(), listen])?;
    let spoke =
        bridge(&actor_side, "spoke", &["--connect".into(), endpoint, "--run".into(), learner_side.clone()])?;

    // Receives one batch on the learner's side within `timeout`; its seq.
    let receive = |timeout: Duration| -> Result<Option<u64>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = subscriber.receive().map_err(|e| anyhow!("receive: {e:?}"))? {
                if s.payload().len() != layout.len() {
                    bail!("a batch of {} floats arrived, {} were sent", s.payload().len(), layout.len());
                }
                return Ok(Some(s.user_header().seq));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            waiter.wait(left.min(Duration::from_millis(50)))?;
        }
    };
    let measure = |t: &Transport, prefix: &str| -> Result<Traffic> {
        let sender = BatchSender::new(t, layout)?;
        let send = |seq: u64| sender.send(seq);
        // Until the path carries a batch (the bridges connect), then until it is quiet.
        let start = Instant::now();
        loop {
            send(u64::MAX)?;
            if receive(Duration::from_millis(500))?.is_some() {
                break;
            }
            if start.elapsed() > Duration::from_secs(60) {
                bail!("no batch came through {prefix} within 60 s");
            }
        }
        while receive(Duration::from_millis(300))?.is_some() {}
        let mut one_way = Vec::with_capacity(n);
        for seq in 0..n as u64 {
            let t0 = Instant::now();
            send(seq)?;
            match receive(Duration::from_secs(10))? {
                Some(got) if got == seq => one_way.push(t0.elapsed().as_secs_f64()),
                other => bail!("batch {seq} sent, {other:?} received"),
            }
        }
        drop(sender);
        let (p50, p99) = percentiles_us(&mut one_way);
        let t0 = Instant::now();
        let sender = send_stream(prefix.to_string(), layout, n);
        for i in 0..n {
            if receive(Duration::from_secs(10))?.is_none() {
                bail!("the stream stopped after {i} of {n} batches");
            }
        }
        let seconds = t0.elapsed().as_secs_f64();
        sender.join().map_err(|_| anyhow!("sender thread panicked"))??;
        Ok(Traffic {
            latency_p50_us: p50,
            latency_p99_us: p99,
            batches_per_s: n as f64 / seconds,
            mb_per_s: n as f64 * batch_mb / seconds,
        })
    };
    let outcome =
        measure(&t_learner, &learner_side).and_then(|shm| Ok((shm, measure(&t_actor, &actor_side)?)));
    for mut child in [spoke, hub] {
        // SAFETY: SIGTERM to a child this function started; the bridge stops cleanly on it.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let _ = child.wait();
    }
    drop((subscriber, waiter, t_learner, t_actor));
    crate::shm::remove_leftovers(&learner_side);
    crate::shm::remove_leftovers(&actor_side);
    let (shm, bridged) = outcome?;
    let out = serde_json::json!({
        "preset": preset, "batch_mb": batch_mb, "batches": n,
        "shm": shm, "bridge": bridged,
        "throughput_ratio": bridged.batches_per_s / shm.batches_per_s,
        "latency_p50_ratio": bridged.latency_p50_us / shm.latency_p50_us,
    });
    if json {
        println!("{out}");
    } else {
        println!("{preset}: batches of {batch_mb:.3} MB, {n} per measurement");
        println!("{:<22} {:>12} {:>12} {:>12} {:>10}", "path", "p50 µs", "p99 µs", "batches/s", "MB/s");
        for (name, t) in [("shared memory", &shm), ("bridge (Zenoh TCP)", &bridged)] {
            println!(
                "{name:<22} {:>12.0} {:>12.0} {:>12.0} {:>10.0}",
                t.latency_p50_us, t.latency_p99_us, t.batches_per_s, t.mb_per_s
            );
        }
        println!(
            "bridge / shared memory: throughput {:.3}, p50 latency {:.1}×",
            bridged.batches_per_s / shm.batches_per_s,
            bridged.latency_p50_us / shm.latency_p50_us
        );
    }
    Ok(())
}
