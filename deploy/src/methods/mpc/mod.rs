//! `arcrl up` with `mpc.enabled = true`: model-based MPC ([`model`]), the paper's
//! comparison on reach-while-avoid (§6.6: "does not perform well"), in one process.
//!
//! The dynamics model is fitted on the source's representation dataset (`repr/dataset.safetensors`
//! of `--phi-from`, when the source has one) and `mpc.random_episodes` random-action episodes of the
//! task; then every iteration runs `mpc.episodes_per_round` MPC episodes, adds them to the data and
//! refits (Nagabandi et al.'s aggregation). Each iteration is a `learner` `iteration` record with
//! the evaluator's fields (`eval_success_rate`, `eval_clean_success_rate`, …, on the same
//! evaluation episodes as a TRPO run of the config), so `arcrl experiment report` and
//! `arcrl monitor` read it like any other run. There is no checkpoint: a stopped run starts over.

pub mod model;

use anyhow::{Context, Result};
use arcrl_learner::trainer::insert_eval;
use arcrl_learner::update::{evaluation_envs, Evaluation};
use arcrl_shared::config::TrainConfig;
use arcrl_shared::env::reach_avoid::Geometry;
use arcrl_shared::env::{make_env, EnvBatch, EnvSpec};
use arcrl_shared::rng::Rng;
use arcrl_shared::run_dir::RunDir;
use rayon::prelude::*;
use serde_json::{json, Map, Value};
use std::path::Path;
use std::time::Instant;

use model::{Dynamics, Planner, Transitions};

/// The planner's reward of an imagined state: reach-while-avoid's, at its centre of mass.
type Reward = dyn Fn(&[f32]) -> f32 + Sync;

/// Seed streams of the run, apart from each other and from the evaluation episodes'.
const MODEL_STREAM: u64 = 0x30de1;
const RANDOM_STREAM: u64 = 0x7a4d;
const PLAN_STREAM: u64 = 0x91a4;

/// What a batch of MPC episodes did: their transitions and the evaluator's statistics.
struct Episodes {
    transitions: Transitions,
    eval: Evaluation,
}

/// Runs one episode per environment of `envs`, every step planned with `model`.
fn run_episodes(
    envs: &mut EnvBatch,
    model: &Dynamics,
    planners: &mut [Planner],
    rngs: &mut [Rng],
    reward: &Reward,
    forbidden: &(dyn Fn(&[f32]) -> bool + Sync),
    com: [usize; 2],
) -> Result<Episodes> {
    let spec: EnvSpec = envs.spec().clone();
    let (n, sd, ad, gd) = (envs.len(), spec.state_dim, spec.action_dim, spec.goal_dim);
    let (mut states, mut goals) = (vec![0.0; n * sd], vec![0.0; n * gd]);
    envs.reset_all(&mut states, &mut goals);
    let (mut actions, mut next) = (vec![0.0; n * ad], vec![0.0; n * sd]);
    let (mut rewards, mut successes) = (vec![0.0; n], vec![0.0; n]);
    let mut transitions = Transitions::new(sd, ad);
    let mut returns = vec![0.0f32; n];
    let mut reached = vec![false; n];
    let mut entered: Vec<bool> = states.chunks_exact(sd).map(forbidden).collect();
    for _ in 0..spec.horizon {
        planners
            .par_iter_mut()
            .zip(rngs.par_iter_mut())
            .zip(states.par_chunks(sd))
            .zip(actions.par_chunks_mut(ad))
            .for_each(|(((planner, rng), s), a)| {
                planner.plan(model, s, &spec.action_low, &spec.action_high, reward, rng, a)
            });
        envs.step_all(&actions, &goals, &mut next, &mut rewards, &mut successes)?;
        for i in 0..n {
            let s2 = &next[i * sd..(i + 1) * sd];
            transitions.push(&states[i * sd..(i + 1) * sd], &actions[i * ad..(i + 1) * ad], s2);
            returns[i] += rewards[i];
            reached[i] |= successes[i] > 0.5;
            entered[i] |= forbidden(s2);
        }
        std::mem::swap(&mut states, &mut next);
    }
    let distance: f32 = (0..n)
        .map(|i| {
            let (s, g) = (&states[i * sd..(i + 1) * sd], &goals[i * gd..(i + 1) * gd]);
            ((s[com[0]] - g[com[0]]).powi(2) + (s[com[1]] - g[com[1]]).powi(2)).sqrt()
        })
        .sum();
    let count = |f: &dyn Fn(usize) -> bool| (0..n).filter(|&i| f(i)).count() as f32 / n as f32;
    let eval = Evaluation {
        return_mean: returns.iter().sum::<f32>() / n as f32,
        success_rate: Some(count(&|i| reached[i])),
        blocked_success_rate: None,
        final_distance: Some(distance / n as f32),
        clean_success_rate: Some(count(&|i| reached[i] && !entered[i])),
        sampled_success_rate: None,
    };
    Ok(Episodes { transitions, eval })
}

