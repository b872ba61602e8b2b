//! Faults in real runs: processes killed with SIGKILL while `arcrl up` supervises them, a run
//! stopped and resumed, and the shared memory of a run readable by its user only.

use arcrl_shared::metrics::Record;
use arcrl_tests::{
    arcrl, assert_iterations_continuous, assert_used_batches_intact, batches_written, exists, final_success,
    finish, kill_test_settings, learner_iterations, longest_gap, rogue_rollouts, sigkill,
    wait_for_rejections, TestRun,
};
use std::os::unix::fs::PermissionsExt;
use std::time::{Duration, Instant};

const NAV: [&str; 6] = [
    "eval_every=10",
    "repr.enabled=false",
    // The faults the surviving actors make up for (the deterministic mode waits for the lost one).
    "pipeline.deterministic=false",
    "pipeline.max_policy_lag=0",
    "pipeline.batches_per_version=1",
    "seed=5",
];

#[test]
fn learner_killed_resumes_losing_at_most_one_iteration_and_a_stopped_run_resumes() {
    let run = TestRun::new("lk");
    let mut sets = NAV.to_vec();
    sets.push("iterations=40");
    let child = run.up("nav2d-wall", &sets, &[]);
    run.wait_for_iteration(12);

    // The run's shared memory and iceoryx2 files belong to its user alone.
    let live = run.leftover_files();
    assert!(live.iter().any(|p| p.starts_with("/dev/shm")), "no shared memory while running: {live:?}");
    for p in &live {
        let mode = std::fs::metadata(p).unwrap().permissions().mode();
        assert_eq!(mode & 0o077, 0, "{} has mode {:o}", p.display(), mode & 0o777);
    }

    // The dashboard attaches to the live run and hears every process's heartbeat.
    let frame = run.monitor_snapshot();
    assert!(frame.contains("LIVE"), "not live:\n{frame}");
    for p in ["actor-0", "actor-1", "learner"] {
        assert!(frame.lines().any(|l| l.contains(p) && l.contains("alive")), "{p} not alive:\n{frame}");
    }

    let pid = run.pid_of("learner").expect("learner spawn record");
    let logged_before = learner_iterations(&run.records()).len() as u64;
    assert!(sigkill(pid));
    finish(child);
    let recs = run.records();
    let resume: Vec<&Record> = recs.iter().filter(|r| r.kind == "resume").collect();
    assert_eq!(resume.len(), 1, "one resume");
    let from = resume[0].u64("version").unwrap();
    assert!(
        from >= logged_before,
        "resumed at {from}, but {logged_before} iterations were logged before the kill"
    );
    assert!(recs.iter().any(|r| r.kind == "restart" && r.str("name") == Some("learner")), "restart recorded");
    assert_iterations_continuous(&recs, 40);
    let last = learner_iterations(&recs)[39].f64("eval_success_rate").unwrap();
    let first = learner_iterations(&recs)[0].f64("success_rate").unwrap();
    assert!(last > first + 0.2, "learning went on across the kill: {first} → {last}");
    run.assert_no_leftovers();

    // A fresh run refuses a directory that already holds one.
    let out = arcrl().args(["up", "nav2d-wall", "--quiet", "--run-dir"]).arg(run.path()).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--resume"));

    // The finished run, resumed for 10 more iterations, continues its metrics without a gap.
    let out = arcrl()
        .args(["up", "--quiet", "--resume"])
        .arg(run.path())
        .args(["--set", "iterations=50"])
        .output()
        .unwrap();
    assert!(out.status.success(), "resume failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_iterations_continuous(&run.records(), 50);
    // Resuming a completed run without more iterations is refused, saying how to continue.
    let out = arcrl().args(["up", "--quiet", "--resume"]).arg(run.path()).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("iterations=<more>"), "{err}");
}

/// What [`kill_actors_at_random`] saw.
struct KillReport {
    kills: usize,
    calm: f64,
    disturbed: f64,
}

