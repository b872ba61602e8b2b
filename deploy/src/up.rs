//! `arcrl up <preset>`: starts the learner and N actor processes of one run, supervises them
//! (an actor that dies is restarted), streams a status line, and stops everything cleanly on
//! Ctrl-C or when training ends, leaving no shared-memory files behind.

use anyhow::{Context, Result};
use arcrl_shared::config::{self, TrainConfig};
use arcrl_shared::ipc::{Limits, Transport};
use arcrl_shared::metrics::MetricsWriter;
use clap::Args;
use serde_json::{json, Value};
use std::fs::File;
use std::io::{IsTerminal, Read, Seek, SeekFrom, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `arcrl up`.
#[derive(Args, Debug, Clone)]
pub struct UpArgs {
    /// Preset name (nav2d-wall, nav2d-rooms, wheeled, wheeled-rooms, ant, pusher) or a TOML file.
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
    /// Override a config value, e.g. `--set iterations=50`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory (default `runs/<preset>-<unix time>`): config.toml, metrics.jsonl, checkpoints/, logs/.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Have the learner record where each batch's bytes were read from (see `arcrl learner --help`).
    #[arg(long)]
    pub verify_zero_copy: bool,
    /// No status line.
    #[arg(long)]
    pub quiet: bool,
}

/// What starting and restarting a run's processes needs.
struct Ctx {
    exe: PathBuf,
    run_dir: PathBuf,
    log: MetricsWriter,
    restarts: u32,
    tty: bool,
}

/// A child process of the run and how to start it again.
struct Proc {
    name: String,
    args: Vec<String>,
    child: Option<Child>,
    incarnation: u32,
}

impl Proc {
    fn spawn(&mut self, ctx: &mut Ctx) -> Result<()> {
        let (exe, run_dir) = (ctx.exe.as_path(), ctx.run_dir.as_path());
        let out = File::options()
            .create(true)
            .append(true)
            .open(run_dir.join("logs").join(format!("{}.log", self.name)))?;
        let mut args = self.args.clone();
        if self.name.starts_with("actor") {
            args.extend(["--incarnation".into(), self.incarnation.to_string()]);
        }
        // The learner continues from its checkpoint whenever there is one: `--resume`, or a
        // restart after it died (a fresh run refuses a directory that already has one).
        if self.name == "learner" && arcrl_learner::checkpoint::path(run_dir).exists() {
            args.push("--resume".into());
        }
        let mut command = Command::new(exe);
        command.args(&args).stdin(Stdio::null()).stdout(out.try_clone()?).stderr(out);
        // If `arcrl up` itself dies (SIGKILL included), its processes get SIGTERM and stop cleanly
        // instead of waiting forever for a run nobody supervises.
        // SAFETY: prctl(2) is async-signal-safe and touches only the child being started.
        unsafe {
            command.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = command.spawn().with_context(|| format!("starting {} ({})", self.name, exe.display()))?;
        ctx.log.write(
            "spawn",
            self.incarnation as u64,
            json!({"name": self.name, "pid": child.id(), "incarnation": self.incarnation})
                .as_object()
                .cloned()
                .unwrap_or_default(),
        )?;
        self.child = Some(child);
        Ok(())
    }

    /// Counts a death, records it, and starts the process again; false once it died too often.
    fn restart(&mut self, status: ExitStatus, max: u32, ctx: &mut Ctx) -> Result<bool> {
        ctx.restarts += 1;
        self.incarnation += 1;
        eprintln!(
            "{}arcrl up: {} exited ({status}); restarting (incarnation {})",
            if ctx.tty { "\n" } else { "" },
            self.name,
            self.incarnation
        );
        ctx.log.write(
            "restart",
            ctx.restarts as u64,
            json!({"name": self.name, "exit": status.to_string(), "incarnation": self.incarnation})
                .as_object()
                .cloned()
                .unwrap_or_default(),
        )?;
        if self.incarnation > max {
            return Ok(false);
        }
        self.spawn(ctx)?;
        Ok(true)
    }

    fn poll(&mut self) -> Result<Option<ExitStatus>> {
        match &mut self.child {
            Some(c) => Ok(c.try_wait()?),
            None => Ok(None),
        }
    }

    fn signal(&self, sig: i32) {
        if let Some(c) = &self.child {
            // SAFETY: kill(2) on our own child's pid; a stale pid only yields ESRCH.
            unsafe {
                libc::kill(c.id() as i32, sig);
            }
        }
    }
}

/// Restarts of one process before `arcrl up` gives up on the run: a process that keeps dying
/// has a bug or a broken config, not bad luck.
const MAX_ACTOR_RESTARTS: u32 = 100;
/// See [`MAX_ACTOR_RESTARTS`]; the learner resumes from its checkpoint each time.
const MAX_LEARNER_RESTARTS: u32 = 20;
/// See [`MAX_ACTOR_RESTARTS`].
const MAX_REPSERVER_RESTARTS: u32 = 20;

/// Longest wait for the representation server's final refit once the learner is done.
const FINAL_REFIT_TIMEOUT: Duration = Duration::from_secs(600);

/// A per-run iceoryx2 prefix: unique across concurrent runs on the host.
fn unique_prefix() -> String {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    format!("arcrl{}x{:x}_", std::process::id(), nanos % 0xffff_ffff)
}

/// Files of the run's iceoryx2 prefix still on disk (shared memory and iceoryx2's own state).
pub fn leftover_files(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut scan = |dir: &Path| {
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if name.starts_with(prefix) {
                    out.push(e.path());
                }
            }
        }
    };
    scan(Path::new("/dev/shm"));
    for sub in ["", "services", "nodes", "tmp"] {
        scan(&Path::new("/tmp/iceoryx2").join(sub));
    }
    out
}

