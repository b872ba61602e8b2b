//! `arcrl figures <run-dir>`: the paper's figures from a finished run or a source, in its φ (ARC
//! by default), in a VAE (the source's own where it has one, else fitted here on the run's
//! dataset), and in raw-state space.
//!
//! - `nav2d-wall` / `nav2d-rooms`: figure 4 ([`fig4`]), the dataset's latent maps with the
//!   wall-separation or room-clustering number of each; `plots/latent_maps.png`, `plots/figure4.json`.
//! - `wheeled` / `ant` / `pusher`: figure 5 ([`fig5`]), the perturbation analysis projected with
//!   classical MDS ([`mds`]) and the secondary/important spread ratio of each;
//!   `plots/perturbation_mds.png`, `plots/figure5.json`.
//!
//! Both are drawn by [`crate::analysis::draw::scatter_panels`], one titled panel per representation.

use anyhow::{bail, Context, Result};
use arcrl_repserver::dataset::{Dataset, Split};
use arcrl_repserver::methods::{self, Representation};
use arcrl_shared::config::{self, TrainConfig};
use arcrl_shared::nn::{InferScratch, Mlp};
use arcrl_shared::phi::load_phi;
use arcrl_shared::repr::{identity_params, phi_network, Method, ReprConfig};
use arcrl_shared::rng::Rng;
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use serde_json::Value;
use std::path::PathBuf;

pub mod fig4;
pub mod fig5;
pub mod mds;

/// Arguments of `arcrl figures`.
#[derive(Args, Debug, Clone)]
pub struct FiguresArgs {
    /// A finished run directory (config.toml, checkpoints/phi.safetensors, repr/dataset.safetensors).
    pub run_dir: PathBuf,
    /// Adam steps of the VAE baseline fitted on the run's dataset when the directory has no
    /// `checkpoints/phi-vae.safetensors` of its own (a source made by `arcrl source` has one).
    #[arg(long, default_value_t = 3000)]
    pub vae_steps: usize,
    /// States drawn from the held-out trajectories for the maps and the numbers (figure 4).
    #[arg(long, default_value_t = 1500)]
    pub states: usize,
    /// Perturbations of each factor (figure 5).
    #[arg(long, default_value_t = 200)]
    pub perturbations: usize,
}

/// Runs `arcrl figures`: figure 4 or 5, whichever the run's environment has.
pub fn run(args: FiguresArgs) -> Result<()> {
    let run = RunDir::new(&args.run_dir);
    let cfg_path = run.config();
    let cfg = config::load(&cfg_path.display().to_string(), &[])
        .with_context(|| format!("reading {}", cfg_path.display()))?;
    match cfg.env.as_str() {
        "nav2d-wall" | "nav2d-rooms" => fig4::figure4(&args, &run, &cfg),
        "wheeled" | "wheeled-rooms" | "ant" | "pusher" => fig5::figure5(&args, &run, &cfg),
        other => {
            bail!("figures are defined for nav2d-wall/rooms (4) and wheeled, ant, pusher (5), not {other}")
        }
    }
}

/// One representation a figure shows: its method and the encoder network with its parameters.
pub struct Encoder<'a> {
    /// Which method learned it.
    pub method: Method,
    /// Its name on the figure (the method, and for the run's φ its version).
    pub name: String,
    /// The encoder network.
    pub net: &'a Mlp,
    /// Its parameters.
    pub params: &'a [f32],
}

impl Encoder<'_> {
    /// Latent width.
    pub fn k(&self) -> usize {
        self.net.output_dim()
    }

    /// Embeds `states` (`n × input_dim`): `n × k`.
    pub fn embed(&self, states: &[f32]) -> Vec<f32> {
        let mut z = vec![0.0; states.len() / self.net.input_dim() * self.net.output_dim()];
        self.net.infer(self.params, states, &mut z, &mut InferScratch::default());
        z
    }
}

/// What a panel is called: the method by its name in the paper.
pub fn method_title(method: Method) -> &'static str {
    match method {
        Method::Arc => "ARC",
        Method::Vae => "VAE",
        Method::Slowness => "slowness",
        Method::Predictive => "predictive model",
        Method::Inverse => "inverse model",
        Method::State => "raw state",
    }
}

/// The representations both figures compare, left to right: the run's φ, a VAE, and the raw
/// state.
pub struct Subjects {
    phi: (Mlp, Vec<f32>),
    /// φ's version (its checkpoint's refit count).
    pub phi_version: u64,
    phi_method: Method,
    vae: (Mlp, Vec<f32>),
    /// Where the VAE comes from: the directory's own `phi-vae` file, or fitted here.
    pub vae_origin: String,
    state: (Mlp, Vec<f32>),
}

