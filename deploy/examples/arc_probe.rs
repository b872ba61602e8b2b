//! ARC fitted offline from a trained GCP on uniform free states of its nav2d layout, for choosing
//! what φ is fitted to: prints the held-out fit (R², rank correlation), D_act's own wall contrast
//! and φ's wall separation / room purity for each target transform.
//! `cargo run --release -p arcrl-deploy --example arc_probe -- <run-dir> [steps]`

use arcrl_deploy::analysis::figures::fig4::wall_separation;
use arcrl_repserver::arc::{fit_score, latent_pair_distances, rank_correlation, upper_pairs, Phi, TargetMap};
use arcrl_repserver::dact::dact;
use arcrl_shared::config;
use arcrl_shared::env::nav2d::{Layout, Nav2d};
use arcrl_shared::env::Env;
use arcrl_shared::kmeans::{kmeans, purity};
use arcrl_shared::nn::checkpoint::load_policy;
use arcrl_shared::nn::Dense;
use arcrl_shared::repr::{DactNormalise, DactTarget, ReprConfig};
use arcrl_shared::rng::Rng;

fn uniform(env: &mut Nav2d, n: usize, rng: &mut Rng) -> Vec<f32> {
    let mut out = vec![0.0; 2 * n];
    for s in out.chunks_mut(2) {
        env.sample_goal(rng, s);
    }
    out
}

fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).expect("run dir"));
    let steps: usize = std::env::args().nth(2).map_or(5000, |s| s.parse().unwrap());
    let cfg = config::load(&dir.join("config.toml").display().to_string(), &[])?;
    let (policy, params, _) = load_policy(&dir.join("checkpoints/policy.safetensors"))?;
    let rooms = cfg.env == "nav2d-rooms";
    let mut env = Nav2d::new(if rooms { Layout::Rooms } else { Layout::Wall }, &cfg.env_config)?;
    let h = env.half_side();
    let mut rng = Rng::new(7);
    // DATA=1: the run's own dataset (as its refits and figure 4 see it) instead of uniform states.
    let (states, goals, held) = if std::env::var("DATA").is_ok() {
        use arcrl_repserver::dataset::{load_run_dataset, Split};
        let data = load_run_dataset(&dir, &cfg)?;
        let split = if data.has(Split::HeldOut) { Split::HeldOut } else { Split::Train };
        (
            data.sample_states(Split::Train, 128, &mut rng),
            data.sample_states(Split::Train, 256, &mut rng),
            data.sample_states(split, 400, &mut rng),
        )
    } else {
        (uniform(&mut env, 128, &mut rng), uniform(&mut env, 256, &mut rng), uniform(&mut env, 400, &mut rng))
    };
    let mut d_train = dact(&policy, &params, &states, &goals);
    let mut d_held = dact(&policy, &params, &states, &held);
    if std::env::var("CLIP").is_ok() {
        // D_act of the clipped means: only what the environment can act on.
        let p = arcrl_repserver::dact::action_profiles(&policy, &params, &states, &held);
        let ls = policy.split(&params).1;
        let bound: Vec<f32> = ls.iter().map(|l| (-l).exp() / (128f32).sqrt()).collect();
        let k = p.len() / 400;
        let p: Vec<f32> = p.iter().enumerate().map(|(i, &x)| x.clamp(-bound[i % 2], bound[i % 2])).collect();
        for i in 0..400 {
            for j in 0..400 {
                d_held[i * 400 + j] = (0..k).map(|t| (p[i * k + t] - p[j * k + t]).powi(2)).sum();
            }
        }
        println!("(D_act of clipped means)");
    }
    if let Ok(div) = std::env::var("DIV") {
        // D_act between the action distributions the environment executes: each Gaussian clipped
        // to [-1, 1] (point masses at the bounds), binned into BINS interior bins.
        let bins: usize = std::env::var("BINS").map_or(16, |s| s.parse().unwrap());
        d_train = binned_dact(&policy, &params, &states, &goals, bins, &div);
        d_held = binned_dact(&policy, &params, &states, &held, bins, &div);
        println!("(D_act as {div} of clipped Gaussians, {bins} bins)");
    }
    report(&policy, &params, rooms, h, steps, &goals, &held, &d_train, &d_held)
}

fn phi_cdf(x: f64) -> f64 {
    // Abramowitz–Stegun 7.1.26 on erf; |error| < 1.5e-7.
    let z = x / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.3275911 * z.abs());
    let y = 1.0
        - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592)
            * t
            * (-z * z).exp();
    0.5 * (1.0 + if z >= 0.0 { y } else { -y })
}