/// Makes every file of the run's prefix owner-only. iceoryx2 creates its node-counter segment
/// (`<prefix>…global_mgmt`) readable and writable by everyone (`enable_global_access(true)`, so
/// that several users can share a domain); a run's domain is its own, and `arcrl up` creates
/// that segment before any other process of the run exists, so narrowing it here covers the run.
/// Everything else iceoryx2 creates is already owner-only.
fn restrict_to_user(prefix: &str) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    for f in leftover_files(prefix) {
        let meta = std::fs::metadata(&f).with_context(|| format!("reading {}", f.display()))?;
        let mode = meta.permissions().mode();
        if mode & 0o077 != 0 {
            std::fs::set_permissions(&f, std::fs::Permissions::from_mode(mode & 0o700))
                .with_context(|| format!("making {} owner-only", f.display()))?;
        }
    }
    Ok(())
}

/// Resolves the config of `arcrl up` (preset or resumed run, `--actors`, `--set`, unique prefix).
pub fn resolve(args: &UpArgs) -> Result<TrainConfig> {
    let mut overrides = args.overrides.clone();
    if let Some(n) = args.actors {
        overrides.push(format!("pipeline.actors={n}"));
    }
    if let Some(dir) = &args.resume {
        let path = dir.join("config.toml");
        if !path.exists() {
            anyhow::bail!("--resume {}: no config.toml there; is it a run directory?", dir.display());
        }
        // The old processes are gone: a fresh prefix keeps clear of anything they left.
        overrides.push("pipeline.prefix=\"\"".into());
        let mut cfg = config::load(&path.display().to_string(), &overrides)?;
        cfg.pipeline.prefix = unique_prefix();
        return Ok(cfg);
    }
    let preset = args.preset.as_deref().context("a preset (or --resume <run-dir>) is needed")?;
    let mut cfg = config::load(preset, &overrides)?;
    if cfg.pipeline.prefix.is_empty() {
        cfg.pipeline.prefix = unique_prefix();
    }
    Ok(cfg)
}

/// Status of the newest learner iteration, read incrementally from `metrics.jsonl`.
#[derive(Default)]
struct Status {
    offset: u64,
    partial: String,
    last: Option<Value>,
}

impl Status {
    fn update(&mut self, path: &Path) {
        let Ok(mut f) = File::open(path) else { return };
        if f.seek(SeekFrom::Start(self.offset)).is_err() {
            return;
        }
        let mut buf = String::new();
        if let Ok(n) = f.read_to_string(&mut buf) {
            self.offset += n as u64;
        }
        self.partial.push_str(&buf);
        while let Some(i) = self.partial.find('\n') {
            let line: String = self.partial.drain(..=i).collect();
            if let Ok(v) = serde_json::from_str::<Value>(&line) {
                if v["process"] == "learner" && v["kind"] == "iteration" {
                    self.last = Some(v);
                }
            }
        }
    }

