//! One run across two "hosts": two process trees with different iceoryx2 prefixes (so they share
//! no memory), connected only by Zenoh over loopback TCP (`arcrl up --listen` and `arcrl join`).

use arcrl_shared::metrics::{read_records, Record};
use arcrl_shared::run_dir::RunDir;
use arcrl_tests::{arcrl, finish, learner_iterations, sigkill, TestRun};
use std::collections::HashMap;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// A loopback endpoint with a port that was free a moment ago.
fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

/// `arcrl join <endpoint> --actors 1` into `remote`'s directory, on `remote`'s prefix.
fn join(endpoint: &str, remote: &TestRun) -> Child {
    arcrl()
        .args(["join", endpoint, "--actors", "1", "--quiet", "--prefix", &remote.prefix, "--run-dir"])
        .arg(remote.path())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting arcrl join")
}

/// Mean of the last three evaluations.
fn final_success(recs: &[Record]) -> f64 {
    let evals: Vec<f64> =
        learner_iterations(recs).iter().filter_map(|r| r.f64("eval_success_rate")).collect();
    evals[evals.len() - 3..].iter().sum::<f64>() / 3.0
}

/// Checks every batch the learner used from an actor of `remote` against the checksum that
/// actor recorded after writing it; returns how many there were.
fn remote_batches_used(hub: &[Record], remote: &[Record]) -> usize {
    let mut written = HashMap::new();
    for r in remote.iter().filter(|r| r.kind == "batch") {
        written.insert((r.u64("actor_id"), r.u64("incarnation"), r.u64("seq")), r.get("checksum").clone());
    }
    let ids: Vec<Option<u64>> = written.keys().map(|k| k.0).collect();
    let mut used = 0;
    for it in learner_iterations(hub) {
        for u in it.get("used").as_array().expect("used batches recorded") {
            let key = (u["actor_id"].as_u64(), u["incarnation"].as_u64(), u["seq"].as_u64());
            if ids.contains(&key.0) {
                assert_eq!(written.get(&key), Some(&u["checksum_used"]), "remote batch {key:?} as used: {u}");
                used += 1;
            }
        }
    }
    used
}

/// One local actor of half an iteration's trajectories, one batch per policy version: every
/// iteration needs a batch from the other host too.
/// The GCP objective and seed whose final success the actor-kill fault test calibrated (spread
/// about ±0.05 over seeds at 100 iterations).
const SETS: [&str; 10] = [
    "iterations=100",
    "eval_every=10",
    "repr.enabled=false",
    "pipeline.max_policy_lag=1",
    "pipeline.actors=1",
    "pipeline.envs_per_actor=50",
    "pipeline.batches_per_version=1",
    "trpo.min_log_std=-inf",
    "env_config.blocked_goal_fraction=0",
    "seed=11",
];

#[test]
fn a_run_across_two_hosts_learns_like_one_and_uses_the_remote_actors_batches_intact() {
    let endpoint = free_endpoint();
    let hub = TestRun::new("hub");
    let remote = TestRun::new("remote");
    let up = hub.up("nav2d-wall", &SETS, &["--verify-zero-copy", "--listen", &endpoint]);
    let joined = join(&endpoint, &remote);
    finish(up);
    finish(joined);
    let (recs, remote_recs) = (hub.records(), read_records(&RunDir::new(remote.path()).metrics()));
    let used = remote_batches_used(&recs, &remote_recs);
    // The remote actor's records reached the run's own metrics.jsonl, as `<host>/actor-1`.
    let batches = |rs: &[Record], remote_name: bool| {
        rs.iter().filter(|r| r.kind == "batch" && r.process.contains('/') == remote_name).count()
    };
    assert!(batches(&recs, true) > 0, "no remote batch record in the run's metrics.jsonl");
    assert_eq!(batches(&recs, true), batches(&remote_recs, false), "remote records relayed, none lost");
    let bridged = final_success(&recs);

    // The same run on one host with the same number of actors.
    let local = TestRun::new("local");
    let mut sets = SETS.to_vec();
    sets.push("pipeline.actors=2");
    local.up_to_end("nav2d-wall", &sets, &[]);
    let one_host = final_success(&local.records());
    let total: usize =
        learner_iterations(&recs).iter().map(|r| r.get("used").as_array().unwrap().len()).sum();
    eprintln!(
        "two hosts: {used} of {total} batches used came over Zenoh, all intact; final success {bridged:.2} \
         against {one_host:.2} on one host"
    );
    assert!(used * 5 >= total, "only {used} of {total} batches came from the remote host");
    assert!(bridged >= one_host - 0.15, "success {bridged:.2} across hosts vs {one_host:.2} on one");
    hub.assert_no_leftovers();
    remote.assert_no_leftovers();
}

#[test]
fn losing_the_remote_host_or_its_bridge_leaves_the_learner_training_and_the_host_rejoins() {
    let endpoint = free_endpoint();
    let hub = TestRun::new("hub2");
    let mut sets = SETS.to_vec();
    sets.push("iterations=200");
    let up = hub.up("nav2d-wall", &sets, &["--verify-zero-copy", "--listen", &endpoint]);
    let first = TestRun::new("r1");
    let mut joined = join(&endpoint, &first);
    let remote_used =
        |r: &TestRun| remote_batches_used(&hub.records(), &read_records(&RunDir::new(r.path()).metrics()));
    let wait_for = |what: &str, ok: &dyn Fn() -> bool| {
        let deadline = Instant::now() + Duration::from_secs(120);
        while !ok() {
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait_for("remote batches", &|| remote_used(&first) >= 5);
    // The dashboard of the run shows the remote actor alive.
    let frame = hub.monitor_snapshot();
    assert!(
        frame.lines().any(|l| l.contains("/actor-1") && l.contains("alive")),
        "remote actor not alive:\n{frame}"
    );

    // The remote bridge dies: `arcrl join` restarts it and the remote batches flow again.
    let recs = read_records(&RunDir::new(first.path()).metrics());
    let bridge = recs.iter().rfind(|r| r.is("join", "spawn") && r.str("name") == Some("bridge")).unwrap();
    assert!(sigkill(bridge.get("pid").as_i64().unwrap() as i32));
    let before = remote_used(&first);
    wait_for("remote batches after the bridge restarted", &|| remote_used(&first) >= before + 5);

    // The whole remote host goes (SIGKILL of `arcrl join`; its processes stop with it).
    joined.kill().unwrap();
    joined.wait().unwrap();
    // The learner, short of the remote half of each iteration, republishes its version after
    // `STARVED_REPUBLISH` and trains on its local actor alone.
    let at_loss = learner_iterations(&hub.records()).len();
    hub.wait_for_iteration(at_loss + 10);

    // It comes back under a new prefix and its actors' batches are used again.
    let second = TestRun::new("r2");
    let rejoined = join(&endpoint, &second);
    finish(up);
    finish(rejoined);
    let used_after = remote_used(&second);
    eprintln!(
        "the learner went on without the remote host; {used_after} of its batches used after it rejoined"
    );
    assert!(used_after >= 5, "only {used_after} batches from the rejoined host");
    hub.assert_no_leftovers();
    second.assert_no_leftovers();
    // The killed `arcrl join` did not live to remove its node-counter segment (as a killed
    // `arcrl up`; the next run of this user removes those of `arcrl<pid>x…` prefixes).
    for f in first.leftover_files() {
        assert!(f.to_string_lossy().ends_with("global_mgmt"), "left behind: {}", f.display());
        let _ = std::fs::remove_file(f);
    }
}
