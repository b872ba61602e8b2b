//! VIME (Houthooft et al. 2016, "Variational information maximizing exploration"), the paper's
//! reward-shaping comparison (§6.5: "ARC and the predictive model outperform VIME"): a Bayesian
//! neural network models the dynamics p(s' | s, a; θ) with a fully factorised Gaussian posterior
//! q(θ) = Π N(μ_i, σ_i²), σ = log(1 + e^ρ), and every transition earns the information it carries
//! about θ, KL[q after the transition ‖ q before], as an intrinsic reward:
//! r'_t = r_t + η · KL_t / (mean of the medians of KL over the last `median_window` iterations).
//!
//! As in VIME's own implementation (rllab `sandbox/vime`, read for its defaults):
//! - KL_t is its second-order approximation after one Newton step on the transition's negative
//!   log-likelihood ℓ: KL ≈ λ² Σ_i (∂ℓ/∂φ_i)² / H_ii, H the diagonal Hessian of the KL in φ = (μ, ρ)
//!   (H_μ = 1/σ², H_ρ = 2 sigmoid(ρ)² / σ²), λ = `step_size`; ℓ averaged over `samples` draws of the
//!   local reparameterisation trick (Kingma et al. 2015: pre-activations sampled, not weights);
//! - the model predicts the standardised next state from the standardised (state, action), with the
//!   mean and standard deviation of the replay pool, refreshed every iteration;
//! - after every iteration the iteration's transitions enter a FIFO replay pool and the model takes
//!   `updates_per_iteration` Adam steps on minibatches of `batch` pool transitions, on the ELBO
//!   KL[q ‖ prior] / `kl_batches` − E_q[log p(batch | θ)].
//!
//! Two choices the VIME code leaves to the task: the model sees the environment's state, not the
//! goal (the goal does not change within an episode, so it carries no dynamics), and each row of
//! a training minibatch draws its own pre-activation noise (VIME draws one per minibatch; per row
//! is the standard local reparameterisation and lowers the gradient's variance).

pub use arcrl_shared::config::VimeConfig;
use arcrl_shared::nn::moments::column_moments;
use arcrl_shared::nn::Adam;
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::RolloutView;
use rayon::prelude::*;
use std::collections::VecDeque;

fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// A fully connected BNN with factorised Gaussian weights: `params = [μ…, ρ…]`, each half laid
/// out layer by layer as a row-major `in × out` weight matrix followed by `out` biases.
#[derive(Debug, Clone, PartialEq)]
pub struct Bnn {
    /// Layer widths, input first.
    pub sizes: Vec<usize>,
    /// μ then ρ of every weight and bias.
    pub params: Vec<f32>,
    /// σ = softplus(ρ), cached after every change of `params`.
    sigma: Vec<f32>,
    /// sigmoid(ρ) = dσ/dρ, cached likewise.
    dsigma: Vec<f32>,
}

/// Activations of one pass, reused between passes.
#[derive(Debug, Clone, Default)]
pub struct BnnScratch {
    /// `acts[l]`: input of layer l (`acts[layers]` is the output).
    acts: Vec<Vec<f32>>,
    /// √(pre-activation variance) per layer.
    sd: Vec<Vec<f32>>,
    /// The pass's noise, one per unit of every layer.
    eps: Vec<f32>,
    g: Vec<f32>,
    g_next: Vec<f32>,
    h: Vec<f32>,
}

impl Bnn {
    /// Weights drawn from the prior N(0, prior_std²) for μ, σ = prior_std (VIME's initialisation).
    pub fn new(sizes: &[usize], prior_std: f32, rng: &mut Rng) -> Self {
        assert!(sizes.len() >= 2 && sizes.iter().all(|&s| s > 0), "BNN needs ≥ 2 non-zero widths");
        let n: usize = sizes.windows(2).map(|w| (w[0] + 1) * w[1]).sum();
        let rho0 = prior_std.exp_m1().ln();
        let mut params: Vec<f32> = (0..n).map(|_| prior_std * rng.normal()).collect();
        params.extend(std::iter::repeat_n(rho0, n));
        let mut bnn = Self { sizes: sizes.to_vec(), params, sigma: vec![], dsigma: vec![] };
        bnn.refresh();
        bnn
    }

