//! `arcrl figures <run-dir>`: the paper's figure 4 from a finished `nav2d-wall` or `nav2d-rooms`
//! run — its dataset shown in the run's φ (ARC by default), in a VAE fitted here on the same
//! dataset, and in raw-state space — with the wall-separation or room-clustering number of each
//! (defined in `arcrl_repserver::figures`). Writes `plots/latent_maps.png` and `plots/figure4.json`.

use anyhow::{bail, Context, Result};
use arcrl_learner::config;
use arcrl_repserver::figures::{self, LatentMap};
use arcrl_shared::phi::load_phi;
use arcrl_shared::repr::{identity_params, phi_network, Method, ReprConfig};
use arcrl_shared::rng::Rng;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `arcrl figures`.
#[derive(Args, Debug, Clone)]
pub struct FiguresArgs {
    /// A finished run directory (config.toml, checkpoints/phi.safetensors, repr/dataset.safetensors).
    pub run_dir: PathBuf,
    /// Adam steps of the VAE baseline fitted on the run's dataset.
    #[arg(long, default_value_t = 3000)]
    pub vae_steps: usize,
    /// States drawn from the held-out trajectories for the maps and the numbers.
    #[arg(long, default_value_t = 1500)]
    pub states: usize,
}

/// Runs `arcrl figures`.
pub fn run(args: FiguresArgs) -> Result<()> {
    let cfg_path = args.run_dir.join("config.toml");
    let cfg = config::load(&cfg_path.display().to_string(), &[])
        .with_context(|| format!("reading {}", cfg_path.display()))?;
    let rooms = match cfg.env.as_str() {
        "nav2d-wall" => false,
        "nav2d-rooms" => true,
        other => bail!("figure 4 is defined for nav2d-wall and nav2d-rooms, this run is {other}"),
    };
    let h = cfg.env_config.region.unwrap_or(2.0) / 2.0;
    let data = arcrl_repserver::server::load_dataset(&args.run_dir, &cfg)?;
    let (net, params, version) = load_phi(&args.run_dir.join("checkpoints/phi.safetensors"))?;
    let mut rng = Rng::new(cfg.seed ^ 0xf164);
    let states = figures::plot_states(&data, args.states, &mut rng);
    eprintln!(
        "arcrl figures: {} states of {}, φ v{version} ({})",
        states.len() / 2,
        cfg.env,
        cfg.repr.method.name()
    );

    let mut maps = vec![LatentMap {
        method: cfg.repr.method,
        z: figures::embed(&net, &params, &states),
        k: net.output_dim(),
    }];
    let vae_cfg = ReprConfig { pairs_per_step: 256, ..cfg.repr.clone() };
    let bar = indicatif::ProgressBar::new(args.vae_steps.div_ceil(vae_cfg.steps_per_refit.max(1)) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "fitting the VAE baseline {bar:40} {pos}/{len} refits {msg} [{elapsed}<{eta}]",
        )
        .expect("a valid template"),
    );
    let vae =
        figures::fit_offline(Method::Vae, &data, &vae_cfg, args.vae_steps, cfg.seed, &mut |_, _, rep| {
            bar.set_message(format!("val loss {:.4}", rep.val_loss));
            bar.inc(1);
        });
    bar.finish();
    maps.push(LatentMap {
        method: Method::Vae,
        z: figures::embed(vae.encoder(), vae.params(), &states),
        k: vae.encoder().output_dim(),
    });
    let state_net = phi_network(2, &ReprConfig { method: Method::State, ..ReprConfig::default() });
    maps.push(LatentMap {
        method: Method::State,
        z: figures::embed(&state_net, &identity_params(2), &states),
        k: 2,
    });

    let (metric, values): (&str, Vec<f32>) = if rooms {
        ("room_silhouette", maps.iter().map(|m| figures::room_silhouette(&states, &m.z, m.k)).collect())
    } else {
        ("wall_separation", maps.iter().map(|m| figures::wall_separation(&states, &m.z, m.k, h)).collect())
    };
    let plots = args.run_dir.join("plots");
    std::fs::create_dir_all(&plots)?;
    figures::write_maps(&plots.join("latent_maps.png"), &states, &maps, rooms, h)?;
    let mut summary = json!({"env": cfg.env, "metric": metric, "phi_version": version, "states": states.len() / 2,
        "vae_steps": args.vae_steps, "panels": maps.iter().map(|m| m.method.name()).collect::<Vec<_>>()});
    for (m, v) in maps.iter().zip(&values) {
        summary[m.method.name()] = json!(v);
        println!("{metric} {:>8}: {v:.3}", m.method.name());
    }
    std::fs::write(plots.join("figure4.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
    eprintln!(
        "arcrl figures: wrote {}/latent_maps.png (panels left to right: {})",
        plots.display(),
        summary["panels"]
    );
    Ok(())
}
