//! `arcrl bridge`: carries one run's services between the iceoryx2 shared memory of a host and
//! Zenoh, so that actors on other hosts (`arcrl join`) feed the run's learner.
//!
//! Two roles, one per host:
//! - the **hub**, beside the learner (`arcrl up` starts it when `pipeline.listen` is set), listens
//!   on the endpoint; it publishes every local policy version on `arcrl/<run>/policy`, answers
//!   `arcrl/<run>/policy/latest` (a late joiner gets the newest version at once) and
//!   `arcrl/<run>/join` (the run's config and a block of actor ids), and publishes each batch
//!   that arrives on `arcrl/<run>/rollouts` into the local rollout service, where the learner and
//!   the representation server take it like any local actor's;
//! - a **spoke**, beside remote actors (`arcrl join` starts it), connects to the endpoint; it
//!   publishes the policy into its host's weights service and forwards its actors' batches.
//!
//! φ and its decoder ψ travel like the policy (`arcrl/<run>/phi`, `arcrl/<run>/psi`, each with a
//! `/latest` query). A spoke republishes them into its host's `arcrl/phi/weights` and
//! `arcrl/psi/weights` and answers that host's `arcrl/phi` and `arcrl/psi` requests from a local
//! replica of the newest version, so no per-state request crosses the network.
//!
//! Rollouts travel with blocking congestion control, so a slow link slows the actors (bounded
//! back-pressure, as locally) instead of dropping batches. Each batch keeps its actor's header
//! and checksum, which the learner verifies: the checksum is end to end. Zenoh's multicast
//! scouting is off and a hub listens on loopback unless `pipeline.listen_beyond_loopback`.

use anyhow::{anyhow, bail, Context, Result};
use arcrl_repserver::service::{PhiModel, PhiService};
use arcrl_shared::config::{ProcessArgs, TrainConfig};
use arcrl_shared::env::{make_env, EnvSpec};
use arcrl_shared::ipc::{
    self, Limits, Mapping, MetricsHeader, RolloutHeader, Transport, WeightsHeader, WeightsPublisher,
    WeightsSubscriber,
};
use arcrl_shared::metrics::{fields, MetricsWriter, Record};
use arcrl_shared::nn::Mlp;
use arcrl_shared::repr::{phi_network, psi_network};
use arcrl_shared::rollout::RolloutLayout;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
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

/// Bytes of a [`RolloutHeader`] on the wire.
pub const ROLLOUT_HEADER_BYTES: usize = 56;
/// Bytes of a [`WeightsHeader`] on the wire.
pub const WEIGHTS_HEADER_BYTES: usize = 24;

/// A batch as bytes: its header's fields, little-endian in declaration order, then the payload.
pub fn encode_rollout(h: &RolloutHeader, payload: &[f32]) -> Vec<u8> {
    let mut b = Vec::with_capacity(ROLLOUT_HEADER_BYTES + 4 * payload.len());
    for v in [h.schema, h.actor_id] {
        b.extend(v.to_le_bytes());
    }
    b.extend(h.seq.to_le_bytes());
    b.extend(h.policy_version.to_le_bytes());
    for v in [h.n_traj, h.n_steps, h.state_dim, h.goal_dim, h.act_dim, h.incarnation] {
        b.extend(v.to_le_bytes());
    }
    b.extend(h.checksum.to_le_bytes());
    b.extend(payload.iter().flat_map(|x| x.to_le_bytes()));
    b
}

/// Reads 4 or 8 little-endian bytes at a cursor.
struct Cursor<'a>(&'a [u8]);

impl Cursor<'_> {
    fn u32(&mut self) -> u32 {
        let (v, rest) = self.0.split_at(4);
        self.0 = rest;
        u32::from_le_bytes(v.try_into().expect("4 bytes"))
    }
    fn u64(&mut self) -> u64 {
        let (v, rest) = self.0.split_at(8);
        self.0 = rest;
        u64::from_le_bytes(v.try_into().expect("8 bytes"))
    }
}