/// Uniformly random actions for `episodes` episodes of the task (Nagabandi et al.'s D_rand).
fn random_episodes(cfg: &TrainConfig, episodes: usize, rng: &mut Rng) -> Result<Transitions> {
    let mut env = make_env(&cfg.env, &cfg.env_config)?;
    let spec = env.spec().clone();
    let (sd, ad) = (spec.state_dim, spec.action_dim);
    let mut data = Transitions::new(sd, ad);
    let (mut s, mut next, mut a) = (vec![0.0; sd], vec![0.0; sd], vec![0.0; ad]);
    let mut goal = vec![0.0; spec.goal_dim];
    for _ in 0..episodes {
        env.reset(rng, &mut s);
        env.sample_goal(rng, &mut goal);
        for _ in 0..spec.horizon {
            for (j, x) in a.iter_mut().enumerate() {
                *x = rng.range(spec.action_low[j], spec.action_high[j]);
            }
            env.step(&a, &goal, &mut next)?;
            data.push(&s, &a, &next);
            s.copy_from_slice(&next);
        }
    }
    Ok(data)
}

/// The source's representation dataset as transitions, or None when the source has none.
fn source_transitions(cfg: &TrainConfig, spec: &EnvSpec) -> Result<Option<Transitions>> {
    if !cfg.downstream.is_downstream() {
        return Ok(None);
    }
    let path = RunDir::new(&cfg.downstream.phi_from).dataset();
    if !path.exists() {
        return Ok(None);
    }
    let (sd, ad) = (spec.state_dim, spec.action_dim);
    let dataset = arcrl_repserver::dataset::load(&path, sd, ad, &cfg.repr)
        .with_context(|| format!("the source's dataset {}", path.display()))?;
    let mut data = Transitions::new(sd, ad);
    for t in dataset.train.iter().chain(&dataset.held_out) {
        data.push_trajectory(&t.states, &t.actions);
    }
    Ok(Some(data))
}