    /// Weights and biases (half the parameters).
    pub fn num_weights(&self) -> usize {
        self.params.len() / 2
    }

    /// Units that draw noise in one pass (every layer's outputs).
    fn units(&self) -> usize {
        self.sizes[1..].iter().sum()
    }

    /// Recomputes the cached σ and sigmoid(ρ) after `params` changed.
    pub fn refresh(&mut self) {
        let n = self.num_weights();
        self.sigma = self.params[n..].iter().map(|&r| softplus(r)).collect();
        self.dsigma = self.params[n..].iter().map(|&r| sigmoid(r)).collect();
    }

    /// Replaces the parameters (e.g. from a checkpoint), refusing a wrong length.
    pub fn set_params(&mut self, params: Vec<f32>) -> Result<(), String> {
        if params.len() != self.params.len() {
            return Err(format!("{} BNN parameters, this network has {}", params.len(), self.params.len()));
        }
        self.params = params;
        self.refresh();
        Ok(())
    }

    fn offsets(&self) -> Vec<usize> {
        let mut off = vec![0];
        for w in self.sizes.windows(2) {
            off.push(off.last().unwrap() + (w[0] + 1) * w[1]);
        }
        off
    }

    /// One sampled pass on `x` with the noise in `s.eps`: returns ℓ = ½‖y − target‖² / s_lik²
    /// (the Gaussian negative log-likelihood without its constant) and adds ∂ℓ/∂(μ, ρ) to `grad`.
    fn pass(&self, x: &[f32], target: &[f32], inv_var: f32, s: &mut BnnScratch, grad: &mut [f32]) -> f32 {
        let layers = self.sizes.len() - 1;
        let n = self.num_weights();
        let (mu, _) = self.params.split_at(n);
        let off = self.offsets();
        s.acts.resize(layers + 1, vec![]);
        s.sd.resize(layers, vec![]);
        s.acts[0].clear();
        s.acts[0].extend_from_slice(x);
        let mut e = 0;
        for l in 0..layers {
            let (i, o, w) = (self.sizes[l], self.sizes[l + 1], off[l]);
            let (ins, outs) = s.acts.split_at_mut(l + 1);
            let (a_in, out) = (&ins[l], &mut outs[0]);
            out.clear();
            out.extend_from_slice(&mu[w + i * o..w + i * o + o]);
            let sd = &mut s.sd[l];
            sd.clear();
            sd.extend(self.sigma[w + i * o..w + i * o + o].iter().map(|v| v * v));
            for (k, &xk) in a_in.iter().enumerate() {
                let row = w + k * o;
                let x2 = xk * xk;
                for j in 0..o {
                    out[j] += xk * mu[row + j];
                    sd[j] += x2 * self.sigma[row + j] * self.sigma[row + j];
                }
            }
            for j in 0..o {
                sd[j] = sd[j].sqrt();
                out[j] += sd[j] * s.eps[e + j];
                if l + 1 < layers {
                    out[j] = out[j].max(0.0);
                }
            }
            e += o;
        }
        let y = &s.acts[layers];
        s.g.clear();
        s.g.extend(y.iter().zip(target).map(|(y, t)| (y - t) * inv_var));
        let nll = 0.5 * y.iter().zip(target).map(|(y, t)| (y - t) * (y - t)).sum::<f32>() * inv_var;
        for l in (0..layers).rev() {
            let (i, o, w) = (self.sizes[l], self.sizes[l + 1], off[l]);
            e -= o;
            if l + 1 < layers {
                for (g, a) in s.g.iter_mut().zip(&s.acts[l + 1]) {
                    if *a <= 0.0 {
                        *g = 0.0;
                    }
                }
            }
            // ∂ℓ/∂√δ_j · ∂√δ/∂δ: h_j = g_j ε_j / (2 √δ_j).
            s.h.clear();
            s.h.extend((0..o).map(|j| s.g[j] * s.eps[e + j] / (2.0 * s.sd[l][j])));
            let h = &s.h;
            let b = w + i * o;
            for j in 0..o {
                grad[b + j] += s.g[j];
                grad[n + b + j] += h[j] * 2.0 * self.sigma[b + j] * self.dsigma[b + j];
            }
            s.g_next.clear();
            s.g_next.resize(i, 0.0);
            let a_in = &s.acts[l];
            for (k, &xk) in a_in.iter().enumerate() {
                let row = w + k * o;
                let mut back = 0.0;
                for j in 0..o {
                    let sig = self.sigma[row + j];
                    grad[row + j] += s.g[j] * xk;
                    grad[n + row + j] += h[j] * 2.0 * xk * xk * sig * self.dsigma[row + j];
                    back += s.g[j] * mu[row + j] + h[j] * 2.0 * xk * sig * sig;
                }
                s.g_next[k] = back;
            }
            std::mem::swap(&mut s.g, &mut s.g_next);
        }
        nll
    }

