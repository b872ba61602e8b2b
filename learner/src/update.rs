//! One learner iteration on rollout batches read in place: value predictions, GAE, advantage
//! normalisation, the TRPO step (importance-corrected for lagged batches), the value fit.
//!
//! The in-process trainer and the multi-process learner both call [`Learner::update`]; they differ
//! only in where the batches come from (a `Vec` or shared-memory samples).

use crate::gae::{gae, normalize};
use crate::trpo::{PolicyBatch, Trpo, TrpoStats};
use crate::value::ValueFunction;
use crate::vime::{Vime, VimeStats};
use arcrl_shared::config::{NetInit, TrainConfig};
use arcrl_shared::env::nav2d::BLOCKED_DETOUR;
use arcrl_shared::env::{make_env, EnvBatch, EnvConfig, EnvSpec};
use arcrl_shared::nn::{Mlp, MlpWork, Parts, Policy};
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{
    collect, CollectWork, InputMap, MappedInputs, PolicyInputs, RolloutLayout, RolloutView,
};
use serde_json::{json, Map, Value};
use std::time::Instant;

/// Policy lag of the batches of one iteration: learner version minus behaviour version.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Lag {
    /// Smallest lag.
    pub min: u64,
    /// Mean lag over batches.
    pub mean: f32,
    /// Largest lag.
    pub max: u64,
}

/// What one iteration did.
#[derive(Debug, Clone)]
pub struct UpdateReport {
    /// Completed iterations after this one (= the new policy version).
    pub iteration: u64,
    /// Environment steps learned from so far.
    pub env_steps: u64,
    /// Mean undiscounted return per trajectory of the batch.
    pub return_mean: f32,
    /// Fraction of the batch's trajectories that reached their goal (None without goals).
    pub success_rate: Option<f32>,
    /// Trajectories in the batch.
    pub trajectories: usize,
    /// Policy lag of the batches.
    pub lag: Lag,
    /// The TRPO step.
    pub trpo: TrpoStats,
    /// Final-epoch mean squared error of the value fit.
    pub value_loss: f32,
    /// Wall time of the update (ms).
    pub update_ms: f64,
    /// Version of the φ the rewards were shaped with, if they were.
    pub shaped_with: Option<u64>,
    /// VIME's bonus and model training this iteration, when `vime.enabled`.
    pub vime: Option<VimeStats>,
}

impl UpdateReport {
    /// The fields of a `metrics.jsonl` iteration record.
    pub fn fields(&self) -> Map<String, Value> {
        let mut f = json!({
            "iteration": self.iteration, "env_steps": self.env_steps, "return_mean": self.return_mean,
            "trajectories": self.trajectories, "kl": self.trpo.kl, "entropy": self.trpo.entropy,
            "accepted": self.trpo.accepted, "backtracks": self.trpo.backtracks,
            "lag_min": self.lag.min, "lag_mean": self.lag.mean, "lag_max": self.lag.max,
            "importance_mean": self.trpo.importance_mean, "importance_clipped": self.trpo.importance_clipped,
            "value_loss": self.value_loss, "update_ms": self.update_ms,
        });
        let obj = f.as_object_mut().unwrap();
        if let Some(s) = self.success_rate {
            obj.insert("success_rate".into(), s.into());
        }
        if let Some(v) = self.shaped_with {
            obj.insert("shaping_phi_version".into(), v.into());
        }
        if let Some(v) = self.vime {
            obj.insert("vime_kl_mean".into(), v.kl_mean.into());
            obj.insert("vime_kl_median".into(), v.kl_median.into());
            obj.insert("vime_bonus_mean".into(), v.bonus_mean.into());
            if let Some(mse) = v.model_mse {
                obj.insert("vime_model_mse".into(), mse.into());
            }
            obj.insert("vime_ms".into(), v.ms.into());
        }
        obj.clone()
    }
}

