//! The representation server process: three threads.
//! - main: ingests rollouts (a third subscriber of `arcrl/rollouts`, read in place, copied once
//!   into the sliding [`Dataset`]) and the newest policy; decides when a refit is due; publishes
//!   each new φ (`arcrl/phi/weights`), checkpoints it atomically and writes a `refit` record to
//!   `metrics.jsonl`.
//! - refit worker: owns the representation while it refits (the main thread never blocks on it).
//! - server: answers `arcrl/phi` requests from the newest φ on its own node; bad requests get an
//!   error response naming the problem and the server goes on. It spins for
//!   [`ACTIVE_SPIN`] after the last request (microsecond round trips under load), then blocks on
//!   the `arcrl/phi/request` event (no core burnt while idle).
//!
//! A refit is due when `repr.refit_min_new_trajectories` new training trajectories or
//! `repr.refit_every_versions` new policy versions (with some new data) have arrived since the
//! last one. When the learner publishes its final policy, one last refit runs on whatever is new,
//! the dataset is saved to `repr/dataset.safetensors`, and the process exits.

use crate::dataset::Dataset;
use crate::methods::{self, PolicyRef, RefitReport, Representation};
use anyhow::{bail, Context, Result};
use arcrl_shared::config::{self, TrainConfig};
use arcrl_shared::env::make_env;
use arcrl_shared::ipc::{
    self, Limits, PhiResponse, PhiStatus, Transport, Wake, WeightsHeader, SCHEMA_VERSION,
};
use arcrl_shared::metrics::MetricsWriter;
use arcrl_shared::nn::{GaussianPolicy, InferScratch, Mlp};
use arcrl_shared::phi::{load_phi, save_phi};
use arcrl_shared::repr::Method;
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{RolloutLayout, RolloutView};
use clap::Args;
use rayon::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Arguments of `arcrl repserver` / `arcrl-repserver`.
#[derive(Args, Debug, Clone)]
pub struct RepserverArgs {
    /// Run config: a resolved `config.toml` (as `arcrl up` writes) or a preset name.
    #[arg(long)]
    pub config: String,
    /// Override a config value.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory: metrics.jsonl, checkpoints/phi.safetensors, repr/.
    #[arg(long)]
    pub run_dir: PathBuf,
}

/// How long the server spins after its last request before it blocks on the request event.
pub const ACTIVE_SPIN: Duration = Duration::from_millis(5);
/// Requests at least this large are embedded on the rayon pool rather than the serving thread.
const PARALLEL_STATES: usize = 8192;

/// The φ the server answers with.
pub struct PhiModel {
    /// Version (refits so far).
    pub version: u64,
    /// Network.
    pub net: Mlp,
    /// Parameters.
    pub params: Vec<f32>,
}

/// State shared by the threads.
struct Shared {
    current: Mutex<Arc<PhiModel>>,
    stop: AtomicBool,
    served: AtomicU64,
    refused: AtomicU64,
}

/// A refit job and its result.
struct Job {
    repr: Box<dyn Representation>,
    data: Dataset,
    policy: Option<Arc<(GaussianPolicy, Vec<f32>, u64)>>,
    rng: Rng,
}
struct Done {
    repr: Box<dyn Representation>,
    report: RefitReport,
    seconds: f64,
    policy_version: u64,
    rng: Rng,
}

/// Runs the representation server until the learner finishes or a termination signal arrives.
pub fn run(args: RepserverArgs) -> Result<()> {
    let cfg = config::load(&args.config, &args.overrides)?;
    if cfg.pipeline.prefix.is_empty() {
        bail!("`pipeline.prefix` is empty: start the server with `arcrl up`, or set it with --set pipeline.prefix=...");
    }
    run_with(cfg, &args.run_dir)
}