    /// The mean prediction (μ weights, no noise) for one input.
    pub fn predict_mean(&self, x: &[f32], out: &mut Vec<f32>) {
        let layers = self.sizes.len() - 1;
        let off = self.offsets();
        let mut a = x.to_vec();
        for (l, &w) in off.iter().take(layers).enumerate() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let mut z = self.params[w + i * o..w + i * o + o].to_vec();
            for (k, &xk) in a.iter().enumerate() {
                let row = &self.params[w + k * o..w + (k + 1) * o];
                z.iter_mut().zip(row).for_each(|(z, m)| *z += xk * m);
            }
            if l + 1 < layers {
                z.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            a = z;
        }
        *out = a;
    }

    /// KL[q ‖ prior] and its gradient (added to `grad`, scaled by `scale`).
    fn kl_prior(&self, prior_std: f32, scale: f32, grad: &mut [f32]) -> f32 {
        let n = self.num_weights();
        let pv = prior_std * prior_std;
        let mut kl = 0.0;
        for i in 0..n {
            let (m, s) = (self.params[i], self.sigma[i]);
            kl += (m * m + s * s - pv) / (2.0 * pv) + prior_std.ln() - s.ln();
            grad[i] += scale * m / pv;
            grad[n + i] += scale * (s / pv - 1.0 / s) * self.dsigma[i];
        }
        kl
    }

    /// The information gain of one transition: λ² Σ (∂ℓ/∂φ)² / H, ℓ the likelihood of `target`
    /// given `x` averaged over `samples` draws (VIME's `fast_kl_div`), clipped to [0, 1000] as VIME does.
    pub fn info_gain(
        &self,
        x: &[f32],
        target: &[f32],
        cfg: &VimeConfig,
        rng: &mut Rng,
        s: &mut BnnScratch,
        grad: &mut Vec<f32>,
    ) -> f32 {
        let n = self.num_weights();
        grad.clear();
        grad.resize(2 * n, 0.0);
        let inv_var = 1.0 / (cfg.likelihood_std * cfg.likelihood_std);
        for _ in 0..cfg.samples {
            s.eps.clear();
            s.eps.extend((0..self.units()).map(|_| rng.normal()));
            self.pass(x, target, inv_var, s, grad);
        }
        let k = 1.0 / cfg.samples as f32;
        let mut kl = 0.0f64;
        for i in 0..n {
            let (gm, gr) = (grad[i] * k, grad[n + i] * k);
            let (sig, ds) = (self.sigma[i], self.dsigma[i]);
            // H_μ⁻¹ = σ²; H_ρ⁻¹ = σ² / (2 sigmoid(ρ)²).
            kl += (gm * gm * sig * sig) as f64 + (gr * gr * sig * sig / (2.0 * ds * ds)) as f64;
        }
        ((cfg.step_size * cfg.step_size) as f64 * kl).clamp(0.0, 1000.0) as f32
    }
}

