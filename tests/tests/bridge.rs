//! One run across two "hosts": two process trees with different iceoryx2 prefixes (so they share
//! no memory), connected only by Zenoh over loopback TCP (`arcrl up --listen` and `arcrl join`).

use arcrl_deploy::multihost::security::open_session;
use arcrl_deploy::multihost::wire::{encode_rollout, ROLLOUT_HEADER_BYTES};
use arcrl_shared::metrics::{read_records, Record};
use arcrl_shared::run_dir::RunDir;
use arcrl_tests::{
    arcrl, assert_iterations_continuous, assert_used_batches_intact, batches_written, final_success, finish,
    kill_test_settings, learner_iterations, longest_gap, rogue_rollouts, sigkill, wait_for_rejections,
    Running, Start, TestRun,
};
use std::process::Stdio;
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// A loopback endpoint with a port that was free a moment ago.
fn free_endpoint() -> String {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    format!("tcp/127.0.0.1:{port}")
}

/// `arcrl join <endpoint> --actors 1` into `remote`'s directory, on `remote`'s prefix.
fn join(endpoint: &str, remote: &TestRun) -> Running {
    join_command(endpoint, remote).args(["--prefix", &remote.prefix]).start("arcrl join")
}

/// `arcrl join <endpoint> --actors 1` into `remote`'s directory, not yet started.
fn join_command(endpoint: &str, remote: &TestRun) -> std::process::Command {
    join_actors(endpoint, remote, 1)
}

/// `arcrl join <endpoint> --actors <actors>` into `remote`'s directory, not yet started.
fn join_actors(endpoint: &str, remote: &TestRun, actors: usize) -> std::process::Command {
    let mut c = arcrl();
    c.args(["join", endpoint, "--actors", &actors.to_string(), "--quiet", "--run-dir"]);
    c.arg(remote.path()).stderr(Stdio::piped());
    c
}

