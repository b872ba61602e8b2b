//! The representation server process: three threads.
//! - main ([`run_with`]): ingests rollouts (a third subscriber of `arcrl/rollouts`, read in
//!   place, copied once into the sliding [`Dataset`]) and the newest policy; decides when a refit
//!   is due (`RefitSchedule`); publishes each new φ (`arcrl/phi/weights`), checkpoints it
//!   atomically and writes a `refit` record to `metrics.jsonl`.
//! - refit worker ([`crate::refit`]): owns the representation while it refits (the main thread
//!   never blocks on it).
//! - φ service ([`crate::service`]): answers `arcrl/phi` requests from the newest φ on its own
//!   node.
//!
//! A refit is due when `repr.refit_min_new_trajectories` new training trajectories or
//! `repr.refit_every_versions` new policy versions (with some new data) have arrived since the
//! last one, and the last refit's rest is over (`repr.refit_share`: the worker is busy at most
//! that fraction of the wall clock). When the learner publishes its final policy, one last refit
//! runs on whatever is new, the dataset is saved to `repr/dataset.safetensors`, and the process
//! exits. A deterministic run (`pipeline.deterministic`) refits at fixed policy versions instead
//! (`FixedRefits`).

use crate::dataset::{self, Dataset, Trajectory};
use crate::methods::{self, Representation};
use crate::psi::PsiReport;
use crate::refit::{Done, Job, PolicySnapshot, PsiJob, RefitWorker};
use crate::service::{PhiModel, PhiService};
use crate::state::{load_state, save_state};
use anyhow::{bail, Context, Result};
use arcrl_shared::config::{ProcessArgs, TrainConfig};
use arcrl_shared::env::{make_env, EnvSpec};
use arcrl_shared::ipc::{
    self, Limits, Mapping, RolloutSubscriber, Transport, Wake, WeightsHeader, WeightsPublisher,
    WeightsSubscriber,
};
use arcrl_shared::metrics::{fields, MetricsWriter};
use arcrl_shared::nn::Policy;
use arcrl_shared::phi::{load_phi, load_psi, save_phi, save_psi};
use arcrl_shared::repr::{psi_network, Method, ReprConfig};
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{RolloutLayout, RolloutView};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use iceoryx2::port::update_connections::UpdateConnections;
use serde_json::json;
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `arcrl repserver` / `arcrl-repserver`.
#[derive(Args, Debug, Clone)]
pub struct RepserverArgs {
    /// Config and run directory.
    #[command(flatten)]
    pub run: ProcessArgs,
}

/// Runs the representation server until the learner finishes or a termination signal arrives.
pub fn run(args: RepserverArgs) -> Result<()> {
    let cfg = args.run.load("representation server")?;
    run_with(cfg, &args.run.run_dir)
}

/// [`run`] on a loaded config.
pub fn run_with(cfg: TrainConfig, run_dir: &Path) -> Result<()> {
    let mut server = Server::start(&cfg, run_dir)?;
    let outcome = loop {
        if let Some(outcome) = server.step()? {
            break outcome;
        }
    };
    server.shut_down(outcome)
}

/// Everything the main thread holds while the server runs.
struct Server {
    /// The representation and its refit random stream while no refit runs.
    parked: Option<(Box<dyn Representation>, Rng)>,
    /// The newest policy.
    policy: Option<Arc<PolicySnapshot>>,
    schedule: RefitSchedule,
    worker: RefitWorker,
    service: PhiService,
    metrics: MetricsWriter,
    phi_pub: WeightsPublisher,
    inbox: Inbox,
    ready: ipc::Waiter,
    /// The node every port above belongs to.
    _transport: Transport,
    data: Dataset,
    /// φ version: refits so far (a relaying server: the newest version relayed).
    version: u64,
    run: RunDir,
    rc: ReprConfig,
    /// The live source whose φ versions this server relays (`downstream.follow`).
    follow: Option<Follower>,
    /// The decoder ψ of the served φ.
    psi: Decoder,
    /// The run's seed (ψ's minibatch streams derive from it).
    seed: u64,
    /// The deterministic mode's refits at fixed policy versions (None: refits as they come due).
    fixed: Option<FixedRefits>,
}

/// The decoder ψ beside φ: published on `arcrl/psi/weights` and served on `arcrl/psi` from the
/// first ψ on (the one the run resumed with, or the first refit's).
struct Decoder {
    net: arcrl_shared::nn::Mlp,
    params: Option<Vec<f32>>,
    publisher: WeightsPublisher,
    service: Option<PhiService>,
    prefix: String,
    limits: Limits,
    max_rows: usize,
}

impl Decoder {
    /// Publishes and serves ψ `params` of φ `version`.
    fn serve(&mut self, params: Vec<f32>, version: u64) -> Result<()> {
        ipc::publish_weights(&self.publisher, &params, version, 0)?;
        let model = PhiModel { version, net: self.net.clone(), params: params.clone() };
        match &self.service {
            Some(s) => s.publish(model),
            None => {
                let k = self.net.input_dim();
                self.service = Some(PhiService::start(
                    &self.prefix,
                    self.limits,
                    Mapping::Psi,
                    k,
                    self.max_rows,
                    model,
                )?);
            }
        }
        self.params = Some(params);
        Ok(())
    }
}

