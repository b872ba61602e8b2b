//! The goal-conditioned Gaussian policy of the paper: mean MLP on concat(state, goal), a learned
//! state-independent diagonal log-std, Σ = I at the start.

use super::mlp::{Activation, Mlp, MlpWork};
use super::rows::Rows;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

const LOG_2PI: f32 = 1.837_877_1;

/// π(a | s, g) = N(μ_θ(s, g), diag(σ²)), parameters `[mean-MLP params | log σ]` in one flat vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GaussianPolicy {
    /// The mean network; its input is `state_dim + goal_dim`, its output `act_dim`.
    pub mean: Mlp,
    /// Action dimension.
    pub act_dim: usize,
}

impl GaussianPolicy {
    /// The paper's policy: tanh MLP with `hidden` widths (default 150-100-50) on concat(s, g).
    pub fn new(input_dim: usize, act_dim: usize, hidden: &[usize]) -> Self {
        let mut sizes = vec![input_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(act_dim);
        Self { mean: Mlp::new(&sizes, Activation::Tanh), act_dim }
    }

    /// Input width (state + goal).
    pub fn input_dim(&self) -> usize {
        self.mean.input_dim()
    }

    /// Flat parameter count: the mean network plus `act_dim` log-stds.
    pub fn num_params(&self) -> usize {
        self.mean.num_params() + self.act_dim
    }

    /// Initial parameters: small output layer (mean ≈ 0) and log σ = 0 (Σ = I).
    pub fn init(&self, rng: &mut Rng) -> Vec<f32> {
        let mut p = self.mean.init(rng, 0.01);
        p.extend(std::iter::repeat_n(0.0, self.act_dim));
        p
    }

    /// Splits the flat vector into (mean-network params, log σ).
    pub fn split<'a>(&self, params: &'a [f32]) -> (&'a [f32], &'a [f32]) {
        params.split_at(self.mean.num_params())
    }

    /// Means for `rows` inputs, written to `mean_out`; activations cached in `work`.
    pub fn forward(
        &self,
        params: &[f32],
        inputs: &[f32],
        rows: usize,
        work: &mut MlpWork,
        mean_out: &mut [f32],
    ) {
        let (w, _) = self.split(params);
        self.mean.forward(w, inputs, rows, work, mean_out);
    }

    /// [`GaussianPolicy::forward`] on inputs from any [`Rows`] source.
    pub fn forward_rows(&self, params: &[f32], inputs: &dyn Rows, work: &mut MlpWork, mean_out: &mut [f32]) {
        let (w, _) = self.split(params);
        self.mean.forward_rows(w, inputs, work, mean_out);
    }

    /// Samples `a = μ + σ ⊙ ξ`, ξ ~ N(0, I), for each row of `means`.
    pub fn sample(&self, params: &[f32], means: &[f32], rng: &mut Rng, actions: &mut [f32]) {
        let (_, log_std) = self.split(params);
        for (row, (m, a)) in means.chunks(self.act_dim).zip(actions.chunks_mut(self.act_dim)).enumerate() {
            let _ = row;
            for d in 0..self.act_dim {
                a[d] = m[d] + log_std[d].exp() * rng.normal();
            }
        }
    }
}

/// log N(a; μ, diag(exp(log σ)²)).
pub fn log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let mut lp = 0.0;
    for ((a, m), ls) in action.iter().zip(mean).zip(log_std) {
        let z = (a - m) * (-ls).exp();
        lp += -0.5 * z * z - ls - 0.5 * LOG_2PI;
    }
    lp
}

/// Differential entropy of a diagonal Gaussian: Σ (log σ + ½ log 2πe).
pub fn entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|ls| ls + 0.5 * (LOG_2PI + 1.0)).sum()
}

/// Closed-form KL(N(μ₁, σ₁²) ‖ N(μ₂, σ₂²)) for diagonal Gaussians.
pub fn kl(mean1: &[f32], log_std1: &[f32], mean2: &[f32], log_std2: &[f32]) -> f32 {
    let mut k = 0.0;
    for d in 0..mean1.len() {
        let (v1, v2) = ((2.0 * log_std1[d]).exp(), (2.0 * log_std2[d]).exp());
        let dm = mean1[d] - mean2[d];
        k += log_std2[d] - log_std1[d] + (v1 + dm * dm) / (2.0 * v2) - 0.5;
    }
    k
}
