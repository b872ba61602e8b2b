//! The simulation actor: owns many environments of one preset, steps them in lockstep with batched
//! inference of the newest policy it has, and publishes whole trajectory batches over iceoryx2.
//!
//! Each batch is written by [`collect`] straight into a loaned shared-memory sample (no staging
//! buffer), tagged with the policy version that acted and a checksum of its bytes, and sent. The
//! actor knows nothing of TRPO: it takes weights from the history-1 `arcrl/policy` service and
//! stops when the learner marks them finished or on SIGINT/SIGTERM.

use anyhow::{Context, Result};
use arcrl_shared::config::{PolicyInput, ProcessArgs, TrainConfig};
use arcrl_shared::env::{make_env, EnvBatch};
use arcrl_shared::ipc::{self, Limits, RolloutHeader, Transport, Waiter, Wake, WeightsHeader};
use arcrl_shared::metrics::{fields, MetricsWriter, Waiting};
use arcrl_shared::phi::PhiClient;
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{checksum, collect, CollectWork, InputMap, RolloutLayout};
use clap::Args;
use serde_json::json;
use std::time::{Duration, Instant};

/// Arguments of `arcrl actor` / `arcrl-actor`.
#[derive(Args, Debug, Clone)]
pub struct ActorArgs {
    /// Config and run directory.
    #[command(flatten)]
    pub run: ProcessArgs,
    /// This actor's id (0-based); seeds its environments and noise apart from other actors.
    #[arg(long, default_value_t = 0)]
    pub actor_id: u32,
    /// Restart count, set by the supervisor: a restarted actor draws fresh random streams.
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
}

/// Seed of actor `id` in its `incarnation`th life: distinct for every pair.
pub fn actor_seed(run_seed: u64, id: u32, incarnation: u32) -> u64 {
    run_seed ^ (0x9e37_79b9_7f4a_7c15u64.wrapping_mul(1 + id as u64 + ((incarnation as u64) << 32)))
}

/// Runs an actor until the learner finishes or a termination signal arrives.
pub fn run(args: ActorArgs) -> Result<()> {
    let cfg = args.run.load("actor")?;
    run_with(cfg, args.actor_id, args.incarnation, &args.run.run_dir)
}