/// Per-dimension mean and standard deviation used to standardise the model's inputs and targets.
#[derive(Debug, Clone, Default, PartialEq)]
struct Standardise {
    s_mean: Vec<f32>,
    s_std: Vec<f32>,
    a_mean: Vec<f32>,
    a_std: Vec<f32>,
}

/// Per-column mean and standard deviation of `rows`.
fn moments(rows: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let (mean, var) = column_moments(rows, width);
    // VIME adds 1e-8 to the deviation; a constant dimension (a one-hot entry) stays finite.
    let sd = var.iter().map(|v| (v.sqrt() + 1e-8) as f32).collect();
    (mean.into_iter().map(|m| m as f32).collect(), sd)
}

/// The FIFO replay pool of transitions (s, a, s').
#[derive(Debug, Clone, PartialEq)]
pub struct Pool {
    /// Most transitions kept.
    pub capacity: usize,
    /// `capacity × state_dim` once full.
    pub states: Vec<f32>,
    /// `capacity × action_dim` once full.
    pub actions: Vec<f32>,
    /// `capacity × state_dim` once full.
    pub next_states: Vec<f32>,
    /// Where the next transition goes once the pool is full (the oldest).
    pub top: usize,
    state_dim: usize,
    action_dim: usize,
}

impl Pool {
    fn new(capacity: usize, state_dim: usize, action_dim: usize) -> Self {
        Self { capacity, states: vec![], actions: vec![], next_states: vec![], top: 0, state_dim, action_dim }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.actions.len() / self.action_dim
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn push(&mut self, s: &[f32], a: &[f32], s2: &[f32]) {
        let (sd, ad) = (self.state_dim, self.action_dim);
        if self.len() < self.capacity {
            self.states.extend_from_slice(s);
            self.actions.extend_from_slice(a);
            self.next_states.extend_from_slice(s2);
        } else {
            let i = self.top;
            self.states[i * sd..(i + 1) * sd].copy_from_slice(s);
            self.actions[i * ad..(i + 1) * ad].copy_from_slice(a);
            self.next_states[i * sd..(i + 1) * sd].copy_from_slice(s2);
            self.top = (self.top + 1) % self.capacity;
        }
    }

    /// Restores a pool from its parts, refusing inconsistent lengths.
    pub fn restore(
        &mut self,
        states: Vec<f32>,
        actions: Vec<f32>,
        next_states: Vec<f32>,
        top: usize,
    ) -> Result<(), String> {
        let n = actions.len() / self.action_dim;
        let consistent = actions.len() == n * self.action_dim
            && states.len() == n * self.state_dim
            && next_states.len() == n * self.state_dim
            && n <= self.capacity
            && (top == 0 || (n == self.capacity && top < n));
        if !consistent {
            return Err(format!(
                "replay pool of {} states, {} actions, {} next states, top {top}: not {n} transitions \
                 of widths {} and {} in a pool of {}",
                states.len(),
                actions.len(),
                next_states.len(),
                self.state_dim,
                self.action_dim,
                self.capacity
            ));
        }
        (self.states, self.actions, self.next_states, self.top) = (states, actions, next_states, top);
        Ok(())
    }
}

/// What VIME did in one iteration (fields of the learner's iteration record).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VimeStats {
    /// Mean raw information gain of the batch's transitions.
    pub kl_mean: f32,
    /// Median raw information gain of the batch's transitions.
    pub kl_median: f32,
    /// Mean bonus η · KL / normaliser added per step.
    pub bonus_mean: f32,
    /// Mean squared error of the model's mean prediction on a pool sample after its training
    /// (standardised units); None while the pool is too small to train on.
    pub model_mse: Option<f32>,
    /// Wall time of the bonus and the model training (ms).
    pub ms: f64,
}