/// Salt of ψ's minibatch streams.
const PSI_SEED_SALT: u64 = 0x951_d0c0;

/// A subscription to a live source run's `arcrl/phi/weights`, on a node of the source's
/// iceoryx2 prefix (the source's config says which).
struct Follower {
    weights: WeightsSubscriber,
    /// The φ network whose parameters arrive (this server's own).
    net: arcrl_shared::nn::Mlp,
    /// The source's node the subscription belongs to.
    _transport: Transport,
    /// Where the source is, for messages.
    source: String,
}

impl Follower {
    fn open(cfg: &TrainConfig, net: arcrl_shared::nn::Mlp) -> Result<Self> {
        let source = RunDir::new(&cfg.downstream.phi_from);
        let path = source.config();
        let source_cfg = arcrl_shared::config::load(&path.display().to_string(), &[])
            .with_context(|| format!("downstream.follow: the source's config {}", path.display()))?;
        if source_cfg.pipeline.prefix.is_empty() || source_cfg.pipeline.prefix == cfg.pipeline.prefix {
            bail!(
                "downstream.follow: {} names no iceoryx2 prefix of its own (`pipeline.prefix`); is it a run `arcrl up` started?",
                path.display()
            );
        }
        let limits = Limits { actors: source_cfg.pipeline.actors };
        let t = Transport::new(&source_cfg.pipeline.prefix, "repserver-follower", limits)?;
        let weights = t.weights_subscriber("arcrl/phi/weights")?;
        Ok(Self { weights, net, _transport: t, source: cfg.downstream.phi_from.clone() })
    }
}

impl Server {
    /// Builds (or resumes) the representation, opens every port, publishes the current φ and
    /// starts the φ service and the refit worker.
    fn start(cfg: &TrainConfig, run_dir: &Path) -> Result<Self> {
        let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
        let (sd, ad) = (spec.state_dim, spec.action_dim);
        let rc = cfg.repr.clone();
        let run = RunDir::new(run_dir);
        std::fs::create_dir_all(run.checkpoints())?;
        std::fs::create_dir_all(run.repr())?;
        let mut rng = Rng::stream(cfg.seed, 0x5eed_0ff1);
        let mut repr = methods::make(sd, ad, &rc, &mut rng);
        let mut version = 0u64;
        let mut data = Dataset::new(sd, ad, &rc);
        if rc.serve_only && rc.method != Method::State && !run.phi().exists() {
            bail!(
                "serve-only: no φ to serve at {} (a downstream run copies its source's φ there)",
                run.phi().display()
            );
        }
        resume(&run, &rc, repr.as_mut(), &mut version, &mut rng, &mut data)?;
        let n_params = repr.params().len();

        let limits = Limits { actors: cfg.pipeline.actors };
        let t = Transport::new(&cfg.pipeline.prefix, "repserver", limits)?;
        let rollouts = t.rollout_subscriber()?;
        let ready = ipc::Waiter::new(t.listener("arcrl/rollouts/ready")?)?;
        let policy_sub = t.weights_subscriber("arcrl/policy")?;
        let phi_pub = t.weights_publisher("arcrl/phi/weights", n_params)?;
        let psi_net = psi_network(sd, &ReprConfig { latent_dim: repr.encoder().output_dim(), ..rc.clone() });
        let mut psi = Decoder {
            publisher: t.weights_publisher(Mapping::Psi.weights(), psi_net.num_params())?,
            net: psi_net,
            params: None,
            service: None,
            prefix: cfg.pipeline.prefix.clone(),
            limits,
            max_rows: rc.max_request_states,
        };
        if run.psi().exists() {
            let (net, params, v) = load_psi(&run.psi())?;
            if net != psi.net {
                bail!(
                    "{} holds a ψ of layers {:?}, φ needs {:?}",
                    run.psi().display(),
                    net.sizes,
                    psi.net.sizes
                );
            }
            psi.serve(params, v)?;
        }
        let mut metrics = MetricsWriter::open(run.root(), "repserver")?;
        metrics.go_live(&t)?;
        let policy_shape = cfg.policy(&spec);

        let follow =
            if cfg.downstream.follow { Some(Follower::open(cfg, repr.encoder().clone())?) } else { None };
        let initial = PhiModel { version, net: repr.encoder().clone(), params: repr.params().to_vec() };
        ipc::publish_weights(&phi_pub, &initial.params, version, 0)?;
        let service = PhiService::start(
            &cfg.pipeline.prefix,
            limits,
            Mapping::Phi,
            sd,
            rc.max_request_states,
            initial,
        )?;
        let worker = RefitWorker::spawn(rc.refit_nice)?;
        eprintln!(
            "repserver: {} φ for {} (state {sd} → {}), version {version}{}",
            rc.method.name(),
            spec.name,
            repr.encoder().output_dim(),
            if rc.serve_only { ", serve-only (frozen, no refits)" } else { "" }
        );
        let fixed = (cfg.pipeline.deterministic && cfg.refits_live()).then(|| FixedRefits {
            every: rc.refit_every_versions,
            actors: cfg.pipeline.actors as u32,
            next_point: (version + 1) * rc.refit_every_versions,
            ..FixedRefits::default()
        });
        Ok(Self {
            fixed,
            parked: Some((repr, rng)),
            policy: None,
            schedule: RefitSchedule::default(),
            worker,
            service,
            metrics,
            phi_pub,
            inbox: Inbox { rollouts, policy_sub, policy_shape, spec, rejected: 0 },
            ready,
            _transport: t,
            data,
            version,
            run,
            rc,
            follow,
            psi,
            seed: cfg.seed,
        })
    }

