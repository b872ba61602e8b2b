//! The client every downstream consumer of φ uses. Two ways to get embeddings:
//! - [`PhiClient::query`]: ask the representation server over the `arcrl/phi` request-response
//!   service (a batch of states in, embeddings and the φ version out);
//! - [`PhiClient::follow`] + [`PhiClient::embed_local`]: take the newest φ parameters from the
//!   history-1 `arcrl/phi/weights` service and evaluate φ in this process, for whole batches.
//!
//! If the server goes away, a follower keeps the last φ it had and takes the next version when
//! the server is back; a query fails with [`PhiError::Timeout`].
//!
//! φ's, ψ's and state samples' files are [`crate::phi_files`]'s, re-exported here.

pub use crate::phi_files::*;

use crate::ipc::Mapping;
use crate::ipc::{
    self, PhiClientPort, PhiRequest, PhiResponse, PhiStatus, Transport, TransportError, SCHEMA_VERSION,
};
use crate::nn::{InferScratch, Mlp};
use crate::repr::{phi_network, psi_network, ReprConfig};
use iceoryx2::port::notifier::Notifier;
use std::time::{Duration, Instant};

/// Why a φ request failed.
#[derive(Debug, thiserror::Error)]
pub enum PhiError {
    /// The server answered with an error status.
    #[error("φ server refused the request ({status:?}): {message}")]
    Refused {
        /// What kind of problem.
        status: PhiStatus,
        /// The server's explanation.
        message: String,
    },
    /// No answer in time (no server, or it is busy or gone).
    #[error("no answer from the φ server within {0:?}")]
    Timeout(Duration),
    /// The input was rejected before sending.
    #[error("{0}")]
    BadInput(String),
    /// Transport failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// iceoryx2 failure while sending or receiving.
    #[error("φ request: {0}")]
    Port(String),
}

/// Embeddings of a batch of states.
#[derive(Debug, Clone, PartialEq)]
pub struct Embeddings {
    /// φ version that made them.
    pub version: u64,
    /// Width of each row.
    pub latent_dim: usize,
    /// `n × latent_dim`.
    pub data: Vec<f32>,
}

/// How long a client spins for an answer before it wakes a possibly sleeping server.
const SPIN_BEFORE_WAKE: Duration = Duration::from_micros(20);
/// Requests expected to take longer than this are slept through rather than polled: a polling
/// client would take a core from the server, which embeds a large request on every core.
const SLEEP_THROUGH: Duration = Duration::from_micros(200);
/// The share of a request's expected time a client sleeps before it polls again; the rest (and
/// the sleep's own overshoot of ~50 µs) keeps a faster-than-expected answer from waiting.
const SLEEP_SHARE: f64 = 0.85;
/// Answers the expected round trip is the fastest of: one slow answer (a preempted server) does not
/// make the next requests sleep past theirs.
const RECENT_ANSWERS: usize = 8;

/// States and round-trip seconds of a client's last [`RECENT_ANSWERS`] answers.
#[derive(Debug, Default)]
struct AnswerTimes {
    recent: [(usize, f64); RECENT_ANSWERS],
    recorded: usize,
}

impl AnswerTimes {
    fn record(&mut self, states: usize, seconds: f64) {
        self.recent[self.recorded % RECENT_ANSWERS] = (states, seconds);
        self.recorded += 1;
    }

    /// The round trip of `n` states expected from the recent answers, low rather than high: a
    /// smaller request costs at least its share of a larger one's time, a larger one at least
    /// that time, and the fastest recent answer counts.
    fn expected(&self, n: usize) -> Duration {
        let seconds = self
            .recent
            .iter()
            .filter(|(m, _)| *m > 0)
            .map(|&(m, t)| t * n.min(m) as f64 / m as f64)
            .fold(f64::INFINITY, f64::min);
        if seconds.is_finite() {
            Duration::from_secs_f64(seconds)
        } else {
            Duration::ZERO
        }
    }
}

