//! The `#[repr(C)]` headers of every message of a run, shared by all processes.

use crate::rollout::RolloutLayout;
use iceoryx2::prelude::*;

/// Version of the message layouts below; a process refuses messages of another schema.
pub const SCHEMA_VERSION: u32 = 1;

/// Header of a rollout message; the payload is a [`RolloutLayout`] batch.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct RolloutHeader {
    /// [`SCHEMA_VERSION`] of the sender.
    pub schema: u32,
    /// Which actor sent it.
    pub actor_id: u32,
    /// Per-actor sequence number, from 0.
    pub seq: u64,
    /// Version of the policy that acted.
    pub policy_version: u64,
    /// Trajectories in the batch.
    pub n_traj: u32,
    /// Steps per trajectory.
    pub n_steps: u32,
    /// State dimension.
    pub state_dim: u32,
    /// Goal dimension.
    pub goal_dim: u32,
    /// Action dimension.
    pub act_dim: u32,
    /// Restart count of the sending actor process (0 for its first life).
    pub incarnation: u32,
    /// FNV-1a of the payload bytes as written (see [`crate::rollout::checksum`]).
    pub checksum: u64,
}

impl RolloutHeader {
    /// The header of a batch of `layout` shape.
    pub fn new(actor_id: u32, seq: u64, policy_version: u64, layout: &RolloutLayout) -> Self {
        Self {
            schema: SCHEMA_VERSION,
            actor_id,
            seq,
            policy_version,
            n_traj: layout.n_traj as u32,
            n_steps: layout.n_steps as u32,
            state_dim: layout.state_dim as u32,
            goal_dim: layout.goal_dim as u32,
            act_dim: layout.act_dim as u32,
            incarnation: 0,
            checksum: 0,
        }
    }

    /// The layout the header describes, checked against the payload length and schema.
    pub fn layout(&self, payload_len: usize) -> Result<RolloutLayout, String> {
        if self.schema != SCHEMA_VERSION {
            return Err(format!("rollout schema {} (this build speaks {SCHEMA_VERSION})", self.schema));
        }
        let layout = RolloutLayout {
            n_traj: self.n_traj as usize,
            n_steps: self.n_steps as usize,
            state_dim: self.state_dim as usize,
            goal_dim: self.goal_dim as usize,
            act_dim: self.act_dim as usize,
        };
        if layout.len() != payload_len {
            return Err(format!(
                "rollout from actor {} seq {}: payload {payload_len} floats, header implies {}",
                self.actor_id,
                self.seq,
                layout.len()
            ));
        }
        Ok(layout)
    }

    /// Whether the payload is what its sender wrote and usable: its FNV-1a checksum matches the
    /// header's, and every value is finite (a NaN reward or state would poison every update after it).
    pub fn check_payload(&self, payload: &[f32]) -> Result<(), String> {
        let sum = crate::rollout::checksum(payload);
        if sum != self.checksum {
            return Err(format!(
                "rollout from actor {} seq {}: checksum {sum:016x} does not match the header's {:016x}",
                self.actor_id, self.seq, self.checksum
            ));
        }
        if let Some(i) = payload.iter().position(|x| !x.is_finite()) {
            return Err(format!(
                "rollout from actor {} seq {}: value {i} of the payload is {}",
                self.actor_id, self.seq, payload[i]
            ));
        }
        Ok(())
    }
}

/// Header of a weights message; the payload is the flat parameter vector.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct WeightsHeader {
    /// [`SCHEMA_VERSION`] of the sender.
    pub schema: u32,
    /// [`WeightsHeader::FINISHED`] when the run is over.
    pub flags: u32,
    /// Version of the parameters (the policy: completed TRPO iterations).
    pub version: u64,
    /// Length of the parameter vector.
    pub n_params: u64,
}

impl WeightsHeader {
    /// Flag: training is over, consumers may stop.
    pub const FINISHED: u32 = 1;
}

/// Header of an `arcrl/metrics` message. The payload is the record's JSON line
/// ([`MetricsHeader::RECORD`]) or the process name ([`MetricsHeader::HEARTBEAT`]).
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct MetricsHeader {
    /// [`SCHEMA_VERSION`] of the sender.
    pub schema: u32,
    /// [`MetricsHeader::RECORD`] or [`MetricsHeader::HEARTBEAT`].
    pub kind: u32,
    /// Operating-system process id of the sender.
    pub pid: u32,
    /// Reserved (keeps the layout free of padding).
    pub reserved: u32,
    /// Sender's wall clock (s since the Unix epoch).
    pub time: f64,
}

