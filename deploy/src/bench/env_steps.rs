//! `arcrl bench envs`: environment steps per second on one core, and reset time.

use anyhow::Result;
use arcrl_shared::env::{make_env, EnvConfig, ENV_NAMES};
use arcrl_shared::rng::Rng;
use std::time::Instant;

pub(super) fn run(json: bool, seconds: f64, only: &[String]) -> Result<()> {
    let names: Vec<&str> =
        if only.is_empty() { ENV_NAMES.to_vec() } else { only.iter().map(String::as_str).collect() };
    if !json {
        println!("{:<14} {:>14} {:>10}", "env", "steps/s", "reset µs");
    }
    for name in names {
        let mut env = make_env(name, &EnvConfig::default())?;
        let spec = env.spec().clone();
        let mut rng = Rng::new(0);
        let mut s = vec![0.0; spec.state_dim];
        let mut g = vec![0.0; spec.goal_dim];
        let mut a = vec![0.0; spec.action_dim];
        // Steps/s: whole episodes of random actions, sampled resets included.
        let (mut steps, start) = (0u64, Instant::now());
        while start.elapsed().as_secs_f64() < seconds {
            env.reset(&mut rng, &mut s);
            env.sample_goal(&mut rng, &mut g);
            for _ in 0..spec.horizon {
                for (i, x) in a.iter_mut().enumerate() {
                    *x = rng.range(spec.action_low[i], spec.action_high[i]);
                }
                env.step(&a, &g, &mut s)?;
            }
            steps += spec.horizon as u64;
        }
        let steps_per_sec = steps as f64 / start.elapsed().as_secs_f64();
        // Reset time: reset_to a state reached mid-episode (restore snapshot + set state).
        let target = s.clone();
        let n_resets = 2000;
        let t = Instant::now();
        for _ in 0..n_resets {
            env.reset_to(&target)?;
        }
        let reset_us = t.elapsed().as_secs_f64() * 1e6 / n_resets as f64;
        if json {
            println!(
                "{}",
                serde_json::json!({"env": name, "steps_per_sec": steps_per_sec, "reset_us": reset_us,
                    "state_dim": spec.state_dim, "action_dim": spec.action_dim, "threads": 1})
            );
        } else {
            println!("{name:<14} {steps_per_sec:>14.0} {reset_us:>10.2}");
        }
    }
    Ok(())
}
