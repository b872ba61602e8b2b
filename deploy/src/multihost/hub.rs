//! The hub side of a run across hosts: beside the learner, it sends each new local weights
//! version to the spokes, answers late joiners and join requests, and publishes the batches
//! spokes forward into the local rollout service.

use super::bridge::{report, run_name, zerr, Carried, JoinReply, Link, Pace, Side, Stream};
use super::security::{open_session, LinkSecurity};
use super::wire::{decode_rollout, encode_weights};
use anyhow::{anyhow, bail, Result};
use arcrl_shared::ipc::{self, MetricsHeader, WeightsHeader, WeightsSubscriber};
use arcrl_shared::metrics::{fields, MetricsWriter, Record};
use serde_json::json;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::Wait;

/// Hub side of a [`Stream`]: each new local version goes out on the stream's key, and the newest
/// answers `<key>/latest` for late joiners.
struct WeightsOut {
    stream: Stream,
    local: WeightsSubscriber,
    n_params: usize,
    out: zenoh::pubsub::Publisher<'static>,
    latest_q: zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>,
    latest: Option<Vec<u8>>,
}

impl WeightsOut {
    fn open(link: &Link, stream: Stream) -> Result<Self> {
        let key = stream.key(link.run);
        Ok(Self {
            stream,
            local: link.t.weights_subscriber(stream.service())?,
            n_params: stream.n_params(link.cfg, link.spec),
            out: link.publisher(key.clone())?,
            latest_q: link.session.declare_queryable(format!("{key}/latest")).wait().map_err(zerr)?,
            latest: None,
        })
    }

    /// Sends the newest local version, if one arrived since the last call, and returns its header.
    fn forward(&mut self, carried: &mut Carried) -> Result<Option<WeightsHeader>> {
        let Some((h, params)) = ipc::receive_weights(&self.local, self.n_params)? else {
            return Ok(None);
        };
        let bytes = encode_weights(&h, &params);
        self.out.put(bytes.clone()).wait().map_err(zerr)?;
        self.latest = Some(bytes);
        self.stream.count(carried);
        Ok(Some(h))
    }

    /// Answers the `<key>/latest` queries that are waiting.
    fn answer(&self) -> Result<()> {
        while let Some(q) = self.latest_q.try_recv().map_err(zerr)? {
            match &self.latest {
                Some(b) => q.reply(q.key_expr().clone(), b.clone()).wait().map_err(zerr)?,
                None => q.reply_err("no version published yet").wait().map_err(zerr)?,
            }
        }
        Ok(())
    }
}

