//! ARC as a [`Representation`]: φ regressed onto targets made from D_act of the newest policy
//! (`repr.dact_target`, `repr.dact_normalise`: [`TargetMap`]), on states of the dataset (the fit
//! itself is [`crate::arc::Phi`]).

use super::{params_state, restore_params, HeldOutDact, PolicyRef, RefitReport, Representation};
use crate::arc::{fit_score, mean_squared_error, rank_correlation, upper_pairs, Phi, TargetMap};
use crate::dact::dact;
use crate::dataset::{Dataset, Split};
use arcrl_shared::nn::Mlp;
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// ARC: φ regressed onto (a transform of) D_act of the newest policy.
pub(super) struct ArcRepr {
    phi: Phi,
    cfg: ReprConfig,
}

impl ArcRepr {
    /// A fresh φ for states of `state_dim`.
    pub(super) fn new(state_dim: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        Self { phi: Phi::new(state_dim, cfg, rng), cfg: cfg.clone() }
    }
}

impl Representation for ArcRepr {
    fn method(&self) -> Method {
        Method::Arc
    }
    fn encoder(&self) -> &Mlp {
        &self.phi.mlp
    }
    fn params(&self) -> &[f32] {
        &self.phi.params
    }
    fn set_params(&mut self, params: Vec<f32>) {
        self.phi.params = params;
    }
    fn state(&self) -> Vec<(String, Vec<f32>)> {
        params_state("encoder", &self.phi.params, &self.phi.adam)
    }
    fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        restore_params(t, "encoder", &mut self.phi.params, &mut self.phi.adam)
    }
    /// A training D_act matrix of `dact_goals` goals fixes the [`TargetMap`]; one held-out
    /// matrix, sampled once, serves the convergence check of `repr.refit_max_steps` and the
    /// validation numbers. `train_loss` and `val_loss` are in target units (after the transform
    /// and the divisor); `val_fit` and `val_rank_corr` are scale-free.
    fn refit(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> RefitReport {
        let p = policy.expect("ARC needs the policy: the caller waits for its first version");
        let c = &self.cfg;
        let n = c.dact_goals;
        let goals = data.sample_states(Split::Train, n, rng);
        let states = data.sample_states(Split::Train, c.dact_states, rng);
        let d = dact(p.policy, p.params, &states, &goals);
        let map = TargetMap::for_refit(c, &d, n);
        let t = map.apply(&d);
        let held = HeldOutDact::sample(data, &p, c, rng).map(|h| {
            let t = map.apply(&h.d);
            (h, t)
        });
        let check = held.as_ref().map_or((&goals[..], &t[..]), |(h, ht)| (&h.goals[..], &ht[..]));
        let steps = self.phi.fit_until_converged((&goals, &t), check, c, rng);
        let train_loss = self.phi.loss(&goals, &t);
        let (mut val_loss, mut val_fit, mut val_rank_corr) = (f32::NAN, f32::NAN, f32::NAN);
        if let Some((h, ht)) = &held {
            let nh = h.goals.len() / self.phi.mlp.input_dim();
            let dist = self.phi.pair_distances(&h.goals);
            let target = upper_pairs(ht, nh);
            val_loss = mean_squared_error(&dist, &target);
            val_fit = fit_score(&dist, &target);
            val_rank_corr = rank_correlation(&dist, &upper_pairs(&h.d, nh));
        }
        RefitReport { train_loss, val_loss, val_fit, val_rank_corr, steps }
    }
    /// In target units; with `dact_normalise = "mean"` the divisor is this held-out matrix's own
    /// mean (outside a refit there is no training matrix to take it from).
    fn held_out_loss(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> f32 {
        let Some(h) = policy.and_then(|p| HeldOutDact::sample(data, &p, &self.cfg, rng)) else {
            return f32::NAN;
        };
        let n = h.goals.len() / self.phi.mlp.input_dim();
        let map = TargetMap::for_refit(&self.cfg, &h.d, n);
        self.phi.loss(&h.goals, &map.apply(&h.d))
    }
}
