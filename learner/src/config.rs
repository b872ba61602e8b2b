//! Run configuration: TOML presets (`deploy/configs/<preset>.toml`, embedded in the binary),
//! `--set key=value` overrides, and validation that names the offending key.

use crate::trpo::TrpoConfig;
use crate::value::ValueConfig;
use arcrl_shared::env::{make_env, EnvConfig};
use arcrl_shared::repr::ReprConfig;
use serde::{Deserialize, Serialize};

/// Everything a training run needs; every field documented where it is declared.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environment preset name (see `arcrl bench envs`).
    pub env: String,
    /// Environment overrides (region, epsilon, horizon, shaped_reward).
    #[serde(default)]
    pub env_config: EnvConfig,
    /// Seed of every random stream of the run.
    #[serde(default)]
    pub seed: u64,
    /// TRPO iterations.
    pub iterations: usize,
    /// Trajectories collected per iteration (each a full horizon).
    pub trajectories_per_iteration: usize,
    /// Hidden widths of the policy mean network (the paper: 150-100-50).
    #[serde(default = "default_hidden")]
    pub policy_hidden: Vec<usize>,
    /// Discount factor γ.
    #[serde(default = "default_gamma")]
    pub gamma: f32,
    /// GAE λ.
    #[serde(default = "default_lambda")]
    pub lambda: f32,
    /// Evaluate the deterministic (mean-action) policy every this many iterations (0 = never).
    #[serde(default = "default_eval_every")]
    pub eval_every: usize,
    /// Episodes per evaluation (fresh uniform starts and goals).
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// TRPO settings.
    #[serde(default)]
    pub trpo: TrpoConfig,
    /// Value-baseline settings.
    #[serde(default)]
    pub value: ValueConfig,
    /// Multi-process settings (`arcrl up`).
    #[serde(default)]
    pub pipeline: PipelineConfig,
    /// The representation server (ARC or a baseline), when `repr.enabled`.
    #[serde(default)]
    pub repr: ReprConfig,
    /// Reward shaping of the GCP with the newest φ (interleaved GCP/ARC training).
    #[serde(default)]
    pub shaping: ShapingConfig,
}

/// Reward shaping with the representation: r = r_sparse − α ‖φ(s_{t+1}) − φ(g)‖, applied by the
/// learner to every batch once `warmup_iterations` have passed and a φ has arrived (the paper's
/// "recursive ARC": the GCP trains on the representation learned from its own earlier self).
/// α = 0 (the default) switches shaping off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShapingConfig {
    /// Weight α of the latent distance.
    pub alpha: f32,
    /// Iterations trained on the sparse reward alone before shaping starts.
    pub warmup_iterations: u64,
}

impl Default for ShapingConfig {
    fn default() -> Self {
        Self { alpha: 0.0, warmup_iterations: 50 }
    }
}

/// How the actor → learner pipeline of `arcrl up` runs.
///
/// Policy lag: an actor keeps acting with the newest weights it has while the learner steps, so a
/// batch may come from version v − k of the policy when the learner is at v. Batches with
/// k ≤ `max_policy_lag` are used, importance-corrected with the behaviour log-probabilities they
/// carry (`trpo.max_importance_weight`); older ones are discarded and counted. An actor produces at
/// most `batches_per_version` batches with one policy version, then waits for a newer one, so lag
/// stays small and no work is wasted on batches that would be discarded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Actor processes.
    pub actors: usize,
    /// Environments (= trajectories per batch) of each actor; 0 = ⌈trajectories_per_iteration / actors⌉,
    /// so one batch from every actor makes an iteration.
    pub envs_per_actor: usize,
    /// Largest accepted policy lag (iterations); 0 = strictly on-policy.
    pub max_policy_lag: u64,
    /// Batches an actor may produce with one policy version before it waits for a newer one.
    pub batches_per_version: usize,
    /// Write the policy snapshot `checkpoints/policy.safetensors` (what consumers load) every this
    /// many iterations and at the end; the learner's whole state is checkpointed every iteration.
    pub checkpoint_every: usize,
    /// iceoryx2 file prefix of the run's services; empty = made unique per run by `arcrl up`.
    pub prefix: String,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            actors: 2,
            envs_per_actor: 0,
            max_policy_lag: 1,
            batches_per_version: 2,
            checkpoint_every: 10,
            prefix: String::new(),
        }
    }
}

