//! The multi-process learner: takes each iteration's batches from its [`BatchInbox`] (samples
//! held in shared memory), runs [`Learner::update`] on them in place, checkpoints, and only then
//! publishes the new policy with its version.

use crate::checkpoint;
use crate::inbox::BatchInbox;
use crate::trainer::{insert_eval, is_eval_iteration};
use crate::update::PhiSnapshot;
use crate::update::{Evaluator, Learner};
use anyhow::{Context, Result};
use arcrl_shared::config::{PolicyInput, ProcessArgs, ShapingWith, TrainConfig};
use arcrl_shared::env::make_env;
use arcrl_shared::ipc::{self, Limits, RolloutHeader, Transport, Wake, WeightsHeader};
use arcrl_shared::metrics::{fields, read_records, MetricsWriter, Waiting};
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::nn::checkpoint::save_policy;
use arcrl_shared::rollout::RolloutView;
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use iceoryx2::port::update_connections::UpdateConnections;
use serde_json::{json, Value};
use std::path::Path;
use std::time::{Duration, Instant};

/// How long the learner waits short of a batch before it republishes its version, so that the
/// actors still alive make up for one that died (locally or on a host that left).
pub const STARVED_REPUBLISH: Duration = Duration::from_secs(1);

/// Arguments of `arcrl learner` / `arcrl-learner`.
#[derive(Args, Debug, Clone)]
pub struct LearnerArgs {
    /// Config and run directory.
    #[command(flatten)]
    pub run: ProcessArgs,
    /// Record, for every batch used, the /dev/shm file its payload was read from and the
    /// checksum of the bytes used (the zero-copy evidence the system test checks).
    #[arg(long)]
    pub verify_zero_copy: bool,
    /// Continue from the run directory's `checkpoints/learner.safetensors` (policy, value
    /// function, optimiser, random streams, counters) instead of starting fresh.
    #[arg(long)]
    pub resume: bool,
}

/// Runs the learner until the configured iterations are done or a termination signal arrives.
pub fn run(args: LearnerArgs) -> Result<()> {
    let cfg = args.run.load("learner")?;
    run_with(cfg, &args.run.run_dir, args.verify_zero_copy, args.resume)
}

/// The newest learner iteration recorded in `metrics.jsonl` (0 if none).
pub fn last_logged_iteration(run_dir: &RunDir) -> u64 {
    read_records(&run_dir.metrics())
        .iter()
        .filter(|r| r.is("learner", "iteration"))
        .map(|r| r.step)
        .max()
        .unwrap_or(0)
}