    /// One pass of the main loop: take in what arrived, publish a finished refit, start the next
    /// one when it is due, then wait for rollouts. `Some(outcome)` when the server should stop.
    fn step(&mut self) -> Result<Option<Result<()>>> {
        self.metrics.beat();
        // A consumer that connected after the last publish gets the newest φ (history 1) only
        // when the publisher updates its connections; a serve-only server never publishes again.
        self.phi_pub.update_connections().map_err(|e| anyhow::anyhow!("φ update_connections: {e:?}"))?;
        self.psi
            .publisher
            .update_connections()
            .map_err(|e| anyhow::anyhow!("ψ update_connections: {e:?}"))?;
        self.relay()?;
        // The policy before the rollouts: every batch of a version older than the newest policy
        // is then in (the learner used it before publishing), which the fixed refits rely on.
        if let Some((policy, finished)) = self.inbox.newest_policy() {
            self.schedule.finished |= finished;
            self.policy = Some(policy);
        }
        self.schedule.new_train += self.inbox.ingest_rollouts(&mut self.data, self.fixed.as_mut())?;
        if let Some(done) = self.worker.try_done() {
            if let Some(outcome) = self.publish(done)? {
                return Ok(Some(outcome));
            }
        }
        if self.fixed.is_some() {
            return self.step_fixed();
        }
        if let Some((repr, rng)) = self.parked.take() {
            let policy_version = self.policy.as_ref().map(|p| p.version);
            match self.schedule.decide(&self.rc, policy_version, self.data.train.len(), Instant::now()) {
                Decision::Finish => return Ok(Some(Ok(()))),
                Decision::Refit => {
                    let (data, policy) = (self.data.snapshot(), self.policy.clone());
                    self.submit(repr, rng, data, policy)?;
                }
                Decision::Wait => self.parked = Some((repr, rng)),
            }
        }
        self.wait_for_rollouts()
    }

    /// Hands a refit of `repr` on `data` with `policy` to the worker (ψ's fit after it).
    fn submit(
        &mut self,
        repr: Box<dyn Representation>,
        rng: Rng,
        data: Dataset,
        policy: Option<Arc<PolicySnapshot>>,
    ) -> Result<()> {
        let psi = (self.rc.psi_steps > 0).then(|| PsiJob {
            cfg: self.rc.clone(),
            steps: self.rc.psi_steps,
            init: self.psi.params.clone(),
            rng: Rng::stream(self.seed ^ PSI_SEED_SALT, self.version + 1),
        });
        self.worker.submit(Job { repr, data, policy, rng, psi })
    }

    /// `Some` when the server should stop; else sleeps until rollouts arrive or 50 ms pass.
    fn wait_for_rollouts(&mut self) -> Result<Option<Result<()>>> {
        if self.ready.wait(Duration::from_millis(50))? == Wake::Terminate {
            return Ok(Some(Ok(())));
        }
        Ok(None)
    }

    /// `Server::step` of a deterministic run: the refit points the newest policy has passed are
    /// queued, each on the batches of the versions before it, and run one after another.
    fn step_fixed(&mut self) -> Result<Option<Result<()>>> {
        let fixed = self.fixed.as_mut().expect("a deterministic run's server");
        if let Some(p) = &self.policy {
            fixed.advance(&mut self.data, p.version, self.schedule.finished);
        }
        if self.parked.is_some() {
            if let Some(q) = fixed.queued.pop_front() {
                let (repr, rng) = self.parked.take().expect("checked above");
                if q.data.train.len() < 2 {
                    bail!(
                        "deterministic refit at policy version {}: {} training trajectories (at least 2 needed)",
                        q.basis,
                        q.data.train.len()
                    );
                }
                let policy = self.policy_at(q.basis)?;
                self.schedule.final_started = q.last;
                self.submit(repr, rng, q.data, Some(policy))?;
            } else if fixed.nothing_left {
                return Ok(Some(Ok(())));
            }
        }
        self.wait_for_rollouts()
    }