/// [`run`] on a loaded config.
pub fn run_with(cfg: TrainConfig, run_dir: &Path) -> Result<()> {
    let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
    let (sd, ad) = (spec.state_dim, spec.action_dim);
    let rc = cfg.repr.clone();
    std::fs::create_dir_all(run_dir.join("checkpoints"))?;
    std::fs::create_dir_all(run_dir.join("repr"))?;
    let ck_path = run_dir.join("checkpoints/phi.safetensors");
    let mut rng = Rng::stream(cfg.seed, 0x5eed_0ff1);
    let mut repr = methods::make(sd, ad, &rc, &mut rng);
    let mut version = 0u64;
    let state_path = run_dir.join("checkpoints/repserver.safetensors");
    let data_path = run_dir.join("repr/dataset.safetensors");
    let mut data = Dataset::new(sd, ad, &rc);
    // A restarted server continues from its whole state (φ, optimisers, random stream, dataset)
    // and keeps the version counter; from a φ checkpoint alone when that is all there is.
    if state_path.exists() {
        let (v, r) = load_state(&state_path, repr.as_mut())?;
        (version, rng) = (v, r);
        if data_path.exists() {
            data = crate::dataset::load(&data_path, sd, ad, &rc)?;
        }
        eprintln!(
            "repserver: resumed at φ v{version} with {} + {} trajectories",
            data.train.len(),
            data.held_out.len()
        );
    } else if ck_path.exists() {
        let (net, params, v) = load_phi(&ck_path)?;
        if net != *repr.encoder() {
            bail!(
                "{} holds a φ of layers {:?}, the config asks for {:?}",
                ck_path.display(),
                net.sizes,
                repr.encoder().sizes
            );
        }
        repr.set_params(params);
        version = v;
    }
    let n_params = repr.params().len();

    let limits = Limits { actors: cfg.pipeline.actors };
    let t = Transport::new(&cfg.pipeline.prefix, "repserver", limits)?;
    let rollouts = t.rollout_subscriber()?;
    let ready = ipc::Waiter::new(t.listener("arcrl/rollouts/ready")?)?;
    let policy_sub = t.weights_subscriber("arcrl/policy")?;
    let phi_pub = t.weights_publisher("arcrl/phi/weights", n_params)?;
    let mut metrics = MetricsWriter::open(run_dir, "repserver")?;
    metrics.go_live(&t)?;
    let policy_shape = GaussianPolicy::new(spec.state_dim + spec.goal_dim, ad, &cfg.policy_hidden);

    let initial = PhiModel { version, net: repr.encoder().clone(), params: repr.params().to_vec() };
    ipc::publish_weights(&phi_pub, &initial.params, version, 0)?;
    let service = PhiService::start(&cfg.pipeline.prefix, limits, sd, rc.max_request_states, initial)?;
    let (job_tx, job_rx) = mpsc::channel::<Job>();
    let (done_tx, done_rx) = mpsc::channel::<Done>();
    let worker = std::thread::Builder::new().name("refit".into()).spawn(move || {
        for mut job in job_rx {
            let start = Instant::now();
            let policy = job.policy.as_ref().map(|p| PolicyRef { policy: &p.0, params: &p.1 });
            let report = job.repr.refit(&job.data, policy, &mut job.rng);
            let policy_version = job.policy.as_ref().map_or(0, |p| p.2);
            let done = Done {
                repr: job.repr,
                report,
                seconds: start.elapsed().as_secs_f64(),
                policy_version,
                rng: job.rng,
            };
            if done_tx.send(done).is_err() {
                break;
            }
        }
    })?;
    eprintln!(
        "repserver: {} φ for {} (state {sd} → {}), version {version}",
        rc.method.name(),
        spec.name,
        repr.encoder().output_dim()
    );

    let mut policy: Option<Arc<(GaussianPolicy, Vec<f32>, u64)>> = None;
    let mut parked: Option<(Box<dyn Representation>, Rng)> = Some((repr, rng));
    let (mut new_train, mut versions_at_refit, mut finished, mut final_started) =
        (0usize, 0u64, false, false);
    let mut rejected = 0u64;
    let outcome: Result<()> = loop {
        metrics.beat();
        // Copy out what arrived, releasing every sample at once (the actors wait for it).
        while let Some(s) = rollouts.receive().map_err(|e| anyhow::anyhow!("rollout receive: {e:?}"))? {
            let h = *s.user_header();
            let checked = h.layout(s.payload().len()).and_then(|l| {
                if l == RolloutLayout::for_spec(&spec, l.n_traj) {
                    RolloutView::new(l, h.policy_version, s.payload())
                } else {
                    Err(format!("batch of shape {l:?} does not match environment {}", spec.name))
                }
            });
            match checked {
                Ok(view) => new_train += data.ingest(&view),
                Err(why) => {
                    rejected += 1;
                    eprintln!("repserver: rejected a rollout: {why}");
                }
            }
        }
        match ipc::receive_weights(&policy_sub, policy_shape.num_params()) {
            Ok(Some((h, params))) => {
                finished |= h.flags & WeightsHeader::FINISHED != 0;
                policy = Some(Arc::new((policy_shape.clone(), params, h.version)));
            }
            Ok(None) => {}
            Err(e) => eprintln!("repserver: ignored policy weights: {e}"),
        }
        if let Ok(done) = done_rx.try_recv() {
            version += 1;
            let model =
                PhiModel { version, net: done.repr.encoder().clone(), params: done.repr.params().to_vec() };
            if let Some(i) = model.params.iter().position(|x| !x.is_finite()) {
                break Err(anyhow::anyhow!(
                    "refit {version} produced a non-finite parameter ({i}); φ not published"
                ));
            }
            ipc::publish_weights(
                &phi_pub,
                &model.params,
                version,
                if final_started { WeightsHeader::FINISHED } else { 0 },
            )?;
            save_phi(&ck_path, &model.net, &model.params, version)
                .with_context(|| format!("checkpoint {}", ck_path.display()))?;
            save_state(&state_path, done.repr.as_ref(), version, &done.rng)
                .with_context(|| format!("checkpoint {}", state_path.display()))?;
            crate::dataset::save(&data, &data_path)
                .with_context(|| format!("checkpoint {}", data_path.display()))?;
            service.publish(model);
            let r = done.report;
            metrics.write(
                "refit",
                version,
                json!({
                    "version": version, "method": rc.method.name(), "train_loss": r.train_loss, "val_loss": r.val_loss,
                    "refit_s": done.seconds, "policy_version": done.policy_version,
                    "dataset_train": data.train.len(), "dataset_held_out": data.held_out.len(), "arrived": data.arrived,
                    "served": service.served(), "refused": service.refused(),
                    "rejected": rejected,
                })
                .as_object()
                .cloned()
                .unwrap_or_default(),
            )?;
            eprintln!(
                "repserver: φ v{version} (policy v{}) train {:.4} val {:.4} in {:.1} s, dataset {}+{}",
                done.policy_version,
                r.train_loss,
                r.val_loss,
                done.seconds,
                data.train.len(),
                data.held_out.len()
            );
            parked = Some((done.repr, done.rng));
            if final_started {
                break Ok(());
            }
        }
        if let Some((repr, rng)) = parked.take() {
            let pv = policy.as_ref().map_or(0, |p| p.2);
            let have_policy = policy.is_some() || rc.method != Method::Arc;
            let due = new_train >= rc.refit_min_new_trajectories.min(data.train.len().max(1))
                || (pv >= versions_at_refit + rc.refit_every_versions && new_train > 0);
            let can = have_policy && data.train.len() >= 2 && rc.method != Method::State;
            if finished && (!can || new_train == 0) {
                break Ok(());
            }
            if can && (due || finished) {
                final_started = finished;
                versions_at_refit = pv;
                new_train = 0;
                let job = Job { repr, data: data.snapshot(), policy: policy.clone(), rng };
                job_tx.send(job).map_err(|_| anyhow::anyhow!("the refit worker stopped"))?;
            } else {
                parked = Some((repr, rng));
            }
        }
        if ready.wait(Duration::from_millis(50))? == Wake::Terminate {
            break Ok(());
        }
    };
    drop(job_tx);
    let save = crate::dataset::save(&data, &data_path);
    let (served, refused) = (service.served(), service.refused());
    service.stop();
    let _ = worker.join();
    save?;
    eprintln!("repserver: done at φ v{version}; served {served} requests, refused {refused}");
    outcome
}

