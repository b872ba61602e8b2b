//! `arcrl up <preset>`: starts the learner and N actor processes of one run, supervises them
//! (an actor that dies is restarted), streams a status line, and stops everything cleanly on
//! Ctrl-C or when training ends, leaving no shared-memory files behind.

use crate::launch::shm::{self, unique_prefix};
use crate::launch::supervisor::{
    role_args, sample_resources, stop_all, Health, Proc, Supervisor, MAX_ACTOR_RESTARTS,
    MAX_LEARNER_RESTARTS, MAX_REPSERVER_RESTARTS, RESOURCE_SAMPLE_PERIOD,
};
use anyhow::{Context, Result};
use arcrl_shared::config::{self, TrainConfig};
use arcrl_shared::ipc::{Limits, Transport};
use arcrl_shared::metrics::{fields, MetricsWriter, Record, Tail};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use serde_json::json;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Arguments of `arcrl up`.
#[derive(Args, Debug, Clone)]
pub struct UpArgs {
    /// Preset name (nav2d-wall, nav2d-rooms, wheeled, wheeled-rooms, ant, ant-5m, pusher, or a downstream preset such as shaping-wheeled) or a TOML file.
    #[arg(required_unless_present = "resume", conflicts_with = "resume")]
    pub preset: Option<String>,
    /// Continue a stopped or killed run in its directory: its config.toml (plus any `--set`, e.g.
    /// a larger `iterations`), the learner from its last checkpoint, φ from its last version; the
    /// metrics continue in the same files.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "run_dir")]
    pub resume: Option<PathBuf>,
    /// Actor processes (overrides `pipeline.actors`).
    #[arg(long)]
    pub actors: Option<usize>,
    /// A downstream run: serve the φ of this GCP run directory or pretrained source (frozen, the
    /// method `downstream.representation`) and start from its GCP (overrides `downstream.phi_from`).
    #[arg(long, value_name = "SOURCE_DIR")]
    pub phi_from: Option<PathBuf>,
    /// Override a config value, e.g. `--set iterations=50`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Let other hosts add actors with `arcrl join <ENDPOINT>`: a bridge (`arcrl bridge`) listens
    /// on this Zenoh endpoint, `tcp/<ip>:<port>` or `tls/<ip>:<port>` (with
    /// `pipeline.tls_certificate` and `pipeline.tls_private_key`; `pipeline.auth_dictionary` adds
    /// user/password authentication), loopback only unless
    /// `--set pipeline.listen_beyond_loopback=true`. Same as `--set pipeline.listen=<ENDPOINT>`.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Option<String>,
    /// Run directory (default `runs/<preset>-<unix time>`): config.toml, metrics.jsonl, checkpoints/, logs/.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Have the learner record where each batch's bytes were read from (see `arcrl learner --help`).
    #[arg(long)]
    pub verify_zero_copy: bool,
    /// No status line.
    #[arg(long)]
    pub quiet: bool,
    /// Check the config and, with a source (`--phi-from` or the preset's `downstream.phi_from`),
    /// the source against the task, then exit without starting anything: prints what would run,
    /// or the error naming the mismatch.
    #[arg(long, conflicts_with = "resume")]
    pub check: bool,
}

/// Longest wait for the representation server's final refit once the learner is done.
const FINAL_REFIT_TIMEOUT: Duration = Duration::from_secs(600);

