//! `arcrl source <run-dir>`: makes a finished GCP run a source for downstream runs, as model zoos
//! ship checkpoints. By default it follows the paper's protocol: it rolls out the final GCP for
//! 500 fresh trajectories of 100 steps (start and goal drawn as in training, actions sampled),
//! holds out every fifth trajectory, and fits every representation (ARC with D_act of that GCP,
//! and each baseline) once on that same dataset. `--dataset run` instead keeps the φ the run's
//! representation server fitted interleaved and fits the baselines on the run's own sliding
//! dataset. It writes `checkpoints/phi-<method>.safetensors`, and with `--out` a self-contained
//! pretrained source: the config, GCP, every φ and ψ (and with `--with-dataset` the dataset),
//! `summary.json` (evaluation and fit numbers, the budget against the paper's) and `SOURCE.md`
//! (the same in words, with the exact commands that made it).

use crate::analysis::figures::{fit_offline, run_summary};
use anyhow::{bail, Context, Result};
use arcrl_repserver::dataset::{load_run_dataset, Dataset, Split};
use arcrl_repserver::methods::PolicyRef;
use arcrl_repserver::psi::fit_psi;
use arcrl_shared::config::{self, TrainConfig};
use arcrl_shared::env::{make_env, EnvBatch, EnvConfig};
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::nn::Policy;
use arcrl_shared::phi::{load_phi, save_phi, save_psi, save_states};
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{collect, CollectWork, InputMap, RolloutLayout, RolloutView};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// Arguments of `arcrl source`.
#[derive(Args, Debug, Clone)]
pub struct SourceArgs {
    /// A finished GCP run directory (config.toml, checkpoints/policy.safetensors and phi.safetensors,
    /// repr/dataset.safetensors).
    pub run_dir: PathBuf,
    /// Write a self-contained source here (e.g. deploy/pretrained/nav2d-wall); without it the
    /// baselines are written into the run directory itself.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Representations to fit, comma-separated (`state` needs no fit). Unset: the run's own
    /// method and every baseline (vae, slowness, predictive, inverse); with `--dataset run` the
    /// run's own φ is kept as its server fitted it.
    #[arg(long, value_delimiter = ',')]
    pub methods: Option<Vec<String>>,
    /// Adam steps of each baseline fit.
    #[arg(long, default_value_t = 3000)]
    pub steps: usize,
    /// Samples per Adam step of the baseline fits (as `arcrl figures` fits its VAE).
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Also copy the run's dataset (`repr/dataset.safetensors`, 0.4–2 MB) into the source, so
    /// baselines can be refitted from it; downstream runs do not need it.
    #[arg(long)]
    pub with_dataset: bool,
    /// Which data every representation is fitted on: `fresh` (the paper's: 500 new trajectories
    /// × 100 steps of the final GCP) or `run` (the run's own dataset, keeping its server's φ).
    #[arg(long, value_enum, default_value_t = DatasetChoice::Fresh)]
    pub dataset: DatasetChoice,
    /// A `[repr]` setting of the fits, `repr.KEY=VALUE` for every method or `METHOD:repr.KEY=VALUE`
    /// for one (repeatable; e.g. `repr.latent_dim=3`, `vae:repr.vae_beta=4`): the appendix's
    /// sweeps of φ's width and of each objective's weights, on one dataset. Each φ file has its
    /// own width; downstream runs take it from the file. Only with `--dataset fresh`.
    #[arg(long = "set", value_name = "[METHOD:]repr.KEY=VALUE")]
    pub sets: Vec<String>,
    /// A Markdown file appended to `SOURCE.md` under "How its settings were chosen" (e.g. the
    /// report of the sweep that chose each `--set`).
    #[arg(long)]
    pub notes: Option<PathBuf>,
    /// Seed of the fresh dataset and of every fit, in place of the run's own `seed`: one seed
    /// gives the same source bytes, several seeds show how much a source varies with its data
    /// and fits on one GCP. Only with `--dataset fresh`.
    #[arg(long)]
    pub seed: Option<u64>,
}

