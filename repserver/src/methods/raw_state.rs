//! The raw state as a [`Representation`]: φ(s) = s, the baseline every learned φ is compared to.

use super::{take, PolicyRef, RefitReport, Representation};
use crate::dataset::Dataset;
use arcrl_shared::nn::Mlp;
use arcrl_shared::repr::Method;
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// The raw state: an identity network, never refitted.
pub(super) struct StateRepr {
    /// The identity-shaped network (one linear layer).
    pub(super) mlp: Mlp,
    /// Its identity parameters.
    pub(super) params: Vec<f32>,
}

impl Representation for StateRepr {
    fn method(&self) -> Method {
        Method::State
    }
    fn encoder(&self) -> &Mlp {
        &self.mlp
    }
    fn params(&self) -> &[f32] {
        &self.params
    }
    fn set_params(&mut self, params: Vec<f32>) {
        self.params = params;
    }
    fn state(&self) -> Vec<(String, Vec<f32>)> {
        vec![("encoder".to_string(), self.params.clone())]
    }
    fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        self.params = take(t, "encoder", self.params.len())?;
        Ok(())
    }
    fn refit(&mut self, _: &Dataset, _: Option<PolicyRef>, _: &mut Rng) -> RefitReport {
        // Never refitted, so nothing was fitted to D_act either.
        RefitReport { train_loss: 0.0, val_loss: 0.0, val_fit: f32::NAN, val_rank_corr: f32::NAN, steps: 0 }
    }
    fn held_out_loss(&mut self, _: &Dataset, _: Option<PolicyRef>, _: &mut Rng) -> f32 {
        0.0
    }
}
