//! The config tables of the comparison methods that are not the paper's TRPO-and-representation
//! pipeline: model-based MPC (`[mpc]`), VIME's exploration bonus (`[vime]`) and option-critic
//! (`[ppoc]`). The methods themselves run
//! in `arcrl-deploy` (`methods::mpc`, `methods::ppoc`) and `arcrl-learner` (`vime`).

use crate::check::{at_least_one, each, refuse};
use serde::{Deserialize, Serialize};

/// VIME's exploration bonus (`[vime]`), added to the rewards TRPO learns from (after any shaping).
/// Defaults are VIME's (`run_trpo_expl.py` and `batch_polopt_expl.py` of its code) except where
/// a field says otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VimeConfig {
    /// Add the bonus.
    pub enabled: bool,
    /// Weight η of the normalised information gain (VIME's experiments: 1e-4; the issue sweeps
    /// {1e-4, 1e-3, 1e-2, 1e-1}).
    pub eta: f32,
    /// Hidden widths of the BNN (ReLU; VIME: one layer of 32).
    pub hidden: Vec<usize>,
    /// Samples of the local reparameterisation per likelihood (VIME: 10).
    pub samples: usize,
    /// Standard deviation of the Gaussian prior on every weight (VIME: 0.5); also the initial σ.
    pub prior_std: f32,
    /// Standard deviation of the Gaussian likelihood of a standardised next state (VIME: 5).
    pub likelihood_std: f32,
    /// λ of the second-order KL approximation (VIME: 0.01).
    pub step_size: f32,
    /// Transitions the FIFO replay pool keeps (VIME's default: 100 000).
    pub pool_size: usize,
    /// Pool size below which the model is not trained (VIME: 500).
    pub min_pool: usize,
    /// Adam steps on the model per iteration (VIME's default: 500).
    pub updates_per_iteration: usize,
    /// Transitions per Adam step (VIME: 10).
    pub batch: usize,
    /// Adam learning rate of the model (VIME: 1e-4).
    pub lr: f32,
    /// The ELBO's KL term is divided by this (VIME's hard-coded `n_batches` = 5).
    pub kl_batches: f32,
    /// Iterations whose median KL normalise the bonus (VIME's `kl_q_len`: 10).
    pub median_window: usize,
}

impl Default for VimeConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            eta: 1e-4,
            hidden: vec![32],
            samples: 10,
            prior_std: 0.5,
            likelihood_std: 5.0,
            step_size: 0.01,
            pool_size: 100_000,
            min_pool: 500,
            updates_per_iteration: 500,
            batch: 10,
            lr: 1e-4,
            kl_batches: 5.0,
            median_window: 10,
        }
    }
}

impl VimeConfig {
    /// Checks values that parse but cannot run; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        at_least_one(&[
            ("vime.samples", self.samples),
            ("vime.pool_size", self.pool_size),
            ("vime.batch", self.batch),
            ("vime.median_window", self.median_window),
        ])?;
        if self.hidden.contains(&0) {
            return refuse("vime.hidden", "widths must be at least 1");
        }
        let finite_positive = [
            ("vime.prior_std", self.prior_std),
            ("vime.likelihood_std", self.likelihood_std),
            ("vime.step_size", self.step_size),
            ("vime.lr", self.lr),
            ("vime.kl_batches", self.kl_batches),
        ];
        each(&finite_positive, |v| v.is_finite() && v > 0.0, "must be a finite number > 0")?;
        if !(self.eta.is_finite() && self.eta >= 0.0) {
            return refuse("vime.eta", "must be a finite number ≥ 0");
        }
        Ok(())
    }
}

/// Model-based MPC (`[mpc]`). With `enabled`, `arcrl up` runs it in one process instead of TRPO:
/// fit the model on the source's dataset and `random_episodes` random-action episodes, then each
/// iteration run `episodes_per_round` MPC episodes, add them to the data and refit (Nagabandi et
/// al.'s aggregation). Their MuJoCo settings are 2 × 500 ReLU, Adam 1e-3, batch 512; the
/// deviations are commented per field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcConfig {
    /// Run model-based MPC instead of TRPO.
    pub enabled: bool,
    /// Random action sequences scored per control step (K).
    pub candidates: usize,
    /// Steps each sequence is rolled through the model (H).
    pub horizon: usize,
    /// Hidden widths of the dynamics MLP (ReLU). Nagabandi et al.: [500, 500]; [200, 200] here
    /// plans ~6× faster on two cores, and the car's and the Ant's positional dynamics fit in it.
    pub hidden: Vec<usize>,
    /// Adam learning rate of the model fit.
    pub lr: f32,
    /// Transitions per Adam step.
    pub batch: usize,
    /// Passes over the aggregated data per fit.
    pub epochs: usize,
    /// Random-action episodes collected before the first fit (Nagabandi et al.'s D_rand).
    pub random_episodes: usize,
    /// MPC episodes added to the data every iteration (the on-policy aggregation).
    pub episodes_per_round: usize,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            candidates: 1000,
            horizon: 10,
            hidden: vec![200, 200],
            lr: 1e-3,
            batch: 512,
            epochs: 20,
            random_episodes: 20,
            episodes_per_round: 10,
        }
    }
}

