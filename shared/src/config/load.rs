//! Loading a run configuration: presets, `extends`, `--set` overrides and validation.

use super::TrainConfig;
use crate::check::refuse;
use crate::env::make_env;
use serde::Deserialize;

/// The presets shipped in `shared/presets/`, embedded so that every process and test knows them.
const PRESETS: &[(&str, &str)] = &[
    ("nav2d-wall", include_str!("../../presets/nav2d-wall.toml")),
    ("nav2d-rooms", include_str!("../../presets/nav2d-rooms.toml")),
    ("wheeled", include_str!("../../presets/wheeled.toml")),
    ("wheeled-rooms", include_str!("../../presets/wheeled-rooms.toml")),
    ("ant", include_str!("../../presets/ant.toml")),
    ("ant-5m", include_str!("../../presets/ant-5m.toml")),
    ("pusher", include_str!("../../presets/pusher.toml")),
    ("pendulum", include_str!("../../presets/pendulum.toml")),
    ("nav2d-wall-shaped", include_str!("../../presets/nav2d-wall-shaped.toml")),
    ("nav2d-rooms-shaped", include_str!("../../presets/nav2d-rooms-shaped.toml")),
    ("shaping-nav2d-wall", include_str!("../../presets/shaping-nav2d-wall.toml")),
    ("shaping-wheeled", include_str!("../../presets/shaping-wheeled.toml")),
    ("shaping-ant", include_str!("../../presets/shaping-ant.toml")),
    ("features-wheeled", include_str!("../../presets/features-wheeled.toml")),
    ("features-ant", include_str!("../../presets/features-ant.toml")),
    ("hrl-nav2d-wall", include_str!("../../presets/hrl-nav2d-wall.toml")),
    ("hrl-nav2d-rooms", include_str!("../../presets/hrl-nav2d-rooms.toml")),
    ("hrl-wheeled-rooms", include_str!("../../presets/hrl-wheeled-rooms.toml")),
    ("hrl-wheeled", include_str!("../../presets/hrl-wheeled.toml")),
    ("hrl-ant", include_str!("../../presets/hrl-ant.toml")),
];

/// Every shipped preset's name.
pub fn preset_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _)| *n).collect()
}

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
    validate(&cfg).map_err(ConfigError)?;
    Ok(cfg)
}

