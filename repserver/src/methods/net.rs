//! Pieces the learned baselines share: a small network with its optimiser ([`Net`]), the
//! standardisation statistics of reconstruction targets ([`Standardiser`]), minibatch sampling
//! ([`Minibatch`]), the latent forward-model term of `predictive` and `inverse`
//! ([`forward_model_term`]) and the row and loss helpers their gradients are built from.

use super::{params_state, restore_params, take};
use crate::dataset::{Dataset, Split, Transitions};
use arcrl_shared::nn::{Activation, Adam, Mlp, MlpWork};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// A network with its optimiser and a gradient accumulator (a loss may use it more than once).
pub(super) struct Net {
    /// The network.
    pub(super) mlp: Mlp,
    /// Its flat parameters.
    pub(super) params: Vec<f32>,
    adam: Adam,
    work: MlpWork,
    grad: Vec<f32>,
    /// Parameter gradient accumulated since the last [`Net::step`] or [`Net::discard`].
    pub(super) acc: Vec<f32>,
}

impl Net {
    /// `mlp` with freshly initialised parameters and an Adam optimiser at `lr`.
    pub(super) fn new(mlp: Mlp, rng: &mut Rng, lr: f32) -> Self {
        let params = mlp.init(rng, 1.0);
        let n = params.len();
        Self {
            mlp,
            params,
            adam: Adam::new(n, lr),
            work: MlpWork::default(),
            grad: vec![0.0; n],
            acc: vec![0.0; n],
        }
    }

    /// A ReLU network `din → hidden… → dout` with a linear output.
    pub(super) fn mlp(din: usize, hidden: &[usize], dout: usize) -> Mlp {
        let mut sizes = vec![din];
        sizes.extend_from_slice(hidden);
        sizes.push(dout);
        Mlp::new(&sizes, Activation::Relu)
    }

    /// Forward pass of the rows of `x`, cached for [`Net::backward`].
    pub(super) fn forward(&mut self, x: &[f32]) -> Vec<f32> {
        let rows = x.len() / self.mlp.input_dim();
        let mut out = vec![0.0; rows * self.mlp.output_dim()];
        self.mlp.forward(&self.params, x, rows, &mut self.work, &mut out);
        out
    }

    /// Adds the parameter gradient of the last forward pass to the accumulator; returns the
    /// gradient with respect to its input.
    pub(super) fn backward(&mut self, grad_out: &[f32]) -> Vec<f32> {
        let mut gi = vec![0.0; grad_out.len() / self.mlp.output_dim() * self.mlp.input_dim()];
        self.mlp.backward(&self.params, &mut self.work, grad_out, &mut self.grad, Some(&mut gi));
        self.acc.iter_mut().zip(&self.grad).for_each(|(a, g)| *a += g);
        gi
    }

    /// One Adam step along the accumulated gradient, which it then clears.
    pub(super) fn step(&mut self) {
        self.adam.step(&mut self.params, &self.acc);
        self.discard();
    }

    /// Clears the accumulated gradient (after a loss evaluated only for its value).
    pub(super) fn discard(&mut self) {
        self.acc.iter_mut().for_each(|a| *a = 0.0);
    }

    /// Its parameters and optimiser as tensors `name`, `name.adam_*`.
    pub(super) fn state(&self, name: &str) -> Vec<(String, Vec<f32>)> {
        params_state(name, &self.params, &self.adam)
    }

    /// Restores what [`Net::state`] wrote.
    pub(super) fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>, name: &str) -> Result<(), String> {
        restore_params(t, name, &mut self.params, &mut self.adam)
    }
}

/// Per-dimension mean and standard deviation of the training states at the first refit:
/// reconstructions target standardised states, so no state dimension's scale dominates and a
/// small-variance state space does not make the VAE collapse to its prior. Taken once, so the
/// targets do not move between refits.
pub(super) struct Standardiser {
    state_dim: usize,
    stats: Option<(Vec<f32>, Vec<f32>)>,
}

impl Standardiser {
    /// No statistics yet, for states of `state_dim`.
    pub(super) fn new(state_dim: usize) -> Self {
        Self { state_dim, stats: None }
    }

    /// Takes the statistics of the training states of `data`, unless they were taken already.
    pub(super) fn take_once(&mut self, data: &Dataset) {
        if self.stats.is_some() {
            return;
        }
        let all = data.all_states(Split::Train);
        let (sd, n) = (self.state_dim, (all.len() / self.state_dim).max(1) as f64);
        let mut mean = vec![0.0f64; sd];
        let mut sq = vec![0.0f64; sd];
        for (i, &s) in all.iter().enumerate() {
            mean[i % sd] += s as f64 / n;
            sq[i % sd] += (s as f64).powi(2) / n;
        }
        let std = (0..sd).map(|d| ((sq[d] - mean[d] * mean[d]).max(0.0).sqrt() as f32).max(1e-3)).collect();
        self.stats = Some((mean.iter().map(|&m| m as f32).collect(), std));
    }

    /// `states` standardised with the stored statistics.
    pub(super) fn apply(&self, states: &[f32]) -> Vec<f32> {
        let (mean, std) = self.stats.as_ref().expect("statistics taken at the first refit");
        let sd = self.state_dim;
        states.iter().enumerate().map(|(i, s)| (s - mean[i % sd]) / std[i % sd]).collect()
    }

