//! The slowness baseline, two objectives (`repr.slowness_objective`):
//! - `paper` ([`Slowness`], the appendix's): the VAE objective on s_t plus α‖μ(s_{t+1}) − μ(s_t)‖,
//!   the reconstruction keeping μ from collapsing to a constant.
//! - `hinge` ([`SlownessHinge`]): ‖φ(s_t) − φ(s_{t+1})‖² + max(0, m − ‖φ(s_a) − φ(s_b)‖)² for
//!   random pairs (a, b), the hinge (margin `slowness_margin`) keeping random states apart.

use super::baseline::Objective;
use super::net::{LogVar, Minibatch, Net, Standardiser};
use super::vae::Vae;
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;

/// The appendix's slowness: a VAE whose encoder mean also moves little between consecutive states.
pub(super) struct Slowness {
    vae: Vae,
    /// Weight α of the slowness term.
    alpha: f32,
}

impl Objective for Slowness {
    const METHOD: Method = Method::Slowness;

    fn new(sd: usize, ad: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        Self { vae: Vae::new(sd, ad, cfg, rng), alpha: cfg.slowness_alpha }
    }

    fn loss_and_grad(&mut self, enc: &mut Net, batch: &Minibatch, norm: &Standardiser, rng: &mut Rng) -> f32 {
        let tr = &batch.tr;
        let k = enc.mlp.output_dim();
        let n = tr.states.len() / enc.mlp.input_dim();
        // One pass over [s_t; s_{t+1}].
        let mut x = tr.states.clone();
        x.extend_from_slice(&tr.next_states);
        let mu = enc.forward(&x);
        let (vae_loss, dmu_t) = self.vae.terms(&mu[..n * k], &norm.apply(&tr.states), rng);
        let mut dmu = dmu_t;
        dmu.resize(2 * n * k, 0.0);
        let mut slow = 0.0;
        for r in 0..n {
            let (a, b) = (r * k, (n + r) * k);
            let dist = (0..k).map(|t| (mu[b + t] - mu[a + t]).powi(2)).sum::<f32>().sqrt();
            slow += dist / n as f32;
            let c = self.alpha / (n as f32 * dist.max(1e-6));
            for t in 0..k {
                let g = c * (mu[b + t] - mu[a + t]);
                dmu[b + t] += g;
                dmu[a + t] -= g;
            }
        }
        enc.backward(&dmu);
        vae_loss + self.alpha * slow
    }

    fn nets(&self) -> Vec<(&'static str, &Net)> {
        self.vae.nets()
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)> {
        self.vae.nets_mut()
    }

    fn log_var(&self) -> Option<&LogVar> {
        self.vae.log_var()
    }

    fn log_var_mut(&mut self) -> Option<&mut LogVar> {
        self.vae.log_var_mut()
    }
}

/// Slowness as metric learning: the encoder alone, with the hinge's margin.
pub(super) struct SlownessHinge {
    margin: f32,
}

impl Objective for SlownessHinge {
    const METHOD: Method = Method::Slowness;
    const RANDOM_PAIRS: bool = true;

    fn new(_: usize, _: usize, cfg: &ReprConfig, _: &mut Rng) -> Self {
        Self { margin: cfg.slowness_margin }
    }

    fn loss_and_grad(&mut self, enc: &mut Net, batch: &Minibatch, _: &Standardiser, _: &mut Rng) -> f32 {
        let (tr, pairs) = (&batch.tr, &batch.pairs);
        let (sd, k) = (enc.mlp.input_dim(), enc.mlp.output_dim());
        let n = tr.states.len() / sd;
        // One pass over [s_t; s_{t+1}; s_a; s_b].
        let mut x = tr.states.clone();
        x.extend_from_slice(&tr.next_states);
        x.extend_from_slice(pairs);
        let z = enc.forward(&x);
        let mut dz = vec![0.0; z.len()];
        let (za, zb) = (n * k, 2 * n * k);
        let m = pairs.len() / (2 * sd);
        let mut loss = 0.0;
        for r in 0..n {
            for t in 0..k {
                let d = z[r * k + t] - z[za + r * k + t];
                loss += d * d / n as f32;
                dz[r * k + t] += 2.0 * d / n as f32;
                dz[za + r * k + t] -= 2.0 * d / n as f32;
            }
        }
        for r in 0..m {
            let (a, b) = (zb + r * k, zb + (m + r) * k);
            let dist = (0..k).map(|t| (z[a + t] - z[b + t]).powi(2)).sum::<f32>().sqrt();
            let gap = self.margin - dist;
            if gap > 0.0 {
                loss += gap * gap / m as f32;
                let c = -2.0 * gap / (m as f32 * dist.max(1e-6));
                for t in 0..k {
                    let g = c * (z[a + t] - z[b + t]);
                    dz[a + t] += g;
                    dz[b + t] -= g;
                }
            }
        }
        enc.backward(&dz);
        loss
    }

    fn nets(&self) -> Vec<(&'static str, &Net)> {
        vec![]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)> {
        vec![]
    }
}

#[cfg(test)]
mod tests {
    use super::super::baseline::assert_gradient_matches_finite_differences;
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        let cfg = ReprConfig { slowness_alpha: 0.8, vae_beta: 0.6, ..ReprConfig::default() };
        assert_gradient_matches_finite_differences::<Slowness>(cfg);
    }

    #[test]
    fn hinge_gradient_matches_finite_differences() {
        // A margin above most pair distances, so the hinge term is active.
        let cfg = ReprConfig { slowness_margin: 2.0, ..ReprConfig::default() };
        assert_gradient_matches_finite_differences::<SlownessHinge>(cfg);
    }
}
