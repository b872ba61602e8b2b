//! Downstream runs through real processes: a reward-shaping run on the 8 m nav2d-wall task fed by
//! the shipped pretrained source, a reach-while-avoid run whose policy sees only the served φ(s),
//! and the sources they refuse.

use arcrl_shared::phi::load_phi;
use arcrl_shared::run_dir::RunDir;
use arcrl_tests::{finish, finish_within, learner_iterations, TestRun};
use std::path::PathBuf;

/// The pretrained nav2d-wall source shipped in the repository.
fn shipped_source() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained/nav2d-wall")
}

/// A small shaping run's settings (the task itself is the preset's).
const SMALL: &[&str] = &[
    "iterations=3",
    "trajectories_per_iteration=20",
    "eval_every=3",
    "eval_episodes=40",
    "eval_blocked_episodes=10",
    "pipeline.actors=1",
];

#[test]
fn a_shaping_run_serves_the_sources_phi_frozen_and_starts_from_its_gcp() {
    let source = shipped_source();
    let (_, _, source_phi_version) = load_phi(&RunDir::new(&source).phi()).expect("the shipped φ");
    let run = TestRun::new("shape");
    let src = source.display().to_string();
    let err = finish(run.up("shaping-nav2d-wall", SMALL, &["--phi-from", &src]));
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1, 2, 3], "{err}");

    // Iteration 0 evaluates the source's GCP on the 8 m task before any update: a fresh policy
    // reaches almost no goal there, the small-region GCP about half (0.55 measured with 100 episodes).
    let start = its[0].f64("eval_success_rate").expect("an evaluation of the starting policy");
    assert!(start > 0.25, "the starting policy is the source's GCP: success {start}");
    assert!(its[0].f64("eval_final_distance").is_some());

    // Every update is shaped with the source's φ, which the serve-only server never refits.
    for r in &its[1..] {
        assert_eq!(r.u64("shaping_phi_version"), Some(source_phi_version), "{r:?}");
    }
    assert!(!recs.iter().any(|r| r.is("repserver", "refit")), "a serve-only server does not refit");
    let cfg = arcrl_shared::config::load(&run.dir.config().display().to_string(), &[]).unwrap();
    assert!(cfg.repr.serve_only && cfg.repr.enabled);
    assert!(PathBuf::from(&cfg.downstream.phi_from).is_absolute());
    assert!(run.dir.initial_policy().exists() && run.dir.phi().exists());
    run.assert_no_leftovers();
}

#[test]
fn a_features_run_acts_and_learns_through_the_served_phi_alone() {
    let source = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained/wheeled");
    let (_, _, phi_version) = load_phi(&RunDir::new(&source).phi()).expect("the shipped φ");
    let run = TestRun::new("feat");
    let src = source.display().to_string();
    let sets = [
        "iterations=3",
        "trajectories_per_iteration=10",
        "eval_every=3",
        "eval_episodes=4",
        "pipeline.actors=1",
    ];
    let err = finish(run.up("features-wheeled", &sets, &["--phi-from", &src]));
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1, 2, 3], "{err}");
    // Reach-while-avoid's two success rates, for the fresh policy and after training.
    for r in [its[0], its[3]] {
        assert!(r.f64("eval_success_rate").is_some() && r.f64("eval_clean_success_rate").is_some(), "{r:?}");
    }
    // Both the actor and the learner mapped states with the one φ the server serves.
    let said = format!("the policy sees φ(s) of φ version {phi_version}");
    for log in ["learner.log", "actor-0.log"] {
        let text = std::fs::read_to_string(run.dir.logs().join(log)).unwrap_or_default();
        assert!(text.contains(&said), "{log}: {text}");
    }
    let cfg = arcrl_shared::config::load(&run.dir.config().display().to_string(), &[]).unwrap();
    assert_eq!(cfg.policy_input, arcrl_shared::config::PolicyInput::Phi);
    assert!(cfg.repr.serve_only && !run.dir.initial_policy().exists());
    // The policy snapshot takes φ's 2 outputs, not the car's 6 + 6 state and goal.
    let (policy, _, _) = arcrl_shared::nn::checkpoint::load_policy(&run.dir.policy()).unwrap();
    assert_eq!(policy.input_dim(), cfg.repr.latent_dim);
    run.assert_no_leftovers();
}