/// Runs model-based MPC for `cfg.iterations` rounds into `run_dir`.
pub fn run(cfg: &TrainConfig, run_dir: &Path, quiet: bool) -> Result<()> {
    let (mut log, probe) = super::open_run(cfg, run_dir)?;
    let m = &cfg.mpc;
    let spec = probe.spec().clone();
    let com = probe.com_dims().context("mpc: the task has no centre-of-mass position")?;
    let geometry = Geometry::for_env(&cfg.env, cfg.env_config.region)?;
    let reward = move |s: &[f32]| geometry.reward(s[com[0]], s[com[1]]);
    let forbidden = move |s: &[f32]| geometry.in_disc(s[com[0]], s[com[1]]);

    let mut data = Transitions::new(spec.state_dim, spec.action_dim);
    let from_source = source_transitions(cfg, &spec)?;
    if let Some(d) = &from_source {
        data.extend(d);
    }
    let mut rng = Rng::stream(cfg.seed, RANDOM_STREAM);
    data.extend(&random_episodes(cfg, m.random_episodes, &mut rng)?);
    anyhow::ensure!(
        !data.is_empty(),
        "mpc: no data to fit the model on: the source has no `repr/dataset.safetensors` and \
         `mpc.random_episodes` is 0"
    );
    let mut env_steps = (m.random_episodes * spec.horizon) as u64;
    eprintln!(
        "arcrl up: model-based MPC on {} for {} iterations, fitted first on {} transitions of the \
         source's dataset and {} of random actions",
        cfg.env,
        cfg.iterations,
        from_source.as_ref().map_or(0, Transitions::len),
        m.random_episodes * spec.horizon
    );
    let mut model_rng = Rng::stream(cfg.seed, MODEL_STREAM);
    let mut model = Dynamics::new(spec.state_dim, spec.action_dim, &m.hidden, m.lr, &mut model_rng);
    let make = || make_env(&cfg.env, &cfg.env_config);
    let mut train_envs = EnvBatch::new(m.episodes_per_round, cfg.seed, make)?;
    let (mut eval_envs, _) = evaluation_envs(cfg, cfg.seed, cfg.eval_episodes)?;
    let planners = |n: usize| (0..n).map(|_| Planner::new(m.candidates, m.horizon)).collect::<Vec<_>>();
    let (mut train_planners, mut eval_planners) = (planners(m.episodes_per_round), planners(eval_envs.len()));
    let streams =
        |base: u64, n: usize| (0..n as u64).map(|i| Rng::stream(cfg.seed ^ base, i)).collect::<Vec<_>>();
    let mut train_rngs = streams(PLAN_STREAM, m.episodes_per_round);
    let mut eval_rngs = streams(PLAN_STREAM ^ 0xe7a1, eval_envs.len());

    let start = Instant::now();
    for iteration in 0..=cfg.iterations {
        let mut f = Map::new();
        if iteration > 0 {
            let fresh = run_episodes(
                &mut train_envs,
                &model,
                &mut train_planners,
                &mut train_rngs,
                &reward,
                &forbidden,
                com,
            )?;
            // How well the model predicted the transitions it is about to be fitted on.
            f.insert("model_fresh_mse".into(), json!(model.mse(&fresh.transitions)));
            f.insert("return_mean".into(), json!(fresh.eval.return_mean));
            f.insert("success_rate".into(), json!(fresh.eval.success_rate));
            env_steps += fresh.transitions.len() as u64;
            data.extend(&fresh.transitions);
        }
        let fit_start = Instant::now();
        let mse = model.fit(&data, m.epochs, m.batch, &mut model_rng);
        f.insert("model_mse".into(), json!(mse));
        f.insert("model_fit_ms".into(), json!(fit_start.elapsed().as_secs_f64() * 1e3));
        let evaluate = iteration % cfg.eval_every.max(1) == 0 || iteration == cfg.iterations;
        let eval = if evaluate {
            let eval_start = Instant::now();
            let e = run_episodes(
                &mut eval_envs,
                &model,
                &mut eval_planners,
                &mut eval_rngs,
                &reward,
                &forbidden,
                com,
            )?
            .eval;
            f.insert("eval_ms".into(), json!(eval_start.elapsed().as_secs_f64() * 1e3));
            Some(e)
        } else {
            None
        };
        insert_eval(&mut f, eval);
        f.insert("iteration".into(), json!(iteration));
        f.insert("env_steps".into(), json!(env_steps));
        f.insert("transitions".into(), json!(data.len()));
        f.insert("elapsed_s".into(), json!(start.elapsed().as_secs_f64()));
        f.insert("algorithm".into(), Value::from("mpc"));
        log.write("iteration", iteration as u64, f)?;
        if !quiet {
            let eval = eval
                .map(|e| {
                    format!(
                        " | eval success {:.2} (outside the disc {:.2}) return {:.1} distance {:.2}",
                        e.success_rate.unwrap_or(f32::NAN),
                        e.clean_success_rate.unwrap_or(f32::NAN),
                        e.return_mean,
                        e.final_distance.unwrap_or(f32::NAN)
                    )
                })
                .unwrap_or_default();
            eprintln!(
                "[{iteration:>4}/{}] model mse {mse:.4} on {} transitions{eval} | {:.0} s",
                cfg.iterations,
                data.len(),
                start.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}