/// Policy, value function and optimiser buffers of a learner.
pub struct Learner {
    /// The run's configuration.
    pub cfg: TrainConfig,
    /// Environment facts.
    pub spec: EnvSpec,
    /// Policy shape.
    pub policy: Policy,
    /// Policy parameters.
    pub params: Vec<f32>,
    /// Value baseline.
    pub value: ValueFunction,
    /// Policy version = completed iterations.
    pub version: u64,
    /// Environment steps learned from.
    pub env_steps: u64,
    /// φ to shape rewards with (see [`arcrl_shared::config::ShapingConfig`]); set by the caller.
    pub shaping: Option<PhiSnapshot>,
    /// The frozen φ the policy sees states through when `policy_input = "phi"`; set by the
    /// caller before the first update (it is not checkpointed: the run's server serves it).
    pub input_phi: Option<PhiSnapshot>,
    /// The value fit's minibatch stream (checkpointed).
    pub rng: Rng,
    /// VIME's dynamics model, pool and normaliser, when `vime.enabled` (checkpointed).
    pub vime: Option<Vime>,
    trpo: Trpo,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl Learner {
    /// A fresh learner (Gaussian policy at Σ = I, mean ≈ 0; categorical near-uniform) for a
    /// validated config.
    pub fn new(cfg: TrainConfig) -> anyhow::Result<Self> {
        let spec = make_env(&cfg.env, &cfg.env_config)?.spec().clone();
        let mut rng = Rng::stream(cfg.seed, u64::MAX);
        let policy = cfg.policy(&spec);
        let params = match cfg.init {
            NetInit::Glorot => policy.init(&mut rng),
            NetInit::Orthogonal => policy.init_orthogonal(&mut rng),
        };
        let mut value = ValueFunction::new(policy.input_dim(), &cfg.value, &mut rng);
        if cfg.init == NetInit::Orthogonal {
            value.params = value.mlp.init_orthogonal(&mut rng, 1.0);
        }
        let vime = cfg.vime.enabled.then(|| {
            Vime::new(&cfg.vime, spec.state_dim, spec.action_dim, Rng::stream(cfg.seed, VIME_STREAM))
        });
        Ok(Self {
            cfg,
            spec,
            policy,
            params,
            value,
            version: 0,
            env_steps: 0,
            shaping: None,
            input_phi: None,
            rng,
            vime,
            trpo: Trpo::default(),
            advantages: vec![],
            returns: vec![],
        })
    }

    /// What the policy sees of a step; None while `policy_input = "phi"` waits for its φ.
    pub fn input_map(&self) -> Option<InputMap<'_>> {
        let phi = self.input_phi.as_ref().map(|p| (&p.net, p.params.as_slice()));
        InputMap::of(self.cfg.policy_input, phi)
    }

    /// One iteration on `batches` (each read in place); the policy version advances by one.
    /// Panics if the policy sees φ(s) and [`Learner::input_phi`] is not set.
    pub fn update(&mut self, batches: &[RolloutView]) -> UpdateReport {
        let start = Instant::now();
        assert!(!batches.is_empty(), "an update needs at least one batch");
        let map = self.input_map().expect("policy_input = \"phi\" needs input_phi before an update");
        let mapped = MappedInputs::of(map, batches);
        let inputs = PolicyInputs::acted_mapped(batches, &mapped);
        let last = PolicyInputs::last_mapped(batches, &mapped);
        let values = self.value.predict(&inputs);
        let last_values = self.value.predict(&last);
        let rows = values.len();
        self.advantages.resize(rows, 0.0);
        self.returns.resize(rows, 0.0);
        let (mut a, mut l) = (0, 0);
        let mut shaped: Option<Vec<Vec<f32>>> = self
            .shaping
            .as_ref()
            .map(|phi| batches.iter().map(|b| phi.shape(b, self.cfg.shaping.alpha)).collect());
        let vime_start = Instant::now();
        let mut vime_stats = None;
        if let Some(vime) = self.vime.as_mut().filter(|v| v.is_trained()) {
            // VIME's bonus is computed with the model as it was before this batch trains it.
            let mut gains: Vec<Vec<f32>> = batches.iter().map(|b| vime.info_gains(b)).collect();
            let kl_mean = mean_of(&gains);
            let kl_median = vime.normalise(&mut gains);
            let rewards =
                shaped.get_or_insert_with(|| batches.iter().map(|b| b.rewards().to_vec()).collect());
            for (r, g) in rewards.iter_mut().zip(&gains) {
                r.iter_mut().zip(g).for_each(|(r, g)| *r += g);
            }
            let bonus_mean = mean_of(&gains);
            vime_stats = Some(VimeStats { kl_mean, kl_median, bonus_mean, ..Default::default() });
        }
        let mut vime_ms = vime_start.elapsed().as_secs_f64() * 1e3;
        for (bi, b) in batches.iter().enumerate() {
            let (k, n) = (b.layout.steps(), b.layout.n_traj);
            gae(
                shaped.as_ref().map_or(b.rewards(), |s| &s[bi]),
                &values[a..a + k],
                &last_values[l..l + n],
                self.cfg.gamma,
                self.cfg.lambda,
                &mut self.advantages[a..a + k],
                &mut self.returns[a..a + k],
            );
            a += k;
            l += n;
        }
        normalize(&mut self.advantages);

        let lags: Vec<u64> = batches.iter().map(|b| self.version.saturating_sub(b.policy_version)).collect();
        let lag = Lag {
            min: *lags.iter().min().unwrap(),
            mean: lags.iter().sum::<u64>() as f32 / lags.len() as f32,
            max: *lags.iter().max().unwrap(),
        };
        let ad = self.policy.act_dim;
        let batch = PolicyBatch {
            inputs: &inputs,
            actions: Parts::new(batches.iter().map(|b| b.actions()).collect(), ad),
            advantages: &self.advantages,
            behaviour_log_prob: (lag.max > 0)
                .then(|| Parts::new(batches.iter().map(|b| b.log_prob()).collect(), 1)),
        };
        let trpo = self.trpo.step(&self.policy, &mut self.params, &batch, &self.cfg.trpo);
        let value_loss = self.value.fit(&inputs, &self.returns, &mut self.rng);
        if let Some(vime) = &mut self.vime {
            let t = Instant::now();
            batches.iter().for_each(|b| vime.observe(b));
            let model_mse = vime.train();
            vime_ms += t.elapsed().as_secs_f64() * 1e3;
            let stats = vime_stats.get_or_insert_with(VimeStats::default);
            stats.model_mse = model_mse;
            stats.ms = vime_ms;
        }

        let trajectories: usize = batches.iter().map(|b| b.layout.n_traj).sum();
        let reward_sum: f64 = batches.iter().flat_map(|b| b.rewards()).map(|&r| r as f64).sum();
        let reached: usize =
            batches.iter().map(|b| (0..b.layout.n_traj).filter(|&i| b.reached(i)).count()).sum();
        self.version += 1;
        self.env_steps += rows as u64;
        UpdateReport {
            iteration: self.version,
            env_steps: self.env_steps,
            return_mean: (reward_sum / trajectories as f64) as f32,
            success_rate: (self.spec.goal_dim > 0).then(|| reached as f32 / trajectories as f32),
            trajectories,
            lag,
            trpo,
            value_loss,
            update_ms: start.elapsed().as_secs_f64() * 1e3,
            shaped_with: self.shaping.as_ref().map(|p| p.version),
            vime: vime_stats,
        }
    }
}

