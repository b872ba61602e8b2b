//! Message layouts and iceoryx2 services, defined once so every process opens each service with
//! the same types and limits (opening with other limits or types fails in iceoryx2).
//!
//! Services of a run, all under the run's own iceoryx2 prefix so runs and tests never meet:
//! - `arcrl/rollouts` (pub/sub `[f32]` + [`RolloutHeader`]): whole rollout batches, back-pressure
//!   instead of loss, read in place by the learner and the representation server;
//! - `arcrl/rollouts/ready` (event): an actor sent a batch;
//! - `arcrl/policy` (pub/sub, history 1, + [`WeightsHeader`]): the newest policy parameters;
//! - `arcrl/policy/ready` (event): a new policy version was published;
//! - `arcrl/phi` (request-response `[f32]` → `[f32]`, [`PhiRequest`] / [`PhiResponse`]): φ(s) queries;
//! - `arcrl/phi/request` (event): a client woke the φ server;
//! - `arcrl/phi/weights` (pub/sub, history 1, + [`WeightsHeader`]): the newest φ parameters;
//! - `arcrl/psi`, `arcrl/psi/request`, `arcrl/psi/weights`: the same three for the decoder ψ
//!   (latents → states), fitted beside each φ and versioned with it ([`Mapping`]);
//! - `arcrl/metrics` (pub/sub `[u8]` + [`MetricsHeader`], lossy): every process's metric records
//!   (the `metrics.jsonl` line) and heartbeats, for live monitors.

//!
//! [`messages`] holds the `#[repr(C)]` layouts, [`transport`] the node and every service builder
//! with its limits, [`wait`] the blocking waits (event service + WaitSet, never a busy loop).

/// `result.map_err` into a [`TransportError`] naming `what` (iceoryx2's errors are only `Debug`).
macro_rules! tr {
    ($e:expr, $what:expr) => {
        $e.map_err(|e| format!("{e:?}")).map_err($crate::ipc::transport::err($what))
    };
}

pub mod messages;
pub mod transport;
pub mod wait;

pub use messages::*;
pub use transport::*;
pub use wait::*;

use std::path::{Path, PathBuf};

/// Files of the run's iceoryx2 prefix still on disk (shared memory and iceoryx2's own state).
pub fn leftover_files(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut scan = |dir: &Path| {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if name.starts_with(prefix) {
                    out.push(e.path());
                }
            }
        }
    };
    scan(Path::new("/dev/shm"));
    for sub in ["", "services", "nodes", "tmp"] {
        scan(&Path::new("/tmp/iceoryx2").join(sub));
    }
    out
}
