//! What the system tests share: a run in a temporary directory with its own iceoryx2 prefix (so
//! tests running in parallel never see each other's services), the `arcrl` command that starts
//! it, its metrics as typed records, waiting for an iteration, the pids of its processes, the
//! monitor's snapshot, and the shared-memory files it may have left.

use arcrl_shared::metrics::{read_records, Record};
use arcrl_shared::run_dir::RunDir;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The `arcrl` command under test (`arcrl-under-test`, built by cargo beside the test binaries).
pub fn arcrl() -> Command {
    let exe = std::env::current_exe().expect("the test binary's path");
    // Test binaries live in `target/<profile>/deps/`, binaries one level up.
    let bin = exe.parent().and_then(Path::parent).map(|d| d.join("arcrl-under-test"));
    let bin =
        bin.filter(|b| b.exists()).expect("arcrl-under-test not built: run the tests with `cargo test`");
    Command::new(bin)
}

/// One run of a test: a temporary directory holding the run directory, and a unique prefix.
pub struct TestRun {
    _tmp: tempfile::TempDir,
    /// The run directory (`<tmp>/run`, created by `arcrl up`).
    pub dir: RunDir,
    /// The run's iceoryx2 prefix, unique to this test process and `tag`.
    pub prefix: String,
}

impl TestRun {
    /// A fresh run named `tag` (distinct tags for runs of one test process).
    pub fn new(tag: &str) -> Self {
        let tmp = tempfile::tempdir().expect("a temporary directory");
        let dir = RunDir::new(tmp.path().join("run"));
        Self { _tmp: tmp, dir, prefix: format!("test{}_{tag}_", std::process::id()) }
    }

    /// The run directory's path.
    pub fn path(&self) -> &Path {
        self.dir.root()
    }

    /// `arcrl up <preset> --quiet --run-dir <run>` with `--set` of each of `sets`, the run's
    /// prefix, and `flags`; not started.
    pub fn up_command(&self, preset: &str, sets: &[&str], flags: &[&str]) -> Command {
        let mut c = arcrl();
        c.args(["up", preset, "--quiet", "--run-dir"]).arg(self.path()).args(flags);
        for s in sets {
            c.args(["--set", s]);
        }
        c.args(["--set", &format!("pipeline.prefix={}", self.prefix)]);
        c
    }

    /// Starts [`Self::up_command`] with its standard error captured (see [`finish`]).
    pub fn up(&self, preset: &str, sets: &[&str], flags: &[&str]) -> Running {
        self.up_command(preset, sets, flags).stderr(Stdio::piped()).start("arcrl up")
    }

    /// Runs [`Self::up_command`] to the end and asserts it succeeded.
    pub fn up_to_end(&self, preset: &str, sets: &[&str], flags: &[&str]) -> Output {
        let out = self.up_command(preset, sets, flags).output().expect("running arcrl up");
        assert!(out.status.success(), "arcrl up failed: {}", String::from_utf8_lossy(&out.stderr));
        out
    }

    /// Every metrics record so far (a line still being written is left out).
    pub fn records(&self) -> Vec<Record> {
        read_records(&self.dir.metrics())
    }

