//! Faults in real runs: processes killed with SIGKILL while `arcrl up` supervises them, a run
//! stopped and resumed, and the shared memory of a run readable by its user only.

use serde_json::Value;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn records(run_dir: &Path) -> Vec<Value> {
    let Ok(text) = std::fs::read_to_string(run_dir.join("metrics.jsonl")) else { return vec![] };
    // The last line may be half-written while the run is live.
    text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
}

fn learner_iterations(recs: &[Value]) -> Vec<&Value> {
    recs.iter().filter(|r| r["process"] == "learner" && r["kind"] == "iteration").collect()
}

/// The pid of `name`'s newest incarnation, from `arcrl up`'s spawn records.
fn pid_of(run_dir: &Path, name: &str) -> Option<i32> {
    records(run_dir)
        .iter()
        .rfind(|r| r["kind"] == "spawn" && r["name"] == name)
        .and_then(|r| r["pid"].as_i64())
        .map(|p| p as i32)
}

fn sigkill(pid: i32) -> bool {
    // SAFETY: kill(2) on a pid of our own run; a stale pid only yields ESRCH.
    unsafe { libc::kill(pid, libc::SIGKILL) == 0 }
}

fn files_with_prefix(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut out = vec![];
    for dir in ["/dev/shm", "/tmp/iceoryx2", "/tmp/iceoryx2/nodes", "/tmp/iceoryx2/services"] {
        if let Ok(rd) = std::fs::read_dir(dir) {
            out.extend(
                rd.flatten()
                    .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                    .map(|e| e.path()),
            );
        }
    }
    out
}

fn up(run_dir: &Path, prefix: &str, preset: &str, sets: &[&str]) -> Child {
    up_with(run_dir, prefix, preset, sets, &[])
}

fn up_with(run_dir: &Path, prefix: &str, preset: &str, sets: &[&str], flags: &[&str]) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_arcrl"));
    c.args(["up", preset, "--quiet", "--run-dir"]).arg(run_dir).args(flags);
    for s in sets {
        c.args(["--set", s]);
    }
    c.args(["--set", &format!("pipeline.prefix={prefix}")]).stderr(Stdio::piped()).spawn().unwrap()
}

fn finish(mut child: Child) -> String {
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "arcrl up failed: {err}");
    err
}

/// Waits until the run has logged `n` learner iterations.
fn wait_for_iteration(run_dir: &Path, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(300);
    while learner_iterations(&records(run_dir)).len() < n {
        assert!(Instant::now() < deadline, "the run never reached iteration {n}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Each iteration 1..=n logged exactly once, with counters that never go back.
fn assert_iterations_continuous(recs: &[Value], n: u64) {
    let its = learner_iterations(recs);
    let steps: Vec<u64> = its.iter().map(|r| r["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, (1..=n).collect::<Vec<_>>(), "iterations logged once each, in order");
    for w in its.windows(2) {
        for k in ["env_steps", "elapsed_s"] {
            let (a, b) = (w[0][k].as_f64().unwrap(), w[1][k].as_f64().unwrap());
            assert!(b > a, "{k} went from {a} to {b} at iteration {}", w[1]["step"]);
        }
    }
}

const NAV: [&str; 5] = [
    "eval_every=10",
    "repr.enabled=false",
    "pipeline.max_policy_lag=0",
    "pipeline.batches_per_version=1",
    "seed=5",
];

#[test]
fn learner_killed_resumes_losing_at_most_one_iteration_and_a_stopped_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let prefix = format!("test{}_lk_", std::process::id());
    let mut sets = NAV.to_vec();
    sets.push("iterations=40");
    let child = up(&run_dir, &prefix, "nav2d-wall", &sets);
    wait_for_iteration(&run_dir, 12);

    // The run's shared memory and iceoryx2 files belong to its user alone.
    let live = files_with_prefix(&prefix);
    assert!(live.iter().any(|p| p.starts_with("/dev/shm")), "no shared memory while running: {live:?}");
    for p in &live {
        let mode = std::fs::metadata(p).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "{} has mode {:o}", p.display(), mode & 0o777);
    }

    // The dashboard attaches to the live run and hears every process's heartbeat.
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["monitor", "--snapshot"])
        .arg(&run_dir)
        .output()
        .unwrap();
    let frame = String::from_utf8_lossy(&out.stdout);
    assert!(frame.contains("LIVE"), "not live:\n{frame}");
    for p in ["actor-0", "actor-1", "learner"] {
        assert!(frame.lines().any(|l| l.contains(p) && l.contains("alive")), "{p} not alive:\n{frame}");
    }

    let pid = pid_of(&run_dir, "learner").expect("learner spawn record");
    let logged_before = learner_iterations(&records(&run_dir)).len() as u64;
    assert!(sigkill(pid));
    finish(child);
    let recs = records(&run_dir);
    let resume: Vec<&Value> = recs.iter().filter(|r| r["kind"] == "resume").collect();
    assert_eq!(resume.len(), 1, "one resume");
    let from = resume[0]["version"].as_u64().unwrap();
    assert!(
        from >= logged_before,
        "resumed at {from}, but {logged_before} iterations were logged before the kill"
    );
    assert!(recs.iter().any(|r| r["kind"] == "restart" && r["name"] == "learner"), "restart recorded");
    assert_iterations_continuous(&recs, 40);
    let last = learner_iterations(&recs)[39]["eval_success_rate"].as_f64().unwrap();
    let first = learner_iterations(&recs)[0]["success_rate"].as_f64().unwrap();
    assert!(last > first + 0.2, "learning went on across the kill: {first} → {last}");
    assert!(files_with_prefix(&prefix).is_empty(), "left behind: {:?}", files_with_prefix(&prefix));

    // A fresh run refuses a directory that already holds one.
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["up", "nav2d-wall", "--quiet", "--run-dir"])
        .arg(&run_dir)
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--resume"));

    // The finished run, resumed for 10 more iterations, continues its metrics without a gap.
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["up", "--quiet", "--resume"])
        .arg(&run_dir)
        .args(["--set", "iterations=50"])
        .output()
        .unwrap();
    assert!(out.status.success(), "resume failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_iterations_continuous(&records(&run_dir), 50);
    // Resuming a completed run without more iterations is refused, saying how to continue.
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["up", "--quiet", "--resume"])
        .arg(&run_dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("iterations=<more>"), "{err}");
}

