//! Downstream runs (`arcrl up <preset> --phi-from <source>`): what a run takes from its source
//! before any process starts.
//!
//! The source is a GCP run directory or a pretrained source written by `arcrl source` (the same
//! layout). [`prepare`] checks it against the downstream task, copies the chosen φ into the run's
//! `checkpoints/phi.safetensors` (served frozen by the run's representation server) and the GCP
//! into `checkpoints/initial_policy.safetensors` (the learner's start), and rewrites the run's
//! config so that every process rebuilds the same networks: the source's `[repr]` (with the chosen
//! method, serve-only) and its policy widths. The run directory then holds everything it used, so
//! it can be resumed or inspected without the source.

pub mod embed;
pub mod source;

use anyhow::{bail, Context, Result};
use arcrl_shared::config::{self, PolicyInput, ShapingWith, TrainConfig};
use arcrl_shared::env::commanded::{
    ActionScale, CommanderSpec, PrincipalFrame, Scheme, COMMANDER_GCP, COMMANDER_JSON, COMMANDER_PSI,
};
use arcrl_shared::env::{make_env, EnvConfig, EnvSpec};
use arcrl_shared::kmeans::kmeans;
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::nn::{Mlp, MlpWork};
use arcrl_shared::phi::{load_phi, load_psi, load_states};
use arcrl_shared::repr::{phi_network, Method, ReprConfig};
use arcrl_shared::run_dir::RunDir;
use std::path::{Path, PathBuf};

/// Where relative source paths (the presets' `deploy/pretrained/<name>`) are looked up after the
/// working directory: `$ARCRL_ROOT`, then the nearest ancestor of the executable's directory that
/// holds `deploy/pretrained` (a build's `target/<profile>/arcrl` finds its own checkout).
pub fn source_roots() -> Vec<PathBuf> {
    let mut roots: Vec<PathBuf> = std::env::var_os("ARCRL_ROOT").map(PathBuf::from).into_iter().collect();
    if let Ok(exe) = std::env::current_exe() {
        if let Some(root) = exe.ancestors().skip(1).find(|d| d.join("deploy/pretrained").is_dir()) {
            roots.push(root.to_path_buf());
        }
    }
    roots
}

/// `path` as given when it exists from the working directory; else, for a relative path, the
/// same path under the first of [`source_roots`] that has it (so presets can name shipped sources).
pub fn locate_source(path: &str) -> Result<PathBuf> {
    let p = PathBuf::from(path);
    if p.is_dir() {
        return Ok(p);
    }
    if p.is_relative() {
        if let Some(shipped) = source_roots().into_iter().map(|r| r.join(&p)).find(|d| d.is_dir()) {
            return Ok(shipped);
        }
    }
    bail!(
        "--phi-from {path}: no such directory (a GCP run directory or a pretrained source); relative \
         paths are also looked up under $ARCRL_ROOT and the checkout the arcrl executable was built in \
         (for an installed arcrl, set ARCRL_ROOT to the repository)"
    )
}

/// Which φ file of `source` holds `method`: the server's own φ when the source fitted that
/// method, else the baseline `arcrl source` fitted on its dataset; None for the raw state.
fn phi_file(source: &RunDir, source_cfg: &TrainConfig, method: Method) -> Result<Option<PathBuf>> {
    if method == Method::State {
        return Ok(None);
    }
    let own = source.phi();
    if source_cfg.repr.method == method && own.exists() {
        return Ok(Some(own));
    }
    let baseline = source.phi_of(method);
    if baseline.exists() {
        return Ok(Some(baseline));
    }
    bail!(
        "{} has no φ for `{}` (neither its server's {} nor {}); fit it with `arcrl source {} --methods {}`",
        source.root().display(),
        method.name(),
        own.display(),
        baseline.display(),
        source.root().display(),
        method.name()
    )
}

