//! The VAE baseline: ‖dec(z) − ŝ‖² + β KL(q(z|s) ‖ N(0, I)), z = μ(s) + σ ⊙ ε, ŝ the state
//! standardised with the training statistics of the first refit. Choice: σ is a learned
//! state-independent vector (the paper does not give the encoder's variance head), so φ = μ is
//! one network like every other method's.

use super::baseline::Objective;
use super::net::{mse, LogVar, Minibatch, Net, Standardiser};
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;

/// The VAE's decoder z → ŝ and log-variance (the encoder μ is the baseline's).
pub(super) struct Vae {
    decoder: Net,
    log_var: LogVar,
    /// Weight β of the KL term.
    beta: f32,
}

impl Objective for Vae {
    const METHOD: Method = Method::Vae;

    fn new(sd: usize, _: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let k = cfg.latent_dim;
        Self {
            decoder: Net::new(Net::mlp(k, &cfg.hidden, sd), rng, cfg.lr),
            log_var: LogVar::new(k, cfg.lr),
            beta: cfg.vae_beta,
        }
    }

    fn loss_and_grad(&mut self, enc: &mut Net, batch: &Minibatch, norm: &Standardiser, rng: &mut Rng) -> f32 {
        let tr = &batch.tr;
        let mu = enc.forward(&tr.states);
        let (loss, dmu) = self.terms(&mu, &norm.apply(&tr.states), rng);
        enc.backward(&dmu);
        loss
    }

    fn nets(&self) -> Vec<(&'static str, &Net)> {
        vec![("aux", &self.decoder)]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)> {
        vec![("aux", &mut self.decoder)]
    }

    fn log_var(&self) -> Option<&LogVar> {
        Some(&self.log_var)
    }

    fn log_var_mut(&mut self) -> Option<&mut LogVar> {
        Some(&mut self.log_var)
    }
}

impl Vae {
    /// The VAE objective for encoder means `mu` (rows of the latent width) of states whose
    /// standardised values are `target`: its value and its gradient with respect to `mu`, the
    /// decoder's and the log-variance's gradients accumulated.
    pub(super) fn terms(&mut self, mu: &[f32], target: &[f32], rng: &mut Rng) -> (f32, Vec<f32>) {
        let k = self.log_var.values.len();
        let n = mu.len() / k;
        let log_var = &self.log_var.values;
        let eps: Vec<f32> = (0..n * k).map(|_| rng.normal()).collect();
        let sigma: Vec<f32> = log_var.iter().map(|lv| (0.5 * lv).exp()).collect();
        let z: Vec<f32> = (0..n * k).map(|i| mu[i] + sigma[i % k] * eps[i]).collect();
        let (recon, g) = mse(&self.decoder.forward(&z), target, n, 1.0);
        let dz = self.decoder.backward(&g);
        let beta = self.beta;
        let kl: f32 = (0..n * k)
            .map(|i| 0.5 * (mu[i] * mu[i] + log_var[i % k].exp() - log_var[i % k] - 1.0))
            .sum::<f32>()
            / n as f32;
        let dmu: Vec<f32> = (0..n * k).map(|i| dz[i] + beta * mu[i] / n as f32).collect();
        let mut log_var_grad = vec![0.0; k];
        for i in 0..n * k {
            log_var_grad[i % k] += dz[i] * eps[i] * 0.5 * sigma[i % k];
        }
        for (g, lv) in log_var_grad.iter_mut().zip(log_var) {
            *g += beta * 0.5 * (lv.exp() - 1.0);
        }
        self.log_var.grad = log_var_grad;
        (recon + beta * kl, dmu)
    }
}

#[cfg(test)]
mod tests {
    use super::super::baseline::assert_gradient_matches_finite_differences;
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        assert_gradient_matches_finite_differences::<Vae>(ReprConfig {
            vae_beta: 0.7,
            ..ReprConfig::default()
        });
    }
}