impl MetricsHeader {
    /// The payload is a metric record (JSON).
    pub const RECORD: u32 = 1;
    /// The payload is the sender's process name; it is alive.
    pub const HEARTBEAT: u32 = 2;
}

/// Largest metrics payload sent live; longer records are only in `metrics.jsonl`.
pub const METRICS_MAX_BYTES: usize = 8192;

/// Header of a φ(s) request; the payload is `n_states × state_dim` floats.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct PhiRequest {
    /// [`SCHEMA_VERSION`] of the sender.
    pub schema: u32,
    /// Width of each state row, as the client believes it.
    pub state_dim: u32,
    /// States in the payload.
    pub n_states: u64,
}

/// Outcome of a φ(s) request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PhiStatus {
    /// Embeddings follow.
    Ok = 0,
    /// The state dimension or the payload length is not what φ takes.
    WrongDimension = 1,
    /// A state holds NaN or ±Inf.
    NotFinite = 2,
    /// More states than `repr.max_request_states`.
    TooLarge = 3,
    /// Another schema, or no φ yet.
    Unavailable = 4,
}

impl PhiStatus {
    /// The status a header's raw value encodes (unknown values read as `Unavailable`).
    pub fn from_raw(v: u32) -> Self {
        match v {
            0 => Self::Ok,
            1 => Self::WrongDimension,
            2 => Self::NotFinite,
            3 => Self::TooLarge,
            _ => Self::Unavailable,
        }
    }
}

/// Bytes of the human-readable message in a [`PhiResponse`].
pub const PHI_MESSAGE_LEN: usize = 120;

/// Header of a φ(s) response; the payload is `n_states × latent_dim` floats when `status` is
/// [`PhiStatus::Ok`], empty otherwise, with `message` naming the problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct PhiResponse {
    /// [`SCHEMA_VERSION`] of the server.
    pub schema: u32,
    /// A [`PhiStatus`] as `u32`.
    pub status: u32,
    /// Width of each embedding row.
    pub latent_dim: u32,
    /// State width the server expects (lets a client report a mismatch precisely).
    pub state_dim: u32,
    /// Version of the φ that made the embeddings (0: the untrained initial φ).
    pub version: u64,
    /// Embeddings in the payload.
    pub n_states: u64,
    /// UTF-8 message, zero-padded (empty when `Ok`).
    pub message: [u8; PHI_MESSAGE_LEN],
}

impl Default for PhiResponse {
    fn default() -> Self {
        Self {
            schema: SCHEMA_VERSION,
            status: PhiStatus::Ok as u32,
            latent_dim: 0,
            state_dim: 0,
            version: 0,
            n_states: 0,
            message: [0; PHI_MESSAGE_LEN],
        }
    }
}

impl PhiResponse {
    /// An error response with `message` (cut at a character boundary to fit).
    pub fn error(status: PhiStatus, state_dim: usize, message: &str) -> Self {
        let mut r = Self { status: status as u32, state_dim: state_dim as u32, ..Self::default() };
        let mut end = message.len().min(PHI_MESSAGE_LEN);
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        r.message[..end].copy_from_slice(&message.as_bytes()[..end]);
        r
    }

    /// The message as text.
    pub fn message(&self) -> String {
        let end = self.message.iter().position(|&b| b == 0).unwrap_or(PHI_MESSAGE_LEN);
        String::from_utf8_lossy(&self.message[..end]).into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::{checksum, RolloutLayout};

    #[test]
    fn a_payload_is_accepted_only_as_written_and_finite() {
        let layout = RolloutLayout { n_traj: 2, n_steps: 3, state_dim: 2, goal_dim: 1, act_dim: 1 };
        let mut payload: Vec<f32> = (0..layout.len()).map(|i| i as f32 * 0.5).collect();
        let mut h = RolloutHeader::new(7, 3, 1, &layout);
        h.checksum = checksum(&payload);
        assert_eq!(h.layout(payload.len()), Ok(layout));
        assert_eq!(h.check_payload(&payload), Ok(()));
        payload[4] += 1.0; // changed after it was checksummed
        assert!(h.check_payload(&payload).unwrap_err().contains("checksum"));
        payload[4] = f32::NAN;
        h.checksum = checksum(&payload);
        assert!(h.check_payload(&payload).unwrap_err().contains("value 4 of the payload is NaN"));
        assert!(h.layout(payload.len() + 1).unwrap_err().contains("header implies"));
        h.schema += 1;
        assert!(h.layout(payload.len()).unwrap_err().contains("schema"));
    }
}
