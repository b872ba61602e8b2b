//! The policy of every learner: an MLP on the policy input with a distribution head.
//!
//! - Gaussian (the paper's goal-conditioned policy): the MLP gives the mean of a diagonal
//!   Gaussian with a learned state-independent log-std (Σ = I at the start); parameters
//!   `[MLP | log σ]`. Densities in [`super::gaussian`].
//! - Categorical (a high-level policy choosing one of k options): the MLP gives k logits of a
//!   softmax; parameters `[MLP]`, and an action is one `f32` holding the chosen index. Densities
//!   in [`super::categorical`].

use super::categorical;
use super::gaussian;
use super::mlp::{Activation, Mlp, MlpWork};
use super::rows::Rows;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// The distribution the network's outputs parameterise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Head {
    /// N(μ_θ(x), diag(σ²)): outputs are the mean, a log-std per action dimension follows the MLP.
    #[default]
    Gaussian,
    /// softmax(l_θ(x)) over `classes` options: outputs are the logits, the action is one index.
    Categorical {
        /// Number of options k.
        classes: usize,
    },
}

/// π(a | x) with parameters `[MLP params | head params]` in one flat vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    /// The network: mean (Gaussian) or logits (categorical). Its input is the policy input
    /// (e.g. `state_dim + goal_dim`), its output [`Policy::output_dim`].
    pub mean: Mlp,
    /// Floats per action: the action dimension (Gaussian), 1 (categorical: the index).
    pub act_dim: usize,
    /// The distribution head; absent in data serialized before heads existed, hence Gaussian.
    #[serde(default)]
    pub head: Head,
}

impl Policy {
    /// The paper's policy: tanh MLP with `hidden` widths (default 150-100-50) on concat(s, g).
    pub fn gaussian(input_dim: usize, act_dim: usize, hidden: &[usize]) -> Self {
        Self { mean: tanh_mlp(input_dim, hidden, act_dim), act_dim, head: Head::Gaussian }
    }

    /// A categorical policy over `classes` options: tanh MLP with `hidden` widths giving the logits.
    pub fn categorical(input_dim: usize, classes: usize, hidden: &[usize]) -> Self {
        assert!(classes >= 1, "a categorical policy needs at least one option");
        Self { mean: tanh_mlp(input_dim, hidden, classes), act_dim: 1, head: Head::Categorical { classes } }
    }

    /// The number of options of a categorical policy, None for a Gaussian.
    pub fn classes(&self) -> Option<usize> {
        match self.head {
            Head::Gaussian => None,
            Head::Categorical { classes } => Some(classes),
        }
    }

    /// Whether the head is Gaussian (what D_act and Gaussian-only code require).
    pub fn is_gaussian(&self) -> bool {
        self.head == Head::Gaussian
    }

    /// Input width (state + goal).
    pub fn input_dim(&self) -> usize {
        self.mean.input_dim()
    }

    /// Network outputs per row: `act_dim` means (Gaussian) or `classes` logits (categorical).
    pub fn output_dim(&self) -> usize {
        self.mean.output_dim()
    }

    /// Parameters after the network's: `act_dim` log-stds (Gaussian), none (categorical).
    pub fn head_params(&self) -> usize {
        match self.head {
            Head::Gaussian => self.act_dim,
            Head::Categorical { .. } => 0,
        }
    }

    /// Flat parameter count: the network plus [`Policy::head_params`].
    pub fn num_params(&self) -> usize {
        self.mean.num_params() + self.head_params()
    }

    /// Initial parameters: a small output layer (Gaussian mean ≈ 0, categorical logits ≈ 0, i.e.
    /// near-uniform probabilities) and, for a Gaussian, log σ = 0 (Σ = I).
    pub fn init(&self, rng: &mut Rng) -> Vec<f32> {
        let mut p = self.mean.init(rng, 0.01);
        p.extend(std::iter::repeat_n(0.0, self.head_params()));
        p
    }

