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
        .args(["--set", &format!("pipeline.prefix={prefix}"), "--set", "repr.enabled=false"])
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

    // The same numbers in TensorBoard event files: one per process, every record's CRCs valid,
    // one `iteration/return_mean` scalar per iteration.
    let tb = run_dir.join("tensorboard/learner");
    let file = std::fs::read_dir(&tb).unwrap().next().expect("a learner event file").unwrap().path();
    assert!(file.file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."));
    let events = arcrl_shared::tensorboard::read_records(&file).unwrap();
    let tag = b"iteration/return_mean";
    let with_tag = events.iter().filter(|e| e.windows(tag.len()).any(|w| w == tag)).count();
    assert_eq!(with_tag, 30, "return scalars in {}", file.display());
    for p in ["actor-0", "actor-1", "up"] {
        assert!(run_dir.join("tensorboard").join(p).is_dir(), "no event file of {p}");
    }

    // The dashboard replays the finished run: final iteration, every process, finished.
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["monitor", "--snapshot"])
        .arg(&run_dir)
        .output()
        .unwrap();
    let frame = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for want in ["iteration 30/30", "finished", "actor-0", "actor-1", "learner", "eval"] {
        assert!(frame.contains(want), "`{want}` not in the monitor frame:\n{frame}");
    }
    assert!(shm_files(&prefix).is_empty(), "the monitor of a finished run created {:?}", shm_files(&prefix));

    // Learning curves as PNGs.
    let out = Command::new(env!("CARGO_BIN_EXE_arcrl")).arg("plot").arg(&run_dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for name in ["return", "success", "kl", "entropy", "lag"] {
        let path = run_dir.join("plots").join(format!("{name}.png"));
        let decoder = png::Decoder::new(std::fs::File::open(&path).unwrap());
        let info = decoder.read_info().unwrap().info().clone();
        assert!(
            info.width >= 400 && info.height >= 300,
            "{}: {}×{}",
            path.display(),
            info.width,
            info.height
        );
    }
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

/// The representation server inside a real run: refits φ from the run's rollouts, serves φ(s) to
/// another process, answers bad requests with errors naming the problem and keeps serving, and
/// leaves a φ checkpoint that `arcrl embed` uses.
#[test]
fn representation_server_refits_and_serves_phi_during_a_run() {
    use arcrl_shared::ipc::{Limits, PhiStatus, Transport};
    use arcrl_shared::phi::{PhiClient, PhiError};
    use arcrl_shared::repr::ReprConfig;
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let prefix = format!("test{}_rep_", std::process::id());
    let mut up = Command::new(env!("CARGO_BIN_EXE_arcrl"))
        .args(["up", "nav2d-wall", "--actors", "2", "--quiet", "--run-dir"])
        .arg(&run_dir)
        .args(["--set", "iterations=40", "--set", "eval_every=0", "--set", "seed=1"])
        .args(["--set", "repr.refit_min_new_trajectories=200", "--set", "repr.steps_per_refit=200"])
        .args(["--set", "repr.max_request_states=1000"])
        .args(["--set", &format!("pipeline.prefix={prefix}")])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();

    // Another process's view: a client on the run's prefix.
    let t = Transport::new(&prefix, "test-client", Limits { actors: 2 }).unwrap();
    let mut client = PhiClient::new(&t, 2, &ReprConfig::default()).unwrap();
    let start = Instant::now();
    let first = loop {
        match client.query(&[0.1, -0.2, 0.5, 0.5], Duration::from_millis(500)) {
            Ok(e) => break e,
            Err(e) => assert!(start.elapsed() < Duration::from_secs(60), "no φ server: {e}"),
        }
    };
    assert_eq!((first.latent_dim, first.data.len()), (2, 4));
    assert!(first.data.iter().all(|v| v.is_finite()));

    let refused = |r: Result<_, PhiError>| match r {
        Err(PhiError::Refused { status, message }) => (status, message),
        other => panic!("expected an error response, got {other:?}"),
    };
    let long = Duration::from_secs(5);
    let (s, m) = refused(client.query_raw(3, &[0.0; 6], long));
    assert!(s == PhiStatus::WrongDimension && m.contains("dimension 3"), "{s:?}: {m}");
    let (s, m) = refused(client.query(&[0.0, f32::NAN], long));
    assert!(s == PhiStatus::NotFinite && m.contains("NaN"), "{s:?}: {m}");
    let (s, m) = refused(client.query(&vec![0.0; 2 * 1001], long));
    assert!(s == PhiStatus::TooLarge && m.contains("1001"), "{s:?}: {m}");
    // Still serving, and the same state embeds the same way under one φ version.
    let again = client.query(&[0.1, -0.2, 0.5, 0.5], long).expect("the server survived bad requests");
    assert_eq!(again.latent_dim, 2);

    // Follow the published weights: local evaluation matches the server's answer at one version.
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut matched = false;
    while Instant::now() < deadline && !matched {
        client.follow().unwrap();
        let remote = client.query(&[0.3, 0.3], long).unwrap();
        if let Some(local) = client.embed_local(&[0.3, 0.3]) {
            if local.version == remote.version && remote.version > 0 {
                for (a, b) in local.data.iter().zip(&remote.data) {
                    assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "local {a} vs served {b}");
                }
                matched = true;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(matched, "never saw a refitted φ both served and published");
    drop(client);
    drop(t);

    let status = up.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(up.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "arcrl up failed: {err}");
    let recs = records(&run_dir);
    let refits: Vec<&Value> =
        recs.iter().filter(|r| r["process"] == "repserver" && r["kind"] == "refit").collect();
    assert!(refits.len() >= 3, "{} refits", refits.len());
    for (i, r) in refits.iter().enumerate() {
        assert_eq!(r["version"].as_u64(), Some(i as u64 + 1), "versions count up: {r}");
        assert!(r["val_loss"].as_f64().is_some_and(f64::is_finite), "validation loss reported: {r}");
    }
    assert!(refits.last().unwrap()["refused"].as_u64().unwrap() >= 3);
    assert!(shm_files(&prefix).is_empty(), "shared memory left: {:?}", shm_files(&prefix));

    // `arcrl embed` reads the newest φ checkpoint; bad input is an error naming the line.
    let embed = |input: &str| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_arcrl"))
            .arg("embed")
            .arg(&run_dir)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::io::Write::write_all(c.stdin.as_mut().unwrap(), input.as_bytes()).unwrap();
        c.wait_with_output().unwrap()
    };
    let out = embed("0.1,0.2\n# comment\n-0.5 0.5\n");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<Vec<f32>> =
        text.lines().map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 2);
    assert!(rows.iter().all(|r| r.len() == 2));
    let out = embed("0.1,0.2\n0.1,0.2,0.3\n");
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(msg.contains("line 2") && msg.contains("dimension 2"), "{msg}");
}
