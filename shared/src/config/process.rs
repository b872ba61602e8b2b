//! The arguments every process role of a run takes (`arcrl learner`, `arcrl actor`,
//! `arcrl repserver`): which config, which overrides, which run directory.

use super::{load, ConfigError, TrainConfig};
use clap::Args;
use std::path::PathBuf;

/// What a process role needs to join a run.
#[derive(Args, Debug, Clone)]
pub struct ProcessArgs {
    /// Run config: a resolved `config.toml` (as `arcrl up` writes) or a preset name.
    #[arg(long)]
    pub config: String,
    /// Override a config value, e.g. `--set pipeline.envs_per_actor=25`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory: metrics.jsonl, checkpoints/, logs/ (see `arcrl_shared::run_dir`).
    #[arg(long)]
    pub run_dir: PathBuf,
}

impl ProcessArgs {
    /// The config, loaded like [`load`]; the run's iceoryx2 prefix must be set, since the
    /// process joins a run's services (`role` names the process in the error).
    pub fn load(&self, role: &str) -> Result<TrainConfig, ConfigError> {
        let cfg = load(&self.config, &self.overrides)?;
        if cfg.pipeline.prefix.is_empty() {
            return Err(ConfigError(format!(
                "`pipeline.prefix` is empty: start the {role} with `arcrl up`, or set it with --set pipeline.prefix=..."
            )));
        }
        Ok(cfg)
    }
}
