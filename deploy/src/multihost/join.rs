//! `arcrl join <endpoint> --actors N`: adds this host's actors to a run whose `arcrl up` listens
//! on `endpoint` (`pipeline.listen`). It asks the run's hub bridge for the config and a block of
//! actor ids, then starts and supervises a spoke bridge and N actors on this host's own iceoryx2
//! prefix (see [`crate::multihost`]); it ends when the run's learner finishes.

use super::bridge::JoinReply;
use super::security::{open_session, JoinSecurity, LinkSecurity};
use crate::launch::shm::{self, unique_prefix};
use crate::launch::supervisor::{
    role_args, stop_all, Health, Proc, Supervisor, MAX_ACTOR_RESTARTS, MAX_REPSERVER_RESTARTS,
};
use anyhow::{anyhow, bail, Context, Result};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::ipc::{Limits, Transport};
use arcrl_shared::metrics::{fields, MetricsWriter};
use arcrl_shared::run_dir::RunDir;
use clap::Args;
use serde_json::json;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Arguments of `arcrl join`.
#[derive(Args, Debug, Clone)]
pub struct JoinArgs {
    /// The run's endpoint, as its `arcrl up` listens on it (`--listen` / `pipeline.listen`), e.g.
    /// `tcp/127.0.0.1:7447`.
    pub endpoint: String,
    /// Actor processes to run on this host.
    #[arg(long, default_value_t = 1)]
    pub actors: usize,
    /// This host's run directory (its actors' and bridge's metrics and logs); default
    /// `runs/join-<unix time>`.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// iceoryx2 prefix of this host's part of the run (default: unique, like `arcrl up`'s).
    #[arg(long)]
    pub prefix: Option<String>,
    /// How long to keep asking the endpoint for the run before giving up.
    #[arg(long, default_value_t = 30)]
    pub timeout_s: u64,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
    /// TLS and user/password of a secured run.
    #[command(flatten)]
    pub security: JoinSecurity,
}