/// Random stream of VIME's model, apart from the learner's others.
const VIME_STREAM: u64 = 0x71e;

/// Mean over every value of every batch.
fn mean_of(values: &[Vec<f32>]) -> f32 {
    let n: usize = values.iter().map(Vec::len).sum();
    values.iter().flatten().map(|&v| v as f64).sum::<f64>() as f32 / n.max(1) as f32
}

/// What one deterministic evaluation measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// Mean return over the uniform episodes.
    pub return_mean: f32,
    /// Success rate over the uniform episodes (None without goals).
    pub success_rate: Option<f32>,
    /// Success rate over the fixed blocked pairs (None without walls or when switched off).
    pub blocked_success_rate: Option<f32>,
    /// Mean distance ‖CoM(s_T) − CoM(g)‖ at the end of the uniform episodes, in metres (None for
    /// environments without a centre-of-mass position): how close a policy that misses gets.
    pub final_distance: Option<f32>,
    /// For tasks with a region to stay out of: the fraction of episodes that reached the goal
    /// without ever entering it (reach-while-avoid's "reached without entering the disc").
    pub clean_success_rate: Option<f32>,
    /// Success rate over uniform episodes with actions sampled from the policy (its training
    /// noise) instead of its mean (None without goals or when not measured).
    pub sampled_success_rate: Option<f32>,
}

/// Deterministic-policy evaluation on its own environments (seeded apart from training): fresh
/// uniform episodes, and a fixed set of start/goal pairs that a wall blocks
/// (`eval_blocked_episodes`), where a GCP that does not go around walls fails.
pub struct Evaluator {
    /// The evaluation environments (their random streams are checkpointed).
    pub envs: EnvBatch,
    /// Noise stream (unused by the mean action, kept so the collect code is shared).
    pub rng: Rng,
    /// Environments on the fixed blocked pairs, when the environment has walls.
    blocked: Option<EnvBatch>,
    work: CollectWork,
    buf: Vec<f32>,
}

/// Seed offset of evaluation environments, so they never replay training episodes.
const EVAL_SEED_SALT: u64 = 0x5eed_e7a1;