/// An undisturbed run, then the same run with `kills` SIGKILLs of random actors spread evenly over
/// its `iterations` (seeded schedule). Asserts that every kill shows as a restart, that iterations
/// are logged once each, that every batch used hashes to what its actor wrote in full, that the
/// learner never stalls for more than `max_stall` between two iterations, and that the final
/// success is within 0.15 of the undisturbed run's.
fn kill_actors_at_random(tag: &str, iterations: u64, kills: usize, max_stall: Duration) -> KillReport {
    let mut sets = kill_test_settings(iterations);
    sets.extend(["pipeline.actors=4", "pipeline.batches_per_version=2"].map(String::from));
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    let calm_run = TestRun::new(&format!("{tag}c"));
    calm_run.up_to_end("nav2d-wall", &sets, &[]);
    let calm = final_success(&calm_run.records());

    let run = TestRun::new(&format!("{tag}k"));
    let child = run.up("nav2d-wall", &sets, &["--verify-zero-copy"]);
    // Kill i lands at iteration (i + ½)·iterations/kills, on an actor and after a delay drawn
    // from a seeded generator.
    let mut rng = arcrl_shared::rng::Rng::new(2024);
    let mut landed = 0;
    for i in 0..kills {
        run.wait_for_iteration(((2 * i + 1) as u64 * iterations / (2 * kills as u64)).max(1) as usize);
        let victim = format!("actor-{}", rng.below(4));
        if run.pid_of(&victim).is_some_and(sigkill) {
            landed += 1;
        }
        std::thread::sleep(Duration::from_millis(rng.below(300) as u64));
    }
    finish(child);
    let recs = run.records();
    let restarts = recs.iter().filter(|r| r.kind == "restart" && r.str("name").unwrap().starts_with("actor"));
    assert!(landed * 5 >= kills * 4, "only {landed} of {kills} kills landed");
    assert_eq!(restarts.count(), landed, "every kill shows as a restart in the metrics");
    assert_iterations_continuous(&recs, iterations);
    let sent = batches_written(&recs);
    let used = assert_used_batches_intact(&recs, &sent).len() as u64;
    let its = learner_iterations(&recs);
    let stall = longest_gap(&recs);
    let last = its.last().unwrap();
    let (rejected, discarded) = (last.u64("rejected").unwrap(), last.u64("discarded").unwrap());
    let disturbed = final_success(&recs);
    eprintln!(
        "{landed} actor kills over {iterations} iterations: {} batches written, {used} used (each \
         matching its actor's checksum), {rejected} rejected, {discarded} discarded as stale, {} never \
         taken (in flight at a kill or at the end); longest gap between iterations {stall:.2} s; \
         final success {calm:.3} undisturbed, {disturbed:.3} with kills",
        sent.len(),
        sent.len() as i64 - used as i64 - discarded as i64
    );
    assert_eq!(rejected, 0, "an actor's own batch was refused");
    assert!(stall < max_stall.as_secs_f64(), "the learner stalled for {stall:.2} s");
    // Undisturbed runs of these settings with seeds 11–14 gave 0.90, 0.88, 0.87, 0.81 at 100
    // iterations: a spread of about ±0.05, so a loss of more than 0.15 is not noise.
    assert!(disturbed >= calm - 0.15, "success {disturbed:.2} with kills vs {calm:.2} without");
    run.assert_no_leftovers();
    KillReport { kills: landed, calm, disturbed }
}

#[test]
fn actors_killed_at_random_are_restarted_and_training_goes_on() {
    let r = kill_actors_at_random("a", 100, 5, Duration::from_secs(10));
    assert!(r.kills >= 4 && r.disturbed > 0.0 && r.calm > 0.0);
}

/// The soak: 100 actor kills over a run of about 10 minutes on 2 cores (and as long again for the
/// undisturbed run). On demand: `cargo test --release -p arcrl-tests --test faults soak -- --ignored --nocapture`.
#[test]
#[ignore = "20 minutes; run on demand"]
fn soak_a_hundred_actor_kills_lose_no_batch_and_do_not_stall_the_learner() {
    let r = kill_actors_at_random("s", 2000, 100, Duration::from_secs(10));
    assert!(r.kills >= 80);
}

#[test]
fn representation_server_killed_consumers_keep_phi_and_take_the_next_version() {
    let run = TestRun::new("rk");
    let sets = [
        "iterations=80",
        "eval_every=0",
        "seed=2",
        "shaping.warmup_iterations=5",
        // Shaping goes on with the last φ while the server is down (the deterministic mode would
        // wait for the refit of its version instead).
        "pipeline.deterministic=false",
        "repr.refit_min_new_trajectories=200",
        "repr.steps_per_refit=100",
        "repr.refit_share=1", // refits whenever due, not at the preset's rationed pace
    ];
    let child = run.up("nav2d-wall-shaped", &sets, &[]);
    let shaped = |recs: &[Record]| -> Vec<(u64, Option<u64>)> {
        learner_iterations(recs).iter().map(|r| (r.step, r.u64("shaping_phi_version"))).collect()
    };
    let deadline = Instant::now() + Duration::from_secs(300);
    let killed_at = loop {
        let recs = run.records();
        if let Some(&(it, Some(v))) = shaped(&recs).last() {
            if v >= 1 {
                assert!(sigkill(run.pid_of("repserver").unwrap()));
                break (it, v);
            }
        }
        assert!(Instant::now() < deadline, "no shaped iteration");
        std::thread::sleep(Duration::from_millis(20));
    };
    finish(child);
    let recs = run.records();
    assert!(
        recs.iter().any(|r| r.kind == "restart" && r.str("name") == Some("repserver")),
        "restart recorded"
    );
    let after: Vec<(u64, Option<u64>)> =
        shaped(&recs).into_iter().filter(|(it, _)| *it > killed_at.0).collect();
    assert!(!after.is_empty());
    assert!(
        after.iter().all(|(_, v)| v.is_some_and(|v| v >= killed_at.1)),
        "the learner kept shaping with the last φ: {after:?}"
    );
    let newest = after.iter().filter_map(|(_, v)| *v).max().unwrap();
    assert!(newest > killed_at.1, "no φ after v{} reached the learner: {after:?}", killed_at.1);
    run.assert_no_leftovers();
}