    /// The policy of `version`: the newest one if it is that, else the copy the learner wrote at
    /// that refit point.
    fn policy_at(&self, version: u64) -> Result<Arc<PolicySnapshot>> {
        if let Some(p) = self.policy.as_ref().filter(|p| p.version == version) {
            return Ok(p.clone());
        }
        let path = self.run.refit_policy(version);
        let (shape, params, v) = arcrl_shared::nn::checkpoint::load_policy(&path)
            .with_context(|| format!("the policy of refit point {version}"))?;
        if shape != self.inbox.policy_shape || v != version {
            bail!("{}: policy version {v} of another shape, expected version {version}", path.display());
        }
        Ok(Arc::new(PolicySnapshot { shape, params, version }))
    }

    /// Publishes a finished refit as the next φ version: to subscribers, to the checkpoints, to
    /// the φ service and to the metrics. `Some(outcome)` when the server should stop: after the
    /// final refit, or when the refit produced a non-finite φ (which is not published).
    fn publish(&mut self, mut done: Done) -> Result<Option<Result<()>>> {
        self.version += 1;
        let version = self.version;
        let model =
            PhiModel { version, net: done.repr.encoder().clone(), params: done.repr.params().to_vec() };
        if let Some(i) = model.params.iter().position(|x| !x.is_finite()) {
            return Ok(Some(Err(anyhow::anyhow!(
                "refit {version} produced a non-finite parameter ({i}); φ not published"
            ))));
        }
        let final_refit = self.schedule.final_started;
        // Checkpoint before publish: no consumer may shape with a version a restarted server lacks.
        self.checkpoint(&model, &done)?;
        ipc::publish_weights(
            &self.phi_pub,
            &model.params,
            version,
            if final_refit { WeightsHeader::FINISHED } else { 0 },
        )?;
        self.service.publish(model);
        let psi = done.psi.take().filter(|p| p.params.iter().all(|x| x.is_finite()));
        let psi_report = psi.as_ref().map(|p| p.report);
        if let Some(p) = psi {
            let path = self.run.psi();
            save_psi(&path, &p.net, &p.params, version)?;
            self.psi.serve(p.params, version)?;
        }
        self.record(&done, psi_report)?;
        if self.fixed.is_some() {
            // Kept in the checkpoint now: the learner's copy of its policy is not needed any more.
            let copy = self.run.refit_policy(done.policy_version);
            if let Err(e) = std::fs::remove_file(&copy) {
                if e.kind() != std::io::ErrorKind::NotFound {
                    eprintln!("repserver: could not remove {}: {e}", copy.display());
                }
            }
        }
        self.schedule.rest_after(done.seconds, self.rc.refit_share, Instant::now());
        self.parked = Some((done.repr, done.rng));
        Ok(final_refit.then_some(Ok(())))
    }

    /// A following server: takes the live source's newest φ, if newer than the one served, and
    /// serves it: checkpoint, then publish (without the source's final flag: this run goes on).
    fn relay(&mut self) -> Result<()> {
        let Some(f) = &self.follow else { return Ok(()) };
        let Some((h, params)) = ipc::receive_weights(&f.weights, f.net.num_params())? else { return Ok(()) };
        if h.version <= self.version {
            return Ok(());
        }
        if let Some(i) = params.iter().position(|x| !x.is_finite()) {
            eprintln!(
                "repserver: the source's φ v{} has a non-finite parameter ({i}); not relayed",
                h.version
            );
            return Ok(());
        }
        let phi = self.run.phi();
        save_phi(&phi, &f.net, &params, h.version)?;
        ipc::publish_weights(&self.phi_pub, &params, h.version, 0)?;
        let previous = self.version;
        self.version = h.version;
        self.service.publish(PhiModel { version: h.version, net: f.net.clone(), params });
        self.metrics.write(
            "relay",
            h.version,
            fields(json!({"version": h.version, "previous": previous, "source": f.source})),
        )?;
        eprintln!("repserver: relayed φ v{} from the live source {} (was v{previous})", h.version, f.source);
        Ok(())
    }

    /// Writes φ, the server's whole state and the dataset, each atomically.
    fn checkpoint(&self, model: &PhiModel, done: &Done) -> Result<()> {
        let (phi, state, data) = (self.run.phi(), self.run.repserver_state(), self.run.dataset());
        save_phi(&phi, &model.net, &model.params, model.version)?;
        save_state(&state, done.repr.as_ref(), model.version, &done.rng)
            .with_context(|| format!("checkpoint {}", state.display()))?;
        dataset::save(&self.data, &data)?;
        Ok(())
    }

