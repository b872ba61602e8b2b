//! The server's state checkpoint (`checkpoints/repserver.safetensors`): everything a refit
//! continues from (the representation's networks, optimiser moments and data statistics), the φ
//! version and the refit random stream, so that a restarted server refits exactly as the one
//! that died would have. The dataset is checkpointed beside it (`repr/dataset.safetensors`).

use crate::methods::Representation;
use anyhow::Result;
use arcrl_shared::nn::checkpoint;
use arcrl_shared::rng::Rng;
use std::collections::HashMap;
use std::path::Path;

/// Writes the representation's whole state, its version and the refit random stream atomically.
pub fn save_state(path: &Path, repr: &dyn Representation, version: u64, rng: &Rng) -> Result<()> {
    let tensors = repr.state();
    let views: Vec<(&str, &[f32])> = tensors.iter().map(|(n, t)| (n.as_str(), t.as_slice())).collect();
    let meta = HashMap::from([
        ("kind".to_string(), "repserver".to_string()),
        ("method".to_string(), repr.method().name().to_string()),
        ("version".to_string(), version.to_string()),
        ("rng".to_string(), rng.to_hex()),
    ]);
    checkpoint::save(path, &views, meta)?;
    Ok(())
}

/// Restores what [`save_state`] wrote into `repr`; returns the φ version and random stream.
/// Refuses a checkpoint of another kind or another method.
pub fn load_state(path: &Path, repr: &mut dyn Representation) -> Result<(u64, Rng)> {
    let mut ck = checkpoint::load(path)?;
    let bad = |why: String| anyhow::anyhow!("checkpoint {}: {why}", path.display());
    let get = |k: &str| ck.metadata.get(k).cloned().ok_or_else(|| bad(format!("metadata `{k}` missing")));
    if get("kind")? != "repserver" {
        return Err(bad(format!("kind is `{}`, expected `repserver`", get("kind")?)));
    }
    if get("method")? != repr.method().name() {
        return Err(bad(format!(
            "holds method `{}`, the config asks for `{}`",
            get("method")?,
            repr.method().name()
        )));
    }
    let version = get("version")?.parse().map_err(|_| bad("version is not an integer".into()))?;
    let rng = Rng::from_hex(&get("rng")?).ok_or_else(|| bad("`rng` is not a random state".into()))?;
    repr.restore(&mut ck.tensors).map_err(bad)?;
    Ok((version, rng))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::methods::make;
    use arcrl_shared::repr::{Method, ReprConfig};

    #[test]
    fn state_round_trips_and_another_method_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("repserver.safetensors");
        let cfg = ReprConfig { method: Method::Predictive, ..ReprConfig::default() };
        let saved = make(2, 2, &cfg, &mut Rng::new(1));
        let mut rng = Rng::new(5);
        rng.normal();
        save_state(&path, saved.as_ref(), 7, &rng).unwrap();

        let mut back = make(2, 2, &cfg, &mut Rng::new(2));
        let (version, mut restored) = load_state(&path, back.as_mut()).unwrap();
        assert_eq!(version, 7);
        assert_eq!(back.state(), saved.state());
        assert_eq!(restored.normal(), rng.normal());

        let other = ReprConfig { method: Method::Vae, ..ReprConfig::default() };
        let err = load_state(&path, make(2, 2, &other, &mut Rng::new(3)).as_mut()).unwrap_err();
        assert!(err.to_string().contains("predictive"), "{err}");
    }
}
