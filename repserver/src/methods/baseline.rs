//! What the four learned baselines (vae, slowness, predictive, inverse) share: an encoder φ, the
//! standardisation statistics of their reconstruction targets, the refit loop (Adam steps on
//! minibatches of training transitions, then the held-out objective) and the checkpoint layout.
//! Each baseline is an [`Objective`]: its auxiliary networks and its loss with hand-derived
//! gradients.

use super::net::{LogVar, Minibatch, Net, Standardiser};
use super::{HeldOutDact, PolicyRef, RefitReport, Representation};
use crate::dataset::{Dataset, Split};
use arcrl_shared::nn::Mlp;
use arcrl_shared::repr::{phi_network, Method, ReprConfig};
use arcrl_shared::rng::Rng;
use std::collections::HashMap;

/// A baseline's objective: the networks it trains besides the encoder, and its loss.
pub(super) trait Objective: Send + Sized {
    /// The method it is.
    const METHOD: Method;
    /// Whether its minibatches carry random state pairs besides the transitions.
    const RANDOM_PAIRS: bool = false;

    /// Its auxiliary networks for states of `sd`, actions of `ad`, initialised from `rng` after
    /// the encoder.
    fn new(sd: usize, ad: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self;

    /// The objective on one minibatch, with its gradient accumulated in `enc` and in every
    /// auxiliary network (and in the VAE's log-variance). Reconstruction targets are
    /// standardised with `norm`; `rng` draws any noise the objective needs.
    fn loss_and_grad(&mut self, enc: &mut Net, batch: &Minibatch, norm: &Standardiser, rng: &mut Rng) -> f32;

    /// Its auxiliary networks with their checkpoint names, in checkpoint order.
    fn nets(&self) -> Vec<(&'static str, &Net)>;

    /// [`Objective::nets`], mutably.
    fn nets_mut(&mut self) -> Vec<(&'static str, &mut Net)>;

    /// The VAE's learned log-variance (the other baselines have none).
    fn log_var(&self) -> Option<&LogVar> {
        None
    }

    /// [`Objective::log_var`], mutably.
    fn log_var_mut(&mut self) -> Option<&mut LogVar> {
        None
    }
}

/// A learned baseline: encoder, standardisation statistics and objective `O`.
pub(super) struct Baseline<O> {
    cfg: ReprConfig,
    enc: Net,
    norm: Standardiser,
    objective: O,
}

impl<O: Objective> Baseline<O> {
    /// A fresh baseline for states of `sd` and actions of `ad`: the encoder is initialised from
    /// `rng` first, then the auxiliary networks.
    pub(super) fn new(sd: usize, ad: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let enc = Net::new(phi_network(sd, cfg), rng, cfg.lr);
        let objective = O::new(sd, ad, cfg, rng);
        Self { cfg: cfg.clone(), enc, norm: Standardiser::new(sd), objective }
    }

    fn sample(&self, data: &Dataset, split: Split, rng: &mut Rng) -> Minibatch {
        Minibatch::sample(data, split, self.cfg.pairs_per_step, O::RANDOM_PAIRS, rng)
    }

    /// One Adam step of every network along its accumulated gradient.
    fn step(&mut self) {
        self.enc.step();
        self.objective.nets_mut().into_iter().for_each(|(_, n)| n.step());
        if let Some(lv) = self.objective.log_var_mut() {
            lv.step();
        }
    }

    /// The objective on `batch`, parameters and accumulated gradients unchanged.
    fn evaluate(&mut self, batch: &Minibatch, rng: &mut Rng) -> f32 {
        let loss = self.objective.loss_and_grad(&mut self.enc, batch, &self.norm, rng);
        self.enc.discard();
        self.objective.nets_mut().into_iter().for_each(|(_, n)| n.discard());
        loss
    }

    /// How many parameter blocks [`Baseline::block`] numbers.
    #[cfg(test)]
    fn n_blocks(&self) -> usize {
        1 + self.objective.nets().len() + usize::from(self.objective.log_var().is_some())
    }

    /// Parameter block `i` (the encoder, each auxiliary network, the VAE's log-variance) with its
    /// checkpoint name and the gradient of the last [`Objective::loss_and_grad`] (for the
    /// gradient checks).
    #[cfg(test)]
    fn block(&mut self, i: usize) -> (&'static str, &mut Vec<f32>, &Vec<f32>) {
        if i == 0 {
            return ("encoder", &mut self.enc.params, &self.enc.acc);
        }
        if i <= self.objective.nets().len() {
            let (name, net) = self.objective.nets_mut().swap_remove(i - 1);
            return (name, &mut net.params, &net.acc);
        }
        let lv = self.objective.log_var_mut().expect("a parameter block");
        ("log_var", &mut lv.values, &lv.grad)
    }
}

impl<O: Objective> Representation for Baseline<O> {
    fn method(&self) -> Method {
        O::METHOD
    }
    fn encoder(&self) -> &Mlp {
        &self.enc.mlp
    }
    fn params(&self) -> &[f32] {
        &self.enc.params
    }
    fn set_params(&mut self, params: Vec<f32>) {
        self.enc.params = params;
    }
    /// `encoder`, the auxiliary networks, `log_var` and `norm_mean`/`norm_std` once taken. Every
    /// baseline's checkpoint carries `log_var` with its optimiser: the ones without a learned
    /// variance write its initial value (zeros, no steps), so all four share one layout.
    fn state(&self) -> Vec<(String, Vec<f32>)> {
        let mut s = self.enc.state("encoder");
        for (name, n) in self.objective.nets() {
            s.extend(n.state(name));
        }
        match self.objective.log_var() {
            Some(lv) => s.extend(lv.state()),
            None => s.extend(LogVar::new(self.cfg.latent_dim, self.cfg.lr).state()),
        }
        s.extend(self.norm.state());
        s
    }
    fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        self.enc.restore(t, "encoder")?;
        for (name, n) in self.objective.nets_mut() {
            n.restore(t, name)?;
        }
        match self.objective.log_var_mut() {
            Some(lv) => lv.restore(t)?,
            None => LogVar::new(self.cfg.latent_dim, self.cfg.lr).restore(t)?,
        }
        self.norm.restore(t)
    }
    /// With a policy, also how well the encoder's latent distances order held-out pairs as D_act
    /// does (`val_rank_corr`, comparable with ARC's); `val_fit` is NaN, there is no D_act target.
    fn refit(&mut self, data: &Dataset, policy: Option<PolicyRef>, rng: &mut Rng) -> RefitReport {
        self.norm.take_once(data);
        let mut train_loss = f32::NAN;
        for _ in 0..self.cfg.steps_per_refit {
            let batch = self.sample(data, Split::Train, rng);
            train_loss = self.objective.loss_and_grad(&mut self.enc, &batch, &self.norm, rng);
            self.step();
        }
        let val_loss = self.held_out_loss(data, None, rng);
        let val_rank_corr = policy
            .and_then(|p| HeldOutDact::sample(data, &p, &self.cfg, rng))
            .map_or(f32::NAN, |h| h.rank_corr(&self.enc.mlp, &self.enc.params));
        RefitReport {
            train_loss,
            val_loss,
            val_fit: f32::NAN,
            val_rank_corr,
            steps: self.cfg.steps_per_refit,
        }
    }
    fn held_out_loss(&mut self, data: &Dataset, _: Option<PolicyRef>, rng: &mut Rng) -> f32 {
        if !data.has(Split::HeldOut) {
            return f32::NAN;
        }
        self.norm.take_once(data);
        let batch = self.sample(data, Split::HeldOut, rng);
        self.evaluate(&batch, rng)
    }
}

/// Checks `O`'s hand-derived gradient against central differences of its loss: along random
/// directions in every parameter block (encoder, each auxiliary network, the VAE's
/// log-variance), on a small fixed-seed case. The noise stream is the same at every evaluation,
/// so the VAE's reparameterisation noise ε is fixed.
#[cfg(test)]
pub(super) fn assert_gradient_matches_finite_differences<O: Objective>(cfg: ReprConfig) {
    use crate::dataset::Trajectory;
    use std::sync::Arc;
    let (sd, ad) = (3, 2);
    let cfg = ReprConfig { method: O::METHOD, latent_dim: 3, hidden: vec![8], pairs_per_step: 16, ..cfg };
    let mut rng = Rng::new(17);
    let mut data = Dataset::new(sd, ad, &cfg);
    for _ in 0..6 {
        let states = (0..6 * sd).map(|_| rng.range(-1.0, 1.0)).collect();
        let actions = (0..5 * ad).map(|_| rng.range(-1.0, 1.0)).collect();
        data.train.push_back(Arc::new(Trajectory { states, actions }));
    }
    let mut b = Baseline::<O>::new(sd, ad, &cfg, &mut rng);
    b.norm.take_once(&data);
    if let Some(lv) = b.objective.log_var_mut() {
        // Away from 0, where the KL term's gradient vanishes.
        lv.values.iter_mut().for_each(|v| *v = rng.range(-0.5, 0.5));
    }
    let batch = b.sample(&data, Split::Train, &mut rng);
    let noise = rng.clone();

    b.objective.loss_and_grad(&mut b.enc, &batch, &b.norm, &mut noise.clone());
    let analytic: Vec<(&str, Vec<f32>)> = (0..b.n_blocks())
        .map(|i| {
            let (name, _, grad) = b.block(i);
            (name, grad.clone())
        })
        .collect();
    b.evaluate(&batch, &mut noise.clone());

    let h = 1e-2;
    for (i, (name, grad)) in analytic.iter().enumerate() {
        assert!(grad.iter().any(|g| *g != 0.0), "{:?} {name}: zero gradient", O::METHOD);
        for trial in 0..4 {
            let theta = b.block(i).1.clone();
            let d: Vec<f32> = theta.iter().map(|_| rng.normal()).collect();
            let norm = d.iter().map(|x| x * x).sum::<f32>().sqrt();
            let plus: Vec<f32> = theta.iter().zip(&d).map(|(t, d)| t + h * d / norm).collect();
            let minus: Vec<f32> = theta.iter().zip(&d).map(|(t, d)| t - h * d / norm).collect();
            // The step actually taken in f32, for the directional derivative the gradient predicts.
            let predicted: f64 = grad
                .iter()
                .zip(plus.iter().zip(&minus))
                .map(|(g, (p, m))| (*g as f64) * (p - m) as f64)
                .sum();
            *b.block(i).1 = plus;
            let up = b.evaluate(&batch, &mut noise.clone()) as f64;
            *b.block(i).1 = minus;
            let down = b.evaluate(&batch, &mut noise.clone()) as f64;
            *b.block(i).1 = theta;
            let (fd, an) = ((up - down) / (2.0 * h as f64), predicted / (2.0 * h as f64));
            assert!(
                (fd - an).abs() <= 2e-2 * an.abs() + 2e-3,
                "{:?} {name} direction {trial}: finite differences {fd}, gradient {an}",
                O::METHOD
            );
        }
    }
}