/// Resolves the config of `arcrl up` (preset or resumed run, `--actors`, `--set`, unique prefix).
pub fn resolve(args: &UpArgs) -> Result<TrainConfig> {
    let mut overrides = args.overrides.clone();
    if let Some(n) = args.actors {
        overrides.push(format!("pipeline.actors={n}"));
    }
    if let Some(endpoint) = &args.listen {
        overrides.push(format!("pipeline.listen={}", toml::Value::String(endpoint.clone())));
    }
    if let Some(src) = &args.phi_from {
        if args.resume.is_some() {
            anyhow::bail!("--phi-from applies to a new run; a resumed run keeps the source it started with");
        }
        overrides.push(format!("downstream.phi_from={}", toml::Value::String(src.display().to_string())));
    }
    if let Some(dir) = &args.resume {
        let path = RunDir::new(dir).config();
        if !path.exists() {
            anyhow::bail!("--resume {}: no config.toml there; is it a run directory?", dir.display());
        }
        // The old processes are gone: a fresh prefix keeps clear of anything they left.
        overrides.push("pipeline.prefix=\"\"".into());
        let mut cfg = config::load(&path.display().to_string(), &overrides)?;
        cfg.pipeline.prefix = unique_prefix();
        return refuse_deterministic_hub(cfg);
    }
    let preset = args.preset.as_deref().context("a preset (or --resume <run-dir>) is needed")?;
    let mut cfg = config::load(preset, &overrides)?;
    if cfg.pipeline.prefix.is_empty() {
        cfg.pipeline.prefix = unique_prefix();
    }
    refuse_deterministic_hub(cfg)
}

/// A run other hosts join takes whichever actors are there, so it cannot be deterministic: the
/// deterministic mode waits for a batch from each of the run's own `pipeline.actors`.
fn refuse_deterministic_hub(cfg: TrainConfig) -> Result<TrainConfig> {
    if cfg.pipeline.deterministic && !cfg.pipeline.listen.is_empty() {
        anyhow::bail!(
            "`--listen` lets other hosts' actors join and leave, which `pipeline.deterministic` (the default of this \
             preset) cannot follow: add `--set pipeline.deterministic=false`"
        );
    }
    Ok(cfg)
}

/// Status of the newest learner iteration and of every process's latest wait, read
/// incrementally from `metrics.jsonl`: what the status line shows and the watchdog judges.
struct Status {
    tail: Tail,
    last: Option<Record>,
    /// When the newest iteration record was seen (or the run started).
    progress_at: Instant,
    /// Seconds between consecutive iteration records.
    intervals: Vec<f64>,
    /// Each process's newest `waiting` record, while it is newer than the process's other records.
    waits: std::collections::BTreeMap<String, Record>,
}

impl Default for Status {
    fn default() -> Self {
        Self {
            tail: Tail::default(),
            last: None,
            progress_at: Instant::now(),
            intervals: Vec::new(),
            waits: Default::default(),
        }
    }
}

/// Shortest time without an iteration before the status line says who waits on what.
const STALL_WARNING_MIN: Duration = Duration::from_secs(60);

impl Status {
    fn update(&mut self, path: &Path) {
        for r in self.tail.read(path) {
            if r.kind == "waiting" {
                self.waits.insert(r.process.clone(), r);
                continue;
            }
            self.waits.remove(&r.process);
            if r.is("learner", "iteration") {
                let now = Instant::now();
                if self.last.is_some() {
                    self.intervals.push((now - self.progress_at).as_secs_f64());
                }
                self.progress_at = now;
                self.last = Some(r);
            }
        }
    }

    /// How long no iteration has completed, when that is longer than 10 × the median time
    /// between iterations (at least [`STALL_WARNING_MIN`]).
    fn stalled(&self) -> Option<Duration> {
        let mut sorted = self.intervals.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
        let bound = STALL_WARNING_MIN.max(Duration::from_secs_f64(10.0 * median));
        let since = self.progress_at.elapsed();
        (since > bound).then_some(since)
    }

    /// Who is waiting on what, from each process's newest `waiting` record.
    fn waiting_on(&self) -> String {
        if self.waits.is_empty() {
            return "no process reports a wait".into();
        }
        let parts: Vec<String> =
            self.waits.iter().map(|(p, r)| format!("{p} {}", crate::launch::monitor::wait_text(r))).collect();
        parts.join("; ")
    }

