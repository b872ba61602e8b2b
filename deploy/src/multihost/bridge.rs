//! `arcrl bridge`: one process per host that carries the run's services (the hub beside the
//! learner, a spoke beside remote actors); what both roles share: the weights streams, the
//! counters of what was carried and their records.

use super::security::JoinSecurity;
use super::{hub, security, spoke};
use anyhow::{anyhow, Result};
use arcrl_shared::config::{ProcessArgs, TrainConfig};
use arcrl_shared::env::{make_env, EnvSpec};
use arcrl_shared::ipc::{Limits, Mapping, Transport};
use arcrl_shared::metrics::{fields, MetricsWriter};
use arcrl_shared::nn::Mlp;
use arcrl_shared::repr::{phi_network, psi_network};
use arcrl_shared::rollout::RolloutLayout;
use clap::Args;
use serde_json::json;
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Arguments of `arcrl bridge`.
#[derive(Args, Debug, Clone)]
pub struct BridgeArgs {
    /// Config and run directory of this host's part of the run.
    #[command(flatten)]
    pub run: ProcessArgs,
    /// Be a spoke: connect to the hub at this endpoint (`tcp/<ip>:<port>`) and carry run `--run`.
    /// Without it, be the hub listening on the config's `pipeline.listen`.
    #[arg(long, value_name = "ENDPOINT", requires = "run_name")]
    pub connect: Option<String>,
    /// Name of the run on the Zenoh side (a spoke learns it from `arcrl join`).
    #[arg(long = "run", value_name = "NAME")]
    pub run_name: Option<String>,
    /// A spoke's name in the run's records: its processes appear there as `<name>/<process>`.
    #[arg(long, default_value = "remote")]
    pub host_name: String,
    /// A spoke's TLS and user/password (a hub's come from the config's `pipeline`).
    #[command(flatten)]
    pub security: JoinSecurity,
}

/// The run's name on the Zenoh side: its iceoryx2 prefix (unique per run).
pub fn run_name(cfg: &TrainConfig) -> String {
    cfg.pipeline.prefix.clone()
}

/// What a hub answers on `arcrl/<run>/join`.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct JoinReply {
    /// The run's name on the Zenoh side.
    pub run: String,
    /// The run's resolved config (TOML).
    pub config: String,
    /// The first of the actor ids given to the joining host.
    pub first_actor_id: u32,
}

/// Counters of what a bridge carried, written as `bridge` records.
#[derive(Default)]
pub(super) struct Carried {
    pub(super) rollouts: u64,
    /// Policy versions.
    pub(super) weights: u64,
    /// φ and ψ versions.
    pub(super) phi: u64,
    pub(super) psi: u64,
    pub(super) refused: u64,
    /// Hub: policy versions between each forwarded batch's and the newest one, summed and at most.
    pub(super) lag_sum: u64,
    pub(super) lag_max: u64,
}

/// The weights a run's hub carries to its spokes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Stream {
    Policy,
    Mapped(Mapping),
}

impl Stream {
    pub(super) const ALL: [Stream; 3] =
        [Stream::Policy, Stream::Mapped(Mapping::Phi), Stream::Mapped(Mapping::Psi)];

    /// The host's own history-1 service of these weights.
    pub(super) fn service(self) -> &'static str {
        match self {
            Stream::Policy => "arcrl/policy",
            Stream::Mapped(m) => m.weights(),
        }
    }

    /// Its Zenoh key under the run, `arcrl/<run>/<key>`.
    pub(super) fn key(self, run: &str) -> String {
        let tail = match self {
            Stream::Policy => "policy",
            Stream::Mapped(Mapping::Phi) => "phi",
            Stream::Mapped(Mapping::Psi) => "psi",
        };
        format!("arcrl/{run}/{tail}")
    }

    /// The network of a φ or ψ stream.
    pub(super) fn network(self, cfg: &TrainConfig, spec: &EnvSpec) -> Option<Mlp> {
        match self {
            Stream::Policy => None,
            Stream::Mapped(Mapping::Phi) => Some(phi_network(spec.state_dim, &cfg.repr)),
            Stream::Mapped(Mapping::Psi) => Some(psi_network(spec.state_dim, &cfg.repr)),
        }
    }

    /// Parameters of one version.
    pub(super) fn n_params(self, cfg: &TrainConfig, spec: &EnvSpec) -> usize {
        self.network(cfg, spec).map_or_else(|| cfg.policy(spec).num_params(), |n| n.num_params())
    }

    pub(super) fn count(self, c: &mut Carried) {
        match self {
            Stream::Policy => c.weights += 1,
            Stream::Mapped(Mapping::Phi) => c.phi += 1,
            Stream::Mapped(Mapping::Psi) => c.psi += 1,
        }
    }
}

