//! `arcrl up <preset>`: starts the learner and N actor processes of one run, supervises them
//! (an actor that dies is restarted), streams a status line, and stops everything cleanly on
//! Ctrl-C or when training ends, leaving no shared-memory files behind.

use anyhow::{Context, Result};
use arcrl_learner::config::{self, TrainConfig};
use arcrl_shared::ipc::{Limits, Transport};
use arcrl_shared::metrics::MetricsWriter;
use clap::Args;
use serde_json::{json, Value};
use std::fs::File;
use std::io::{IsTerminal, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Arguments of `arcrl up`.
#[derive(Args, Debug, Clone)]
pub struct UpArgs {
    /// Preset name (nav2d-wall, nav2d-rooms, wheeled, wheeled-rooms, ant, pusher) or a TOML file.
    pub preset: String,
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

/// A child process of the run and how to start it again.
struct Proc {
    name: String,
    args: Vec<String>,
    child: Option<Child>,
    incarnation: u32,
}

impl Proc {
    fn spawn(&mut self, exe: &Path, run_dir: &Path) -> Result<()> {
        let log = File::options()
            .create(true)
            .append(true)
            .open(run_dir.join("logs").join(format!("{}.log", self.name)))?;
        let mut args = self.args.clone();
        if self.name.starts_with("actor") {
            args.extend(["--incarnation".into(), self.incarnation.to_string()]);
        }
        let child = Command::new(exe)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {} ({})", self.name, exe.display()))?;
        self.child = Some(child);
        Ok(())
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

/// Resolves the config of `arcrl up` (preset, `--actors`, `--set`, unique prefix).
pub fn resolve(args: &UpArgs) -> Result<TrainConfig> {
    let mut overrides = args.overrides.clone();
    if let Some(n) = args.actors {
        overrides.push(format!("pipeline.actors={n}"));
    }
    let mut cfg = config::load(&args.preset, &overrides)?;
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
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from(format!("runs/{}-{t}", cfg.env))
    });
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
    let mut log = MetricsWriter::open(run_dir, "up")?;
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
    learner.spawn(&exe, run_dir)?;
    let mut procs: Vec<Proc> = (0..actors)
        .map(|i| {
            let mut a = common("actor");
            a.extend(["--actor-id".into(), i.to_string()]);
            Proc { name: format!("actor-{i}"), args: a, child: None, incarnation: 0 }
        })
        .collect();
    for p in &mut procs {
        p.spawn(&exe, run_dir)?;
    }
    let mut repserver = cfg.repr.enabled.then(|| Proc {
        name: "repserver".into(),
        args: common("repserver"),
        child: None,
        incarnation: 0,
    });
    if let Some(r) = &mut repserver {
        r.spawn(&exe, run_dir)?;
    }
    // After the learner's last iteration the representation server runs its final refit.
    let mut learner_done: Option<Instant> = None;
    if !quiet {
        eprintln!("arcrl up: {} with {actors} actors, run directory {}", cfg.env, run_dir.display());
    }

    let start = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let mut status = Status::default();
    let mut last_print = Instant::now() - Duration::from_secs(60);
    let mut restarts = 0u32;
    let outcome: Result<()> = loop {
        std::thread::sleep(Duration::from_millis(100));
        if transport.terminating() {
            break Err(anyhow::anyhow!("interrupted"));
        }
        if learner_done.is_none() {
            if let Some(st) = learner.poll()? {
                if !st.success() {
                    break Err(anyhow::anyhow!(
                        "the learner failed ({st}); see {}/logs/learner.log",
                        run_dir.display()
                    ));
                }
                learner.child = None;
                learner_done = Some(Instant::now());
                if !quiet && repserver.as_ref().is_some_and(|r| r.child.is_some()) {
                    eprintln!(
                        "{}arcrl up: training done; waiting for the final φ refit",
                        if tty { "\n" } else { "" }
                    );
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
                    } else {
                        restarts += 1;
                        r.incarnation += 1;
                        eprintln!(
                            "{}arcrl up: repserver exited ({st}); restarting",
                            if tty { "\n" } else { "" }
                        );
                        log.write(
                            "restart",
                            restarts as u64,
                            json!({"name": r.name, "exit": st.to_string(), "incarnation": r.incarnation})
                                .as_object()
                                .cloned()
                                .unwrap_or_default(),
                        )?;
                        if r.incarnation > 20 {
                            break Err(anyhow::anyhow!(
                                "the representation server keeps dying; see {}/logs/repserver.log",
                                run_dir.display()
                            ));
                        }
                        r.spawn(&exe, run_dir)?;
                    }
                }
            }
        }
        for p in &mut procs {
            if let Some(st) = p.poll()? {
                if st.success() {
                    p.child = None; // finished with the run
                    continue;
                }
                restarts += 1;
                p.incarnation += 1;
                eprintln!(
                    "{}arcrl up: {} exited ({st}); restarting (incarnation {})",
                    if tty { "\n" } else { "" },
                    p.name,
                    p.incarnation
                );
                log.write(
                    "restart",
                    restarts as u64,
                    json!({"name": p.name, "exit": st.to_string(), "incarnation": p.incarnation})
                        .as_object()
                        .cloned()
                        .unwrap_or_default(),
                )?;
                if p.incarnation > 100 {
                    break;
                }
                p.spawn(&exe, run_dir)?;
            }
        }
        if procs.iter().any(|p| p.incarnation > 100) {
            break Err(anyhow::anyhow!("an actor keeps dying; see {}/logs/", run_dir.display()));
        }
        if !quiet && last_print.elapsed() > Duration::from_secs(if tty { 1 } else { 5 }) {
            status.update(&run_dir.join("metrics.jsonl"));
            let alive = procs.iter().filter(|p| p.child.is_some()).count();
            let line = status.line(cfg.iterations, alive, actors, restarts, start.elapsed().as_secs_f64());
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
