//! The paper's comparison methods that are not its TRPO-and-representation pipeline and run in
//! the one `arcrl up` process: model-based MPC ([`mpc`]) on reach-while-avoid and option-critic
//! ([`ppoc`]) on the hierarchical tasks. Their config tables are `arcrl_shared::config::methods`.

pub mod mpc;
pub mod ppoc;

use anyhow::Result;
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::{make_env, Env};
use arcrl_shared::metrics::MetricsWriter;
use arcrl_shared::run_dir::RunDir;
use std::path::Path;

/// Opens a one-process run in `run_dir`: writes its config, opens its `learner` records, and
/// builds one environment of the config (for its spec and geometry).
fn open_run(cfg: &TrainConfig, run_dir: &Path) -> Result<(MetricsWriter, Box<dyn Env>)> {
    let dir = RunDir::new(run_dir);
    std::fs::create_dir_all(dir.logs())?;
    std::fs::write(dir.config(), toml::to_string(cfg)?)?;
    Ok((MetricsWriter::open(run_dir, "learner")?, make_env(&cfg.env, &cfg.env_config)?))
}