/// Checks every batch the learner used from an actor of `remote` against the checksum that
/// actor recorded after writing it; returns how many there were.
fn remote_batches_used(hub: &[Record], remote: &[Record]) -> usize {
    let written = batches_written(remote);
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

/// A Zenoh peer that is not a bridge of the run publishes malformed messages on the run's rollout
/// key: three the hub cannot decode or that exceed any batch, then each of [`rogue_rollouts`] one
/// at a time (the hub passes them on; the learner must refuse them). Returns both counts.
fn send_rogue_rollouts(endpoint: &str, hub: &TestRun) -> (usize, usize) {
    let cfg = arcrl_shared::config::load("nav2d-wall", &SETS.map(String::from)).unwrap();
    let spec = arcrl_shared::env::make_env(&cfg.env, &cfg.env_config).unwrap().spec().clone();
    let session = open_session(None, Some(endpoint), &Default::default()).unwrap();
    let key = format!("arcrl/{}/rollouts", hub.prefix);
    // Blocking, as the run's own publishers: by default Zenoh drops a put that finds the link's
    // queue full, which a slow hub (a loaded machine) lets happen after the large message below.
    let rogue = session.declare_publisher(key).congestion_control(CongestionControl::Block).wait().unwrap();
    // A put before the hub's subscription reaches this new session goes nowhere: wait for it.
    let deadline = Instant::now() + Duration::from_secs(30);
    while !rogue.matching_status().wait().unwrap().matching() {
        assert!(Instant::now() < deadline, "the hub's rollout subscription never reached the rogue peer");
        std::thread::sleep(Duration::from_millis(20));
    }
    let rogues = rogue_rollouts(&spec, cfg.envs_per_actor());
    let first = &rogues[0];
    let whole = encode_rollout(&first.header, &first.payload);
    let batch = arcrl_shared::rollout::RolloutLayout::for_spec(&spec, cfg.envs_per_actor()).len();
    let undecodable = [
        whole[..ROLLOUT_HEADER_BYTES - 1].to_vec(),
        whole[..ROLLOUT_HEADER_BYTES + 3].to_vec(),
        encode_rollout(&first.header, &vec![0.0; 2 * batch + 1]),
    ];
    for bytes in &undecodable {
        rogue.put(bytes.clone()).wait().unwrap();
    }
    for (i, r) in rogues.iter().enumerate() {
        rogue.put(encode_rollout(&r.header, &r.payload)).wait().unwrap();
        wait_for_rejections(hub, i + 1);
    }
    let reasons: Vec<String> = hub
        .records()
        .iter()
        .filter(|r| r.is("learner", "rejected"))
        .filter_map(|r| r.str("reason").map(String::from))
        .collect();
    for (reason, r) in reasons.iter().zip(&rogues) {
        assert!(reason.contains(r.refusal), "expected a refusal for `{}`, got `{reason}`", r.refusal);
    }
    (undecodable.len(), rogues.len())
}

/// One local actor of half an iteration's trajectories, one batch per policy version: every
/// iteration needs a batch from the other host too.
/// The GCP objective and seed whose final success the actor-kill fault test calibrated (spread
/// about ±0.05 over seeds at 100 iterations).
const SETS: [&str; 11] = [
    "iterations=100",
    "eval_every=10",
    "repr.enabled=false",
    "pipeline.deterministic=false",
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
    hub.wait_for_iteration(2);
    let (hub_refused, learner_refused) = send_rogue_rollouts(&endpoint, &hub);
    finish(up);
    finish(joined);
    let (recs, remote_recs) = (hub.records(), read_records(&RunDir::new(remote.path()).metrics()));
    // Every rogue message was refused: the hub's bridge counted those it could not decode or
    // that exceed any batch, the learner recorded each of the others with its reason.
    let hub_bridge = recs.iter().rfind(|r| r.is("bridge", "bridge")).expect("the hub's bridge record");
    assert_eq!(hub_bridge.u64("refused"), Some(hub_refused as u64), "{hub_bridge:?}");
    let rejected = recs.iter().filter(|r| r.is("learner", "rejected")).count();
    assert_eq!(rejected, learner_refused, "learner refusals");
    eprintln!(
        "rogue Zenoh publisher: {} messages tried, {hub_refused} refused by the hub, {learner_refused} by the \
         learner, 0 accepted",
        hub_refused + learner_refused
    );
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
    // This host's prefix is `arcrl join`'s own (`arcrl<pid>x…`), as on a real host: the files
    // a killed tree leaves are then recognisably those of a dead run.
    let first = TestRun::new("r1");
    let mut joined = join_command(&endpoint, &first).start("arcrl join");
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
    // The killed `arcrl join` did not live to remove its files; the next `arcrl join` (or
    // `arcrl up`) of this user removed them, as those of a dead run.
    let first_prefix =
        arcrl_shared::config::load(&RunDir::new(first.path()).config().display().to_string(), &[])
            .unwrap()
            .pipeline
            .prefix;
    assert!(first_prefix.starts_with("arcrl"), "{first_prefix}");
    let left = arcrl_deploy::launch::shm::leftover_files(&first_prefix);
    assert!(left.is_empty(), "the killed host's files are still there: {left:?}");
}

/// Queries `client` until it answers, for up to a minute.
fn query_until_served(
    client: &mut arcrl_shared::phi::PhiClient,
    rows: &[f32],
) -> arcrl_shared::phi::Embeddings {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match client.query(rows, Duration::from_millis(500)) {
            Ok(e) => return e,
            Err(e) => assert!(Instant::now() < deadline, "no answer: {e}"),
        }
    }
}

