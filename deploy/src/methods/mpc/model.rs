//! Model-based control, the paper's comparison for reach-while-avoid (§6.6, after Nagabandi et
//! al. 2017, "Neural network dynamics for model-based deep RL"): an MLP dynamics model
//! f(s, a) ≈ s' − s fitted by regression on transitions, and random-shooting MPC that rolls K
//! uniformly random action sequences of H steps through the model, scores each by the task's known
//! reward of the imagined states, executes the first action of the best and replans every step.
//!
//! The model's inputs and its Δs targets are standardised with the statistics of the data it is
//! fitted on (refreshed at every fit, as Nagabandi et al. do on their aggregated data).

pub use arcrl_shared::config::MpcConfig;
use arcrl_shared::nn::moments::column_moments;
use arcrl_shared::nn::{Activation, Adam, InferScratch, Mlp, MlpWork};
use arcrl_shared::rng::Rng;

/// Transitions (s, a, s') in flat row-major buffers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Transitions {
    /// State width.
    pub state_dim: usize,
    /// Action width.
    pub action_dim: usize,
    /// `len × state_dim`.
    pub states: Vec<f32>,
    /// `len × action_dim`.
    pub actions: Vec<f32>,
    /// `len × state_dim`.
    pub next_states: Vec<f32>,
}

impl Transitions {
    /// No transitions of states of `state_dim` and actions of `action_dim`.
    pub fn new(state_dim: usize, action_dim: usize) -> Self {
        Self { state_dim, action_dim, ..Self::default() }
    }

