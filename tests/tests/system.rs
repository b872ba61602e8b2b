//! System tests: real `arcrl up` runs with real actor and learner processes over iceoryx2.

use arcrl_shared::metrics::Record;
use arcrl_tests::{arcrl, finish, learner_iterations, TestRun};
use std::collections::{HashMap, HashSet};

#[test]
fn two_actor_processes_train_nav2d_wall_through_shared_memory() {
    let run = TestRun::new("sys");
    run.up_to_end(
        "nav2d-wall",
        &[
            "iterations=30",
            "eval_every=30",
            "seed=3",
            // Lag 0 with one batch per actor and version makes the run independent of timing, so
            // the learning threshold below is deterministic (a loaded CI machine changed lags before).
            "pipeline.max_policy_lag=0",
            "pipeline.batches_per_version=1",
            "repr.enabled=false",
            // The GCP objective the threshold below was calibrated with (the paper's). The
            // preset's curriculum spends half of the first 30 iterations' goals behind the wall,
            // which slows early uniform-goal success (0.17 at iteration 30 in one run).
            "trpo.min_log_std=-inf",
            "env_config.blocked_goal_fraction=0",
        ],
        &["--actors", "2", "--verify-zero-copy"],
    );
    let recs = run.records();
    let iterations = learner_iterations(&recs);
    assert_eq!(iterations.len(), 30, "one record per iteration");

    // Learning across processes: from ≈0.1 (random policy) to clearly better in 30 iterations.
    // Measured with these settings: 0.08 → 0.32 since walls meet the border solidly (the floor
    // was 0.35 while a point could slip under the wall along the border, which made it easier).
    let first = iterations[0].f64("success_rate").unwrap();
    let last = iterations[29].f64("eval_success_rate").unwrap();
    assert!(last >= 0.28 && last > first + 0.2, "success {first} → {last}");

    // Zero copy: every batch the learner used was read in place from the run's shared memory,
    // and its bytes hash to what the actor computed when it wrote them.
    let mut sent = HashMap::new();
    for r in recs.iter().filter(|r| r.kind == "batch") {
        sent.insert((r.u64("actor_id").unwrap(), r.u64("seq").unwrap()), r.get("checksum").clone());
    }
    let mut actors_seen = HashSet::new();
    for it in &iterations {
        for u in it.get("used").as_array().expect("used batches recorded") {
            let shm = u["shm_file"].as_str().expect("payload mapped from a /dev/shm file");
            assert!(shm.starts_with(&format!("/dev/shm/{}", run.prefix)), "payload in {shm}");
            assert_eq!(u["checksum_used"], u["checksum_sent"], "bytes changed on the way: {u}");
            let key = (u["actor_id"].as_u64().unwrap(), u["seq"].as_u64().unwrap());
            assert_eq!(sent.get(&key), Some(&u["checksum_used"]), "actor's own record of {key:?}");
            actors_seen.insert(key.0);
        }
    }
    assert_eq!(actors_seen.len(), 2, "both actors contributed");
    run.assert_no_leftovers();

    // The same numbers in TensorBoard event files: one per process, every record's CRCs valid,
    // one `iteration/return_mean` scalar per iteration.
    let tb = run.dir.tensorboard("learner");
    let file = std::fs::read_dir(&tb).unwrap().next().expect("a learner event file").unwrap().path();
    assert!(file.file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."));
    let events = arcrl_shared::tensorboard::read_records(&file).unwrap();
    let tag = b"iteration/return_mean";
    let with_tag = events.iter().filter(|e| e.windows(tag.len()).any(|w| w == tag)).count();
    assert_eq!(with_tag, 30, "return scalars in {}", file.display());
    for p in ["actor-0", "actor-1", "up"] {
        assert!(run.dir.tensorboard(p).is_dir(), "no event file of {p}");
    }

    // The dashboard replays the finished run: final iteration, every process, finished.
    let frame = run.monitor_snapshot();
    for want in ["iteration 30/30", "finished", "actor-0", "actor-1", "learner", "eval"] {
        assert!(frame.contains(want), "`{want}` not in the monitor frame:\n{frame}");
    }
    assert!(
        run.leftover_files().is_empty(),
        "the monitor of a finished run created {:?}",
        run.leftover_files()
    );

    // Learning curves as PNGs.
    let out = arcrl().arg("plot").arg(run.path()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for name in ["return", "success", "kl", "entropy", "lag"] {
        let path = run.dir.plot(&format!("{name}.png"));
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
    let run = TestRun::new("bad");
    for (arg, key) in [
        ("pipeline.actors=0", "pipeline.actors"),
        ("env_config.epsilon=-1", "epsilon"),
        ("no_such_key=1", "no_such_key"),
        ("iterations=\"many\"", "iterations"),
    ] {
        let out = run.up_command("nav2d-wall", &[arg], &[]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{arg} accepted");
        assert!(err.contains(key), "error for {arg} does not name {key}: {err}");
        assert!(!run.dir.logs().exists(), "processes were started for {arg}");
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
    let run = TestRun::new("rep");
    let up = run.up(
        "nav2d-wall",
        &[
            "iterations=40",
            "eval_every=0",
            "seed=1",
            "repr.refit_every_versions=4", // refits while the test watches (the preset: every 60th)
            "repr.steps_per_refit=200",
            "repr.max_request_states=1000",
        ],
        &["--actors", "2"],
    );

    // Another process's view: a client on the run's prefix.
    let t = Transport::new(&run.prefix, "test-client", Limits { actors: 2 }).unwrap();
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
    // Fuzz: random header dimensions, payload sizes and bit patterns (NaN, ±Inf, subnormals,
    // huge values): every request is answered or refused, none goes unanswered.
    let mut rng = arcrl_shared::rng::Rng::new(0xf022);
    let (mut answered, mut refused_n) = (0, 0);
    for _ in 0..300 {
        let dim = rng.below(6) as u32;
        let len = rng.below(2 * 1200);
        let states: Vec<f32> = (0..len)
            .map(|_| match rng.below(3) {
                0 => f32::from_bits(rng.next_u64() as u32),
                1 => rng.range(-1e30, 1e30),
                _ => rng.range(-1.0, 1.0),
            })
            .collect();
        match client.query_raw(dim, &states, long) {
            Ok(e) => {
                assert!(e.data.iter().all(|v| v.is_finite()), "a served embedding is not finite");
                answered += 1;
            }
            Err(PhiError::Refused { .. }) => refused_n += 1,
            Err(other) => panic!("request of dimension {dim} and {len} floats got {other}"),
        }
    }
    eprintln!("φ fuzz: 300 requests, {answered} answered, {refused_n} refused, 0 unanswered");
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

    // The decoder ψ beside φ, from the first refit on: latents in, states out, same protocol.
    let mut decoder = PhiClient::decoder(&t, 2, &ReprConfig::default()).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let decoded = loop {
        match decoder.query(&[0.0, 0.0, 0.5, -0.5], Duration::from_millis(500)) {
            Ok(e) => break e,
            Err(e) => assert!(Instant::now() < deadline, "no ψ server: {e}"),
        }
    };
    assert_eq!((decoded.latent_dim, decoded.data.len()), (2, 4), "two 2-D states");
    assert!(decoded.data.iter().all(|v| v.is_finite()));
    let (s, m) = refused(decoder.query_raw(3, &[0.0; 6], long));
    assert!(s == PhiStatus::WrongDimension && m.contains("latent dimension 3"), "{s:?}: {m}");
    let (s, m) = refused(decoder.query(&[f32::INFINITY, 0.0], long));
    assert!(s == PhiStatus::NotFinite && m.contains("inf"), "{s:?}: {m}");
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut matched = false;
    while Instant::now() < deadline && !matched {
        decoder.follow().unwrap();
        let remote = decoder.query(&[0.2, 0.1], long).unwrap();
        if let Some(local) = decoder.embed_local(&[0.2, 0.1]) {
            if local.version == remote.version {
                for (a, b) in local.data.iter().zip(&remote.data) {
                    assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "local ψ {a} vs served {b}");
                }
                matched = true;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(matched, "never saw one ψ version both served and published");
    drop(decoder);
    drop(client);
    drop(t);

    finish(up);
    let recs = run.records();
    let refits: Vec<&Record> = recs.iter().filter(|r| r.is("repserver", "refit")).collect();
    assert!(refits.len() >= 3, "{} refits", refits.len());
    for (i, r) in refits.iter().enumerate() {
        assert_eq!(r.u64("version"), Some(i as u64 + 1), "versions count up: {r:?}");
        assert!(r.f64("val_loss").is_some_and(f64::is_finite), "validation loss reported: {r:?}");
        assert!(r.f64("psi_val_error").is_some_and(f64::is_finite), "ψ's held-out error reported: {r:?}");
    }
    assert!(run.dir.psi().exists(), "ψ is checkpointed beside φ");
    assert!(refits.last().unwrap().u64("refused").unwrap() >= 3);
    run.assert_no_leftovers();

    // `arcrl embed` reads the newest φ checkpoint; bad input is an error naming the line.
    let embed = |input: &str| {
        let mut c = arcrl()
            .arg("embed")
            .arg(run.path())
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