    fn line(&self, total: usize, alive: usize, actors: usize, restarts: u32, elapsed: f64) -> String {
        let Some(v) = &self.last else {
            return format!("starting… {alive}/{actors} actors up, {elapsed:.0} s");
        };
        let f = |k: &str| v.f64(k).unwrap_or(f64::NAN);
        if v.step == 0 {
            // A downstream run's evaluation of its starting policy, before any update.
            let eval =
                v.f64("eval_success_rate").map(|s| format!(", eval success {s:.2}")).unwrap_or_default();
            return format!(
                "[   0/{total}] starting policy{eval} | actors {alive}/{actors} | {elapsed:.0} s"
            );
        }
        let succ = v.f64("success_rate").map(|s| format!(" success {s:.2}")).unwrap_or_default();
        let eval = v.f64("eval_success_rate").map(|s| format!(" (eval {s:.2})")).unwrap_or_default();
        format!(
            "[{:>4}/{total}] return {:.3}{succ}{eval} kl {:.4} lag {:.1} | {:.0} steps/s | actors {alive}/{actors}, restarts {restarts} | {elapsed:.0} s",
            f("iteration"),
            f("return_mean"),
            f("kl"),
            f("lag_mean"),
            f("env_steps") / f("elapsed_s").max(1e-9),
        )
    }
}

/// Refuses to resume a run that has nothing left to do: its learner checkpoint has every
/// iteration and `metrics.jsonl` records the last one. A checkpoint that is complete but whose last
/// iteration line was lost (a crash between the two) is resumed: the learner writes the line it
/// kept and finishes at once.
fn check_resumable(run: &RunDir, iterations: u64) -> Result<()> {
    let state = run.learner_state();
    if !state.exists() {
        return Ok(());
    }
    let done: u64 = arcrl_shared::nn::checkpoint::load(&state)?
        .metadata
        .get("version")
        .and_then(|v| v.parse().ok())
        .with_context(|| format!("{}: no version in the learner checkpoint", state.display()))?;
    let logged = arcrl_learner::pipeline::last_logged_iteration(run);
    if done >= iterations && logged >= done {
        anyhow::bail!(
            "{} already completed {done} of its {iterations} iterations; continue it with --set iterations=<more>",
            run.root().display()
        );
    }
    Ok(())
}

/// Runs `arcrl up`: returns when training ends, a process fails for good, or on Ctrl-C.
pub fn run(args: UpArgs) -> Result<()> {
    let cfg = resolve(&args)?;
    if args.check {
        return check(cfg);
    }
    if cfg.mpc.enabled {
        return run_in_process(&args, &cfg, "mpc", "a model-based MPC", crate::methods::mpc::run);
    }
    if cfg.ppoc.enabled {
        return run_in_process(&args, &cfg, "ppoc", "an option-critic", crate::methods::ppoc::run);
    }
    if let Some(dir) = &args.resume {
        check_resumable(&RunDir::new(dir), cfg.iterations as u64)?;
        return run_resolved(cfg, dir, args.verify_zero_copy, args.quiet);
    }
    let run_dir = args.run_dir.clone().unwrap_or_else(|| default_run_dir(&cfg.env));
    if RunDir::new(&run_dir).learner_state().exists() {
        anyhow::bail!(
            "{} already holds a run; continue it with `arcrl up --resume {}` or choose another --run-dir",
            run_dir.display(),
            run_dir.display()
        );
    }
    let cfg = if cfg.downstream.is_downstream() { crate::downstream::prepare(cfg, &run_dir)? } else { cfg };
    run_resolved(cfg, &run_dir, args.verify_zero_copy, args.quiet)
}

/// `arcrl up --check`: everything a start checks, with the source's files prepared in a
/// temporary directory, and one line saying what would run.
fn check(cfg: TrainConfig) -> Result<()> {
    let tmp = tempfile::tempdir().context("a temporary directory for the check")?;
    let source = cfg.downstream.phi_from.clone();
    let cfg = if cfg.downstream.is_downstream() { crate::downstream::prepare(cfg, tmp.path())? } else { cfg };
    let uses = if source.is_empty() {
        "no source".to_string()
    } else {
        let mut parts = Vec::new();
        if cfg.repr.serve_only {
            parts.push(format!("serves its φ ({})", cfg.repr.method.name()));
        }
        if cfg.env_config.commander.is_some() {
            parts.push(format!("commands its GCP through {:?} goals", cfg.hrl.scheme));
        } else if cfg.downstream.init_policy {
            parts.push("starts from its GCP".into());
        }
        format!(
            "source {source}: {}",
            if parts.is_empty() { "nothing used".into() } else { parts.join(", ") }
        )
    };
    println!(
        "arcrl up --check: ok: {} for {} iterations of {} trajectories, policy input {:?}, {uses}",
        cfg.env, cfg.iterations, cfg.trajectories_per_iteration, cfg.policy_input
    );
    Ok(())
}

