//! The predictive baseline, two objectives (`repr.predictive_objective`), ŝ the standardised state:
//! - `paper` (the appendix's): ‖ŝ_{t+1} − ψ(f(φ(s_t), a_t))‖², the predicted next latent decoded
//!   into the next state.
//! - `latent`: ‖ψ(φ(s_t)) − ŝ_t‖² + ‖f(φ(s_t), a_t) − φ(s_{t+1})‖², a latent forward model with a
//!   reconstruction (without it a constant φ predicts itself perfectly).

use super::baseline::Objective;
use super::net::{concat, forward_model_term, mse, split_cols, Minibatch, Net, Standardiser};
use arcrl_shared::repr::{Method, PredictiveObjective, ReprConfig};
use arcrl_shared::rng::Rng;

/// The predictive baseline's forward model (z_t, a_t) → ẑ_{t+1} and decoder z → ŝ.
pub(super) struct Predictive {
    decoder: Net,
    forward_model: Net,
    objective: PredictiveObjective,
}

impl Objective for Predictive {
    const METHOD: Method = Method::Predictive;

    fn new(sd: usize, ad: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let (k, h) = (cfg.latent_dim, &cfg.hidden);
        let decoder = Net::new(Net::mlp(k, h, sd), rng, cfg.lr);
        let forward_model = Net::new(Net::mlp(k + ad, h, k), rng, cfg.lr);
        Self { decoder, forward_model, objective: cfg.predictive_objective }
    }

    fn loss_and_grad(&mut self, enc: &mut Net, batch: &Minibatch, norm: &Standardiser, _: &mut Rng) -> f32 {
        let tr = &batch.tr;
        let rows = tr.states.len() / enc.mlp.input_dim();
        match self.objective {
            PredictiveObjective::Paper => {
                let k = enc.mlp.output_dim();
                let ad = self.forward_model.mlp.input_dim() - k;
                let z = enc.forward(&tr.states);
                let z_next = self.forward_model.forward(&concat(&z, k, &tr.actions, ad));
                let target = norm.apply(&tr.next_states);
                let (loss, g) = mse(&self.decoder.forward(&z_next), &target, rows, 1.0);
                let dz_next = self.decoder.backward(&g);
                let (dz, _) = split_cols(&self.forward_model.backward(&dz_next), k, ad);
                enc.backward(&dz);
                loss
            }
            PredictiveObjective::Latent => {
                let (z, mut dz, fwd) = forward_model_term(enc, &mut self.forward_model, tr, 1.0);
                let nk = z.len() / 2;
                let target = norm.apply(&tr.states);
                let (recon, g) = mse(&self.decoder.forward(&z[..nk]), &target, rows, 1.0);
                let d = self.decoder.backward(&g);
                dz[..nk].iter_mut().zip(&d).for_each(|(a, b)| *a += b);
                enc.backward(&dz);
                recon + fwd
            }
        }
    }

    fn nets(&self) -> Vec<(&'static str, &Net)> {
        vec![("aux", &self.decoder), ("forward_model", &self.forward_model)]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)> {
        vec![("aux", &mut self.decoder), ("forward_model", &mut self.forward_model)]
    }
}

#[cfg(test)]
mod tests {
    use super::super::baseline::assert_gradient_matches_finite_differences;
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        assert_gradient_matches_finite_differences::<Predictive>(ReprConfig::default());
    }

    #[test]
    fn latent_gradient_matches_finite_differences() {
        let cfg = ReprConfig { predictive_objective: PredictiveObjective::Latent, ..ReprConfig::default() };
        assert_gradient_matches_finite_differences::<Predictive>(cfg);
    }
}