/// This host's part of the run, what either role carries: its config, environment, services and
/// batch layout.
pub(super) struct Side<'a> {
    pub(super) cfg: &'a TrainConfig,
    pub(super) spec: &'a EnvSpec,
    pub(super) t: &'a Transport,
    pub(super) layout: &'a RolloutLayout,
}

/// What opening a weights stream needs: the run's Zenoh session and its name there, this host's
/// services, and the run's config and environment (for the networks and their sizes).
pub(super) struct Link<'a> {
    pub(super) session: &'a zenoh::Session,
    pub(super) t: &'a Transport,
    pub(super) run: &'a str,
    pub(super) cfg: &'a TrainConfig,
    pub(super) spec: &'a EnvSpec,
}

impl Link<'_> {
    /// A publisher of `key` with blocking congestion control: a slow link slows the sender
    /// instead of dropping what it sends.
    pub(super) fn publisher(&self, key: String) -> Result<zenoh::pubsub::Publisher<'static>> {
        self.session.declare_publisher(key).congestion_control(CongestionControl::Block).wait().map_err(zerr)
    }
}

/// A Zenoh error as this crate's error.
pub(super) fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow!("zenoh: {e}")
}

/// Runs `arcrl bridge` until the run finishes or a termination signal arrives.
pub fn run(args: BridgeArgs) -> Result<()> {
    let cfg = args.run.load("bridge")?;
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    let layout = RolloutLayout::for_spec(&spec, cfg.envs_per_actor());
    let t = Transport::new(&cfg.pipeline.prefix, "bridge", Limits { actors: cfg.pipeline.actors })?;
    let mut metrics = MetricsWriter::open(&args.run.run_dir, "bridge")?;
    metrics.go_live(&t)?;
    match &args.connect {
        None => hub::run(&Side { cfg: &cfg, spec: &spec, t: &t, layout: &layout }, &mut metrics),
        Some(endpoint) => {
            let name = args.run_name.as_deref().expect("clap requires --run with --connect");
            let security = args.security.link(endpoint)?;
            let session = security::open_session(None, Some(endpoint), &security)?;
            let side = Side { cfg: &cfg, spec: &spec, t: &t, layout: &layout };
            spoke::run(&session, name, &args.host_name, &side, &mut metrics)
        }
    }
}

/// When a bridge's loop reports and ends: a `bridge` record every 5 s, and the end 2 s after the
/// run's final policy went by (so that what was sent last still crosses).
pub(super) struct Pace {
    /// When the run's final policy went by.
    pub(super) finished_at: Option<Instant>,
    last_report: Instant,
}

impl Pace {
    /// A loop's pace; `finished` if the final policy has gone by already.
    pub(super) fn new(finished: bool) -> Self {
        Self { finished_at: finished.then(Instant::now), last_report: Instant::now() }
    }

    /// Beats, and says whether the loop is over: a termination signal, or 2 s after the final policy.
    pub(super) fn over(&self, t: &Transport, metrics: &mut MetricsWriter) -> bool {
        metrics.beat();
        t.terminating() || self.finished_at.is_some_and(|f| f.elapsed() > Duration::from_secs(2))
    }

    /// Writes a `bridge` record if 5 s have passed since the last one.
    pub(super) fn report(&mut self, metrics: &mut MetricsWriter, c: &Carried) -> Result<()> {
        if self.last_report.elapsed() > Duration::from_secs(5) {
            report(metrics, c)?;
            self.last_report = Instant::now();
        }
        Ok(())
    }
}

/// Writes a `bridge` record of what was carried so far.
pub(super) fn report(metrics: &mut MetricsWriter, c: &Carried) -> Result<()> {
    metrics.write(
        "bridge",
        c.rollouts,
        fields(json!({
            "rollouts": c.rollouts, "weights": c.weights, "phi": c.phi, "psi": c.psi, "refused": c.refused,
            "lag_mean": c.lag_sum as f64 / c.rollouts.max(1) as f64, "lag_max": c.lag_max,
        })),
    )?;
    Ok(())
}
