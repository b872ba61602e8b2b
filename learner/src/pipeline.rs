//! The multi-process learner: subscribes to rollout batches from any number of actors, assembles
//! each iteration's batch from samples held in shared memory, runs [`Learner::update`] on them in
//! place, and publishes the new policy with its version.
//!
//! Policy lag is handled as [`arcrl_shared::config::PipelineConfig`] documents: batches at most
//! `max_policy_lag` versions old are used with importance correction, older ones are discarded and
//! counted; both show in `metrics.jsonl` (`lag_*`, `discarded`).

use crate::checkpoint;
use arcrl_shared::config::{self, TrainConfig};
use crate::trainer::{insert_eval, is_eval_iteration};
use crate::update::{Evaluator, Learner};
use anyhow::{bail, Context, Result};
use arcrl_shared::ipc::{self, Limits, RolloutHeader, Transport, Waiter, Wake, WeightsHeader};
use arcrl_shared::metrics::MetricsWriter;
use arcrl_shared::nn::checkpoint::save_policy;
use arcrl_shared::rollout::{RolloutLayout, RolloutView};
use clap::Args;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc as ipc_service;
use iceoryx2::sample::Sample;
use serde_json::{json, Map, Value};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Arguments of `arcrl learner` / `arcrl-learner`.
#[derive(Args, Debug, Clone)]
pub struct LearnerArgs {
    /// Run config: a resolved `config.toml` (as `arcrl up` writes) or a preset name.
    #[arg(long)]
    pub config: String,
    /// Override a config value.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory: metrics.jsonl, checkpoints/.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// Record, for every batch used, the /dev/shm file its payload was read from and the
    /// checksum of the bytes used (the zero-copy evidence the system test checks).
    #[arg(long)]
    pub verify_zero_copy: bool,
    /// Continue from the run directory's `checkpoints/learner.safetensors` (policy, value
    /// function, optimiser, random streams, counters) instead of starting fresh.
    #[arg(long)]
    pub resume: bool,
}

type RolloutSample = Sample<ipc_service::Service, [f32], RolloutHeader>;

/// Runs the learner until the configured iterations are done or a termination signal arrives.
pub fn run(args: LearnerArgs) -> Result<()> {
    let cfg = config::load(&args.config, &args.overrides)?;
    if cfg.pipeline.prefix.is_empty() {
        bail!("`pipeline.prefix` is empty: start the learner with `arcrl up`, or set it with --set pipeline.prefix=...");
    }
    run_with(cfg, &args.run_dir, args.verify_zero_copy, args.resume)
}

fn fields(v: Value) -> Map<String, Value> {
    v.as_object().cloned().unwrap_or_default()
}

/// The newest learner iteration recorded in `metrics.jsonl` (0 if none).
fn last_logged_iteration(run_dir: &Path) -> u64 {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.jsonl")) else { return 0 };
    text.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|r| r["process"] == "learner" && r["kind"] == "iteration")
        .filter_map(|r| r["step"].as_u64())
        .max()
        .unwrap_or(0)
}

