//! The value baseline: a tanh MLP V(s, g) regressed on λ-returns with Adam minibatches,
//! optionally on standardised returns (`value.normalise_targets`).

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
    /// With `normalise_targets`: predictions are `shift + scale · network output`, the mean and
    /// standard deviation of the last fit's targets (0 and 1 otherwise; checkpointed).
    pub shift: f32,
    /// See [`ValueFunction::shift`].
    pub scale: f32,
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
            shift: 0.0,
            scale: 1.0,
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
        for v in &mut out {
            *v = self.shift + self.scale * *v;
        }
        out
    }

    /// With `normalise_targets`, moves the output statistics to those of `targets` and rescales
    /// the output layer so that every prediction stays what it was (PopArt's preserving step):
    /// the fit then starts from the old function, in units where the targets have mean 0 and sd 1.
    fn renormalise(&mut self, targets: &[f32]) {
        let n = targets.len().max(1) as f64;
        let mean = targets.iter().map(|&t| t as f64).sum::<f64>() / n;
        let var = targets.iter().map(|&t| (t as f64 - mean).powi(2)).sum::<f64>() / n;
        let (mean, sd) = (mean as f32, (var.sqrt() as f32).max(1e-6));
        let h = self.mlp.sizes[self.mlp.sizes.len() - 2];
        let len = self.params.len();
        // The output layer of one unit: h weights, then its bias, at the end of the vector.
        let ratio = self.scale / sd;
        for w in &mut self.params[len - 1 - h..len - 1] {
            *w *= ratio;
        }
        self.params[len - 1] = (self.scale * self.params[len - 1] + self.shift - mean) / sd;
        (self.shift, self.scale) = (mean, sd);
    }

    /// Minimises the mean squared error to `targets`; returns the final epoch's mean loss.
    pub fn fit(&mut self, inputs: &dyn Rows, targets: &[f32], rng: &mut Rng) -> f32 {
        let rows = targets.len();
        assert_eq!(inputs.len(), rows, "value targets per input row");
        if self.cfg.normalise_targets {
            self.renormalise(targets);
        }
        let (shift, scale) = (self.shift, self.scale);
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
                    self.yb.push((targets[r] - shift) / scale);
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
            // Reported in reward units, like the targets.
            last = (loss_sum / rows as f64) as f32 * scale * scale;
        }
        last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::nn::Dense;

    fn fitted(normalise: bool, reward_scale: f32) -> (ValueFunction, Vec<f32>, Vec<f32>) {
        let cfg = ValueConfig { normalise_targets: normalise, epochs: 20, ..ValueConfig::default() };
        let mut rng = Rng::new(4);
        let mut v = ValueFunction::new(2, &cfg, &mut rng);
        let x: Vec<f32> =
            (0..512).flat_map(|i| [(i % 32) as f32 / 16.0 - 1.0, (i / 32) as f32 / 8.0 - 1.0]).collect();
        let y: Vec<f32> = x.chunks(2).map(|p| reward_scale * (p[0] - 2.0 * p[1] - 3.0)).collect();
        for _ in 0..3 {
            v.fit(&Dense::new(&x, 2), &y, &mut rng);
        }
        (v, x, y)
    }

    fn relative_error(v: &mut ValueFunction, x: &[f32], y: &[f32]) -> f32 {
        let p = v.predict(&Dense::new(x, 2));
        let err: f32 = p.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum::<f32>();
        let var: f32 = y.iter().map(|b| b * b).sum::<f32>();
        (err / var).sqrt()
    }

    #[test]
    fn normalised_targets_fit_returns_of_any_scale() {
        // Shaped returns with α = 256 are ~10⁴ in size: raw targets are out of reach of Adam's
        // steps in a few iterations, standardised ones are not.
        let (mut raw, x, y) = fitted(false, 1000.0);
        let (mut norm, _, _) = fitted(true, 1000.0);
        let (e_raw, e_norm) = (relative_error(&mut raw, &x, &y), relative_error(&mut norm, &x, &y));
        assert!(e_norm < 0.1 && e_raw > 0.5, "relative error raw {e_raw}, normalised {e_norm}");
    }

    #[test]
    fn renormalising_keeps_every_prediction() {
        let (mut v, x, _) = fitted(true, 1.0);
        let before = v.predict(&Dense::new(&x, 2));
        let other: Vec<f32> = (0..100).map(|i| 50.0 + i as f32).collect();
        v.renormalise(&other);
        let after = v.predict(&Dense::new(&x, 2));
        for (a, b) in before.iter().zip(&after) {
            assert!((a - b).abs() < 1e-3 * (1.0 + a.abs()), "{a} → {b}");
        }
        assert!((v.shift - 99.5).abs() < 1e-3);
    }
}