    /// The `refit` metrics record of the refit that made the current version, and a log line.
    fn record(&mut self, done: &Done, psi: Option<PsiReport>) -> Result<()> {
        let (version, r, data) = (self.version, done.report, &self.data);
        self.metrics.write(
            "refit",
            version,
            fields(json!({
                "version": version, "method": self.rc.method.name(), "train_loss": r.train_loss, "val_loss": r.val_loss,
                // NaN (no held-out data, no D_act target) becomes null, like every non-finite field.
                "val_fit": r.val_fit, "val_rank_corr": r.val_rank_corr, "steps": r.steps,
                "refit_s": done.seconds, "psi_s": done.psi_seconds, "policy_version": done.policy_version,
                "dataset_train": data.train.len(), "dataset_held_out": data.held_out.len(), "arrived": data.arrived,
                "served": self.service.served(), "refused": self.service.refused(),
                "rejected": self.inbox.rejected,
                "psi_train_error": psi.map(|p| p.train_error), "psi_val_error": psi.map(|p| p.val_error),
            })),
        )?;
        eprintln!(
            "repserver: φ v{version} (policy v{}) train {:.4} val {:.4} fit {:.3} rank ρ {:.3}, {} steps in {:.1} s, dataset {}+{}",
            done.policy_version,
            r.train_loss,
            r.val_loss,
            r.val_fit,
            r.val_rank_corr,
            r.steps,
            done.seconds,
            data.train.len(),
            data.held_out.len()
        );
        Ok(())
    }

    /// Saves the dataset, stops the φ service and the refit worker, and passes `outcome` on
    /// (a failed save comes after a failed loop: the loop's error is what went wrong first).
    fn shut_down(mut self, outcome: Result<()>) -> Result<()> {
        self.worker.close();
        let save = dataset::save(&self.data, &self.run.dataset());
        let (served, refused) = (self.service.served(), self.service.refused());
        self.service.stop();
        if let Some(s) = self.psi.service.take() {
            s.stop();
        }
        self.worker.join();
        save?;
        eprintln!("repserver: done at φ v{}; served {served} requests, refused {refused}", self.version);
        outcome
    }
}

/// A restarted server continues from its whole state (φ, optimisers, random stream, dataset)
/// and keeps the version counter; from a φ checkpoint alone when that is all there is.
fn resume(
    run: &RunDir,
    rc: &ReprConfig,
    repr: &mut dyn Representation,
    version: &mut u64,
    rng: &mut Rng,
    data: &mut Dataset,
) -> Result<()> {
    let (state, phi) = (run.repserver_state(), run.phi());
    if state.exists() {
        (*version, *rng) = load_state(&state, repr)?;
        if run.dataset().exists() {
            *data = dataset::load(&run.dataset(), data.state_dim, data.act_dim, rc)?;
        }
        eprintln!(
            "repserver: resumed at φ v{version} with {} + {} trajectories",
            data.train.len(),
            data.held_out.len()
        );
    } else if phi.exists() {
        let (net, params, v) = load_phi(&phi)?;
        if net != *repr.encoder() {
            bail!(
                "{} holds a φ of layers {:?}, the config asks for {:?}",
                phi.display(),
                net.sizes,
                repr.encoder().sizes
            );
        }
        repr.set_params(params);
        *version = v;
    }
    Ok(())
}

/// Where rollouts and policies arrive.
struct Inbox {
    rollouts: RolloutSubscriber,
    policy_sub: WeightsSubscriber,
    /// The learner's policy network, whose parameters arrive.
    policy_shape: Policy,
    spec: EnvSpec,
    /// Rollout batches refused because their shape is not the environment's.
    rejected: u64,
}

impl Inbox {
    /// Copies every rollout batch that arrived into `data` (or, for fixed refits, into their
    /// pending batches), releasing every sample at once (the actors wait for it); returns how
    /// many trajectories went to the training part.
    fn ingest_rollouts(&mut self, data: &mut Dataset, mut fixed: Option<&mut FixedRefits>) -> Result<usize> {
        let mut new_train = 0;
        while let Some(s) = self.rollouts.receive().map_err(|e| anyhow::anyhow!("rollout receive: {e:?}"))? {
            let h = *s.user_header();
            let checked = h.layout(s.payload().len()).and_then(|l| {
                h.check_payload(s.payload())?;
                if l == RolloutLayout::for_spec(&self.spec, l.n_traj) {
                    RolloutView::new(l, h.policy_version, s.payload())
                } else {
                    Err(format!("batch of shape {l:?} does not match environment {}", self.spec.name))
                }
            });
            match (checked, fixed.as_deref_mut()) {
                (Ok(view), Some(f)) => {
                    let key = (h.policy_version, h.actor_id, h.incarnation, h.seq);
                    f.pending.insert(key, data.trajectories_of(&view));
                }
                (Ok(view), None) => new_train += data.ingest(&view),
                (Err(why), _) => {
                    self.rejected += 1;
                    eprintln!("repserver: rejected a rollout: {why}");
                }
            }
        }
        Ok(new_train)
    }