    /// [`Policy::init`] with orthogonal weights ([`Mlp::init_orthogonal`], output gain 0.01).
    pub fn init_orthogonal(&self, rng: &mut Rng) -> Vec<f32> {
        let mut p = self.mean.init_orthogonal(rng, 0.01);
        p.extend(std::iter::repeat_n(0.0, self.head_params()));
        p
    }

    /// Splits the flat vector into (network params, head params): log σ for a Gaussian, empty
    /// for a categorical.
    pub fn split<'a>(&self, params: &'a [f32]) -> (&'a [f32], &'a [f32]) {
        params.split_at(self.mean.num_params())
    }

    /// Network outputs ([`Policy::output_dim`] per row) for `rows` inputs, written to `out`;
    /// activations cached in `work`.
    pub fn forward(&self, params: &[f32], inputs: &[f32], rows: usize, work: &mut MlpWork, out: &mut [f32]) {
        let (w, _) = self.split(params);
        self.mean.forward(w, inputs, rows, work, out);
    }

    /// [`Policy::forward`] on inputs from any [`Rows`] source.
    pub fn forward_rows(&self, params: &[f32], inputs: &dyn Rows, work: &mut MlpWork, out: &mut [f32]) {
        let (w, _) = self.split(params);
        self.mean.forward_rows(w, inputs, work, out);
    }

    /// Samples one action per row of `outputs` (from [`Policy::forward`]) into `actions`
    /// (`act_dim` per row): `a = μ + σ ⊙ ξ`, ξ ~ N(0, I) (Gaussian), or an index drawn from
    /// softmax(logits), written as an `f32` (categorical).
    pub fn sample(&self, params: &[f32], outputs: &[f32], rng: &mut Rng, actions: &mut [f32]) {
        let (od, ad) = (self.output_dim(), self.act_dim);
        assert_eq!(outputs.len() / od, actions.len() / ad, "rows of outputs and actions");
        match self.head {
            Head::Gaussian => {
                let (_, log_std) = self.split(params);
                for (m, a) in outputs.chunks(ad).zip(actions.chunks_mut(ad)) {
                    for d in 0..ad {
                        a[d] = m[d] + log_std[d].exp() * rng.normal();
                    }
                }
            }
            Head::Categorical { .. } => {
                for (l, a) in outputs.chunks(od).zip(actions.iter_mut()) {
                    *a = categorical::sample(l, rng) as f32;
                }
            }
        }
    }

    /// The deterministic action of each row of `outputs` (evaluation): the mean (Gaussian) or
    /// the most probable index (categorical).
    pub fn mode(&self, outputs: &[f32], actions: &mut [f32]) {
        match self.head {
            Head::Gaussian => actions.copy_from_slice(outputs),
            Head::Categorical { .. } => {
                assert_eq!(outputs.len() / self.output_dim(), actions.len(), "rows of outputs and actions");
                for (l, a) in outputs.chunks(self.output_dim()).zip(actions.iter_mut()) {
                    *a = categorical::argmax(l) as f32;
                }
            }
        }
    }

    /// log π(a | x) of one action row (`act_dim` floats) given that row's network outputs.
    /// Panics if a categorical action is not an index in `[0, classes)`.
    pub fn log_prob(&self, params: &[f32], action: &[f32], output: &[f32]) -> f32 {
        match self.head {
            Head::Gaussian => gaussian::log_prob(action, output, self.split(params).1),
            Head::Categorical { classes } => {
                categorical::log_prob(output, categorical::action_index(action[0], classes))
            }
        }
    }
}

/// A tanh MLP `input → hidden… → output`.
fn tanh_mlp(input_dim: usize, hidden: &[usize], output_dim: usize) -> Mlp {
    let mut sizes = vec![input_dim];
    sizes.extend_from_slice(hidden);
    sizes.push(output_dim);
    Mlp::new(&sizes, Activation::Tanh)
}
