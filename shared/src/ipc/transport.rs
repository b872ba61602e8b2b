//! The iceoryx2 node of a process and the run's services, each opened with the same types and
//! limits in every process (opening with other limits or types fails in iceoryx2).

use super::messages::*;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::BackpressureAction;
use iceoryx2::prelude::*;
use std::time::Duration;

/// Process-count limits every process of a run opens the services with.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Most actors that may be connected at once (restarts reuse slots after cleanup).
    pub actors: usize,
}

impl Limits {
    fn publishers(&self) -> usize {
        // Room for a restarted actor before the dead one's port is cleaned up.
        2 * self.actors + 2
    }
    /// Rollout samples a subscriber may hold at once: an iteration's worth plus the next one.
    pub fn borrowed(&self) -> usize {
        2 * self.actors + 2
    }
}

/// Rollout subscriber buffer: samples queued but not yet taken.
const ROLLOUT_BUFFER: usize = 4;
/// Learner, representation server, and one spare (monitoring, tests).
const ROLLOUT_SUBSCRIBERS: usize = 3;
/// A publisher blocked this long on a full subscriber drops that subscriber's copy: a dead or
/// stuck consumer must not stall the actors forever (bounded back-pressure).
pub const BACKPRESSURE_TIMEOUT: Duration = Duration::from_secs(10);

/// The iceoryx2 node of one process of a run, and the run's services.
pub struct Transport {
    /// The node; its `wait` is how loops notice a termination request.
    pub node: Node<ipc::Service>,
    limits: Limits,
}

/// Errors of the transport, with the service they concern.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 {what}: {detail}")]
pub struct TransportError {
    what: String,
    detail: String,
}

/// Wraps an error's detail with the service it concerns.
pub(crate) fn err(what: impl Into<String>) -> impl FnOnce(String) -> TransportError {
    let what = what.into();
    move |detail| TransportError { what, detail }
}

/// Monitors that can attach to one run at once.
const METRICS_SUBSCRIBERS: usize = 2;

/// Publisher of metric records and heartbeats.
pub type MetricsPublisher = Publisher<ipc::Service, [u8], MetricsHeader>;
/// Subscriber to metric records and heartbeats.
pub type MetricsSubscriber = Subscriber<ipc::Service, [u8], MetricsHeader>;

/// Rollout publisher type.
pub type RolloutPublisher = Publisher<ipc::Service, [f32], RolloutHeader>;
/// Rollout subscriber type.
pub type RolloutSubscriber = Subscriber<ipc::Service, [f32], RolloutHeader>;
/// Weights publisher type.
pub type WeightsPublisher = Publisher<ipc::Service, [f32], WeightsHeader>;
/// Weights subscriber type.
pub type WeightsSubscriber = Subscriber<ipc::Service, [f32], WeightsHeader>;
/// Notifier of an event service (e.g. `arcrl/rollouts/ready`).
pub type EventNotifier = Notifier<ipc::Service>;

/// A run prefix usable as an iceoryx2 file-name prefix: letters, digits, `_`, `-`, `.`.
pub fn check_prefix(prefix: &str) -> Result<(), String> {
    if prefix.is_empty() || prefix.len() > 64 {
        return Err(format!("iceoryx2 prefix `{prefix}` must have 1 to 64 characters"));
    }
    if !prefix.chars().all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c)) {
        return Err(format!("iceoryx2 prefix `{prefix}` may only contain letters, digits, `_`, `-`, `.`"));
    }
    Ok(())
}

impl Transport {
    /// A node named `name` in the run with iceoryx2 file prefix `prefix`.
    pub fn new(prefix: &str, name: &str, limits: Limits) -> Result<Self, TransportError> {
        check_prefix(prefix).map_err(err("prefix"))?;
        // Built in code: iceoryx2 would otherwise look for a config file relative to the working
        // directory, so a process started elsewhere would silently use other settings.
        let mut cfg = Config::default();
        cfg.global.prefix = tr!(FileName::new(prefix.as_bytes()), "prefix")?;
        let node_name = tr!(NodeName::new(name), "node name")?;
        let node = tr!(NodeBuilder::new().name(&node_name).config(&cfg).create::<ipc::Service>(), "node")?;
        Ok(Self { node, limits })
    }