/// Final skill of a nav2d-wall run: the mean of its last three evaluations.
fn final_success(recs: &[Value]) -> f64 {
    let evals: Vec<f64> =
        learner_iterations(recs).iter().filter_map(|r| r["eval_success_rate"].as_f64()).collect();
    assert!(evals.len() >= 3, "{} evaluations", evals.len());
    evals[evals.len() - 3..].iter().sum::<f64>() / 3.0
}

#[test]
fn actors_killed_at_random_are_restarted_and_training_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "iterations=100",
        "eval_every=10",
        "eval_episodes=100",
        "repr.enabled=false",
        "seed=11",
        "pipeline.actors=4",
        "pipeline.max_policy_lag=1",
        "pipeline.batches_per_version=2",
    ];
    let calm_dir = dir.path().join("calm");
    finish(up(&calm_dir, &format!("test{}_ac_", std::process::id()), "nav2d-wall", &sets));
    let calm = final_success(&records(&calm_dir));

    let run_dir = dir.path().join("killed");
    let prefix = format!("test{}_ak_", std::process::id());
    let child = up_with(&run_dir, &prefix, "nav2d-wall", &sets, &["--verify-zero-copy"]);
    // A fixed schedule of kills (iteration, actor), drawn once from a seeded generator.
    let mut rng = arcrl_shared::rng::Rng::new(2024);
    let mut kills = 0;
    for at in [10, 25, 40, 55, 70] {
        wait_for_iteration(&run_dir, at);
        let victim = format!("actor-{}", rng.below(4));
        if pid_of(&run_dir, &victim).is_some_and(sigkill) {
            kills += 1;
        }
        std::thread::sleep(Duration::from_millis(rng.below(300) as u64));
    }
    finish(child);
    let recs = records(&run_dir);
    let restarts =
        recs.iter().filter(|r| r["kind"] == "restart" && r["name"].as_str().unwrap().starts_with("actor"));
    assert!(kills >= 4, "only {kills} kills landed");
    assert_eq!(restarts.count(), kills, "every kill shows as a restart in the metrics");
    assert_iterations_continuous(&recs, 100);
    // Nothing half-written by a dying actor was used: every batch the learner took hashes to what
    // its actor recorded after writing it completely.
    let mut sent = std::collections::HashMap::new();
    for r in recs.iter().filter(|r| r["kind"] == "batch") {
        let key = (r["actor_id"].as_u64(), r["incarnation"].as_u64(), r["seq"].as_u64());
        sent.insert(key, r["checksum"].clone());
    }
    for it in learner_iterations(&recs) {
        for u in it["used"].as_array().expect("used batches recorded") {
            let key = (u["actor_id"].as_u64(), u["incarnation"].as_u64(), u["seq"].as_u64());
            assert_eq!(sent.get(&key), Some(&u["checksum_used"]), "batch {key:?} as used: {u}");
        }
    }
    let disturbed = final_success(&recs);
    eprintln!("final success: {calm:.3} undisturbed, {disturbed:.3} with {kills} actor kills");
    // Undisturbed runs of these settings with seeds 11–14 gave 0.90, 0.88, 0.87, 0.81: a spread
    // of about ±0.05, so a loss of more than 0.15 is not noise.
    assert!(disturbed >= calm - 0.15, "success {disturbed:.2} with kills vs {calm:.2} without");
    assert!(files_with_prefix(&prefix).is_empty(), "left behind: {:?}", files_with_prefix(&prefix));
}

