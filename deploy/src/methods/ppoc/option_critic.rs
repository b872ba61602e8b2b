//! Option-critic for continuous actions (PPOC, Klissarov et al. 2017, "Learnings Options
//! End-to-End for Continuous Action Tasks"), the paper's hierarchical comparison (§6.7:
//! option-critic "fails to make progress").
//!
//! K options, each an intra-option Gaussian policy π_ω(a|s) (one tanh MLP with a mean head per
//! option, a learned state-independent log σ per option and action coordinate), a termination
//! function β_ω(s) (sigmoid), a stochastic policy over options π_Ω(ω|s) (softmax: PPOC's
//! replacement for option-critic's ε-greedy over Q_Ω) and a critic Q_Ω(s, ω). On arrival in s the
//! running option ω terminates with probability β_ω(s); then (and at the start of an episode) a
//! new option is drawn from π_Ω(·|s); the action is drawn from π_ω(·|s).
//!
//! Updates, every iteration on the episodes just collected, `epochs` passes of `minibatches`
//! shuffled minibatches (PPO):
//! - intra-option policies: PPO's clipped surrogate with the advantage of a_t in the chain of
//!   (s_t, ω_t): GAE(λ) with baseline Q_Ω(s_t, ω_t), bootstrapped from Q_Ω(s_{t+1}, ω_{t+1})
//!   (as PPOC does), and from U(s_T, ω) = (1 − β_ω(s_T)) Q_Ω(s_T, ω) + β_ω(s_T) V_Ω(s_T) where the
//!   episode is cut by the horizon;
//! - the policy over options: the clipped surrogate at the steps where it chose, with advantage
//!   G^λ_t − V_Ω(s_t), V_Ω = Σ_ω π_Ω(ω|s) Q_Ω(s, ω), plus an entropy bonus;
//! - the terminations: option-critic's termination gradient, descending
//!   β_ω(s')·(Q_Ω(s', ω) − V_Ω(s') + ξ) at every arrival s' with option ω running (ξ the
//!   deliberation cost, Harb et al. 2018), with the critic's values at collection;
//! - the critic: regression of Q_Ω(s_t, ω_t) on the λ-return G^λ_t = A_t + Q_Ω(s_t, ω_t).
//!
//! The four are separate networks with their own Adam (PPOC shares one body between the critic
//! and β and one between π_ω and π_Ω, with the gradients of β and π_Ω stopped at the body: the
//! same updates on fewer weights).

pub use arcrl_shared::config::PpocConfig;
use arcrl_shared::env::{EnvBatch, EnvError};
use arcrl_shared::nn::categorical;
use arcrl_shared::nn::{Activation, Adam, InferScratch, Mlp, MlpWork};
use arcrl_shared::rng::Rng;

/// No option running yet (the first step of an episode).
const NONE: u32 = u32::MAX;

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The four networks' outputs for a block of rows.
#[derive(Default, Clone)]
struct Heads {
    /// `rows × K × action_dim`: every option's mean action.
    mean: Vec<f32>,
    /// `rows × K`: π_Ω's logits.
    logits: Vec<f32>,
    /// `rows × K`: Q_Ω(s, ·).
    q: Vec<f32>,
    /// `rows × K`: β(s, ·) (after the sigmoid).
    beta: Vec<f32>,
}

/// Reusable buffers of the per-step forward passes.
#[derive(Default, Clone)]
struct InferWork {
    heads: Heads,
    scratch: [InferScratch; 4],
    probs: Vec<f32>,
}

/// One network and its optimiser.
#[derive(Debug, Clone)]
struct Net {
    mlp: Mlp,
    params: Vec<f32>,
    adam: Adam,
}

impl Net {
    fn new(sizes: &[usize], out_scale: f32, lr: f32, rng: &mut Rng) -> Self {
        let mlp = Mlp::new(sizes, Activation::Tanh);
        let params = mlp.init(rng, out_scale);
        let adam = Adam::new(params.len(), lr);
        Self { mlp, params, adam }
    }
}

/// The PPOC agent: intra-option policies (with their log σ), policy over options, critic and
/// terminations, each with its own Adam.
#[derive(Debug, Clone)]
pub struct Ppoc {
    cfg: PpocConfig,
    input_dim: usize,
    action_dim: usize,
    actor: Net,
    /// `K × action_dim` log σ, optimised with the actor's means (their own Adam state).
    log_std: Vec<f32>,
    log_std_adam: Adam,
    over: Net,
    critic: Net,
    term: Net,
}

/// What a batch of episodes held, per step of every environment (row `t · n + i`: step `t` of
/// environment `i`), and per environment at its last state.
#[derive(Debug, Clone, Default)]
pub struct Rollout {
    /// Environments (episodes).
    pub n: usize,
    /// Steps per episode.
    pub horizon: usize,
    /// Policy inputs (state, then goal when the task has one), `(T + 1) · n` rows.
    pub inputs: Vec<f32>,
    /// Option ω_t acting at each step.
    pub options: Vec<u32>,
    /// Option running on arrival at s_t (`NONE` on the first step).
    prev: Vec<u32>,
    /// Whether π_Ω chose ω_t at s_t (the first step, or the previous option terminated).
    pub chose: Vec<bool>,
    /// Actions as sampled (before the environment clips them).
    pub actions: Vec<f32>,
    /// Task rewards.
    pub rewards: Vec<f32>,
    /// Environments' success flags.
    pub successes: Vec<f32>,
    /// log π_ω(a_t|s_t) at collection.
    logp: Vec<f32>,
    /// log π_Ω(ω_t|s_t) at collection (meaningful where `chose`).
    logp_option: Vec<f32>,
    /// Q_Ω(s_t, ·) at collection, `(T + 1) · n · K`.
    q: Vec<f32>,
    /// β(s_t, ·) at collection, `(T + 1) · n · K`.
    beta: Vec<f32>,
    /// π_Ω(·|s_t) at collection, `(T + 1) · n · K`.
    pi: Vec<f32>,
}