    /// Whether a termination signal (SIGINT/SIGTERM) has arrived.
    pub fn terminating(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    fn service_name(name: &str) -> Result<ServiceName, TransportError> {
        tr!(ServiceName::new(name), "service name")
    }

    fn rollouts(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [f32], RolloutHeader>,
        TransportError,
    > {
        tr!(
            self.node
                .service_builder(&Self::service_name("arcrl/rollouts")?)
                .publish_subscribe::<[f32]>()
                .user_header::<RolloutHeader>()
                .enable_safe_overflow(false)
                .subscriber_max_buffer_size(ROLLOUT_BUFFER)
                .subscriber_max_borrowed_samples(self.limits.borrowed())
                .history_size(0)
                .max_publishers(self.limits.publishers())
                .max_subscribers(ROLLOUT_SUBSCRIBERS)
                .max_nodes(self.limits.publishers() + 8)
                .open_or_create(),
            "service arcrl/rollouts"
        )
    }

    fn metrics(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], MetricsHeader>,
        TransportError,
    > {
        tr!(
            self.node
                .service_builder(&Self::service_name("arcrl/metrics")?)
                .publish_subscribe::<[u8]>()
                .user_header::<MetricsHeader>()
                // Monitoring must never slow the run: a slow monitor loses the oldest messages.
                .enable_safe_overflow(true)
                .subscriber_max_buffer_size(64)
                .subscriber_max_borrowed_samples(2)
                .history_size(0)
                .max_publishers(self.limits.publishers() + 8)
                .max_subscribers(METRICS_SUBSCRIBERS)
                .max_nodes(self.limits.publishers() + 16)
                .open_or_create(),
            "service arcrl/metrics"
        )
    }

    /// This process's publisher of metric records and heartbeats.
    pub fn metrics_publisher(&self) -> Result<MetricsPublisher, TransportError> {
        tr!(
            self.metrics()?
                .publisher_builder()
                .initial_max_slice_len(METRICS_MAX_BYTES)
                .max_loaned_samples(1)
                .create(),
            "publisher arcrl/metrics"
        )
    }

    /// A monitor's subscriber to every process's records and heartbeats.
    pub fn metrics_subscriber(&self) -> Result<MetricsSubscriber, TransportError> {
        tr!(self.metrics()?.subscriber_builder().create(), "subscriber arcrl/metrics")
    }

    /// An actor's rollout publisher for batches of `len` floats. It waits while a subscriber's
    /// buffer is full, for at most [`BACKPRESSURE_TIMEOUT`], then drops that subscriber's copy.
    pub fn rollout_publisher(&self, len: usize) -> Result<RolloutPublisher, TransportError> {
        tr!(
            self.rollouts()?
                .publisher_builder()
                .initial_max_slice_len(len)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(1)
                .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                .set_backpressure_handler(|info: &iceoryx2::port::BackpressureInfo| {
                    if info.elapsed_time < BACKPRESSURE_TIMEOUT {
                        BackpressureAction::Retry
                    } else {
                        BackpressureAction::DiscardData
                    }
                })
                .create(),
            "rollout publisher"
        )
    }

    /// A rollout subscriber (learner, representation server).
    pub fn rollout_subscriber(&self) -> Result<RolloutSubscriber, TransportError> {
        tr!(self.rollouts()?.subscriber_builder().create(), "rollout subscriber")
    }

    fn event(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, TransportError> {
        tr!(
            self.node
                .service_builder(&Self::service_name(name)?)
                .event()
                .max_notifiers(self.limits.publishers() + 4)
                .max_listeners(2 * self.limits.actors + 4)
                .max_nodes(self.limits.publishers() + 8)
                .open_or_create(),
            format!("event service {name}")
        )
    }

    /// Notifier of the event service `name` (e.g. `arcrl/rollouts/ready`).
    pub fn notifier(&self, name: &str) -> Result<EventNotifier, TransportError> {
        tr!(self.event(name)?.notifier_builder().create(), format!("notifier {name}"))
    }

    /// Listener of the event service `name`.
    pub fn listener(&self, name: &str) -> Result<Listener<ipc::Service>, TransportError> {
        tr!(self.event(name)?.listener_builder().create(), format!("listener {name}"))
    }

    fn weights(
        &self,
        name: &str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [f32], WeightsHeader>,
        TransportError,
    > {
        tr!(
            self.node
                .service_builder(&Self::service_name(name)?)
                .publish_subscribe::<[f32]>()
                .user_header::<WeightsHeader>()
                .enable_safe_overflow(true)
                .history_size(1)
                .subscriber_max_buffer_size(1)
                .subscriber_max_borrowed_samples(2)
                .max_publishers(2)
                .max_subscribers(2 * self.limits.actors + 8)
                .max_nodes(self.limits.publishers() + 8)
                .open_or_create(),
            format!("service {name}")
        )
    }

    /// Publisher of the newest parameters on `name` (e.g. `arcrl/policy`).
    pub fn weights_publisher(&self, name: &str, n_params: usize) -> Result<WeightsPublisher, TransportError> {
        tr!(
            self.weights(name)?
                .publisher_builder()
                .initial_max_slice_len(n_params)
                .max_loaned_samples(1)
                .create(),
            format!("publisher {name}")
        )
    }

    /// Subscriber of the newest parameters on `name`.
    pub fn weights_subscriber(&self, name: &str) -> Result<WeightsSubscriber, TransportError> {
        tr!(self.weights(name)?.subscriber_builder().create(), format!("subscriber {name}"))
    }
}

/// φ(s) client type.
pub type PhiClientPort = iceoryx2::port::client::Client<ipc::Service, [f32], PhiRequest, [f32], PhiResponse>;
/// φ(s) server type.
pub type PhiServerPort = iceoryx2::port::server::Server<ipc::Service, [f32], PhiRequest, [f32], PhiResponse>;

type PhiPortFactory = iceoryx2::service::port_factory::request_response::PortFactory<
    ipc::Service,
    [f32],
    PhiRequest,
    [f32],
    PhiResponse,
>;

/// Most φ clients connected at once.
const PHI_CLIENTS: usize = 32;

/// Which of the representation server's maps a request-response service answers with: the same
/// wire protocol ([`PhiRequest`] rows in, [`PhiResponse`] rows out) on services of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mapping {
    /// φ: states → latents (`arcrl/phi`).
    Phi,
    /// ψ: latents → states, the decoder a high-level policy commands a GCP through (`arcrl/psi`).
    Psi,
}

impl Mapping {
    /// The request-response service.
    pub fn service(self) -> &'static str {
        match self {
            Mapping::Phi => "arcrl/phi",
            Mapping::Psi => "arcrl/psi",
        }
    }

    /// The event a client wakes an idle server with.
    pub fn request_event(self) -> &'static str {
        match self {
            Mapping::Phi => "arcrl/phi/request",
            Mapping::Psi => "arcrl/psi/request",
        }
    }

    /// The history-1 stream of the newest parameters.
    pub fn weights(self) -> &'static str {
        match self {
            Mapping::Phi => "arcrl/phi/weights",
            Mapping::Psi => "arcrl/psi/weights",
        }
    }

