//! The decoder ψ: latent → state, fitted beside each φ so that a high-level policy can command
//! a GCP with latent goals (appendix A.5): minimise E_s ‖ψ(φ(s)) − s‖₂ over the run's dataset with
//! φ frozen; ReLU MLP with a linear output ([`psi_network`]), Adam 1e-3 as for every network.
//!
//! The paper's objective is the Euclidean norm itself, not its square: its gradient at the output
//! is the unit vector (ψ − s)/‖ψ − s‖, which weights every state alike however far off it is.
//!
//! The paper does not say how ψ sees its input. Latents differ in scale by orders of magnitude
//! between methods (ARC's, on the paper's D_act target, span ±100; a VAE's ±3), and a ReLU MLP
//! at Adam 1e-3 fits the large ones badly, so ψ is fitted on latents standardised per dimension
//! over the training states, and the standardisation is folded into its first layer afterwards:
//! the saved ψ takes raw latents, as before.

use arcrl_shared::nn::{Adam, Mlp, MlpWork};
use arcrl_shared::repr::{identity_params, psi_network, Method, ReprConfig};
use arcrl_shared::rng::Rng;
use serde::Serialize;

/// Adam's learning rate for ψ (the paper's, as for the other networks).
pub const PSI_LR: f32 = 1e-3;

/// How a ψ fit went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PsiReport {
    /// Mean ‖ψ(φ(s)) − s‖₂ on training states at the end.
    pub train_error: f32,
    /// The same on held-out states: the decoder's reconstruction error.
    pub val_error: f32,
    /// Adam steps taken.
    pub steps: usize,
}

/// A fitted decoder.
pub struct Psi {
    /// Its network.
    pub net: Mlp,
    /// Its parameters.
    pub params: Vec<f32>,
    /// How the fit went.
    pub report: PsiReport,
}

/// Mean ‖ψ(φ(s)) − s‖₂ over `states` (`n × state_dim`).
pub fn reconstruction_error(phi: (&Mlp, &[f32]), psi: (&Mlp, &[f32]), states: &[f32]) -> f32 {
    let sd = phi.0.input_dim();
    let n = states.len() / sd;
    if n == 0 {
        return 0.0;
    }
    let mut work = MlpWork::default();
    let mut z = vec![0.0; n * phi.0.output_dim()];
    phi.0.forward(phi.1, states, n, &mut work, &mut z);
    let mut x = vec![0.0; n * sd];
    psi.0.forward(psi.1, &z, n, &mut work, &mut x);
    let total: f64 = x
        .chunks(sd)
        .zip(states.chunks(sd))
        .map(|(a, b)| a.iter().zip(b).map(|(p, q)| (p - q) * (p - q)).sum::<f32>().sqrt() as f64)
        .sum();
    (total / n as f64) as f32
}