#[test]
fn representation_server_killed_consumers_keep_phi_and_take_the_next_version() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let prefix = format!("test{}_rk_", std::process::id());
    let sets = [
        "iterations=80",
        "eval_every=0",
        "seed=2",
        "shaping.warmup_iterations=5",
        "repr.refit_min_new_trajectories=200",
        "repr.steps_per_refit=100",
    ];
    let child = up(&run_dir, &prefix, "nav2d-wall-shaped", &sets);
    let shaped = |recs: &[Value]| -> Vec<(u64, Option<u64>)> {
        learner_iterations(recs)
            .iter()
            .map(|r| (r["step"].as_u64().unwrap(), r["shaping_phi_version"].as_u64()))
            .collect()
    };
    let deadline = Instant::now() + Duration::from_secs(300);
    let killed_at = loop {
        let recs = records(&run_dir);
        if let Some(&(it, Some(v))) = shaped(&recs).last() {
            if v >= 1 {
                assert!(sigkill(pid_of(&run_dir, "repserver").unwrap()));
                break (it, v);
            }
        }
        assert!(Instant::now() < deadline, "no shaped iteration");
        std::thread::sleep(Duration::from_millis(20));
    };
    finish(child);
    let recs = records(&run_dir);
    assert!(recs.iter().any(|r| r["kind"] == "restart" && r["name"] == "repserver"), "restart recorded");
    let after: Vec<(u64, Option<u64>)> =
        shaped(&recs).into_iter().filter(|(it, _)| *it > killed_at.0).collect();
    assert!(!after.is_empty());
    assert!(
        after.iter().all(|(_, v)| v.is_some_and(|v| v >= killed_at.1)),
        "the learner kept shaping with the last φ: {after:?}"
    );
    let newest = after.iter().filter_map(|(_, v)| *v).max().unwrap();
    assert!(newest > killed_at.1, "no φ after v{} reached the learner: {after:?}", killed_at.1);
    assert!(files_with_prefix(&prefix).is_empty(), "left behind: {:?}", files_with_prefix(&prefix));
}

#[test]
fn processes_of_a_killed_supervisor_stop_instead_of_lingering() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let prefix = format!("test{}_uk_", std::process::id());
    let mut sets = NAV.to_vec();
    sets.push("iterations=100000");
    let mut child = up(&run_dir, &prefix, "nav2d-wall", &sets);
    wait_for_iteration(&run_dir, 3);
    let pids: Vec<i32> =
        ["learner", "actor-0", "actor-1"].iter().map(|n| pid_of(&run_dir, n).unwrap()).collect();
    child.kill().unwrap(); // SIGKILL: `arcrl up` gets no chance to stop anything
    child.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    // SAFETY: signal 0 only checks that the pid exists.
    while pids.iter().any(|&p| unsafe { libc::kill(p, 0) } == 0) {
        assert!(Instant::now() < deadline, "processes of the killed supervisor still run");
        std::thread::sleep(Duration::from_millis(50));
    }
    // `arcrl up` did not live to remove its node-counter segment; nothing else is left.
    for f in files_with_prefix(&prefix) {
        assert!(f.to_string_lossy().ends_with("global_mgmt"), "left behind: {}", f.display());
        let _ = std::fs::remove_file(f);
    }
}
