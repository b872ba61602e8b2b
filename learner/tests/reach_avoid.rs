//! Reach-while-avoid learns from the raw state in one process (the baseline every φ is compared
//! with), with a fixed seed and a CI-sized budget.

use arcrl_learner::trainer::Trainer;
use arcrl_shared::config;

#[test]
fn the_car_learns_reach_while_avoid_from_the_raw_state() {
    let overrides: Vec<String> = [
        "policy_input=\"state\"",
        "downstream.phi_from=\"\"",
        "repr.enabled=false",
        "iterations=40",
        "trajectories_per_iteration=50",
        "eval_every=0",
        "seed=1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let cfg = config::load("features-wheeled", &overrides).unwrap();
    let mut trainer = Trainer::new(cfg).unwrap();
    let before = trainer.evaluate().unwrap();
    for _ in 0..40 {
        trainer.iterate().unwrap();
    }
    let after = trainer.evaluate().unwrap();
    eprintln!(
        "reach-avoid (car, raw state): return {:.0} → {:.0}, distance {:.2} → {:.2} m",
        before.return_mean,
        after.return_mean,
        before.final_distance.unwrap(),
        after.final_distance.unwrap()
    );
    // The fresh policy stays near the start (2.5 m from the goal); the trained one ends near it.
    assert!(before.final_distance.unwrap() > 2.0, "{before:?}");
    assert!(after.return_mean > before.return_mean + 100.0, "return {before:?} → {after:?}");
    assert!(after.final_distance.unwrap() < 1.2, "{after:?}");
    assert!(after.clean_success_rate.is_some(), "reach-while-avoid reports success outside the disc");
}