#[test]
fn a_shaping_run_that_follows_a_live_gcp_run_shapes_with_its_newer_phi_versions() {
    use std::time::{Duration, Instant};
    // The live source: a nav2d-wall GCP run whose server refits φ every other iteration.
    let live = TestRun::new("live");
    let mut live_up = live.up(
        "nav2d-wall",
        &[
            "iterations=1000",
            "eval_every=0",
            "seed=1",
            "pipeline.actors=1",
            "pipeline.checkpoint_every=1",
            "repr.refit_every_versions=2", // a refit every other iteration (the preset: every 60th)
            "repr.steps_per_refit=100",
        ],
        &[],
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    while !(live.dir.phi().exists() && live.dir.policy().exists()) {
        assert!(Instant::now() < deadline, "the live run never wrote its φ and GCP");
        std::thread::sleep(Duration::from_millis(200));
    }
    let run = TestRun::new("follow");
    let src = live.path().display().to_string();
    let sets = [
        "iterations=30",
        "trajectories_per_iteration=50",
        "eval_every=0",
        "pipeline.actors=1",
        "downstream.follow=true",
    ];
    let err = finish(run.up("shaping-nav2d-wall", &sets, &["--phi-from", &src]));
    // SAFETY: SIGTERM to the `arcrl up` child this test started, which stops its run.
    unsafe { libc::kill(live_up.id() as i32, libc::SIGTERM) };
    live_up.wait().unwrap();

    let recs = run.records();
    let relays = recs.iter().filter(|r| r.is("repserver", "relay")).count();
    let versions: Vec<u64> =
        learner_iterations(&recs).iter().filter_map(|r| r.u64("shaping_phi_version")).collect();
    assert_eq!(versions.len(), 30, "every update is shaped: {err}");
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "versions only move forward: {versions:?}");
    assert!(relays >= 1 && versions.last() > versions.first(), "{relays} relays, versions {versions:?}");
    run.assert_no_leftovers();
}

