//! The learner's whole state in one atomic checkpoint, so a killed learner resumes where it stopped.
//!
//! `checkpoints/learner.safetensors` holds the policy and value parameters, the value optimiser's
//! moments, and in its metadata the step counters, every random stream (value minibatches,
//! evaluation environments) and the metrics record of the iteration it was written after. The
//! pipeline writes it after every update and *before* publishing the new weights or its metrics
//! record, so no actor ever runs a version the checkpoint does not have and, after a crash, the
//! only work lost is the iteration in progress. The record stored in it fills the one gap a crash
//! between the checkpoint and the metrics line could leave.

use crate::update::{Evaluator, Learner};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::nn::checkpoint::{load, save, CheckpointError};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;
use std::path::Path;

/// Pipeline counters that continue across a resume.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    /// Batches dropped as too old so far.
    pub discarded: u64,
    /// Batches refused as malformed so far.
    pub rejected: u64,
    /// Training wall time before this process (s).
    pub elapsed_s: f64,
    /// The newest iteration's `metrics.jsonl` fields (JSON object), if any.
    pub last_record: Option<String>,
}

fn rngs_hex(rngs: &[Rng]) -> String {
    rngs.iter().map(Rng::to_hex).collect::<Vec<_>>().join(",")
}

fn parse_rngs(s: &str) -> Option<Vec<Rng>> {
    s.split(',').map(Rng::from_hex).collect()
}

/// Writes the learner's and evaluator's state atomically.
pub fn save_learner(
    path: &Path,
    learner: &Learner,
    evaluator: &Evaluator,
    counters: &Counters,
) -> Result<(), CheckpointError> {
    let v = &learner.value;
    let mut meta = HashMap::from([
        ("kind".to_string(), "learner".to_string()),
        ("env".to_string(), learner.cfg.env.clone()),
        ("version".to_string(), learner.version.to_string()),
        ("env_steps".to_string(), learner.env_steps.to_string()),
        ("value_adam_t".to_string(), v.adam.t.to_string()),
        ("value_shift".to_string(), v.shift.to_string()),
        ("value_scale".to_string(), v.scale.to_string()),
        ("rng".to_string(), learner.rng.to_hex()),
        ("eval_rng".to_string(), evaluator.rng.to_hex()),
        ("eval_env_rngs".to_string(), rngs_hex(&evaluator.envs.rngs())),
        ("discarded".to_string(), counters.discarded.to_string()),
        ("rejected".to_string(), counters.rejected.to_string()),
        ("elapsed_s".to_string(), counters.elapsed_s.to_string()),
    ]);
    if let Some(r) = &counters.last_record {
        meta.insert("last_record".into(), r.clone());
    }
    let mut tensors: Vec<(&str, &[f32])> = vec![
        ("policy", &learner.params),
        ("value", &v.params),
        ("value_adam_m", &v.adam.m),
        ("value_adam_v", &v.adam.v),
    ];
    // VIME's model, its optimiser and its whole replay pool: a resumed run's bonus continues
    // exactly (the pool is a few MB at its default 100 000 transitions).
    if let Some(x) = &learner.vime {
        tensors.extend([
            ("vime_bnn", x.bnn.params.as_slice()),
            ("vime_adam_m", &x.adam.m),
            ("vime_adam_v", &x.adam.v),
            ("vime_pool_states", &x.pool.states),
            ("vime_pool_actions", &x.pool.actions),
            ("vime_pool_next_states", &x.pool.next_states),
        ]);
        let medians: Vec<String> = x.medians.iter().map(|m| m.to_string()).collect();
        meta.extend([
            ("vime_adam_t".to_string(), x.adam.t.to_string()),
            ("vime_pool_top".to_string(), x.pool.top.to_string()),
            ("vime_medians".to_string(), medians.join(",")),
            ("vime_rng".to_string(), x.rng.to_hex()),
        ]);
    }
    save(path, &tensors, meta)
}

