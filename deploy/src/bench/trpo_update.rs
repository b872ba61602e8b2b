//! `arcrl bench trpo`: wall time of one TRPO iteration on the paper's nav2d and Ant batches.

use anyhow::Result;
use arcrl_shared::rng::Rng;
use std::time::Instant;

pub(super) fn run(json: bool, repeats: usize) -> Result<()> {
    use arcrl_learner::trpo::{PolicyBatch, Trpo};
    use arcrl_learner::value::ValueFunction;
    use arcrl_shared::config::{TrpoConfig, ValueConfig};
    use arcrl_shared::nn::{Dense, MlpWork, Parts, Policy};
    // (name, trajectories, steps, state dim = goal dim, action dim): the paper's settings.
    for (name, n_traj, steps, sd, ad) in [("nav2d", 100, 50, 2, 2), ("ant", 250, 200, 15, 8)] {
        let rows = n_traj * steps;
        let din = 2 * sd;
        let mut rng = Rng::new(1);
        let policy = Policy::gaussian(din, ad, &[150, 100, 50]);
        let params0 = policy.init(&mut rng);
        let inputs: Vec<f32> = (0..rows * din).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut mean = vec![0.0; rows * ad];
        policy.forward(&params0, &inputs, rows, &mut MlpWork::default(), &mut mean);
        let actions: Vec<f32> = mean.iter().map(|m| m + rng.normal()).collect();
        let advantages: Vec<f32> = (0..rows).map(|_| rng.normal()).collect();
        let returns: Vec<f32> = (0..rows).map(|_| rng.normal()).collect();
        let input_rows = Dense::new(&inputs, din);
        let batch = PolicyBatch {
            inputs: &input_rows,
            actions: Parts::single(&actions, ad),
            advantages: &advantages,
            behaviour_log_prob: None,
        };
        let cfg = TrpoConfig::default();
        let mut value = ValueFunction::new(din, &ValueConfig::default(), &mut rng);
        let mut trpo = Trpo::default();
        let (mut iter_ms, mut trpo_ms, mut fvp_ms, mut value_ms) = (vec![], vec![], vec![], vec![]);
        for r in 0..=repeats {
            let mut params = params0.clone();
            let t0 = Instant::now();
            let stats = trpo.step(&policy, &mut params, &batch, &cfg);
            let t1 = Instant::now();
            value.fit(&input_rows, &returns, &mut rng);
            let t2 = Instant::now();
            if r > 0 {
                iter_ms.push((t2 - t0).as_secs_f64() * 1e3);
                trpo_ms.push((t1 - t0).as_secs_f64() * 1e3);
                value_ms.push((t2 - t1).as_secs_f64() * 1e3);
                // stats.fvp_ms sums the CG's products; report one product.
                fvp_ms.push(stats.fvp_ms / cfg.cg_iters as f64);
            }
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (it, tr, fv, va) = (med(&mut iter_ms), med(&mut trpo_ms), med(&mut fvp_ms), med(&mut value_ms));
        if json {
            println!(
                "{}",
                serde_json::json!({"batch": name, "samples": rows, "iteration_ms": it, "trpo_step_ms": tr,
                    "value_fit_ms": va, "fvp_ms": fv, "threads": rayon::current_num_threads(), "repeats": repeats})
            );
        } else {
            println!("{name:<6} {rows:>6} samples: iteration {it:.1} ms (TRPO {tr:.1}, value fit {va:.1}), FVP {fv:.2} ms");
        }
    }
    Ok(())
}