/// Writes the representation's whole state, its version and the refit random stream atomically.
fn save_state(path: &Path, repr: &dyn Representation, version: u64, rng: &Rng) -> Result<()> {
    let tensors = repr.state();
    let views: Vec<(&str, &[f32])> = tensors.iter().map(|(n, t)| (n.as_str(), t.as_slice())).collect();
    let meta = std::collections::HashMap::from([
        ("kind".to_string(), "repserver".to_string()),
        ("method".to_string(), repr.method().name().to_string()),
        ("version".to_string(), version.to_string()),
        ("rng".to_string(), rng.to_hex()),
    ]);
    arcrl_shared::nn::checkpoint::save(path, &views, meta)?;
    Ok(())
}

/// Restores what [`save_state`] wrote into `repr`; returns the φ version and random stream.
fn load_state(path: &Path, repr: &mut dyn Representation) -> Result<(u64, Rng)> {
    let mut ck = arcrl_shared::nn::checkpoint::load(path)?;
    let bad = |why: String| anyhow::anyhow!("checkpoint {}: {why}", path.display());
    let get = |k: &str| ck.metadata.get(k).cloned().ok_or_else(|| bad(format!("metadata `{k}` missing")));
    if get("kind")? != "repserver" {
        return Err(bad(format!("kind is `{}`, expected `repserver`", get("kind")?)));
    }
    if get("method")? != repr.method().name() {
        return Err(bad(format!(
            "holds method `{}`, the config asks for `{}`",
            get("method")?,
            repr.method().name()
        )));
    }
    let version = get("version")?.parse().map_err(|_| bad("version is not an integer".into()))?;
    let rng = Rng::from_hex(&get("rng")?).ok_or_else(|| bad("`rng` is not a random state".into()))?;
    repr.restore(&mut ck.tensors).map_err(bad)?;
    Ok((version, rng))
}