/// Rebuilds a learner and evaluator for `cfg` from [`save_learner`]'s file, refusing a file of
/// another environment or shape, a damaged file, or non-finite values.
pub fn load_learner(
    path: &Path,
    cfg: &TrainConfig,
) -> Result<(Learner, Evaluator, Counters), CheckpointError> {
    let bad = |reason: String| CheckpointError::Mismatch { path: path.into(), reason };
    let mut ck = load(path)?;
    let meta = &ck.metadata;
    let get = |k: &str| meta.get(k).cloned().ok_or_else(|| bad(format!("metadata `{k}` missing")));
    let num = |k: &str| -> Result<u64, CheckpointError> {
        get(k)?.parse().map_err(|_| bad(format!("metadata `{k}` is not an integer")))
    };
    if get("kind")? != "learner" {
        return Err(bad(format!("kind is `{}`, expected `learner`", get("kind")?)));
    }
    if get("env")? != cfg.env {
        return Err(bad(format!("written for environment `{}`, the config says `{}`", get("env")?, cfg.env)));
    }
    let mut learner = Learner::new(cfg.clone()).map_err(|e| bad(e.to_string()))?;
    let mut evaluator = Evaluator::new(cfg, cfg.eval_episodes).map_err(|e| bad(e.to_string()))?;
    let pool_lens = ["vime_pool_states", "vime_pool_actions", "vime_pool_next_states"]
        .map(|name| ck.tensors.get(name).map_or(0, Vec::len));
    let mut take = |name: &str, len: usize| -> Result<Vec<f32>, CheckpointError> {
        let t = ck.tensors.remove(name).ok_or_else(|| bad(format!("tensor `{name}` missing")))?;
        if t.len() != len {
            return Err(bad(format!("`{name}` has {} values, this config's network needs {len}", t.len())));
        }
        if let Some(i) = t.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("{name}[{i}] is not finite")));
        }
        Ok(t)
    };
    learner.params = take("policy", learner.params.len())?;
    let n_value = learner.value.params.len();
    learner.value.params = take("value", n_value)?;
    learner.value.adam.m = take("value_adam_m", n_value)?;
    learner.value.adam.v = take("value_adam_v", n_value)?;
    learner.value.adam.t = num("value_adam_t")?;
    // The output statistics of `value.normalise_targets` (absent in older checkpoints: 0 and 1).
    let stat = |k: &str, default: f32| match get(k) {
        Ok(text) => text
            .parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad(format!("metadata `{k}` is not a number"))),
        Err(_) => Ok(default),
    };
    learner.value.shift = stat("value_shift", 0.0)?;
    learner.value.scale = stat("value_scale", 1.0)?;
    if let Some(x) = &mut learner.vime {
        let n = x.bnn.params.len();
        x.bnn.set_params(take("vime_bnn", n)?).map_err(bad)?;
        x.adam.m = take("vime_adam_m", n)?;
        x.adam.v = take("vime_adam_v", n)?;
        x.adam.t = num("vime_adam_t")?;
        // The pool's length is whatever it held; `restore` checks the three agree.
        let [s, a, s2] = pool_lens;
        let (states, actions, next) =
            (take("vime_pool_states", s)?, take("vime_pool_actions", a)?, take("vime_pool_next_states", s2)?);
        x.pool.restore(states, actions, next, num("vime_pool_top")? as usize).map_err(bad)?;
        x.refresh_statistics();
        let medians = get("vime_medians")?;
        x.medians = medians
            .split(',')
            .filter(|m| !m.is_empty())
            .map(|m| m.parse::<f32>().ok().filter(|m| m.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| bad("metadata `vime_medians` is not a list of numbers".into()))?;
        x.rng = Rng::from_hex(&get("vime_rng")?)
            .ok_or_else(|| bad("metadata `vime_rng` is not a random state".into()))?;
    }
    learner.version = num("version")?;
    learner.env_steps = num("env_steps")?;
    let one =
        |k: &str| Rng::from_hex(&get(k)?).ok_or_else(|| bad(format!("metadata `{k}` is not a random state")));
    learner.rng = one("rng")?;
    evaluator.rng = one("eval_rng")?;
    let env_rngs = parse_rngs(&get("eval_env_rngs")?)
        .ok_or_else(|| bad("metadata `eval_env_rngs` is not a list of random states".into()))?;
    evaluator.envs.set_rngs(env_rngs).map_err(|e| bad(format!("eval_env_rngs: {e}")))?;
    let counters = Counters {
        discarded: num("discarded")?,
        rejected: num("rejected")?,
        elapsed_s: get("elapsed_s")?
            .parse()
            .map_err(|_| bad("metadata `elapsed_s` is not a number".into()))?,
        last_record: meta.get("last_record").cloned(),
    };
    Ok((learner, evaluator, counters))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trainer::Trainer;

    fn vime_config() -> TrainConfig {
        let sets: Vec<String> = [
            "vime.enabled=true",
            "vime.eta=0.1",
            "vime.updates_per_iteration=20",
            "vime.min_pool=100",
            "trajectories_per_iteration=10",
            "env_config.horizon=20",
            "eval_every=0",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        arcrl_shared::config::load("nav2d-wall", &sets).unwrap()
    }

    #[test]
    fn a_vime_learner_adds_its_bonus_and_resumes_exactly() {
        let mut a = Trainer::new(vime_config()).unwrap();
        let first = a.iterate().unwrap().update;
        // The model trains after the first batch; the bonus starts with the second.
        assert_eq!(first.vime.map(|v| v.bonus_mean), Some(0.0));
        let second = a.iterate().unwrap().update.vime.unwrap();
        assert!(second.bonus_mean > 0.0 && second.kl_mean > 0.0, "{second:?}");
        assert!(second.model_mse.is_some_and(f32::is_finite));

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("learner.safetensors");
        let cfg = vime_config();
        let evaluator = Evaluator::new(&cfg, cfg.eval_episodes).unwrap();
        save_learner(&path, &a.learner, &evaluator, &Counters::default()).unwrap();
        let (restored, _, _) = load_learner(&path, &vime_config()).unwrap();
        let (x, y) = (a.learner.vime.as_ref().unwrap(), restored.vime.as_ref().unwrap());
        assert_eq!((&x.bnn, &x.pool, &x.medians, x.adam.t), (&y.bnn, &y.pool, &y.medians, y.adam.t));
        assert_eq!(x.rng.to_hex(), y.rng.to_hex());
        assert_eq!(x.pool.len(), 400);
    }
}
