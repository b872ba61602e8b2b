//! Option-critic (PPOC) as a run of `arcrl up` (`ppoc.enabled`) on the hierarchical waypoints
//! task: iterations logged as learner iterations with the evaluator's fields and the timings (what
//! the experiment report reads), no checkpoint to resume, and the settings it refuses.

use arcrl_tests::{arcrl, learner_iterations, TestRun};

/// The option-critic method of `deploy/experiments/hrl-nav2d-wall.toml`, shrunk to seconds.
const TINY: &[&str] = &[
    "hrl.scheme=\"flat\"",
    "ppoc.enabled=true",
    "iterations=3",
    "eval_every=2",
    "eval_episodes=3",
    "trajectories_per_iteration=4",
    "env_config.horizon=40",
    "ppoc.epochs=2",
    "ppoc.minibatches=4",
];

#[test]
fn a_ppoc_run_logs_evaluated_iterations_with_their_cost_and_cannot_be_resumed() {
    let run = TestRun::new("ppoc");
    let out = run.up_to_end("hrl-nav2d-wall", TINY, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("option-critic (PPOC, 4 options) on nav2d-wall for 3 iterations"), "{err}");
    let recs = run.records();
    let its = learner_iterations(&recs);
    assert_eq!(its.iter().map(|r| r.step).collect::<Vec<_>>(), [0, 1, 2, 3]);
    // Evaluated at 0, every 2 and at the last; the task has no goal: checkpoints reached only.
    let evaluated: Vec<u64> =
        its.iter().filter(|r| r.f64("eval_return_mean").is_some()).map(|r| r.step).collect();
    assert_eq!(evaluated, [0, 2, 3]);
    assert!(its.iter().all(|r| r.f64("eval_success_rate").is_none()));
    for r in &its[1..] {
        for field in ["rollout_ms", "update_ms", "return_mean", "value_loss", "option_switches", "beta_mean"]
        {
            assert!(r.f64(field).is_some_and(f64::is_finite), "{field} in {r:?}");
        }
    }
    // 4 episodes of 40 steps an iteration; 2 epochs × 4 minibatches of Adam steps.
    assert_eq!(its[3].u64("env_steps"), Some(3 * 4 * 40));
    assert_eq!(its[3].u64("adam_steps"), Some(8));
    assert_eq!(its[3].str("algorithm"), Some("ppoc"));
    // No checkpoint: --resume is refused, naming why.
    let resumed = arcrl().args(["up", "--resume"]).arg(run.path()).output().unwrap();
    let said = String::from_utf8_lossy(&resumed.stderr);
    assert!(!resumed.status.success() && said.contains("option-critic run"), "{said}");
    run.assert_no_leftovers();
}

#[test]
fn ppoc_is_refused_beside_a_hierarchy_a_server_or_another_method_naming_the_key() {
    for (preset, extra, key) in [
        ("hrl-nav2d-wall", vec!["hrl.scheme=\"latent\""], "hrl.scheme = \"flat\""),
        // The GCP preset, flat by default, with its representation server.
        ("nav2d-wall", vec![], "repr.enabled = false"),
        ("hrl-nav2d-wall", vec!["hrl.scheme=\"flat\"", "vime.enabled=true"], "`vime.enabled`"),
        ("hrl-nav2d-wall", vec!["hrl.scheme=\"flat\"", "ppoc.options=0"], "`ppoc.options`"),
        ("hrl-nav2d-wall", vec!["hrl.scheme=\"flat\"", "ppoc.clip=1.5"], "`ppoc.clip`"),
    ] {
        let mut cmd = arcrl();
        cmd.args(["up", preset, "--quiet", "--set", "ppoc.enabled=true"]);
        for s in &extra {
            cmd.args(["--set", s]);
        }
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(key), "{preset} {extra:?}: {err}");
    }
}