/// `runs/<name>-<unix time>`: where a run goes without `--run-dir`.
pub(crate) fn default_run_dir(name: &str) -> PathBuf {
    let t =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    PathBuf::from(format!("runs/{name}-{t}"))
}

/// A comparison method that runs in this one process and keeps no checkpoint to resume from:
/// model-based MPC ([`crate::methods::mpc`]) or option-critic ([`crate::methods::ppoc`]).
fn run_in_process(
    args: &UpArgs,
    cfg: &TrainConfig,
    short: &str,
    what: &str,
    run: fn(&TrainConfig, &Path, bool) -> Result<()>,
) -> Result<()> {
    if let Some(dir) = &args.resume {
        anyhow::bail!(
            "{} is {what} run (`{short}.enabled`), which keeps no checkpoint: start it again in a new --run-dir",
            dir.display()
        );
    }
    let run_dir = args.run_dir.clone().unwrap_or_else(|| default_run_dir(&format!("{short}-{}", cfg.env)));
    if RunDir::new(&run_dir).metrics().exists() {
        anyhow::bail!("{} already holds a run; choose another --run-dir", run_dir.display());
    }
    run(cfg, &run_dir, args.quiet)
}

/// [`run`] on a resolved config.
pub fn run_resolved(cfg: TrainConfig, run_dir: &Path, verify_zero_copy: bool, quiet: bool) -> Result<()> {
    let dir = RunDir::new(run_dir);
    std::fs::create_dir_all(dir.logs())?;
    std::fs::write(dir.config(), toml::to_string(&cfg)?)?;
    let exe = std::env::current_exe().context("locating the arcrl executable")?;
    let prefix = cfg.pipeline.prefix.clone();
    let actors = cfg.pipeline.actors;
    let dead = shm::remove_dead_runs();
    if !dead.is_empty() && !quiet {
        eprintln!("arcrl up: removed {} shared-memory files of earlier runs that were killed", dead.len());
    }
    // Our own node: installs the SIGINT/SIGTERM handler that `terminating` reads.
    let transport = Transport::new(&prefix, "up", Limits { actors })?;
    shm::restrict_to_user(&prefix)?;
    let mut sup = Supervisor::new(
        exe,
        dir.clone(),
        MetricsWriter::open(run_dir, "up")?,
        std::io::stderr().is_terminal(),
    );
    sup.log.go_live(&transport)?;
    let tty = sup.tty;
    let role = |role: &str| role_args(role, &dir);
    let mut learner_args = role("learner");
    if verify_zero_copy {
        learner_args.push("--verify-zero-copy".into());
    }
    let mut learner = Proc::new("learner", learner_args);
    learner.spawn(&mut sup)?;
    let mut procs: Vec<Proc> = (0..actors)
        .map(|i| {
            let mut a = role("actor");
            a.extend(["--actor-id".into(), i.to_string()]);
            Proc::new(format!("actor-{i}"), a)
        })
        .collect();
    for p in &mut procs {
        p.spawn(&mut sup)?;
    }
    let mut repserver = cfg.repr.enabled.then(|| Proc::new("repserver", role("repserver")));
    if let Some(r) = &mut repserver {
        r.spawn(&mut sup)?;
    }
    let mut bridge = (!cfg.pipeline.listen.is_empty()).then(|| Proc::new("bridge", role("bridge")));
    if let Some(b) = &mut bridge {
        b.spawn(&mut sup)?;
    }
    // After the learner's last iteration the representation server runs its final refit.
    let mut learner_done: Option<Instant> = None;
    if !quiet {
        eprintln!("arcrl up: {} with {actors} actors, run directory {}", cfg.env, run_dir.display());
    }

    let start = Instant::now();
    let mut status = Status::default();
    let mut last_print = Instant::now() - Duration::from_secs(60);
    let mut last_sample: Option<Instant> = None;
    let mut last_status = Instant::now();
    let stall_limit =
        (cfg.pipeline.stall_timeout_s > 0).then(|| Duration::from_secs(cfg.pipeline.stall_timeout_s));
    let mut samples = 0u64;
    let log_of = |name: &str| dir.log(name).display().to_string();
    let outcome: Result<()> = loop {
        std::thread::sleep(Duration::from_millis(100));
        sup.log.beat();
        if transport.terminating() {
            break Err(
                Interrupted { run_dir: run_dir.to_path_buf(), iteration: 0, total: cfg.iterations }.into()
            );
        }
        if let Some(done) = learner_done {
            let final_refit_running = match &mut repserver {
                Some(r) => r.alive()?,
                None => false,
            };
            if !final_refit_running {
                break Ok(());
            }
            if done.elapsed() > FINAL_REFIT_TIMEOUT {
                break Err(anyhow::anyhow!(
                    "the representation server did not finish within {FINAL_REFIT_TIMEOUT:?} of the learner"
                ));
            }
        } else {
            match learner.check(MAX_LEARNER_RESTARTS, &mut sup)? {
                Health::Running => {}
                Health::Finished => {
                    // A learner that exits cleanly short of its iterations was stopped by a
                    // signal of its own, not by this run: say so instead of calling the run done.
                    let reached = arcrl_learner::pipeline::last_logged_iteration(&dir);
                    if reached < cfg.iterations as u64 {
                        break Err(anyhow::anyhow!(
                            "the learner stopped at iteration {reached} of {} without this run asking it to; \
                             `arcrl up --resume {}` continues it",
                            cfg.iterations,
                            run_dir.display()
                        ));
                    }
                    learner_done = Some(Instant::now());
                    if !quiet && !cfg.repr.serve_only && repserver.as_ref().is_some_and(Proc::is_running) {
                        eprintln!(
                            "{}arcrl up: training done; waiting for the final φ refit",
                            if tty { "\n" } else { "" }
                        );
                    }
                }
                Health::GaveUp => {
                    break Err(anyhow::anyhow!("the learner keeps failing; see {}", log_of("learner")))
                }
                Health::CannotCheckpoint => break Err(CannotCheckpoint::of("learner", &dir).into()),
            }
            if let Some(r) = repserver.as_mut().filter(|_| learner_done.is_none()) {
                match r.check(MAX_REPSERVER_RESTARTS, &mut sup)? {
                    Health::GaveUp => {
                        break Err(anyhow::anyhow!(
                            "the representation server keeps dying; see {}",
                            log_of("repserver")
                        ))
                    }
                    Health::CannotCheckpoint => break Err(CannotCheckpoint::of("repserver", &dir).into()),
                    Health::Running | Health::Finished => {}
                }
            }
        }
        if let Some(b) = bridge.as_mut().filter(|_| learner_done.is_none()) {
            if b.check(MAX_REPSERVER_RESTARTS, &mut sup)? == Health::GaveUp {
                break Err(anyhow::anyhow!("the bridge keeps dying; see {}", log_of("bridge")));
            }
        }
        let mut gave_up = None;
        for p in &mut procs {
            if p.check(MAX_ACTOR_RESTARTS, &mut sup)? == Health::GaveUp {
                gave_up = Some(p.name.clone());
                break;
            }
        }
        if let Some(name) = gave_up {
            break Err(anyhow::anyhow!("{name} keeps dying; see {}", log_of(&name)));
        }
        if last_sample.is_none_or(|t| t.elapsed() >= RESOURCE_SAMPLE_PERIOD) {
            let mut watched: Vec<&Proc> = procs.iter().collect();
            watched.push(&learner);
            watched.extend(repserver.as_ref());
            watched.extend(bridge.as_ref());
            sample_resources(&mut sup, &watched, &prefix, samples)?;
            samples += 1;
            last_sample = Some(Instant::now());
        }
        if last_status.elapsed() >= Duration::from_secs(1) {
            status.update(&dir.metrics());
            last_status = Instant::now();
            let since = status.progress_at.elapsed();
            if learner_done.is_none() && stall_limit.is_some_and(|limit| since > limit) {
                break Err(Stalled {
                    run_dir: run_dir.to_path_buf(),
                    seconds: since.as_secs(),
                    waiting: status.waiting_on(),
                }
                .into());
            }
        }
        if !quiet && last_print.elapsed() > Duration::from_secs(if tty { 1 } else { 5 }) {
            let alive = procs.iter().filter(|p| p.is_running()).count();
            let mut line =
                status.line(cfg.iterations, alive, actors, sup.restarts, start.elapsed().as_secs_f64());
            if let Some(s) = status.stalled().filter(|_| learner_done.is_none()) {
                line = format!("{line} | no iteration for {} s: {}", s.as_secs(), status.waiting_on());
            }
            if tty {
                eprint!("\r\x1b[2K{line}");
                let _ = std::io::stderr().flush();
            } else {
                eprintln!("{line}");
            }
            last_print = Instant::now();
        }
    };
    if !quiet && tty {
        eprintln!();
    }

    let mut all: Vec<&mut Proc> = procs.iter_mut().collect();
    all.push(&mut learner);
    all.extend(repserver.as_mut());
    all.extend(bridge.as_mut());
    stop_all(&mut all)?;
    let (outcome, how) = stopped_at(outcome, &dir);
    sup.log.write("exit", sup.restarts as u64, fields(json!({"outcome": how})))?;
    let restarts = sup.restarts;
    drop(sup); // its metrics publisher goes before the node
               // Dead-node cleanup for any process that did not exit cleanly, then drop our own node.
    transport.node.try_cleanup_dead_nodes();
    drop(transport);
    shm::remove_leftovers(&prefix);
    status.update(&dir.metrics());
    if !quiet {
        eprintln!("{}", status.line(cfg.iterations, 0, actors, restarts, start.elapsed().as_secs_f64()));
    }
    if !quiet && outcome.is_ok() {
        eprintln!("arcrl up: done, {}", run_dir.display());
    }
    outcome
}

