//! Hierarchical control through real processes: a high-level policy commands the shipped
//! nav2d-rooms GCP on the room-sequence task, with latent goals (ψ) and with cluster goals (a
//! categorical policy), and the settings a hierarchical run refuses.

use arcrl_shared::env::commanded::{CommanderSpec, Scheme, COMMANDER_JSON};
use arcrl_tests::{finish, learner_iterations, TestRun};
use std::path::PathBuf;

fn shipped_source() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained/nav2d-rooms").display().to_string()
}

/// A small run: 10 iterations of 50 episodes of 10 meta-steps, one actor.
const SMALL: &[&str] = &[
    "iterations=10",
    "trajectories_per_iteration=50",
    "eval_every=10",
    "eval_episodes=30",
    "pipeline.actors=1",
    "seed=4",
];

fn commander(run: &TestRun) -> CommanderSpec {
    let text = std::fs::read_to_string(run.dir.commander().join(COMMANDER_JSON)).expect("the commander");
    serde_json::from_str(&text).unwrap()
}

#[test]
fn a_latent_high_level_learns_to_visit_rooms_through_the_frozen_gcp() {
    let run = TestRun::new("hrl-latent");
    let sets: Vec<&str> = SMALL.iter().copied().chain(["hrl.scheme=\"latent\""]).collect();
    let err = finish(run.up("hrl-nav2d-rooms", &sets, &["--phi-from", &shipped_source()]));
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.iter().map(|r| r.step).collect::<Vec<_>>(), (0..=10).collect::<Vec<_>>(), "{err}");
    // Rooms entered per evaluation episode (10 meta-steps): the fresh high level (σ = 1 around
    // z ≈ 0, evaluated at its mean) enters almost none; this run measured 0.17 → 8.53 with the
    // default principal box.
    let (start, end) = (its[0].f64("eval_return_mean").unwrap(), its[10].f64("eval_return_mean").unwrap());
    eprintln!("latent high level: {start:.2} → {end:.2} rooms per evaluation episode");
    assert!(end >= 1.2 && end > start + 1.0, "checkpoints per episode {start} → {end}");
    // The shipped ψ decodes the shipped φ: the source's states come back within a few centimetres.
    let said = err.lines().find(|l| l.contains("reconstructs the source's")).expect(&err);
    let recon: f64 = said.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(recon < 0.05, "{said}");
    let c = commander(&run);
    assert_eq!((c.scheme, c.meta_step, c.low.len()), (Scheme::Latent, 50, 2));
    assert!(run.dir.commander().join("psi.safetensors").exists());
    let cfg = arcrl_shared::config::load(&run.dir.config().display().to_string(), &[]).unwrap();
    assert!(!cfg.repr.enabled, "nothing to serve: the commander holds the frozen maps");
    run.assert_no_leftovers();
}

#[test]
fn a_categorical_high_level_picks_clusters_and_learns() {
    let run = TestRun::new("hrl-cluster");
    let sets: Vec<&str> = SMALL.iter().copied().chain(["hrl.scheme=\"cluster\"", "hrl.clusters=4"]).collect();
    let err = finish(run.up("hrl-nav2d-rooms", &sets, &["--phi-from", &shipped_source()]));
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.len(), 11, "{err}");
    let c = commander(&run);
    assert_eq!((c.scheme, c.clusters.len(), c.high.as_slice()), (Scheme::Cluster, 4, [3.0].as_slice()));
    // Every cluster of the 4096 source states has members; their goals are 2-D states.
    assert!(c.clusters.iter().all(|m| !m.is_empty() && m.len() % 2 == 0));
    assert_eq!(c.clusters.iter().map(|m| m.len() / 2).sum::<usize>(), 4096);
    // The categorical's entropy starts at ln 4 and falls as the policy learns which rooms pay.
    let h0 = its[1].f64("entropy").unwrap();
    assert!((h0 - 4f64.ln()).abs() < 0.05, "entropy after the first step {h0}");
    let (start, end) = (its[0].f64("eval_return_mean").unwrap(), its[10].f64("eval_return_mean").unwrap());
    assert!(end > start, "checkpoints per episode {start} → {end}");
    run.assert_no_leftovers();
}

#[test]
fn hierarchical_settings_that_cannot_work_are_refused_naming_the_key() {
    let refused = |tag: &str, sets: &[&str], source: &str| {
        let run = TestRun::new(tag);
        let out = run.up_command("hrl-nav2d-rooms", sets, &["--phi-from", source]).output().unwrap();
        assert!(!out.status.success(), "accepted {sets:?}");
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let src = shipped_source();
    let e = refused("k", &["hrl.scheme=\"cluster\"", "hrl.clusters=5000"], &src);
    assert!(e.contains("`hrl.clusters`") && e.contains("4096"), "{e}");
    let e = refused("k0", &["hrl.clusters=0"], &src);
    assert!(e.contains("`hrl.clusters`"), "{e}");
    let e = refused("m", &["hrl.meta_step=30"], &src);
    assert!(e.contains("`hrl.meta_step`"), "{e}");
    let e = refused("t", &["env_config.task=\"reach-avoid\""], &src);
    assert!(e.contains("reach-avoid"), "{e}");
    let e = refused("i", &["downstream.init_policy=true"], &src);
    assert!(e.contains("`downstream.init_policy`"), "{e}");
    // A source of another environment (the car's 6-D state).
    let wheeled = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained/wheeled");
    let e = refused("w", &[], &wheeled.display().to_string());
    assert!(e.contains("state 6"), "{e}");
}

#[test]
fn a_tiny_hierarchical_grid_runs_reports_every_scheme_and_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("grid.toml");
    let grid = format!(
        r#"name = "tiny-hrl"
preset = "hrl-nav2d-rooms"
seeds = [1]
metric = "eval_return_mean"
set = ["iterations=2", "trajectories_per_iteration=10", "eval_every=1", "eval_episodes=10", "pipeline.actors=1", {src:?}]

[[methods]]
name = "arc-cluster"
set = ["hrl.scheme=\"cluster\""]
sweep = {{ key = "hrl.clusters", values = [2, 3] }}

[[methods]]
name = "state-space"
set = ["hrl.scheme=\"state\""]

[[methods]]
name = "flat"
set = ["hrl.scheme=\"flat\""]
"#,
        src = format!("downstream.phi_from={:?}", shipped_source())
    );
    std::fs::write(&file, grid).unwrap();
    let out = tmp.path().join("out");
    let run =
        arcrl_tests::arcrl().args(["experiment", "run", "--out"]).arg(&out).arg(&file).output().unwrap();
    let say = |o: &std::process::Output| {
        format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
    };
    assert!(run.status.success(), "{}", say(&run));
    let rep = arcrl_tests::arcrl().args(["experiment", "report"]).arg(&out).output().unwrap();
    assert!(rep.status.success(), "{}", say(&rep));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report/report.json")).unwrap()).unwrap();
    let methods = json["methods"].as_array().unwrap();
    let names: Vec<&str> = methods.iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["arc-cluster", "state-space", "flat"]);
    assert!(methods.iter().all(|m| m["status"] == "ok"), "{methods:?}");
    // A commanded run renders its GCP's path, the commanded goals and the checkpoints.
    let render = arcrl_tests::arcrl()
        .args(["render", "--episodes", "2"])
        .arg(out.join("arc-cluster-clusters3-s1"))
        .output()
        .unwrap();
    assert!(render.status.success(), "{}", say(&render));
    assert!(String::from_utf8_lossy(&render.stdout).contains("checkpoint"), "{}", say(&render));
    assert!(out.join("arc-cluster-clusters3-s1/plots/render.png").exists());
}
