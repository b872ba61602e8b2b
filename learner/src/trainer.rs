//! The in-process trainer: environments stepped in the learner itself, no other process.
//!
//! It is the reference the multi-process pipeline is compared with, and the quickest way to try a
//! preset (`arcrl train <preset>`). One iteration: roll out `trajectories_per_iteration` whole
//! episodes in lockstep (one batched policy forward per step), GAE with a bootstrapped time limit,
//! one TRPO step, one value fit, metrics.

use crate::config::TrainConfig;
use crate::gae::{gae, normalize};
use crate::trpo::{PolicyBatch, Trpo, TrpoStats};
use crate::value::ValueFunction;
use arcrl_shared::env::{make_env, EnvBatch, EnvSpec};
use arcrl_shared::metrics::MetricsWriter;
use arcrl_shared::nn::{GaussianPolicy, MlpWork};
use arcrl_shared::rng::Rng;
use serde_json::json;
use std::path::Path;
use std::time::Instant;

/// Trajectories of one iteration, flat, trajectory after trajectory.
#[derive(Default)]
pub struct Rollouts {
    /// concat(s_t, g), `n × T × input_dim`.
    pub inputs: Vec<f32>,
    /// concat(s_T, g) after the last step, `n × input_dim` (bootstrap).
    pub last_inputs: Vec<f32>,
    /// Sampled actions, `n × T × act_dim`.
    pub actions: Vec<f32>,
    /// Rewards, `n × T`.
    pub rewards: Vec<f32>,
    /// Per trajectory: whether the goal was reached at any step.
    pub reached: Vec<bool>,
}

/// One iteration's summary.
#[derive(Debug, Clone)]
pub struct IterationReport {
    /// 1-based iteration.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Mean undiscounted return per trajectory.
    pub return_mean: f32,
    /// Fraction of training trajectories that reached their goal (None without goals).
    pub success_rate: Option<f32>,
    /// Deterministic-policy evaluation, when run this iteration.
    pub eval: Option<(f32, Option<f32>)>,
    /// The TRPO step.
    pub trpo: TrpoStats,
}

/// Policy, value function, environments and buffers of an in-process run.
pub struct Trainer {
    /// The run's configuration.
    pub cfg: TrainConfig,
    /// Environment facts.
    pub spec: EnvSpec,
    /// Policy shape.
    pub policy: GaussianPolicy,
    /// Policy parameters.
    pub params: Vec<f32>,
    /// Value baseline.
    pub value: ValueFunction,
    envs: EnvBatch,
    rng: Rng,
    trpo: Trpo,
    work: MlpWork,
    /// Completed iterations.
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: u64,
}

fn write_inputs(spec: &EnvSpec, states: &[f32], goals: &[f32], out: &mut [f32]) {
    let (sd, gd) = (spec.state_dim, spec.goal_dim);
    for (i, row) in out.chunks_mut(sd + gd).enumerate() {
        row[..sd].copy_from_slice(&states[i * sd..(i + 1) * sd]);
        row[sd..].copy_from_slice(&goals[i * gd..(i + 1) * gd]);
    }
}

impl Trainer {
    /// Builds everything from a validated config.
    pub fn new(cfg: TrainConfig) -> anyhow::Result<Self> {
        let probe = make_env(&cfg.env, &cfg.env_config)?;
        let spec = probe.spec().clone();
        let n = cfg.trajectories_per_iteration;
        let envs = EnvBatch::new(n, cfg.seed, || make_env(&cfg.env, &cfg.env_config))?;
        let mut rng = Rng::stream(cfg.seed, u64::MAX);
        let policy = GaussianPolicy::new(spec.state_dim + spec.goal_dim, spec.action_dim, &cfg.policy_hidden);
        let params = policy.init(&mut rng);
        let value = ValueFunction::new(policy.input_dim(), &cfg.value, &mut rng);
        Ok(Self {
            cfg,
            spec,
            policy,
            params,
            value,
            envs,
            rng,
            trpo: Trpo::default(),
            work: MlpWork::default(),
            iteration: 0,
            env_steps: 0,
        })
    }

    /// Rolls out one episode per environment; `deterministic` uses the mean action.
    pub fn rollout(&mut self, deterministic: bool, out: &mut Rollouts) -> anyhow::Result<()> {
        let (n, h) = (self.envs.len(), self.spec.horizon);
        let (sd, gd, ad) = (self.spec.state_dim, self.spec.goal_dim, self.spec.action_dim);
        let din = sd + gd;
        let mut states = vec![0.0; n * sd];
        let mut goals = vec![0.0; n * gd];
        let (mut rewards, mut ok) = (vec![0.0; n], vec![0.0; n]);
        let mut x = vec![0.0; n * din];
        let mut mean = vec![0.0; n * ad];
        let mut act = vec![0.0; n * ad];
        out.inputs.resize(n * h * din, 0.0);
        out.actions.resize(n * h * ad, 0.0);
        out.rewards.resize(n * h, 0.0);
        out.last_inputs.resize(n * din, 0.0);
        out.reached.clear();
        out.reached.resize(n, false);
        self.envs.reset_all(&mut states, &mut goals);
        for t in 0..h {
            write_inputs(&self.spec, &states, &goals, &mut x);
            self.policy.forward(&self.params, &x, n, &mut self.work, &mut mean);
            if deterministic {
                act.copy_from_slice(&mean);
            } else {
                self.policy.sample(&self.params, &mean, &mut self.rng, &mut act);
            }
            let mut next = vec![0.0; n * sd];
            self.envs.step_all(&act, &goals, &mut next, &mut rewards, &mut ok)?;
            for i in 0..n {
                let k = i * h + t;
                out.inputs[k * din..(k + 1) * din].copy_from_slice(&x[i * din..(i + 1) * din]);
                out.actions[k * ad..(k + 1) * ad].copy_from_slice(&act[i * ad..(i + 1) * ad]);
                out.rewards[k] = rewards[i];
                out.reached[i] |= ok[i] > 0.5;
            }
            states = next;
        }
        write_inputs(&self.spec, &states, &goals, &mut out.last_inputs);
        Ok(())
    }