/// The run's outcome once every process has stopped, with the iteration an interruption or a
/// refused checkpoint stopped it at: the newest one its checkpoint and metrics both hold, i.e. the
/// learner's (a resumed run's count goes on from where it was resumed), and the `exit` record's
/// text for it.
fn stopped_at(outcome: Result<()>, run: &RunDir) -> (Result<()>, String) {
    let last = arcrl_learner::pipeline::last_logged_iteration(run);
    let outcome = outcome.map_err(|e| match e.downcast::<Interrupted>() {
        Ok(i) => Interrupted { iteration: last, ..i }.into(),
        Err(e) => match e.downcast::<CannotCheckpoint>() {
            Ok(c) => CannotCheckpoint { iteration: last, ..c }.into(),
            Err(e) => e,
        },
    });
    let how = match &outcome {
        Ok(()) => "finished".to_string(),
        Err(e) => e.to_string(),
    };
    (outcome, how)
}

/// `arcrl up` stopped by SIGINT or SIGTERM: every process was stopped cleanly and the run can
/// continue. `arcrl` prints it without "Error:" and exits with [`arcrl_shared::exit::INTERRUPTED`].
#[derive(Debug)]
pub struct Interrupted {
    /// The run directory.
    pub run_dir: PathBuf,
    /// The newest completed iteration.
    pub iteration: u64,
    /// The iterations the run was asked for.
    pub total: usize,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "interrupted after iteration {} of {}; continue with `arcrl up --resume {}`",
            self.iteration,
            self.total,
            self.run_dir.display()
        )
    }
}

