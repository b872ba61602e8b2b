//! System tests: real `arcrl up` runs with real actor and learner processes over iceoryx2.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn records(run_dir: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).expect("metrics.jsonl");
    text.lines().map(|l| serde_json::from_str(l).expect("a JSON line")).collect()
}

fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn two_actor_processes_train_nav2d_wall_through_shared_memory() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let prefix = format!("test{}_sys_", std::process::id());
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["up", "nav2d-wall", "--actors", "2", "--quiet", "--verify-zero-copy", "--run-dir"])
        .arg(&run_dir)
        .args(["--set", "iterations=30", "--set", "eval_every=30", "--set", "seed=3"])
        // Lag 0 with one batch per actor and version makes the run independent of timing, so the
        // learning threshold below is deterministic (a loaded CI machine changed lags before).
        .args(["--set", "pipeline.max_policy_lag=0", "--set", "pipeline.batches_per_version=1"])
        .args(["--set", &format!("pipeline.prefix={prefix}")])
        .output()
        .unwrap();
    assert!(out.status.success(), "arcrl up failed: {}", String::from_utf8_lossy(&out.stderr));
    let recs = records(&run_dir);
    let iterations: Vec<&Value> =
        recs.iter().filter(|r| r["process"] == "learner" && r["kind"] == "iteration").collect();
    assert_eq!(iterations.len(), 30, "one record per iteration");

    // Learning across processes: from ≈0.1 (random policy) to clearly better in 30 iterations.
    let first = iterations[0]["success_rate"].as_f64().unwrap();
    let last = iterations[29]["eval_success_rate"].as_f64().unwrap();
    assert!(last >= 0.35 && last > first + 0.2, "success {first} → {last}");

    // Zero copy: every batch the learner used was read in place from the run's shared memory,
    // and its bytes hash to what the actor computed when it wrote them.
    let mut sent = std::collections::HashMap::new();
    for r in recs.iter().filter(|r| r["kind"] == "batch") {
        sent.insert((r["actor_id"].as_u64().unwrap(), r["seq"].as_u64().unwrap()), r["checksum"].clone());
    }
    let mut actors_seen = std::collections::HashSet::new();
    for it in &iterations {
        for u in it["used"].as_array().expect("used batches recorded") {
            let shm = u["shm_file"].as_str().expect("payload mapped from a /dev/shm file");
            assert!(shm.starts_with(&format!("/dev/shm/{prefix}")), "payload in {shm}");
            assert_eq!(u["checksum_used"], u["checksum_sent"], "bytes changed on the way: {u}");
            let key = (u["actor_id"].as_u64().unwrap(), u["seq"].as_u64().unwrap());
            assert_eq!(sent.get(&key), Some(&u["checksum_used"]), "actor's own record of {key:?}");
            actors_seen.insert(key.0);
        }
    }
    assert_eq!(actors_seen.len(), 2, "both actors contributed");
    assert!(shm_files(&prefix).is_empty(), "left behind: {:?}", shm_files(&prefix));
}

#[test]
fn impossible_config_is_refused_before_any_process_starts() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    for (arg, key) in [
        ("pipeline.actors=0", "pipeline.actors"),
        ("env_config.epsilon=-1", "epsilon"),
        ("no_such_key=1", "no_such_key"),
        ("iterations=\"many\"", "iterations"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
            .args(["up", "nav2d-wall", "--quiet", "--run-dir"])
            .arg(&run_dir)
            .args(["--set", arg])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{arg} accepted");
        assert!(err.contains(key), "error for {arg} does not name {key}: {err}");
        assert!(!run_dir.join("logs").exists(), "processes were started for {arg}");
    }
}