#[test]
fn processes_of_a_killed_supervisor_stop_instead_of_lingering() {
    let run = TestRun::new("uk");
    let mut sets = NAV.to_vec();
    sets.push("iterations=100000");
    let mut child = run.up("nav2d-wall", &sets, &[]);
    run.wait_for_iteration(3);
    let pids: Vec<i32> = ["learner", "actor-0", "actor-1"].iter().map(|n| run.pid_of(n).unwrap()).collect();
    child.kill().unwrap(); // SIGKILL: `arcrl up` gets no chance to stop anything
    child.wait().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while pids.iter().any(|&p| exists(p)) {
        assert!(Instant::now() < deadline, "processes of the killed supervisor still run");
        std::thread::sleep(Duration::from_millis(50));
    }
    // `arcrl up` did not live to remove its node-counter segment; nothing else is left.
    for f in run.leftover_files() {
        assert!(f.to_string_lossy().ends_with("global_mgmt"), "left behind: {}", f.display());
        let _ = std::fs::remove_file(f);
    }
}

#[test]
fn ctrl_c_stops_the_run_saying_where_and_how_to_resume() {
    let run = TestRun::new("ci");
    let mut sets = NAV.to_vec();
    sets.push("iterations=100000");
    let mut child = run.up("nav2d-wall", &sets, &[]);
    run.wait_for_iteration(3);
    // SAFETY: SIGINT (what Ctrl-C sends) to the `arcrl up` child this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    let done = learner_iterations(&run.records()).len();
    assert_eq!(status.code(), Some(130), "{err}");
    let expected = format!(
        "arcrl up: interrupted after iteration {done} of 100000; continue with `arcrl up --resume {}`",
        run.path().display()
    );
    assert!(err.contains(&expected) && !err.contains("Error:"), "expected `{expected}` in:\n{err}");
    run.assert_no_leftovers();
}

#[test]
fn a_rogue_publishers_malformed_rollouts_are_each_rejected_and_counted_and_the_run_learns_on() {
    use arcrl_shared::ipc::{Limits, Transport};
    let run = TestRun::new("rogue");
    let mut sets = NAV.to_vec();
    sets.push("iterations=40");
    let child = run.up("nav2d-wall", &sets, &[]);
    run.wait_for_iteration(2);

    // A process of the run's prefix that is not one of its actors, on the run's rollout service.
    let cfg = arcrl_shared::config::load("nav2d-wall", &[]).unwrap();
    let spec = arcrl_shared::env::make_env(&cfg.env, &cfg.env_config).unwrap().spec().clone();
    let t = Transport::new(&run.prefix, "rogue", Limits { actors: cfg.pipeline.actors }).unwrap();
    let publisher = t.rollout_publisher(1 << 16).unwrap();
    let ready = t.notifier("arcrl/rollouts/ready").unwrap();
    let rogues = rogue_rollouts(&spec, cfg.envs_per_actor());
    // One at a time: the rollout buffer holds 4 batches, and what waits longer than the
    // back-pressure timeout while the learner updates is dropped by the transport, not refused.
    for (i, rogue) in rogues.iter().enumerate() {
        let sample = publisher.loan_slice_uninit(rogue.payload.len()).unwrap();
        let mut sample = sample.write_from_slice(&rogue.payload);
        *sample.user_header_mut() = rogue.header;
        sample.send().unwrap();
        ready.notify().unwrap();
        wait_for_rejections(&run, i + 1);
    }
    let tried = rogues.len();
    drop((publisher, ready, t)); // the rogue leaves before the run ends and cleans up
    finish(child);

    let recs = run.records();
    let reasons: Vec<&str> =
        recs.iter().filter(|r| r.is("learner", "rejected")).filter_map(|r| r.str("reason")).collect();
    for (reason, rogue) in reasons.iter().zip(&rogues) {
        assert!(reason.contains(rogue.refusal), "expected a refusal for `{}`, got `{reason}`", rogue.refusal);
    }
    assert_eq!(reasons.len(), tried, "{reasons:#?}");
    let its = learner_iterations(&recs);
    assert_eq!(its.last().unwrap().u64("rejected"), Some(tried as u64));
    assert_iterations_continuous(&recs, 40);
    let last = its[39].f64("eval_success_rate").unwrap();
    let first = its[0].f64("success_rate").unwrap();
    eprintln!(
        "rogue publisher: {tried} messages tried, {} rejected, success {first:.2} → {last:.2}",
        reasons.len()
    );
    assert!(last > first + 0.2, "learning went on: {first} → {last}");
    run.assert_no_leftovers();
}