    /// Waits (at most 5 minutes) until the run has logged `n` learner iterations.
    pub fn wait_for_iteration(&self, n: usize) {
        let deadline = Instant::now() + Duration::from_secs(300);
        while learner_iterations(&self.records()).len() < n {
            assert!(Instant::now() < deadline, "the run never reached iteration {n}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The pid of `name`'s newest incarnation, from `arcrl up`'s (or `arcrl join`'s) spawn records.
    pub fn pid_of(&self, name: &str) -> Option<i32> {
        self.records()
            .iter()
            .rfind(|r| (r.is("up", "spawn") || r.is("join", "spawn")) && r.str("name") == Some(name))
            .and_then(|r| r.get("pid").as_i64())
            .map(|p| p as i32)
    }

    /// `arcrl monitor --snapshot <run>`: one frame of the dashboard, asserting it succeeded.
    pub fn monitor_snapshot(&self) -> String {
        let out = arcrl().args(["monitor", "--snapshot"]).arg(self.path()).output().expect("arcrl monitor");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// Files of the run's prefix on disk (shared memory, iceoryx2's own state).
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        arcrl_deploy::launch::shm::leftover_files(&self.prefix)
    }

    /// Asserts that the run left no file of its prefix behind.
    pub fn assert_no_leftovers(&self) {
        let left = self.leftover_files();
        assert!(left.is_empty(), "left behind: {left:?}");
    }
}

/// A started process of a test, stopped when dropped if it is still running: a test that fails
/// half-way must not leave its run going. Such a run outlives the test binary, writes into a
/// temporary directory that is gone, and holds the harness's standard output open, so that
/// `cargo test | tee` never ends.
pub struct Running(Option<Child>);

/// How long a dropped [`Running`] gets after SIGTERM to stop its own processes before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(10);

impl Running {
    /// The process, no longer stopped on drop.
    pub fn into_child(mut self) -> Child {
        self.0.take().expect("a running child")
    }
}

impl std::ops::Deref for Running {
    type Target = Child;
    fn deref(&self) -> &Child {
        self.0.as_ref().expect("a running child")
    }
}

impl std::ops::DerefMut for Running {
    fn deref_mut(&mut self) -> &mut Child {
        self.0.as_mut().expect("a running child")
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let Some(child) = self.0.as_mut() else { return };
        if !matches!(child.try_wait(), Ok(None)) {
            return;
        }
        // SIGTERM first, so that `arcrl up` stops its processes and removes its shared memory.
        // SAFETY: kill(2) on our own child, which has not been reaped.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + STOP_GRACE;
        while matches!(child.try_wait(), Ok(None)) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// Starting a [`Command`] as a [`Running`] process, its standard output discarded (the
/// harness's own must not be held open by it).
pub trait Start {
    /// Spawns the command; panics naming `what` if it cannot be started.
    fn start(&mut self, what: &str) -> Running;
}

impl Start for Command {
    fn start(&mut self, what: &str) -> Running {
        Running(Some(self.stdout(Stdio::null()).spawn().unwrap_or_else(|e| panic!("starting {what}: {e}"))))
    }
}

/// Waits for a started `arcrl up` (see [`TestRun::up`]), asserts it succeeded, and returns its
/// standard error.
pub fn finish(running: Running) -> String {
    let mut child = running.into_child();
    let status = child.wait().expect("waiting for arcrl up");
    let mut err = String::new();
    if let Some(e) = child.stderr.as_mut() {
        std::io::Read::read_to_string(e, &mut err).expect("reading arcrl up's standard error");
    }
    assert!(status.success(), "arcrl up failed: {err}");
    err
}

/// [`finish`], but a run still going after `limit` is stopped and the test fails: a run that
/// waits on something that will never come must not hang the suite.
pub fn finish_within(mut running: Running, limit: Duration, what: &str) -> String {
    let deadline = Instant::now() + limit;
    while matches!(running.try_wait(), Ok(None)) {
        assert!(Instant::now() < deadline, "{what}: still running after {limit:?} (stopped)");
        std::thread::sleep(Duration::from_millis(100));
    }
    finish(running)
}

/// The learner's iteration records, in the order written.
pub fn learner_iterations(recs: &[Record]) -> Vec<&Record> {
    recs.iter().filter(|r| r.is("learner", "iteration")).collect()
}

/// Sends SIGKILL to `pid`; whether it was delivered.
pub fn sigkill(pid: i32) -> bool {
    // SAFETY: kill(2) on a pid of our own run; a stale pid only yields ESRCH.
    unsafe { libc::kill(pid, libc::SIGKILL) == 0 }
}

/// Whether a process with `pid` exists.
pub fn exists(pid: i32) -> bool {
    // SAFETY: signal 0 only checks that the pid exists.
    unsafe { libc::kill(pid, 0) == 0 }
}

/// A malformed rollout a rogue publisher sends, and the words of the learner's refusal.
pub struct RogueRollout {
    /// The message's header.
    pub header: arcrl_shared::ipc::RolloutHeader,
    /// Its payload.
    pub payload: Vec<f32>,
    /// What the learner's `rejected` record's reason must contain.
    pub refusal: &'static str,
}

/// One of each malformed rollout the learner must refuse, for a run of `spec` whose actors send
/// `envs_per_actor` trajectories: wrong schema, a header that disagrees with the payload, another
/// environment's dimensions, more trajectories than an actor sends, a checksum mismatch, NaN and
/// infinite values (with matching checksums), a policy version from the future.
pub fn rogue_rollouts(spec: &arcrl_shared::env::EnvSpec, envs_per_actor: usize) -> Vec<RogueRollout> {
    use arcrl_shared::ipc::RolloutHeader;
    use arcrl_shared::rollout::{checksum, RolloutLayout};
    let good = RolloutLayout::for_spec(spec, 5);
    let other_env = RolloutLayout { state_dim: spec.state_dim + 1, ..good };
    let oversized = RolloutLayout::for_spec(spec, envs_per_actor + 1);
    let make = |layout: RolloutLayout,
                payload_len: usize,
                refusal: &'static str,
                edit: &dyn Fn(&mut RolloutHeader, &mut [f32])| {
        let mut payload: Vec<f32> = (0..payload_len).map(|i| (i % 7) as f32 * 0.1).collect();
        let mut header = RolloutHeader::new(99, 0, 0, &layout);
        header.checksum = checksum(&payload);
        edit(&mut header, &mut payload);
        RogueRollout { header, payload, refusal }
    };
    let with_value = |v: f32| {
        move |h: &mut RolloutHeader, p: &mut [f32]| {
            p[3] = v;
            h.checksum = checksum(p);
        }
    };
    vec![
        make(good, good.len(), "schema", &|h, _| h.schema += 1),
        make(good, good.len() - 1, "header implies", &|_, _| {}),
        make(other_env, other_env.len(), "does not match environment", &|_, _| {}),
        make(oversized, oversized.len(), "actors send at most", &|_, _| {}),
        make(good, good.len(), "checksum", &|_, p| p[0] += 1.0),
        make(good, good.len(), "is NaN", &with_value(f32::NAN)),
        make(good, good.len(), "is inf", &with_value(f32::INFINITY)),
        make(good, good.len(), "from the future", &|h, _| h.policy_version = u64::MAX),
    ]
}

/// Waits until the run has `n` learner `rejected` records.
pub fn wait_for_rejections(run: &TestRun, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while run.records().iter().filter(|r| r.is("learner", "rejected")).count() < n {
        assert!(Instant::now() < deadline, "message {n} was never refused");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Each iteration 1..=n logged exactly once, with counters that never go back.
pub fn assert_iterations_continuous(recs: &[Record], n: u64) {
    let its = learner_iterations(recs);
    let steps: Vec<u64> = its.iter().map(|r| r.step).collect();
    assert_eq!(steps, (1..=n).collect::<Vec<_>>(), "iterations logged once each, in order");
    for w in its.windows(2) {
        for k in ["env_steps", "elapsed_s"] {
            let (a, b) = (w[0].f64(k).unwrap(), w[1].f64(k).unwrap());
            assert!(b > a, "{k} went from {a} to {b} at iteration {}", w[1].step);
        }
    }
}

/// The settings of the actor-kill tests, for a run of `iterations`, with the GCP objective their
/// noise was calibrated with (the paper's: no σ floor, uniform goals). With the preset's floor
/// and curriculum, two undisturbed runs of this seed gave 0.93 and 0.65 at iteration 100: too
/// noisy to tell harm from chance. Each test adds its actors and batch sizes.
pub fn kill_test_settings(iterations: u64) -> Vec<String> {
    let mut sets = vec![format!("iterations={iterations}")];
    sets.extend(
        [
            "eval_every=10",
            "eval_episodes=100",
            "repr.enabled=false",
            "seed=11",
            "pipeline.deterministic=false",
            "pipeline.max_policy_lag=1",
            "trpo.min_log_std=-inf",
            "env_config.blocked_goal_fraction=0",
        ]
        .map(String::from),
    );
    sets
}

/// Mean of the last three evaluations.
pub fn final_success(recs: &[Record]) -> f64 {
    let evals: Vec<f64> =
        learner_iterations(recs).iter().filter_map(|r| r.f64("eval_success_rate")).collect();
    assert!(evals.len() >= 3, "{} evaluations", evals.len());
    evals[evals.len() - 3..].iter().sum::<f64>() / 3.0
}

/// A batch's identity: actor id, incarnation, sequence number.
pub type BatchKey = (Option<u64>, Option<u64>, Option<u64>);

/// The checksum each actor recorded after writing each batch, from `batch` records.
pub fn batches_written<'a>(
    recs: impl IntoIterator<Item = &'a Record>,
) -> HashMap<BatchKey, serde_json::Value> {
    recs.into_iter()
        .filter(|r| r.kind == "batch")
        .map(|r| ((r.u64("actor_id"), r.u64("incarnation"), r.u64("seq")), r.get("checksum").clone()))
        .collect()
}

/// Asserts that every batch the learner used hashes to what its actor recorded in `written`
/// (nothing half-written by a dying actor was used); returns the keys of the batches used.
pub fn assert_used_batches_intact(
    recs: &[Record],
    written: &HashMap<BatchKey, serde_json::Value>,
) -> Vec<BatchKey> {
    let mut used = Vec::new();
    for it in learner_iterations(recs) {
        for u in it.get("used").as_array().expect("used batches recorded") {
            let key = (u["actor_id"].as_u64(), u["incarnation"].as_u64(), u["seq"].as_u64());
            assert_eq!(written.get(&key), Some(&u["checksum_used"]), "batch {key:?} as used: {u}");
            used.push(key);
        }
    }
    used
}

/// The longest wall time between two consecutive learner iterations, in seconds.
pub fn longest_gap(recs: &[Record]) -> f64 {
    learner_iterations(recs).windows(2).map(|w| w[1].time - w[0].time).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dropped_running_process_is_stopped_and_one_taken_out_is_not() {
        let stopped = Command::new("sleep").arg("60").start("sleep");
        let pid = stopped.id() as i32;
        let start = Instant::now();
        drop(stopped);
        assert!(!exists(pid), "the dropped process still runs");
        assert!(start.elapsed() < STOP_GRACE, "SIGTERM did not stop it: it waited for SIGKILL");

        let mut kept = Command::new("sleep").arg("60").start("sleep").into_child();
        assert!(exists(kept.id() as i32), "a process taken out of its guard was stopped");
        kept.kill().unwrap();
        kept.wait().unwrap();
    }
}