    /// How many transitions.
    pub fn len(&self) -> usize {
        self.actions.len() / self.action_dim.max(1)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Adds one transition.
    pub fn push(&mut self, state: &[f32], action: &[f32], next_state: &[f32]) {
        assert_eq!(
            (state.len(), action.len(), next_state.len()),
            (self.state_dim, self.action_dim, self.state_dim),
            "transition widths"
        );
        self.states.extend_from_slice(state);
        self.actions.extend_from_slice(action);
        self.next_states.extend_from_slice(next_state);
    }

    /// Adds the T transitions of a trajectory of `(T+1) × state_dim` states and `T × action_dim` actions.
    pub fn push_trajectory(&mut self, states: &[f32], actions: &[f32]) {
        let (sd, ad) = (self.state_dim, self.action_dim);
        for (t, a) in actions.chunks_exact(ad).enumerate() {
            self.push(&states[t * sd..(t + 1) * sd], a, &states[(t + 1) * sd..(t + 2) * sd]);
        }
    }

    /// Adds every transition of `other`.
    pub fn extend(&mut self, other: &Transitions) {
        assert_eq!((self.state_dim, self.action_dim), (other.state_dim, other.action_dim), "widths");
        self.states.extend_from_slice(&other.states);
        self.actions.extend_from_slice(&other.actions);
        self.next_states.extend_from_slice(&other.next_states);
    }
}

/// Per-column mean and standard deviation (floored so that constant columns stay finite).
fn column_stats(rows: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let (mean, var) = column_moments(rows, width);
    let std = var.iter().map(|v| v.sqrt().max(1e-6) as f32).collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

/// Reusable buffers of [`Dynamics::predict`].
#[derive(Default, Clone)]
pub struct PredictScratch {
    input: Vec<f32>,
    output: Vec<f32>,
    infer: InferScratch,
}

/// The dynamics model: a ReLU MLP from standardised (s, a) to standardised s' − s.
#[derive(Debug, Clone)]
pub struct Dynamics {
    /// The network's shape.
    pub net: Mlp,
    /// Its flat parameters.
    pub params: Vec<f32>,
    state_dim: usize,
    action_dim: usize,
    in_mean: Vec<f32>,
    in_std: Vec<f32>,
    out_mean: Vec<f32>,
    out_std: Vec<f32>,
    adam: Adam,
}

impl Dynamics {
    /// An unfitted model (identity standardisation until the first fit).
    pub fn new(state_dim: usize, action_dim: usize, hidden: &[usize], lr: f32, rng: &mut Rng) -> Self {
        let mut sizes = vec![state_dim + action_dim];
        sizes.extend_from_slice(hidden);
        sizes.push(state_dim);
        let net = Mlp::new(&sizes, Activation::Relu);
        let params = net.init(rng, 1.0);
        let adam = Adam::new(params.len(), lr);
        let din = state_dim + action_dim;
        Self {
            net,
            params,
            state_dim,
            action_dim,
            in_mean: vec![0.0; din],
            in_std: vec![1.0; din],
            out_mean: vec![0.0; state_dim],
            out_std: vec![1.0; state_dim],
            adam,
        }
    }

    /// Sets the input and Δs statistics to those of `data`.
    fn standardise_on(&mut self, data: &Transitions) {
        let (sd, ad, n) = (self.state_dim, self.action_dim, data.len());
        let mut inputs = Vec::with_capacity(n * (sd + ad));
        for i in 0..n {
            inputs.extend_from_slice(&data.states[i * sd..(i + 1) * sd]);
            inputs.extend_from_slice(&data.actions[i * ad..(i + 1) * ad]);
        }
        (self.in_mean, self.in_std) = column_stats(&inputs, sd + ad);
        let deltas: Vec<f32> = data.next_states.iter().zip(&data.states).map(|(b, a)| b - a).collect();
        (self.out_mean, self.out_std) = column_stats(&deltas, sd);
    }

    /// Standardised inputs and Δs targets of transitions `idx` of `data`.
    fn rows(&self, data: &Transitions, idx: &[usize], input: &mut Vec<f32>, target: &mut Vec<f32>) {
        let (sd, ad) = (self.state_dim, self.action_dim);
        input.clear();
        target.clear();
        for &i in idx {
            let (s, a) = (&data.states[i * sd..(i + 1) * sd], &data.actions[i * ad..(i + 1) * ad]);
            for (j, &x) in s.iter().chain(a).enumerate() {
                input.push((x - self.in_mean[j]) / self.in_std[j]);
            }
            let next = &data.next_states[i * sd..(i + 1) * sd];
            for (j, (b, a)) in next.iter().zip(s).enumerate() {
                target.push((b - a - self.out_mean[j]) / self.out_std[j]);
            }
        }
    }

    /// Fits the model to `data`: `epochs` shuffled passes of Adam steps on minibatches of `batch`,
    /// warm-started from the current weights. Returns the mean squared error (standardised units,
    /// averaged over the state's coordinates) of the last pass.
    pub fn fit(&mut self, data: &Transitions, epochs: usize, batch: usize, rng: &mut Rng) -> f32 {
        assert_eq!((data.state_dim, data.action_dim), (self.state_dim, self.action_dim), "data widths");
        let n = data.len();
        if n == 0 {
            return f32::NAN;
        }
        self.standardise_on(data);
        let sd = self.state_dim;
        let mut order: Vec<usize> = (0..n).collect();
        let (mut input, mut target) = (Vec::new(), Vec::new());
        let mut work = MlpWork::default();
        let mut out = Vec::new();
        let mut grad_out = Vec::new();
        let mut grad = vec![0.0; self.params.len()];
        let mut last = f32::NAN;
        for _ in 0..epochs {
            // Fisher–Yates with the run's stream: the same data and seed give the same model.
            for i in (1..n).rev() {
                order.swap(i, rng.below(i + 1));
            }
            let (mut sum, mut rows) = (0.0f64, 0usize);
            for idx in order.chunks(batch.max(1)) {
                self.rows(data, idx, &mut input, &mut target);
                out.resize(idx.len() * sd, 0.0);
                self.net.forward(&self.params, &input, idx.len(), &mut work, &mut out);
                let scale = 2.0 / (idx.len() * sd) as f32;
                grad_out.clear();
                grad_out.extend(out.iter().zip(&target).map(|(o, t)| scale * (o - t)));
                sum += out.iter().zip(&target).map(|(o, t)| ((o - t) * (o - t)) as f64).sum::<f64>();
                rows += idx.len();
                self.net.backward(&self.params, &mut work, &grad_out, &mut grad, None);
                self.adam.step(&mut self.params, &grad);
            }
            last = (sum / (rows * sd) as f64) as f32;
        }
        last
    }

    /// Mean squared one-step error on `data` in the model's current standardised units: how well
    /// it predicts transitions (e.g. fresh ones it was not fitted on).
    pub fn mse(&self, data: &Transitions) -> f32 {
        let n = data.len();
        if n == 0 {
            return f32::NAN;
        }
        let idx: Vec<usize> = (0..n).collect();
        let (mut input, mut target) = (Vec::new(), Vec::new());
        self.rows(data, &idx, &mut input, &mut target);
        let mut out = vec![0.0; n * self.state_dim];
        self.net.infer(&self.params, &input, &mut out, &mut InferScratch::default());
        let sum: f64 = out.iter().zip(&target).map(|(o, t)| ((o - t) * (o - t)) as f64).sum();
        (sum / (n * self.state_dim) as f64) as f32
    }

    /// Predicted next states of `rows` (state, action) pairs, on the calling thread.
    pub fn predict(&self, states: &[f32], actions: &[f32], next: &mut [f32], scratch: &mut PredictScratch) {
        let (sd, ad) = (self.state_dim, self.action_dim);
        let rows = states.len() / sd;
        assert_eq!((actions.len(), next.len()), (rows * ad, rows * sd), "predict widths");
        scratch.input.clear();
        for (s, a) in states.chunks_exact(sd).zip(actions.chunks_exact(ad)) {
            for (j, &x) in s.iter().chain(a).enumerate() {
                scratch.input.push((x - self.in_mean[j]) / self.in_std[j]);
            }
        }
        scratch.output.resize(rows * sd, 0.0);
        self.net.infer(&self.params, &scratch.input, &mut scratch.output, &mut scratch.infer);
        for (i, (n, s)) in next.iter_mut().zip(states).enumerate() {
            let j = i % sd;
            *n = s + scratch.output[i] * self.out_std[j] + self.out_mean[j];
        }
    }
}

/// Random-shooting MPC over a [`Dynamics`] model, with buffers reused from step to step.
pub struct Planner {
    candidates: usize,
    horizon: usize,
    /// `H × K × action_dim`: step t of every candidate is one contiguous block.
    sequences: Vec<f32>,
    states: Vec<f32>,
    next: Vec<f32>,
    returns: Vec<f32>,
    scratch: PredictScratch,
}

impl Planner {
    /// A planner scoring `candidates` sequences of `horizon` steps.
    pub fn new(candidates: usize, horizon: usize) -> Self {
        assert!(candidates > 0 && horizon > 0, "a planner needs candidates and a horizon");
        Self {
            candidates,
            horizon,
            sequences: vec![],
            states: vec![],
            next: vec![],
            returns: vec![],
            scratch: PredictScratch::default(),
        }
    }

    /// Writes into `action` the first action of the best of K action sequences drawn uniformly in
    /// `[low, high]`, each rolled H steps from `state` through `model` and scored by the sum of
    /// `reward` over the imagined states ŝ₁ … ŝ_H (a NaN score never wins).
    #[allow(clippy::too_many_arguments)]
    pub fn plan(
        &mut self,
        model: &Dynamics,
        state: &[f32],
        low: &[f32],
        high: &[f32],
        reward: &(dyn Fn(&[f32]) -> f32 + Sync),
        rng: &mut Rng,
        action: &mut [f32],
    ) {
        let (k, sd, ad) = (self.candidates, model.state_dim, model.action_dim);
        assert_eq!((state.len(), action.len(), low.len(), high.len()), (sd, ad, ad, ad), "plan widths");
        self.sequences.resize(self.horizon * k * ad, 0.0);
        for row in self.sequences.chunks_exact_mut(ad) {
            for (j, a) in row.iter_mut().enumerate() {
                *a = rng.range(low[j], high[j]);
            }
        }
        self.states.clear();
        for _ in 0..k {
            self.states.extend_from_slice(state);
        }
        self.next.resize(k * sd, 0.0);
        self.returns.clear();
        self.returns.resize(k, 0.0);
        for t in 0..self.horizon {
            let actions = &self.sequences[t * k * ad..(t + 1) * k * ad];
            model.predict(&self.states, actions, &mut self.next, &mut self.scratch);
            for (r, s) in self.returns.iter_mut().zip(self.next.chunks_exact(sd)) {
                *r += reward(s);
            }
            std::mem::swap(&mut self.states, &mut self.next);
        }
        let mut best = 0;
        for (c, &r) in self.returns.iter().enumerate() {
            if r > self.returns[best] || self.returns[best].is_nan() {
                best = c;
            }
        }
        action.copy_from_slice(&self.sequences[best * ad..(best + 1) * ad]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::env::{make_env, EnvConfig};

    /// s' = s + 0.1·a on a plane: the model learns it from random transitions.
    #[test]
    fn the_model_learns_a_linear_system_from_random_transitions() {
        let mut rng = Rng::new(3);
        let mut data = Transitions::new(2, 2);
        for _ in 0..2000 {
            let s = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            let a = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            data.push(&s, &a, &[s[0] + 0.1 * a[0], s[1] + 0.1 * a[1]]);
        }
        let mut model = Dynamics::new(2, 2, &[64, 64], 1e-3, &mut rng);
        let before = model.mse(&data);
        let after = model.fit(&data, 40, 128, &mut rng);
        assert!(after < 0.01 && after < before / 20.0, "mse {before} → {after}");
        let mut next = [0.0; 2];
        model.predict(&[0.5, -0.5], &[1.0, 1.0], &mut next, &mut PredictScratch::default());
        assert!((next[0] - 0.6).abs() < 0.02 && (next[1] + 0.4).abs() < 0.02, "{next:?}");
    }

    /// Nagabandi et al.'s loop on an open part of nav2d: random-action data, a fitted model, and
    /// MPC with the dense reward −‖s − g‖ reaching a goal 0.6 m away on the same side of the wall.
    #[test]
    fn mpc_reaches_a_goal_in_open_nav2d() {
        let mut env = make_env("nav2d-wall", &EnvConfig::default()).unwrap();
        let spec = env.spec().clone();
        let (sd, ad) = (spec.state_dim, spec.action_dim);
        let mut rng = Rng::new(7);
        let mut data = Transitions::new(sd, ad);
        let (mut s, mut next, mut a) = (vec![0.0; sd], vec![0.0; sd], vec![0.0; ad]);
        let mut goal = vec![0.0; spec.goal_dim];
        for _ in 0..40 {
            env.reset(&mut rng, &mut s);
            env.sample_goal(&mut rng, &mut goal);
            for _ in 0..spec.horizon {
                for (j, x) in a.iter_mut().enumerate() {
                    *x = rng.range(spec.action_low[j], spec.action_high[j]);
                }
                env.step(&a, &goal, &mut next).unwrap();
                data.push(&s, &a, &next);
                s.copy_from_slice(&next);
            }
        }
        let mut model = Dynamics::new(sd, ad, &[64, 64], 1e-3, &mut rng);
        model.fit(&data, 30, 256, &mut rng);

        let (start, target) = ([-0.7f32, -0.7], [-0.3f32, -0.25]);
        env.reset_to(&start).unwrap();
        s.copy_from_slice(&start);
        goal.copy_from_slice(&target);
        let reward = move |x: &[f32]| -((x[0] - target[0]).powi(2) + (x[1] - target[1]).powi(2)).sqrt();
        let mut planner = Planner::new(200, 5);
        // The straight path is 4 steps of at most 0.1 m: the fitted model's planner arrives at step
        // 5 and stays; with the model unfitted it arrives at step 12.
        let (mut first, mut last) = (None, false);
        for t in 0..spec.horizon {
            planner.plan(&model, &s, &spec.action_low, &spec.action_high, &reward, &mut rng, &mut a);
            last = env.step(&a, &goal, &mut next).unwrap().success;
            first = first.or(last.then_some(t));
            s.copy_from_slice(&next);
        }
        assert!(
            first.is_some_and(|t| t < 8) && last,
            "MPC reached at {first:?} and ended at {s:?}, goal {target:?}"
        );
    }

    #[test]
    fn settings_that_cannot_run_are_named() {
        let bad = MpcConfig { horizon: 0, ..MpcConfig::default() };
        assert!(bad.validate().unwrap_err().contains("`mpc.horizon`"));
        let bad = MpcConfig { lr: f32::NAN, ..MpcConfig::default() };
        assert!(bad.validate().unwrap_err().contains("`mpc.lr`"));
        assert!(MpcConfig::default().validate().is_ok());
    }
}
