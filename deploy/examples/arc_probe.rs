//! ARC fitted offline from a trained GCP on uniform free states of its nav2d layout, for choosing
//! what φ is fitted to: prints the held-out fit (R², rank correlation), D_act's own wall contrast
//! and φ's wall separation / room purity for each target transform.
//! `cargo run --release -p arcrl-deploy --example arc_probe -- <run-dir> [steps]`

use arcrl_deploy::figures::fig4::wall_separation;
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
    let states = uniform(&mut env, 128, &mut rng);
    let goals = uniform(&mut env, 256, &mut rng);
    let held = uniform(&mut env, 400, &mut rng);
    let d_train = dact(&policy, &params, &states, &goals);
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
    let log_std: Vec<f32> = policy.split(&params).1.to_vec();
    println!(
        "log σ {log_std:?}, mean D_act {:.3}",
        upper_pairs(&d_train, 256).iter().sum::<f32>() / (256.0 * 255.0 / 2.0)
    );
    for (target, norm) in [
        (DactTarget::Dact, DactNormalise::None),
        (DactTarget::Dact, DactNormalise::Mean),
        (DactTarget::Sqrt, DactNormalise::Mean),
    ] {
        let rc = ReprConfig { dact_target: target, dact_normalise: norm, ..ReprConfig::default() };
        let map = TargetMap::for_refit(&rc, &d_train, 256);
        let (t_train, t_held) = (map.apply(&d_train), map.apply(&d_held));
        let mut phi = Phi::new(2, &rc, &mut Rng::new(1));
        phi.fit_steps(&goals, &t_train, steps, rc.pairs_per_step, &mut Rng::new(2));
        let mut z = vec![0.0; 400 * 2];
        phi.embed(&Dense::new(&held, 2), &mut z);
        let dz = latent_pair_distances(&z, 2);
        let th = upper_pairs(&t_held, 400);
        let r2 = fit_score(&dz, &th);
        let rho = rank_correlation(&dz, &upper_pairs(&d_held, 400));
        let shape = if rooms {
            let truth: Vec<usize> =
                held.chunks(2).map(|s| (s[0] >= 0.0) as usize + 2 * (s[1] >= 0.0) as usize).collect();
            let km = kmeans(&z, 2, 4, 10, &mut Rng::new(3));
            format!("room purity {:.3}", purity(&km.labels, &truth, 4, 4))
        } else {
            format!("wall separation {:.3}", wall_separation(&held, &z, 2, h))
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