    /// The newest policy if one arrived, and whether the learner marked it as its last.
    fn newest_policy(&self) -> Option<(Arc<PolicySnapshot>, bool)> {
        match ipc::receive_weights(&self.policy_sub, self.policy_shape.num_params()) {
            Ok(Some((h, params))) => {
                let finished = h.flags & WeightsHeader::FINISHED != 0;
                let shape = self.policy_shape.clone();
                Some((Arc::new(PolicySnapshot { shape, params, version: h.version }), finished))
            }
            Ok(None) => None,
            Err(e) => {
                eprintln!("repserver: ignored policy weights: {e}");
                None
            }
        }
    }
}

/// The deterministic mode's refits: batches wait until their policy version is complete (the
/// learner published a newer one), then join the dataset in (version, actor) order, one per actor
/// and version as the learner took them; a refit is queued at every `every`-th policy version on
/// the batches of the versions before it, and the queue runs in order (the main loop never
/// waits for the worker). φ version k is then the refit at policy version k · `every`.
#[derive(Debug, Default)]
struct FixedRefits {
    every: u64,
    actors: u32,
    /// Batches of versions not yet added, by (version, actor, incarnation, seq).
    pending: BTreeMap<(u64, u32, u32, u64), Vec<Arc<Trajectory>>>,
    /// The next policy version to refit at.
    next_point: u64,
    /// Versions below this are in the dataset (from the first policy seen: a resumed server's
    /// batches before it are in its saved dataset).
    added_below: Option<u64>,
    /// Refits waiting for the worker, oldest first.
    queued: VecDeque<QueuedRefit>,
    /// Training trajectories added since the last queued refit.
    new_since_queued: usize,
    /// The final refit is queued (or none is needed).
    final_queued: bool,
    /// The learner is done and no refit is left to queue: stop once the queue is empty.
    nothing_left: bool,
}

/// A refit waiting for the worker.
#[derive(Debug)]
struct QueuedRefit {
    /// The policy version it refits with.
    basis: u64,
    /// The batches of every version before it.
    data: Dataset,
    /// The final refit (after the learner's last policy).
    last: bool,
}

impl FixedRefits {
    /// With the newest policy at `seen` (the last, if `finished`): adds every complete version's
    /// batches to `data` and queues the refits that are due.
    fn advance(&mut self, data: &mut Dataset, seen: u64, finished: bool) {
        self.added_below.get_or_insert(seen);
        while self.next_point <= seen {
            let point = self.next_point;
            self.add_below(point, data);
            let last = finished && point == seen;
            self.queued.push_back(QueuedRefit { basis: point, data: data.snapshot(), last });
            self.new_since_queued = 0;
            self.final_queued |= last;
            self.next_point += self.every;
        }
        if finished && !self.final_queued {
            self.add_below(seen, data);
            if self.new_since_queued > 0 {
                self.queued.push_back(QueuedRefit { basis: seen, data: data.snapshot(), last: true });
            } else {
                self.nothing_left = true;
            }
            self.final_queued = true;
        }
    }

    /// Adds the pending batches of versions below `version` to `data`: per version and actor
    /// `0..actors` the first by (incarnation, seq); says so when an actor's batch is missing.
    fn add_below(&mut self, version: u64, data: &mut Dataset) {
        let rest = self.pending.split_off(&(version, 0, 0, 0));
        let done = std::mem::replace(&mut self.pending, rest);
        let mut last: Option<(u64, u32)> = None;
        let mut per_version: BTreeMap<u64, u32> = BTreeMap::new();
        for ((v, actor, _, _), trajectories) in done {
            if actor >= self.actors || last == Some((v, actor)) {
                continue;
            }
            last = Some((v, actor));
            *per_version.entry(v).or_default() += 1;
            self.new_since_queued += data.push(trajectories);
        }
        let from = self.added_below.unwrap_or(version);
        for v in from..version {
            let n = per_version.get(&v).copied().unwrap_or(0);
            if n < self.actors {
                eprintln!(
                    "repserver: the dataset has {n} of {} actors' batches of policy version {v}",
                    self.actors
                );
            }
        }
        self.added_below = Some(from.max(version));
    }
}

/// When the next refit is due, from what arrived since the last one.
#[derive(Debug, Default)]
struct RefitSchedule {
    /// Training trajectories that arrived since the last refit started.
    new_train: usize,
    /// The policy version the last refit started with.
    versions_at_refit: u64,
    /// The learner published its final policy.
    finished: bool,
    /// The refit running (or last run) is the final one.
    final_started: bool,
    /// No refit but the final one starts before this (`repr.refit_share`).
    rest_until: Option<Instant>,
}

/// What the main loop does with the parked representation.
#[derive(Debug, PartialEq, Eq)]
enum Decision {
    /// Start a refit now.
    Refit,
    /// Keep it parked until more arrives.
    Wait,
    /// Nothing more will come or can be fitted: stop the server.
    Finish,
}