/// Checks `cfg`'s source, copies what the run uses into `run_dir`, and returns the run's config.
pub fn prepare(mut cfg: TrainConfig, run_dir: &Path) -> Result<TrainConfig> {
    let source_path = locate_source(&cfg.downstream.phi_from)?;
    let source = RunDir::new(&source_path);
    let source_cfg_path = source.config();
    if !source_cfg_path.exists() {
        bail!(
            "--phi-from {}: no config.toml there; is it a run directory or a pretrained source?",
            source_path.display()
        );
    }
    let source_cfg = config::load(&source_cfg_path.display().to_string(), &[])
        .with_context(|| format!("the source's config {}", source_cfg_path.display()))?;
    // What the source's networks read: the state of the task's base environment (a sequence task
    // appends a one-hot of its checkpoint; reach-while-avoid keeps the base's state).
    let base_config = EnvConfig { task: None, commander: None, ..cfg.env_config.clone() };
    let spec = make_env(&cfg.env, &base_config)?.spec().clone();
    let source_spec = make_env(&source_cfg.env, &source_cfg.env_config)?.spec().clone();
    // Another environment of the same dimensions (nav2d-wall for nav2d-rooms, wheeled for
    // wheeled-rooms) would run, with a φ and a GCP that never saw its walls.
    let same_dims = (spec.state_dim, spec.action_dim) == (source_spec.state_dim, source_spec.action_dim);
    if source_cfg.env != cfg.env || !same_dims {
        bail!(
            "--phi-from {}: its GCP was trained on {} (state {}, action {}); this run's task {} has state {}, \
             action {}: a source must come from the task's own environment",
            source_path.display(),
            source_cfg.env,
            source_spec.state_dim,
            source_spec.action_dim,
            spec.name,
            spec.state_dim,
            spec.action_dim
        );
    }
    let dir = RunDir::new(run_dir);
    std::fs::create_dir_all(dir.checkpoints())?;

    let method = cfg.downstream.representation;
    if cfg.downstream.follow && method != source_cfg.repr.method {
        bail!(
            "downstream.follow: {} serves `{}` live; `{}` was fitted offline and has no live versions to follow",
            source_path.display(),
            source_cfg.repr.method.name(),
            method.name()
        );
    }
    if cfg.downstream.follow && !source_cfg.repr.enabled {
        bail!("downstream.follow: {} has no representation server to follow", source_path.display());
    }
    let shapes_with_phi = cfg.shaping.alpha > 0.0 && cfg.shaping.with == ShapingWith::Phi;
    let serves_phi = shapes_with_phi || cfg.policy_input == PolicyInput::Phi;
    cfg.repr = ReprConfig { enabled: serves_phi, serve_only: serves_phi, method, ..source_cfg.repr.clone() };
    if serves_phi {
        if let Some(file) = phi_file(&source, &source_cfg, method)? {
            let (net, _, version) = load_phi(&file).with_context(|| format!("reading {}", file.display()))?;
            if net.input_dim() != spec.state_dim {
                bail!(
                    "{}: this φ takes states of dimension {}, but {} has states of dimension {}",
                    file.display(),
                    net.input_dim(),
                    spec.name,
                    spec.state_dim
                );
            }
            // Each φ file has its own width (a source's sweep chooses it per method); the run's
            // processes rebuild φ from the config, so it records the file's.
            cfg.repr.latent_dim = net.output_dim();
            let expected = phi_network(spec.state_dim, &cfg.repr);
            if net != expected {
                bail!(
                    "{}: φ has layers {:?}, the source's config describes {:?}",
                    file.display(),
                    net.sizes,
                    expected.sizes
                );
            }
            copy(&file, &dir.phi())?;
            eprintln!("arcrl up: serving {} φ v{version} from {}", method.name(), file.display());
        }
    }
    if cfg.downstream.init_policy {
        let policy = source.policy();
        let (p, _, version) =
            load_policy(&policy).with_context(|| format!("the source's GCP {}", policy.display()))?;
        if !p.is_gaussian() {
            bail!(
                "{}: the source's policy is categorical ({:?}); a downstream run starts from a Gaussian GCP",
                policy.display(),
                p.head
            );
        }
        if p.mean.input_dim() != spec.state_dim + spec.goal_dim {
            bail!(
                "{}: the GCP takes inputs of dimension {}, {} gives state + goal = {}",
                policy.display(),
                p.mean.input_dim(),
                spec.name,
                spec.state_dim + spec.goal_dim
            );
        }
        cfg.policy_hidden = source_cfg.policy_hidden.clone();
        copy(&policy, &dir.initial_policy())?;
        eprintln!("arcrl up: starting from the source's GCP v{version} ({})", policy.display());
    }
    if cfg.hrl.scheme != Scheme::Flat {
        write_commander(&mut cfg, &source, &source_cfg, &spec, &dir)?;
    }
    // The resolved source, so the run's config says exactly where its φ came from.
    cfg.downstream.phi_from = std::fs::canonicalize(&source_path)?.display().to_string();
    Ok(cfg)
}

/// φ and ψ of a representation, with the file ψ came from.
struct LatentMaps {
    phi: (Mlp, Vec<f32>),
    psi: (Mlp, Vec<f32>),
    psi_path: PathBuf,
}

