//! The supervisor of a run's processes: starts each role of the `arcrl` executable with its log
//! file, records every start and death in `metrics.jsonl`, restarts a process that died (up to a
//! limit per role), and stops them all (SIGTERM, a grace period, then SIGKILL).

use anyhow::{Context, Result};
use arcrl_shared::exit::CANNOT_CHECKPOINT;
use arcrl_shared::metrics::{fields, MetricsWriter};
use arcrl_shared::run_dir::RunDir;
use serde_json::json;
use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Restarts of one actor before `arcrl up` gives up on the run: a process that keeps dying
/// has a bug or a broken config, not bad luck.
pub const MAX_ACTOR_RESTARTS: u32 = 100;
/// See [`MAX_ACTOR_RESTARTS`]; the learner resumes from its checkpoint each time.
pub const MAX_LEARNER_RESTARTS: u32 = 20;
/// See [`MAX_ACTOR_RESTARTS`].
pub const MAX_REPSERVER_RESTARTS: u32 = 20;

/// How often `arcrl up` records every process's resident memory and open files.
pub const RESOURCE_SAMPLE_PERIOD: Duration = Duration::from_secs(60);

/// How long stopped processes get to exit on SIGTERM before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(10);

/// What starting and restarting a run's processes needs.
pub struct Supervisor {
    exe: PathBuf,
    run_dir: RunDir,
    /// The supervisor's own metrics (`process = "up"`): spawn, restart and exit records.
    pub log: MetricsWriter,
    /// Restarts so far, of every process.
    pub restarts: u32,
    /// Whether standard error is a terminal (messages then start on a fresh line).
    pub tty: bool,
}

/// A child process of the run and how to start it again.
pub struct Proc {
    /// Its name in logs and metrics (`learner`, `actor-3`, `repserver`).
    pub name: String,
    args: Vec<String>,
    child: Option<Child>,
    incarnation: u32,
}

/// What a [`Proc::check`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// Running (or restarted after it died).
    Running,
    /// Exited successfully: done with the run.
    Finished,
    /// Died more often than its limit allows.
    GaveUp,
    /// Stopped because the file system refused its checkpoint
    /// ([`CANNOT_CHECKPOINT`]): not restarted, since it would only fail again.
    CannotCheckpoint,
}

impl Supervisor {
    /// A supervisor starting roles of `exe` for the run in `run_dir`.
    pub fn new(exe: PathBuf, run_dir: RunDir, log: MetricsWriter, tty: bool) -> Self {
        Self { exe, run_dir, log, restarts: 0, tty }
    }
}

/// `<role> --config <run>/config.toml --run-dir <run>`: the arguments of a process of the run
/// in `dir`, as a supervisor starts it.
pub fn role_args(role: &str, dir: &RunDir) -> Vec<String> {
    vec![
        role.to_string(),
        "--config".into(),
        dir.config().display().to_string(),
        "--run-dir".into(),
        dir.root().display().to_string(),
    ]
}

impl Proc {
    /// A process `name` running `arcrl <args>` (not started yet).
    pub fn new(name: impl Into<String>, args: Vec<String>) -> Self {
        Self { name: name.into(), args, child: None, incarnation: 0 }
    }

    /// Its process id while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Whether it is running (started and not seen to exit).
    pub fn is_running(&self) -> bool {
        self.child.is_some()
    }

    /// Starts it, appending its output to `logs/<name>.log`.
    pub fn spawn(&mut self, sup: &mut Supervisor) -> Result<()> {
        let out = File::options().create(true).append(true).open(sup.run_dir.log(&self.name))?;
        let mut args = self.args.clone();
        if self.name.starts_with("actor") {
            args.extend(["--incarnation".into(), self.incarnation.to_string()]);
        }
        // The learner continues from its checkpoint whenever there is one: `--resume`, or a
        // restart after it died (a fresh run refuses a directory that already has one).
        if self.name == "learner" && sup.run_dir.learner_state().exists() {
            args.push("--resume".into());
        }
        let mut command = Command::new(&sup.exe);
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
        let child =
            command.spawn().with_context(|| format!("starting {} ({})", self.name, sup.exe.display()))?;
        sup.log.write(
            "spawn",
            self.incarnation as u64,
            fields(json!({"name": self.name, "pid": child.id(), "incarnation": self.incarnation})),
        )?;
        self.child = Some(child);
        Ok(())
    }

