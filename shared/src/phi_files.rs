//! φ, ψ and state samples on disk: the checkpoints a representation server writes and downstream
//! runs and tools read. They need nothing of the services, so a reader that only loads a file
//! (the commanded high level) does not depend on the φ client ([`crate::phi`] re-exports them).

use crate::nn::checkpoint::{load_mlp, save_mlp, CheckpointError};
use crate::nn::Mlp;
use std::path::Path;

/// Checkpoint kind tag of φ files.
pub const PHI_KIND: &str = "phi";

/// Saves φ atomically (see [`crate::nn::checkpoint::save`]).
pub fn save_phi(path: &Path, mlp: &Mlp, params: &[f32], version: u64) -> Result<(), CheckpointError> {
    save_mlp(path, PHI_KIND, mlp, params, version)
}

/// Loads φ saved by [`save_phi`]: network, parameters, version; damaged files are refused.
pub fn load_phi(path: &Path) -> Result<(Mlp, Vec<f32>, u64), CheckpointError> {
    load_mlp(path, PHI_KIND, |_| 0)
}

/// Checkpoint kind tag of ψ files, the decoders latent → state fitted beside each φ.
pub const PSI_KIND: &str = "psi";

/// Saves a decoder ψ atomically; its version is that of the φ it decodes.
pub fn save_psi(path: &Path, mlp: &Mlp, params: &[f32], version: u64) -> Result<(), CheckpointError> {
    save_mlp(path, PSI_KIND, mlp, params, version)
}

/// Loads ψ saved by [`save_psi`]: network, parameters, the version of its φ.
pub fn load_psi(path: &Path) -> Result<(Mlp, Vec<f32>, u64), CheckpointError> {
    load_mlp(path, PSI_KIND, |_| 0)
}

/// Saves a sample of a dataset's states (`n × state_dim`) for downstream runs without the dataset.
pub fn save_states(path: &Path, states: &[f32], state_dim: usize) -> Result<(), CheckpointError> {
    let meta = std::collections::HashMap::from([
        ("kind".to_string(), "states".to_string()),
        ("state_dim".to_string(), state_dim.to_string()),
    ]);
    crate::nn::checkpoint::save(path, &[("states", states)], meta)
}

/// Loads states saved by [`save_states`], checking their dimension: `n × state_dim`.
pub fn load_states(path: &Path, state_dim: usize) -> Result<Vec<f32>, CheckpointError> {
    let mismatch = |reason: String| CheckpointError::Mismatch { path: path.into(), reason };
    let ck = crate::nn::checkpoint::load(path)?;
    if ck.metadata.get("kind").map(String::as_str) != Some("states") {
        return Err(mismatch("not a states file (kind ≠ states)".into()));
    }
    let dim: usize = ck.metadata.get("state_dim").and_then(|d| d.parse().ok()).unwrap_or(0);
    if dim != state_dim {
        return Err(mismatch(format!("states of dimension {dim}, expected {state_dim}")));
    }
    let states = ck.tensors.get("states").cloned().unwrap_or_default();
    if states.is_empty() || states.len() % state_dim != 0 || states.iter().any(|x| !x.is_finite()) {
        return Err(mismatch("the states tensor is empty, ragged or not finite".into()));
    }
    Ok(states)
}
