//! One seed, one result (`pipeline.deterministic`): two multi-process runs of one config give the
//! same records and the same φ, whatever the timing. The second run of each pair shares the cores
//! with busy threads of this test, so its processes are scheduled differently.

use arcrl_shared::metrics::Record;
use arcrl_tests::TestRun;
use serde_json::{Map, Value};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Settings every run of this file adds: the deterministic mode and what it needs.
const DETERMINISTIC: [&str; 3] =
    ["pipeline.deterministic=true", "pipeline.max_policy_lag=0", "pipeline.batches_per_version=1"];

/// Fields that measure time (or depend on it), left out of the comparison.
fn is_timing(key: &str) -> bool {
    key.ends_with("_s")
        || key.ends_with("_ms")
        || key.ends_with("per_sec")
        || ["time", "served", "refused", "pid"].contains(&key)
}

/// The records two runs must agree on: the learner's iterations, the server's refits and the
/// actors' batches, each without its timing fields, in a fixed order.
fn comparable(recs: &[Record]) -> Comparable {
    let mut out: Vec<_> = recs
        .iter()
        .filter(|r| {
            (r.process == "learner" && r.kind == "iteration")
                || (r.process == "repserver" && r.kind == "refit")
                || (r.process.starts_with("actor-") && r.kind == "batch")
        })
        .map(|r| {
            let fields = r.fields.iter().filter(|(k, _)| !is_timing(k)).map(|(k, v)| (k.clone(), v.clone()));
            (r.process.clone(), r.kind.clone(), r.step, fields.collect())
        })
        .collect();
    out.sort_by(|a, b| (&a.0, &a.1, a.2).cmp(&(&b.0, &b.1, b.2)));
    out
}

/// The records [`comparable`] keeps: (process, kind, step, fields).
type Comparable = Vec<(String, String, u64, Map<String, Value>)>;

/// Runs `preset` with `sets` twice (the second time beside two spinning threads) and asserts
/// that the records and the checkpoints `files` (relative to the run directory) are the same and
/// that at least `min_refits` refits happened; returns the records.
fn assert_repeatable(
    tag: &str,
    preset: &str,
    sets: &[&str],
    files: &[&str],
    min_refits: usize,
) -> Comparable {
    let sets: Vec<&str> = DETERMINISTIC.iter().copied().chain(sets.iter().copied()).collect();
    let first = TestRun::new(&format!("{tag}a"));
    first.up_to_end(preset, &sets, &["--actors", "2"]);
    let second = TestRun::new(&format!("{tag}b"));
    let stop = Arc::new(AtomicBool::new(false));
    let spinners: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    second.up_to_end(preset, &sets, &["--actors", "2"]);
    stop.store(true, Ordering::Relaxed);
    spinners.into_iter().for_each(|t| t.join().unwrap());

    let (a, b) = (comparable(&first.records()), comparable(&second.records()));
    assert!(a.iter().any(|r| r.1 == "iteration"), "{preset}: no iteration records");
    let refits = a.iter().filter(|r| r.1 == "refit").count();
    assert!(refits >= min_refits, "{preset}: {refits} refits, expected at least {min_refits}");
    assert_eq!(a.len(), b.len(), "{preset}: {} against {} records", a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x, y, "{preset}: the runs differ");
    }
    for f in files {
        let read = |run: &TestRun| std::fs::read(run.path().join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(read(&first) == read(&second), "{preset}: {f} differs between the runs");
    }
    a
}

#[test]
fn nav2d_wall_shaped_by_its_own_phi_repeats_record_by_record() {
    // Refits at versions 3, 6, 9 and the final one at 10; shaping from iteration 3 with the φ of
    // the last refit point, so the learner waits for the refits.
    let recs = assert_repeatable(
        "dn",
        "nav2d-wall-shaped",
        &[
            "iterations=10",
            "eval_every=5",
            "seed=5",
            "trajectories_per_iteration=40",
            "shaping.warmup_iterations=3",
            "repr.refit_every_versions=3",
            "repr.refit_max_steps=200",
            "repr.steps_per_refit=100",
        ],
        &["checkpoints/phi.safetensors", "repr/dataset.safetensors", "checkpoints/policy.safetensors"],
        4,
    );
    // Updates at versions 3–9 shape: with φ v1 (the refit at version 3), v2 from 6, v3 at 9.
    let shaped: Vec<u64> = recs
        .iter()
        .filter(|r| r.1 == "iteration")
        .filter_map(|r| r.3.get("shaping_phi_version").and_then(Value::as_u64))
        .collect();
    assert_eq!(shaped, [1, 1, 1, 2, 2, 2, 3], "φ versions the learner shaped with");
}

#[test]
fn the_car_repeats_record_by_record() {
    let _ = assert_repeatable(
        "dw",
        "wheeled",
        &["iterations=5", "eval_every=5", "eval_episodes=10", "seed=5", "trajectories_per_iteration=20"],
        &["checkpoints/policy.safetensors"],
        0,
    );
}

#[test]
fn the_ant_repeats_record_by_record() {
    let _ = assert_repeatable(
        "da",
        "ant",
        &[
            "iterations=3",
            "eval_every=3",
            "eval_episodes=4",
            "seed=5",
            // Batches long enough (over a second beside the busy threads) that an ordinary run
            // republishes its version while it waits, and differs.
            "trajectories_per_iteration=16",
        ],
        &["checkpoints/policy.safetensors"],
        0,
    );
}