impl std::error::Error for Interrupted {}

/// No iteration completed within `pipeline.stall_timeout_s`: every process was stopped, its
/// checkpoints are intact, and the error says who was waiting on what.
#[derive(Debug)]
pub struct Stalled {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Seconds without an iteration.
    pub seconds: u64,
    /// Who was waiting on what.
    pub waiting: String,
}

impl std::fmt::Display for Stalled {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "no iteration completed for {} s (pipeline.stall_timeout_s): {}. Every process was \
             stopped and the checkpoints are intact; after fixing the cause continue with \
             `arcrl up --resume {}`",
            self.seconds,
            self.waiting,
            self.run_dir.display()
        )
    }
}

impl std::error::Error for Stalled {}

/// The learner or the representation server stopped because the file system refused its
/// checkpoint (disk full, quota, read-only): the run stops rather than restart it into the same
/// failure, and the last checkpoint written (atomically) is intact, so the run can be resumed.
#[derive(Debug)]
pub struct CannotCheckpoint {
    /// The process that could not write.
    pub name: String,
    /// Its error, from the last `Error:` line of its log.
    pub reason: String,
    /// The run directory.
    pub run_dir: PathBuf,
    /// The newest completed iteration.
    pub iteration: u64,
}

impl CannotCheckpoint {
    /// What `name` reported in its log (iteration filled in once the run has stopped).
    fn of(name: &str, dir: &RunDir) -> Self {
        let log = std::fs::read_to_string(dir.log(name)).unwrap_or_default();
        let reason =
            log.lines().rev().find_map(|l| l.strip_prefix("Error: ")).unwrap_or("see its log").to_string();
        Self { name: name.into(), reason, run_dir: dir.root().to_path_buf(), iteration: 0 }
    }
}