/// What `arcrl source` fits its representations on.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetChoice {
    /// The paper's protocol: fresh rollouts of the final GCP, every φ fitted on them.
    Fresh,
    /// The run's own sliding dataset; the run's φ is kept as its server fitted it.
    Run,
}

/// Trajectories of the paper's representation dataset ("500 trajectories each of length 100").
pub const FRESH_TRAJECTORIES: usize = 500;
/// Steps of each of them.
pub const FRESH_STEPS: usize = 100;
/// Seeds the fresh dataset's environments and action noise apart from training and evaluation.
const FRESH_SEED_SALT: u64 = 0x0da7_a5e7;

/// The paper's representation dataset for the run `cfg` with its final GCP: [`FRESH_TRAJECTORIES`]
/// episodes of [`FRESH_STEPS`] steps, start and goal drawn exactly as in training, actions sampled
/// from the policy, every `1 / holdout`-th trajectory (20 %) held out. Drawn from `cfg.seed`
/// alone, so one run and seed give the same dataset every time.
pub fn fresh_dataset(cfg: &TrainConfig, gcp: &Policy, params: &[f32]) -> Result<Dataset> {
    let env_config = EnvConfig { horizon: Some(FRESH_STEPS), ..cfg.env_config.clone() };
    let seed = cfg.seed ^ FRESH_SEED_SALT;
    let mut envs = EnvBatch::new(FRESH_TRAJECTORIES, seed, || make_env(&cfg.env, &env_config))?;
    let mut rng = Rng::stream(seed, u64::MAX);
    let layout = RolloutLayout::for_spec(envs.spec(), envs.len());
    let mut buf = vec![0.0; layout.len()];
    let inputs = InputMap::StateGoal;
    collect(&mut envs, gcp, params, inputs, false, &mut rng, &mut CollectWork::default(), &mut buf)?;
    let view = RolloutView::new(layout, 0, &buf).map_err(anyhow::Error::msg)?;
    let repr = ReprConfig { dataset_trajectories: FRESH_TRAJECTORIES, ..cfg.repr.clone() };
    let mut data = Dataset::new(layout.state_dim, layout.act_dim, &repr);
    data.ingest(&view);
    Ok(data)
}

/// The baselines a source fits beside the run's own representation (appendix "Benchmark
/// Representations").
const BASELINES: [Method; 4] = [Method::Vae, Method::Slowness, Method::Predictive, Method::Inverse];

/// The `--set` settings of `arcrl source`: `repr.KEY=VALUE` for every fit, `METHOD:repr.KEY=VALUE`
/// for one method's.
#[derive(Debug, Default)]
struct FitSettings {
    common: Vec<String>,
    per_method: Vec<(Method, String)>,
}

impl FitSettings {
    fn parse(sets: &[String]) -> Result<Self> {
        let mut parsed = Self::default();
        for set in sets {
            let (method, setting) = match set.split_once(':') {
                Some((m, rest)) if !m.contains('=') => {
                    (Some(Method::parse(m.trim()).map_err(anyhow::Error::msg)?), rest)
                }
                _ => (None, set.as_str()),
            };
            let key = setting.split_once('=').map(|(k, _)| k.trim()).unwrap_or("");
            if !key.starts_with("repr.") || key == "repr.method" || key == "repr.enabled" {
                bail!(
                    "--set {set}: a source's fits take `[repr]` settings (e.g. repr.latent_dim=3, \
                     vae:repr.vae_beta=4); `{key}` would change the dataset or the method, not the fit"
                );
            }
            match method {
                Some(m) => parsed.per_method.push((m, setting.to_string())),
                None => parsed.common.push(setting.to_string()),
            }
        }
        Ok(parsed)
    }