impl Subjects {
    /// Loads the run's φ, and its VAE where it has one (a source's, fitted on the source's
    /// dataset at its chosen width and β); without one, fits a VAE on `data` for
    /// `args.vae_steps` steps at the run's `[repr]` settings.
    pub fn load(args: &FiguresArgs, run: &RunDir, cfg: &TrainConfig, data: &Dataset) -> Result<Self> {
        let (net, params, phi_version) =
            load_phi(&run.phi()).with_context(|| format!("{}", run.phi().display()))?;
        let sd = net.input_dim();
        let state_net = phi_network(sd, &ReprConfig { method: Method::State, ..ReprConfig::default() });
        let own_vae = run.phi_of(Method::Vae);
        let (vae, vae_origin) = if cfg.repr.method != Method::Vae && own_vae.exists() {
            let (vae_net, vae_params, _) =
                load_phi(&own_vae).with_context(|| format!("{}", own_vae.display()))?;
            if vae_net.input_dim() != sd {
                bail!("{}: a VAE of {} inputs beside a φ of {sd}", own_vae.display(), vae_net.input_dim());
            }
            eprintln!("arcrl figures: the VAE is {}", own_vae.display());
            ((vae_net, vae_params), own_vae.display().to_string())
        } else {
            let fitted = fit_vae(data, &cfg.repr, args.vae_steps, cfg.seed);
            (
                (fitted.encoder().clone(), fitted.params().to_vec()),
                format!("fitted here, {} steps", args.vae_steps),
            )
        };
        Ok(Self {
            phi: (net, params),
            phi_version,
            phi_method: cfg.repr.method,
            vae,
            vae_origin,
            state: (state_net, identity_params(sd)),
        })
    }

    /// The three encoders, left to right.
    pub fn encoders(&self) -> [Encoder<'_>; 3] {
        let encoder = |method, name: String, net, params| Encoder { method, name, net, params };
        [
            encoder(
                self.phi_method,
                format!("{} (φ v{})", method_title(self.phi_method), self.phi_version),
                &self.phi.0,
                &self.phi.1,
            ),
            encoder(Method::Vae, method_title(Method::Vae).into(), &self.vae.0, &self.vae.1),
            encoder(Method::State, method_title(Method::State).into(), &self.state.0, &self.state.1),
        ]
    }
}

/// Fits a representation on `data` for `steps` Adam steps (in refits of `cfg.steps_per_refit`),
/// calling `on_refit(round, rounds, report)` after each refit; ARC needs the GCP (`policy`).
pub fn fit_offline(
    method: Method,
    data: &Dataset,
    cfg: &ReprConfig,
    policy: Option<methods::PolicyRef>,
    steps: usize,
    seed: u64,
    on_refit: &mut dyn FnMut(usize, usize, &methods::RefitReport),
) -> Box<dyn Representation> {
    let cfg = ReprConfig { method, ..cfg.clone() };
    let mut rng = Rng::new(seed);
    let mut repr = methods::make(data.state_dim, data.act_dim, &cfg, &mut rng);
    let rounds = steps.div_ceil(cfg.steps_per_refit.max(1));
    for r in 0..rounds {
        let rep = repr.refit(data, policy, &mut rng);
        on_refit(r + 1, rounds, &rep);
    }
    repr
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
    let vae = fit_offline(Method::Vae, data, &vae_cfg, None, steps, seed, &mut |_, _, rep| {
        bar.set_message(format!("val loss {:.4}", rep.val_loss));
        bar.inc(1);
    });
    bar.finish();
    vae
}

/// Up to `n` states of the held-out trajectories (the maps show data no method trained on).
pub fn plot_states(data: &Dataset, n: usize, rng: &mut Rng) -> Vec<f32> {
    let split = if data.has(Split::HeldOut) { Split::HeldOut } else { Split::Train };
    data.sample_states(split, n, rng)
}

/// What the run's own records (a source's: those of the run it was made from) say about the GCP
/// and the φ fit that a figure rests on: the mean of the last three evaluations (success, and
/// success on blocked pairs where the environment has walls), and the last refit's held-out fit
/// with the lowest fit of the run's second half (a fit that falls over the run shows there).
pub fn run_summary(run: &RunDir) -> Value {
    let records = arcrl_shared::metrics::read_records(&run.metrics());
    // A source keeps no metrics, but its summary.json holds those of the run it was made from.
    if records.is_empty() {
        let source_summary = std::fs::read_to_string(run.root().join("summary.json"))
            .ok()
            .and_then(|text| serde_json::from_str::<Value>(&text).ok());
        if let Some(made_from) = source_summary.and_then(|mut v| v.get_mut("run").map(Value::take)) {
            return made_from;
        }
    }
    let evals: Vec<_> = records
        .iter()
        .filter(|r| r.is("learner", "iteration") && r.f64("eval_success_rate").is_some())
        .collect();
    let last3 = &evals[evals.len().saturating_sub(3)..];
    let mean = |k: &str| {
        let v: Vec<f64> = last3.iter().filter_map(|r| r.f64(k)).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let refits: Vec<_> = records.iter().filter(|r| r.is("repserver", "refit")).collect();
    let second_half = &refits[refits.len() / 2..];
    let lowest = |k: &str| {
        second_half
            .iter()
            .filter_map(|r| r.f64(k))
            .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))))
    };
    let last = refits.last();
    serde_json::json!({
        "iterations": evals.last().and_then(|r| r.u64("iteration")),
        "env_steps": evals.last().and_then(|r| r.u64("env_steps")),
        "eval_success_last3": mean("eval_success_rate"),
        "eval_blocked_success_last3": mean("eval_blocked_success_rate"),
        "refits": refits.len(),
        "phi_val_fit": last.and_then(|r| r.f64("val_fit")),
        "phi_val_rank_corr": last.and_then(|r| r.f64("val_rank_corr")),
        "phi_val_fit_min_second_half": lowest("val_fit"),
        "phi_val_rank_corr_min_second_half": lowest("val_rank_corr"),
    })
}

/// Writes a figure's numbers as pretty JSON to `plots/<name>`.
fn write_summary(run: &RunDir, name: &str, summary: &Value) -> Result<()> {
    let path = run.plot(name);
    std::fs::write(&path, serde_json::to_string_pretty(summary)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}