impl RefitSchedule {
    /// Decides, with the newest policy's version (if any) and `train` training trajectories in
    /// the dataset, and records a refit it starts. ARC waits for a first policy (its D_act needs
    /// one), every method for two training trajectories; `state` never refits. After the
    /// learner's final policy one last refit runs if anything new arrived, then the server stops.
    fn decide(
        &mut self,
        rc: &ReprConfig,
        policy_version: Option<u64>,
        train: usize,
        now: Instant,
    ) -> Decision {
        let pv = policy_version.unwrap_or(0);
        let have_policy = policy_version.is_some() || rc.method != Method::Arc;
        let rested = self.rest_until.is_none_or(|t| now >= t);
        let due = rested
            && (self.new_train >= rc.refit_min_new_trajectories.min(train.max(1))
                || (pv >= self.versions_at_refit + rc.refit_every_versions && self.new_train > 0));
        let can = have_policy && train >= 2 && rc.method != Method::State && !rc.serve_only;
        if self.finished && (!can || self.new_train == 0) {
            return Decision::Finish;
        }
        if can && (due || self.finished) {
            self.final_started = self.finished;
            self.versions_at_refit = pv;
            self.new_train = 0;
            Decision::Refit
        } else {
            Decision::Wait
        }
    }

    /// After a refit of `seconds`: rest so that refits fill at most `share` of the wall clock.
    fn rest_after(&mut self, seconds: f64, share: f32, now: Instant) {
        let share = f64::from(share);
        let rest = seconds.max(0.0) * (1.0 - share) / share;
        self.rest_until = Some(now + Duration::from_secs_f64(rest));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(method: Method) -> ReprConfig {
        ReprConfig {
            method,
            refit_min_new_trajectories: 10,
            refit_every_versions: 3,
            ..ReprConfig::default()
        }
    }

    /// One trajectory of one step whose first state is `tag`.
    fn traj(tag: f32) -> Arc<Trajectory> {
        Arc::new(Trajectory { states: vec![tag, 0.0], actions: vec![0.0] })
    }

    /// The first states of a dataset's training and held-out trajectories, in order.
    fn tags(d: &Dataset) -> (Vec<f32>, Vec<f32>) {
        let first = |p: &VecDeque<Arc<Trajectory>>| p.iter().map(|t| t.states[0]).collect();
        (first(&d.train), first(&d.held_out))
    }

    #[test]
    fn fixed_refits_take_complete_versions_in_actor_order_whatever_the_arrival() {
        let rc = ReprConfig { holdout: 0.5, dataset_trajectories: 100, ..cfg(Method::Arc) };
        let run = |arrivals: &[(u64, u32, u32, u64)]| {
            let mut f = FixedRefits { every: 2, actors: 2, next_point: 2, ..FixedRefits::default() };
            let mut data = Dataset::new(1, 1, &rc);
            f.advance(&mut data, 0, false);
            for &(v, a, inc, seq) in arrivals {
                // The tag says which batch it is; a restarted actor's repeat has another one.
                let tag = (v * 10 + a as u64) as f32 + inc as f32 * 0.5;
                f.pending.insert((v, a, inc, seq), vec![traj(tag), traj(tag + 100.0)]);
            }
            f.advance(&mut data, 3, false);
            (f, data)
        };
        // Versions 0–2 from two actors, the second arrival order reversed, with a repeat of
        // actor 1's version-1 batch by its restarted life and a batch of an actor beyond the count.
        let a = [(0, 0, 0, 0), (0, 1, 0, 0), (1, 0, 0, 1), (1, 1, 0, 1), (2, 0, 0, 2), (2, 1, 0, 2)];
        let mut b: Vec<_> = a.iter().rev().copied().collect();
        b.extend([(1, 1, 1, 0), (1, 2, 0, 0)]);
        let ((fa, da), (fb, db)) = (run(&a), run(&b));
        assert_eq!(tags(&da), tags(&db), "the same dataset whatever the arrival");
        assert_eq!(
            tags(&da).0,
            vec![0.0, 1.0, 10.0, 11.0],
            "versions 0 and 1, one batch per actor, in order"
        );
        assert_eq!(tags(&da).1, vec![100.0, 101.0, 110.0, 111.0], "every second arrival held out");
        // One refit queued at version 2, on versions 0 and 1; version 2 waits for policy 3's successor.
        let basis: Vec<u64> = fb.queued.iter().map(|q| q.basis).collect();
        assert_eq!(basis, vec![2]);
        assert_eq!(tags(&fb.queued[0].data), tags(&fa.queued[0].data));
        assert_eq!(fb.pending.len(), 2, "version 2's batches wait");
        assert_eq!(fb.next_point, 4);
    }

    #[test]
    fn the_last_policy_gets_a_final_fixed_refit_only_when_something_is_new() {
        let rc = ReprConfig { holdout: 0.5, dataset_trajectories: 100, ..cfg(Method::Arc) };
        let mut f = FixedRefits { every: 2, actors: 1, next_point: 2, ..FixedRefits::default() };
        let mut data = Dataset::new(1, 1, &rc);
        f.advance(&mut data, 0, false);
        for v in 0..3 {
            f.pending.insert((v, 0, 0, v), vec![traj(v as f32), traj(v as f32)]);
        }
        f.advance(&mut data, 3, true);
        let queued: Vec<(u64, bool)> = f.queued.iter().map(|q| (q.basis, q.last)).collect();
        assert_eq!(queued, vec![(2, false), (3, true)], "the point at 2, then the final one on version 2");
        assert!(!f.nothing_left);
        // A run whose last version is a refit point: that refit is the final one.
        let mut g = FixedRefits { every: 2, actors: 1, next_point: 2, ..FixedRefits::default() };
        let mut data = Dataset::new(1, 1, &rc);
        g.advance(&mut data, 0, false);
        g.pending.insert((0, 0, 0, 0), vec![traj(0.0), traj(0.0)]);
        g.pending.insert((1, 0, 0, 1), vec![traj(1.0), traj(1.0)]);
        g.advance(&mut data, 2, true);
        let queued: Vec<(u64, bool)> = g.queued.iter().map(|q| (q.basis, q.last)).collect();
        assert_eq!(queued, vec![(2, true)]);
    }

    #[test]
    fn a_refit_is_due_after_enough_trajectories_or_policy_versions() {
        let rc = cfg(Method::Vae);
        let mut s = RefitSchedule { new_train: 9, ..RefitSchedule::default() };
        assert_eq!(s.decide(&rc, None, 50, Instant::now()), Decision::Wait);
        s.new_train = 10;
        assert_eq!(s.decide(&rc, None, 50, Instant::now()), Decision::Refit);
        assert_eq!(s.new_train, 0);
        // Three new policy versions with some new data.
        s.new_train = 1;
        assert_eq!(s.decide(&rc, Some(2), 50, Instant::now()), Decision::Wait);
        assert_eq!(s.decide(&rc, Some(3), 50, Instant::now()), Decision::Refit);
        assert_eq!(s.versions_at_refit, 3);
        // A small dataset is refitted when all of it is new.
        s.new_train = 4;
        assert_eq!(s.decide(&rc, Some(3), 4, Instant::now()), Decision::Refit);
    }

    #[test]
    fn after_a_refit_the_next_waits_out_its_rest_but_the_final_one_does_not() {
        let rc = cfg(Method::Vae);
        let t0 = Instant::now();
        let mut s = RefitSchedule::default();
        // A 2 s refit at a share of 0.25 rests 6 s.
        s.rest_after(2.0, 0.25, t0);
        s.new_train = 100;
        assert_eq!(s.decide(&rc, None, 200, t0 + Duration::from_secs(5)), Decision::Wait);
        assert_eq!(s.decide(&rc, None, 200, t0 + Duration::from_secs(6)), Decision::Refit);
        // A share of 1 never rests.
        s.rest_after(2.0, 1.0, t0);
        s.new_train = 100;
        assert_eq!(s.decide(&rc, None, 200, t0), Decision::Refit);
        // The learner's final policy is refitted at once.
        s.rest_after(2.0, 0.1, t0);
        s.new_train = 1;
        s.finished = true;
        assert_eq!(s.decide(&rc, None, 200, t0), Decision::Refit);
        assert!(s.final_started);
    }

    #[test]
    fn arc_waits_for_a_policy_and_state_never_refits() {
        let mut s = RefitSchedule { new_train: 20, ..RefitSchedule::default() };
        assert_eq!(s.decide(&cfg(Method::Arc), None, 50, Instant::now()), Decision::Wait);
        assert_eq!(s.decide(&cfg(Method::State), Some(1), 50, Instant::now()), Decision::Wait);
        assert_eq!(s.decide(&cfg(Method::Arc), Some(1), 1, Instant::now()), Decision::Wait, "one trajectory");
        assert_eq!(s.decide(&cfg(Method::Arc), Some(1), 50, Instant::now()), Decision::Refit);
    }

    #[test]
    fn a_serve_only_server_never_refits_and_stops_with_the_learner() {
        let rc = ReprConfig { serve_only: true, ..cfg(Method::Arc) };
        let mut s = RefitSchedule { new_train: 100, ..RefitSchedule::default() };
        assert_eq!(s.decide(&rc, Some(30), 100, Instant::now()), Decision::Wait);
        s.finished = true;
        assert_eq!(s.decide(&rc, Some(31), 100, Instant::now()), Decision::Finish);
    }

    #[test]
    fn the_final_policy_gets_one_last_refit_on_what_is_new() {
        let rc = cfg(Method::Slowness);
        let mut s = RefitSchedule { new_train: 1, finished: true, ..RefitSchedule::default() };
        assert_eq!(s.decide(&rc, Some(1), 50, Instant::now()), Decision::Refit);
        assert!(s.final_started);
        assert_eq!(s.decide(&rc, Some(1), 50, Instant::now()), Decision::Finish, "nothing new after it");
        let mut state = RefitSchedule { new_train: 5, finished: true, ..RefitSchedule::default() };
        assert_eq!(state.decide(&cfg(Method::State), Some(1), 50, Instant::now()), Decision::Finish);
    }
}