impl std::fmt::Display for CannotCheckpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the {} could not write its checkpoint ({}). The run stopped after iteration {}; its \
             checkpoints are intact: free space in (or give write access to) {}, then continue with \
             `arcrl up --resume {}`",
            self.name,
            self.reason,
            self.iteration,
            self.run_dir.display(),
            self.run_dir.display()
        )
    }
}

impl std::error::Error for CannotCheckpoint {}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_learner::checkpoint::{save_learner, Counters};
    use arcrl_learner::update::{Evaluator, Learner};
    use arcrl_shared::metrics::MetricsWriter;

    #[test]
    fn a_complete_run_is_refused_unless_its_last_iteration_line_was_lost() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        std::fs::create_dir_all(run.checkpoints()).unwrap();
        let cfg = arcrl_shared::config::load("nav2d-wall", &["iterations=3".into()]).unwrap();
        let mut learner = Learner::new(cfg.clone()).unwrap();
        learner.version = 3;
        let evaluator = Evaluator::new(&cfg, 2).unwrap();
        save_learner(&run.learner_state(), &learner, &evaluator, &Counters::default()).unwrap();
        let mut metrics = MetricsWriter::open(run.root(), "learner").unwrap();
        for it in 1..=2 {
            metrics.write("iteration", it, serde_json::Map::new()).unwrap();
        }
        // Checkpointed at 3, logged up to 2: the crash fell between the two; resumable.
        check_resumable(&run, 3).unwrap();
        metrics.write("iteration", 3, serde_json::Map::new()).unwrap();
        let e = check_resumable(&run, 3).unwrap_err().to_string();
        assert!(e.contains("already completed 3 of its 3"), "{e}");
        // More iterations asked for: resumable again.
        check_resumable(&run, 5).unwrap();
    }

    #[test]
    fn an_interrupted_resumed_run_reports_the_learners_iteration() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        // A run resumed at 380 that logged two more iterations before the interruption.
        let mut metrics = MetricsWriter::open(run.root(), "learner").unwrap();
        for it in 1..=382 {
            metrics.write("iteration", it, serde_json::Map::new()).unwrap();
        }
        let stop = Interrupted { run_dir: dir.path().into(), iteration: 0, total: 2000 };
        let (outcome, how) = stopped_at(Err(stop.into()), &run);
        assert!(how.starts_with("interrupted after iteration 382 of 2000"), "{how}");
        assert_eq!(outcome.unwrap_err().to_string(), how);
        let (outcome, how) = stopped_at(Ok(()), &run);
        assert!(outcome.is_ok());
        assert_eq!(how, "finished");
    }
}