/// [`run`] on an already loaded config; `resume` continues from the run's learner checkpoint.
pub fn run_with(cfg: TrainConfig, run_dir: &Path, verify_zero_copy: bool, resume: bool) -> Result<()> {
    let dir = RunDir::new(run_dir);
    std::fs::create_dir_all(dir.checkpoints())?;
    let mut metrics = MetricsWriter::open(run_dir, "learner")?;
    let (mut learner, mut evaluator, counters) = start(&cfg, &dir, resume, &mut metrics)?;
    // Hand-specified shaping is fixed, so a fresh and a resumed learner both set it here.
    if cfg.shaping.alpha > 0.0 && cfg.shaping.with == ShapingWith::Com {
        let dims = make_env(&cfg.env, &cfg.env_config)?
            .com_dims()
            .context("`shaping.with = \"com\"` needs an environment with a centre-of-mass position")?;
        learner.shaping = Some(PhiSnapshot::centre_of_mass(learner.spec.state_dim, dims));
    }
    let limits = Limits { actors: cfg.pipeline.actors };
    let t = Transport::new(&cfg.pipeline.prefix, "learner", limits)?;
    metrics.go_live(&t)?;
    let mut inbox = BatchInbox::new(
        &t,
        learner.spec.clone(),
        limits,
        cfg.envs_per_actor(),
        counters.discarded,
        counters.rejected,
    )?;
    let weights = t.weights_publisher("arcrl/policy", learner.params.len())?;
    let weights_ready = t.notifier("arcrl/policy/ready")?;
    let want = cfg.trajectories_per_iteration;
    let total = cfg.iterations as u64;
    let deterministic = cfg.pipeline.deterministic;
    let actors = cfg.pipeline.actors as u32;

    // Interleaved GCP/ARC: follow the newest φ and shape with it after the warm-up. Downstream:
    // the same, with the frozen φ the run's serve-only server publishes. A policy that sees φ(s)
    // keeps the first φ it gets (its actors do the same).
    let shape_with_phi = cfg.shaping.alpha > 0.0 && cfg.shaping.with == ShapingWith::Phi;
    // The warm-up lets an interleaved run's GCP act before its own φ is trusted; a downstream
    // run's φ is the source's, frozen, and it shapes from the first iteration (a warm-up there
    // would wait for an update that cannot come before φ is taken).
    let warmup = if cfg.downstream.is_downstream() { 0 } else { cfg.shaping.warmup_iterations };
    let sees_phi = cfg.policy_input == PolicyInput::Phi;
    let mut phi = if shape_with_phi || sees_phi {
        Some(arcrl_shared::phi::PhiClient::new(&t, learner.spec.state_dim, &cfg.repr)?)
    } else {
        None
    };
    if let (true, Some(client)) = (sees_phi, &mut phi) {
        let Some(first) = wait_for_first_phi(&t, client, &mut metrics)? else {
            return Ok(()); // terminated while waiting
        };
        eprintln!("learner: the policy sees φ(s) of φ version {}", first.version);
        learner.input_phi = Some(first);
    }
    // A deterministic run's server must see every batch: its first φ says it subscribed.
    if deterministic && cfg.refits_live() && !sees_phi {
        let mut client = arcrl_shared::phi::PhiClient::new(&t, learner.spec.state_dim, &cfg.repr)?;
        if wait_for_first_phi(&t, &mut client, &mut metrics)?.is_none() {
            return Ok(());
        }
    }
    if !resume && cfg.downstream.is_downstream() && cfg.eval_every > 0 {
        evaluate_starting_policy(&learner, &mut evaluator, &mut metrics)?;
    }
    let publish = |learner: &Learner, flags: u32| -> Result<()> {
        ipc::publish_weights(&weights, &learner.params, learner.version, flags)?;
        weights_ready.notify().map_err(|e| anyhow::anyhow!("policy notify: {e:?}"))?;
        Ok(())
    };
    // A resumed run that is already complete says so at once (the representation server waits
    // for the flag to run its final refit).
    publish(&learner, if learner.version >= total { WeightsHeader::FINISHED } else { 0 })?;

    let start = Instant::now() - Duration::from_secs_f64(counters.elapsed_s.max(0.0));
    let mut last_update = Instant::now();
    let mut last_publish = Instant::now();
    let mut waiting = Waiting::default();
    while learner.version < total {
        metrics.beat();
        inbox.receive(learner.version, &mut metrics)?;
        inbox.drop_stale(learner.version, cfg.pipeline.max_policy_lag);
        // A downstream run shapes from its first iteration: no update before its φ arrived. A
        // deterministic run shapes at version v with the φ of the refit at the last refit point.
        let phi_wanted = shaping_phi_wanted(&cfg, learner.version, warmup);
        let mut phi_missing = cfg.downstream.is_downstream() && shape_with_phi && learner.shaping.is_none();
        if let (true, Some(client)) = (phi_missing || phi_wanted.is_some(), &mut phi) {
            follow_shaping_phi(client, &mut learner, warmup, phi_wanted)?;
        }
        phi_missing &= learner.shaping.is_none();
        let phi_late = phi_wanted.is_some_and(|v| learner.shaping.as_ref().map(|s| s.version) != Some(v));
        let batches_ready =
            if deterministic { inbox.has_every_actor(learner.version, actors) } else { inbox.has(want) };
        if !batches_ready || phi_missing || phi_late {
            let (on, details) = if phi_missing || phi_late {
                ("phi", json!({"service": "arcrl/phi/weights", "version": phi_wanted}))
            } else {
                let oldest = learner.version.saturating_sub(cfg.pipeline.max_policy_lag);
                let have = inbox.held_trajectories();
                (
                    "batches",
                    json!({"min_version": oldest, "have": have, "want": want, "discarded": inbox.discarded}),
                )
            };
            waiting.still(&mut metrics, on, details)?;
            // An actor that connected after the last publish gets the newest weights (history 1)
            // only when the publisher updates its connections: do so while waiting, or it waits forever.
            weights.update_connections().map_err(|e| anyhow::anyhow!("policy update_connections: {e:?}"))?;
            // Starved (an actor or a whole host of them is gone): republishing the version asks
            // the remaining actors for `batches_per_version` more batches of it.
            // A deterministic run never does: it would change which batches an iteration takes.
            if last_publish.elapsed() > STARVED_REPUBLISH && !phi_missing && !deterministic {
                publish(&learner, 0)?;
                last_publish = Instant::now();
            }
            if inbox.wait(Duration::from_millis(100))? == Wake::Terminate {
                break;
            }
            continue;
        }

        waiting.over();
        let wait_ms = last_update.elapsed().as_secs_f64() * 1e3;
        let taken =
            if deterministic { inbox.take_every_actor(learner.version, actors) } else { inbox.take(want) };
        let mut views = Vec::with_capacity(taken.len());
        let mut used = Vec::new();
        for s in &taken {
            let h = *s.user_header();
            let layout = h.layout(s.payload().len()).map_err(anyhow::Error::msg)?;
            let view = RolloutView::new(layout, h.policy_version, s.payload()).map_err(anyhow::Error::msg)?;
            if verify_zero_copy {
                used.push(zero_copy_evidence(&h, &view));
            }
            views.push(view);
        }
        // The newest φ, unless a deterministic run chose its φ above (a downstream run's φ is
        // frozen, or a live source's with `downstream.follow`, which follows it as it comes).
        if let (true, None, Some(client)) = (shape_with_phi, phi_wanted, &mut phi) {
            follow_shaping_phi(client, &mut learner, warmup, None)?;
        }
        let rep = learner.update(&views);
        drop(views);
        drop(taken); // release the samples to the actors' publishers
        let finished = learner.version >= total;
        let eval = if is_eval_iteration(&cfg, rep.iteration) {
            let map = learner.input_map().context("the policy's input map")?;
            Some(evaluator.evaluate(&learner.policy, &learner.params, map)?)
        } else {
            None
        };
        let mut f = rep.fields();
        insert_eval(&mut f, eval);
        f.insert("discarded".into(), inbox.discarded.into());
        f.insert("rejected".into(), inbox.rejected.into());
        f.insert("batches".into(), used.len().max(1).into());
        f.insert("wait_ms".into(), wait_ms.into());
        let elapsed_s = start.elapsed().as_secs_f64();
        f.insert("elapsed_s".into(), elapsed_s.into());
        // Checkpoint before anyone sees the new version: a resumed learner never lags its actors.
        let counters = checkpoint::Counters {
            discarded: inbox.discarded,
            rejected: inbox.rejected,
            elapsed_s,
            last_record: Some(Value::Object(f.clone()).to_string()),
        };
        let state_path = dir.learner_state();
        // The error names the file; a refused write ends the process (see `exit_if_refused_write`).
        checkpoint::save_learner(&state_path, &learner, &evaluator, &counters)?;
        if deterministic && cfg.refits_live() && learner.version.is_multiple_of(cfg.repr.refit_every_versions)
        {
            // The representation server refits with exactly this version (it may see only a newer one).
            let path = dir.refit_policy(learner.version);
            save_policy(&path, &learner.policy, &learner.params, learner.version)
                .with_context(|| format!("checkpoint {}", path.display()))?;
        }
        publish(&learner, if finished { WeightsHeader::FINISHED } else { 0 })?;
        last_update = Instant::now();
        last_publish = last_update;
        if verify_zero_copy {
            f.insert("used".into(), Value::Array(used));
        }
        metrics.write("iteration", rep.iteration, f)?;
        if rep.iteration.is_multiple_of(cfg.pipeline.checkpoint_every.max(1) as u64) || finished {
            save_policy_snapshot(&dir, &learner)?;
        }
        eprintln!("{}", progress_line(&rep, eval, total));
    }
    save_policy_snapshot(&dir, &learner)
}