/// Fits ψ for the φ `(net, params)` of `cfg` on `train` states (`n × state_dim`), reporting its
/// error on `held_out`: `steps` Adam steps on minibatches of `batch` states drawn with `rng`,
/// starting from `init` (the previous ψ's parameters, when φ changed only by a refit; an `init`
/// of the wrong size is ignored) or a fresh initialisation. The raw state's ψ is the identity,
/// fitted by nothing.
#[allow(clippy::too_many_arguments)]
pub fn fit_psi(
    phi: (&Mlp, &[f32]),
    cfg: &ReprConfig,
    init: Option<&[f32]>,
    train: &[f32],
    held_out: &[f32],
    steps: usize,
    batch: usize,
    rng: &mut Rng,
) -> Psi {
    let sd = phi.0.input_dim();
    let net = psi_network(sd, &ReprConfig { latent_dim: phi.0.output_dim(), ..cfg.clone() });
    if cfg.method == Method::State {
        let params = identity_params(sd);
        let report = PsiReport {
            train_error: reconstruction_error(phi, (&net, &params), train),
            val_error: reconstruction_error(phi, (&net, &params), held_out),
            steps: 0,
        };
        return Psi { net, params, report };
    }
    let n = train.len() / sd;
    assert!(n > 0, "ψ needs training states");
    let k = phi.0.output_dim();
    // φ is frozen: encode every training state once.
    let mut work = MlpWork::default();
    let mut z_all = vec![0.0; n * k];
    phi.0.forward(phi.1, train, n, &mut work, &mut z_all);
    let scale = LatentScale::of(&z_all, k);
    scale.standardise(&mut z_all);
    let mut params = match init {
        Some(p) if p.len() == net.num_params() => {
            let mut p = p.to_vec();
            scale.unfold(&mut p, net.sizes()[1]);
            p
        }
        _ => net.init(rng, 1.0),
    };
    let mut adam = Adam::new(params.len(), PSI_LR);
    let (mut grad, mut z, mut s, mut out, mut g_out) =
        (vec![0.0; params.len()], vec![], vec![], vec![], vec![]);
    let b = batch.max(1);
    for _ in 0..steps {
        z.clear();
        s.clear();
        for _ in 0..b {
            let i = rng.below(n);
            z.extend_from_slice(&z_all[i * k..(i + 1) * k]);
            s.extend_from_slice(&train[i * sd..(i + 1) * sd]);
        }
        out.resize(b * sd, 0.0);
        net.forward(&params, &z, b, &mut work, &mut out);
        g_out.resize(b * sd, 0.0);
        for ((g, o), t) in g_out.chunks_mut(sd).zip(out.chunks(sd)).zip(s.chunks(sd)) {
            let norm = o.iter().zip(t).map(|(p, q)| (p - q) * (p - q)).sum::<f32>().sqrt().max(1e-6);
            for d in 0..sd {
                g[d] = (o[d] - t[d]) / (norm * b as f32);
            }
        }
        net.backward(&params, &mut work, &g_out, &mut grad, None);
        adam.step(&mut params, &grad);
    }
    scale.fold(&mut params, net.sizes()[1]);
    let report = PsiReport {
        train_error: reconstruction_error(phi, (&net, &params), train),
        val_error: reconstruction_error(phi, (&net, &params), held_out),
        steps,
    };
    Psi { net, params, report }
}

/// Per-dimension mean and standard deviation of latents: the affine map ψ is fitted behind.
struct LatentScale {
    mean: Vec<f32>,
    sd: Vec<f32>,
}

impl LatentScale {
    /// Of `z` (`n × k`); a constant dimension gets sd 1, so it passes through unscaled.
    fn of(z: &[f32], k: usize) -> Self {
        let n = (z.len() / k).max(1) as f64;
        let mut mean = vec![0.0f64; k];
        for row in z.chunks(k) {
            for (m, v) in mean.iter_mut().zip(row) {
                *m += *v as f64 / n;
            }
        }
        let mut var = vec![0.0f64; k];
        for row in z.chunks(k) {
            for ((s, v), m) in var.iter_mut().zip(row).zip(&mean) {
                *s += (*v as f64 - m).powi(2) / n;
            }
        }
        let sd = var.iter().map(|v| if v.sqrt() > 1e-8 { v.sqrt() as f32 } else { 1.0 }).collect();
        Self { mean: mean.into_iter().map(|m| m as f32).collect(), sd }
    }