#[test]
fn a_checkpoint_the_disk_refuses_stops_the_run_saying_how_to_resume_and_it_resumes() {
    let run = TestRun::new("full");
    let mut sets = NAV.to_vec();
    sets.push("iterations=100000");
    let mut child = run.up("nav2d-wall", &sets, &[]);
    run.wait_for_iteration(3);
    // The disk fills up: the learner's next checkpoint goes through a temporary file that is
    // /dev/full (every write fails with ENOSPC). Root ignores file modes, so a read-only
    // directory cannot stand in. symlink() fails while a write is under way (the temporary file
    // exists); the next attempt lands between two writes.
    let tmp = run.path().join("checkpoints/learner.safetensors.tmp");
    let deadline = Instant::now() + Duration::from_secs(30);
    while std::os::unix::fs::symlink("/dev/full", &tmp).is_err() {
        assert!(Instant::now() < deadline, "could not place /dev/full at {}", tmp.display());
    }
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(!status.success(), "{err}");
    let done = learner_iterations(&run.records()).len() as u64;
    for want in [
        "the learner could not write its checkpoint",
        "learner.safetensors",
        "No space left on device",
        &format!("stopped after iteration {done}"),
        &format!("arcrl up --resume {}", run.path().display()),
    ] {
        assert!(err.contains(want), "expected `{want}` in:\n{err}");
    }
    let recs = run.records();
    assert!(recs.iter().any(|r| r.is("up", "cannot_checkpoint") && r.str("name") == Some("learner")));
    assert!(!recs.iter().any(|r| r.kind == "restart"), "restarted into the same failure");
    run.assert_no_leftovers();

    // Space is back: the run resumes from the checkpoint written before the failure, with no gap.
    std::fs::remove_file(&tmp).unwrap();
    let more = format!("iterations={}", done + 3);
    let out =
        arcrl().args(["up", "--quiet", "--resume"]).arg(run.path()).args(["--set", &more]).output().unwrap();
    assert!(out.status.success(), "resume failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_iterations_continuous(&run.records(), done + 3);
    eprintln!("full disk: stopped after iteration {done} without a restart; resumed to {}", done + 3);
}

#[test]
fn a_stalled_run_stops_saying_who_waits_on_what_and_it_resumes() {
    let run = TestRun::new("stall");
    let mut sets = NAV.to_vec();
    sets.extend(["iterations=100000", "pipeline.actors=1", "pipeline.stall_timeout_s=20"]);
    let mut child = run.up("nav2d-wall", &sets, &[]);
    run.wait_for_iteration(3);
    // A frozen actor: alive to the supervisor, but no batch ever comes.
    let actor = run.pid_of("actor-0").expect("actor spawn record");
    // SAFETY: SIGSTOP to an actor of the run this test started.
    assert_eq!(unsafe { libc::kill(actor, libc::SIGSTOP) }, 0);
    let deadline = Instant::now() + Duration::from_secs(120);
    let (mut dashboard_said, mut frame) = (false, String::new());
    while matches!(child.try_wait(), Ok(None)) {
        assert!(Instant::now() < deadline, "the stalled run did not stop");
        // While it waits, the dashboard says on what.
        frame = run.monitor_snapshot();
        dashboard_said |= frame.contains("waits for batches");
        std::thread::sleep(Duration::from_millis(500));
    }
    assert!(dashboard_said, "arcrl monitor never showed the learner's wait:\n{frame}");
    let status = child.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(!status.success(), "a stalled run must fail: {err}");
    assert!(err.contains("no iteration completed for"), "{err}");
    assert!(err.contains("learner waits for batches of policy version"), "{err}");
    assert!(err.contains(&format!("arcrl up --resume {}", run.path().display())), "{err}");
    run.assert_no_leftovers();
    // Its checkpoints are intact: it resumes and finishes.
    let done = learner_iterations(&run.records()).len() as u64;
    let out = arcrl()
        .args(["up", "--quiet", "--resume"])
        .arg(run.path())
        .args(["--set", &format!("iterations={}", done + 3)])
        .output()
        .unwrap();
    assert!(out.status.success(), "resume failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_iterations_continuous(&run.records(), done + 3);
}
