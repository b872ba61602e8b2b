//! `arcrl up` with `ppoc.enabled = true`: option-critic for continuous actions
//! ([`option_critic`], PPOC), the paper's hierarchical comparison (§6.7: option-critic
//! "fails to make progress"), in one process.
//!
//! It learns on the task the flat-TRPO baseline learns on (`hrl.scheme = "flat"`): the task's
//! state (a sequence task's base state and one-hot of the current checkpoint), its low-level
//! actions and its sparse reward. Every iteration collects `trajectories_per_iteration` episodes
//! of the task's horizon in lockstep and updates once (PPO epochs over them). Each iteration is a
//! `learner` `iteration` record with the evaluator's fields (`eval_return_mean`, … on the same
//! evaluation episodes as a TRPO run of the config, every `eval_every` iterations and the last;
//! deterministic: the most probable option at each choice, termination when β > 0.5, the mean
//! action), the timings `rollout_ms`, `update_ms`, `eval_ms` and `env_steps`, so `arcrl experiment
//! report` and `arcrl monitor` read it like any other run. There is no checkpoint: a stopped run
//! starts over.

pub mod option_critic;

use anyhow::Result;
use arcrl_learner::trainer::insert_eval;
use arcrl_learner::update::{evaluation_envs, Evaluation};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::{make_env, EnvBatch};
use arcrl_shared::rng::Rng;
use serde_json::{json, Map, Value};
use std::path::Path;
use std::time::Instant;

use option_critic::{Ppoc, Rollout};

/// Seed streams of the run, apart from each other and from the evaluation episodes'.
const INIT_STREAM: u64 = 0x90c1;
const SAMPLE_STREAM: u64 = 0x90c2;
const UPDATE_STREAM: u64 = 0x90c3;

/// The evaluator's statistics of deterministic episodes: the mean return, and for goal-reaching
/// tasks the success rate and the final distance of the centre of mass to the goal.
fn evaluation(r: &Rollout, state_dim: usize, goal_dim: usize, com: Option<[usize; 2]>) -> Evaluation {
    let has_goal = goal_dim > 0;
    let width = state_dim + goal_dim;
    let final_distance = com.filter(|_| has_goal).map(|[x, y]| {
        let last = &r.inputs[r.horizon * r.n * width..];
        let total: f32 = last
            .chunks_exact(width)
            .map(|row| {
                let (s, g) = row.split_at(state_dim);
                ((s[x] - g[x]).powi(2) + (s[y] - g[y]).powi(2)).sqrt()
            })
            .sum();
        total / r.n as f32
    });
    Evaluation {
        return_mean: r.return_mean(),
        success_rate: has_goal.then(|| r.success_rate()),
        // The blocked pairs and the avoided region belong to the GCP and reach-while-avoid tasks.
        blocked_success_rate: None,
        final_distance,
        clean_success_rate: None,
        sampled_success_rate: None,
    }
}