/// The task evaluation measures: the run's environment with uniform goals, whatever curriculum
/// trains (`blocked_goal_fraction` removed).
pub fn eval_env_config(cfg: &TrainConfig) -> EnvConfig {
    EnvConfig { blocked_goal_fraction: None, ..cfg.env_config.clone() }
}

/// `n` evaluation environments of `cfg`'s task and their noise stream, seeded from `seed` apart
/// from training; with `seed = cfg.seed` they are the [`Evaluator`]'s (what `arcrl render` draws).
pub fn evaluation_envs(cfg: &TrainConfig, seed: u64, n: usize) -> anyhow::Result<(EnvBatch, Rng)> {
    let env_config = eval_env_config(cfg);
    let envs = EnvBatch::new(n.max(1), seed ^ EVAL_SEED_SALT, || make_env(&cfg.env, &env_config))?;
    Ok((envs, Rng::stream(seed ^ EVAL_SEED_SALT, u64::MAX)))
}

impl Evaluator {
    /// `episodes` environments of the run's preset, plus `cfg.eval_blocked_episodes` on blocked pairs.
    pub fn new(cfg: &TrainConfig, episodes: usize) -> anyhow::Result<Self> {
        let (envs, rng) = evaluation_envs(cfg, cfg.seed, episodes)?;
        let env_config = eval_env_config(cfg);
        let make = || make_env(&cfg.env, &env_config);
        let blocked = match blocked_pairs(cfg, cfg.eval_blocked_episodes)? {
            Some((starts, goals)) => {
                let mut batch = EnvBatch::new(cfg.eval_blocked_episodes, 0, make)?;
                batch.fix_episodes(&starts, &goals)?;
                Some(batch)
            }
            None => None,
        };
        Ok(Self { envs, rng, blocked, work: CollectWork::default(), buf: vec![] })
    }

    /// Mean return and success rates of the mean action over fresh and blocked episodes, and the
    /// success rate of sampled actions over as many fresh ones, the policy seeing each step
    /// through `inputs`.
    pub fn evaluate(
        &mut self,
        policy: &Policy,
        params: &[f32],
        inputs: InputMap,
    ) -> anyhow::Result<Evaluation> {
        let mut episodes = |envs: &mut EnvBatch, deterministic: bool| {
            let layout = RolloutLayout::for_spec(envs.spec(), envs.len());
            self.buf.resize(layout.len(), 0.0);
            collect(
                envs,
                policy,
                params,
                inputs,
                deterministic,
                &mut self.rng,
                &mut self.work,
                &mut self.buf,
            )?;
            episode_stats(envs, layout, &self.buf)
        };
        let uniform = episodes(&mut self.envs, true)?;
        let blocked_success_rate = match &mut self.blocked {
            Some(b) => episodes(b, true)?.success,
            None => None,
        };
        let sampled_success_rate =
            if uniform.success.is_some() { episodes(&mut self.envs, false)?.success } else { None };
        Ok(Evaluation {
            return_mean: uniform.return_mean,
            success_rate: uniform.success,
            blocked_success_rate,
            final_distance: uniform.final_distance,
            clean_success_rate: uniform.clean_success,
            sampled_success_rate,
        })
    }
}

/// What one set of deterministic episodes measured.
struct EpisodeStats {
    return_mean: f32,
    success: Option<f32>,
    final_distance: Option<f32>,
    clean_success: Option<f32>,
}

/// What the episodes `buf` holds (one in each of `envs`, laid out as `layout`) measured.
fn episode_stats(envs: &mut EnvBatch, layout: RolloutLayout, buf: &[f32]) -> anyhow::Result<EpisodeStats> {
    let n = layout.n_traj;
    let view = RolloutView::new(layout, 0, buf).map_err(anyhow::Error::msg)?;
    let return_mean = view.rewards().iter().sum::<f32>() / n as f32;
    let has_goal = layout.goal_dim > 0;
    let success = has_goal.then(|| (0..n).filter(|&i| view.reached(i)).count() as f32 / n as f32);
    let com = envs.env_mut(0).com_dims().filter(|_| has_goal);
    let final_distance = com.map(|[x, y]| {
        let (last, goals, sd) = (view.states_at(layout.n_steps), view.goals(), layout.state_dim);
        let gd = layout.goal_dim;
        let total: f32 = (0..n)
            .map(|i| {
                let (s, g) = (&last[i * sd..(i + 1) * sd], &goals[i * gd..(i + 1) * gd]);
                ((s[x] - g[x]).powi(2) + (s[y] - g[y]).powi(2)).sqrt()
            })
            .sum();
        total / n as f32
    });
    let env = envs.env_mut(0);
    let sd = layout.state_dim;
    let clean_success = env.forbidden(&view.states_at(0)[..sd]).map(|_| {
        let clean = (0..n).filter(|&i| {
            let entered = (0..=layout.n_steps)
                .any(|t| env.forbidden(&view.states_at(t)[i * sd..(i + 1) * sd]) == Some(true));
            view.reached(i) && !entered
        });
        clean.count() as f32 / n as f32
    });
    Ok(EpisodeStats { return_mean, success, final_distance, clean_success })
}

