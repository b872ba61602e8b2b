//! The inverse-model baseline: ‖g(φ(s_t), φ(s_{t+1})) − a_t‖² + β ‖f(φ(s_t), a_t) − φ(s_{t+1})‖²,
//! an inverse model g that recovers the action from the two codes, with a latent forward model f
//! of weight β = `inverse_forward_beta`.

use super::baseline::Objective;
use super::net::{concat, forward_model_term, mse, split_cols, Minibatch, Net, Standardiser};
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;

/// The inverse baseline's inverse model (z_t, z_{t+1}) → a_t and latent forward model
/// (z_t, a_t) → z_{t+1}.
pub(super) struct Inverse {
    inverse_model: Net,
    forward_model: Net,
    /// Weight β of the forward-model term.
    beta: f32,
}

impl Objective for Inverse {
    const METHOD: Method = Method::Inverse;

    fn new(_: usize, ad: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let (k, h) = (cfg.latent_dim, &cfg.hidden);
        let inverse_model = Net::new(Net::mlp(2 * k, h, ad), rng, cfg.lr);
        let forward_model = Net::new(Net::mlp(k + ad, h, k), rng, cfg.lr);
        Self { inverse_model, forward_model, beta: cfg.inverse_forward_beta }
    }

    fn loss_and_grad(&mut self, enc: &mut Net, batch: &Minibatch, _: &Standardiser, _: &mut Rng) -> f32 {
        let tr = &batch.tr;
        let (z, mut dz, fwd) = forward_model_term(enc, &mut self.forward_model, tr, self.beta);
        let (k, nk) = (enc.mlp.output_dim(), z.len() / 2);
        let rows = tr.states.len() / enc.mlp.input_dim();
        let (z0, z1) = z.split_at(nk);
        let (inv, g) = mse(&self.inverse_model.forward(&concat(z0, k, z1, k)), &tr.actions, rows, 1.0);
        let (d0, d1) = split_cols(&self.inverse_model.backward(&g), k, k);
        dz[..nk].iter_mut().zip(&d0).for_each(|(a, b)| *a += b);
        dz[nk..].iter_mut().zip(&d1).for_each(|(a, b)| *a += b);
        enc.backward(&dz);
        inv + fwd
    }

    fn nets(&self) -> Vec<(&'static str, &Net)> {
        vec![("aux", &self.inverse_model), ("forward_model", &self.forward_model)]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)> {
        vec![("aux", &mut self.inverse_model), ("forward_model", &mut self.forward_model)]
    }
}

#[cfg(test)]
mod tests {
    use super::super::baseline::assert_gradient_matches_finite_differences;
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        let cfg = ReprConfig { inverse_forward_beta: 0.5, ..ReprConfig::default() };
        assert_gradient_matches_finite_differences::<Inverse>(cfg);
    }
}
