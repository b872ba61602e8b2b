//! Model-based MPC as a run of `arcrl up` (`mpc.enabled`): its model fitted on a shipped
//! source's dataset, its rounds logged as learner iterations with the evaluator's fields (what the
//! experiment report reads), and the settings it refuses.

use arcrl_tests::{arcrl, learner_iterations, TestRun};
use std::path::PathBuf;

fn source(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained").join(name).display().to_string()
}

/// The MPC method of `deploy/experiments/features-wheeled.toml`, shrunk to seconds.
fn tiny() -> Vec<String> {
    [
        "mpc.enabled=true",
        "repr.enabled=false",
        "policy_input=\"state\"",
        "iterations=2",
        "eval_every=1",
        "eval_episodes=2",
        "mpc.candidates=64",
        "mpc.horizon=3",
        "mpc.epochs=1",
        "mpc.random_episodes=1",
        "mpc.episodes_per_round=1",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("downstream.phi_from=\"{}\"", source("wheeled-hrl"))])
    .collect()
}

#[test]
fn an_mpc_run_fits_on_the_source_dataset_and_logs_rounds_as_evaluated_iterations() {
    let run = TestRun::new("mpc");
    let sets = tiny();
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    let out = run.up_to_end("features-wheeled", &sets, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("on 50000 transitions of the source's dataset"), "{err}");
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1, 2]);
    for r in &its {
        for field in ["eval_success_rate", "eval_clean_success_rate", "eval_return_mean", "model_mse"] {
            assert!(r.f64(field).is_some_and(f64::is_finite), "{field} in {r:?}");
        }
    }
    // 1 random episode of 100 steps, then 1 MPC episode a round: the real steps it took.
    assert_eq!(its[2].u64("env_steps"), Some(300));
    assert_eq!(its[2].u64("transitions"), Some(50_000 + 300));
    // No checkpoint: --resume is refused, naming why.
    let resumed = arcrl().args(["up", "--resume"]).arg(run.path()).output().unwrap();
    let said = String::from_utf8_lossy(&resumed.stderr);
    assert!(!resumed.status.success() && said.contains("model-based MPC"), "{said}");
    run.assert_no_leftovers();
}

#[test]
fn mpc_is_refused_where_its_planner_has_no_reward_or_a_server_would_run() {
    for (preset, extra, key) in [
        ("nav2d-wall", "mpc.enabled=true", "reach-avoid"),
        ("features-wheeled", "mpc.horizon=0", "`mpc.horizon`"),
    ] {
        let out = arcrl().args(["up", preset, "--quiet", "--set", extra]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(key), "{preset} {extra}: {err}");
    }
    let out = arcrl()
        .args([
            "up",
            "features-wheeled",
            "--quiet",
            "--set",
            "mpc.enabled=true",
            "--set",
            "policy_input=\"state\"",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("repr.enabled = false"), "{err}");
}