    /// Notices an exit: a success finishes it, a refused checkpoint ends it, any other failure
    /// restarts it unless it died more than `max_restarts` times.
    pub fn check(&mut self, max_restarts: u32, sup: &mut Supervisor) -> Result<Health> {
        let Some(status) = self.poll()? else {
            return Ok(if self.child.is_some() { Health::Running } else { Health::Finished });
        };
        if status.success() {
            self.child = None;
            return Ok(Health::Finished);
        }
        if status.code() == Some(CANNOT_CHECKPOINT) {
            self.child = None;
            sup.log.write(
                "cannot_checkpoint",
                sup.restarts as u64,
                fields(json!({"name": self.name, "exit": status.to_string()})),
            )?;
            return Ok(Health::CannotCheckpoint);
        }
        Ok(if self.restart(status, max_restarts, sup)? { Health::Running } else { Health::GaveUp })
    }

    /// Counts a death, records it, and starts the process again; false once it died too often.
    fn restart(&mut self, status: ExitStatus, max: u32, sup: &mut Supervisor) -> Result<bool> {
        sup.restarts += 1;
        self.incarnation += 1;
        eprintln!(
            "{}arcrl up: {} exited ({status}); restarting (incarnation {})",
            if sup.tty { "\n" } else { "" },
            self.name,
            self.incarnation
        );
        sup.log.write(
            "restart",
            sup.restarts as u64,
            fields(json!({"name": self.name, "exit": status.to_string(), "incarnation": self.incarnation})),
        )?;
        if self.incarnation > max {
            return Ok(false);
        }
        self.spawn(sup)?;
        Ok(true)
    }

    /// Its exit status if it exited since the last look.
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

    /// Whether it is still running, reaping it if it exited.
    pub fn alive(&mut self) -> Result<bool> {
        Ok(self.poll()?.is_none() && self.child.is_some())
    }
}

/// Stops every process: SIGTERM to all, `STOP_GRACE` to exit, then SIGKILL.
pub fn stop_all(procs: &mut [&mut Proc]) -> Result<()> {
    for p in procs.iter() {
        p.signal(libc::SIGTERM);
    }
    let deadline = Instant::now() + STOP_GRACE;
    for p in procs.iter_mut() {
        while p.alive()? && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if p.alive()? {
            p.signal(libc::SIGKILL);
            if let Some(c) = &mut p.child {
                let _ = c.wait();
            }
        }
    }
    Ok(())
}

/// Resident memory (KiB) and open file descriptors of process `pid`, from `/proc`; None once it
/// has gone.
pub fn process_resources(pid: u32) -> Option<(u64, usize)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kib = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count();
    Some((rss_kib, fds))
}

/// A `resources` record: every running process's resident memory and open files, and how many
/// shared-memory and iceoryx2 files the run's prefix holds, into the supervisor's metrics. Written
/// once a minute over a run ([`RESOURCE_SAMPLE_PERIOD`]), so every long run is its own leak test.
pub fn sample_resources(sup: &mut Supervisor, procs: &[&Proc], prefix: &str, step: u64) -> Result<()> {
    let mut per_process = serde_json::Map::new();
    let own = std::process::id();
    for (name, pid) in
        procs.iter().filter_map(|p| p.pid().map(|pid| (p.name.as_str(), pid))).chain([("up", own)])
    {
        if let Some((rss_kib, fds)) = process_resources(pid) {
            per_process.insert(name.to_string(), json!({"rss_kib": rss_kib, "fds": fds}));
        }
    }
    let shm_files = arcrl_shared::ipc::leftover_files(prefix).len();
    sup.log.write("resources", step, fields(json!({"processes": per_process, "shm_files": shm_files})))?;
    Ok(())
}