fn floats(bytes: &[u8]) -> Result<Vec<f32>, String> {
    if !bytes.len().is_multiple_of(4) {
        return Err(format!("a payload of {} bytes is not whole f32 values", bytes.len()));
    }
    Ok(bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
}

/// The inverse of [`encode_rollout`]; refuses a message too short for its header or not whole floats.
pub fn decode_rollout(bytes: &[u8]) -> Result<(RolloutHeader, Vec<f32>), String> {
    if bytes.len() < ROLLOUT_HEADER_BYTES {
        return Err(format!("a rollout message of {} bytes is shorter than its header", bytes.len()));
    }
    let mut c = Cursor(bytes);
    let h = RolloutHeader {
        schema: c.u32(),
        actor_id: c.u32(),
        seq: c.u64(),
        policy_version: c.u64(),
        n_traj: c.u32(),
        n_steps: c.u32(),
        state_dim: c.u32(),
        goal_dim: c.u32(),
        act_dim: c.u32(),
        incarnation: c.u32(),
        checksum: c.u64(),
    };
    Ok((h, floats(c.0)?))
}

/// Weights as bytes: header fields little-endian, then the parameters.
pub fn encode_weights(h: &WeightsHeader, params: &[f32]) -> Vec<u8> {
    let mut b = Vec::with_capacity(WEIGHTS_HEADER_BYTES + 4 * params.len());
    b.extend(h.schema.to_le_bytes());
    b.extend(h.flags.to_le_bytes());
    b.extend(h.version.to_le_bytes());
    b.extend(h.n_params.to_le_bytes());
    b.extend(params.iter().flat_map(|x| x.to_le_bytes()));
    b
}

/// The inverse of [`encode_weights`], refusing a parameter count other than `expected`.
pub fn decode_weights(bytes: &[u8], expected: usize) -> Result<(WeightsHeader, Vec<f32>), String> {
    if bytes.len() < WEIGHTS_HEADER_BYTES {
        return Err(format!("a weights message of {} bytes is shorter than its header", bytes.len()));
    }
    let mut c = Cursor(bytes);
    let h = WeightsHeader { schema: c.u32(), flags: c.u32(), version: c.u64(), n_params: c.u64() };
    let params = floats(c.0)?;
    if params.len() != expected || h.n_params != expected as u64 {
        return Err(format!("weights with {} parameters; this run's policy has {expected}", params.len()));
    }
    Ok((h, params))
}

/// How a run's Zenoh link is secured; all empty = plain TCP, no authentication.
#[derive(Debug, Clone, Default)]
pub struct LinkSecurity {
    /// Hub of a `tls/` endpoint: PEM files of its certificate and private key.
    pub certificate: Option<PathBuf>,
    /// See [`LinkSecurity::certificate`].
    pub private_key: Option<PathBuf>,
    /// Spoke of a `tls/` endpoint: PEM file of the CA that signed the hub's certificate.
    pub root_ca: Option<PathBuf>,
    /// Hub: a file of `user:password` lines, who may join.
    pub dictionary: Option<PathBuf>,
    /// Spoke: the user and password it joins as.
    pub credentials: Option<(String, String)>,
}

impl LinkSecurity {
    /// A hub's, from the run's `pipeline` config.
    pub fn of_hub(p: &arcrl_shared::config::PipelineConfig) -> Self {
        let path = |s: &str| (!s.is_empty()).then(|| PathBuf::from(s));
        Self {
            certificate: path(&p.tls_certificate),
            private_key: path(&p.tls_private_key),
            dictionary: path(&p.auth_dictionary),
            ..Self::default()
        }
    }

    fn apply(&self, c: &mut zenoh::Config) -> Result<()> {
        let files = [
            ("transport/link/tls/listen_certificate", &self.certificate),
            ("transport/link/tls/listen_private_key", &self.private_key),
            ("transport/link/tls/root_ca_certificate", &self.root_ca),
            ("transport/auth/usrpwd/dictionary_file", &self.dictionary),
        ];
        for (key, file) in files {
            if let Some(f) = file {
                if !f.is_file() {
                    bail!("{} (for zenoh's {key}) is not a readable file", f.display());
                }
                set(c, key, serde_json::to_string(&f.display().to_string())?)?;
            }
        }
        if let Some((user, password)) = &self.credentials {
            set(c, "transport/auth/usrpwd/user", serde_json::to_string(user)?)?;
            set(c, "transport/auth/usrpwd/password", serde_json::to_string(password)?)?;
        }
        Ok(())
    }
}

/// How `arcrl join` (and the spoke bridge it starts) authenticates to a secured hub.
#[derive(Args, Debug, Clone, Default)]
pub struct JoinSecurity {
    /// For a `tls/` endpoint: PEM file of the certificate authority that signed the hub's
    /// certificate (`pipeline.tls_certificate`); the hub's certificate must name its address.
    #[arg(long, value_name = "PEM")]
    pub tls_root_ca: Option<PathBuf>,
    /// Join as this user of the hub's `pipeline.auth_dictionary`.
    #[arg(long, requires = "password_file")]
    pub user: Option<String>,
    /// File whose first line is the password of `--user` (a file, so that `ps` does not show it).
    #[arg(long, value_name = "FILE", requires = "user")]
    pub password_file: Option<PathBuf>,
}

impl JoinSecurity {
    /// The link security these flags ask for, the password read from its file.
    pub fn link(&self, endpoint: &str) -> Result<LinkSecurity> {
        if endpoint.starts_with("tls/") != self.tls_root_ca.is_some() {
            bail!("--tls-root-ca goes with a `tls/` endpoint and only with one (endpoint `{endpoint}`)");
        }
        let credentials = match (&self.user, &self.password_file) {
            (Some(user), Some(file)) => {
                let text = std::fs::read_to_string(file)
                    .with_context(|| format!("reading the password file {}", file.display()))?;
                let password = text.lines().next().unwrap_or("").trim().to_string();
                if password.is_empty() {
                    bail!("the password file {} is empty", file.display());
                }
                Some((user.clone(), password))
            }
            _ => None,
        };
        Ok(LinkSecurity { root_ca: self.tls_root_ca.clone(), credentials, ..LinkSecurity::default() })
    }

    /// The same flags, to pass on to a spoke bridge.
    pub fn args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut flag = |name: &str, v: String| a.extend([name.to_string(), v]);
        if let Some(ca) = &self.tls_root_ca {
            flag("--tls-root-ca", ca.display().to_string());
        }
        if let (Some(user), Some(file)) = (&self.user, &self.password_file) {
            flag("--user", user.clone());
            flag("--password-file", file.display().to_string());
        }
        a
    }
}