#[test]
fn downstream_runs_refuse_sources_that_do_not_fit() {
    // A source without the baseline asked for: copy the shipped one without its VAE.
    let tmp = tempfile::tempdir().unwrap();
    let (from, to) = (RunDir::new(shipped_source()), RunDir::new(tmp.path()));
    std::fs::create_dir_all(to.checkpoints()).unwrap();
    for (a, b) in [(from.config(), to.config()), (from.policy(), to.policy()), (from.phi(), to.phi())] {
        std::fs::copy(a, b).unwrap();
    }
    let run = TestRun::new("novae");
    let out = run
        .up_command("shaping-nav2d-wall", &[SMALL, &["downstream.representation=\"vae\""]].concat(), &[])
        .args(["--phi-from", &tmp.path().display().to_string()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no φ for `vae`"), "{err}");

    // A source of another state space: the 2-D GCP cannot drive the 6-D car.
    let run = TestRun::new("wrongenv");
    let out = run
        .up_command(
            "wheeled",
            &["iterations=1", "shaping.alpha=1", "repr.enabled=true", "shaping.warmup_iterations=0"],
            &[],
        )
        .args(["--phi-from", &shipped_source().display().to_string()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("nav2d-wall (state 2"), "{err}");

    // A source of another environment with the same dimensions: the rooms' GCP for the wall task.
    let rooms = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained/nav2d-rooms");
    let run = TestRun::new("otherenv");
    let out = run
        .up_command("shaping-nav2d-wall", SMALL, &["--phi-from", &rooms.display().to_string()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("trained on nav2d-rooms") && err.contains("task nav2d-wall"),
        "{err}"
    );

    // Following a baseline that was fitted offline: it has no live versions.
    let run = TestRun::new("followvae");
    let sets = [SMALL, &["downstream.representation=\"vae\"", "downstream.follow=true"]].concat();
    let out = run
        .up_command("shaping-nav2d-wall", &sets, &["--phi-from", &shipped_source().display().to_string()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("downstream.follow") && err.contains("`vae`"), "{err}");

    // No source at all.
    let run = TestRun::new("nosrc");
    let out =
        run.up_command("shaping-nav2d-wall", SMALL, &["--phi-from", "/nonexistent/source"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("/nonexistent/source"), "{err}");
}

#[test]
fn a_tiny_shaping_grid_runs_through_real_processes_and_reports_both_methods() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("grid.toml");
    let mut set: Vec<String> = SMALL.iter().map(|s| format!("{s:?}")).collect();
    set[0] = "\"iterations=2\"".into();
    set.push(format!("{:?}", format!("downstream.phi_from={:?}", shipped_source().display().to_string())));
    let grid = format!(
        r#"name = "tiny-shaping"
preset = "shaping-nav2d-wall"
seeds = [1]
set = [{}]
extra_metrics = ["eval_final_distance"]

[[methods]]
name = "arc"
set = ["downstream.representation=\"arc\""]
sweep = {{ key = "shaping.alpha", values = [4] }}

[[methods]]
name = "com"
set = ["shaping.with=\"com\"", "shaping.alpha=4"]
"#,
        set.join(", ")
    );
    std::fs::write(&file, grid).unwrap();
    let out = tmp.path().join("out");
    let run =
        arcrl_tests::arcrl().args(["experiment", "run", "--out"]).arg(&out).arg(&file).output().unwrap();
    assert!(
        run.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let rep = arcrl_tests::arcrl().args(["experiment", "report"]).arg(&out).output().unwrap();
    assert!(rep.status.success(), "{}", String::from_utf8_lossy(&rep.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/report.json")).unwrap()).unwrap();
    let methods = json["methods"].as_array().unwrap();
    assert_eq!(methods.iter().map(|m| m["name"].as_str().unwrap()).collect::<Vec<_>>(), ["arc", "com"]);
    for m in methods {
        assert_eq!(m["status"], "ok", "{m}");
        assert!(m.to_string().contains("eval_final_distance"), "{m}");
    }
    // Each run is a downstream run: its iteration 0 evaluated the source's GCP.
    for name in ["arc-alpha4-s1", "com-s1"] {
        let recs = arcrl_shared::metrics::read_records(&RunDir::new(out.join(name)).metrics());
        let steps: Vec<u64> = learner_iterations(&recs).iter().map(|r| r.step).collect();
        assert_eq!(steps, [0, 1, 2], "{name}");
    }
}

#[test]
fn an_interleaved_shaping_preset_fed_a_source_shapes_from_its_first_iteration() {
    // `nav2d-wall-shaped` warms up on sparse rewards before it trusts its own interleaved φ; fed
    // a source's frozen φ it must shape at once (a warm-up that never ends would stall it).
    let source = shipped_source();
    let (_, _, source_phi_version) = load_phi(&RunDir::new(&source).phi()).expect("the shipped φ");
    let run = TestRun::new("shapedsrc");
    let src = source.display().to_string();
    let limit = std::time::Duration::from_secs(120);
    let err =
        finish_within(run.up("nav2d-wall-shaped", SMALL, &["--phi-from", &src]), limit, "nav2d-wall-shaped");
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1, 2, 3], "{err}");
    for r in &its[1..] {
        assert_eq!(r.u64("shaping_phi_version"), Some(source_phi_version), "{r:?}");
    }
    run.assert_no_leftovers();
}

#[test]
fn every_preset_against_every_shipped_source_is_accepted_or_refused_at_start_up() {
    // `arcrl up --check` runs every check a start makes, the source's files prepared in a
    // temporary directory; nothing is started.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut sources: Vec<Option<String>> = std::fs::read_dir(root.join("deploy/pretrained"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("config.toml").exists())
        .map(|p| Some(p.display().to_string()))
        .collect();
    sources.sort();
    sources.insert(0, None);
    let presets = arcrl_shared::config::preset_names();
    let cases: Vec<(&str, Option<String>)> =
        presets.iter().flat_map(|p| sources.iter().map(move |s| (*p, s.clone()))).collect();
    let outcomes = std::sync::Mutex::new(Vec::new());
    let next = std::sync::atomic::AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((preset, source)) = cases.get(i) else { break };
                let mut cmd = arcrl_tests::arcrl();
                cmd.args(["up", preset, "--check"]);
                if let Some(s) = source {
                    cmd.args(["--phi-from", s]);
                }
                let t = std::time::Instant::now();
                let out = cmd.env("RUST_BACKTRACE", "0").output().unwrap();
                let secs = t.elapsed().as_secs_f64();
                let err = String::from_utf8_lossy(&out.stderr).into_owned();
                let said = String::from_utf8_lossy(&out.stdout).into_owned();
                outcomes.lock().unwrap().push((i, out.status.success(), said, err, secs));
            });
        }
    });
    let mut outcomes = outcomes.into_inner().unwrap();
    outcomes.sort_by_key(|o| o.0);
    let name = |s: &Option<String>| {
        s.as_deref().map_or("(none)".to_string(), |p| p.rsplit('/').next().unwrap_or(p).to_string())
    };
    let mut accepted = 0;
    for (i, ok, said, err, secs) in &outcomes {
        let (preset, source) = &cases[*i];
        let line = if *ok {
            said.trim().to_string()
        } else {
            err.lines().rfind(|l| l.starts_with("Error:")).unwrap_or("").to_string()
        };
        eprintln!("{preset:<20} {:<14} {} {line}", name(source), if *ok { "ok     " } else { "refused" });
        assert!(*secs < 60.0, "{preset} with {}: the check took {secs:.0} s", name(source));
        assert!(!err.contains("panicked"), "{preset} with {}: {err}", name(source));
        if *ok {
            accepted += 1;
            assert!(said.contains("arcrl up --check: ok"), "{said}");
        } else {
            // One error line that names the source it refuses.
            let shown = source.as_deref().unwrap_or("deploy/pretrained");
            let src_named = source.as_deref().map(|s| name(&Some(s.to_string())));
            assert!(
                line.contains(shown)
                    || src_named.is_some_and(|n| line.contains(&n))
                    || line.contains("source"),
                "{preset} with {}: refused without naming the source: {err}",
                name(source)
            );
        }
    }
    // Every preset runs on its own (its shipped source, for a downstream preset).
    for p in &presets {
        assert!(
            outcomes.iter().any(|(i, ok, ..)| *ok && cases[*i].0 == *p && cases[*i].1.is_none()),
            "{p} alone"
        );
    }
    assert!(accepted > presets.len(), "only {accepted} combinations accepted");
}