/// VIME's state in a learner: the BNN, its optimiser, the pool, the normaliser's history.
#[derive(Debug, Clone)]
pub struct Vime {
    /// The settings.
    pub cfg: VimeConfig,
    /// The dynamics model.
    pub bnn: Bnn,
    /// The model's optimiser.
    pub adam: Adam,
    /// The replay pool.
    pub pool: Pool,
    /// Medians of the raw information gain of recent iterations (oldest first).
    pub medians: VecDeque<f32>,
    /// The model's minibatch and noise stream.
    pub rng: Rng,
    stats: Standardise,
}

impl Vime {
    /// A fresh model for states of `state_dim` and actions of `action_dim`.
    pub fn new(cfg: &VimeConfig, state_dim: usize, action_dim: usize, mut rng: Rng) -> Self {
        let mut sizes = vec![state_dim + action_dim];
        sizes.extend(&cfg.hidden);
        sizes.push(state_dim);
        let bnn = Bnn::new(&sizes, cfg.prior_std, &mut rng);
        let adam = Adam::new(bnn.params.len(), cfg.lr);
        let stats = Standardise {
            s_mean: vec![0.0; state_dim],
            s_std: vec![1.0; state_dim],
            a_mean: vec![0.0; action_dim],
            a_std: vec![1.0; action_dim],
        };
        Self {
            cfg: cfg.clone(),
            bnn,
            adam,
            pool: Pool::new(cfg.pool_size, state_dim, action_dim),
            medians: VecDeque::new(),
            rng,
            stats,
        }
    }

    /// Whether the model has been trained (the bonus is only added from then on).
    pub fn is_trained(&self) -> bool {
        self.adam.t > 0
    }

    /// The model's standardised input x = (s, a) and target t = s' of a transition.
    fn example(&self, s: &[f32], a: &[f32], s2: &[f32], x: &mut Vec<f32>, t: &mut Vec<f32>) {
        let st = &self.stats;
        let standard = |v: &[f32], mean: &[f32], sd: &[f32], out: &mut Vec<f32>| {
            out.extend(v.iter().zip(mean).zip(sd).map(|((v, m), d)| (v - m) / d))
        };
        x.clear();
        standard(s, &st.s_mean, &st.s_std, x);
        standard(a, &st.a_mean, &st.a_std, x);
        t.clear();
        standard(s2, &st.s_mean, &st.s_std, t);
    }

    /// [`Self::example`] of pool transition `i`.
    fn pool_example(&self, i: usize, x: &mut Vec<f32>, t: &mut Vec<f32>) {
        let (sd, ad, p) = (self.pool.state_dim, self.pool.action_dim, &self.pool);
        let (s, s2) = (&p.states[i * sd..(i + 1) * sd], &p.next_states[i * sd..(i + 1) * sd]);
        self.example(s, &p.actions[i * ad..(i + 1) * ad], s2, x, t);
    }

    /// The raw information gain of every transition of a batch, `T × n` rows like its rewards.
    pub fn info_gains(&mut self, batch: &RolloutView) -> Vec<f32> {
        let l = batch.layout;
        let (n, sd, ad) = (l.n_traj, l.state_dim, l.act_dim);
        let seed = self.rng.next_u64();
        let this = &*self;
        (0..l.n_steps * n)
            .into_par_iter()
            .map_init(
                || (BnnScratch::default(), Vec::new(), Vec::new(), Vec::new()),
                |(scratch, grad, x, t), row| {
                    let (step, i) = (row / n, row % n);
                    let s = &batch.states_at(step)[i * sd..(i + 1) * sd];
                    let s2 = &batch.states_at(step + 1)[i * sd..(i + 1) * sd];
                    let a = &batch.actions()[row * ad..(row + 1) * ad];
                    this.example(s, a, s2, x, t);
                    let mut rng = Rng::stream(seed, row as u64);
                    this.bnn.info_gain(x, t, &this.cfg, &mut rng, scratch, grad)
                },
            )
            .collect()
    }

