//! The bridge's wire format: rollout batches and weights as little-endian bytes, their headers'
//! fields in declaration order, then the payload.

use arcrl_shared::ipc::{RolloutHeader, WeightsHeader};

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

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::rollout::RolloutLayout;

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