/// Runs PPOC for `cfg.iterations` iterations into `run_dir`.
pub fn run(cfg: &TrainConfig, run_dir: &Path, quiet: bool) -> Result<()> {
    let (mut log, probe) = super::open_run(cfg, run_dir)?;
    let p = &cfg.ppoc;
    let spec = probe.spec().clone();
    let (sd, gd, ad) = (spec.state_dim, spec.goal_dim, spec.action_dim);
    anyhow::ensure!(
        spec.choices.is_none(),
        "ppoc: {} has discrete choices; PPOC's intra-option policies are Gaussians on continuous actions",
        spec.name
    );
    let com = probe.com_dims();
    let mut agent = Ppoc::new(p, sd + gd, ad, &mut Rng::stream(cfg.seed, INIT_STREAM));
    let make = || make_env(&cfg.env, &cfg.env_config);
    let mut train_envs = EnvBatch::new(cfg.trajectories_per_iteration, cfg.seed, make)?;
    let (mut eval_envs, _) = evaluation_envs(cfg, cfg.seed, cfg.eval_episodes)?;
    let mut sample_rng = Rng::stream(cfg.seed, SAMPLE_STREAM);
    let mut update_rng = Rng::stream(cfg.seed, UPDATE_STREAM);
    let steps_per_iteration = (cfg.trajectories_per_iteration * spec.horizon) as u64;
    eprintln!(
        "arcrl up: option-critic (PPOC, {} options) on {} for {} iterations of {} episodes × {} steps",
        p.options, spec.name, cfg.iterations, cfg.trajectories_per_iteration, spec.horizon
    );

    let start = Instant::now();
    let mut env_steps = 0u64;
    for iteration in 0..=cfg.iterations {
        let mut f = Map::new();
        if iteration > 0 {
            let t = Instant::now();
            let rollout = agent.collect(&mut train_envs, Some(&mut sample_rng))?;
            f.insert("rollout_ms".into(), json!(t.elapsed().as_secs_f64() * 1e3));
            env_steps += steps_per_iteration;
            f.insert("return_mean".into(), json!(rollout.return_mean()));
            if gd > 0 {
                f.insert("success_rate".into(), json!(rollout.success_rate()));
            }
            f.insert("option_switches".into(), json!(rollout.switches_per_episode()));
            f.insert("beta_mean".into(), json!(rollout.beta_mean(p.options)));
            let counts = rollout.option_counts(p.options);
            let total = counts.iter().sum::<usize>().max(1) as f64;
            f.insert(
                "option_share".into(),
                json!(counts.iter().map(|&c| c as f64 / total).collect::<Vec<_>>()),
            );
            let t = Instant::now();
            let batch = agent.batch(rollout);
            let stats = agent.update(&batch, &mut update_rng);
            f.insert("update_ms".into(), json!(t.elapsed().as_secs_f64() * 1e3));
            let l = stats.losses;
            f.insert("policy_loss".into(), json!(l.actor));
            f.insert("option_policy_loss".into(), json!(l.over));
            f.insert("value_loss".into(), json!(l.critic));
            f.insert("termination_loss".into(), json!(l.term));
            f.insert("kl".into(), json!(l.approx_kl));
            f.insert("clip_fraction".into(), json!(l.clip_fraction));
            f.insert("option_entropy".into(), json!(l.option_entropy));
            let ls = agent.log_std();
            f.insert("log_std_mean".into(), json!(ls.iter().sum::<f32>() / ls.len().max(1) as f32));
            f.insert("adam_steps".into(), json!(stats.steps));
        }
        // As TRPO runs: `eval_every = 0` evaluates never; otherwise iteration 0, every
        // `eval_every`-th and the last.
        let evaluate = cfg.eval_every > 0 && (iteration % cfg.eval_every == 0 || iteration == cfg.iterations);
        let eval = if evaluate {
            let t = Instant::now();
            let r = agent.collect(&mut eval_envs, None)?;
            f.insert("eval_ms".into(), json!(t.elapsed().as_secs_f64() * 1e3));
            f.insert("eval_option_switches".into(), json!(r.switches_per_episode()));
            Some(evaluation(&r, sd, gd, com))
        } else {
            None
        };
        insert_eval(&mut f, eval);
        f.insert("iteration".into(), json!(iteration));
        f.insert("env_steps".into(), json!(env_steps));
        f.insert("elapsed_s".into(), json!(start.elapsed().as_secs_f64()));
        f.insert("algorithm".into(), Value::from("ppoc"));
        if !quiet && iteration == 0 {
            let e = eval.map_or(f32::NAN, |e| e.return_mean);
            eprintln!("[   0/{}] fresh options | eval return {e:.2}", cfg.iterations);
        } else if !quiet {
            let g = |k: &str| f.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
            let eval = eval.map(|e| format!(" | eval return {:.2}", e.return_mean)).unwrap_or_default();
            eprintln!(
                "[{iteration:>4}/{}] return {:.2} switches/episode {:.1} β {:.2} kl {:.4}{eval} | rollout {:.0} ms, update {:.0} ms | {:.0} s",
                cfg.iterations,
                g("return_mean"),
                g("option_switches"),
                g("beta_mean"),
                g("kl"),
                g("rollout_ms"),
                g("update_ms"),
                start.elapsed().as_secs_f64()
            );
        }
        log.write("iteration", iteration as u64, f)?;
    }
    Ok(())
}