/// Builds the run's commander (`checkpoints/commander`) from the source: its GCP, and the goal map
/// of `hrl.scheme` for `downstream.representation` (ψ and the latent box; k-means clusters of the
/// source's states in latent space with each member's decoded latent; or the state box), and
/// points the run's environments at it.
fn write_commander(
    cfg: &mut TrainConfig,
    source: &RunDir,
    source_cfg: &TrainConfig,
    spec: &EnvSpec,
    dir: &RunDir,
) -> Result<()> {
    let scheme = cfg.hrl.scheme;
    let method = cfg.downstream.representation;
    let sd = spec.state_dim;
    let out = dir.commander();
    std::fs::create_dir_all(&out)?;
    let gcp = source.policy();
    let (p, _, version) = load_policy(&gcp).with_context(|| format!("the source's GCP {}", gcp.display()))?;
    if !p.is_gaussian() {
        bail!("{}: the low level must be a Gaussian GCP, this policy is categorical", gcp.display());
    }
    if p.input_dim() != 2 * sd {
        bail!(
            "{}: the GCP takes inputs of dimension {}, {} gives state + goal = {}",
            gcp.display(),
            p.input_dim(),
            spec.name,
            2 * sd
        );
    }
    copy(&gcp, &out.join(COMMANDER_GCP))?;
    let states_file = source.states();
    let states = load_states(&states_file, sd).with_context(|| {
        format!(
            "{}: the source keeps no states for k-means and the latent box; remake it with `arcrl source`",
            states_file.display()
        )
    })?;
    let n = states.len() / sd;
    let bounds = |points: &[f32], dim: usize| -> (Vec<f32>, Vec<f32>) {
        let mut low = vec![f32::INFINITY; dim];
        let mut high = vec![f32::NEG_INFINITY; dim];
        for row in points.chunks(dim) {
            for d in 0..dim {
                low[d] = low[d].min(row[d]);
                high[d] = high[d].max(row[d]);
            }
        }
        (low, high)
    };
    // φ and ψ of the representation (the raw state's are the identity).
    let maps: Option<LatentMaps> = match (scheme, method) {
        (Scheme::State, _) | (_, Method::State) => None,
        _ => {
            let phi_path = phi_file(source, source_cfg, method)?.expect("not the raw state");
            let psi_path = if phi_path == source.phi() { source.psi() } else { source.psi_of(method) };
            let (phi, phi_params, phi_version) =
                load_phi(&phi_path).with_context(|| format!("reading {}", phi_path.display()))?;
            let (psi, psi_params, psi_version) = load_psi(&psi_path).with_context(|| {
                format!(
                    "{}: no decoder ψ for `{}`; remake the source with `arcrl source`",
                    psi_path.display(),
                    method.name()
                )
            })?;
            if phi.input_dim() != sd || psi.input_dim() != phi.output_dim() || psi.output_dim() != sd {
                bail!(
                    "{} / {}: φ {:?} and ψ {:?} do not map states of dimension {sd} and back",
                    phi_path.display(),
                    psi_path.display(),
                    phi.sizes,
                    psi.sizes
                );
            }
            if psi_version != phi_version {
                bail!(
                    "{}: this ψ decodes φ v{psi_version}, but {} holds φ v{phi_version}; remake the source with `arcrl source`",
                    psi_path.display(),
                    phi_path.display()
                );
            }
            Some(LatentMaps { phi: (phi, phi_params), psi: (psi, psi_params), psi_path })
        }
    };
    let mut work = MlpWork::default();
    // Latents of the source's states, and their decoded goals ψ(φ(s)).
    let (latents, decoded) = match &maps {
        None => (states.clone(), states.clone()),
        Some(LatentMaps { phi: (phi, pp), psi: (psi, qp), .. }) => {
            let mut z = vec![0.0; n * phi.output_dim()];
            phi.forward(pp, &states, n, &mut work, &mut z);
            let mut x = vec![0.0; n * sd];
            psi.forward(qp, &z, n, &mut work, &mut x);
            (z, x)
        }
    };
    let latent_dim = latents.len() / n;
    if maps.is_some() {
        let err: f64 = decoded
            .chunks(sd)
            .zip(states.chunks(sd))
            .map(|(a, b)| a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum::<f32>().sqrt() as f64)
            .sum::<f64>()
            / n as f64;
        eprintln!(
            "arcrl up: ψ(φ(s)) reconstructs the source's {n} states to a mean ‖ψ(φ(s)) − s‖ of {err:.4}"
        );
    }
    let principal = cfg.hrl.action_scale == ActionScale::Principal;
    let action_box = |points: &[f32], dim: usize| -> (Option<PrincipalFrame>, Vec<f32>, Vec<f32>) {
        if principal {
            let (frame, l, h) = PrincipalFrame::of(points, dim);
            (Some(frame), l, h)
        } else {
            let (l, h) = bounds(points, dim);
            (None, l, h)
        }
    };
    let (frame, low, high, clusters) = match scheme {
        Scheme::Flat => unreachable!("no commander for the flat baseline"),
        Scheme::State => {
            let (f, l, h) = action_box(&states, sd);
            (f, l, h, vec![])
        }
        Scheme::Latent => {
            if let Some(LatentMaps { psi_path, .. }) = &maps {
                copy(psi_path, &out.join(COMMANDER_PSI))?;
            } else {
                // The raw state: ψ = identity, saved like any ψ so every scheme loads alike.
                let id = Mlp::new(&[sd, sd], arcrl_shared::nn::Activation::Relu);
                arcrl_shared::phi::save_psi(
                    &out.join(COMMANDER_PSI),
                    &id,
                    &arcrl_shared::repr::identity_params(sd),
                    0,
                )?;
            }
            let (f, l, h) = action_box(&latents, latent_dim);
            (f, l, h, vec![])
        }
        Scheme::Cluster => {
            let k = cfg.hrl.clusters;
            if k > n {
                bail!(
                    "`hrl.clusters` = {k} is more than the source's {n} states ({}); choose 1–{n}",
                    states_file.display()
                );
            }
            let mut rng = arcrl_shared::rng::Rng::new(cfg.seed ^ 0xc105);
            let km = kmeans(&latents, latent_dim, k, 5, &mut rng);
            let mut clusters = vec![vec![]; k];
            for i in 0..n {
                let c = km.assign(&latents[i * latent_dim..(i + 1) * latent_dim]);
                clusters[c].extend_from_slice(&decoded[i * sd..(i + 1) * sd]);
            }
            if let Some(c) = clusters.iter().position(Vec::is_empty) {
                bail!("k-means with k = {k} left cluster {c} empty on the source's states; choose a smaller `hrl.clusters`");
            }
            (None, vec![0.0], vec![(k - 1) as f32], clusters)
        }
    };
    let commander = CommanderSpec {
        scheme,
        meta_step: cfg.hrl.meta_step,
        low_level: cfg.hrl.low_level,
        action_scale: cfg.hrl.action_scale,
        frame,
        low,
        high,
        clusters,
        representation: if scheme == Scheme::State { "state-space".into() } else { method.name().into() },
    };
    std::fs::write(out.join(COMMANDER_JSON), serde_json::to_string(&commander)? + "\n")?;
    if matches!(scheme, Scheme::Latent | Scheme::State) {
        let (far, spacing) = goal_reach(&commander, maps.as_ref().map(|m| &m.psi), &states, sd, cfg.seed);
        eprintln!(
            "arcrl up: {GOAL_PROBES} uniform high-level actions command goals a mean {far:.3} from the nearest of \
             the source's states (which lie {spacing:.3} from their nearest neighbour)"
        );
    }
    let abs = std::fs::canonicalize(&out)?;
    cfg.env_config.commander = Some(abs.display().to_string());
    eprintln!(
        "arcrl up: the high level commands the source's GCP v{version} with `{}` goals of {} ({})",
        scheme.name(),
        commander.representation,
        abs.display()
    );
    Ok(())
}

