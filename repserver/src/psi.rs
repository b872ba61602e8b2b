//! The decoder ψ: latent → state, fitted beside each φ so that a high-level policy can command
//! a GCP with latent goals (appendix A.5): minimise E_s ‖ψ(φ(s)) − s‖₂ over the run's dataset with
//! φ frozen; ReLU MLP with a linear output ([`psi_network`]), Adam 1e-3 as for every network.
//!
//! The paper's objective is the Euclidean norm itself, not its square: its gradient at the output
//! is the unit vector (ψ − s)/‖ψ − s‖, which weights every state alike however far off it is.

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
    let mut params = match init {
        Some(p) if p.len() == net.num_params() => p.to_vec(),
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
    let report = PsiReport {
        train_error: reconstruction_error(phi, (&net, &params), train),
        val_error: reconstruction_error(phi, (&net, &params), held_out),
        steps,
    };
    Psi { net, params, report }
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