/// A consumer of φ: queries the server and/or follows the newest weights.
pub struct PhiClient {
    port: PhiClientPort,
    wake: Notifier<iceoryx2::prelude::ipc::Service>,
    weights: ipc::WeightsSubscriber,
    state_dim: usize,
    net: Mlp,
    latest: Option<(u64, Vec<f32>)>,
    scratch: InferScratch,
    /// How long the last answers took: how long the next is expected to take.
    answer_times: AnswerTimes,
}

impl PhiClient {
    /// A client on `transport`'s node for states of `state_dim`, φ shaped by `cfg`.
    pub fn new(transport: &Transport, state_dim: usize, cfg: &ReprConfig) -> Result<Self, TransportError> {
        Self::of(transport, Mapping::Phi, state_dim, phi_network(state_dim, cfg))
    }

    /// A client of the decoder ψ (latents of `cfg`'s φ → states of `state_dim`): the same calls,
    /// with latents where φ takes states ([`PhiClient::query`] maps latent rows to state rows).
    pub fn decoder(
        transport: &Transport,
        state_dim: usize,
        cfg: &ReprConfig,
    ) -> Result<Self, TransportError> {
        let net = psi_network(state_dim, cfg);
        Self::of(transport, Mapping::Psi, net.input_dim(), net)
    }

    fn of(
        transport: &Transport,
        mapping: Mapping,
        input_dim: usize,
        net: Mlp,
    ) -> Result<Self, TransportError> {
        Ok(Self {
            port: transport.phi_client(mapping, input_dim)?,
            wake: transport.notifier(mapping.request_event())?,
            weights: transport.weights_subscriber(mapping.weights())?,
            state_dim: input_dim,
            net,
            latest: None,
            scratch: InferScratch::default(),
            answer_times: AnswerTimes::default(),
        })
    }

    /// The row width this client sends: states for φ, latents for ψ.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// φ(s) of `states` (`n × state_dim`) from the server.
    pub fn query(&mut self, states: &[f32], timeout: Duration) -> Result<Embeddings, PhiError> {
        if !states.len().is_multiple_of(self.state_dim) {
            return Err(PhiError::BadInput(format!(
                "{} floats are not rows of the state dimension {}",
                states.len(),
                self.state_dim
            )));
        }
        self.query_raw(self.state_dim as u32, states, timeout)
    }

    /// [`PhiClient::query`] with the header's state dimension given as is (tests send wrong ones).
    pub fn query_raw(
        &mut self,
        state_dim: u32,
        states: &[f32],
        timeout: Duration,
    ) -> Result<Embeddings, PhiError> {
        let port = |e: &dyn std::fmt::Debug| PhiError::Port(format!("{e:?}"));
        let n_states = states.len() / state_dim.max(1) as usize;
        let mut req = self.port.loan_slice_uninit(states.len()).map_err(|e| port(&e))?;
        *req.user_header_mut() = PhiRequest { schema: SCHEMA_VERSION, state_dim, n_states: n_states as u64 };
        let pending = req.write_from_slice(states).send().map_err(|e| port(&e))?;
        let start = Instant::now();
        let expected = self.answer_times.expected(n_states);
        // When a request expected to be long is slept through, the client polls again.
        let wake_at = expected.mul_f64(SLEEP_SHARE);
        let (mut woke, mut slept) = (false, false);
        loop {
            if let Some(resp) = pending.receive().map_err(|e| port(&e))? {
                let h: PhiResponse = *resp.user_header();
                let status = PhiStatus::from_raw(h.status);
                if h.schema != SCHEMA_VERSION {
                    return Err(PhiError::Refused {
                        status: PhiStatus::Unavailable,
                        message: format!("server speaks schema {}, this client {SCHEMA_VERSION}", h.schema),
                    });
                }
                if status != PhiStatus::Ok {
                    return Err(PhiError::Refused { status, message: h.message() });
                }
                // An answer found on waking came at some time during the sleep: count the time the
                // client meant to wake at, so that the estimate falls until answers are polled
                // again, rather than settle at the sleep's own overshoot.
                let seconds = if slept { wake_at.as_secs_f64() } else { start.elapsed().as_secs_f64() };
                self.answer_times.record(n_states, seconds);
                return Ok(Embeddings {
                    version: h.version,
                    latent_dim: h.latent_dim as usize,
                    data: resp.payload().to_vec(),
                });
            }
            let waited = start.elapsed();
            if waited > timeout {
                return Err(PhiError::Timeout(timeout));
            }
            let sleep_through = expected > SLEEP_THROUGH && waited < wake_at;
            if !woke && (waited > SPIN_BEFORE_WAKE || sleep_through) {
                // The server blocks on this event when idle; an active server is spinning already.
                self.wake.notify().map_err(|e| port(&e))?;
                woke = true;
            }
            slept = sleep_through;
            if sleep_through {
                // Never past the caller's timeout, however slow the recent answers were.
                std::thread::sleep(wake_at.min(timeout) - waited);
            } else if waited < SPIN_BEFORE_WAKE {
                std::hint::spin_loop();
            } else if waited < expected.max(Duration::from_millis(1)) {
                // Poll without holding the core: a large request is embedded on every core,
                // and a spinning client would take one of them from the server.
                std::thread::yield_now();
            } else {
                std::thread::sleep(Duration::from_micros(50));
            }
        }
    }