/// High-level actions [`goal_reach`] draws.
const GOAL_PROBES: usize = 1000;

/// How far the goals the high level can command lie from the states the GCP learned to reach:
/// the mean distance from the goal of each of [`GOAL_PROBES`] actions drawn uniformly from
/// [−1, 1]ᵈ to its nearest source state, and, for scale, the mean distance from each of up to as
/// many source states to its nearest other one. Goals far off the states are goals ψ extrapolates.
fn goal_reach(
    spec: &CommanderSpec,
    psi: Option<&(Mlp, Vec<f32>)>,
    states: &[f32],
    sd: usize,
    seed: u64,
) -> (f64, f64) {
    let mut rng = arcrl_shared::rng::Rng::new(seed ^ 0x60a1);
    let dim = spec.low.len();
    let points: Vec<f32> = (0..GOAL_PROBES)
        .flat_map(|_| spec.box_point(&(0..dim).map(|_| rng.range(-1.0, 1.0)).collect::<Vec<_>>()))
        .collect();
    let goals = match psi {
        Some((net, params)) => {
            let mut g = vec![0.0; GOAL_PROBES * sd];
            net.forward(params, &points, GOAL_PROBES, &mut MlpWork::default(), &mut g);
            g
        }
        None => points,
    };
    let nearest = |x: &[f32], skip: Option<usize>| -> f64 {
        states
            .chunks(sd)
            .enumerate()
            .filter(|(i, _)| Some(*i) != skip)
            .map(|(_, s)| s.iter().zip(x).map(|(a, b)| ((a - b) * (a - b)) as f64).sum::<f64>())
            .fold(f64::INFINITY, f64::min)
            .sqrt()
    };
    let far = goals.chunks(sd).map(|g| nearest(g, None)).sum::<f64>() / GOAL_PROBES as f64;
    let n = (states.len() / sd).min(GOAL_PROBES);
    let spacing = states.chunks(sd).take(n).enumerate().map(|(i, s)| nearest(s, Some(i))).sum::<f64>()
        / n.max(1) as f64;
    (far, spacing)
}