    fn line(&self, total: usize, alive: usize, actors: usize, restarts: u32, elapsed: f64) -> String {
        let Some(v) = &self.last else {
            return format!("starting… {alive}/{actors} actors up, {elapsed:.0} s");
        };
        let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        let succ = v["success_rate"].as_f64().map(|s| format!(" success {s:.2}")).unwrap_or_default();
        let eval = v["eval_success_rate"].as_f64().map(|s| format!(" (eval {s:.2})")).unwrap_or_default();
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

/// Runs `arcrl up`: returns when training ends, a process fails for good, or on Ctrl-C.
pub fn run(args: UpArgs) -> Result<()> {
    let cfg = resolve(&args)?;
    if let Some(dir) = &args.resume {
        let state = arcrl_learner::checkpoint::path(dir);
        if state.exists() {
            let done: u64 = arcrl_shared::nn::checkpoint::load(&state)?
                .metadata
                .get("version")
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{}: no version in the learner checkpoint", state.display()))?;
            if done >= cfg.iterations as u64 {
                anyhow::bail!(
                    "{} already completed {done} of its {} iterations; continue it with --set iterations=<more>",
                    dir.display(),
                    cfg.iterations
                );
            }
        }
        return run_resolved(cfg, dir, args.verify_zero_copy, args.quiet);
    }
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!("runs/{}-{t}", cfg.env))
    });
    if arcrl_learner::checkpoint::path(&run_dir).exists() {
        anyhow::bail!(
            "{} already holds a run; continue it with `arcrl up --resume {}` or choose another --run-dir",
            run_dir.display(),
            run_dir.display()
        );
    }
    run_resolved(cfg, &run_dir, args.verify_zero_copy, args.quiet)
}

