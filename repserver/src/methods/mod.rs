//! Every representation behind one interface: ARC and the baselines of the paper's appendix,
//! trained on the same dataset with the same held-out split, ReLU networks with linear outputs
//! and Adam at `repr.lr`. Each exposes its encoder φ (state → latent) as one [`Mlp`] over a flat
//! parameter vector, which is what the server publishes and serves.
//!
//! Objectives (means over a minibatch of `repr.pairs_per_step` samples; ‖·‖ is Euclidean), one
//! file each:
//! - `arc`: E[(‖φ(s_i) − φ(s_j)‖ − T_ij)²] over pairs of the D_act matrix of `dact_goals`
//!   states averaged over `dact_states` states, recomputed with the newest policy; T is D_act (the
//!   paper) or √D_act, optionally divided by its mean (`repr.dact_target`, `repr.dact_normalise`).
//! - `vae`: ‖dec(z) − ŝ‖² + β KL(q(z|s) ‖ N(0, I)), z = μ(s) + σ ⊙ ε, ŝ the standardised state.
//! - `slowness`: the VAE objective on s_t + α‖μ(s_{t+1}) − μ(s_t)‖ (the paper), or a contrastive
//!   hinge (`repr.slowness_objective = "hinge"`).
//! - `predictive`: ‖ŝ_{t+1} − dec(f(φ(s_t), a_t))‖² (the paper), or a latent forward model with
//!   a reconstruction (`repr.predictive_objective = "latent"`).
//! - `inverse`: ‖g(φ(s_t), φ(s_{t+1})) − a_t‖² + β ‖f(φ(s_t), a_t) − φ(s_{t+1})‖².
//! - `raw_state`: φ(s) = s; nothing to fit.
//!
//! The four learned baselines share their refit loop and checkpoint layout (`baseline`) and
//! their network pieces (`net`).

mod arc;
mod baseline;
mod inverse;
mod net;
mod predictive;
mod raw_state;
mod slowness;
mod vae;

use crate::arc::{latent_pair_distances, rank_correlation, upper_pairs};
use crate::dact::dact;
use crate::dataset::{Dataset, Split};
use arcrl_shared::nn::{Adam, InferScratch, Mlp, Policy};
use arcrl_shared::repr::{identity_params, phi_network, Method, ReprConfig, SlownessObjective};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// Losses and fit statistics of one refit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefitReport {
    /// Objective on training data after the refit (ARC: in target units, see
    /// [`crate::arc::TargetMap`]).
    pub train_loss: f32,
    /// Objective on held-out trajectories after the refit (NaN when none are held out yet).
    pub val_loss: f32,
    /// ARC's R² on held-out pairs: 1 − mean (‖φ_i − φ_j‖ − T_ij)² / variance of T_ij, a
    /// scale-free [`val_loss`](Self::val_loss) ([`crate::arc::fit_score`]). NaN without held-out
    /// data and for methods without a D_act target.
    pub val_fit: f32,
    /// Spearman correlation of ‖φ_i − φ_j‖ with D_act_ij over held-out pairs i < j
    /// ([`crate::arc::rank_correlation`]): ARC, and the baselines when the refit had a policy.
    /// NaN otherwise.
    pub val_rank_corr: f32,
    /// Adam steps the refit took (`repr.refit_max_steps` can make ARC's vary).
    pub steps: usize,
}

/// The newest policy, which ARC's D_act needs.
#[derive(Clone, Copy)]
pub struct PolicyRef<'a> {
    /// Its shape.
    pub policy: &'a Policy,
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
        Method::State => Box::new(raw_state::StateRepr {
            mlp: phi_network(state_dim, cfg),
            params: identity_params(state_dim),
        }),
        Method::Vae => Box::new(Baseline::<vae::Vae>::new(state_dim, act_dim, cfg, rng)),
        Method::Slowness => match cfg.slowness_objective {
            SlownessObjective::Paper => {
                Box::new(Baseline::<slowness::Slowness>::new(state_dim, act_dim, cfg, rng))
            }
            SlownessObjective::Hinge => {
                Box::new(Baseline::<slowness::SlownessHinge>::new(state_dim, act_dim, cfg, rng))
            }
        },
        Method::Predictive => Box::new(Baseline::<predictive::Predictive>::new(state_dim, act_dim, cfg, rng)),
        Method::Inverse => Box::new(Baseline::<inverse::Inverse>::new(state_dim, act_dim, cfg, rng)),
    }
}

