//! Every representation behind one interface: ARC and the baselines of the paper's appendix,
//! trained on the same dataset with the same held-out split, ReLU networks with linear outputs
//! and Adam at `repr.lr`. Each exposes its encoder φ (state → latent) as one [`Mlp`] over a flat
//! parameter vector, which is what the server publishes and serves.
//!
//! Objectives (means over a minibatch of `repr.pairs_per_step` samples; ‖·‖ is Euclidean), one
//! file each:
//! - [`arc`]: E[(‖φ(s_i) − φ(s_j)‖ − D_act(s_i, s_j))²] over pairs of the D_act matrix of
//!   `dact_goals` states averaged over `dact_states` states, recomputed with the newest policy.
//! - [`vae`]: ‖dec(z) − ŝ‖² + β KL(q(z|s) ‖ N(0, I)), z = μ(s) + σ ⊙ ε, ŝ the standardised state.
//! - [`slowness`]: ‖φ(s_t) − φ(s_{t+1})‖² + max(0, m − ‖φ(s_a) − φ(s_b)‖)² for random pairs (a, b).
//! - [`predictive`]: ‖dec(φ(s_t)) − ŝ_t‖² + ‖f(φ(s_t), a_t) − φ(s_{t+1})‖² (latent forward model
//!   f with reconstruction).
//! - [`inverse`]: ‖g(φ(s_t), φ(s_{t+1})) − a_t‖² + β ‖f(φ(s_t), a_t) − φ(s_{t+1})‖².
//! - [`state`]: φ(s) = s; nothing to fit.
//!
//! The four learned baselines share their refit loop and checkpoint layout ([`baseline`]) and
//! their network pieces ([`net`]).

mod arc;
mod baseline;
mod inverse;
mod net;
mod predictive;
mod slowness;
mod state;
mod vae;

use crate::dataset::Dataset;
use arcrl_shared::nn::{Adam, GaussianPolicy, Mlp};
use arcrl_shared::repr::{identity_params, phi_network, Method, ReprConfig};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// Losses of one refit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefitReport {
    /// Objective on training data after the refit.
    pub train_loss: f32,
    /// Objective on held-out trajectories after the refit (NaN when none are held out yet).
    pub val_loss: f32,
}

/// The newest policy, which ARC's D_act needs.
pub struct PolicyRef<'a> {
    /// Its shape.
    pub policy: &'a GaussianPolicy,
    /// Its parameters.
    pub params: &'a [f32],
}

/// A representation that can be refitted on a dataset and exposes its encoder.
pub trait Representation: Send {
    /// Which method it is.
    fn method(&self) -> Method;
    /// The encoder network φ.
    fn encoder(&self) -> &Mlp;
    /// The encoder's flat parameters.
    fn params(&self) -> &[f32];
    /// Replaces the encoder's parameters (a φ checkpoint without the rest of the state).
    fn set_params(&mut self, params: Vec<f32>);
    /// Everything a refit continues from, as named tensors: the encoder, any decoder or model,
    /// every optimiser's moments and step count, data statistics. A restarted server restores it.
    fn state(&self) -> Vec<(String, Vec<f32>)>;
    /// Restores [`Representation::state`]; refuses a missing or mis-sized tensor by name.
    fn restore(&mut self, tensors: &mut HashMap<String, Vec<f32>>) -> Result<(), String>;
    /// One refit, warm-started from the current parameters.
    fn refit(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> RefitReport;
    /// The objective on held-out trajectories, parameters unchanged (NaN when none are held out).
    fn held_out_loss(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> f32;
}

/// A fresh representation of `cfg.method` for states of `state_dim` and actions of `act_dim`.
pub fn make(state_dim: usize, act_dim: usize, cfg: &ReprConfig, rng: &mut Rng) -> Box<dyn Representation> {
    use baseline::Baseline;
    match cfg.method {
        Method::Arc => Box::new(arc::ArcRepr::new(state_dim, cfg, rng)),
        Method::State => Box::new(state::StateRepr {
            mlp: phi_network(state_dim, cfg),
            params: identity_params(state_dim),
        }),
        Method::Vae => Box::new(Baseline::<vae::Vae>::new(state_dim, act_dim, cfg, rng)),
        Method::Slowness => Box::new(Baseline::<slowness::Slowness>::new(state_dim, act_dim, cfg, rng)),
        Method::Predictive => Box::new(Baseline::<predictive::Predictive>::new(state_dim, act_dim, cfg, rng)),
        Method::Inverse => Box::new(Baseline::<inverse::Inverse>::new(state_dim, act_dim, cfg, rng)),
    }
}

/// Parameters `name` with their optimiser's moments and step count as tensors `<name>`,
/// `<name>.adam_m`, `.adam_v`, `.adam_t`.
fn params_state(name: &str, params: &[f32], adam: &Adam) -> Vec<(String, Vec<f32>)> {
    vec![
        (name.to_string(), params.to_vec()),
        (format!("{name}.adam_m"), adam.m.clone()),
        (format!("{name}.adam_v"), adam.v.clone()),
        // Exact as f32 up to 2^24 steps (33 000 refits of 500 steps).
        (format!("{name}.adam_t"), vec![adam.t as f32]),
    ]
}

/// Restores what [`params_state`] wrote into `params` and `adam`, whose sizes it checks.
fn restore_params(
    t: &mut HashMap<String, Vec<f32>>,
    name: &str,
    params: &mut Vec<f32>,
    adam: &mut Adam,
) -> Result<(), String> {
    *params = take(t, name, params.len())?;
    adam.m = take(t, &format!("{name}.adam_m"), adam.m.len())?;
    adam.v = take(t, &format!("{name}.adam_v"), adam.v.len())?;
    let steps = take(t, &format!("{name}.adam_t"), 1)?[0];
    if steps < 0.0 || steps.fract() != 0.0 {
        return Err(format!("`{name}.adam_t` = {steps} is not a step count"));
    }
    adam.t = steps as u64;
    Ok(())
}

/// Removes tensor `name`, checking its length and that it is finite.
fn take(t: &mut HashMap<String, Vec<f32>>, name: &str, len: usize) -> Result<Vec<f32>, String> {
    let v = t.remove(name).ok_or_else(|| format!("tensor `{name}` missing"))?;
    if v.len() != len {
        return Err(format!("`{name}` has {} values, this config needs {len}", v.len()));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(format!("{name}[{i}] is not finite"));
    }
    Ok(v)
}