    /// A per-method setting must name a method that is fitted.
    fn check_methods(&self, methods: &[Method]) -> Result<()> {
        if let Some((m, s)) = self.per_method.iter().find(|(m, _)| !methods.contains(m)) {
            bail!("--set {}:{s}: `{}` is not among the methods fitted ({:?})", m.name(), m.name(), methods);
        }
        Ok(())
    }

    /// The overrides of one method's fit (the common ones first), or of the source's config.
    fn of(&self, method: Option<Method>) -> Vec<String> {
        let own = self.per_method.iter().filter(|(m, _)| Some(*m) == method).map(|(_, s)| s.clone());
        self.common.iter().cloned().chain(own).collect()
    }
}

/// One line a fitted φ in `SOURCE.md`: its width, its settings and its held-out loss.
fn fit_lines(fits: &Value) -> String {
    let Some(fits) = fits.as_object() else { return String::new() };
    fits.iter()
        .filter(|(name, _)| *name != "psi")
        .map(|(name, fit)| {
            let settings: Vec<&str> =
                fit["settings"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
            format!(
                "\n  - {name}: width {}, {}held-out loss {:.4}",
                fit["latent_dim"],
                if settings.is_empty() { String::new() } else { format!("{}, ", settings.join(", ")) },
                fit["val_loss"].as_f64().unwrap_or(f64::NAN)
            )
        })
        .collect()
}

/// The paper's GCP budget for an environment: (iterations, trajectories per iteration, steps).
fn paper_budget(env: &str) -> Option<(u64, u64, u64)> {
    match env {
        "nav2d-wall" | "nav2d-rooms" => Some((200, 100, 50)),
        "wheeled" | "wheeled-rooms" => Some((1000, 200, 100)),
        "ant" => Some((2000, 250, 200)),
        "pusher" => Some((2000, 500, 100)),
        _ => None,
    }
}

/// Runs `arcrl source`.
pub fn run(args: SourceArgs) -> Result<()> {
    let run = RunDir::new(&args.run_dir);
    let cfg_path = run.config();
    let seed_set: Vec<String> = args.seed.map(|s| format!("seed={s}")).into_iter().collect();
    let cfg = config::load(&cfg_path.display().to_string(), &seed_set).with_context(|| {
        format!("{}: not a run directory (reading its config.toml)", args.run_dir.display())
    })?;
    let fresh = args.dataset == DatasetChoice::Fresh;
    if !fresh && args.seed.is_some() {
        bail!("--seed draws a new fresh dataset; `--dataset run` keeps the run's own");
    }
    if fresh && args.out.is_none() {
        bail!(
            "fitting every φ on fresh data writes a new source: give it --out <dir> (or `--dataset run` \
             to fit the baselines into the run beside its server's φ)"
        );
    }
    if !fresh && !args.sets.is_empty() {
        bail!("--set refits φ on the paper's fresh dataset; it does not go with `--dataset run`");
    }
    let sets = FitSettings::parse(&args.sets)?;
    // Read before the fits, so that a wrong path fails at once rather than after them.
    let notes = match &args.notes {
        Some(path) => {
            Some(std::fs::read_to_string(path).with_context(|| format!("--notes {}", path.display()))?)
        }
        None => None,
    };
    let mut methods: Vec<Method> = match &args.methods {
        Some(list) => {
            list.iter().map(|m| Method::parse(m.trim()).map_err(anyhow::Error::msg)).collect::<Result<_>>()?
        }
        // With fresh data the run's own method is fitted too, on the same dataset as the rest.
        None => fresh.then_some(cfg.repr.method).into_iter().chain(BASELINES).collect(),
    };
    let mut seen = Vec::new();
    methods.retain(|m| {
        let new = !seen.contains(m);
        seen.push(*m);
        new
    });
    sets.check_methods(&methods)?;
    let needed = if fresh { vec![run.policy()] } else { vec![run.policy(), run.phi(), run.dataset()] };
    for needed in needed {
        if !needed.exists() {
            bail!("{}: {} is missing; is the run finished?", args.run_dir.display(), needed.display());
        }
    }
    if fresh && cfg.policy_input != arcrl_shared::config::PolicyInput::StateGoal {
        bail!(
            "{}: a source is made from a goal-conditioned policy (policy_input = \"state-goal\"); \
             this run's policy sees {:?}",
            args.run_dir.display(),
            cfg.policy_input
        );
    }
    let config_of = |method: Option<Method>| -> Result<TrainConfig> {
        let overrides = [seed_set.clone(), sets.of(method)].concat();
        config::load(&cfg_path.display().to_string(), &overrides)
            .with_context(|| format!("--set {}", sets.of(method).join(" --set ")))
    };
    let out_cfg = config_of(None)?;
    let out = RunDir::new(args.out.clone().unwrap_or_else(|| args.run_dir.clone()));
    std::fs::create_dir_all(out.checkpoints())?;
    if args.with_dataset {
        std::fs::create_dir_all(out.repr())?;
    }
    let (gcp, gcp_params, gcp_iterations) = load_policy(&run.policy())
        .with_context(|| format!("reading the run's GCP {}", run.policy().display()))?;
    let data = if fresh {
        eprintln!(
            "arcrl source: rolling out the GCP for {FRESH_TRAJECTORIES} fresh trajectories × {FRESH_STEPS} steps"
        );
        fresh_dataset(&cfg, &gcp, &gcp_params)?
    } else {
        load_run_dataset(run.root(), &cfg)?
    };
    let mut fits = serde_json::Map::new();
    let fitted_here = |m: &Method| *m != Method::State && (fresh || *m != cfg.repr.method);
    for method in methods.into_iter().filter(fitted_here) {
        let repr = ReprConfig { pairs_per_step: args.batch, ..config_of(Some(method))?.repr };
        let bar = indicatif::ProgressBar::new(args.steps.div_ceil(repr.steps_per_refit.max(1)) as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "fitting {:<10} {{bar:40}} {{pos}}/{{len}} refits {{msg}} [{{elapsed}}<{{eta}}]",
                method.name()
            ))
            .expect("a valid template"),
        );
        let mut last = None;
        let policy = (method == Method::Arc).then_some(PolicyRef { policy: &gcp, params: &gcp_params });
        let seed = cfg.seed ^ 0x50c;
        let fitted = fit_offline(method, &data, &repr, policy, args.steps, seed, &mut |_, _, rep| {
            bar.set_message(format!("val loss {:.4}", rep.val_loss));
            bar.inc(1);
            last = Some(*rep);
        });
        bar.finish();
        if let Some(i) = fitted.params().iter().position(|x| !x.is_finite()) {
            bail!("the {} fit produced a non-finite parameter ({i}); nothing written", method.name());
        }
        let path = if method == cfg.repr.method { out.phi() } else { out.phi_of(method) };
        save_phi(&path, fitted.encoder(), fitted.params(), args.steps as u64)
            .with_context(|| format!("writing {}", path.display()))?;
        let rep = last.expect("at least one refit");
        fits.insert(
            method.name().into(),
            json!({"steps": args.steps, "train_loss": rep.train_loss, "val_loss": rep.val_loss,
                "latent_dim": repr.latent_dim, "settings": sets.of(Some(method))}),
        );
        eprintln!("arcrl source: wrote {}", path.display());
    }
    if out.root() != run.root() {
        let mut files = vec![(run.policy(), out.policy())];
        if fresh {
            std::fs::write(out.config(), toml::to_string(&out_cfg)?)?;
        } else {
            files.extend([(run.config(), out.config()), (run.phi(), out.phi())]);
        }
        if args.with_dataset && fresh {
            arcrl_repserver::dataset::save(&data, &out.dataset())
                .with_context(|| format!("writing {}", out.dataset().display()))?;
        } else if args.with_dataset {
            files.push((run.dataset(), out.dataset()));
        }
        for (from, to) in files {
            std::fs::copy(&from, &to)
                .with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
        }
    }
    // After the copies: every φ of the source is in `out` now, the run's own included.
    fits.insert("psi".into(), fit_decoders(&out, &out_cfg, &data)?);
    if out.root() != run.root() {
        let mut summary = summary(&out_cfg, &run, fits, gcp_iterations);
        summary["latent_dim"] = json!(out_cfg.repr.latent_dim);
        summary["dataset"] = json!({
            "protocol": if fresh { "fresh" } else { "run" },
            "train_trajectories": data.train.len(),
            "held_out_trajectories": data.held_out.len(),
            "steps": data.train.front().map(|t| t.steps(data.act_dim)),
        });
        std::fs::write(out.root().join("summary.json"), serde_json::to_string_pretty(&summary)? + "\n")?;
        let mut page = source_page(&cfg, &summary, &args);
        if let Some(text) = &notes {
            page.push_str(&format!("\n## How its settings were chosen\n\n{}\n", text.trim_end()));
        }
        std::fs::write(out.root().join("SOURCE.md"), page)?;
        eprintln!("arcrl source: wrote the pretrained source {}", out.root().display());
    }
    Ok(())
}