/// A D_act matrix of held-out goal states, for validation: half of `dact_goals` goals (at least
/// 2) and `dact_val_states` states (`dact_states` when 0), all from held-out trajectories.
struct HeldOutDact {
    /// The goal states, `n × state_dim`.
    goals: Vec<f32>,
    /// D_act of the goals, `n × n`.
    d: Vec<f32>,
}

impl HeldOutDact {
    /// One sampled from `data`'s held-out trajectories; `None` when there are none.
    fn sample(data: &Dataset, p: &PolicyRef, cfg: &ReprConfig, rng: &mut Rng) -> Option<Self> {
        if !data.has(Split::HeldOut) {
            return None;
        }
        let goals = data.sample_states(Split::HeldOut, (cfg.dact_goals / 2).max(2), rng);
        let m = if cfg.dact_val_states > 0 { cfg.dact_val_states } else { cfg.dact_states };
        let states = data.sample_states(Split::HeldOut, m, rng);
        let d = dact(p.policy, p.params, &states, &goals);
        Some(Self { goals, d })
    }

    /// Spearman correlation of the latent distances of encoder `net` (`params`) with D_act over
    /// pairs i < j.
    fn rank_corr(&self, net: &Mlp, params: &[f32]) -> f32 {
        let (n, k) = (self.goals.len() / net.input_dim(), net.output_dim());
        let mut z = vec![0.0; n * k];
        net.infer(params, &self.goals, &mut z, &mut InferScratch::default());
        rank_correlation(&latent_pair_distances(&z, k), &upper_pairs(&self.d, n))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Trajectory;
    use arcrl_shared::repr::{DactNormalise, DactTarget};
    use std::sync::Arc;

    /// Random walks in the unit square, every fifth held out (none with `held_out = false`).
    fn walks(cfg: &ReprConfig, held_out: bool) -> Dataset {
        let mut rng = Rng::new(11);
        let mut data = Dataset::new(2, 2, cfg);
        for k in 0..30 {
            let mut s = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            let (mut states, mut actions) = (s.to_vec(), vec![]);
            for _ in 0..20 {
                let a = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
                s = [(s[0] + 0.1 * a[0]).clamp(-1.0, 1.0), (s[1] + 0.1 * a[1]).clamp(-1.0, 1.0)];
                states.extend_from_slice(&s);
                actions.extend_from_slice(&a);
            }
            let t = Arc::new(Trajectory { states, actions });
            match held_out && cfg.is_held_out(k) {
                true => data.held_out.push_back(t),
                false => data.train.push_back(t),
            }
        }
        data
    }

    /// A policy whose means depend on the goal (a fresh one's are ≈ 0), with log σ = `log_std`.
    fn policy(log_std: f32) -> (Policy, Vec<f32>) {
        let mut rng = Rng::new(5);
        let policy = Policy::gaussian(4, 2, &[32, 32]);
        let mut params = policy.init(&mut rng);
        params.iter_mut().for_each(|p| *p += rng.range(-0.5, 0.5));
        let n = params.len();
        params[n - 2..].iter_mut().for_each(|p| *p = log_std);
        (policy, params)
    }

    fn cfg(method: Method) -> ReprConfig {
        ReprConfig {
            method,
            hidden: vec![32, 32],
            steps_per_refit: 200,
            pairs_per_step: 128,
            dact_goals: 48,
            dact_states: 16,
            ..ReprConfig::default()
        }
    }

    fn refits(cfg: &ReprConfig, data: &Dataset, log_std: f32, rounds: usize) -> RefitReport {
        let (policy, params) = policy(log_std);
        let mut rng = Rng::new(7);
        let mut repr = make(2, 2, cfg, &mut rng);
        let p = PolicyRef { policy: &policy, params: &params };
        for _ in 1..rounds {
            repr.refit(data, Some(p), &mut rng);
        }
        repr.refit(data, Some(p), &mut rng)
    }

    #[test]
    fn arc_reports_a_scale_free_fit_for_every_target() {
        for (target, normalise) in
            [(DactTarget::Dact, DactNormalise::None), (DactTarget::Sqrt, DactNormalise::Mean)]
        {
            let c = ReprConfig { dact_target: target, dact_normalise: normalise, ..cfg(Method::Arc) };
            let r = refits(&c, &walks(&c, true), 0.0, 4);
            assert!(r.val_fit > 0.5 && r.val_fit <= 1.0, "{target:?}/{normalise:?}: {r:?}");
            assert!(r.val_rank_corr > 0.7 && r.val_rank_corr <= 1.0, "{target:?}/{normalise:?}: {r:?}");
            assert_eq!(r.steps, c.steps_per_refit);
        }
        let none = refits(&cfg(Method::Arc), &walks(&cfg(Method::Arc), false), 0.0, 1);
        assert!(none.val_loss.is_nan() && none.val_fit.is_nan() && none.val_rank_corr.is_nan(), "{none:?}");
        assert!(none.train_loss.is_finite());
    }

    #[test]
    fn mean_normalised_targets_do_not_grow_as_sigma_shrinks() {
        let c = ReprConfig { dact_normalise: DactNormalise::Mean, ..cfg(Method::Arc) };
        let data = walks(&c, true);
        // σ ÷ e multiplies D_act by e²; the normalised targets, and so the whole refit, stay.
        let (wide, narrow) = (refits(&c, &data, 0.0, 2), refits(&c, &data, -1.0, 2));
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-3 * a.abs().max(b.abs()) + 1e-5;
        assert!(
            close(wide.train_loss, narrow.train_loss) && close(wide.val_fit, narrow.val_fit),
            "{wide:?} {narrow:?}"
        );
        let raw = refits(&cfg(Method::Arc), &data, -1.0, 2);
        assert!(raw.train_loss > 2.0 * wide.train_loss, "unnormalised: {raw:?} vs {wide:?}");
    }

    #[test]
    fn refit_max_steps_reports_the_steps_taken() {
        let c = ReprConfig { refit_max_steps: 1000, ..cfg(Method::Arc) };
        let r = refits(&c, &walks(&c, true), 0.0, 1);
        assert!(r.steps >= c.steps_per_refit && r.steps <= 1000 && r.steps.is_multiple_of(200), "{r:?}");
        assert!(r.val_fit.is_finite(), "{r:?}");
    }

    #[test]
    fn the_held_out_d_act_averages_over_dact_val_states() {
        let c = ReprConfig { dact_states: 2, ..cfg(Method::Arc) };
        let data = walks(&c, true);
        let (policy, params) = policy(0.0);
        let p = PolicyRef { policy: &policy, params: &params };
        // The goals are drawn first, so the same seed gives both configs the same goals.
        let error = |val_states: usize| {
            let cv = ReprConfig { dact_val_states: val_states, ..c.clone() };
            let h = HeldOutDact::sample(&data, &p, &cv, &mut Rng::new(3)).expect("held-out data");
            let many = data.sample_states(Split::HeldOut, 1000, &mut Rng::new(4));
            let exact = dact(&policy, &params, &many, &h.goals);
            h.d.iter().zip(&exact).map(|(a, b)| (a - b).abs()).sum::<f32>() / exact.len() as f32
        };
        let (two, default, many) = (error(2), error(0), error(256));
        assert_eq!(two, default, "0 means `dact_states`");
        assert!(many < 0.5 * two, "256 states: mean error {many} against {two} with 2");
    }

    #[test]
    fn baselines_report_a_rank_correlation_with_a_policy_and_no_fit() {
        let c = cfg(Method::Vae);
        let data = walks(&c, true);
        let r = refits(&c, &data, 0.0, 1);
        assert!(r.val_rank_corr.is_finite() && r.val_fit.is_nan(), "{r:?}");
        assert_eq!(r.steps, c.steps_per_refit);
        let mut rng = Rng::new(7);
        let without = make(2, 2, &c, &mut rng).refit(&data, None, &mut rng);
        assert!(without.val_rank_corr.is_nan() && without.val_loss.is_finite(), "{without:?}");
    }
}