/// A fresh learner, or the one in the run's checkpoint with its counters (`resume`).
fn start(
    cfg: &TrainConfig,
    dir: &RunDir,
    resume: bool,
    metrics: &mut MetricsWriter,
) -> Result<(Learner, Evaluator, checkpoint::Counters)> {
    if !resume {
        let mut learner = Learner::new(cfg.clone())?;
        let evaluator = Evaluator::new(cfg, cfg.eval_episodes)?;
        if cfg.downstream.is_downstream() {
            start_downstream(cfg, dir, &mut learner)?;
        }
        return Ok((learner, evaluator, Default::default()));
    }
    let state_path = dir.learner_state();
    let (l, e, c) = checkpoint::load_learner(&state_path, cfg)
        .with_context(|| format!("resuming from {}", state_path.display()))?;
    // A crash between the checkpoint and its metrics line: write the line it kept.
    if last_logged_iteration(dir) < l.version {
        if let Some(rec) = c.last_record.as_deref().and_then(|r| serde_json::from_str::<Value>(r).ok()) {
            metrics.write("iteration", l.version, fields(rec))?;
        }
    }
    metrics.write("resume", l.version, fields(json!({"version": l.version, "env_steps": l.env_steps})))?;
    eprintln!("learner: resumed at version {} ({} env steps)", l.version, l.env_steps);
    Ok((l, e, c))
}

