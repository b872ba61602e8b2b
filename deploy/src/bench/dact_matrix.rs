//! `arcrl bench dact`: wall time of the full D_act matrix with the Ant's dimensions.

use anyhow::Result;
use arcrl_shared::rng::Rng;
use std::time::Instant;

pub(super) fn run(json: bool, n_goals: usize, n_states: usize, repeats: usize) -> Result<()> {
    use arcrl_shared::nn::Policy;
    let (sd, ad) = (15, 8);
    let mut rng = Rng::new(3);
    let policy = Policy::gaussian(2 * sd, ad, &[150, 100, 50]);
    let params = policy.init(&mut rng);
    let goals: Vec<f32> = (0..n_goals * sd).map(|_| rng.range(-1.0, 1.0)).collect();
    let states: Vec<f32> = (0..n_states * sd).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut times = vec![];
    let mut profile_ms = vec![];
    for r in 0..=repeats {
        let t = Instant::now();
        let p = arcrl_repserver::dact::action_profiles(&policy, &params, &states, &goals);
        std::hint::black_box(&p);
        let tp = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let d = arcrl_repserver::dact::dact(&policy, &params, &states, &goals);
        std::hint::black_box(&d);
        if r > 0 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
            profile_ms.push(tp);
        }
    }
    times.sort_by(f64::total_cmp);
    profile_ms.sort_by(f64::total_cmp);
    let (ms, pms) = (times[times.len() / 2], profile_ms[profile_ms.len() / 2]);
    if json {
        println!(
            "{}",
            serde_json::json!({"goals": n_goals, "states": n_states, "state_dim": sd, "act_dim": ad,
                "dact_ms": ms, "profiles_ms": pms, "threads": rayon::current_num_threads(), "repeats": repeats})
        );
    } else {
        println!("D_act {n_goals} × {n_goals} over {n_states} states: {ms:.0} ms (profiles {pms:.0} ms)");
    }
    Ok(())
}