/// Checks values that parse but are impossible.
fn validate(cfg: &TrainConfig) -> Result<(), String> {
    let env = make_env(&cfg.env, &cfg.env_config).map_err(|e| format!("`env`/`env_config`: {e}"))?;
    cfg.repr.validate()?;
    cfg.pipeline.listen_address()?;
    let spec = env.spec();
    let needs_goals = cfg.repr.enabled || cfg.shaping.alpha != 0.0;
    if needs_goals && cfg.repr.method == crate::repr::Method::Arc && spec.goal_dim != spec.state_dim {
        return refuse(
            "repr.method",
            format!(
                "`arc` needs goals in state space; {} has state {} and goal {}",
                spec.name, spec.state_dim, spec.goal_dim
            ),
        );
    }
    if !(cfg.shaping.alpha.is_finite() && cfg.shaping.alpha >= 0.0) {
        return refuse("shaping.alpha", "must be a finite number ≥ 0");
    }
    let shaping_with_phi = cfg.shaping.alpha > 0.0 && cfg.shaping.with == super::ShapingWith::Phi;
    if shaping_with_phi && !cfg.repr.enabled {
        return refuse("shaping.alpha", "> 0 needs the representation server (`repr.enabled = true`)");
    }
    if cfg.shaping.alpha > 0.0 && cfg.shaping.with == super::ShapingWith::Com && env.com_dims().is_none() {
        return refuse("shaping.with", format!("`com`: {} has no centre-of-mass position", spec.name));
    }
    if cfg.downstream.follow && !cfg.downstream.is_downstream() {
        return refuse(
            "downstream.follow",
            "needs a live source to follow (`downstream.phi_from`, `--phi-from`)",
        );
    }
    if cfg.repr.serve_only && !cfg.downstream.is_downstream() {
        return refuse(
            "repr.serve_only",
            "is for downstream runs (`downstream.phi_from`), which bring a φ to serve",
        );
    }
    if cfg.shaping.alpha > 0.0 && spec.goal_dim != spec.state_dim {
        return refuse("shaping.alpha", "> 0 needs goals in state space (φ(g) is evaluated on the goal)");
    }
    let evaluates_a_source_gcp = cfg.downstream.is_downstream() && cfg.downstream.init_policy;
    if cfg.iterations == 0 && !evaluates_a_source_gcp {
        return refuse(
            "iterations",
            "must be at least 1 (0 is for evaluating a source GCP as it is: a downstream run with \
             `downstream.init_policy = true`)",
        );
    }
    if cfg.policy_input == super::PolicyInput::Phi && !cfg.repr.enabled {
        return refuse(
            "policy_input",
            "`phi` needs the representation server (`repr.enabled = true`, and for a frozen φ a \
             downstream run: `--phi-from <source>`)",
        );
    }
    if cfg.policy_input != super::PolicyInput::StateGoal && evaluates_a_source_gcp {
        return refuse(
            "downstream.init_policy",
            "the source GCP sees concat(s, g): a policy with `policy_input` other than \
             `state_goal` starts fresh (`downstream.init_policy = false`)",
        );
    }
    validate_hrl(cfg, spec)?;
    validate_mpc(cfg)?;
    validate_vime(cfg)?;
    validate_ppoc(cfg)?;
    if cfg.trajectories_per_iteration == 0 {
        return refuse("trajectories_per_iteration", "must be at least 1");
    }
    if !(cfg.gamma > 0.0 && cfg.gamma <= 1.0) {
        return refuse("gamma", "must be in (0, 1]");
    }
    if !(0.0..=1.0).contains(&cfg.lambda) {
        return refuse("lambda", "must be in [0, 1]");
    }
    if !(cfg.trpo.max_kl.is_finite() && cfg.trpo.max_kl > 0.0) {
        return refuse("trpo.max_kl", "must be a finite number > 0");
    }
    if !(cfg.trpo.entropy_coef.is_finite() && cfg.trpo.entropy_coef >= 0.0) {
        return refuse("trpo.entropy_coef", "must be a finite number ≥ 0");
    }
    if cfg.trpo.min_log_std.is_some_and(|m| m.is_nan() || m == f32::INFINITY) {
        return refuse("trpo.min_log_std", "must be a number, or -inf for no floor");
    }
    if cfg.policy_hidden.contains(&0) || cfg.value.hidden.contains(&0) {
        return refuse("policy_hidden/value.hidden", "layer widths must be ≥ 1");
    }
    if cfg.value.minibatch == 0 {
        return refuse("value.minibatch", "must be at least 1");
    }
    if cfg.pipeline.actors == 0 || cfg.pipeline.actors > 64 {
        return refuse("pipeline.actors", "must be between 1 and 64");
    }
    if cfg.pipeline.batches_per_version == 0 {
        return refuse("pipeline.batches_per_version", "must be at least 1");
    }
    if cfg.pipeline.deterministic
        && (cfg.pipeline.max_policy_lag != 0 || cfg.pipeline.batches_per_version != 1)
    {
        return refuse(
            "pipeline.deterministic",
            "needs `pipeline.max_policy_lag = 0` and `pipeline.batches_per_version = 1` (one batch per actor and version)",
        );
    }
    if !cfg.pipeline.prefix.is_empty() {
        crate::ipc::check_prefix(&cfg.pipeline.prefix).map_err(|e| format!("`pipeline.prefix`: {e}"))?;
    }
    if cfg.trpo.max_importance_weight.is_nan() || cfg.trpo.max_importance_weight < 1.0 {
        return refuse("trpo.max_importance_weight", "must be ≥ 1");
    }
    Ok(())
}