/// A fresh downstream learner: the source's GCP as the starting policy (`downstream.init_policy`,
/// copied into the run by `arcrl up`).
fn start_downstream(cfg: &TrainConfig, dir: &RunDir, learner: &mut Learner) -> Result<()> {
    if cfg.downstream.init_policy {
        let path = dir.initial_policy();
        let (policy, params, version) = load_policy(&path)
            .with_context(|| format!("the downstream run's starting policy {}", path.display()))?;
        if policy != learner.policy {
            anyhow::bail!(
                "{}: the source GCP has layers {:?} and {} actions; this run's policy needs {:?} and {}",
                path.display(),
                policy.mean.sizes,
                policy.act_dim,
                learner.policy.mean.sizes,
                learner.policy.act_dim
            );
        }
        learner.params = params;
        eprintln!("learner: starting from the source GCP (its version {version})");
    }
    Ok(())
}

/// The evaluation of a fresh downstream run's starting policy, recorded as iteration 0: every
/// curve starts from what the un-fine-tuned GCP (or the fresh policy) does on the task, and a run
/// of 0 iterations is exactly the paper's "GCP commanded at the goal" baseline.
fn evaluate_starting_policy(
    learner: &Learner,
    evaluator: &mut Evaluator,
    metrics: &mut MetricsWriter,
) -> Result<()> {
    let map = learner.input_map().context("the policy's input map")?;
    let eval = evaluator.evaluate(&learner.policy, &learner.params, map)?;
    let mut f = serde_json::Map::new();
    f.insert("iteration".into(), 0.into());
    f.insert("env_steps".into(), 0.into());
    insert_eval(&mut f, Some(eval));
    metrics.write("iteration", 0, f)?;
    let s = eval.success_rate.map(|s| format!(" success {s:.2}")).unwrap_or_default();
    eprintln!("learner: starting policy on the task: eval {:.3}{s}", eval.return_mean);
    Ok(())
}

