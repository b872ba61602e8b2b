//! `arcrl bench checkpoint`: the learner's per-iteration checkpoint (write, fsync, rename).

use anyhow::Result;
use std::time::Instant;

pub(super) fn run(json: bool, repeats: usize) -> Result<()> {
    use arcrl_learner::checkpoint::{save_learner, Counters};
    let dir = tempfile::tempdir()?;
    for preset in ["nav2d-wall", "ant"] {
        let cfg = arcrl_shared::config::load(preset, &[])?;
        let learner = arcrl_learner::update::Learner::new(cfg.clone())?;
        let evaluator = arcrl_learner::update::Evaluator::new(&cfg, cfg.eval_episodes)?;
        let path = dir.path().join(format!("{preset}.safetensors"));
        let counters = Counters { last_record: Some("{}".into()), ..Counters::default() };
        save_learner(&path, &learner, &evaluator, &counters)?; // warm-up
        let mut ms: Vec<f64> = (0..repeats.max(1))
            .map(|_| {
                let t = Instant::now();
                save_learner(&path, &learner, &evaluator, &counters).map(|_| t.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<_, _>>()?;
        ms.sort_by(f64::total_cmp);
        let (p50, max) = (ms[ms.len() / 2], ms[ms.len() - 1]);
        let bytes = std::fs::metadata(&path)?.len();
        if json {
            println!(
                "{}",
                serde_json::json!({"preset": preset, "bytes": bytes, "p50_ms": p50, "max_ms": max})
            );
        } else {
            println!("{preset:<12} learner checkpoint {bytes} bytes: p50 {p50:.2} ms, max {max:.2} ms");
        }
    }
    Ok(())
}