/// Copies a file, naming both ends on failure.
pub(crate) fn copy(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to).with_context(|| format!("copying {} to {}", from.display(), to.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::nn::checkpoint::save_policy;
    use arcrl_shared::nn::{Activation, Mlp, Policy};
    use arcrl_shared::phi::save_phi;
    use arcrl_shared::rng::Rng;

    /// A nav2d-wall source in a temporary directory: config, GCP and the server's ARC φ.
    fn source() -> (tempfile::TempDir, TrainConfig) {
        let tmp = tempfile::tempdir().unwrap();
        let src = RunDir::new(tmp.path());
        std::fs::create_dir_all(src.checkpoints()).unwrap();
        let mut cfg = config::load("nav2d-wall", &[]).unwrap();
        cfg.policy_hidden = vec![8, 8];
        std::fs::write(src.config(), toml::to_string(&cfg).unwrap()).unwrap();
        let policy = Policy::gaussian(4, 2, &cfg.policy_hidden);
        let params = policy.init(&mut Rng::new(1));
        save_policy(&src.policy(), &policy, &params, 7).unwrap();
        let phi = phi_network(2, &cfg.repr);
        save_phi(&src.phi(), &phi, &vec![0.1; phi.num_params()], 3).unwrap();
        (tmp, cfg)
    }

    fn downstream(src: &Path, sets: &[&str]) -> TrainConfig {
        let mut o = vec![format!("downstream.phi_from={}", toml::Value::String(src.display().to_string()))];
        o.extend(sets.iter().map(|s| s.to_string()));
        config::load("shaping-nav2d-wall", &o).unwrap()
    }

    #[test]
    fn a_source_is_copied_in_and_the_config_rebuilds_its_networks() {
        let (src, _) = source();
        let run = tempfile::tempdir().unwrap();
        let cfg = prepare(downstream(src.path(), &[]), run.path()).unwrap();
        let dir = RunDir::new(run.path());
        assert!(dir.phi().exists() && dir.initial_policy().exists());
        assert!(cfg.repr.enabled && cfg.repr.serve_only);
        assert_eq!(cfg.repr.method, Method::Arc);
        assert_eq!(cfg.policy_hidden, vec![8, 8], "the source's policy widths");
        // Sparse-only: no server at all.
        let run2 = tempfile::tempdir().unwrap();
        let sparse = prepare(downstream(src.path(), &["shaping.alpha=0"]), run2.path()).unwrap();
        assert!(!sparse.repr.enabled && !RunDir::new(run2.path()).phi().exists());
    }

    #[test]
    fn bad_sources_are_refused_with_what_is_wrong() {
        let run = tempfile::tempdir().unwrap();
        let missing = downstream(Path::new("/nonexistent/source"), &[]);
        let e = prepare(missing, run.path()).unwrap_err().to_string();
        assert!(e.contains("/nonexistent/source") && e.contains("no such directory"), "{e}");

        let empty = tempfile::tempdir().unwrap();
        let e = prepare(downstream(empty.path(), &[]), run.path()).unwrap_err().to_string();
        assert!(e.contains("no config.toml"), "{e}");

        let (src, _) = source();
        let vae = downstream(src.path(), &["downstream.representation=\"vae\""]);
        let e = format!("{:#}", prepare(vae, run.path()).unwrap_err());
        assert!(e.contains("no φ for `vae`") && e.contains("arcrl source"), "{e}");

        // A φ of the wrong input dimension under the baseline's name.
        let wrong = Mlp::new(&[3, 4, 2], Activation::Relu);
        save_phi(
            &RunDir::new(src.path()).phi_of(Method::Slowness),
            &wrong,
            &vec![0.0; wrong.num_params()],
            1,
        )
        .unwrap();
        let slow = downstream(src.path(), &["downstream.representation=\"slowness\""]);
        let e = format!("{:#}", prepare(slow, run.path()).unwrap_err());
        assert!(e.contains("dimension 3") && e.contains("dimension 2"), "{e}");
    }
}
