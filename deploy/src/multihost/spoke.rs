//! The spoke side of a run across hosts: beside remote actors, it republishes the hub's weights
//! into this host's services (serving φ and ψ requests from a local replica) and forwards this
//! host's batches and metrics to the hub.

use super::bridge::{report, zerr, Carried, Link, Pace, Side, Stream};
use super::wire::{decode_weights, encode_rollout};
use anyhow::{anyhow, Context, Result};
use arcrl_repserver::service::{PhiModel, PhiService};
use arcrl_shared::ipc::{self, Limits, WeightsHeader, WeightsPublisher};
use arcrl_shared::metrics::MetricsWriter;
use arcrl_shared::nn::Mlp;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::Wait;

/// Spoke side of a [`Stream`]: versions from the hub, newest first, republished into this host's
/// service of the same name; for φ and ψ also served to this host's requests by a local replica.
struct WeightsIn {
    stream: Stream,
    from: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
    local: WeightsPublisher,
    n_params: usize,
    /// φ or ψ: the network the replica evaluates.
    net: Option<Mlp>,
    newest: Option<u64>,
    replica: Option<PhiService>,
}

impl WeightsIn {
    fn open(link: &Link, stream: Stream) -> Result<Self> {
        let n_params = stream.n_params(link.cfg, link.spec);
        Ok(Self {
            stream,
            from: link.session.declare_subscriber(stream.key(link.run)).wait().map_err(zerr)?,
            local: link.t.weights_publisher(stream.service(), n_params)?,
            n_params,
            net: stream.network(link.cfg, link.spec),
            newest: None,
            replica: None,
        })
    }

    /// Asks the hub for its newest version (a late joiner starts from it).
    fn fetch_latest(
        &mut self,
        session: &zenoh::Session,
        run: &str,
        ctx: &Local,
        c: &mut Carried,
    ) -> Result<bool> {
        let mut finished = false;
        let key = format!("{}/latest", self.stream.key(run));
        if let Ok(replies) = session.get(key).timeout(Duration::from_secs(5)).wait() {
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    finished |= self.take(&sample.payload().to_bytes(), ctx, c)?;
                }
            }
        }
        Ok(finished)
    }

    /// Takes what arrived; true once the run's final policy did.
    fn receive(&mut self, ctx: &Local, c: &mut Carried) -> Result<bool> {
        let mut finished = false;
        while let Some(sample) = self.from.try_recv().map_err(zerr)? {
            finished |= self.take(&sample.payload().to_bytes(), ctx, c)?;
        }
        Ok(finished)
    }

    fn take(&mut self, bytes: &[u8], ctx: &Local, c: &mut Carried) -> Result<bool> {
        let (h, params) = decode_weights(bytes, self.n_params)
            .map_err(|e| anyhow!("{:?} weights from the hub: {e}", self.stream))?;
        let finished = h.flags & WeightsHeader::FINISHED != 0;
        if self.newest.is_some_and(|n| h.version < n) && !finished {
            return Ok(false);
        }
        self.newest = Some(h.version);
        ipc::publish_weights(&self.local, &params, h.version, h.flags)?;
        if let (Stream::Mapped(mapping), Some(net)) = (self.stream, &self.net) {
            let model = PhiModel { version: h.version, net: net.clone(), params };
            match &self.replica {
                Some(service) => service.publish(model),
                None => {
                    self.replica = Some(PhiService::start(
                        &ctx.prefix,
                        ctx.limits,
                        mapping,
                        net.input_dim(),
                        ctx.max_request_states,
                        model,
                    )?);
                }
            }
        } else {
            ctx.policy_ready.notify().map_err(|e| anyhow!("policy notify: {e:?}"))?;
        }
        self.stream.count(c);
        Ok(finished)
    }
}

/// What a spoke's streams need of its host.
struct Local {
    prefix: String,
    limits: Limits,
    max_request_states: usize,
    /// Wakes this host's actors waiting for a policy.
    policy_ready: ipc::EventNotifier,
}

/// A spoke: until the run's final policy has arrived (or a termination signal).
pub(super) fn run(
    session: &zenoh::Session,
    name: &str,
    host: &str,
    side: &Side,
    metrics: &mut MetricsWriter,
) -> Result<()> {
    let &Side { cfg, spec, t, layout } = side;
    let link = Link { session, t, run: name, cfg, spec };
    let rollouts_out = link.publisher(format!("arcrl/{name}/rollouts"))?;
    let mut streams = Stream::ALL.iter().map(|&s| WeightsIn::open(&link, s)).collect::<Result<Vec<_>>>()?;
    let policy_ready = t.notifier("arcrl/policy/ready")?;
    let local = Local {
        prefix: cfg.pipeline.prefix.clone(),
        limits: Limits { actors: cfg.pipeline.actors },
        max_request_states: cfg.repr.max_request_states,
        policy_ready,
    };
    // This host's records and heartbeats, for the run's metrics.jsonl and monitor.
    let metrics_in = t.metrics_subscriber()?;
    let metrics_out = link.publisher(format!("arcrl/{name}/metrics/{host}"))?;
    let rollouts = t.rollout_subscriber()?;
    let waiter = ipc::Waiter::new(t.listener("arcrl/rollouts/ready")?)?;
    let mut carried = Carried::default();
    // A late joiner starts from the newest versions instead of waiting for the next ones.
    let mut finished = false;
    for stream in &mut streams {
        finished |= stream.fetch_latest(session, name, &local, &mut carried)?;
    }
    let mut pace = Pace::new(finished);
    loop {
        if pace.over(t, metrics) {
            break;
        }
        for stream in &mut streams {
            if stream.receive(&local, &mut carried)? && pace.finished_at.is_none() {
                pace.finished_at = Some(Instant::now());
            }
        }
        while let Some(m) = metrics_in.receive().map_err(|e| anyhow!("metrics receive: {e:?}"))? {
            let mut b = m.user_header().kind.to_le_bytes().to_vec();
            b.extend_from_slice(m.payload());
            metrics_out.put(b).wait().map_err(zerr)?;
        }
        let mut idle = true;
        while let Some(s) = rollouts.receive().map_err(|e| anyhow!("rollout receive: {e:?}"))? {
            if s.payload().len() > 2 * layout.len() {
                carried.refused += 1;
                continue;
            }
            rollouts_out.put(encode_rollout(s.user_header(), s.payload())).wait().map_err(zerr)?;
            carried.rollouts += 1;
            idle = false;
        }
        if idle {
            // Until an actor's batch (its notification) or the next look at the other streams.
            if waiter.wait(Duration::from_millis(2))? == ipc::Wake::Terminate {
                break;
            }
        }
        pace.report(metrics, &carried)?;
    }
    report(metrics, &carried).context("bridge report")
}