impl Rollout {
    /// Mean return per episode.
    pub fn return_mean(&self) -> f32 {
        self.rewards.iter().sum::<f32>() / self.n.max(1) as f32
    }

    /// The fraction of episodes with a success at some step.
    pub fn success_rate(&self) -> f32 {
        let hit = (0..self.n).filter(|&i| (0..self.horizon).any(|t| self.successes[t * self.n + i] > 0.5));
        hit.count() as f32 / self.n.max(1) as f32
    }

    /// Mean number of option terminations per episode (choices after the first step).
    pub fn switches_per_episode(&self) -> f32 {
        let after_first = self.chose.iter().skip(self.n).filter(|&&c| c).count();
        after_first as f32 / self.n.max(1) as f32
    }

    /// Mean β of the running option on arrival (steps 1 … T − 1).
    pub fn beta_mean(&self, options: usize) -> f32 {
        let rows = self.n * self.horizon.saturating_sub(1);
        if rows == 0 {
            return f32::NAN;
        }
        let sum: f32 =
            (self.n..self.n * self.horizon).map(|r| self.beta[r * options + self.prev[r] as usize]).sum();
        sum / rows as f32
    }

    /// How many steps each option acted, over the batch.
    pub fn option_counts(&self, options: usize) -> Vec<usize> {
        let mut c = vec![0; options];
        self.options.iter().for_each(|&o| c[o as usize] += 1);
        c
    }
}

/// The training targets of a [`Rollout`], per step row.
#[derive(Debug, Clone, Default)]
pub struct Targets {
    /// GAE advantage of a_t for the intra-option policy (baseline Q_Ω(s_t, ω_t)).
    pub adv: Vec<f32>,
    /// λ-return G^λ_t, the critic's target for Q_Ω(s_t, ω_t).
    pub ret: Vec<f32>,
    /// G^λ_t − V_Ω(s_t): the advantage of choosing ω_t (used where π_Ω chose).
    pub adv_option: Vec<f32>,
    /// Q_Ω(s_t, ω_{t−1}) − V_Ω(s_t) + ξ: the termination advantage on arrival (steps t ≥ 1).
    pub adv_term: Vec<f32>,
}

/// The data of one update: step rows with their inputs, choices and targets.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Policy inputs, one row per step.
    pub inputs: Vec<f32>,
    /// Acting option.
    pub options: Vec<u32>,
    /// Option running on arrival (`NONE` on the first step).
    pub prev: Vec<u32>,
    /// Whether π_Ω chose at this step.
    pub chose: Vec<bool>,
    /// Actions.
    pub actions: Vec<f32>,
    /// log π_ω(a|s) at collection.
    pub logp: Vec<f32>,
    /// log π_Ω(ω|s) at collection.
    pub logp_option: Vec<f32>,
    /// The targets.
    pub targets: Targets,
}

impl Batch {
    /// Step rows.
    pub fn len(&self) -> usize {
        self.options.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.options.is_empty()
    }
}

/// The four losses of a minibatch (what [`Ppoc::losses`] descends).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Losses {
    /// Clipped surrogate of the intra-option policies (negated, to minimise).
    pub actor: f32,
    /// Clipped surrogate of π_Ω minus its entropy bonus, over the rows where it chose.
    pub over: f32,
    /// ½ mean squared error of Q_Ω(s, ω) against the λ-return.
    pub critic: f32,
    /// Mean β_ω(s')·(termination advantage) over the arrivals.
    pub term: f32,
    /// Mean log π_old − log π_new of the actions (an estimate of the KL moved).
    pub approx_kl: f32,
    /// Fraction of intra-option rows whose ratio is clipped.
    pub clip_fraction: f32,
    /// Mean entropy of π_Ω over the rows where it chose.
    pub option_entropy: f32,
}

/// Gradients of [`Losses`], one per network (the actor's is its MLP's then log σ's).
#[derive(Debug, Clone, Default)]
pub struct Grads {
    /// ∂ actor loss / ∂ (actor MLP parameters).
    pub actor: Vec<f32>,
    /// ∂ actor loss / ∂ log σ.
    pub log_std: Vec<f32>,
    /// ∂ over loss / ∂ (π_Ω parameters).
    pub over: Vec<f32>,
    /// ∂ critic loss / ∂ (critic parameters).
    pub critic: Vec<f32>,
    /// ∂ termination loss / ∂ (β parameters).
    pub term: Vec<f32>,
}

/// Reusable buffers of [`Ppoc::losses`].
#[derive(Default)]
pub struct LossWork {
    works: [MlpWork; 4],
    x: Vec<f32>,
    out: Vec<f32>,
    grad_out: Vec<f32>,
    rows: Vec<usize>,
    tmp: Vec<f32>,
}