/// The hub: until the run's final policy has gone out (or a termination signal).
pub(super) fn run(side: &Side, metrics: &mut MetricsWriter) -> Result<()> {
    let &Side { cfg, spec, t, layout } = side;
    if cfg.pipeline.listen_address().map_err(|e| anyhow!(e))?.is_none() {
        bail!("the hub bridge needs `pipeline.listen` (the endpoint joining hosts connect to)");
    }
    let name = run_name(cfg);
    let session = open_session(Some(&cfg.pipeline.listen), None, &LinkSecurity::of_hub(&cfg.pipeline))?;
    let link = Link { session: &session, t, run: &name, cfg, spec };
    let mut streams = Stream::ALL.iter().map(|&s| WeightsOut::open(&link, s)).collect::<Result<Vec<_>>>()?;
    let join_q = session.declare_queryable(format!("arcrl/{name}/join")).wait().map_err(zerr)?;
    let rollouts_in = session
        .declare_subscriber(format!("arcrl/{name}/rollouts"))
        .with(zenoh::handlers::FifoChannel::new(4))
        .wait()
        .map_err(zerr)?;
    let remote_metrics = session
        .declare_subscriber(format!("arcrl/{name}/metrics/*"))
        .with(zenoh::handlers::FifoChannel::new(256))
        .wait()
        .map_err(zerr)?;
    let publisher = t.rollout_publisher(layout.len())?;
    let ready = t.notifier("arcrl/rollouts/ready")?;
    // Joiners get the run's config without this host's security files (their paths are not
    // theirs to know, nor of use to them).
    let mut shared = cfg.clone();
    shared.pipeline.tls_certificate.clear();
    shared.pipeline.tls_private_key.clear();
    shared.pipeline.auth_dictionary.clear();
    let config_toml = toml::to_string(&shared)?;
    let mut next_actor_id = cfg.pipeline.actors as u32;
    let mut newest_version = 0u64;
    let mut carried = Carried::default();
    let mut pace = Pace::new(false);
    loop {
        if pace.over(t, metrics) {
            break;
        }
        for stream in &mut streams {
            if let Some(h) = stream.forward(&mut carried)? {
                if stream.stream == Stream::Policy {
                    newest_version = h.version;
                    if h.flags & WeightsHeader::FINISHED != 0 {
                        pace.finished_at = Some(Instant::now());
                    }
                }
            }
            stream.answer()?;
        }
        while let Some(q) = join_q.try_recv().map_err(zerr)? {
            let asked = q.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
            let n = asked.try_into().map(u32::from_le_bytes).unwrap_or(0);
            if n == 0 || n > 4096 {
                q.reply_err(format!("a join must ask for 1 to 4096 actors, not {n}")).wait().map_err(zerr)?;
                continue;
            }
            let reply =
                JoinReply { run: name.clone(), config: config_toml.clone(), first_actor_id: next_actor_id };
            next_actor_id += n;
            metrics.write(
                "join",
                next_actor_id as u64,
                fields(json!({"first_actor_id": reply.first_actor_id, "actors": n})),
            )?;
            q.reply(q.key_expr().clone(), serde_json::to_vec(&reply)?).wait().map_err(zerr)?;
        }
        while let Some(m) = remote_metrics.try_recv().map_err(zerr)? {
            relay_metrics(metrics, m.key_expr().as_str(), &m.payload().to_bytes())?;
        }
        // Forward what arrived; wait briefly for more so the loop does not spin.
        if let Some(sample) = rollouts_in.recv_timeout(Duration::from_millis(5)).map_err(zerr)? {
            let bytes = sample.payload().to_bytes();
            match decode_rollout(&bytes) {
                Ok((h, payload)) if payload.len() <= 2 * layout.len() => {
                    let loan = publisher
                        .loan_slice_uninit(payload.len())
                        .map_err(|e| anyhow!("rollout loan: {e:?}"))?;
                    let mut s = loan.write_from_slice(&payload);
                    *s.user_header_mut() = h;
                    s.send().map_err(|e| anyhow!("rollout send: {e:?}"))?;
                    ready.notify().map_err(|e| anyhow!("rollout notify: {e:?}"))?;
                    carried.rollouts += 1;
                    let lag = newest_version.saturating_sub(h.policy_version);
                    carried.lag_sum += lag;
                    carried.lag_max = carried.lag_max.max(lag);
                }
                Ok((_, payload)) => {
                    carried.refused += 1;
                    eprintln!(
                        "bridge: refused a rollout of {} floats (batches have {})",
                        payload.len(),
                        layout.len()
                    );
                }
                Err(why) => {
                    carried.refused += 1;
                    eprintln!("bridge: refused a rollout message: {why}");
                }
            }
        }
        pace.report(metrics, &carried)?;
    }
    report(metrics, &carried)
}

/// A remote host's metrics message (kind, then a record's JSON or a heartbeat's process name),
/// into this host's run as `<host>/<process>`: records appended to `metrics.jsonl`, both sent live.
fn relay_metrics(metrics: &mut MetricsWriter, key: &str, bytes: &[u8]) -> Result<()> {
    let host = key.rsplit('/').next().unwrap_or("remote");
    if bytes.len() < 4 {
        return Ok(());
    }
    let (kind, payload) = bytes.split_at(4);
    let text = String::from_utf8_lossy(payload);
    match u32::from_le_bytes(kind.try_into().expect("4 bytes")) {
        MetricsHeader::HEARTBEAT => metrics.relay_heartbeat(&format!("{host}/{text}")),
        MetricsHeader::RECORD => {
            if let Some(mut rec) = Record::parse(&text) {
                rec.process = format!("{host}/{}", rec.process);
                metrics.relay(&rec)?;
            }
        }
        _ => {}
    }
    Ok(())
}