/// `n` start/goal pairs whose detour ratio is at least [`BLOCKED_DETOUR`], drawn from the
/// environment's own start and goal distributions with a fixed seed (the same pairs at every
/// evaluation, so curves compare like with like); None when the environment has no walls.
pub fn blocked_pairs(cfg: &TrainConfig, n: usize) -> anyhow::Result<Option<(Vec<f32>, Vec<f32>)>> {
    let mut env = make_env(&cfg.env, &eval_env_config(cfg))?;
    let spec = env.spec().clone();
    if n == 0 || spec.goal_dim == 0 {
        return Ok(None);
    }
    let (mut s, mut g) = (vec![0.0; spec.state_dim], vec![0.0; spec.goal_dim]);
    let mut rng = Rng::stream(cfg.seed ^ EVAL_SEED_SALT, 0xb10c);
    let (mut starts, mut goals) = (vec![], vec![]);
    for _ in 0..n * 1000 {
        env.reset(&mut rng, &mut s);
        env.sample_goal(&mut rng, &mut g);
        match env.detour_ratio(&s, &g) {
            None => return Ok(None),
            Some(r) if r >= BLOCKED_DETOUR => {
                starts.extend_from_slice(&s);
                goals.extend_from_slice(&g);
                if starts.len() == n * spec.state_dim {
                    return Ok(Some((starts, goals)));
                }
            }
            Some(_) => {}
        }
    }
    Ok(None) // walls that almost never block: nothing to report
}

/// The φ a learner shapes its rewards with: r_t − α ‖φ(s_{t+1}) − φ(g)‖.
pub struct PhiSnapshot {
    /// φ's network.
    pub net: Mlp,
    /// φ's parameters.
    pub params: Vec<f32>,
    /// φ's version.
    pub version: u64,
}

impl PhiSnapshot {
    /// The hand-specified shaping of the paper's §6.5: φ(s) = (x, y) of the centre of mass, a
    /// linear map picking the state coordinates `dims` (version 0: it never changes).
    pub fn centre_of_mass(state_dim: usize, dims: [usize; 2]) -> Self {
        let net = Mlp::new(&[state_dim, 2], arcrl_shared::nn::Activation::Relu);
        // One linear layer: a row-major state_dim × 2 weight matrix, then 2 zero biases.
        let mut params = vec![0.0; state_dim * 2 + 2];
        params[dims[0] * 2] = 1.0;
        params[dims[1] * 2 + 1] = 1.0;
        Self { net, params, version: 0 }
    }

    /// The shaped rewards of `batch` (`T × n`), its sparse rewards left untouched in place.
    pub fn shape(&self, batch: &RolloutView, alpha: f32) -> Vec<f32> {
        let l = batch.layout;
        let (n, sd, k) = (l.n_traj, l.state_dim, self.net.output_dim());
        let mut work = MlpWork::default();
        // s_1 … s_T follow s_0 contiguously (time-major layout).
        let next = &batch.states()[n * sd..];
        let mut z = vec![0.0; l.n_steps * n * k];
        self.net.forward(&self.params, next, l.n_steps * n, &mut work, &mut z);
        let mut zg = vec![0.0; n * k];
        self.net.forward(&self.params, batch.goals(), n, &mut work, &mut zg);
        let mut r = batch.rewards().to_vec();
        for (row, r) in r.iter_mut().enumerate() {
            let i = row % n;
            let d: f32 = z[row * k..(row + 1) * k]
                .iter()
                .zip(&zg[i * k..(i + 1) * k])
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            *r -= alpha * d.sqrt();
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_of_mass_shaping_reads_the_position_coordinates() {
        // A wheeled-car state: x, y, cos θ, sin θ, speed, yaw rate.
        let com = PhiSnapshot::centre_of_mass(6, [0, 1]);
        let states = [1.5, -2.0, 0.6, 0.8, 3.0, -1.0, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0];
        let mut z = [0.0; 4];
        com.net.forward(&com.params, &states, 2, &mut MlpWork::default(), &mut z);
        assert_eq!(z, [1.5, -2.0, 0.0, 0.25]);
    }
}