/// [`run`] on a resolved config.
pub fn run_resolved(cfg: TrainConfig, run_dir: &Path, verify_zero_copy: bool, quiet: bool) -> Result<()> {
    std::fs::create_dir_all(run_dir.join("logs"))?;
    let config_path = run_dir.join("config.toml");
    std::fs::write(&config_path, toml::to_string(&cfg)?)?;
    let exe = std::env::current_exe().context("locating the arcrl executable")?;
    let prefix = cfg.pipeline.prefix.clone();
    let actors = cfg.pipeline.actors;
    // Our own node: installs the SIGINT/SIGTERM handler that `terminating` reads.
    let transport = Transport::new(&prefix, "up", Limits { actors })?;
    restrict_to_user(&prefix)?;
    let mut ctx = Ctx {
        exe,
        run_dir: run_dir.to_path_buf(),
        log: MetricsWriter::open(run_dir, "up")?,
        restarts: 0,
        tty: std::io::stderr().is_terminal(),
    };
    ctx.log.go_live(&transport)?;
    let tty = ctx.tty;
    let common = |role: &str| {
        vec![
            role.to_string(),
            "--config".into(),
            config_path.display().to_string(),
            "--run-dir".into(),
            run_dir.display().to_string(),
        ]
    };
    let mut learner_args = common("learner");
    if verify_zero_copy {
        learner_args.push("--verify-zero-copy".into());
    }
    let mut learner = Proc { name: "learner".into(), args: learner_args, child: None, incarnation: 0 };
    learner.spawn(&mut ctx)?;
    let mut procs: Vec<Proc> = (0..actors)
        .map(|i| {
            let mut a = common("actor");
            a.extend(["--actor-id".into(), i.to_string()]);
            Proc { name: format!("actor-{i}"), args: a, child: None, incarnation: 0 }
        })
        .collect();
    for p in &mut procs {
        p.spawn(&mut ctx)?;
    }
    let mut repserver = cfg.repr.enabled.then(|| Proc {
        name: "repserver".into(),
        args: common("repserver"),
        child: None,
        incarnation: 0,
    });
    if let Some(r) = &mut repserver {
        r.spawn(&mut ctx)?;
    }
    // After the learner's last iteration the representation server runs its final refit.
    let mut learner_done: Option<Instant> = None;
    if !quiet {
        eprintln!("arcrl up: {} with {actors} actors, run directory {}", cfg.env, run_dir.display());
    }

    let start = Instant::now();
    let mut status = Status::default();
    let mut last_print = Instant::now() - Duration::from_secs(60);
    let outcome: Result<()> = loop {
        std::thread::sleep(Duration::from_millis(100));
        ctx.log.beat();
        if transport.terminating() {
            break Err(anyhow::anyhow!("interrupted"));
        }
        if learner_done.is_none() {
            if let Some(st) = learner.poll()? {
                if st.success() {
                    learner.child = None;
                    learner_done = Some(Instant::now());
                    if !quiet && repserver.as_ref().is_some_and(|r| r.child.is_some()) {
                        eprintln!(
                            "{}arcrl up: training done; waiting for the final φ refit",
                            if tty { "\n" } else { "" }
                        );
                    }
                } else if !learner.restart(st, MAX_LEARNER_RESTARTS, &mut ctx)? {
                    break Err(anyhow::anyhow!(
                        "the learner keeps failing ({st}); see {}/logs/learner.log",
                        run_dir.display()
                    ));
                }
            }
        }
        if let Some(done) = learner_done {
            let rep_running = match &mut repserver {
                Some(r) => r.poll()?.is_none() && r.child.is_some(),
                None => false,
            };
            if !rep_running {
                break Ok(());
            }
            if done.elapsed() > FINAL_REFIT_TIMEOUT {
                break Err(anyhow::anyhow!(
                    "the representation server did not finish within {FINAL_REFIT_TIMEOUT:?} of the learner"
                ));
            }
        }
        if let Some(r) = &mut repserver {
            if learner_done.is_none() {
                if let Some(st) = r.poll()? {
                    if st.success() {
                        r.child = None;
                    } else if !r.restart(st, MAX_REPSERVER_RESTARTS, &mut ctx)? {
                        break Err(anyhow::anyhow!(
                            "the representation server keeps dying; see {}/logs/repserver.log",
                            run_dir.display()
                        ));
                    }
                }
            }
        }
        let mut gave_up = None;
        for p in &mut procs {
            if let Some(st) = p.poll()? {
                if st.success() {
                    p.child = None; // finished with the run
                } else if !p.restart(st, MAX_ACTOR_RESTARTS, &mut ctx)? {
                    gave_up = Some(p.name.clone());
                    break;
                }
            }
        }
        if let Some(name) = gave_up {
            break Err(anyhow::anyhow!("{name} keeps dying; see {}/logs/{name}.log", run_dir.display()));
        }
        if !quiet && last_print.elapsed() > Duration::from_secs(if tty { 1 } else { 5 }) {
            status.update(&run_dir.join("metrics.jsonl"));
            let alive = procs.iter().filter(|p| p.child.is_some()).count();
            let line =
                status.line(cfg.iterations, alive, actors, ctx.restarts, start.elapsed().as_secs_f64());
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

    // Stop: SIGTERM, a grace period, then SIGKILL.
    let mut all: Vec<&mut Proc> = procs.iter_mut().collect();
    all.push(&mut learner);
    if let Some(r) = &mut repserver {
        all.push(r);
    }
    for p in all.iter() {
        p.signal(libc::SIGTERM);
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    for p in all.iter_mut() {
        while p.poll()?.is_none() && p.child.is_some() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if p.poll()?.is_none() && p.child.is_some() {
            p.signal(libc::SIGKILL);
            if let Some(c) = &mut p.child {
                let _ = c.wait();
            }
        }
    }
    let how = match &outcome {
        Ok(()) => "finished".to_string(),
        Err(e) => e.to_string(),
    };
    ctx.log.write(
        "exit",
        ctx.restarts as u64,
        json!({"outcome": how}).as_object().cloned().unwrap_or_default(),
    )?;
    let restarts = ctx.restarts;
    drop(ctx); // its metrics publisher goes before the node
               // Dead-node cleanup for any process that did not exit cleanly, then drop our own node.
    transport.node.try_cleanup_dead_nodes();
    drop(transport);
    // iceoryx2 keeps its node-registry segment after the last node; every process of the run is
    // gone now, so whatever still carries the run's prefix is ours to remove.
    for f in leftover_files(&prefix) {
        let _ = std::fs::remove_file(&f);
    }
    status.update(&run_dir.join("metrics.jsonl"));
    if !quiet {
        let alive = 0;
        eprintln!("{}", status.line(cfg.iterations, alive, actors, restarts, start.elapsed().as_secs_f64()));
        eprintln!("arcrl up: done, {}", run_dir.display());
    }
    outcome
}