fn set(c: &mut zenoh::Config, k: &str, v: String) -> Result<()> {
    c.insert_json5(k, &v).map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))
}

/// A Zenoh session of a run: peer mode, no multicast scouting, secured as `security` says, and
/// either listening on `listen` or connecting to `connect` (retrying while the other side is away).
pub fn open_session(
    listen: Option<&str>,
    connect: Option<&str>,
    security: &LinkSecurity,
) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    security.apply(&mut c)?;
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "listen/endpoints", serde_json::to_string(&listen.into_iter().collect::<Vec<_>>())?)?;
    set(&mut c, "connect/endpoints", serde_json::to_string(&connect.into_iter().collect::<Vec<_>>())?)?;
    if connect.is_some() {
        // Keep trying to reach a hub that is away, instead of failing once.
        set(&mut c, "connect/timeout_ms", "-1".into())?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
    }
    zenoh::open(c).wait().map_err(|e| anyhow!("zenoh session ({listen:?} / {connect:?}): {e}"))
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
struct Carried {
    rollouts: u64,
    /// Policy versions.
    weights: u64,
    /// φ and ψ versions.
    phi: u64,
    psi: u64,
    refused: u64,
    /// Hub: policy versions between each forwarded batch's and the newest one, summed and at most.
    lag_sum: u64,
    lag_max: u64,
}

/// The weights a run's hub carries to its spokes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Policy,
    Mapped(Mapping),
}

impl Stream {
    const ALL: [Stream; 3] = [Stream::Policy, Stream::Mapped(Mapping::Phi), Stream::Mapped(Mapping::Psi)];