impl TrainConfig {
    /// Environments of each actor, resolving the automatic 0.
    pub fn envs_per_actor(&self) -> usize {
        match self.pipeline.envs_per_actor {
            0 => self.trajectories_per_iteration.div_ceil(self.pipeline.actors.max(1)),
            n => n,
        }
    }
}

fn default_hidden() -> Vec<usize> {
    vec![150, 100, 50]
}
fn default_gamma() -> f32 {
    0.99
}
fn default_lambda() -> f32 {
    0.97
}
fn default_eval_every() -> usize {
    10
}
fn default_eval_episodes() -> usize {
    100
}

/// The presets shipped in `deploy/configs/`.
pub const PRESETS: &[(&str, &str)] = &[
    ("nav2d-wall", include_str!("../../deploy/configs/nav2d-wall.toml")),
    ("nav2d-rooms", include_str!("../../deploy/configs/nav2d-rooms.toml")),
    ("wheeled", include_str!("../../deploy/configs/wheeled.toml")),
    ("wheeled-rooms", include_str!("../../deploy/configs/wheeled-rooms.toml")),
    ("ant", include_str!("../../deploy/configs/ant.toml")),
    ("pusher", include_str!("../../deploy/configs/pusher.toml")),
    ("pendulum", include_str!("../../deploy/configs/pendulum.toml")),
    ("nav2d-wall-shaped", include_str!("../../deploy/configs/nav2d-wall-shaped.toml")),
    ("nav2d-rooms-shaped", include_str!("../../deploy/configs/nav2d-rooms-shaped.toml")),
];

/// A configuration error naming the key and the reason.
#[derive(Debug, thiserror::Error)]
#[error("config: {0}")]
pub struct ConfigError(pub String);

/// Parses a config, resolving `extends = "<preset>"`: the preset's table with this one merged over it.
fn read_table(name: &str, text: &str, depth: usize) -> Result<toml::Table, ConfigError> {
    let mut table: toml::Table = text.parse().map_err(|e| ConfigError(format!("{name}: {e}")))?;
    let Some(base) = table.remove("extends") else { return Ok(table) };
    let base =
        base.as_str().ok_or_else(|| ConfigError(format!("{name}: `extends` must be a preset name")))?;
    let Some((_, base_text)) = PRESETS.iter().find(|(n, _)| *n == base) else {
        return Err(ConfigError(format!("{name}: `extends = \"{base}\"` is not a preset")));
    };
    if depth > 4 {
        return Err(ConfigError(format!("{name}: `extends` chain too deep")));
    }
    let mut merged = read_table(base, base_text, depth + 1)?;
    merge(&mut merged, table);
    Ok(merged)
}

/// Deep merge: tables merge key by key, anything else in `over` replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Loads a preset by name, or a TOML file by path (either may `extends` a preset), applies `key=value` overrides (dotted keys for
/// tables, values parsed as TOML, bare words as strings), and validates.
pub fn load(preset_or_path: &str, overrides: &[String]) -> Result<TrainConfig, ConfigError> {
    let text = match PRESETS.iter().find(|(n, _)| *n == preset_or_path) {
        Some((_, t)) => t.to_string(),
        None => std::fs::read_to_string(preset_or_path).map_err(|e| {
            let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            ConfigError(format!(
                "`{preset_or_path}` is neither a preset ({}) nor a readable file: {e}",
                names.join(", ")
            ))
        })?,
    };
    let mut table = read_table(preset_or_path, &text, 0)?;
    for o in overrides {
        let (key, raw) =
            o.split_once('=').ok_or_else(|| ConfigError(format!("override `{o}` is not key=value")))?;
        let value: toml::Value = format!("v = {raw}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        let mut node = &mut table;
        let parts: Vec<&str> = key.trim().split('.').collect();
        for p in &parts[..parts.len() - 1] {
            node = node
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(Default::default()))
                .as_table_mut()
                .ok_or_else(|| ConfigError(format!("`{key}`: `{p}` is not a table")))?;
        }
        node.insert(parts[parts.len() - 1].to_string(), value);
    }
    let cfg: TrainConfig =
        TrainConfig::deserialize(toml::Value::Table(table)).map_err(|e| ConfigError(e.to_string()))?;
    validate(&cfg)?;
    Ok(cfg)
}