/// States kept in a source for the hierarchical runs (k-means, ψ's checks): at most this many.
const SOURCE_STATES: usize = 4096;
/// Adam steps of each ψ fit, on minibatches of 256 states.
const PSI_STEPS: usize = 3000;

/// Fits ψ for every φ in `out` (the run's own and each baseline, all already written there) on the
/// dataset's training states, writes them beside their φ, and keeps a sample of the states
/// (`repr/states.safetensors`); returns each ψ's held-out reconstruction error.
fn fit_decoders(out: &RunDir, cfg: &TrainConfig, data: &Dataset) -> Result<Value> {
    let sd = data.state_dim;
    let train = data.all_states(Split::Train);
    let held_out = data.all_states(Split::HeldOut);
    let mut rng = arcrl_shared::rng::Rng::new(cfg.seed ^ 0x951);
    let n = train.len() / sd;
    let keep: Vec<f32> = (0..SOURCE_STATES.min(n))
        .flat_map(|_| {
            let i = rng.below(n);
            train[i * sd..(i + 1) * sd].to_vec()
        })
        .collect();
    std::fs::create_dir_all(out.repr())?;
    save_states(&out.states(), &keep, sd).with_context(|| format!("writing {}", out.states().display()))?;
    let mut report = serde_json::Map::new();
    for method in Method::ALL.into_iter().filter(|m| *m != Method::State) {
        let (phi_path, psi_path) = if method == cfg.repr.method {
            (out.phi(), out.psi())
        } else {
            (out.phi_of(method), out.psi_of(method))
        };
        if !phi_path.exists() {
            continue;
        }
        let (net, params, version) =
            load_phi(&phi_path).with_context(|| format!("reading {}", phi_path.display()))?;
        let repr = ReprConfig { method, ..cfg.repr.clone() };
        let psi = fit_psi((&net, &params), &repr, None, &train, &held_out, PSI_STEPS, 256, &mut rng);
        save_psi(&psi_path, &psi.net, &psi.params, version)
            .with_context(|| format!("writing {}", psi_path.display()))?;
        eprintln!(
            "arcrl source: ψ for {} (held-out ‖ψ(φ(s)) − s‖ {:.4}) → {}",
            method.name(),
            psi.report.val_error,
            psi_path.display()
        );
        report.insert(method.name().into(), serde_json::to_value(psi.report)?);
    }
    Ok(Value::Object(report))
}