    /// The host's own history-1 service of these weights.
    fn service(self) -> &'static str {
        match self {
            Stream::Policy => "arcrl/policy",
            Stream::Mapped(m) => m.weights(),
        }
    }

    /// Its Zenoh key under the run, `arcrl/<run>/<key>`.
    fn key(self, run: &str) -> String {
        let tail = match self {
            Stream::Policy => "policy",
            Stream::Mapped(Mapping::Phi) => "phi",
            Stream::Mapped(Mapping::Psi) => "psi",
        };
        format!("arcrl/{run}/{tail}")
    }

    /// The network of a φ or ψ stream.
    fn network(self, cfg: &TrainConfig, spec: &EnvSpec) -> Option<Mlp> {
        match self {
            Stream::Policy => None,
            Stream::Mapped(Mapping::Phi) => Some(phi_network(spec.state_dim, &cfg.repr)),
            Stream::Mapped(Mapping::Psi) => Some(psi_network(spec.state_dim, &cfg.repr)),
        }
    }

    /// Parameters of one version.
    fn n_params(self, cfg: &TrainConfig, spec: &EnvSpec) -> usize {
        self.network(cfg, spec).map_or_else(|| cfg.policy(spec).num_params(), |n| n.num_params())
    }

    fn count(self, c: &mut Carried) {
        match self {
            Stream::Policy => c.weights += 1,
            Stream::Mapped(Mapping::Phi) => c.phi += 1,
            Stream::Mapped(Mapping::Psi) => c.psi += 1,
        }
    }
}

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
    fn open(
        session: &zenoh::Session,
        t: &Transport,
        run: &str,
        stream: Stream,
        cfg: &TrainConfig,
        spec: &EnvSpec,
    ) -> Result<Self> {
        let key = stream.key(run);
        Ok(Self {
            stream,
            local: t.weights_subscriber(stream.service())?,
            n_params: stream.n_params(cfg, spec),
            out: session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(zerr)?,
            latest_q: session.declare_queryable(format!("{key}/latest")).wait().map_err(zerr)?,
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
    fn open(
        session: &zenoh::Session,
        t: &Transport,
        run: &str,
        stream: Stream,
        cfg: &TrainConfig,
        spec: &EnvSpec,
    ) -> Result<Self> {
        let n_params = stream.n_params(cfg, spec);
        Ok(Self {
            stream,
            from: session.declare_subscriber(stream.key(run)).wait().map_err(zerr)?,
            local: t.weights_publisher(stream.service(), n_params)?,
            n_params,
            net: stream.network(cfg, spec),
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

fn zerr(e: zenoh::Error) -> anyhow::Error {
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
        None => hub(&cfg, &spec, &t, &mut metrics, &layout),
        Some(endpoint) => {
            let name = args.run_name.as_deref().expect("clap requires --run with --connect");
            let security = args.security.link(endpoint)?;
            let session = open_session(None, Some(endpoint), &security)?;
            spoke(&session, name, &args.host_name, &cfg, &spec, &t, &mut metrics, &layout)
        }
    }
}

fn hub(
    cfg: &TrainConfig,
    spec: &EnvSpec,
    t: &Transport,
    metrics: &mut MetricsWriter,
    layout: &RolloutLayout,
) -> Result<()> {
    if cfg.pipeline.listen_address().map_err(|e| anyhow!(e))?.is_none() {
        bail!("the hub bridge needs `pipeline.listen` (the endpoint joining hosts connect to)");
    }
    let name = run_name(cfg);
    let session = open_session(Some(&cfg.pipeline.listen), None, &LinkSecurity::of_hub(&cfg.pipeline))?;
    let mut streams = Stream::ALL
        .iter()
        .map(|&s| WeightsOut::open(&session, t, &name, s, cfg, spec))
        .collect::<Result<Vec<_>>>()?;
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
    let mut finished_at: Option<Instant> = None;
    let mut last_report = Instant::now();
    loop {
        metrics.beat();
        if t.terminating() || finished_at.is_some_and(|f| f.elapsed() > Duration::from_secs(2)) {
            break;
        }
        for stream in &mut streams {
            if let Some(h) = stream.forward(&mut carried)? {
                if stream.stream == Stream::Policy {
                    newest_version = h.version;
                    if h.flags & WeightsHeader::FINISHED != 0 {
                        finished_at = Some(Instant::now());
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
        if last_report.elapsed() > Duration::from_secs(5) {
            report(metrics, &carried)?;
            last_report = Instant::now();
        }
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

fn report(metrics: &mut MetricsWriter, c: &Carried) -> Result<()> {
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

#[allow(clippy::too_many_arguments)]
fn spoke(
    session: &zenoh::Session,
    name: &str,
    host: &str,
    cfg: &TrainConfig,
    spec: &EnvSpec,
    t: &Transport,
    metrics: &mut MetricsWriter,
    layout: &RolloutLayout,
) -> Result<()> {
    let rollouts_out = session
        .declare_publisher(format!("arcrl/{name}/rollouts"))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr)?;
    let mut streams = Stream::ALL
        .iter()
        .map(|&s| WeightsIn::open(session, t, name, s, cfg, spec))
        .collect::<Result<Vec<_>>>()?;
    let policy_ready = t.notifier("arcrl/policy/ready")?;
    let local = Local {
        prefix: cfg.pipeline.prefix.clone(),
        limits: Limits { actors: cfg.pipeline.actors },
        max_request_states: cfg.repr.max_request_states,
        policy_ready,
    };
    // This host's records and heartbeats, for the run's metrics.jsonl and monitor.
    let metrics_in = t.metrics_subscriber()?;
    let metrics_out = session
        .declare_publisher(format!("arcrl/{name}/metrics/{host}"))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr)?;
    let rollouts = t.rollout_subscriber()?;
    let waiter = ipc::Waiter::new(t.listener("arcrl/rollouts/ready")?)?;
    let mut carried = Carried::default();
    // A late joiner starts from the newest versions instead of waiting for the next ones.
    let mut finished = false;
    for stream in &mut streams {
        finished |= stream.fetch_latest(session, name, &local, &mut carried)?;
    }
    let mut finished_at = finished.then(Instant::now);
    let mut last_report = Instant::now();
    loop {
        metrics.beat();
        if t.terminating() || finished_at.is_some_and(|f| f.elapsed() > Duration::from_secs(2)) {
            break;
        }
        for stream in &mut streams {
            if stream.receive(&local, &mut carried)? && finished_at.is_none() {
                finished_at = Some(Instant::now());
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
        if last_report.elapsed() > Duration::from_secs(5) {
            report(metrics, &carried)?;
            last_report = Instant::now();
        }
    }
    report(metrics, &carried).context("bridge report")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rollouts_and_weights_survive_the_wire_and_bad_messages_are_refused() {
        let layout = RolloutLayout { n_traj: 2, n_steps: 3, state_dim: 2, goal_dim: 2, act_dim: 2 };
        let payload: Vec<f32> = (0..layout.len()).map(|i| i as f32 * 0.5 - 3.0).collect();
        let mut h = RolloutHeader::new(7, 42, 9, &layout);
        h.incarnation = 3;
        h.checksum = arcrl_shared::rollout::checksum(&payload);
        let bytes = encode_rollout(&h, &payload);
        assert_eq!(bytes.len(), ROLLOUT_HEADER_BYTES + 4 * payload.len());
        assert_eq!(decode_rollout(&bytes).unwrap(), (h, payload.clone()));
        assert!(decode_rollout(&bytes[..10]).unwrap_err().contains("shorter than its header"));
        assert!(decode_rollout(&bytes[..bytes.len() - 1]).unwrap_err().contains("whole f32"));

        let w = WeightsHeader { schema: 1, flags: WeightsHeader::FINISHED, version: 5, n_params: 4 };
        let bytes = encode_weights(&w, &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(decode_weights(&bytes, 4).unwrap(), (w, vec![1.0, 2.0, 3.0, 4.0]));
        assert!(decode_weights(&bytes, 5).unwrap_err().contains("has 5"));
    }
}