/// The `arcrl/phi` server running on its own thread (and node) of this process.
pub struct PhiService {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PhiService {
    /// Starts serving `model` for states of `state_dim`, at most `max_states` per request.
    pub fn start(
        prefix: &str,
        limits: Limits,
        state_dim: usize,
        max_states: usize,
        model: PhiModel,
    ) -> Result<Self> {
        let shared = Arc::new(Shared {
            current: Mutex::new(Arc::new(model)),
            stop: AtomicBool::new(false),
            served: AtomicU64::new(0),
            refused: AtomicU64::new(0),
        });
        let (s, prefix) = (shared.clone(), prefix.to_string());
        let thread = std::thread::Builder::new()
            .name("phi-server".into())
            .spawn(move || serve_loop(&prefix, limits, state_dim, max_states, &s))?;
        Ok(Self { shared, thread: Some(thread) })
    }

    /// Answers from `model` from the next request on.
    pub fn publish(&self, model: PhiModel) {
        *self.shared.current.lock().expect("φ lock") = Arc::new(model);
    }

    /// Requests answered with embeddings.
    pub fn served(&self) -> u64 {
        self.shared.served.load(Ordering::Relaxed)
    }

    /// Requests answered with an error.
    pub fn refused(&self) -> u64 {
        self.shared.refused.load(Ordering::Relaxed)
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PhiService {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The serving thread: its own node, the `arcrl/phi` server port, the wake-up listener.
fn serve_loop(prefix: &str, limits: Limits, state_dim: usize, max_states: usize, shared: &Shared) {
    let run = || -> Result<()> {
        let t = Transport::new(prefix, "repserver-serve", limits)?;
        let k = shared.current.lock().expect("φ lock").net.output_dim();
        let server = t.phi_server(state_dim, k)?;
        let wake = ipc::Waiter::new(t.listener("arcrl/phi/request")?)?;
        let mut scratch = InferScratch::default();
        let mut last = Instant::now() - ACTIVE_SPIN;
        while !shared.stop.load(Ordering::Relaxed) {
            let mut any = false;
            loop {
                let active = match server.receive() {
                    Ok(Some(a)) => a,
                    Ok(None) => break,
                    Err(e) => {
                        eprintln!("repserver: φ receive failed: {e:?}");
                        break;
                    }
                };
                any = true;
                let model = shared.current.lock().expect("φ lock").clone();
                match answer(&active, &model, state_dim, max_states, &mut scratch) {
                    Ok(true) => shared.served.fetch_add(1, Ordering::Relaxed),
                    Ok(false) => shared.refused.fetch_add(1, Ordering::Relaxed),
                    Err(e) => {
                        eprintln!("repserver: φ response failed: {e}");
                        shared.refused.fetch_add(1, Ordering::Relaxed)
                    }
                };
            }
            if any {
                last = Instant::now();
            }
            if last.elapsed() < ACTIVE_SPIN {
                std::hint::spin_loop();
                continue;
            }
            if wake.wait(Duration::from_millis(100))? == Wake::Terminate {
                break;
            }
        }
        Ok(())
    };
    if let Err(e) = run() {
        eprintln!("repserver: the φ server stopped: {e:#}");
    }
}

type ActiveRequest = iceoryx2::active_request::ActiveRequest<
    iceoryx2::prelude::ipc::Service,
    [f32],
    ipc::PhiRequest,
    [f32],
    PhiResponse,
>;

/// What is wrong with a request, if anything.
fn check(h: &ipc::PhiRequest, x: &[f32], state_dim: usize, max_states: usize) -> Option<(PhiStatus, String)> {
    if h.schema != SCHEMA_VERSION {
        return Some((
            PhiStatus::Unavailable,
            format!("request schema {} (server speaks {SCHEMA_VERSION})", h.schema),
        ));
    }
    if h.state_dim as usize != state_dim {
        return Some((
            PhiStatus::WrongDimension,
            format!("state dimension {} but φ takes {state_dim}", h.state_dim),
        ));
    }
    if x.len() as u64 != h.n_states.saturating_mul(state_dim as u64) {
        return Some((
            PhiStatus::WrongDimension,
            format!("{} floats for {} states of dimension {state_dim}", x.len(), h.n_states),
        ));
    }
    if h.n_states as usize > max_states {
        return Some((
            PhiStatus::TooLarge,
            format!("{} states; at most {max_states} per request", h.n_states),
        ));
    }
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Some((
            PhiStatus::NotFinite,
            format!("state {} component {} is {}", i / state_dim, i % state_dim, x[i]),
        ));
    }
    None
}

/// Sends the response to one request; `Ok(false)` when it was an error response.
fn answer(
    active: &ActiveRequest,
    model: &PhiModel,
    state_dim: usize,
    max_states: usize,
    scratch: &mut InferScratch,
) -> Result<bool> {
    let h = *active.user_header();
    let x = active.payload();
    let k = model.net.output_dim();
    if let Some((status, message)) = check(&h, x, state_dim, max_states) {
        let mut r = active.loan_slice_uninit(0).map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
        *r.user_header_mut() = PhiResponse::error(status, state_dim, &message);
        r.write_from_slice(&[]).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
        return Ok(false);
    }
    let n = h.n_states as usize;
    let mut r = active.loan_slice(n * k).map_err(|e| anyhow::anyhow!("loan of {n} embeddings: {e:?}"))?;
    *r.user_header_mut() = PhiResponse {
        latent_dim: k as u32,
        state_dim: state_dim as u32,
        version: model.version,
        n_states: n as u64,
        ..PhiResponse::default()
    };
    let out = r.payload_mut();
    if n >= PARALLEL_STATES {
        let rows = PARALLEL_STATES / 2;
        x.par_chunks(rows * state_dim)
            .zip(out.par_chunks_mut(rows * k))
            .for_each_init(InferScratch::default, |s, (xc, oc)| model.net.infer(&model.params, xc, oc, s));
    } else {
        model.net.infer(&model.params, x, out, scratch);
    }
    r.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
    Ok(true)
}