#[test]
fn a_host_joined_over_tls_with_a_password_serves_phi_and_psi_from_its_own_replica() {
    use arcrl_shared::ipc::{Limits, PhiStatus, Transport};
    use arcrl_shared::phi::{PhiClient, PhiError};
    use arcrl_shared::repr::ReprConfig;
    // Over TLS, with a password: the hub's certificate, key and user list are the run's config;
    // the joining host brings the CA and its password file.
    let endpoint = free_endpoint().replace("tcp/", "tls/");
    let hub = TestRun::new("hub3");
    let remote = TestRun::new("r3");
    let secrets = tempfile::tempdir().unwrap();
    let (ca, cert, key) = tls_files(secrets.path(), "hub3");
    let (users, password) = (secrets.path().join("users"), secrets.path().join("password"));
    std::fs::write(&users, "actors:3x4mpl3\n").unwrap();
    std::fs::write(&password, "3x4mpl3\n").unwrap();
    let files = [
        format!("pipeline.tls_certificate=\"{cert}\""),
        format!("pipeline.tls_private_key=\"{key}\""),
        format!("pipeline.auth_dictionary=\"{}\"", users.display()),
    ];
    let mut sets = vec![
        "iterations=40",
        "eval_every=0",
        "seed=1",
        "pipeline.deterministic=false",
        "pipeline.actors=1",
        "repr.refit_min_new_trajectories=200",
        "repr.steps_per_refit=200",
        "repr.refit_share=1", // refits whenever due, not at the preset's rationed pace
        "repr.refit_max_steps=0",
    ];
    sets.extend(files.iter().map(String::as_str));
    let up = hub.up("nav2d-wall", &sets, &["--listen", &endpoint]);
    let joined = join_command(&endpoint, &remote)
        .args(["--prefix", &remote.prefix, "--tls-root-ca", &ca, "--user", "actors", "--password-file"])
        .arg(&password)
        .start("arcrl join");
    let repr = ReprConfig::default();
    let (t_hub, t_remote) = (
        Transport::new(&hub.prefix, "test-client", Limits { actors: 1 }).unwrap(),
        Transport::new(&remote.prefix, "test-client", Limits { actors: 1 }).unwrap(),
    );
    let states = [0.1, -0.2, 0.5, 0.5, -0.7, 0.3];
    let latents = [0.0, 0.0, 0.5, -0.5];
    for (what, rows, hub_client, remote_client) in [
        (
            "φ",
            &states[..],
            PhiClient::new(&t_hub, 2, &repr).unwrap(),
            PhiClient::new(&t_remote, 2, &repr).unwrap(),
        ),
        (
            "ψ",
            &latents[..],
            PhiClient::decoder(&t_hub, 2, &repr).unwrap(),
            PhiClient::decoder(&t_remote, 2, &repr).unwrap(),
        ),
    ] {
        let (mut hub_client, mut remote_client) = (hub_client, remote_client);
        // The same refitted version answers the same on both hosts, bit for bit.
        let deadline = Instant::now() + Duration::from_secs(120);
        let version = loop {
            let here = query_until_served(&mut hub_client, rows);
            let there = query_until_served(&mut remote_client, rows);
            if here.version == there.version && here.version > 0 {
                assert_eq!(here, there, "{what} on the joined host against the learner's host");
                break here.version;
            }
            assert!(
                Instant::now() < deadline,
                "{what}: versions {} and {} never met",
                here.version,
                there.version
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        // The replica refuses bad requests as the server does, and goes on serving.
        match remote_client.query_raw(3, &[0.0; 6], Duration::from_secs(5)) {
            Err(PhiError::Refused { status: PhiStatus::WrongDimension, .. }) => {}
            other => panic!("{what} replica answered a request of dimension 3 with {other:?}"),
        }
        assert!(remote_client.query(rows, Duration::from_secs(5)).is_ok());
        eprintln!("{what}: version {version} served alike on both hosts");
    }
    finish(up);
    finish(joined);
    // The joined host received φ and ψ versions over the bridge.
    let recs = read_records(&RunDir::new(remote.path()).metrics());
    let spoke = recs.iter().rfind(|r| r.is("bridge", "bridge")).expect("the spoke's bridge record");
    assert!(spoke.u64("phi").unwrap() >= 1 && spoke.u64("psi").unwrap() >= 1, "{spoke:?}");
    drop((t_hub, t_remote));
    hub.assert_no_leftovers();
    remote.assert_no_leftovers();
}

/// A certificate authority and a hub certificate for 127.0.0.1 signed by it, made with the
/// `openssl` command into `dir`: (CA, certificate, private key).
fn tls_files(dir: &std::path::Path, name: &str) -> (String, String, String) {
    let p = |f: &str| dir.join(format!("{name}-{f}")).display().to_string();
    let (ca_key, ca, key, csr, cert, ext) =
        (p("ca.key"), p("ca.pem"), p("hub.key"), p("hub.csr"), p("hub.pem"), p("ext"));
    std::fs::write(&ext, "subjectAltName=IP:127.0.0.1\n").unwrap();
    let ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"];
    let steps: [Vec<&str>; 3] = [
        [
            &["req", "-x509"][..],
            &ec,
            &["-keyout", &ca_key, "-out", &ca, "-days", "2", "-subj", "/CN=arcrl test CA"],
        ]
        .concat(),
        [&["req"][..], &ec, &["-keyout", &key, "-out", &csr, "-subj", "/CN=127.0.0.1"]].concat(),
        vec![
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &ca,
            "-CAkey",
            &ca_key,
            "-CAcreateserial",
            "-out",
            &cert,
            "-days",
            "2",
            "-extfile",
            &ext,
        ],
    ];
    for args in steps {
        let out = std::process::Command::new("openssl").args(&args).output().expect("the openssl command");
        assert!(out.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    (ca, cert, key)
}

#[test]
fn a_secured_hub_admits_only_hosts_with_its_ca_and_a_listed_password() {
    use arcrl_deploy::multihost::security::LinkSecurity;
    use std::path::PathBuf;
    let dir = tempfile::tempdir().unwrap();
    let (ca, cert, key) = tls_files(dir.path(), "a");
    let (other_ca, _, _) = tls_files(dir.path(), "b");
    let users = dir.path().join("users");
    std::fs::write(&users, "alice:s3cret\nbob:hunter2\n").unwrap();
    let endpoint = free_endpoint().replace("tcp/", "tls/");
    let hub = open_session(
        Some(&endpoint),
        None,
        &LinkSecurity {
            certificate: Some(cert.into()),
            private_key: Some(key.into()),
            dictionary: Some(users),
            ..LinkSecurity::default()
        },
    )
    .unwrap();
    let welcome = hub.declare_queryable("arcrl/secured/join").wait().unwrap();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let answering = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok(Some(q)) = welcome.recv_timeout(Duration::from_millis(50)) {
                    q.reply(q.key_expr().clone(), b"welcome".to_vec()).wait().unwrap();
                }
            }
        })
    };
    // Whether a host secured so gets an answer from the hub within `within`.
    let admitted = |root_ca: &str, user: &str, password: &str, within: Duration| {
        let security = LinkSecurity {
            root_ca: Some(PathBuf::from(root_ca)),
            credentials: (!user.is_empty()).then(|| (user.to_string(), password.to_string())),
            ..LinkSecurity::default()
        };
        let session = open_session(None, Some(&endpoint), &security).unwrap();
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            let replies =
                session.get("arcrl/secured/join").timeout(Duration::from_millis(500)).wait().unwrap();
            if replies.recv().is_ok_and(|r| r.result().is_ok()) {
                return true;
            }
        }
        false
    };
    assert!(
        admitted(&ca, "alice", "s3cret", Duration::from_secs(20)),
        "a listed user with the CA was refused"
    );
    let refused = Duration::from_secs(4);
    assert!(!admitted(&ca, "alice", "wrong", refused), "a wrong password was admitted");
    assert!(!admitted(&ca, "", "", refused), "a host without a password was admitted");
    assert!(!admitted(&other_ca, "bob", "hunter2", refused), "a host that trusts another CA connected");
    assert!(admitted(&ca, "bob", "hunter2", Duration::from_secs(20)), "the second listed user was refused");
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    answering.join().unwrap();
}

