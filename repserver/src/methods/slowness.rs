//! The slowness baseline: ‖φ(s_t) − φ(s_{t+1})‖² + max(0, m − ‖φ(s_a) − φ(s_b)‖)² for random
//! pairs (a, b). Slowness alone is minimised by a constant φ; the hinge (margin
//! `slowness_margin`) keeps random states apart and prevents it.

use super::baseline::Objective;
use super::net::{Minibatch, Net, Standardiser};
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;

/// Slowness trains the encoder alone; it keeps the hinge's margin.
pub(super) struct Slowness {
    margin: f32,
}

impl Objective for Slowness {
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
        // A margin above most pair distances, so the hinge term is active.
        let cfg = ReprConfig { slowness_margin: 2.0, ..ReprConfig::default() };
        assert_gradient_matches_finite_differences::<Slowness>(cfg);
    }
}