/// VIME: settings that can run, on a TRPO learner (MPC has no rewards to add a bonus to).
fn validate_vime(cfg: &TrainConfig) -> Result<(), String> {
    cfg.vime.validate()?;
    if cfg.vime.enabled && cfg.mpc.enabled {
        return refuse(
            "vime.enabled",
            "adds a bonus to TRPO's rewards; a model-based MPC run (`mpc.enabled`) has none",
        );
    }
    Ok(())
}

/// Model-based MPC: settings that can run, the one task whose reward the planner knows, and none
/// of the processes a TRPO run would start.
fn validate_mpc(cfg: &TrainConfig) -> Result<(), String> {
    let m = &cfg.mpc;
    m.validate()?;
    if !m.enabled {
        return Ok(());
    }
    if cfg.env_config.task != Some(crate::env::Task::ReachAvoid) {
        return refuse(
            "mpc.enabled",
            "plans with the known reward of reach-while-avoid: set `env_config.task = \"reach-avoid\"`",
        );
    }
    if cfg.repr.enabled || cfg.hrl.scheme != crate::env::commanded::Scheme::Flat {
        return refuse(
            "mpc.enabled",
            "runs in one process with no representation server and no hierarchy: set \
             `repr.enabled = false` and leave `hrl.scheme` flat",
        );
    }
    Ok(())
}

/// Option-critic (PPOC): settings that can run, on the task's own actions (the flat scheme), in
/// one process with no representation server and no other method's machinery beside it.
fn validate_ppoc(cfg: &TrainConfig) -> Result<(), String> {
    cfg.ppoc.validate()?;
    if !cfg.ppoc.enabled {
        return Ok(());
    }
    if cfg.hrl.scheme != crate::env::commanded::Scheme::Flat {
        return refuse(
            "ppoc.enabled",
            "learns its own options on the task's actions: set `hrl.scheme = \"flat\"`",
        );
    }
    if cfg.repr.enabled {
        return refuse(
            "ppoc.enabled",
            "runs in one process with no representation server: set `repr.enabled = false`",
        );
    }
    if cfg.mpc.enabled || cfg.vime.enabled {
        return refuse(
            "ppoc.enabled",
            "is a method of its own: leave `mpc.enabled` and `vime.enabled` false",
        );
    }
    Ok(())
}