/// One run of four actors, two beside the learner and two on a host joined over Zenoh, with
/// `kills` SIGKILLs spread evenly over its iterations (seeded schedule): each of a random actor of
/// either host, or one time in ten of the joined host's bridge. Asserts what the single-host soak
/// does: every kill shows as a restart, iterations are logged once each, every batch used hashes
/// to what its actor wrote, no stall beyond 10 s. Returns (kills landed, final success).
fn bridged_run_with_kills(tag: &str, iterations: u64, kills: usize) -> (usize, f64) {
    let endpoint = free_endpoint();
    let hub = TestRun::new(&format!("{tag}h"));
    let remote = TestRun::new(&format!("{tag}r"));
    let mut sets = kill_test_settings(iterations);
    sets.extend(
        ["pipeline.actors=2", "pipeline.envs_per_actor=25", "pipeline.batches_per_version=1"]
            .map(String::from),
    );
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    let up = hub.up("nav2d-wall", &sets, &["--verify-zero-copy", "--listen", &endpoint]);
    let joined = join_actors(&endpoint, &remote, 2).args(["--prefix", &remote.prefix]).start("arcrl join");
    let mut rng = arcrl_shared::rng::Rng::new(2025);
    let (mut landed, mut bridge_kills) = (0, 0);
    for i in 0..kills {
        hub.wait_for_iteration(((2 * i + 1) as u64 * iterations / (2 * kills as u64)).max(1) as usize);
        let (host, victim) = match rng.below(10) {
            0 => (&remote, "bridge".to_string()),
            _ => match rng.below(4) {
                a @ (0 | 1) => (&hub, format!("actor-{a}")),
                a => (&remote, format!("actor-{a}")),
            },
        };
        if host.pid_of(&victim).is_some_and(sigkill) {
            landed += 1;
            bridge_kills += usize::from(victim == "bridge");
        }
        std::thread::sleep(Duration::from_millis(rng.below(300) as u64));
    }
    finish(up);
    finish(joined);
    let (recs, remote_recs) = (hub.records(), read_records(&RunDir::new(remote.path()).metrics()));
    let restarts =
        |rs: &[Record], supervisor: &str| rs.iter().filter(|r| r.is(supervisor, "restart")).count();
    assert!(landed * 5 >= kills * 4, "only {landed} of {kills} kills landed");
    assert_eq!(
        restarts(&recs, "up") + restarts(&remote_recs, "join"),
        landed,
        "every kill shows as a restart"
    );
    assert_iterations_continuous(&recs, iterations);
    // Every batch used hashes to what its actor recorded after writing it: the learner's host's
    // actors in the run's records, the joined host's in that host's own complete copy.
    let local = recs.iter().filter(|r| !r.process.contains('/'));
    let sent = batches_written(local.chain(&remote_recs));
    let used_keys = assert_used_batches_intact(&recs, &sent);
    let (used, used_remote) = (used_keys.len(), used_keys.iter().filter(|k| k.0 >= Some(2)).count());
    let its = learner_iterations(&recs);
    let stall = longest_gap(&recs);
    let last = its.last().unwrap();
    let (rejected, discarded) = (last.u64("rejected").unwrap(), last.u64("discarded").unwrap());
    let success = final_success(&recs);
    eprintln!(
        "bridged, {landed} kills ({bridge_kills} of the joined host's bridge) over {iterations} iterations: {} \
         batches written, {used} used ({used_remote} from the joined host; each matching its actor's checksum), \
         {rejected} rejected, {discarded} discarded as stale, {} never taken; longest gap between iterations \
         {stall:.2} s; final success {success:.3}",
        sent.len(),
        sent.len() as i64 - used as i64 - discarded as i64
    );
    assert_eq!(rejected, 0, "an actor's own batch was refused");
    assert!(stall < 10.0, "the learner stalled for {stall:.2} s");
    hub.assert_no_leftovers();
    remote.assert_no_leftovers();
    (landed, success)
}

#[test]
fn actors_and_the_bridge_killed_at_random_across_two_hosts_lose_no_batch() {
    let (landed, success) = bridged_run_with_kills("q", 100, 6);
    assert!(landed >= 5 && success > 0.0);
}

/// The bridged soak: 100 kills over ~2000 iterations, against the same bridged run undisturbed.
/// On demand: `cargo test --release -p arcrl-tests --test bridge soak -- --ignored --nocapture`.
#[test]
#[ignore = "about 25 minutes; run on demand"]
fn soak_a_hundred_kills_across_two_hosts_lose_no_batch_and_do_not_stall_the_learner() {
    let (landed, disturbed) = bridged_run_with_kills("sk", 2000, 100);
    let (_, calm) = bridged_run_with_kills("sc", 2000, 0);
    eprintln!("bridged soak: final success {calm:.3} undisturbed, {disturbed:.3} with {landed} kills");
    assert!(landed >= 80);
    assert!(disturbed >= calm - 0.15, "success {disturbed:.2} with kills vs {calm:.2} without");
}