    /// Its symbol in messages.
    pub fn symbol(self) -> &'static str {
        match self {
            Mapping::Phi => "φ",
            Mapping::Psi => "ψ",
        }
    }

    /// What its input rows are, in messages.
    pub fn input(self) -> &'static str {
        match self {
            Mapping::Phi => "state",
            Mapping::Psi => "latent",
        }
    }
}

impl Transport {
    fn phi(&self, mapping: Mapping) -> Result<PhiPortFactory, TransportError> {
        tr!(
            self.node
                .service_builder(&Self::service_name(mapping.service())?)
                .request_response::<[f32], [f32]>()
                .request_user_header::<PhiRequest>()
                .response_user_header::<PhiResponse>()
                .max_servers(1)
                .max_clients(PHI_CLIENTS)
                .max_active_requests_per_client(2)
                .max_response_buffer_size(2)
                .max_nodes(PHI_CLIENTS + self.limits.publishers() + 8)
                .open_or_create(),
            format!("service {}", mapping.service())
        )
    }

    /// The server port of `mapping` (one per run: the representation server), for rows of
    /// `input_dim` mapped to `output_dim`. Its response segment is sized for 1024 rows; PowerOfTwo
    /// lets a larger batch grow it.
    pub fn phi_server(
        &self,
        mapping: Mapping,
        input_dim: usize,
        output_dim: usize,
    ) -> Result<PhiServerPort, TransportError> {
        tr!(
            self.phi(mapping)?
                .server_builder()
                .initial_max_slice_len(1024 * output_dim.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create(),
            format!("{} server ({} {input_dim})", mapping.symbol(), mapping.input())
        )
    }

    /// A client port of `mapping` for rows of `input_dim`.
    pub fn phi_client(&self, mapping: Mapping, input_dim: usize) -> Result<PhiClientPort, TransportError> {
        tr!(
            self.phi(mapping)?
                .client_builder()
                .initial_max_slice_len(1024 * input_dim.max(1))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create(),
            format!("{} client", mapping.symbol())
        )
    }
}

/// Sends one metrics message (never blocks: the service overwrites what a monitor did not take).
/// A payload over [`METRICS_MAX_BYTES`] is not sent (the record is in `metrics.jsonl` anyway).
pub fn send_metrics(publisher: &MetricsPublisher, kind: u32, payload: &[u8]) -> Result<(), TransportError> {
    if payload.len() > METRICS_MAX_BYTES {
        return Ok(());
    }
    let sample = tr!(publisher.loan_slice_uninit(payload.len()), "metrics loan")?;
    let mut sample = sample.write_from_slice(payload);
    let time =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    *sample.user_header_mut() =
        MetricsHeader { schema: SCHEMA_VERSION, kind, pid: std::process::id(), reserved: 0, time };
    tr!(sample.send(), "metrics send")?;
    Ok(())
}

/// Publishes `params` as version `version` and makes late joiners see it at once.
pub fn publish_weights(
    publisher: &WeightsPublisher,
    params: &[f32],
    version: u64,
    flags: u32,
) -> Result<(), TransportError> {
    let mut s = tr!(publisher.loan_slice_uninit(params.len()), "weights loan")?;
    *s.user_header_mut() =
        WeightsHeader { schema: SCHEMA_VERSION, flags, version, n_params: params.len() as u64 };
    tr!(s.write_from_slice(params).send(), "weights send")?;
    tr!(publisher.update_connections(), "weights update_connections")?;
    Ok(())
}

/// The newest weights received since the last call, if any: `(header, params)`.
pub fn receive_weights(
    subscriber: &WeightsSubscriber,
    expected_len: usize,
) -> Result<Option<(WeightsHeader, Vec<f32>)>, TransportError> {
    let mut newest = None;
    while let Some(s) = tr!(subscriber.receive(), "weights receive")? {
        let h = *s.user_header();
        if h.schema != SCHEMA_VERSION || s.payload().len() != expected_len {
            return Err(TransportError {
                what: "weights".into(),
                detail: format!(
                    "schema {} with {} parameters; expected schema {SCHEMA_VERSION} with {expected_len}",
                    h.schema,
                    s.payload().len()
                ),
            });
        }
        newest = Some((h, s.payload().to_vec()));
    }
    Ok(newest)
}

/// The `/dev/shm` file whose mapping in this process contains `ptr`, if any: evidence that a
/// slice is read in place in shared memory rather than from a private copy.
pub fn shm_mapping_of(ptr: *const f32) -> Option<String> {
    let addr = ptr as usize;
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines().find_map(|line| {
        let mut cols = line.split_whitespace();
        let (lo, hi) = cols.next()?.split_once('-')?;
        let (lo, hi) = (usize::from_str_radix(lo, 16).ok()?, usize::from_str_radix(hi, 16).ok()?);
        let path = cols.nth(4)?;
        (lo <= addr && addr < hi && path.starts_with("/dev/shm/")).then(|| path.to_string())
    })
}
