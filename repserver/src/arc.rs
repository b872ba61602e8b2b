//! The ARC embedding φ: a ReLU MLP with a linear output, fitted so that ‖φ(s_i) − φ(s_j)‖₂ ≈
//! D_act(s_i, s_j) by minimising E[(‖φ(s_i) − φ(s_j)‖ − D_act(s_i, s_j))²] over pairs of the
//! D_act matrix with Adam (the paper: lr 1e-3). Each refit warm-starts from the previous φ.

use arcrl_shared::nn::{Adam, Dense, Mlp, MlpWork, Rows};
use arcrl_shared::repr::{phi_network, ReprConfig};
use arcrl_shared::rng::Rng;

/// φ: network, parameters and optimiser state.
pub struct Phi {
    /// The network: state → latent.
    pub mlp: Mlp,
    /// Flat parameters.
    pub params: Vec<f32>,
    /// Optimiser state, kept across refits (warm start).
    pub adam: Adam,
    work: MlpWork,
    z: Vec<f32>,
    grad_z: Vec<f32>,
    grad: Vec<f32>,
}

impl Phi {
    /// A fresh φ for states of `state_dim`.
    pub fn new(state_dim: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let mlp = phi_network(state_dim, cfg);
        let params = mlp.init(rng, 1.0);
        let adam = Adam::new(params.len(), cfg.lr);
        Self { mlp, params, adam, work: MlpWork::default(), z: vec![], grad_z: vec![], grad: vec![] }
    }

    /// Embeddings of `states` into `out` (`rows × latent_dim`).
    pub fn embed(&mut self, states: &dyn Rows, out: &mut [f32]) {
        self.mlp.forward_rows(&self.params, states, &mut self.work, out);
    }

    /// Mean squared error (‖φ_i − φ_j‖ − D_ij)² over every pair i < j of `states` (`N × state_dim`).
    pub fn loss(&mut self, states: &[f32], d: &[f32]) -> f32 {
        let n = states.len() / self.mlp.input_dim();
        let k = self.mlp.output_dim();
        let mut z = vec![0.0; n * k];
        self.embed(&Dense::new(states, self.mlp.input_dim()), &mut z);
        let (mut sum, mut count) = (0.0f64, 0usize);
        for i in 0..n {
            for j in i + 1..n {
                let e = dist(&z[i * k..(i + 1) * k], &z[j * k..(j + 1) * k]) - d[i * n + j];
                sum += (e * e) as f64;
                count += 1;
            }
        }
        (sum / count.max(1) as f64) as f32
    }

    /// `steps` Adam steps on random pairs of the N × N matrix `d` of `states`; returns the mean
    /// pair loss of the last step.
    pub fn fit(&mut self, states: &[f32], d: &[f32], cfg: &ReprConfig, rng: &mut Rng) -> f32 {
        let din = self.mlp.input_dim();
        let n = states.len() / din;
        assert_eq!(d.len(), n * n, "D_act matrix for {n} states");
        assert!(n >= 2, "φ needs at least two states");
        let k = self.mlp.output_dim();
        let rows = Dense::new(states, din);
        self.z.resize(n * k, 0.0);
        self.grad_z.resize(n * k, 0.0);
        self.grad.resize(self.params.len(), 0.0);
        let b = cfg.pairs_per_step;
        let mut last = 0.0;
        for _ in 0..cfg.steps_per_refit {
            self.mlp.forward_rows(&self.params, &rows, &mut self.work, &mut self.z);
            self.grad_z.iter_mut().for_each(|g| *g = 0.0);
            let mut sum = 0.0f64;
            for _ in 0..b {
                let i = rng.below(n);
                let j = (i + 1 + rng.below(n - 1)) % n;
                let (zi, zj) = (&self.z[i * k..(i + 1) * k], &self.z[j * k..(j + 1) * k]);
                let r = dist(zi, zj);
                let e = r - d[i * n + j];
                sum += (e * e) as f64;
                // d e² / d z_i = 2e (z_i − z_j) / r; the pair mean divides by b.
                let c = 2.0 * e / (r.max(1e-6) * b as f32);
                for t in 0..k {
                    let g = c * (self.z[i * k + t] - self.z[j * k + t]);
                    self.grad_z[i * k + t] += g;
                    self.grad_z[j * k + t] -= g;
                }
            }
            self.mlp.backward(&self.params, &mut self.work, &self.grad_z, &mut self.grad, None);
            self.adam.step(&mut self.params, &self.grad);
            last = (sum / b as f64) as f32;
        }
        last
    }
}

fn dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}