    /// Takes the newest published φ, if a newer one arrived; returns its version.
    pub fn follow(&mut self) -> Result<Option<u64>, TransportError> {
        match ipc::receive_weights(&self.weights, self.net.num_params())? {
            Some((h, params)) => {
                self.latest = Some((h.version, params));
                Ok(Some(h.version))
            }
            None => Ok(None),
        }
    }

    /// The version of the φ [`PhiClient::embed_local`] uses, if any arrived yet.
    pub fn local_version(&self) -> Option<u64> {
        self.latest.as_ref().map(|(v, _)| *v)
    }

    /// φ of `states` evaluated in this process with the newest followed parameters; `None` before
    /// the first φ arrived.
    pub fn embed_local(&mut self, states: &[f32]) -> Option<Embeddings> {
        let (version, params) = self.latest.as_ref()?;
        let k = self.net.output_dim();
        let mut data = vec![0.0; states.len() / self.state_dim * k];
        self.net.infer(params, states, &mut data, &mut self.scratch);
        Some(Embeddings { version: *version, latent_dim: k, data })
    }

    /// The φ network and newest parameters (for consumers that batch on their own).
    pub fn network(&self) -> (&Mlp, Option<&[f32]>) {
        (&self.net, self.latest.as_ref().map(|(_, p)| p.as_slice()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expected_round_trip_is_the_fastest_recent_one_scaled_down_never_up() {
        let mut times = AnswerTimes::default();
        assert_eq!(times.expected(4096), Duration::ZERO, "nothing answered yet: poll");
        times.record(4096, 1e-3);
        assert_eq!(times.expected(1024), Duration::from_micros(250), "a quarter of the states");
        assert_eq!(times.expected(65536), Duration::from_millis(1), "at least the smaller one's time");
        // A slow answer (a preempted server) does not lengthen the next sleep.
        times.record(4096, 9e-3);
        assert_eq!(times.expected(4096), Duration::from_millis(1));
        // It counts once the fast one has left the window.
        for _ in 0..RECENT_ANSWERS - 1 {
            times.record(4096, 2e-3);
        }
        assert_eq!(times.expected(4096), Duration::from_millis(2));
    }

    #[test]
    fn a_query_after_slow_answers_still_times_out_on_time() {
        use crate::ipc::Limits;
        let prefix = format!("arcrlphitimeout{}_", std::process::id());
        let t = Transport::new(&prefix, "phi-timeout-client", Limits { actors: 1 }).unwrap();
        let mut client = PhiClient::new(&t, 3, &ReprConfig::default()).unwrap();
        // Recent answers of 5 s a state: the client would sleep 4 s on the next one.
        client.answer_times.record(1, 5.0);
        let start = Instant::now();
        let got = client.query(&[0.0; 3], Duration::from_millis(50));
        assert!(matches!(got, Err(PhiError::Timeout(_))), "no server: {got:?}");
        assert!(start.elapsed() < Duration::from_secs(1), "slept {:?} past a 50 ms timeout", start.elapsed());
        drop(client);
        drop(t);
        for f in ipc::leftover_files(&prefix) {
            let _ = std::fs::remove_file(f);
        }
    }
}