/// The numbers a source is judged by: the run's own summary, the baselines' fits, the budget the
/// GCP was trained for (its checkpoint's version: a run stopped early counts what it did).
fn summary(
    cfg: &TrainConfig,
    run: &RunDir,
    fits: serde_json::Map<String, Value>,
    gcp_iterations: u64,
) -> Value {
    let horizon =
        arcrl_shared::env::make_env(&cfg.env, &cfg.env_config).map(|e| e.spec().horizon).unwrap_or(0);
    let iterations = if gcp_iterations > 0 { gcp_iterations } else { cfg.iterations as u64 };
    let steps = iterations * cfg.trajectories_per_iteration as u64 * horizon as u64;
    let paper = paper_budget(&cfg.env).map(|(i, t, h)| {
        json!({"iterations": i, "trajectories_per_iteration": t,
        "horizon": h, "env_steps": i * t * h})
    });
    json!({
        "env": cfg.env, "seed": cfg.seed, "representation": cfg.repr.method.name(),
        "budget": {"iterations": iterations, "trajectories_per_iteration": cfg.trajectories_per_iteration,
            "horizon": horizon, "env_steps": steps},
        "paper_budget": paper,
        "run": run_summary(run),
        "baselines": fits,
    })
}

/// `SOURCE.md`: what the source is, how it was made, how well it does.
fn source_page(cfg: &TrainConfig, summary: &Value, args: &SourceArgs) -> String {
    let command: Vec<String> = std::iter::once("arcrl".to_string()).chain(std::env::args().skip(1)).collect();
    let fmt = |v: &Value| v.as_f64().map(|x| format!("{x:.3}")).unwrap_or_else(|| "n/a".into());
    let run = &summary["run"];
    let b = &summary["budget"];
    let paper = &summary["paper_budget"];
    format!(
        "# Pretrained source: {env}\n\n\
         A goal-conditioned policy (GCP) and its {repr} representation φ, with baselines fitted on the same\n\
         dataset, for downstream runs: `arcrl up <preset> --phi-from {out}`.\n\n\
         - GCP: `checkpoints/policy.safetensors`; φ: `checkpoints/phi.safetensors`; baselines:\n  \
           `checkpoints/phi-<method>.safetensors` ({steps} Adam steps each on one dataset); each φ's\n  \
           decoder ψ beside it (`psi.safetensors`, `psi-<method>.safetensors`); a sample of the dataset's\n  \
           states for k-means (`repr/states.safetensors`).\n\
         - Resolved config: `config.toml` (seed {seed}). Numbers: `summary.json`.\n\n\
         ## Budget\n\n\
         {it} iterations × {traj} trajectories × {h} steps = {es} environment steps; the paper: {pit} × {ptraj} × {ph} = {pes}.\n\n\
         ## How well it does (mean of the last three evaluations of the run)\n\n\
         - deterministic success on uniform start/goal pairs: {succ}\n\
         - on pairs a wall blocks: {blocked}\n\
         - {phi_line}\n\n\
         ## Made with\n\n\
         ```\n\
         {up}\n\
         {cmd}\n\
         ```\n",
        env = cfg.env,
        repr = cfg.repr.method.name(),
        out = args.out.as_deref().map(Path::display).map(|d| d.to_string()).unwrap_or_default(),
        steps = args.steps,
        seed = cfg.seed,
        it = b["iterations"],
        traj = b["trajectories_per_iteration"],
        h = b["horizon"],
        es = b["env_steps"],
        pit = paper["iterations"],
        ptraj = paper["trajectories_per_iteration"],
        ph = paper["horizon"],
        pes = paper["env_steps"],
        succ = fmt(&run["eval_success_last3"]),
        blocked = fmt(&run["eval_blocked_success_last3"]),
        phi_line = if summary["dataset"]["protocol"] == "fresh" {
            format!(
                "every φ fitted once on {} fresh trajectories of the final GCP ({} steps each, start and goal \
                 as in training, sampled actions; another {} held out): {} Adam steps each; per φ its width, \
                 settings and held-out loss:{}",
                summary["dataset"]["train_trajectories"],
                summary["dataset"]["steps"],
                summary["dataset"]["held_out_trajectories"],
                args.steps,
                fit_lines(&summary["baselines"]),
            )
        } else {
            format!(
                "φ's held-out fit at the last refit: R² {}, rank correlation {}",
                fmt(&run["phi_val_fit"]),
                fmt(&run["phi_val_rank_corr"])
            )
        },
        cmd = command.join(" "),
        up = up_command(cfg, &args.run_dir),
    )
}

