//! `arcrl figures <run-dir>`: the paper's figures from a finished run, in the run's φ (ARC by
//! default), in a VAE fitted here on the run's dataset, and in raw-state space.
//!
//! - `nav2d-wall` / `nav2d-rooms`: figure 4, the dataset's latent maps with the wall-separation or
//!   room-clustering number of each (`arcrl_repserver::figures`); `plots/latent_maps.png`, `plots/figure4.json`.
//! - `wheeled` / `ant` / `pusher`: figure 5, the perturbation analysis projected with classical MDS
//!   and the secondary/important spread ratio of each (`arcrl_repserver::perturb`);
//!   `plots/perturbation_mds.png`, `plots/figure5.json`.

use anyhow::{bail, Context, Result};
use arcrl_shared::config;
use arcrl_repserver::dataset::Dataset;
use arcrl_repserver::figures::{self, LatentMap};
use arcrl_repserver::methods::Representation;
use arcrl_repserver::perturb;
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
    /// States drawn from the held-out trajectories for the maps and the numbers (figure 4).
    #[arg(long, default_value_t = 1500)]
    pub states: usize,
    /// Perturbations of each factor (figure 5).
    #[arg(long, default_value_t = 200)]
    pub perturbations: usize,
}

/// The VAE baseline fitted on `data` with a progress bar.
fn fit_vae(data: &Dataset, repr: &ReprConfig, steps: usize, seed: u64) -> Box<dyn Representation> {
    let vae_cfg = ReprConfig { pairs_per_step: 256, ..repr.clone() };
    let bar = indicatif::ProgressBar::new(steps.div_ceil(vae_cfg.steps_per_refit.max(1)) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "fitting the VAE baseline {bar:40} {pos}/{len} refits {msg} [{elapsed}<{eta}]",
        )
        .expect("a valid template"),
    );
    let vae = figures::fit_offline(Method::Vae, data, &vae_cfg, steps, seed, &mut |_, _, rep| {
        bar.set_message(format!("val loss {:.4}", rep.val_loss));
        bar.inc(1);
    });
    bar.finish();
    vae
}

/// Runs `arcrl figures`.
pub fn run(args: FiguresArgs) -> Result<()> {
    let cfg_path = args.run_dir.join("config.toml");
    let cfg = config::load(&cfg_path.display().to_string(), &[])
        .with_context(|| format!("reading {}", cfg_path.display()))?;
    let rooms = match cfg.env.as_str() {
        "nav2d-wall" => false,
        "nav2d-rooms" => true,
        "wheeled" | "wheeled-rooms" | "ant" | "pusher" => return figure5(&args, &cfg),
        other => {
            bail!("figures are defined for nav2d-wall/rooms (4) and wheeled, ant, pusher (5), not {other}")
        }
    };
    let h = cfg.env_config.region.unwrap_or(2.0) / 2.0;
    let data = arcrl_repserver::dataset::load_run_dataset(&args.run_dir, &cfg)?;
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
    let vae = fit_vae(&data, &cfg.repr, args.vae_steps, cfg.seed);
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
    let colour = figures::position_colour(&states, rooms, h);
    figures::write_maps(&plots.join("latent_maps.png"), states.len() / 2, &maps, &colour)?;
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

/// Figure 5 for a wheeled, ant or pusher run.
fn figure5(args: &FiguresArgs, cfg: &config::TrainConfig) -> Result<()> {
    let data = arcrl_repserver::dataset::load_run_dataset(&args.run_dir, cfg)?;
    let (net, params, version) = load_phi(&args.run_dir.join("checkpoints/phi.safetensors"))?;
    let sd = net.input_dim();
    let mut rng = Rng::new(cfg.seed ^ 0xf165);
    let base = figures::plot_states(&data, 1, &mut rng);
    let p = perturb::perturb(&cfg.env, &base, args.perturbations, &mut rng).map_err(anyhow::Error::msg)?;
    let points = p.stacked();
    eprintln!(
        "arcrl figures: figure 5 for {}: {} perturbations of {} and of {}, φ v{version} ({})",
        cfg.env,
        args.perturbations,
        p.important_factor,
        p.secondary_factor,
        cfg.repr.method.name()
    );
    let vae = fit_vae(&data, &cfg.repr, args.vae_steps, cfg.seed);
    let state_net = phi_network(sd, &ReprConfig { method: Method::State, ..ReprConfig::default() });
    let latents: Vec<(Method, Vec<f32>, usize)> = vec![
        (cfg.repr.method, figures::embed(&net, &params, &points), net.output_dim()),
        (Method::Vae, figures::embed(vae.encoder(), vae.params(), &points), vae.encoder().output_dim()),
        (Method::State, figures::embed(&state_net, &identity_params(sd), &points), sd),
    ];
    let n = args.perturbations;
    let mut summary = json!({"env": cfg.env, "metric": "secondary_important_spread_ratio", "phi_version": version,
        "perturbations": n, "important": p.important_factor, "secondary": p.secondary_factor,
        "base_state": base, "vae_steps": args.vae_steps});
    let mut maps = vec![];
    for (method, z, k) in &latents {
        let ratio = perturb::spread_ratio(z, *k, n);
        summary[method.name()] = json!(ratio);
        println!("secondary/important spread ratio {:>8}: {ratio:.3}", method.name());
        // The unperturbed state (row 0) moves to the end, so it is drawn on top of both clouds.
        let y = perturb::classical_mds(z, *k);
        maps.push(LatentMap { method: *method, z: [&y[2..], &y[..2]].concat(), k: 2 });
    }
    let plots = args.run_dir.join("plots");
    std::fs::create_dir_all(&plots)?;
    // Important-factor cloud blue, secondary-factor cloud orange, the unperturbed state black.
    let colour = |i: usize| match i {
        i if i < n => [31, 119, 180],
        i if i < 2 * n => [255, 127, 14],
        _ => [0, 0, 0],
    };
    figures::write_maps(&plots.join("perturbation_mds.png"), points.len() / sd, &maps, &colour)?;
    summary["panels"] = json!(maps.iter().map(|m| m.method.name()).collect::<Vec<_>>());
    std::fs::write(plots.join("figure5.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
    eprintln!(
        "arcrl figures: wrote {}/perturbation_mds.png (panels {}; blue: {}, orange: {}, black: unperturbed)",
        plots.display(),
        summary["panels"],
        p.important_factor,
        p.secondary_factor
    );
    Ok(())
}