/// Statistics of one [`Ppoc::update`] (means over its minibatches).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    /// Mean losses over the last epoch's minibatches.
    pub losses: Losses,
    /// Adam steps taken per network.
    pub steps: usize,
}

/// Mean and standard deviation of `x` at `rows` (for per-minibatch advantage normalisation).
fn mean_std(x: &[f32], rows: &[usize]) -> (f32, f32) {
    if rows.is_empty() {
        return (0.0, 1.0);
    }
    let n = rows.len() as f64;
    let mean = rows.iter().map(|&r| x[r] as f64).sum::<f64>() / n;
    let var = rows.iter().map(|&r| (x[r] as f64 - mean).powi(2)).sum::<f64>() / n;
    (mean as f32, var.sqrt() as f32)
}

/// ∂/∂(log π_new) of −min(r·A, clip(r)·A) at ratio `r` (0 where the clipped branch is taken).
fn surrogate_grad(r: f32, a: f32, clip: f32) -> f32 {
    let active = if a >= 0.0 { r < 1.0 + clip } else { r > 1.0 - clip };
    if active {
        -r * a
    } else {
        0.0
    }
}

/// −min(r·A, clip(r, 1 − ε, 1 + ε)·A).
fn surrogate(r: f32, a: f32, clip: f32) -> f32 {
    -(r * a).min(r.clamp(1.0 - clip, 1.0 + clip) * a)
}

/// Scales `g` to global norm `max` when it is longer.
fn clip_norm(g: &mut [f32], max: f32) {
    let norm = g.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt() as f32;
    if norm > max && norm.is_finite() {
        let s = max / norm;
        g.iter_mut().for_each(|x| *x *= s);
    }
}

impl Ppoc {
    /// A fresh agent for inputs of `input_dim` and actions of `action_dim` (settings checked by
    /// [`PpocConfig::validate`]). Output layers start small (means and π_Ω near uniform, β near
    /// 0.5), as baselines and PPOC initialise them.
    pub fn new(cfg: &PpocConfig, input_dim: usize, action_dim: usize, rng: &mut Rng) -> Self {
        let k = cfg.options;
        let sizes = |out: usize| {
            let mut s = vec![input_dim];
            s.extend_from_slice(&cfg.hidden);
            s.push(out);
            s
        };
        let actor = Net::new(&sizes(k * action_dim), 0.01, cfg.lr, rng);
        let over = Net::new(&sizes(k), 0.01, cfg.lr, rng);
        let critic = Net::new(&sizes(k), 1.0, cfg.lr, rng);
        let term = Net::new(&sizes(k), 0.01, cfg.termination_lr, rng);
        Self {
            cfg: cfg.clone(),
            input_dim,
            action_dim,
            actor,
            log_std: vec![cfg.init_log_std; k * action_dim],
            log_std_adam: Adam::new(k * action_dim, cfg.lr),
            over,
            critic,
            term,
        }
    }

    /// Options.
    pub fn options(&self) -> usize {
        self.cfg.options
    }

    /// Every option's log σ (`K × action_dim`).
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The four networks' outputs on `inputs` (rows of `input_dim`), on the calling thread.
    fn heads(&self, inputs: &[f32], w: &mut InferWork) {
        let rows = inputs.len() / self.input_dim;
        let k = self.cfg.options;
        let h = &mut w.heads;
        h.mean.resize(rows * k * self.action_dim, 0.0);
        h.logits.resize(rows * k, 0.0);
        h.q.resize(rows * k, 0.0);
        h.beta.resize(rows * k, 0.0);
        let [s0, s1, s2, s3] = &mut w.scratch;
        self.actor.mlp.infer(&self.actor.params, inputs, &mut h.mean, s0);
        self.over.mlp.infer(&self.over.params, inputs, &mut h.logits, s1);
        self.critic.mlp.infer(&self.critic.params, inputs, &mut h.q, s2);
        self.term.mlp.infer(&self.term.params, inputs, &mut h.beta, s3);
        h.beta.iter_mut().for_each(|b| *b = sigmoid(*b));
    }