    fn summarize(&self, r: &Rollouts) -> (f32, Option<f32>) {
        let n = r.reached.len();
        let ret = r.rewards.iter().sum::<f32>() / n as f32;
        let succ =
            (self.spec.goal_dim > 0).then(|| r.reached.iter().filter(|&&b| b).count() as f32 / n as f32);
        (ret, succ)
    }

    /// Mean return and success rate of the deterministic policy over `eval_episodes` episodes.
    pub fn evaluate(&mut self) -> anyhow::Result<(f32, Option<f32>)> {
        let mut r = Rollouts::default();
        let rounds = self.cfg.eval_episodes.div_ceil(self.envs.len()).max(1);
        let (mut ret, mut succ, mut k) = (0.0, 0.0, 0.0);
        for _ in 0..rounds {
            self.rollout(true, &mut r)?;
            let (a, b) = self.summarize(&r);
            ret += a;
            succ += b.unwrap_or(0.0);
            k += 1.0;
        }
        Ok((ret / k, (self.spec.goal_dim > 0).then_some(succ / k)))
    }

    /// One full iteration: rollouts, GAE, TRPO step, value fit, optional evaluation.
    pub fn iterate(&mut self) -> anyhow::Result<IterationReport> {
        let mut r = Rollouts::default();
        self.rollout(false, &mut r)?;
        let (n, h) = (self.envs.len(), self.spec.horizon);
        self.env_steps += (n * h) as u64;
        let din = self.policy.input_dim();
        let values = self.value.predict(&r.inputs, n * h);
        let last_values = self.value.predict(&r.last_inputs, n);
        let (mut adv, ret) = gae(&r.rewards, &values, &last_values, h, self.cfg.gamma, self.cfg.lambda);
        normalize(&mut adv);
        let batch = PolicyBatch { inputs: &r.inputs, actions: &r.actions, advantages: &adv, rows: n * h };
        let stats = self.trpo.step(&self.policy, &mut self.params, &batch, &self.cfg.trpo);
        debug_assert_eq!(r.inputs.len(), n * h * din);
        self.value.fit(&r.inputs, &ret, &mut self.rng);
        self.iteration += 1;
        let (return_mean, success_rate) = self.summarize(&r);
        let eval = if self.cfg.eval_every > 0
            && (self.iteration.is_multiple_of(self.cfg.eval_every) || self.iteration == self.cfg.iterations)
        {
            Some(self.evaluate()?)
        } else {
            None
        };
        Ok(IterationReport {
            iteration: self.iteration,
            env_steps: self.env_steps,
            return_mean,
            success_rate,
            eval,
            trpo: stats,
        })
    }

    /// Runs every iteration, writing `metrics.jsonl` (and the resolved config and final policy)
    /// into `run_dir`; `progress` is called after each iteration.
    pub fn run(&mut self, run_dir: &Path, mut progress: impl FnMut(&IterationReport)) -> anyhow::Result<()> {
        std::fs::create_dir_all(run_dir.join("checkpoints"))?;
        std::fs::write(run_dir.join("config.toml"), toml::to_string(&self.cfg)?)?;
        let mut metrics = MetricsWriter::open(run_dir, "learner")?;
        let start = Instant::now();
        while self.iteration < self.cfg.iterations {
            let t = Instant::now();
            let rep = self.iterate()?;
            let mut f = json!({
                "iteration": rep.iteration, "env_steps": rep.env_steps, "return_mean": rep.return_mean,
                "kl": rep.trpo.kl, "entropy": rep.trpo.entropy, "accepted": rep.trpo.accepted,
                "backtracks": rep.trpo.backtracks, "iteration_ms": t.elapsed().as_secs_f64() * 1e3,
                "elapsed_s": start.elapsed().as_secs_f64(),
            });
            let obj = f.as_object_mut().unwrap();
            if let Some(s) = rep.success_rate {
                obj.insert("success_rate".into(), s.into());
            }
            if let Some((er, es)) = rep.eval {
                obj.insert("eval_return_mean".into(), er.into());
                if let Some(es) = es {
                    obj.insert("eval_success_rate".into(), es.into());
                }
            }
            metrics.write("iteration", rep.iteration as u64, obj.clone())?;
            progress(&rep);
        }
        arcrl_shared::nn::checkpoint::save_policy(
            &run_dir.join("checkpoints/policy.safetensors"),
            &self.policy,
            &self.params,
            self.iteration as u64,
        )?;
        Ok(())
    }
}