#[allow(clippy::too_many_arguments)]
fn binned_dact(
    policy: &arcrl_shared::nn::Policy,
    params: &[f32],
    states: &[f32],
    goals: &[f32],
    bins: usize,
    div: &str,
) -> Vec<f32> {
    let m = states.len() / 2;
    let n = goals.len() / 2;
    let p = arcrl_repserver::dact::action_profiles(policy, params, states, goals);
    let ls = policy.split(params).1.to_vec();
    let sig: Vec<f64> = ls.iter().map(|l| (*l as f64).exp()).collect();
    let nb = bins + 2;
    // probs[(i*m + s)*2 + d][b]
    let mut probs = vec![0.0f64; n * m * 2 * nb];
    for (r, chunk) in probs.chunks_mut(nb).enumerate() {
        let d = r % 2;
        let mu = p[r] as f64 * sig[d] * (m as f64).sqrt();
        let cdf = |a: f64| phi_cdf((a - mu) / sig[d]);
        let mut prev = cdf(-1.0);
        chunk[0] = prev;
        for (b, slot) in chunk.iter_mut().enumerate().take(bins + 1).skip(1) {
            let c = cdf(-1.0 + 2.0 * b as f64 / bins as f64);
            *slot = (c - prev).max(0.0);
            prev = c;
        }
        chunk[nb - 1] = (1.0 - prev).max(0.0);
    }
    let k = m * 2 * nb;
    let mut out = vec![0.0f32; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (&probs[i * k..(i + 1) * k], &probs[j * k..(j + 1) * k]);
            let mut sum = 0.0;
            for (x, y) in a.iter().zip(b) {
                sum += match div {
                    "hellinger" => (x.sqrt() - y.sqrt()).powi(2),
                    _ => {
                        let (x, y) = (x.max(1e-8), y.max(1e-8));
                        (x - y) * (x / y).ln()
                    }
                };
            }
            out[i * n + j] = (sum / m as f64) as f32;
            out[j * n + i] = out[i * n + j];
        }
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn report(
    policy: &arcrl_shared::nn::Policy,
    params: &[f32],
    rooms: bool,
    h: f32,
    steps: usize,
    goals: &[f32],
    held: &[f32],
    d_train: &[f32],
    d_held: &[f32],
) -> anyhow::Result<()> {
    let log_std: Vec<f32> = policy.split(params).1.to_vec();
    println!(
        "log σ {log_std:?}, mean D_act {:.3}",
        upper_pairs(d_train, 256).iter().sum::<f32>() / (256.0 * 255.0 / 2.0)
    );
    for (target, norm) in [
        (DactTarget::Dact, DactNormalise::None),
        (DactTarget::Dact, DactNormalise::Mean),
        (DactTarget::Sqrt, DactNormalise::Mean),
    ] {
        let rc = ReprConfig { dact_target: target, dact_normalise: norm, ..ReprConfig::default() };
        let map = TargetMap::for_refit(&rc, d_train, 256);
        let (t_train, t_held) = (map.apply(d_train), map.apply(d_held));
        let mut phi = Phi::new(2, &rc, &mut Rng::new(1));
        phi.fit_steps(goals, &t_train, steps, rc.pairs_per_step, rc.states_per_step, &mut Rng::new(2));
        let mut z = vec![0.0; 400 * 2];
        phi.embed(&Dense::new(held, 2), &mut z);
        let dz = latent_pair_distances(&z, 2);
        let th = upper_pairs(&t_held, 400);
        let r2 = fit_score(&dz, &th);
        let rho = rank_correlation(&dz, &upper_pairs(d_held, 400));
        let shape = if rooms {
            let truth: Vec<usize> =
                held.chunks(2).map(|s| (s[0] >= 0.0) as usize + 2 * (s[1] >= 0.0) as usize).collect();
            let km = kmeans(&z, 2, 4, 10, &mut Rng::new(3));
            format!("room purity {:.3}", purity(&km.labels, &truth, 4, 4))
        } else {
            format!("wall separation {:.3}", wall_separation(held, &z, 2, h))
        };
        println!("{target:?}/{norm:?}: held-out R² {r2:.3} rank ρ {rho:.3} {shape}");
    }
    // What D_act itself allows: its own wall contrast over the same pairs (and √D_act's).
    if !rooms {
        let (mut cross, mut same) = ([0.0f64; 2], [0.0f64; 2]);
        let (mut nc, mut ns) = (0, 0);
        for i in 0..400 {
            for j in i + 1..400 {
                let (a, b) = (&held[2 * i..2 * i + 2], &held[2 * j..2 * j + 2]);
                let dist = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() / h;
                if a[1] >= 0.0 || b[1] >= 0.0 || !(0.2..=0.4).contains(&dist) {
                    continue;
                }
                let d = d_held[i * 400 + j] as f64;
                let acc = if (a[0] < 0.0) != (b[0] < 0.0) {
                    nc += 1;
                    &mut cross
                } else {
                    ns += 1;
                    &mut same
                };
                acc[0] += d;
                acc[1] += d.sqrt();
            }
        }
        println!(
            "D_act itself: cross/same {:.3}, √D_act {:.3} ({nc} cross, {ns} same pairs)",
            (cross[0] / nc as f64) / (same[0] / ns as f64),
            (cross[1] / nc as f64) / (same[1] / ns as f64)
        );
    }
    Ok(())
}