    /// Runs one episode in every environment of `envs` in lockstep. With `rng`, options,
    /// terminations and actions are sampled (training); without, the policy is deterministic
    /// (evaluation): the most probable option at each choice, termination when β > 0.5, the mean
    /// action.
    pub fn collect(&self, envs: &mut EnvBatch, mut rng: Option<&mut Rng>) -> Result<Rollout, EnvError> {
        let spec = envs.spec().clone();
        let (n, sd, gd, ad, t_max) =
            (envs.len(), spec.state_dim, spec.goal_dim, spec.action_dim, spec.horizon);
        let (k, id) = (self.cfg.options, self.input_dim);
        assert_eq!((sd + gd, ad), (id, self.action_dim), "the agent's widths and the task's");
        let mut r = Rollout {
            n,
            horizon: t_max,
            inputs: Vec::with_capacity((t_max + 1) * n * id),
            options: Vec::with_capacity(t_max * n),
            prev: Vec::with_capacity(t_max * n),
            chose: Vec::with_capacity(t_max * n),
            actions: Vec::with_capacity(t_max * n * ad),
            rewards: vec![0.0; t_max * n],
            successes: vec![0.0; t_max * n],
            logp: Vec::with_capacity(t_max * n),
            logp_option: Vec::with_capacity(t_max * n),
            q: Vec::with_capacity((t_max + 1) * n * k),
            beta: Vec::with_capacity((t_max + 1) * n * k),
            pi: Vec::with_capacity((t_max + 1) * n * k),
        };
        let (mut states, mut goals, mut next) = (vec![0.0; n * sd], vec![0.0; n * gd], vec![0.0; n * sd]);
        envs.reset_all(&mut states, &mut goals);
        let push_inputs = |r: &mut Rollout, states: &[f32]| {
            for i in 0..n {
                r.inputs.extend_from_slice(&states[i * sd..(i + 1) * sd]);
                r.inputs.extend_from_slice(&goals[i * gd..(i + 1) * gd]);
            }
        };
        let mut w = InferWork::default();
        let mut running = vec![NONE; n];
        let mut actions = vec![0.0; n * ad];
        for t in 0..=t_max {
            push_inputs(&mut r, &states);
            self.heads(&r.inputs[t * n * id..], &mut w);
            w.probs.resize(n * k, 0.0);
            for (p, l) in w.probs.chunks_exact_mut(k).zip(w.heads.logits.chunks_exact(k)) {
                categorical::softmax(l, p);
            }
            r.q.extend_from_slice(&w.heads.q);
            r.beta.extend_from_slice(&w.heads.beta);
            r.pi.extend_from_slice(&w.probs);
            if t == t_max {
                break;
            }
            for i in 0..n {
                let prev = running[i];
                let chose = prev == NONE || {
                    let b = w.heads.beta[i * k + prev as usize];
                    match rng.as_deref_mut() {
                        Some(rng) => rng.uniform() < b as f64,
                        None => b > 0.5,
                    }
                };
                let logits = &w.heads.logits[i * k..(i + 1) * k];
                let o = if !chose {
                    prev as usize
                } else {
                    match rng.as_deref_mut() {
                        Some(rng) => categorical::sample(logits, rng),
                        None => categorical::argmax(logits),
                    }
                };
                let mean = &w.heads.mean[(i * k + o) * ad..(i * k + o + 1) * ad];
                let log_std = &self.log_std[o * ad..(o + 1) * ad];
                let a = &mut actions[i * ad..(i + 1) * ad];
                for ((a, m), ls) in a.iter_mut().zip(mean).zip(log_std) {
                    let noise = rng.as_deref_mut().map_or(0.0, |rng| rng.normal());
                    *a = m + ls.exp() * noise;
                }
                r.logp.push(arcrl_shared::nn::gaussian::log_prob(a, mean, log_std));
                r.logp_option.push(categorical::log_prob(logits, o));
                r.options.push(o as u32);
                r.prev.push(prev);
                r.chose.push(chose);
                running[i] = o as u32;
            }
            r.actions.extend_from_slice(&actions);
            let (rw, ok) = (&mut r.rewards[t * n..(t + 1) * n], &mut r.successes[t * n..(t + 1) * n]);
            envs.step_all(&actions, &goals, &mut next, rw, ok)?;
            std::mem::swap(&mut states, &mut next);
        }
        Ok(r)
    }

    /// GAE(λ) advantages, λ-returns and the option and termination advantages of `r` (see the
    /// module's description), from the critic's values at collection.
    pub fn targets(&self, r: &Rollout) -> Targets {
        let (n, t_max, k) = (r.n, r.horizon, self.cfg.options);
        let (gamma, lambda, xi) = (self.cfg.gamma, self.cfg.lambda, self.cfg.deliberation_cost);
        let rows = n * t_max;
        let v = |row: usize| -> f32 {
            let (q, p) = (&r.q[row * k..(row + 1) * k], &r.pi[row * k..(row + 1) * k]);
            q.iter().zip(p).map(|(q, p)| q * p).sum()
        };
        let q = |row: usize, o: u32| r.q[row * k + o as usize];
        let mut t = Targets {
            adv: vec![0.0; rows],
            ret: vec![0.0; rows],
            adv_option: vec![0.0; rows],
            adv_term: vec![0.0; rows],
        };
        for i in 0..n {
            let mut gae = 0.0f32;
            for step in (0..t_max).rev() {
                let row = step * n + i;
                let o = r.options[row];
                let next_value = if step + 1 < t_max {
                    q(row + n, r.options[row + n])
                } else {
                    // The horizon cuts the episode: bootstrap from U(s_T, ω).
                    let last = t_max * n + i;
                    let b = r.beta[last * k + o as usize];
                    (1.0 - b) * q(last, o) + b * v(last)
                };
                let delta = r.rewards[row] + gamma * next_value - q(row, o);
                gae = delta + gamma * lambda * gae;
                t.adv[row] = gae;
                t.ret[row] = gae + q(row, o);
                t.adv_option[row] = t.ret[row] - v(row);
                if r.prev[row] != NONE {
                    t.adv_term[row] = q(row, r.prev[row]) - v(row) + xi;
                }
            }
        }
        t
    }

