//! The value baseline: a tanh MLP V(s, g) regressed on λ-returns with Adam minibatches.

use arcrl_shared::config::ValueConfig;
use arcrl_shared::nn::{Activation, Adam, Mlp, MlpWork, Rows};
use arcrl_shared::rng::Rng;

/// V(x) with its parameters, optimiser and buffers.
pub struct ValueFunction {
    /// The network (input = policy input, output 1).
    pub mlp: Mlp,
    /// Flat parameters.
    pub params: Vec<f32>,
    /// Optimiser state (checkpointed with the learner).
    pub adam: Adam,
    cfg: ValueConfig,
    work: MlpWork,
    xb: Vec<f32>,
    yb: Vec<f32>,
    out: Vec<f32>,
    grad: Vec<f32>,
}

impl ValueFunction {
    /// A fresh value function for inputs of width `input_dim`.
    pub fn new(input_dim: usize, cfg: &ValueConfig, rng: &mut Rng) -> Self {
        let mut sizes = vec![input_dim];
        sizes.extend_from_slice(&cfg.hidden);
        sizes.push(1);
        let mlp = Mlp::new(&sizes, Activation::Tanh);
        let params = mlp.init(rng, 1.0);
        let adam = Adam::new(params.len(), cfg.lr);
        Self {
            mlp,
            params,
            adam,
            cfg: cfg.clone(),
            work: MlpWork::default(),
            xb: vec![],
            yb: vec![],
            out: vec![],
            grad: vec![],
        }
    }

    /// Predictions, one per input row.
    pub fn predict(&mut self, inputs: &dyn Rows) -> Vec<f32> {
        let mut out = vec![0.0; inputs.len()];
        self.mlp.forward_rows(&self.params, inputs, &mut self.work, &mut out);
        out
    }

    /// Minimises the mean squared error to `targets`; returns the final epoch's mean loss.
    pub fn fit(&mut self, inputs: &dyn Rows, targets: &[f32], rng: &mut Rng) -> f32 {
        let rows = targets.len();
        assert_eq!(inputs.len(), rows, "value targets per input row");
        let din = self.mlp.input_dim();
        let mut order: Vec<usize> = (0..rows).collect();
        let mb = self.cfg.minibatch.min(rows).max(1);
        self.grad.resize(self.params.len(), 0.0);
        let mut last = 0.0;
        for _ in 0..self.cfg.epochs {
            for i in (1..rows).rev() {
                order.swap(i, rng.below(i + 1));
            }
            let mut loss_sum = 0.0f64;
            for chunk in order.chunks(mb) {
                let n = chunk.len();
                self.xb.resize(n * din, 0.0);
                self.yb.clear();
                for (k, &r) in chunk.iter().enumerate() {
                    inputs.copy_rows(r, &mut self.xb[k * din..(k + 1) * din]);
                    self.yb.push(targets[r]);
                }
                self.out.resize(n, 0.0);
                self.mlp.forward(&self.params, &self.xb, n, &mut self.work, &mut self.out);
                for (o, y) in self.out.iter_mut().zip(&self.yb) {
                    let e = *o - y;
                    loss_sum += (e * e) as f64;
                    *o = 2.0 * e / n as f32; // d(mean squared error)/d output
                }
                self.mlp.backward(&self.params, &mut self.work, &self.out, &mut self.grad, None);
                self.adam.step(&mut self.params, &self.grad);
            }
            last = (loss_sum / rows as f64) as f32;
        }
        last
    }
}
