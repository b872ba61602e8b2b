//! `arcrl train <preset>`: the in-process trainer with a progress line per iteration.

use anyhow::Result;
use arcrl_learner::trainer::Trainer;
use arcrl_shared::config;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `arcrl train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Preset name (nav2d-wall, nav2d-rooms, wheeled, wheeled-rooms, ant, ant-5m, pusher, pendulum) or a TOML file.
    preset: String,
    /// Override a config value, e.g. `--set iterations=50 --set trpo.max_kl=0.02`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Run directory (default `runs/<preset>-<unix time>`); metrics.jsonl, config.toml, checkpoints/.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Print nothing per iteration.
    #[arg(long)]
    quiet: bool,
}

/// Runs `arcrl train`.
pub fn run(args: TrainArgs) -> Result<()> {
    let cfg = config::load(&args.preset, &args.overrides)?;
    let run_dir = args.run_dir.unwrap_or_else(|| crate::launch::up::default_run_dir(&cfg.env));
    let total = cfg.iterations;
    let mut trainer = Trainer::new(cfg)?;
    eprintln!("training {} for {total} iterations into {}", trainer.learner.cfg.env, run_dir.display());
    let quiet = args.quiet;
    trainer.run(&run_dir, |rep| {
        if quiet {
            return;
        }
        let r = &rep.update;
        let succ = r.success_rate.map(|s| format!(" success {s:.2}")).unwrap_or_default();
        let eval = match rep.eval {
            Some(e) => {
                let blocked = e.blocked_success_rate.map(|b| format!(" blocked {b:.2}")).unwrap_or_default();
                match e.success_rate {
                    Some(s) => format!(" | eval return {:.3} success {s:.2}{blocked}", e.return_mean),
                    None => format!(" | eval return {:.1}", e.return_mean),
                }
            }
            None => String::new(),
        };
        eprintln!(
            "[{:>4}/{total}] steps {:>8} return {:>9.3}{succ} kl {:.4} entropy {:.3}{}{eval}",
            r.iteration,
            r.env_steps,
            r.return_mean,
            r.trpo.kl,
            r.trpo.entropy,
            if r.trpo.accepted { "" } else { " (step rejected)" },
        );
    })?;
    eprintln!("done: {}", run_dir.display());
    Ok(())
}