    /// The update data of `r`: its step rows (the last state dropped) and their targets.
    pub fn batch(&self, r: Rollout) -> Batch {
        let targets = self.targets(&r);
        let mut inputs = r.inputs;
        inputs.truncate(r.n * r.horizon * self.input_dim);
        Batch {
            inputs,
            options: r.options,
            prev: r.prev,
            chose: r.chose,
            actions: r.actions,
            logp: r.logp,
            logp_option: r.logp_option,
            targets,
        }
    }

    /// Gathers rows `rows` of `b`'s inputs into `x`.
    fn gather(&self, b: &Batch, rows: &[usize], x: &mut Vec<f32>) {
        let id = self.input_dim;
        x.clear();
        for &r in rows {
            x.extend_from_slice(&b.inputs[r * id..(r + 1) * id]);
        }
    }

    /// The four losses on rows `idx` of `b` (advantages normalised over the minibatch, as
    /// baselines' PPO does), their gradients written to `g`.
    pub fn losses(&self, b: &Batch, idx: &[usize], w: &mut LossWork, g: &mut Grads) -> Losses {
        let (k, ad, clip) = (self.cfg.options, self.action_dim, self.cfg.clip);
        let mut out = Losses::default();
        let LossWork { works, x, out: y, grad_out, rows, tmp } = w;
        let tg = &b.targets;

        // Intra-option policies, every row.
        g.actor.resize(self.actor.params.len(), 0.0);
        g.log_std.clear();
        g.log_std.resize(self.log_std.len(), 0.0);
        self.gather(b, idx, x);
        let m = idx.len();
        y.resize(m * k * ad, 0.0);
        self.actor.mlp.forward(&self.actor.params, x, m, &mut works[0], y);
        grad_out.clear();
        grad_out.resize(m * k * ad, 0.0);
        let (mean_a, std_a) = mean_std(&tg.adv, idx);
        let (mut clipped, mut kl) = (0usize, 0.0f32);
        for (j, &row) in idx.iter().enumerate() {
            let o = b.options[row] as usize;
            let mu = &y[(j * k + o) * ad..(j * k + o + 1) * ad];
            let ls = &self.log_std[o * ad..(o + 1) * ad];
            let a = &b.actions[row * ad..(row + 1) * ad];
            let logp = arcrl_shared::nn::gaussian::log_prob(a, mu, ls);
            let ratio = (logp - b.logp[row]).exp();
            let adv = (tg.adv[row] - mean_a) / (std_a + 1e-8);
            out.actor += surrogate(ratio, adv, clip) / m as f32;
            clipped += ((ratio - 1.0).abs() > clip) as usize;
            kl += (b.logp[row] - logp) / m as f32;
            let dlogp = surrogate_grad(ratio, adv, clip) / m as f32;
            let go = &mut grad_out[(j * k + o) * ad..(j * k + o + 1) * ad];
            let gl = &mut g.log_std[o * ad..(o + 1) * ad];
            for ((((go, gl), ls), a), mu) in go.iter_mut().zip(gl).zip(ls).zip(a).zip(mu) {
                // ∂ log N(a; μ, σ) / ∂μ = (a − μ)/σ², / ∂ log σ = (a − μ)²/σ² − 1.
                let inv_var = (-2.0 * ls).exp();
                let diff = a - mu;
                *go = dlogp * diff * inv_var;
                *gl += dlogp * (diff * diff * inv_var - 1.0);
            }
        }
        self.actor.mlp.backward(&self.actor.params, &mut works[0], grad_out, &mut g.actor, None);
        out.approx_kl = kl;
        out.clip_fraction = clipped as f32 / m.max(1) as f32;

        // Critic, every row: ½ (Q(s, ω) − G)².
        g.critic.resize(self.critic.params.len(), 0.0);
        y.resize(m * k, 0.0);
        self.critic.mlp.forward(&self.critic.params, x, m, &mut works[1], y);
        grad_out.clear();
        grad_out.resize(m * k, 0.0);
        for (j, &row) in idx.iter().enumerate() {
            let o = b.options[row] as usize;
            let err = y[j * k + o] - tg.ret[row];
            out.critic += 0.5 * err * err / m as f32;
            grad_out[j * k + o] = err / m as f32;
        }
        self.critic.mlp.backward(&self.critic.params, &mut works[1], grad_out, &mut g.critic, None);

        // Policy over options, where it chose.
        rows.clear();
        rows.extend(idx.iter().copied().filter(|&r| b.chose[r]));
        g.over.clear();
        g.over.resize(self.over.params.len(), 0.0);
        if !rows.is_empty() {
            let mc = rows.len();
            self.gather(b, rows, x);
            y.resize(mc * k, 0.0);
            self.over.mlp.forward(&self.over.params, x, mc, &mut works[2], y);
            grad_out.clear();
            grad_out.resize(mc * k, 0.0);
            tmp.resize(k, 0.0);
            let (mean_o, std_o) = mean_std(&tg.adv_option, rows);
            let c_h = self.cfg.option_entropy_coef;
            for (j, &row) in rows.iter().enumerate() {
                let o = b.options[row] as usize;
                let logits = &y[j * k..(j + 1) * k];
                let ratio = (categorical::log_prob(logits, o) - b.logp_option[row]).exp();
                let adv = (tg.adv_option[row] - mean_o) / (std_o + 1e-8);
                let h = categorical::entropy(logits);
                out.over += (surrogate(ratio, adv, clip) - c_h * h) / mc as f32;
                out.option_entropy += h / mc as f32;
                let dlogp = surrogate_grad(ratio, adv, clip) / mc as f32;
                let go = &mut grad_out[j * k..(j + 1) * k];
                categorical::log_prob_grad(logits, o, tmp);
                go.iter_mut().zip(tmp.iter()).for_each(|(g, d)| *g = dlogp * d);
                categorical::entropy_grad(logits, tmp);
                go.iter_mut().zip(tmp.iter()).for_each(|(g, d)| *g -= c_h / mc as f32 * d);
            }
            self.over.mlp.backward(&self.over.params, &mut works[2], grad_out, &mut g.over, None);
        }

        // Terminations, at every arrival with an option running: β_ω(s')·(Q − V + ξ).
        rows.clear();
        rows.extend(idx.iter().copied().filter(|&r| b.prev[r] != NONE));
        g.term.clear();
        g.term.resize(self.term.params.len(), 0.0);
        if !rows.is_empty() {
            let mt = rows.len();
            self.gather(b, rows, x);
            y.resize(mt * k, 0.0);
            self.term.mlp.forward(&self.term.params, x, mt, &mut works[3], y);
            grad_out.clear();
            grad_out.resize(mt * k, 0.0);
            for (j, &row) in rows.iter().enumerate() {
                let o = b.prev[row] as usize;
                let beta = sigmoid(y[j * k + o]);
                out.term += beta * tg.adv_term[row] / mt as f32;
                grad_out[j * k + o] = beta * (1.0 - beta) * tg.adv_term[row] / mt as f32;
            }
            self.term.mlp.backward(&self.term.params, &mut works[3], grad_out, &mut g.term, None);
        }
        out
    }