/// Checks values that parse but are impossible.
pub fn validate(cfg: &TrainConfig) -> Result<(), ConfigError> {
    let bad = |k: &str, why: &str| Err(ConfigError(format!("`{k}` {why}")));
    let env =
        make_env(&cfg.env, &cfg.env_config).map_err(|e| ConfigError(format!("`env`/`env_config`: {e}")))?;
    cfg.repr.validate().map_err(ConfigError)?;
    let spec = env.spec();
    let needs_goals = cfg.repr.enabled || cfg.shaping.alpha != 0.0;
    if needs_goals && cfg.repr.method == arcrl_shared::repr::Method::Arc && spec.goal_dim != spec.state_dim {
        return bad(
            "repr.method",
            &format!(
                "`arc` needs goals in state space; {} has state {} and goal {}",
                spec.name, spec.state_dim, spec.goal_dim
            ),
        );
    }
    if !(cfg.shaping.alpha.is_finite() && cfg.shaping.alpha >= 0.0) {
        return bad("shaping.alpha", "must be a finite number ≥ 0");
    }
    if cfg.shaping.alpha > 0.0 && !cfg.repr.enabled {
        return bad("shaping.alpha", "> 0 needs the representation server (`repr.enabled = true`)");
    }
    if cfg.shaping.alpha > 0.0 && spec.goal_dim != spec.state_dim {
        return bad("shaping.alpha", "> 0 needs goals in state space (φ(g) is evaluated on the goal)");
    }
    if cfg.iterations == 0 {
        return bad("iterations", "must be at least 1");
    }
    if cfg.trajectories_per_iteration == 0 {
        return bad("trajectories_per_iteration", "must be at least 1");
    }
    if !(cfg.gamma > 0.0 && cfg.gamma <= 1.0) {
        return bad("gamma", "must be in (0, 1]");
    }
    if !(0.0..=1.0).contains(&cfg.lambda) {
        return bad("lambda", "must be in [0, 1]");
    }
    if !(cfg.trpo.max_kl.is_finite() && cfg.trpo.max_kl > 0.0) {
        return bad("trpo.max_kl", "must be a finite number > 0");
    }
    if !(cfg.trpo.entropy_coef.is_finite() && cfg.trpo.entropy_coef >= 0.0) {
        return bad("trpo.entropy_coef", "must be a finite number ≥ 0");
    }
    if cfg.policy_hidden.contains(&0) || cfg.value.hidden.contains(&0) {
        return bad("policy_hidden/value.hidden", "layer widths must be ≥ 1");
    }
    if cfg.value.minibatch == 0 {
        return bad("value.minibatch", "must be at least 1");
    }
    if cfg.pipeline.actors == 0 || cfg.pipeline.actors > 64 {
        return bad("pipeline.actors", "must be between 1 and 64");
    }
    if cfg.pipeline.batches_per_version == 0 {
        return bad("pipeline.batches_per_version", "must be at least 1");
    }
    if !cfg.pipeline.prefix.is_empty() {
        arcrl_shared::ipc::check_prefix(&cfg.pipeline.prefix)
            .map_err(|e| ConfigError(format!("`pipeline.prefix`: {e}")))?;
    }
    if cfg.trpo.max_importance_weight.is_nan() || cfg.trpo.max_importance_weight < 1.0 {
        return bad("trpo.max_importance_weight", "must be ≥ 1");
    }
    Ok(())
}