/// The hierarchical settings: a sequence task, a source to command through, whole meta-steps.
fn validate_hrl(cfg: &TrainConfig, spec: &crate::env::EnvSpec) -> Result<(), String> {
    use crate::env::Task;
    let h = &cfg.hrl;
    if h.clusters == 0 {
        return refuse("hrl.clusters", "must be at least 1 (the paper sweeps 4–8)");
    }
    if h.meta_step == 0 {
        return refuse("hrl.meta_step", "must be at least 1 step");
    }
    let scheme = h.scheme;
    if scheme == crate::env::commanded::Scheme::Flat {
        return Ok(());
    }
    if !matches!(cfg.env_config.task, Some(Task::Waypoints | Task::RoomSequence)) {
        return refuse(
            "hrl.scheme",
            format!(
                "`{}` commands a GCP on a `waypoints` or `room-sequence` task (`env_config.task`)",
                scheme.name()
            ),
        );
    }
    if !cfg.downstream.is_downstream() {
        return refuse("hrl.scheme", "needs a source GCP to command (`--phi-from <source>`)");
    }
    if cfg.downstream.init_policy {
        return refuse(
            "downstream.init_policy",
            "a high-level policy starts fresh: the source's GCP is the frozen low level",
        );
    }
    // Before `arcrl up` writes the commander, the horizon is still in low-level steps.
    if cfg.env_config.commander.is_none() && !spec.horizon.is_multiple_of(h.meta_step) {
        return refuse(
            "hrl.meta_step",
            format!("{} does not divide the task's horizon of {} steps", h.meta_step, spec.horizon),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(preset: &str, sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        load(preset, &sets).expect_err("refused").to_string()
    }

    #[test]
    fn the_features_presets_load_with_the_papers_task() {
        for preset in ["features-wheeled", "features-ant"] {
            let cfg = load(preset, &[]).unwrap();
            assert_eq!(cfg.policy_input, super::super::PolicyInput::Phi);
            assert_eq!(cfg.env_config.task, Some(crate::env::Task::ReachAvoid));
            assert_eq!(cfg.policy_hidden, [50, 50]);
        }
        // The paper's Ant case: its source, "by Iteration 100", A.1's Ant batch.
        let ant = load("features-ant", &[]).unwrap();
        assert_eq!(ant.downstream.phi_from, "deploy/pretrained/ant");
        assert_eq!(
            (ant.iterations, ant.trajectories_per_iteration, ant.env_config.horizon),
            (100, 250, Some(200))
        );
    }

    #[test]
    fn the_shaping_presets_are_appendix_a1_in_an_8_m_square() {
        // (preset, its GCP's preset, A.1's horizon and trajectories per iteration).
        for (preset, gcp, horizon, trajectories) in
            [("shaping-wheeled", "wheeled", 100, 200), ("shaping-ant", "ant", 200, 250)]
        {
            let (cfg, source) = (load(preset, &[]).unwrap(), load(gcp, &[]).unwrap());
            let (shaped, small) = (&cfg.env_config, &source.env_config);
            assert_eq!(shaped.region, Some(8.0), "{preset}: the paper's 8 m square");
            let small_side = small.region.unwrap_or(3.0);
            assert!(small_side == 3.0 || small_side == 2.0, "{gcp}: {small_side} m");
            let horizon_of =
                |c: &TrainConfig| crate::env::make_env(&c.env, &c.env_config).unwrap().spec().horizon;
            assert_eq!((horizon_of(&cfg), horizon_of(&source)), (horizon, horizon), "{preset}");
            assert_eq!(cfg.trajectories_per_iteration, trajectories, "{preset}");
            assert_eq!(cfg.trajectories_per_iteration, source.trajectories_per_iteration);
            assert_eq!(shaped.start, small.start, "{preset}: starts drawn as its GCP's");
            assert_eq!(shaped.epsilon, small.epsilon, "{preset}");
            assert_eq!(format!("{:?}", cfg.trpo), format!("{:?}", source.trpo), "{preset}: A.1's TRPO");
            assert!(cfg.downstream.init_policy, "{preset}: initialised from the source's GCP");
        }
    }

    #[test]
    fn a_bridge_endpoint_is_loopback_tcp_or_tls_with_its_files_unless_asked_otherwise() {
        let ok = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            load("nav2d-wall", &sets).unwrap().pipeline.listen_address().unwrap()
        };
        assert_eq!(ok(&["pipeline.listen=\"tcp/127.0.0.1:7447\""]).unwrap().port(), 7447);
        let tls = ["pipeline.listen=\"tls/127.0.0.1:7448\"", "pipeline.tls_certificate=\"c.pem\""];
        assert!(ok(&[tls[0], tls[1], "pipeline.tls_private_key=\"k.pem\""]).is_some());
        let e = err("nav2d-wall", &tls);
        assert!(e.contains("needs `pipeline.tls_certificate` and `pipeline.tls_private_key`"), "{e}");
        let e = err("nav2d-wall", &["pipeline.listen=\"tcp/127.0.0.1:7447\"", tls[1]]);
        assert!(e.contains("plain TCP"), "{e}");
        let e = err("nav2d-wall", &["pipeline.auth_dictionary=\"users.txt\""]);
        assert!(e.contains("which is not set"), "{e}");
        let e = err("nav2d-wall", &["pipeline.listen=\"udp/127.0.0.1:7447\""]);
        assert!(e.contains("is not `tcp/<ip>:<port>` or `tls/<ip>:<port>`"), "{e}");
        let e = err("nav2d-wall", &["pipeline.listen=\"tcp/0.0.0.0:7447\""]);
        assert!(e.contains("reachable from other machines"), "{e}");
        assert!(
            ok(&["pipeline.listen=\"tcp/0.0.0.0:7447\"", "pipeline.listen_beyond_loopback=true"]).is_some()
        );
    }

    #[test]
    fn a_refit_niceness_outside_the_kernels_range_is_refused() {
        for bad in ["-1", "20"] {
            let e = err("nav2d-wall", &[&format!("repr.refit_nice={bad}")]);
            assert!(e.contains("`repr.refit_nice`") && e.contains("0..=19"), "{e}");
        }
    }

    #[test]
    fn policy_inputs_that_cannot_work_are_refused_naming_the_key() {
        let e = err("features-wheeled", &["repr.enabled=false"]);
        assert!(e.contains("`policy_input`") && e.contains("representation server"), "{e}");
        let e = err("features-wheeled", &["downstream.init_policy=true"]);
        assert!(e.contains("`downstream.init_policy`") && e.contains("state_goal"), "{e}");
        let e = err("nav2d-wall", &["policy_input=\"pixels\""]);
        assert!(e.contains("policy_input") || e.contains("pixels"), "{e}");
    }

    #[test]
    fn the_hierarchical_presets_load_and_refuse_impossible_settings_naming_the_key() {
        use crate::env::commanded::LowLevel;
        use crate::env::commanded::Scheme;
        use crate::env::Task::{RoomSequence, Waypoints};
        // The paper's: waypoints in latent space (A.5), rooms in cluster space (A.6), the GCP sampled.
        for (preset, task, scheme) in [
            ("hrl-nav2d-wall", Waypoints, Scheme::Latent),
            ("hrl-nav2d-rooms", RoomSequence, Scheme::Cluster),
            ("hrl-wheeled-rooms", RoomSequence, Scheme::Cluster),
            ("hrl-wheeled", Waypoints, Scheme::Latent),
            ("hrl-ant", Waypoints, Scheme::Latent),
        ] {
            let cfg = load(preset, &[]).unwrap();
            assert_eq!(
                (cfg.env_config.task, cfg.hrl.scheme, cfg.hrl.meta_step, cfg.hrl.low_level),
                (Some(task), scheme, 50, LowLevel::Sampled)
            );
            assert!(!cfg.downstream.init_policy && cfg.downstream.is_downstream());
        }
        let e = err("hrl-nav2d-rooms", &["hrl.clusters=0"]);
        assert!(e.contains("`hrl.clusters`"), "{e}");
        let e = err("hrl-nav2d-rooms", &["hrl.meta_step=30"]);
        assert!(e.contains("`hrl.meta_step`") && e.contains("500"), "{e}");
        let e = err("hrl-nav2d-rooms", &["downstream.init_policy=true"]);
        assert!(e.contains("`downstream.init_policy`"), "{e}");
        let e = err("nav2d-wall", &["hrl.scheme=\"latent\""]);
        assert!(e.contains("`hrl.scheme`") && e.contains("waypoints"), "{e}");
        let e = err("hrl-nav2d-rooms", &["downstream.phi_from=\"\""]);
        assert!(e.contains("`hrl.scheme`") && e.contains("--phi-from"), "{e}");
        // The flat baseline needs neither a commander nor a source.
        assert_eq!(
            load("hrl-nav2d-rooms", &["hrl.scheme=\"flat\"".into()]).unwrap().hrl.scheme,
            Scheme::Flat
        );
    }

    #[test]
    fn zero_iterations_is_only_for_evaluating_a_source_gcp() {
        let e = err("nav2d-wall", &["iterations=0"]);
        assert!(e.contains("`iterations`") && e.contains("init_policy"), "{e}");
        let gcp = ["iterations=0", "policy_input=\"state_goal\"", "downstream.init_policy=true"];
        let sets: Vec<String> = gcp.iter().map(|s| s.to_string()).collect();
        assert_eq!(load("features-wheeled", &sets).unwrap().iterations, 0);
    }
}