/// Waits for the first φ the run's server publishes; None if the run was told to stop first.
/// Says every 10 s what it is waiting for.
fn wait_for_first_phi(
    t: &Transport,
    client: &mut arcrl_shared::phi::PhiClient,
    metrics: &mut MetricsWriter,
) -> Result<Option<PhiSnapshot>> {
    let since = Instant::now();
    let mut said = Instant::now();
    loop {
        metrics.beat();
        if t.terminating() {
            return Ok(None);
        }
        client.follow()?;
        if let (Some(version), (net, Some(params))) = (client.local_version(), client.network()) {
            return Ok(Some(PhiSnapshot { net: net.clone(), params: params.to_vec(), version }));
        }
        if said.elapsed() > Duration::from_secs(10) {
            eprintln!("learner: waiting for φ on arcrl/phi/weights ({:.0} s)", since.elapsed().as_secs_f64());
            said = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Where a used batch's bytes were read from and their checksum (the zero-copy evidence).
fn zero_copy_evidence(h: &RolloutHeader, view: &RolloutView) -> Value {
    let sum = view.checksum();
    json!({
        "actor_id": h.actor_id, "seq": h.seq, "incarnation": h.incarnation,
        "checksum_sent": format!("{:016x}", h.checksum), "checksum_used": format!("{sum:016x}"),
        "shm_file": ipc::shm_mapping_of(view.data().as_ptr()),
    })
}

/// The φ version a deterministic run that shapes with its own φ uses at learner version
/// `version`: the refit made at the last multiple of `repr.refit_every_versions` (φ version k is
/// the refit at version k · refit_every_versions); None before the warm-up or when not shaping so.
fn shaping_phi_wanted(cfg: &TrainConfig, version: u64, warmup_iterations: u64) -> Option<u64> {
    let own =
        cfg.shaping.alpha > 0.0 && cfg.shaping.with == ShapingWith::Phi && !cfg.downstream.is_downstream();
    (cfg.pipeline.deterministic && own && version >= warmup_iterations)
        .then(|| version / cfg.repr.refit_every_versions)
}

/// Takes a newer published φ for reward shaping once the warm-up is over; with `exactly`, only
/// that φ version.
fn follow_shaping_phi(
    client: &mut arcrl_shared::phi::PhiClient,
    learner: &mut Learner,
    warmup_iterations: u64,
    exactly: Option<u64>,
) -> Result<()> {
    client.follow()?;
    let newer = client.local_version() != learner.shaping.as_ref().map(|s| s.version);
    let wanted = exactly.is_none_or(|v| client.local_version() == Some(v));
    if newer && wanted && learner.version >= warmup_iterations {
        let (net, params) = client.network();
        if let Some(params) = params {
            learner.shaping = Some(PhiSnapshot {
                net: net.clone(),
                params: params.to_vec(),
                version: client.local_version().unwrap_or(0),
            });
        }
    }
    Ok(())
}

/// Writes the policy snapshot consumers load.
fn save_policy_snapshot(dir: &RunDir, learner: &Learner) -> Result<()> {
    let path = dir.policy();
    save_policy(&path, &learner.policy, &learner.params, learner.version)
        .with_context(|| format!("checkpoint {}", path.display()))
}

/// One line of progress for the learner's log.
fn progress_line(
    rep: &crate::update::UpdateReport,
    eval: Option<crate::update::Evaluation>,
    total: u64,
) -> String {
    let succ = rep.success_rate.map(|s| format!(" success {s:.2}")).unwrap_or_default();
    let ev = eval.map(|e| {
        let s = e.success_rate.map(|s| format!("success {s:.2}")).unwrap_or_default();
        let b = e.blocked_success_rate.map(|b| format!(" blocked {b:.2}")).unwrap_or_default();
        format!(" | eval {:.3} {s}{b}", e.return_mean)
    });
    format!(
        "[{:>4}/{total}] steps {:>9} return {:>9.3}{succ} kl {:.4} lag {:.1}{}",
        rep.iteration,
        rep.env_steps,
        rep.return_mean,
        rep.trpo.kl,
        rep.lag.mean,
        ev.unwrap_or_default()
    )
}