    /// Turns one iteration's raw information gains into bonuses in place: η · KL over the mean of
    /// the last `median_window` iterations' medians (this one's included), VIME's normalisation.
    /// Returns the median of this iteration's gains.
    pub fn normalise(&mut self, gains: &mut [Vec<f32>]) -> f32 {
        let mut all: Vec<f32> = gains.iter().flatten().copied().collect();
        if all.is_empty() {
            return 0.0;
        }
        let mid = all.len() / 2;
        let median = *all.select_nth_unstable_by(mid, f32::total_cmp).1;
        self.medians.push_back(median);
        while self.medians.len() > self.cfg.median_window {
            self.medians.pop_front();
        }
        let norm = self.medians.iter().sum::<f32>() / self.medians.len() as f32;
        let scale = if norm > 0.0 { self.cfg.eta / norm } else { 0.0 };
        gains.iter_mut().flatten().for_each(|g| *g *= scale);
        median
    }

    /// Adds a batch's transitions to the pool.
    pub fn observe(&mut self, batch: &RolloutView) {
        let l = batch.layout;
        let (n, sd, ad) = (l.n_traj, l.state_dim, l.act_dim);
        for row in 0..l.n_steps * n {
            let (step, i) = (row / n, row % n);
            self.pool.push(
                &batch.states_at(step)[i * sd..(i + 1) * sd],
                &batch.actions()[row * ad..(row + 1) * ad],
                &batch.states_at(step + 1)[i * sd..(i + 1) * sd],
            );
        }
    }

    /// Recomputes the standardisation from the pool (VIME does so every iteration).
    pub fn refresh_statistics(&mut self) {
        if self.pool.is_empty() {
            return;
        }
        (self.stats.s_mean, self.stats.s_std) = moments(&self.pool.states, self.pool.state_dim);
        (self.stats.a_mean, self.stats.a_std) = moments(&self.pool.actions, self.pool.action_dim);
    }

    /// `updates_per_iteration` Adam steps on the ELBO over pool minibatches, once the pool holds
    /// `min_pool` transitions; returns the model's mean-prediction MSE on 1000 pool transitions
    /// afterwards (None when not trained).
    pub fn train(&mut self) -> Option<f32> {
        if self.pool.len() < self.cfg.min_pool.max(1) {
            return None;
        }
        self.refresh_statistics();
        let inv_var = 1.0 / (self.cfg.likelihood_std * self.cfg.likelihood_std);
        let mut grad = vec![0.0; self.bnn.params.len()];
        let (mut scratch, mut x, mut t) = (BnnScratch::default(), vec![], vec![]);
        let units = self.bnn.units();
        for _ in 0..self.cfg.updates_per_iteration {
            grad.iter_mut().for_each(|g| *g = 0.0);
            for _ in 0..self.cfg.batch {
                let i = self.rng.below(self.pool.len());
                self.pool_example(i, &mut x, &mut t);
                for _ in 0..self.cfg.samples {
                    scratch.eps.clear();
                    scratch.eps.extend((0..units).map(|_| self.rng.normal()));
                    self.bnn.pass(&x, &t, inv_var, &mut scratch, &mut grad);
                }
            }
            let k = 1.0 / self.cfg.samples as f32;
            grad.iter_mut().for_each(|g| *g *= k);
            self.bnn.kl_prior(self.cfg.prior_std, 1.0 / self.cfg.kl_batches, &mut grad);
            self.adam.step(&mut self.bnn.params, &grad);
            self.bnn.refresh();
        }
        Some(self.model_mse(1000))
    }