/// [`run`] on an already loaded config; `resume` continues from the run's learner checkpoint.
pub fn run_with(cfg: TrainConfig, run_dir: &Path, verify_zero_copy: bool, resume: bool) -> Result<()> {
    std::fs::create_dir_all(run_dir.join("checkpoints"))?;
    let state_path = checkpoint::path(run_dir);
    let mut metrics = MetricsWriter::open(run_dir, "learner")?;
    let (mut learner, mut evaluator, counters) = if resume {
        let (l, e, c) = checkpoint::load_learner(&state_path, &cfg)
            .with_context(|| format!("resuming from {}", state_path.display()))?;
        // A crash between the checkpoint and its metrics line: write the line it kept.
        if last_logged_iteration(run_dir) < l.version {
            if let Some(rec) = c.last_record.as_deref().and_then(|r| serde_json::from_str::<Value>(r).ok()) {
                metrics.write("iteration", l.version, fields(rec))?;
            }
        }
        metrics.write(
            "resume",
            l.version,
            fields(json!({"version": l.version, "env_steps": l.env_steps})),
        )?;
        eprintln!("learner: resumed at version {} ({} env steps)", l.version, l.env_steps);
        (l, e, c)
    } else {
        (
            Learner::new(cfg.clone())?,
            Evaluator::new(&cfg, cfg.eval_episodes)?,
            checkpoint::Counters::default(),
        )
    };
    let limits = Limits { actors: cfg.pipeline.actors };
    let t = Transport::new(&cfg.pipeline.prefix, "learner", limits)?;
    metrics.go_live(&t)?;
    let rollouts = t.rollout_subscriber()?;
    let rollouts_ready = Waiter::new(t.listener("arcrl/rollouts/ready")?)?;
    let n_params = learner.params.len();
    let weights = t.weights_publisher("arcrl/policy", n_params)?;
    let weights_ready = t.notifier("arcrl/policy/ready")?;
    let spec = learner.spec.clone();
    let want = cfg.trajectories_per_iteration;
    let total = cfg.iterations as u64;

    // Interleaved GCP/ARC: follow the newest φ and shape with it after the warm-up.
    let mut phi = if cfg.shaping.alpha > 0.0 {
        Some(arcrl_shared::phi::PhiClient::new(&t, learner.spec.state_dim, &cfg.repr)?)
    } else {
        None
    };
    let publish = |learner: &Learner, flags: u32| -> Result<()> {
        ipc::publish_weights(&weights, &learner.params, learner.version, flags)?;
        weights_ready.notify().map_err(|e| anyhow::anyhow!("policy notify: {e:?}"))?;
        Ok(())
    };
    // A resumed run that is already complete says so at once (the representation server waits
    // for the flag to run its final refit).
    publish(&learner, if learner.version >= total { WeightsHeader::FINISHED } else { 0 })?;

    let mut held: VecDeque<RolloutSample> = VecDeque::new();
    let (mut discarded, mut rejected) = (counters.discarded, counters.rejected);
    let start = Instant::now() - Duration::from_secs_f64(counters.elapsed_s.max(0.0));
    let mut last_update = Instant::now();
    while learner.version < total {
        metrics.beat();
        // Take everything that has arrived, keeping at most what the service lets us borrow.
        while held.len() < limits.borrowed() {
            let Some(s) = rollouts.receive().map_err(|e| anyhow::anyhow!("rollout receive: {e:?}"))? else {
                break;
            };
            let h = *s.user_header();
            let problem = match h.layout(s.payload().len()) {
                Err(e) => Some(e),
                Ok(l) if l != RolloutLayout::for_spec(&spec, l.n_traj) => {
                    Some(format!("batch of shape {l:?} does not match environment {}", spec.name))
                }
                Ok(_) if h.policy_version > learner.version => Some(format!(
                    "policy version {} is from the future (learner at {})",
                    h.policy_version, learner.version
                )),
                Ok(_) => None,
            };
            if let Some(why) = problem {
                rejected += 1;
                eprintln!("learner: rejected a rollout: {why}");
                metrics.write(
                    "rejected",
                    learner.version,
                    fields(json!({"actor_id": h.actor_id, "seq": h.seq, "reason": why})),
                )?;
                continue;
            }
            held.push_back(s);
        }
        // Lag grows as the learner steps: drop what became too old.
        held.retain(|s| {
            let old = learner.version - s.user_header().policy_version > cfg.pipeline.max_policy_lag;
            discarded += old as u64;
            !old
        });
        let have: usize = held.iter().map(|s| s.user_header().n_traj as usize).sum();
        if have < want {
            // An actor that connected after the last publish gets the newest weights (history 1)
            // only when the publisher updates its connections: do so while waiting, or it waits forever.
            weights.update_connections().map_err(|e| anyhow::anyhow!("policy update_connections: {e:?}"))?;
            if rollouts_ready.wait(Duration::from_millis(100))? == Wake::Terminate {
                break;
            }
            continue;
        }

        // Assemble the iteration from whole batches, oldest first.
        let wait_ms = last_update.elapsed().as_secs_f64() * 1e3;
        let mut taken = Vec::new();
        let mut got = 0;
        while got < want {
            let s = held.pop_front().expect("counted above");
            got += s.user_header().n_traj as usize;
            taken.push(s);
        }
        // A fixed order makes the update independent of arrival order (float sums).
        taken.sort_by_key(|s| {
            let h = s.user_header();
            (h.policy_version, h.actor_id, h.incarnation, h.seq)
        });
        let mut views = Vec::with_capacity(taken.len());
        let mut used = Vec::new();
        for s in &taken {
            let h = *s.user_header();
            let layout = h.layout(s.payload().len()).map_err(anyhow::Error::msg)?;
            let view = RolloutView::new(layout, h.policy_version, s.payload()).map_err(anyhow::Error::msg)?;
            if verify_zero_copy {
                let sum = view.checksum();
                used.push(json!({
                    "actor_id": h.actor_id, "seq": h.seq, "incarnation": h.incarnation,
                    "checksum_sent": format!("{:016x}", h.checksum), "checksum_used": format!("{sum:016x}"),
                    "shm_file": ipc::shm_mapping_of(view.data().as_ptr()),
                }));
            }
            views.push(view);
        }
        if let Some(client) = &mut phi {
            client.follow()?;
            let newer = client.local_version() != learner.shaping.as_ref().map(|s| s.version);
            if newer && learner.version >= cfg.shaping.warmup_iterations {
                let (net, params) = client.network();
                if let Some(params) = params {
                    learner.shaping = Some(crate::update::ShapingPhi {
                        net: net.clone(),
                        params: params.to_vec(),
                        version: client.local_version().unwrap_or(0),
                    });
                }
            }
        }
        let rep = learner.update(&views);
        drop(views);
        drop(taken); // release the samples to the actors' publishers
        let finished = learner.version >= total;
        let eval = if is_eval_iteration(&cfg, rep.iteration) {
            Some(evaluator.evaluate(&learner.policy, &learner.params)?)
        } else {
            None
        };
        let mut f = rep.fields();
        insert_eval(&mut f, eval);
        f.insert("discarded".into(), discarded.into());
        f.insert("rejected".into(), rejected.into());
        f.insert("batches".into(), used.len().max(1).into());
        f.insert("wait_ms".into(), wait_ms.into());
        let elapsed_s = start.elapsed().as_secs_f64();
        f.insert("elapsed_s".into(), elapsed_s.into());
        // Checkpoint before anyone sees the new version: a resumed learner never lags its actors.
        let counters = checkpoint::Counters {
            discarded,
            rejected,
            elapsed_s,
            last_record: Some(Value::Object(f.clone()).to_string()),
        };
        checkpoint::save_learner(&state_path, &learner, &evaluator, &counters)
            .with_context(|| format!("checkpoint {}", state_path.display()))?;
        publish(&learner, if finished { WeightsHeader::FINISHED } else { 0 })?;
        last_update = Instant::now();
        if verify_zero_copy {
            f.insert("used".into(), Value::Array(used));
        }
        metrics.write("iteration", rep.iteration, f)?;
        if rep.iteration.is_multiple_of(cfg.pipeline.checkpoint_every.max(1) as u64) || finished {
            let path = run_dir.join("checkpoints/policy.safetensors");
            save_policy(&path, &learner.policy, &learner.params, learner.version)
                .with_context(|| format!("checkpoint {}", path.display()))?;
        }
        let succ = rep.success_rate.map(|s| format!(" success {s:.2}")).unwrap_or_default();
        let ev = eval.map(|(r, s)| {
            format!(" | eval {r:.3} {}", s.map(|s| format!("success {s:.2}")).unwrap_or_default())
        });
        eprintln!(
            "[{:>4}/{total}] steps {:>9} return {:>9.3}{succ} kl {:.4} lag {:.1}{}",
            rep.iteration,
            rep.env_steps,
            rep.return_mean,
            rep.trpo.kl,
            rep.lag.mean,
            ev.unwrap_or_default()
        );
    }
    save_policy(
        &run_dir.join("checkpoints/policy.safetensors"),
        &learner.policy,
        &learner.params,
        learner.version,
    )?;
    Ok(())
}