    /// The statistics as tensors `norm_mean`, `norm_std` (none before the first refit).
    pub(super) fn state(&self) -> Vec<(String, Vec<f32>)> {
        match &self.stats {
            Some((mean, std)) => vec![("norm_mean".into(), mean.clone()), ("norm_std".into(), std.clone())],
            None => vec![],
        }
    }

    /// Restores what [`Standardiser::state`] wrote; without both tensors, no statistics.
    pub(super) fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        self.stats = match (t.contains_key("norm_mean"), t.contains_key("norm_std")) {
            (true, true) => {
                Some((take(t, "norm_mean", self.state_dim)?, take(t, "norm_std", self.state_dim)?))
            }
            _ => None,
        };
        Ok(())
    }
}

/// One minibatch of a baseline's objective.
pub(super) struct Minibatch {
    /// Transitions (s_t, a_t, s_{t+1}).
    pub(super) tr: Transitions,
    /// Random states s_a of the pairs (a, b) and then s_b, `2 × n × state_dim` (slowness only;
    /// empty otherwise).
    pub(super) pairs: Vec<f32>,
}

impl Minibatch {
    /// `n` transitions of `split` and, `with_pairs`, `n` pairs of random states of it.
    pub(super) fn sample(data: &Dataset, split: Split, n: usize, with_pairs: bool, rng: &mut Rng) -> Self {
        let tr = data.sample_transitions(split, n, rng);
        let pairs = if with_pairs { data.sample_states(split, 2 * n, rng) } else { Vec::new() };
        Self { tr, pairs }
    }
}

/// Encodes [s_t; s_{t+1}] and adds the latent forward-model term β ‖f(z_t, a_t) − z_{t+1}‖²
/// with its gradient in `f`. Returns the codes `z` (`2n × k`: z_t rows, then z_{t+1} rows), the
/// term's gradient with respect to them (for the caller to add its own term to before
/// `enc.backward`) and the term's value.
pub(super) fn forward_model_term(
    enc: &mut Net,
    f: &mut Net,
    tr: &Transitions,
    beta: f32,
) -> (Vec<f32>, Vec<f32>, f32) {
    let k = enc.mlp.output_dim();
    let ad = f.mlp.input_dim() - k;
    let n = tr.states.len() / enc.mlp.input_dim();
    let mut x = tr.states.clone();
    x.extend_from_slice(&tr.next_states);
    let z = enc.forward(&x);
    let (z0, z1) = z.split_at(n * k);
    let mut dz = vec![0.0; z.len()];
    let (fwd, g) = mse(&f.forward(&concat(z0, k, &tr.actions, ad)), z1, n, beta);
    let (dz0, _) = split_cols(&f.backward(&g), k, ad);
    for i in 0..n * k {
        dz[i] += dz0[i];
        dz[n * k + i] -= g[i];
    }
    (z, dz, fwd)
}

/// Rows of `a` (width `wa`) and `b` (width `wb`) side by side.
pub(super) fn concat(a: &[f32], wa: usize, b: &[f32], wb: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    for (ra, rb) in a.chunks_exact(wa).zip(b.chunks_exact(wb.max(1))) {
        out.extend_from_slice(ra);
        out.extend_from_slice(&rb[..wb]);
    }
    out
}

/// Splits rows of width `wa + wb` into their two column blocks.
pub(super) fn split_cols(x: &[f32], wa: usize, wb: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for r in x.chunks_exact(wa + wb) {
        a.extend_from_slice(&r[..wa]);
        b.extend_from_slice(&r[wa..]);
    }
    (a, b)
}

/// Mean over rows of ‖pred − target‖², and its gradient with respect to `pred`, times `w`.
pub(super) fn mse(pred: &[f32], target: &[f32], rows: usize, w: f32) -> (f32, Vec<f32>) {
    let scale = w / rows as f32;
    let loss = pred.iter().zip(target).map(|(p, t)| (p - t) * (p - t)).sum::<f32>() * scale;
    (loss, pred.iter().zip(target).map(|(p, t)| 2.0 * scale * (p - t)).collect())
}

/// log σ² of q(z|s), one value per latent dimension, with its optimiser.
pub(super) struct LogVar {
    /// log σ².
    pub(super) values: Vec<f32>,
    adam: Adam,
    /// Gradient of the last loss evaluation.
    pub(super) grad: Vec<f32>,
}

impl LogVar {
    /// σ = 1 for `k` latent dimensions, Adam at `lr`.
    pub(super) fn new(k: usize, lr: f32) -> Self {
        Self { values: vec![0.0; k], adam: Adam::new(k, lr), grad: vec![0.0; k] }
    }

    /// One Adam step along the gradient of the last loss evaluation.
    pub(super) fn step(&mut self) {
        self.adam.step(&mut self.values, &self.grad);
    }

    /// As tensors `log_var`, `log_var.adam_*`.
    pub(super) fn state(&self) -> Vec<(String, Vec<f32>)> {
        params_state("log_var", &self.values, &self.adam)
    }

    /// Restores what [`LogVar::state`] wrote.
    pub(super) fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        restore_params(t, "log_var", &mut self.values, &mut self.adam)
    }
}