    /// Mean squared error of the mean prediction on `n` random pool transitions (standardised).
    pub fn model_mse(&mut self, n: usize) -> f32 {
        let sd = self.pool.state_dim;
        let (mut x, mut t, mut y) = (vec![], vec![], vec![]);
        let mut total = 0.0;
        let n = n.min(self.pool.len()).max(1);
        for _ in 0..n {
            let i = self.rng.below(self.pool.len());
            self.pool_example(i, &mut x, &mut t);
            self.bnn.predict_mean(&x, &mut y);
            total += y.iter().zip(&t).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() / sd as f32;
        }
        total / n as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::rollout::RolloutLayout;

    fn small_cfg() -> VimeConfig {
        VimeConfig { enabled: true, ..VimeConfig::default() }
    }

    /// A BNN with σ spread between its weights, so that every gradient term matters.
    fn spread_bnn(sizes: &[usize], spread: f32, rng: &mut Rng) -> Bnn {
        let mut bnn = Bnn::new(sizes, 0.5, rng);
        let n = bnn.num_weights();
        for i in 0..n {
            bnn.params[n + i] += spread * rng.normal();
        }
        bnn.refresh();
        bnn
    }

    /// Asserts that `analytic[i]` is the central difference of `f` in parameter i, for every
    /// `every`-th parameter.
    fn assert_finite_differences(
        bnn: &Bnn,
        analytic: &[f32],
        every: usize,
        tol: f32,
        f: impl Fn(&Bnn) -> f32,
    ) {
        let h = 1e-3;
        for i in (0..analytic.len()).step_by(every) {
            let moved = |d: f32| {
                let mut b = bnn.clone();
                b.params[i] += d;
                b.refresh();
                f(&b)
            };
            let fd = (moved(h) - moved(-h)) / (2.0 * h);
            assert!(
                (fd - analytic[i]).abs() < tol * (1.0 + fd.abs()),
                "param {i}: analytic {} fd {fd}",
                analytic[i]
            );
        }
    }

    #[test]
    fn the_likelihood_gradient_matches_finite_differences() {
        let mut rng = Rng::new(3);
        let bnn = spread_bnn(&[3, 5, 2], 0.3, &mut rng);
        let (x, t) = ([0.3, -1.2, 0.7], [0.5, -0.4]);
        let eps: Vec<f32> = (0..bnn.units()).map(|_| rng.normal()).collect();
        let nll = |b: &Bnn, grad: &mut Vec<f32>| {
            let mut s = BnnScratch { eps: eps.clone(), ..Default::default() };
            b.pass(&x, &t, 0.7, &mut s, grad)
        };
        let mut grad = vec![0.0; bnn.params.len()];
        nll(&bnn, &mut grad);
        assert_finite_differences(&bnn, &grad, 3, 2e-2, |b| nll(b, &mut vec![0.0; b.params.len()]));
    }

    #[test]
    fn the_prior_kl_gradient_matches_finite_differences() {
        let bnn = spread_bnn(&[2, 3, 1], 0.5, &mut Rng::new(4));
        let mut grad = vec![0.0; bnn.params.len()];
        assert!(bnn.kl_prior(0.5, 1.0, &mut grad) > 0.0);
        assert_finite_differences(&bnn, &grad, 1, 1e-2, |b| {
            b.kl_prior(0.5, 1.0, &mut vec![0.0; b.params.len()])
        });
    }

    /// One batch of `n` trajectories of `steps` steps of s' = s + 0.1 a, states in `[lo, hi)²`.
    fn linear_batch(n: usize, steps: usize, lo: f32, hi: f32, rng: &mut Rng) -> Vec<f32> {
        let layout = RolloutLayout { n_traj: n, n_steps: steps, state_dim: 2, goal_dim: 0, act_dim: 2 };
        let mut buf = vec![0.0; layout.len()];
        let mut s: Vec<f32> = (0..2 * n).map(|_| rng.range(lo, hi)).collect();
        let acts_at = (steps + 1) * n * 2;
        buf[..2 * n].copy_from_slice(&s);
        for t in 0..steps {
            for i in 0..n {
                for d in 0..2 {
                    let a = rng.range(-1.0, 1.0);
                    buf[acts_at + (t * n + i) * 2 + d] = a;
                    s[i * 2 + d] += 0.1 * a;
                }
            }
            buf[(t + 1) * n * 2..(t + 2) * n * 2].copy_from_slice(&s);
        }
        buf
    }

    fn mean(v: &[f32]) -> f32 {
        v.iter().sum::<f32>() / v.len() as f32
    }

    #[test]
    fn the_bonus_falls_on_revisited_transitions_and_rises_on_novel_ones() {
        let layout = RolloutLayout { n_traj: 50, n_steps: 20, state_dim: 2, goal_dim: 0, act_dim: 2 };
        let mut data = Rng::new(11);
        let mut vime = Vime::new(&small_cfg(), 2, 2, Rng::new(12));
        let familiar = linear_batch(50, 20, -1.0, 1.0, &mut data);
        let familiar = RolloutView::new(layout, 0, &familiar).unwrap();
        // Statistics of the familiar region, as the pool would give them after its first batch.
        vime.observe(&familiar);
        vime.refresh_statistics();
        let before = mean(&vime.info_gains(&familiar));
        let mse_before = vime.model_mse(500);
        // The same transitions visited again and again: the model learns them.
        for _ in 0..8 {
            vime.observe(&familiar);
            vime.train().expect("the pool is large enough");
        }
        let revisited = mean(&vime.info_gains(&familiar));
        let novel = linear_batch(50, 20, 4.0, 6.0, &mut data);
        let novel = mean(&vime.info_gains(&RolloutView::new(layout, 0, &novel).unwrap()));
        assert!(revisited < 0.5 * before, "revisited {revisited} against {before} before training");
        assert!(novel > 3.0 * revisited, "novel {novel} against revisited {revisited}");
        let mse = vime.model_mse(500);
        eprintln!(
            "info gain before {before} revisited {revisited} novel {novel}; model mse {mse_before} → {mse}"
        );
        // VIME's prior (KL / 5 against a likelihood of σ 5) keeps the mean model close to the
        // prior's: it improves on the familiar region, it does not fit it closely.
        assert!(mse < 0.9 * mse_before, "the model's mean prediction improves: {mse_before} → {mse}");
    }

    #[test]
    fn the_bonus_is_eta_over_the_running_median() {
        let mut vime =
            Vime::new(&VimeConfig { eta: 0.5, median_window: 2, ..small_cfg() }, 1, 1, Rng::new(1));
        let mut gains = vec![vec![1.0, 2.0, 3.0]];
        assert_eq!(vime.normalise(&mut gains), 2.0);
        assert_eq!(gains[0], vec![0.25, 0.5, 0.75]);
        let mut gains = vec![vec![4.0], vec![6.0, 8.0]];
        // Medians 2 and 6: normaliser 4.
        assert_eq!(vime.normalise(&mut gains), 6.0);
        assert_eq!(gains, vec![vec![0.5], vec![0.75, 1.0]]);
        let mut gains = vec![vec![10.0]];
        // The window keeps 6 and 10.
        vime.normalise(&mut gains);
        assert_eq!(gains[0], vec![0.625]);
    }

    #[test]
    fn settings_are_checked_by_name() {
        assert_eq!(VimeConfig::default().validate(), Ok(()));
        let bad = |c: VimeConfig| c.validate().unwrap_err();
        assert!(bad(VimeConfig { eta: f32::NAN, ..Default::default() }).contains("vime.eta"));
        assert!(bad(VimeConfig { samples: 0, ..Default::default() }).contains("vime.samples"));
        assert!(bad(VimeConfig { likelihood_std: 0.0, ..Default::default() }).contains("vime.likelihood_std"));
        assert!(bad(VimeConfig { hidden: vec![0], ..Default::default() }).contains("vime.hidden"));
    }

    #[test]
    fn a_full_pool_replaces_its_oldest_transition_and_restores_checked() {
        let mut p = Pool::new(2, 1, 1);
        for k in 0..3 {
            let v = k as f32;
            p.push(&[v], &[v], &[v + 1.0]);
        }
        assert_eq!((p.states.clone(), p.top), (vec![2.0, 1.0], 1));
        let mut q = Pool::new(2, 1, 1);
        assert!(q.restore(vec![1.0], vec![1.0, 2.0], vec![1.0, 2.0], 0).is_err());
        q.restore(p.states.clone(), p.actions.clone(), p.next_states.clone(), p.top).unwrap();
        assert_eq!(q, p);
    }
}