    /// PPO's update on `b`: `epochs` shuffled passes of `minibatches` minibatches, one Adam step
    /// per network each (gradients clipped to `max_grad_norm`).
    pub fn update(&mut self, b: &Batch, rng: &mut Rng) -> UpdateStats {
        let n = b.len();
        let mut order: Vec<usize> = (0..n).collect();
        let size = n.div_ceil(self.cfg.minibatches).max(1);
        let (mut w, mut g) = (LossWork::default(), Grads::default());
        let mut stats = UpdateStats::default();
        let max = self.cfg.max_grad_norm;
        for epoch in 0..self.cfg.epochs {
            for i in (1..n).rev() {
                order.swap(i, rng.below(i + 1));
            }
            let mut sum = Losses::default();
            let chunks = order.chunks(size).count();
            for idx in order.chunks(size) {
                let l = self.losses(b, idx, &mut w, &mut g);
                // The actor's MLP and its log σ are one network's parameters: one norm.
                let norm = g.actor.iter().chain(&g.log_std).map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
                if norm as f32 > max && norm.is_finite() {
                    let s = max / norm as f32;
                    g.actor.iter_mut().chain(g.log_std.iter_mut()).for_each(|x| *x *= s);
                }
                clip_norm(&mut g.over, max);
                clip_norm(&mut g.critic, max);
                clip_norm(&mut g.term, max);
                self.actor.adam.step(&mut self.actor.params, &g.actor);
                self.log_std_adam.step(&mut self.log_std, &g.log_std);
                self.over.adam.step(&mut self.over.params, &g.over);
                self.critic.adam.step(&mut self.critic.params, &g.critic);
                self.term.adam.step(&mut self.term.params, &g.term);
                stats.steps += 1;
                if epoch + 1 == self.cfg.epochs {
                    let c = chunks as f32;
                    sum.actor += l.actor / c;
                    sum.over += l.over / c;
                    sum.critic += l.critic / c;
                    sum.term += l.term / c;
                    sum.approx_kl += l.approx_kl / c;
                    sum.clip_fraction += l.clip_fraction / c;
                    sum.option_entropy += l.option_entropy / c;
                }
            }
            stats.losses = sum;
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::env::{Env, EnvSpec};

    fn small_cfg() -> PpocConfig {
        PpocConfig { options: 3, hidden: vec![8, 8], ..PpocConfig::default() }
    }

    /// A random batch of `rows` steps with some choices and some arrivals, and old log-probs near
    /// the current ones (ratios on both sides of the clip).
    fn random_batch(agent: &Ppoc, rows: usize, rng: &mut Rng) -> Batch {
        let (id, ad, k) = (agent.input_dim, agent.action_dim, agent.cfg.options);
        let mut b = Batch::default();
        for r in 0..rows {
            b.inputs.extend((0..id).map(|_| rng.range(-1.0, 1.0)));
            b.actions.extend((0..ad).map(|_| rng.range(-1.5, 1.5)));
            b.options.push(rng.below(k) as u32);
            b.prev.push(if r % 5 == 0 { NONE } else { rng.below(k) as u32 });
            b.chose.push(r % 5 == 0 || rng.uniform() < 0.4);
            b.targets.adv.push(rng.normal());
            b.targets.ret.push(rng.normal());
            b.targets.adv_option.push(rng.normal());
            b.targets.adv_term.push(rng.normal());
        }
        // Old log-probabilities: the current ones moved by up to ±0.3, so some ratios are clipped.
        let mut w = InferWork::default();
        agent.heads(&b.inputs, &mut w);
        for r in 0..rows {
            let o = b.options[r] as usize;
            let mu = &w.heads.mean[(r * k + o) * ad..(r * k + o + 1) * ad];
            let lp = arcrl_shared::nn::gaussian::log_prob(
                &b.actions[r * ad..(r + 1) * ad],
                mu,
                &agent.log_std[o * ad..(o + 1) * ad],
            );
            b.logp.push(lp + rng.range(-0.3, 0.3));
            let lpo = categorical::log_prob(&w.heads.logits[r * k..(r + 1) * k], o);
            b.logp_option.push(lpo + rng.range(-0.3, 0.3));
        }
        b
    }

    /// Every hand-derived gradient (the clipped surrogates through the Gaussian and the softmax,
    /// the option entropy, the critic's regression, the termination gradient through the sigmoid)
    /// against central finite differences of the losses, in every network and in log σ.
    #[test]
    fn the_losses_gradients_match_finite_differences() {
        let mut rng = Rng::new(11);
        let mut agent = Ppoc::new(&small_cfg(), 5, 2, &mut rng);
        // Away from the initial near-zero output layers, so every term has a gradient.
        for net in [&mut agent.actor, &mut agent.over, &mut agent.term] {
            net.params = net.mlp.init(&mut rng, 1.0);
        }
        agent.log_std = vec![0.2, -0.3, 0.1, 0.4, -0.5, 0.0];
        let b = random_batch(&agent, 40, &mut rng);
        let idx: Vec<usize> = (0..b.len()).collect();
        let (mut w, mut g) = (LossWork::default(), Grads::default());
        agent.losses(&b, &idx, &mut w, &mut g);
        let analytic = g.clone();
        type Pick = fn(&mut Ppoc) -> &mut Vec<f32>;
        type Part = fn(&Losses) -> f32;
        let cases: [(&str, Pick, Part, &Vec<f32>); 5] = [
            ("actor", |a| &mut a.actor.params, |l| l.actor, &analytic.actor),
            ("log_std", |a| &mut a.log_std, |l| l.actor, &analytic.log_std),
            ("over", |a| &mut a.over.params, |l| l.over, &analytic.over),
            ("critic", |a| &mut a.critic.params, |l| l.critic, &analytic.critic),
            ("term", |a| &mut a.term.params, |l| l.term, &analytic.term),
        ];
        let eps = 1e-3f32;
        for (name, pick, part, grad) in cases {
            let len = pick(&mut agent).len();
            let mut checked = 0;
            for p in (0..len).step_by((len / 25).max(1)) {
                let x0 = pick(&mut agent)[p];
                pick(&mut agent)[p] = x0 + eps;
                let up = part(&agent.losses(&b, &idx, &mut w, &mut g));
                pick(&mut agent)[p] = x0 - eps;
                let down = part(&agent.losses(&b, &idx, &mut w, &mut g));
                pick(&mut agent)[p] = x0;
                let fd = (up - down) / (2.0 * eps);
                let tol = 2e-3 + 2e-2 * fd.abs().max(grad[p].abs());
                assert!(
                    (fd - grad[p]).abs() < tol,
                    "{name}[{p}]: analytic {} vs finite difference {fd}",
                    grad[p]
                );
                checked += 1;
            }
            let nonzero = grad.iter().filter(|x| x.abs() > 1e-4).count();
            assert!(checked >= 6 && nonzero > 0, "{name}: {checked} checked, {nonzero} non-zero");
        }
    }

    /// A hand-made two-step chain: the advantages, returns and option/termination advantages
    /// are the formulas of the module's description.
    #[test]
    fn targets_follow_the_option_chain_and_bootstrap_at_the_horizon() {
        let mut rng = Rng::new(1);
        let cfg = PpocConfig { options: 2, gamma: 0.9, lambda: 0.5, deliberation_cost: 0.1, ..small_cfg() };
        let agent = Ppoc::new(&cfg, 1, 1, &mut rng);
        // One environment, T = 2: option 0, then option 1 chosen at s_1.
        let r = Rollout {
            n: 1,
            horizon: 2,
            inputs: vec![0.0; 3],
            options: vec![0, 1],
            prev: vec![NONE, 0],
            chose: vec![true, true],
            actions: vec![0.0; 2],
            rewards: vec![0.0, 1.0],
            successes: vec![0.0; 2],
            logp: vec![0.0; 2],
            logp_option: vec![0.0; 2],
            q: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
            beta: vec![0.5, 0.5, 0.5, 0.5, 0.25, 0.75],
            pi: vec![0.5, 0.5, 0.5, 0.5, 0.5, 0.5],
        };
        let t = agent.targets(&r);
        // s_2: U(s_2, ω = 1) = 0.25·6 + 0.75·5.5.
        let u = 0.25 * 6.0 + 0.75 * 5.5;
        let d1 = 1.0 + 0.9 * u - 4.0;
        let d0 = 0.0 + 0.9 * 4.0 - 1.0;
        let a0 = d0 + 0.9 * 0.5 * d1;
        let close = |a: f32, b: f32| (a - b).abs() < 1e-5;
        assert!(close(t.adv[1], d1) && close(t.adv[0], a0), "{t:?}");
        assert!(close(t.ret[1], d1 + 4.0) && close(t.ret[0], a0 + 1.0), "{t:?}");
        assert!(close(t.adv_option[1], d1 + 4.0 - 3.5) && close(t.adv_option[0], a0 + 1.0 - 1.5), "{t:?}");
        // Arrival at s_1 with option 0 running: Q(s_1, 0) − V(s_1) + ξ.
        assert!(close(t.adv_term[1], 3.0 - 3.5 + 0.1) && t.adv_term[0] == 0.0, "{t:?}");
    }

    /// A point on a plane, starting near (−0.25, 0): +1 for every step it ends within 0.2 of
    /// (0.25, 0). 25 steps of at most 0.1 per axis: the best return is 21–22 (the region is 3–4
    /// steps away), standing still earns 0.
    struct OpenNav {
        spec: EnvSpec,
        pos: [f32; 2],
    }

    const TARGET: [f32; 2] = [0.25, 0.0];

    impl OpenNav {
        fn boxed() -> Result<Box<dyn Env>, EnvError> {
            let spec = EnvSpec {
                name: "open-nav",
                state_dim: 2,
                action_dim: 2,
                goal_dim: 0,
                action_low: vec![-1.0; 2],
                action_high: vec![1.0; 2],
                horizon: 25,
                epsilon: 0.0,
                choices: None,
            };
            Ok(Box::new(OpenNav { spec, pos: [0.0; 2] }))
        }
    }

    impl Env for OpenNav {
        fn spec(&self) -> &EnvSpec {
            &self.spec
        }
        fn reset(&mut self, rng: &mut Rng, state: &mut [f32]) {
            self.pos = [-0.25 + rng.range(-0.05, 0.05), rng.range(-0.05, 0.05)];
            state.copy_from_slice(&self.pos);
        }
        fn reset_to(&mut self, state: &[f32]) -> Result<(), EnvError> {
            self.pos = [state[0], state[1]];
            Ok(())
        }
        fn state(&self, out: &mut [f32]) {
            out.copy_from_slice(&self.pos);
        }
        fn advance(&mut self, action: &[f32], next: &mut [f32]) -> f32 {
            for (p, a) in self.pos.iter_mut().zip(action) {
                *p = (*p + 0.1 * a).clamp(-1.0, 1.0);
            }
            next.copy_from_slice(&self.pos);
            let d2 = (self.pos[0] - TARGET[0]).powi(2) + (self.pos[1] - TARGET[1]).powi(2);
            if d2 < 0.2 * 0.2 {
                1.0
            } else {
                0.0
            }
        }
        fn sample_goal(&mut self, _rng: &mut Rng, _goal: &mut [f32]) {}
    }

    /// Trains PPOC on [`OpenNav`] for `iterations` of 32 episodes; the deterministic return of
    /// 32 evaluation episodes before and after.
    fn train_open_nav(cfg: &PpocConfig, iterations: usize) -> (f32, f32) {
        let mut rng = Rng::new(5);
        let mut agent = Ppoc::new(cfg, 2, 2, &mut rng);
        let mut envs = EnvBatch::new(32, 3, OpenNav::boxed).unwrap();
        let mut eval = EnvBatch::new(32, 99, OpenNav::boxed).unwrap();
        let before = agent.collect(&mut eval, None).unwrap().return_mean();
        for _ in 0..iterations {
            let r = agent.collect(&mut envs, Some(&mut rng)).unwrap();
            let b = agent.batch(r);
            agent.update(&b, &mut rng);
        }
        (before, agent.collect(&mut eval, None).unwrap().return_mean())
    }

    fn open_nav_cfg() -> PpocConfig {
        // 800 steps an iteration: 8 minibatches of 100 rather than baselines' 32 of 25.
        PpocConfig { minibatches: 8, ..PpocConfig::default() }
    }

    /// The learning outcome: PPOC drives its deterministic policy into the target region and
    /// keeps it there, from a fresh policy that sits still (return 0). (With `lr` 0 this fails:
    /// the return stays 0.)
    #[test]
    fn ppoc_solves_a_short_navigation_task() {
        let (before, after) = train_open_nav(&open_nav_cfg(), 40);
        assert!(before < 1.0 && after > 15.0, "return {before} → {after} (best ≈ 22)");
    }

    #[test]
    fn settings_that_cannot_run_are_named() {
        assert!(PpocConfig::default().validate().is_ok());
        for (bad, key) in [
            (PpocConfig { options: 0, ..PpocConfig::default() }, "`ppoc.options`"),
            (PpocConfig { minibatches: 0, ..PpocConfig::default() }, "`ppoc.minibatches`"),
            (PpocConfig { hidden: vec![], ..PpocConfig::default() }, "`ppoc.hidden`"),
            (PpocConfig { lr: f32::NAN, ..PpocConfig::default() }, "`ppoc.lr`"),
            (PpocConfig { termination_lr: -1.0, ..PpocConfig::default() }, "`ppoc.termination_lr`"),
            (PpocConfig { clip: 0.0, ..PpocConfig::default() }, "`ppoc.clip`"),
            (PpocConfig { lambda: 1.5, ..PpocConfig::default() }, "`ppoc.lambda`"),
            (PpocConfig { max_grad_norm: 0.0, ..PpocConfig::default() }, "`ppoc.max_grad_norm`"),
        ] {
            let p = bad.validate().expect_err("refused");
            assert!(p.contains(key), "{p}");
        }
    }
}