/// Asks the hub at `endpoint` for the run, retrying until `timeout`.
fn ask(endpoint: &str, security: &LinkSecurity, actors: usize, timeout: Duration) -> Result<JoinReply> {
    let session = open_session(None, Some(endpoint), security)?;
    let deadline = Instant::now() + timeout;
    let mut refusal = None;
    while Instant::now() < deadline {
        let replies = session
            .get("arcrl/*/join")
            .payload((actors as u32).to_le_bytes().to_vec())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow!("zenoh query: {e}"))?;
        while let Ok(reply) = replies.recv() {
            match reply.result() {
                Ok(sample) => {
                    return serde_json::from_slice(&sample.payload().to_bytes())
                        .context("the hub's answer to a join");
                }
                Err(e) => refusal = Some(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
            }
        }
        if let Some(why) = refusal {
            bail!("the run at {endpoint} refused to be joined: {why}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let secured = if endpoint.starts_with("tls/") || security.credentials.is_some() {
        ", and does it accept this host's CA and user/password?"
    } else {
        "?"
    };
    bail!(
        "no arcrl run answered at {endpoint} within {timeout:?} (is `arcrl up --listen {endpoint}` running{secured})"
    )
}

/// Runs `arcrl join` until the run's learner finishes, the hub is gone for good, or Ctrl-C.
pub fn run(args: JoinArgs) -> Result<()> {
    if !args.endpoint.starts_with("tcp/") && !args.endpoint.starts_with("tls/") {
        bail!("the endpoint `{}` is not `tcp/<ip>:<port>` or `tls/<ip>:<port>`", args.endpoint);
    }
    let security = args.security.link(&args.endpoint)?;
    if args.actors == 0 {
        bail!("--actors must be at least 1");
    }
    let reply = ask(&args.endpoint, &security, args.actors, Duration::from_secs(args.timeout_s))?;
    let hub: TrainConfig = toml::from_str(&reply.config).context("the run's config from the hub")?;
    let mut cfg = hub.clone();
    // This host's own services: its prefix, its actor count; batches shaped as the hub's.
    cfg.pipeline.prefix = args.prefix.clone().unwrap_or_else(unique_prefix);
    cfg.pipeline.actors = args.actors;
    cfg.pipeline.envs_per_actor = hub.envs_per_actor();
    cfg.pipeline.listen.clear();

    let run_dir = args.run_dir.clone().unwrap_or_else(|| crate::launch::up::default_run_dir("join"));
    let dir = RunDir::new(&run_dir);
    if dir.metrics().exists() {
        bail!("{} already holds a run; choose another --run-dir", run_dir.display());
    }
    std::fs::create_dir_all(dir.logs())?;
    std::fs::write(dir.config(), toml::to_string(&cfg)?)?;
    shm::remove_dead_runs();
    let transport = Transport::new(&cfg.pipeline.prefix, "join", Limits { actors: args.actors })?;
    shm::restrict_to_user(&cfg.pipeline.prefix)?;
    let exe = std::env::current_exe().context("locating the arcrl executable")?;
    let mut sup = Supervisor::new(
        exe,
        dir.clone(),
        MetricsWriter::open(&run_dir, "join")?,
        std::io::stderr().is_terminal(),
    );
    sup.log.go_live(&transport)?;
    sup.log.write(
        "join",
        0,
        fields(json!({"endpoint": args.endpoint, "run": reply.run, "first_actor_id": reply.first_actor_id, "actors": args.actors})),
    )?;
    let role = |role: &str| role_args(role, &dir);
    // How this host's processes appear in the run's records: `<hostname>-<first actor id>/…`.
    let hostname = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let hostname: String =
        hostname.trim().chars().filter(|c| c.is_ascii_alphanumeric() || "-_.".contains(*c)).collect();
    let host_name =
        format!("{}-{}", if hostname.is_empty() { "host" } else { &hostname }, reply.first_actor_id);
    let mut bridge = Proc::new("bridge", {
        let mut a = role("bridge");
        a.extend(["--connect".into(), args.endpoint.clone(), "--run".into(), reply.run.clone()]);
        a.extend(["--host-name".into(), host_name.clone()]);
        a.extend(args.security.args());
        a
    });
    bridge.spawn(&mut sup)?;
    let mut actors: Vec<Proc> = (0..args.actors as u32)
        .map(|i| {
            let id = reply.first_actor_id + i;
            let mut a = role("actor");
            a.extend(["--actor-id".into(), id.to_string()]);
            Proc::new(format!("actor-{id}"), a)
        })
        .collect();
    for a in &mut actors {
        a.spawn(&mut sup)?;
    }
    if !args.quiet {
        eprintln!(
            "arcrl join: {} actors (ids {}..{}) of run {} at {}, run directory {}",
            args.actors,
            reply.first_actor_id,
            reply.first_actor_id + args.actors as u32,
            reply.run,
            args.endpoint,
            run_dir.display()
        );
    }
    let outcome: Result<()> = loop {
        std::thread::sleep(Duration::from_millis(100));
        sup.log.beat();
        if transport.terminating() {
            break Err(anyhow!("interrupted; start `arcrl join {}` again to rejoin", args.endpoint));
        }
        let mut running = 0;
        let mut gave_up = None;
        for a in &mut actors {
            match a.check(MAX_ACTOR_RESTARTS, &mut sup)? {
                Health::Running => running += 1,
                Health::Finished => {}
                Health::GaveUp | Health::CannotCheckpoint => gave_up = Some(a.name.clone()),
            }
        }
        if let Some(name) = gave_up {
            break Err(anyhow!("{name} keeps dying; see {}", dir.log(&name).display()));
        }
        if running == 0 {
            break Ok(());
        }
        if matches!(
            bridge.check(MAX_REPSERVER_RESTARTS, &mut sup)?,
            Health::GaveUp | Health::CannotCheckpoint
        ) {
            break Err(anyhow!("the bridge keeps dying; see {}", dir.log("bridge").display()));
        }
    };
    let mut all: Vec<&mut Proc> = actors.iter_mut().collect();
    all.push(&mut bridge);
    stop_all(&mut all)?;
    let how = match &outcome {
        Ok(()) => "finished".to_string(),
        Err(e) => e.to_string(),
    };
    sup.log.write("exit", sup.restarts as u64, fields(json!({"outcome": how})))?;
    drop(sup);
    transport.node.try_cleanup_dead_nodes();
    let prefix = cfg.pipeline.prefix.clone();
    drop(transport);
    shm::remove_leftovers(&prefix);
    if !args.quiet && outcome.is_ok() {
        eprintln!("arcrl join: the run finished; {}", run_dir.display());
    }
    outcome
}
