//! ARC as a [`Representation`]: φ regressed onto D_act of the newest policy, on states of the
//! dataset (the fit itself is [`crate::arc::Phi`]).

use super::{params_state, restore_params, PolicyRef, RefitReport, Representation};
use crate::arc::Phi;
use crate::dact::dact;
use crate::dataset::{Dataset, Split};
use arcrl_shared::nn::Mlp;
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// ARC: φ regressed onto D_act of the newest policy.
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
    fn refit(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> RefitReport {
        let p = policy.expect("ARC needs the policy: the caller waits for its first version");
        let c = &self.cfg;
        let goals = data.sample_states(Split::Train, c.dact_goals, rng);
        let states = data.sample_states(Split::Train, c.dact_states, rng);
        let d = dact(p.policy, p.params, &states, &goals);
        self.phi.fit(&goals, &d, c, rng);
        let train_loss = self.phi.loss(&goals, &d);
        let val_loss = self.held_out_loss(data, Some(p), rng);
        RefitReport { train_loss, val_loss }
    }
    fn held_out_loss(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> f32 {
        let (Some(p), true) = (policy, data.has(Split::HeldOut)) else { return f32::NAN };
        let c = &self.cfg;
        let goals = data.sample_states(Split::HeldOut, (c.dact_goals / 2).max(2), rng);
        let states = data.sample_states(Split::HeldOut, c.dact_states, rng);
        self.phi.loss(&goals, &dact(p.policy, p.params, &states, &goals))
    }
}