    /// `z ← (z − mean) / sd`, row by row.
    fn standardise(&self, z: &mut [f32]) {
        for row in z.chunks_mut(self.mean.len()) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.sd) {
                *v = (*v - m) / s;
            }
        }
    }

    /// First layer (`k × hidden` weights, then `hidden` biases) of a ψ on raw latents → the same
    /// function on standardised ones: `W_i ← W_i · sd_i`, `b ← b + Σ_i W_i · mean_i`.
    fn unfold(&self, params: &mut [f32], hidden: usize) {
        let k = self.mean.len();
        let (w, rest) = params.split_at_mut(k * hidden);
        for i in 0..k {
            for o in 0..hidden {
                rest[o] += w[i * hidden + o] * self.mean[i];
                w[i * hidden + o] *= self.sd[i];
            }
        }
    }

    /// The inverse of [`Self::unfold`]: a ψ fitted on standardised latents → one on raw latents.
    fn fold(&self, params: &mut [f32], hidden: usize) {
        let k = self.mean.len();
        let (w, rest) = params.split_at_mut(k * hidden);
        for i in 0..k {
            for o in 0..hidden {
                w[i * hidden + o] /= self.sd[i];
                rest[o] -= w[i * hidden + o] * self.mean[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arcrl_shared::nn::Activation;

    #[test]
    fn psi_inverts_a_known_invertible_map() {
        // φ(s) = A s + b, one linear layer with a well-conditioned A: ψ must learn φ⁻¹.
        let phi = Mlp::new(&[2, 2], Activation::Relu);
        let phi_params = vec![1.5, 0.5, -0.4, 1.0, 0.3, -0.2]; // row-major 2 × 2, then biases
        let cfg = ReprConfig { latent_dim: 2, hidden: vec![32, 32], ..ReprConfig::default() };
        let mut rng = Rng::new(7);
        let states: Vec<f32> = (0..2000).map(|_| rng.range(-1.0, 1.0)).collect();
        let (train, held_out) = states.split_at(1600);
        let psi = fit_psi((&phi, &phi_params), &cfg, None, train, held_out, 3000, 64, &mut rng);
        let untrained = {
            let net = psi_network(2, &cfg);
            let p = net.init(&mut Rng::new(1), 1.0);
            reconstruction_error((&phi, &phi_params), (&net, &p), held_out)
        };
        assert!(
            psi.report.val_error < 0.05,
            "held-out error {} (untrained {untrained})",
            psi.report.val_error
        );
        assert!(psi.report.val_error < 0.1 * untrained);
    }

    #[test]
    fn psi_inverts_a_map_to_latents_of_scale_100_as_well() {
        // ARC's latents on the paper's D_act target span ±100: ψ must fit them as well as small ones.
        let phi = Mlp::new(&[2, 2], Activation::Relu);
        let phi_params = vec![150.0, 50.0, -40.0, 100.0, 30.0, -20.0];
        let cfg = ReprConfig { latent_dim: 2, hidden: vec![32, 32], ..ReprConfig::default() };
        let mut rng = Rng::new(7);
        let states: Vec<f32> = (0..2000).map(|_| rng.range(-1.0, 1.0)).collect();
        let (train, held_out) = states.split_at(1600);
        let psi = fit_psi((&phi, &phi_params), &cfg, None, train, held_out, 3000, 64, &mut rng);
        assert!(psi.report.val_error < 0.05, "held-out error {}", psi.report.val_error);
        // A refit from it starts where it ended: the same function, so no worse after 1 step.
        let again = fit_psi((&phi, &phi_params), &cfg, Some(&psi.params), train, held_out, 1, 64, &mut rng);
        assert!(again.report.val_error < 0.06, "refit from the fit: {}", again.report.val_error);
    }

    #[test]
    fn folding_the_standardisation_into_the_first_layer_keeps_the_function() {
        let net = Mlp::new(&[3, 4, 2], Activation::Relu);
        let params = net.init(&mut Rng::new(3), 1.0);
        let z = [120.0f32, -3.0, 0.5, -80.0, 7.0, 0.25, 10.0, 1.0, 0.0];
        let scale = LatentScale::of(&z, 3);
        let mut work = MlpWork::default();
        let mut raw = vec![0.0; 6];
        net.forward(&params, &z, 3, &mut work, &mut raw);
        let mut unfolded = params.clone();
        scale.unfold(&mut unfolded, 4);
        let mut zs = z.to_vec();
        scale.standardise(&mut zs);
        let mut on_std = vec![0.0; 6];
        net.forward(&unfolded, &zs, 3, &mut work, &mut on_std);
        let mut refolded = unfolded.clone();
        scale.fold(&mut refolded, 4);
        for ((a, b), (p, q)) in raw.iter().zip(&on_std).zip(params.iter().zip(&refolded)) {
            assert!((a - b).abs() < 1e-3 * a.abs().max(1.0), "{a} against {b}");
            assert!((p - q).abs() < 1e-4 * p.abs().max(1.0), "{p} against {q}");
        }
    }

    #[test]
    fn the_raw_states_psi_is_the_identity() {
        let cfg = ReprConfig { method: Method::State, ..ReprConfig::default() };
        let phi = arcrl_shared::repr::phi_network(3, &cfg);
        let id = identity_params(3);
        let states = [0.1, -0.5, 2.0, 1.0, 0.0, -3.0];
        let psi = fit_psi((&phi, &id), &cfg, None, &states, &states, 100, 8, &mut Rng::new(0));
        assert_eq!(psi.report.val_error, 0.0);
        assert_eq!(psi.report.steps, 0);
    }
}