/// The `arcrl up` that reproduces the run: its preset with a `--set` for every setting of the
/// run's config that differs from the preset's (the run's own iceoryx2 prefix left out).
fn up_command(cfg: &TrainConfig, run_dir: &Path) -> String {
    let mut cmd = format!("arcrl up {} --run-dir {}", cfg.env, run_dir.display());
    let Ok(preset) = config::load(&cfg.env, &[]) else { return cmd };
    let (Ok(a), Ok(b)) = (toml::Value::try_from(&preset), toml::Value::try_from(cfg)) else { return cmd };
    let (mut before, mut after) = (vec![], vec![]);
    flatten("", &a, &mut before);
    flatten("", &b, &mut after);
    for (key, value) in after {
        let unchanged = before.iter().any(|(k, v)| *k == key && *v == value);
        if !unchanged && key != "pipeline.prefix" {
            let text = value.to_string();
            let quoted = if text.contains('"') { format!("'{key}={text}'") } else { format!("{key}={text}") };
            cmd.push_str(&format!(" --set {quoted}"));
        }
    }
    cmd
}

/// Every leaf of a TOML value as (dotted key, value), in order.
fn flatten(prefix: &str, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                flatten(&key, v, out);
            }
        }
        leaf => out.push((prefix.to_string(), leaf.clone())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run directory holding only what a finished GCP run leaves for `arcrl source`: its config
    /// and an (untrained) GCP.
    fn gcp_run(dir: &Path) -> TrainConfig {
        let cfg = config::load("nav2d-wall", &["seed=3".into()]).unwrap();
        let run = RunDir::new(dir);
        std::fs::create_dir_all(run.checkpoints()).unwrap();
        std::fs::write(run.config(), toml::to_string(&cfg).unwrap()).unwrap();
        let learner = arcrl_learner::update::Learner::new(cfg.clone()).unwrap();
        arcrl_shared::nn::checkpoint::save_policy(&run.policy(), &learner.policy, &learner.params, 0)
            .unwrap();
        cfg
    }

    #[test]
    fn the_fresh_dataset_is_the_papers_and_one_seed_gives_the_same_source_bytes() {
        let tmp = tempfile::tempdir().unwrap();
        let run_dir = tmp.path().join("run");
        let cfg = gcp_run(&run_dir);
        let (gcp, params, _) = load_policy(&RunDir::new(&run_dir).policy()).unwrap();
        let data = fresh_dataset(&cfg, &gcp, &params).unwrap();
        // 500 trajectories × 100 steps, every fifth held out whole.
        assert_eq!((data.train.len(), data.held_out.len()), (400, 100));
        for t in data.train.iter().chain(&data.held_out) {
            assert_eq!(t.steps(data.act_dim), FRESH_STEPS);
            assert_eq!(t.states.len(), (FRESH_STEPS + 1) * data.state_dim);
        }
        let starts: Vec<&[f32]> = data.train.iter().map(|t| &t.states[..data.state_dim]).collect();
        assert!(starts.windows(2).any(|w| w[0] != w[1]), "starts are drawn, not fixed");
        let made = |name: &str, seed: Option<u64>| {
            let out = tmp.path().join(name);
            let args = SourceArgs {
                run_dir: run_dir.clone(),
                out: Some(out.clone()),
                methods: Some(vec!["arc".into(), "vae".into(), "inverse".into()]),
                steps: 20,
                batch: 64,
                with_dataset: true,
                dataset: DatasetChoice::Fresh,
                sets: vec!["vae:repr.latent_dim=3".into()],
                notes: None,
                seed,
            };
            run(args).unwrap();
            let mut files: Vec<(String, Vec<u8>)> = ["checkpoints", "repr"]
                .iter()
                .flat_map(|d| std::fs::read_dir(out.join(d)).unwrap())
                .map(|e| e.unwrap().path())
                .map(|p| (p.file_name().unwrap().to_string_lossy().to_string(), std::fs::read(&p).unwrap()))
                .collect();
            files.sort();
            files
        };
        let (first, second) = (made("a", None), made("b", None));
        let names: Vec<&str> = first.iter().map(|(n, _)| n.as_str()).collect();
        for expected in
            ["phi.safetensors", "phi-vae.safetensors", "phi-inverse.safetensors", "psi.safetensors"]
        {
            assert!(names.contains(&expected), "{expected} missing from {names:?}");
        }
        for ((name, a), (_, b)) in first.iter().zip(&second) {
            assert!(a == b, "{name} differs between two sources of one run and seed");
        }
        // Another --seed draws another dataset and other fits of the same GCP.
        let other_seed = made("c", Some(cfg.seed + 1));
        let bytes_of = |files: &[(String, Vec<u8>)], name: &str| {
            files.iter().find(|(n, _)| n == name).map(|(_, b)| b.clone()).unwrap()
        };
        for name in ["phi.safetensors", "phi-vae.safetensors", "dataset.safetensors"] {
            assert!(bytes_of(&first, name) != bytes_of(&other_seed, name), "{name} ignores --seed");
        }
        // A per-method width is that φ file's own; the others keep the run's.
        let width =
            |file: &str| load_phi(&tmp.path().join("a/checkpoints").join(file)).unwrap().0.output_dim();
        assert_eq!((width("phi.safetensors"), width("phi-vae.safetensors")), (2, 3));
        assert_eq!(width("phi-inverse.safetensors"), 2);
        let refused = |sets: &[&str], methods: Option<Vec<String>>| {
            run(SourceArgs {
                run_dir: run_dir.clone(),
                out: Some(tmp.path().join("refused")),
                methods,
                steps: 1,
                batch: 8,
                with_dataset: false,
                dataset: DatasetChoice::Fresh,
                sets: sets.iter().map(|s| s.to_string()).collect(),
                notes: None,
                seed: None,
            })
            .unwrap_err()
            .to_string()
        };
        let e = refused(&["env_config.region=3"], None);
        assert!(e.contains("env_config.region") && e.contains("[repr]"), "{e}");
        let e = refused(&["slowness:repr.vae_beta=4"], Some(vec!["vae".into()]));
        assert!(e.contains("`slowness` is not among the methods fitted"), "{e}");
        let e = refused(&["repr.latent_dim=0"], Some(vec!["vae".into()]));
        assert!(e.contains("repr.latent_dim"), "{e}");
        // Without --out the paper's protocol has nowhere to put its φ.
        let e = run(SourceArgs {
            run_dir: run_dir.clone(),
            out: None,
            methods: None,
            steps: 1,
            batch: 8,
            with_dataset: false,
            dataset: DatasetChoice::Fresh,
            sets: vec![],
            notes: None,
            seed: None,
        })
        .unwrap_err();
        assert!(e.to_string().contains("--out"), "{e}");
    }

    #[test]
    fn the_up_command_names_every_setting_that_differs_from_the_preset() {
        let sets: Vec<String> = [
            "iterations=150",
            "repr.enabled=true",
            "repr.dact_target=\"sqrt\"",
            "pipeline.prefix=\"arcrl9_\"",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let cfg = config::load("wheeled", &sets).unwrap();
        let cmd = up_command(&cfg, Path::new("runs/x"));
        assert_eq!(
            cmd,
            "arcrl up wheeled --run-dir runs/x --set iterations=150 --set 'repr.dact_target=\"sqrt\"' --set repr.enabled=true"
        );
        assert_eq!(
            up_command(&config::load("wheeled", &[]).unwrap(), Path::new("r")),
            "arcrl up wheeled --run-dir r"
        );
    }
}
