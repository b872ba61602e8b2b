//! The `arcrl/phi` request-response service: answers φ(s) requests from the newest φ on its own
//! thread pool and iceoryx2 node, so a refit or a slow main loop never delays an answer. The decoder ψ
//! is served the same way on `arcrl/psi` ([`Mapping::Psi`]), latents in and states out. A bad request
//! gets an error response naming the problem and the service goes on. The thread spins for
//! [`ACTIVE_SPIN`] after the last request (microsecond round trips under load), then blocks on
//! the `arcrl/phi/request` event (no core burnt while idle).

use anyhow::Result;
use arcrl_shared::ipc::{
    self, Limits, Mapping, PhiRequest, PhiResponse, PhiStatus, Transport, Wake, SCHEMA_VERSION,
};
use arcrl_shared::nn::{InferScratch, Mlp};
use rayon::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How long the service spins after its last request before it blocks on the request event:
/// a client that sends its next request within this time gets its answer without a wake-up.
pub const ACTIVE_SPIN: Duration = Duration::from_millis(5);
/// Requests at least this large are split evenly over the rayon pool's threads rather than
/// embedded on the serving thread alone; below it the fork-join costs more than the other cores give.
const PARALLEL_STATES: usize = 2048;

/// The φ the service answers with.
pub struct PhiModel {
    /// Version (refits so far), sent with every answer so a client knows which φ it got.
    pub version: u64,
    /// Network.
    pub net: Mlp,
    /// Parameters.
    pub params: Vec<f32>,
}

/// What the serving thread and its owner share.
struct Shared {
    current: Mutex<Arc<PhiModel>>,
    stop: AtomicBool,
    served: AtomicU64,
    refused: AtomicU64,
}

/// The `arcrl/phi` service running on its own thread (and node) of this process.
pub struct PhiService {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PhiService {
    /// Starts serving `model` as `mapping` for rows of `state_dim` (latents for ψ), at most
    /// `max_states` rows per request.
    pub fn start(
        prefix: &str,
        limits: Limits,
        mapping: Mapping,
        state_dim: usize,
        max_states: usize,
        model: PhiModel,
    ) -> Result<Self> {
        let shared = Arc::new(Shared {
            current: Mutex::new(Arc::new(model)),
            stop: AtomicBool::new(false),
            served: AtomicU64::new(0),
            refused: AtomicU64::new(0),
        });
        let (s, prefix) = (shared.clone(), prefix.to_string());
        let name = mapping.service().trim_start_matches("arcrl/").to_string();
        // The serving loop runs on a worker of its own pool, so a split request runs one share on
        // the serving thread and hands the rest to the other workers: no thread sleeps on the
        // request while others compute it, and no other work of the process queues before it.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(rayon::current_num_threads())
            .thread_name({
                let name = name.clone();
                move |i| format!("{name}-server-{i}")
            })
            .build()?;
        let thread = std::thread::Builder::new().name(format!("{name}-server")).spawn(move || {
            pool.install(|| serve_loop(&prefix, limits, mapping, state_dim, max_states, &s))
        })?;
        Ok(Self { shared, thread: Some(thread) })
    }

    /// Answers from `model` from the next request on.
    pub fn publish(&self, model: PhiModel) {
        *self.shared.current.lock().expect("φ lock") = Arc::new(model);
    }

    /// Requests answered with embeddings.
    pub fn served(&self) -> u64 {
        self.shared.served.load(Ordering::Relaxed)
    }