impl MpcConfig {
    /// Checks values that parse but cannot run; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        at_least_one(&[
            ("mpc.candidates", self.candidates),
            ("mpc.horizon", self.horizon),
            ("mpc.batch", self.batch),
            ("mpc.epochs", self.epochs),
            ("mpc.episodes_per_round", self.episodes_per_round),
        ])?;
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return refuse("mpc.hidden", "must list one or more non-zero widths");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return refuse("mpc.lr", "must be a finite number > 0");
        }
        Ok(())
    }
}

/// Option-critic (`[ppoc]`). With `enabled`, `arcrl up` runs it in one process instead of TRPO,
/// on the task's own state and sparse reward (`hrl.scheme = "flat"`).
///
/// Read from the papers: PPO's MuJoCo settings of OpenAI baselines, which PPOC uses (`lr` 3e-4,
/// `clip` 0.2, `gamma` 0.99, `lambda` 0.95, `epochs` 10, `minibatches` 32, 2 × 64 tanh,
/// `max_grad_norm` 0.5, log σ starting at 0, no action entropy bonus); PPOC's code: the option
/// entropy bonus 0.01. Chosen here, commented per field: `options` (the 4),
/// `termination_lr`, `deliberation_cost`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpocConfig {
    /// Run PPOC instead of TRPO.
    pub enabled: bool,
    /// Options (the issue: 4; PPOC's experiments use 2).
    pub options: usize,
    /// Hidden widths of each of the four tanh MLPs (baselines' MuJoCo policy: [64, 64]).
    pub hidden: Vec<usize>,
    /// Adam learning rate of the intra-option policies, the policy over options and the critic
    /// (baselines: 3e-4, annealed linearly to 0 over the run; constant here, so that an
    /// iteration's update does not depend on the length of the run it is in).
    pub lr: f32,
    /// Adam learning rate of the terminations. Chosen: the same 3e-4. PPOC's code uses 5e-7,
    /// which over this project's budgets (≈ 300 Adam steps an iteration, tens of iterations)
    /// moves no weight by more than ≈ 0.01: β would stay at its initial 0.5, options lasting two
    /// steps, and the termination gradient would not be tested at all.
    pub termination_lr: f32,
    /// PPO's ratio clip ε.
    pub clip: f32,
    /// Passes over each iteration's batch.
    pub epochs: usize,
    /// Minibatches per pass (baselines' `nminibatches`: the batch is split into this many).
    pub minibatches: usize,
    /// Discount γ (PPOC's own, not the TRPO runs' `gamma`).
    pub gamma: f32,
    /// GAE λ (PPOC's own, not the TRPO runs' `lambda`, 0.97).
    pub lambda: f32,
    /// Deliberation cost ξ added to the termination advantage (Harb et al. 2018): a margin, in
    /// the task's reward units (+1 a checkpoint), that an option must lose by before it is
    /// terminated. Chosen: 0.01 (PPOC's code: 0, which lets options dissolve into switching
    /// every step wherever the critic cannot tell them apart, i.e. early in sparse tasks).
    pub deliberation_cost: f32,
    /// Entropy bonus of the policy over options (PPOC's code: 0.01).
    pub option_entropy_coef: f32,
    /// Global gradient-norm clip, per network (baselines: 0.5 over the one shared loss).
    pub max_grad_norm: f32,
    /// Initial log σ of every option's Gaussian (baselines: 0, σ = 1 on actions in [−1, 1]).
    pub init_log_std: f32,
}

impl Default for PpocConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            options: 4,
            hidden: vec![64, 64],
            lr: 3e-4,
            termination_lr: 3e-4,
            clip: 0.2,
            epochs: 10,
            minibatches: 32,
            gamma: 0.99,
            lambda: 0.95,
            deliberation_cost: 0.01,
            option_entropy_coef: 0.01,
            max_grad_norm: 0.5,
            init_log_std: 0.0,
        }
    }
}

impl PpocConfig {
    /// Checks values that parse but cannot run; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        at_least_one(&[
            ("ppoc.options", self.options),
            ("ppoc.epochs", self.epochs),
            ("ppoc.minibatches", self.minibatches),
        ])?;
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return refuse("ppoc.hidden", "must list one or more non-zero widths");
        }
        // A zero rate is allowed: it is how a test shows that learning, not luck, solves a task.
        let rates = [("ppoc.lr", self.lr), ("ppoc.termination_lr", self.termination_lr)];
        each(&rates, |v| v.is_finite() && v >= 0.0, "must be a finite number ≥ 0")?;
        if !(self.clip.is_finite() && self.clip > 0.0 && self.clip < 1.0) {
            return refuse("ppoc.clip", "must be in (0, 1)");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return refuse("ppoc.gamma", "must be in (0, 1]");
        }
        if !(0.0..=1.0).contains(&self.lambda) {
            return refuse("ppoc.lambda", "must be in [0, 1]");
        }
        let finite = [
            ("ppoc.deliberation_cost", self.deliberation_cost),
            ("ppoc.option_entropy_coef", self.option_entropy_coef),
            ("ppoc.init_log_std", self.init_log_std),
        ];
        each(&finite, f32::is_finite, "must be a finite number")?;
        if self.option_entropy_coef < 0.0 {
            return refuse("ppoc.option_entropy_coef", "must be ≥ 0");
        }
        if self.max_grad_norm.is_nan() || self.max_grad_norm <= 0.0 {
            return refuse("ppoc.max_grad_norm", "must be > 0 (inf for no clip)");
        }
        Ok(())
    }
}