/// [`run`] on an already loaded config.
pub fn run_with(cfg: TrainConfig, actor_id: u32, incarnation: u32, run_dir: &std::path::Path) -> Result<()> {
    let n = cfg.envs_per_actor();
    let deterministic = cfg.pipeline.deterministic;
    // A deterministic run redraws every batch's streams from (seed, actor, version), so a
    // restarted actor repeats what its earlier life would have sent.
    let seed = actor_seed(cfg.seed, actor_id, if deterministic { 0 } else { incarnation });
    let mut envs = EnvBatch::new(n, seed, || make_env(&cfg.env, &cfg.env_config))?;
    let spec = envs.spec().clone();
    let policy = cfg.policy(&spec);
    let layout = RolloutLayout::for_spec(&spec, n);
    let limits = Limits { actors: cfg.pipeline.actors };
    let t = Transport::new(&cfg.pipeline.prefix, &format!("actor-{actor_id}"), limits)?;
    let publisher = t.rollout_publisher(layout.len())?;
    let ready = t.notifier("arcrl/rollouts/ready")?;
    let weights = t.weights_subscriber("arcrl/policy")?;
    let policy_ready = Waiter::new(t.listener("arcrl/policy/ready")?)?;
    let mut metrics = MetricsWriter::open(run_dir, &format!("actor-{actor_id}"))?;
    metrics.go_live(&t)?;
    // A policy that sees φ(s) acts only once the first φ arrived, and keeps it (as the learner does).
    let mut phi = match cfg.policy_input {
        PolicyInput::Phi => Some(InputPhi::new(PhiClient::new(&t, spec.state_dim, &cfg.repr)?)),
        _ => None,
    };
    let mut rng = Rng::stream(seed, u64::MAX);
    let mut work = CollectWork::default();

    let mut params: Option<(WeightsHeader, Vec<f32>)> = None;
    let (mut seq, mut same_version, mut env_steps) = (0u64, 0usize, 0u64);
    let start = Instant::now();
    let mut waiting = Waiting::default();
    loop {
        metrics.beat();
        if t.terminating() {
            break;
        }
        if let Some(w) = ipc::receive_weights(&weights, policy.num_params())? {
            // Every published sample asks for fresh batches, a republished version too: a
            // restarted learner republishes the version it resumed at and needs new batches of it.
            same_version = 0;
            params = Some(w);
        }
        let Some((header, theta)) = &params else {
            waiting.still(&mut metrics, "weights", json!({"have_version": null}))?;
            if policy_ready.wait(Duration::from_millis(200))? == Wake::Terminate {
                break;
            }
            continue;
        };
        if header.flags & WeightsHeader::FINISHED != 0 {
            break;
        }
        if let Some(p) = &mut phi {
            if !p.ready()? {
                waiting.still(&mut metrics, "phi", json!({"have_version": header.version}))?;
                if policy_ready.wait(Duration::from_millis(200))? == Wake::Terminate {
                    break;
                }
                continue;
            }
        }
        if same_version >= cfg.pipeline.batches_per_version {
            // Enough batches of this version are in flight: wait for the learner's next one.
            let sent = json!({"have_version": header.version, "batches_sent": same_version});
            waiting.still(&mut metrics, "weights", sent)?;
            if policy_ready.wait(Duration::from_millis(200))? == Wake::Terminate {
                break;
            }
            continue;
        }
        waiting.over();
        let t0 = Instant::now();
        let sample =
            publisher.loan_slice_uninit(layout.len()).map_err(|e| anyhow::anyhow!("rollout loan: {e:?}"))?;
        // Zero-fill once so the payload is initialised memory; `collect` then overwrites every float.
        let mut sample = sample.write_from_fn(|_| 0.0f32);
        let inputs = InputMap::of(cfg.policy_input, phi.as_ref().and_then(InputPhi::phi))
            .expect("φ arrived before acting");
        if deterministic {
            let batch_seed = Rng::stream(seed, header.version).next_u64();
            envs.set_rngs((0..n as u64).map(|i| Rng::stream(batch_seed, i)).collect())
                .map_err(anyhow::Error::msg)?;
            rng = Rng::stream(batch_seed, u64::MAX);
        }
        collect(&mut envs, &policy, theta, inputs, false, &mut rng, &mut work, sample.payload_mut())
            .context("rollout")?;
        let sum = checksum(sample.payload());
        let mut h = RolloutHeader::new(actor_id, seq, header.version, &layout);
        h.incarnation = incarnation;
        h.checksum = sum;
        *sample.user_header_mut() = h;
        sample.send().map_err(|e| anyhow::anyhow!("rollout send: {e:?}"))?;
        ready.notify().map_err(|e| anyhow::anyhow!("rollout notify: {e:?}"))?;
        let rollout_s = t0.elapsed().as_secs_f64();
        env_steps += layout.steps() as u64;
        metrics.write(
            "batch",
            seq,
            fields(json!({
                "actor_id": actor_id, "incarnation": incarnation, "seq": seq, "policy_version": header.version,
                "checksum": format!("{sum:016x}"), "trajectories": n, "env_steps": env_steps,
                "steps_per_sec": layout.steps() as f64 / rollout_s.max(1e-9),
                "elapsed_s": start.elapsed().as_secs_f64(),
            })),
        )?;
        seq += 1;
        same_version += 1;
    }
    Ok(())
}

/// The frozen φ a policy that sees φ(s) acts through: the first version the run's server published.
struct InputPhi {
    client: PhiClient,
    params: Option<Vec<f32>>,
}

impl InputPhi {
    fn new(client: PhiClient) -> Self {
        Self { client, params: None }
    }

    /// Whether φ has arrived (taking it if it just did).
    fn ready(&mut self) -> Result<bool> {
        if self.params.is_none() {
            self.client.follow()?;
            if let (_, Some(p)) = self.client.network() {
                self.params = Some(p.to_vec());
                eprintln!(
                    "actor: the policy sees φ(s) of φ version {}",
                    self.client.local_version().unwrap_or(0)
                );
            }
        }
        Ok(self.params.is_some())
    }

    /// φ's network and the kept parameters, once [`InputPhi::ready`] said yes.
    fn phi(&self) -> Option<(&arcrl_shared::nn::Mlp, &[f32])> {
        self.params.as_deref().map(|p| (self.client.network().0, p))
    }
}