    /// Requests answered with an error.
    pub fn refused(&self) -> u64 {
        self.shared.refused.load(Ordering::Relaxed)
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PhiService {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The serving thread: its own node, the `arcrl/phi` server port, the wake-up listener.
fn serve_loop(
    prefix: &str,
    limits: Limits,
    mapping: Mapping,
    state_dim: usize,
    max_states: usize,
    shared: &Shared,
) {
    let run = || -> Result<()> {
        let node = format!("repserver-serve-{}", mapping.service().trim_start_matches("arcrl/"));
        let t = Transport::new(prefix, &node, limits)?;
        let k = shared.current.lock().expect("φ lock").net.output_dim();
        let server = t.phi_server(mapping, state_dim, k)?;
        let wake = ipc::Waiter::new(t.listener(mapping.request_event())?)?;
        // One scratch per rayon thread, kept across requests: a fresh one per request would pay
        // its buffers' allocation and page faults every time.
        let mut scratch = vec![InferScratch::default(); rayon::current_num_threads().max(1)];
        let mut last = Instant::now() - ACTIVE_SPIN;
        while !shared.stop.load(Ordering::Relaxed) {
            if answer_waiting(&server, mapping, state_dim, max_states, shared, &mut scratch) {
                last = Instant::now();
            }
            if last.elapsed() < ACTIVE_SPIN {
                std::hint::spin_loop();
                continue;
            }
            if wake.wait(Duration::from_millis(100))? == Wake::Terminate {
                break;
            }
        }
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("repserver: the {} server stopped: {e:#}", mapping.symbol());
    }
}

/// Answers every request waiting at `server`, counting each as served or refused; whether there
/// was any.
fn answer_waiting(
    server: &ipc::PhiServerPort,
    mapping: Mapping,
    state_dim: usize,
    max_states: usize,
    shared: &Shared,
    scratch: &mut [InferScratch],
) -> bool {
    let mut any = false;
    loop {
        let active = match server.receive() {
            Ok(Some(a)) => a,
            Ok(None) => break,
            Err(e) => {
                eprintln!("repserver: φ receive failed: {e:?}");
                break;
            }
        };
        any = true;
        let model = shared.current.lock().expect("φ lock").clone();
        match answer(&active, &model, mapping, state_dim, max_states, scratch) {
            Ok(true) => shared.served.fetch_add(1, Ordering::Relaxed),
            Ok(false) => shared.refused.fetch_add(1, Ordering::Relaxed),
            Err(e) => {
                eprintln!("repserver: φ response failed: {e}");
                shared.refused.fetch_add(1, Ordering::Relaxed)
            }
        };
    }
    any
}

type ActiveRequest = iceoryx2::active_request::ActiveRequest<
    iceoryx2::prelude::ipc::Service,
    [f32],
    PhiRequest,
    [f32],
    PhiResponse,
>;

/// What is wrong with a request, if anything.
fn check(
    h: &PhiRequest,
    x: &[f32],
    mapping: Mapping,
    state_dim: usize,
    max_states: usize,
) -> Option<(PhiStatus, String)> {
    let (what, map) = (mapping.input(), mapping.symbol());
    if h.schema != SCHEMA_VERSION {
        return Some((
            PhiStatus::Unavailable,
            format!("request schema {} (server speaks {SCHEMA_VERSION})", h.schema),
        ));
    }
    if h.state_dim as usize != state_dim {
        return Some((
            PhiStatus::WrongDimension,
            format!("{what} dimension {} but {map} takes {state_dim}", h.state_dim),
        ));
    }
    if x.len() as u64 != h.n_states.saturating_mul(state_dim as u64) {
        return Some((
            PhiStatus::WrongDimension,
            format!("{} floats for {} {what}s of dimension {state_dim}", x.len(), h.n_states),
        ));
    }
    if h.n_states as usize > max_states {
        return Some((
            PhiStatus::TooLarge,
            format!("{} {what}s; at most {max_states} per request", h.n_states),
        ));
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Some((
            PhiStatus::NotFinite,
            format!("{what} {} component {} is {}", i / state_dim, i % state_dim, x[i]),
        ));
    }
    None
}

/// Sends the response to one request; `Ok(false)` when it was an error response.
fn answer(
    active: &ActiveRequest,
    model: &PhiModel,
    mapping: Mapping,
    state_dim: usize,
    max_states: usize,
    scratch: &mut [InferScratch],
) -> Result<bool> {
    let h = *active.user_header();
    let x = active.payload();
    let k = model.net.output_dim();
    if let Some((status, message)) = check(&h, x, mapping, state_dim, max_states) {
        let mut r = active.loan_slice_uninit(0).map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
        *r.user_header_mut() = PhiResponse::error(status, state_dim, &message);
        r.write_from_slice(&[]).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
        return Ok(false);
    }
    let n = h.n_states as usize;
    let mut r = active.loan_slice(n * k).map_err(|e| anyhow::anyhow!("loan of {n} embeddings: {e:?}"))?;
    *r.user_header_mut() = PhiResponse {
        latent_dim: k as u32,
        state_dim: state_dim as u32,
        version: model.version,
        n_states: n as u64,
        ..PhiResponse::default()
    };
    let out = r.payload_mut();
    let threads = scratch.len();
    if n >= PARALLEL_STATES && threads > 1 {
        let rows = n.div_ceil(threads);
        x.par_chunks(rows * state_dim)
            .zip(out.par_chunks_mut(rows * k))
            .zip(scratch.par_iter_mut())
            .for_each(|((xc, oc), s)| model.net.infer(&model.params, xc, oc, s));
    } else {
        model.net.infer(&model.params, x, out, &mut scratch[0]);
    }
    r.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(n_states: u64, state_dim: u32) -> PhiRequest {
        PhiRequest { schema: SCHEMA_VERSION, state_dim, n_states }
    }

    #[test]
    fn check_accepts_a_good_request_and_names_what_is_wrong_with_a_bad_one() {
        assert!(check(&request(2, 3), &[0.0; 6], Mapping::Phi, 3, 4).is_none());
        let wrong = |h: PhiRequest, x: &[f32]| check(&h, x, Mapping::Phi, 3, 4).expect("refused");
        assert_eq!(wrong(request(2, 2), &[0.0; 4]).0, PhiStatus::WrongDimension);
        assert_eq!(wrong(request(2, 3), &[0.0; 5]).0, PhiStatus::WrongDimension);
        assert_eq!(wrong(request(5, 3), &[0.0; 15]).0, PhiStatus::TooLarge);
        let (status, why) = wrong(request(2, 3), &[0.0, 0.0, 0.0, 0.0, f32::NAN, 0.0]);
        assert_eq!(status, PhiStatus::NotFinite);
        assert!(why.contains("state 1 component 1"), "{why}");
        let old = PhiRequest { schema: SCHEMA_VERSION + 1, ..request(1, 3) };
        assert_eq!(wrong(old, &[0.0; 3]).0, PhiStatus::Unavailable);
        let (_, why) = check(&request(1, 3), &[0.0; 3], Mapping::Psi, 2, 4).expect("refused");
        assert!(why.contains("latent dimension 3 but ψ takes 2"), "{why}");
    }

    #[test]
    fn requests_split_over_the_cores_answer_what_phi_computes_in_process() {
        use arcrl_shared::phi::PhiClient;
        use arcrl_shared::repr::{phi_network, ReprConfig};
        use arcrl_shared::rng::Rng;
        let (sd, n) = (15, PARALLEL_STATES + 37);
        let cfg = ReprConfig { max_request_states: n, ..ReprConfig::default() };
        let net = phi_network(sd, &cfg);
        let params = net.init(&mut Rng::new(5), 1.0);
        let prefix = format!("arcrlsvctest{}_", std::process::id());
        let limits = Limits { actors: 1 };
        let model = PhiModel { version: 3, net: net.clone(), params: params.clone() };
        let service = PhiService::start(&prefix, limits, Mapping::Phi, sd, n, model).unwrap();
        let t = Transport::new(&prefix, "svc-test-client", limits).unwrap();
        let mut client = PhiClient::new(&t, sd, &cfg).unwrap();
        let mut rng = Rng::new(6);
        // Twice each: the second request reuses the serving threads' scratch.
        for rows in [n, n, 3, PARALLEL_STATES, PARALLEL_STATES] {
            let states: Vec<f32> = (0..rows * sd).map(|_| rng.range(-1.0, 1.0)).collect();
            let mut want = vec![0.0; rows * net.output_dim()];
            net.infer(&params, &states, &mut want, &mut InferScratch::default());
            let start = Instant::now();
            let got = loop {
                match client.query(&states, Duration::from_secs(5)) {
                    Ok(e) => break e,
                    Err(e) => assert!(start.elapsed() < Duration::from_secs(10), "no answer: {e}"),
                }
            };
            assert_eq!(got.version, 3);
            assert_eq!(got.data, want, "{rows} states");
        }
        drop(client);
        service.stop();
        drop(t);
        for f in ipc::leftover_files(&prefix) {
            let _ = std::fs::remove_file(f);
        }
    }
}
