//! Every representation behind one interface: ARC and the baselines of the paper's appendix,
//! trained on the same dataset with the same held-out split, ReLU networks with linear outputs
//! and Adam at `repr.lr`. Each exposes its encoder φ (state → latent) as one [`Mlp`] over a flat
//! parameter vector, which is what the server publishes and serves.
//!
//! Objectives (means over a minibatch of `repr.pairs_per_step` samples; ‖·‖ is Euclidean):
//! - `arc`: E[(‖φ(s_i) − φ(s_j)‖ − D_act(s_i, s_j))²] over pairs of the D_act matrix of
//!   `dact_goals` states averaged over `dact_states` states, recomputed with the newest policy.
//! - `vae`: ‖dec(z) − ŝ‖² + β KL(q(z|s) ‖ N(0, I)), z = μ(s) + σ ⊙ ε, ŝ the standardised state
//!   (reconstructions of `vae` and `predictive` target states standardised with the training
//!   statistics of the first refit). Choice: σ is a learned
//!   state-independent vector (the paper does not give the encoder's variance head), so φ = μ is
//!   one network like every other method's.
//! - `slowness`: ‖φ(s_t) − φ(s_{t+1})‖² + max(0, m − ‖φ(s_a) − φ(s_b)‖)² for random pairs (a, b):
//!   slowness alone is minimised by a constant φ; the hinge (margin `slowness_margin`) prevents it.
//! - `predictive`: ‖dec(φ(s_t)) − s_t‖² + ‖f(φ(s_t), a_t) − φ(s_{t+1})‖² (latent forward model f
//!   with reconstruction).
//! - `inverse`: ‖g(φ(s_t), φ(s_{t+1})) − a_t‖² + β ‖f(φ(s_t), a_t) − φ(s_{t+1})‖².
//! - `state`: φ(s) = s; nothing to fit.

use crate::arc::Phi;
use crate::dact::dact;
use crate::dataset::{Dataset, Split, Transitions};
use arcrl_shared::nn::{Adam, GaussianPolicy, Mlp, MlpWork};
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

/// An optimiser's moments and step count as tensors `<name>.adam_m`, `.adam_v`, `.adam_t`.
fn adam_state(name: &str, adam: &Adam) -> Vec<(String, Vec<f32>)> {
    vec![
        (format!("{name}.adam_m"), adam.m.clone()),
        (format!("{name}.adam_v"), adam.v.clone()),
        // Exact as f32 up to 2^24 steps (33 000 refits of 500 steps).
        (format!("{name}.adam_t"), vec![adam.t as f32]),
    ]
}

fn restore_adam(t: &mut HashMap<String, Vec<f32>>, name: &str, adam: &mut Adam) -> Result<(), String> {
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

/// A fresh representation of `cfg.method` for states of `state_dim` and actions of `act_dim`.
pub fn make(state_dim: usize, act_dim: usize, cfg: &ReprConfig, rng: &mut Rng) -> Box<dyn Representation> {
    match cfg.method {
        Method::Arc => Box::new(ArcRepr::new(state_dim, cfg, rng)),
        Method::State => {
            Box::new(StateRepr { mlp: phi_network(state_dim, cfg), params: identity_params(state_dim) })
        }
        m => Box::new(Baseline::new(m, state_dim, act_dim, cfg, rng)),
    }
}

/// ARC: φ regressed onto D_act of the newest policy.
pub struct ArcRepr {
    phi: Phi,
    cfg: ReprConfig,
}

impl ArcRepr {
    fn new(state_dim: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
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
        let mut s = vec![("encoder".to_string(), self.phi.params.clone())];
        s.extend(adam_state("encoder", &self.phi.adam));
        s
    }
    fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        self.phi.params = take(t, "encoder", self.phi.params.len())?;
        restore_adam(t, "encoder", &mut self.phi.adam)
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

/// The raw state.
struct StateRepr {
    mlp: Mlp,
    params: Vec<f32>,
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
        RefitReport { train_loss: 0.0, val_loss: 0.0 }
    }
    fn held_out_loss(&mut self, _: &Dataset, _: Option<PolicyRef>, _: &mut Rng) -> f32 {
        0.0
    }
}

/// A network with its optimiser and a gradient accumulator (a loss may use it more than once).
struct Net {
    mlp: Mlp,
    params: Vec<f32>,
    adam: Adam,
    work: MlpWork,
    grad: Vec<f32>,
    acc: Vec<f32>,
}

impl Net {
    fn new(mlp: Mlp, rng: &mut Rng, lr: f32) -> Self {
        let params = mlp.init(rng, 1.0);
        let n = params.len();
        Self {
            mlp,
            params,
            adam: Adam::new(n, lr),
            work: MlpWork::default(),
            grad: vec![0.0; n],
            acc: vec![0.0; n],
        }
    }

    fn mlp(din: usize, hidden: &[usize], dout: usize) -> Mlp {
        let mut sizes = vec![din];
        sizes.extend_from_slice(hidden);
        sizes.push(dout);
        Mlp::new(&sizes, arcrl_shared::nn::Activation::Relu)
    }

    /// Forward pass of the rows of `x`, cached for [`Net::backward`].
    fn forward(&mut self, x: &[f32]) -> Vec<f32> {
        let rows = x.len() / self.mlp.input_dim();
        let mut out = vec![0.0; rows * self.mlp.output_dim()];
        self.mlp.forward(&self.params, x, rows, &mut self.work, &mut out);
        out
    }

    /// Adds the parameter gradient of the last forward pass to the accumulator; returns the
    /// gradient with respect to its input.
    fn backward(&mut self, grad_out: &[f32]) -> Vec<f32> {
        let mut gi = vec![0.0; grad_out.len() / self.mlp.output_dim() * self.mlp.input_dim()];
        self.mlp.backward(&self.params, &mut self.work, grad_out, &mut self.grad, Some(&mut gi));
        self.acc.iter_mut().zip(&self.grad).for_each(|(a, g)| *a += g);
        gi
    }

    fn step(&mut self) {
        self.adam.step(&mut self.params, &self.acc);
        self.acc.iter_mut().for_each(|a| *a = 0.0);
    }

    fn state(&self, name: &str) -> Vec<(String, Vec<f32>)> {
        let mut s = vec![(name.to_string(), self.params.clone())];
        s.extend(adam_state(name, &self.adam));
        s
    }

    fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>, name: &str) -> Result<(), String> {
        self.params = take(t, name, self.params.len())?;
        restore_adam(t, name, &mut self.adam)
    }

    fn discard(&mut self) {
        self.acc.iter_mut().for_each(|a| *a = 0.0);
    }
}

/// Rows of `a` (width `wa`) and `b` (width `wb`) side by side.
fn concat(a: &[f32], wa: usize, b: &[f32], wb: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    for (ra, rb) in a.chunks_exact(wa).zip(b.chunks_exact(wb.max(1))) {
        out.extend_from_slice(ra);
        out.extend_from_slice(&rb[..wb]);
    }
    out
}

/// Splits rows of width `wa + wb` into their two column blocks.
fn split_cols(x: &[f32], wa: usize, wb: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for r in x.chunks_exact(wa + wb) {
        a.extend_from_slice(&r[..wa]);
        b.extend_from_slice(&r[wa..]);
    }
    (a, b)
}

/// Mean over rows of ‖pred − target‖², and its gradient with respect to `pred`, times `w`.
fn mse(pred: &[f32], target: &[f32], rows: usize, w: f32) -> (f32, Vec<f32>) {
    let scale = w / rows as f32;
    let loss = pred.iter().zip(target).map(|(p, t)| (p - t) * (p - t)).sum::<f32>() * scale;
    (loss, pred.iter().zip(target).map(|(p, t)| 2.0 * scale * (p - t)).collect())
}

/// A baseline: encoder plus the auxiliary networks its objective needs.
struct Baseline {
    method: Method,
    cfg: ReprConfig,
    sd: usize,
    ad: usize,
    k: usize,
    enc: Net,
    /// VAE/predictive decoder z → s; inverse model (z_t, z_{t+1}) → a.
    aux: Option<Net>,
    /// Latent forward model (z_t, a_t) → z_{t+1} (predictive, inverse).
    forward_model: Option<Net>,
    /// VAE: log σ² of q(z|s), state-independent.
    log_var: Vec<f32>,
    /// Per-dimension mean and standard deviation of the training states at the first refit:
    /// reconstructions target standardised states, so no state dimension's scale dominates and
    /// a small-variance state space does not make the VAE collapse to its prior.
    norm: Option<(Vec<f32>, Vec<f32>)>,
    log_var_adam: Adam,
}

impl Baseline {
    fn new(method: Method, sd: usize, ad: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let k = cfg.latent_dim;
        let h = &cfg.hidden;
        let enc = Net::new(phi_network(sd, cfg), rng, cfg.lr);
        let aux = match method {
            Method::Vae | Method::Predictive => Some(Net::new(Net::mlp(k, h, sd), rng, cfg.lr)),
            Method::Inverse => Some(Net::new(Net::mlp(2 * k, h, ad), rng, cfg.lr)),
            _ => None,
        };
        let forward_model = matches!(method, Method::Predictive | Method::Inverse)
            .then(|| Net::new(Net::mlp(k + ad, h, k), rng, cfg.lr));
        Self {
            method,
            cfg: cfg.clone(),
            sd,
            ad,
            k,
            enc,
            aux,
            forward_model,
            log_var: vec![0.0; k],
            norm: None,
            log_var_adam: Adam::new(k, cfg.lr),
        }
    }

    /// `states` standardised with the stored statistics.
    fn standardised(&self, states: &[f32]) -> Vec<f32> {
        let (mean, std) = self.norm.as_ref().expect("statistics taken at the first refit");
        states.iter().enumerate().map(|(i, s)| (s - mean[i % self.sd]) / std[i % self.sd]).collect()
    }

    fn take_statistics(&mut self, data: &Dataset) {
        if self.norm.is_some() {
            return;
        }
        let all = data.all_states(Split::Train);
        let (sd, n) = (self.sd, (all.len() / self.sd).max(1) as f64);
        let mut mean = vec![0.0f64; sd];
        let mut sq = vec![0.0f64; sd];
        for (i, &s) in all.iter().enumerate() {
            mean[i % sd] += s as f64 / n;
            sq[i % sd] += (s as f64).powi(2) / n;
        }
        let std = (0..sd).map(|d| ((sq[d] - mean[d] * mean[d]).max(0.0).sqrt() as f32).max(1e-3)).collect();
        self.norm = Some((mean.iter().map(|&m| m as f32).collect(), std));
    }

    /// The objective on one minibatch, with gradients accumulated in every network.
    fn loss_and_grad(&mut self, tr: &Transitions, pairs: &[f32], rng: &mut Rng) -> (f32, Vec<f32>) {
        let (sd, ad, k) = (self.sd, self.ad, self.k);
        let n = tr.states.len() / sd;
        let target = self.standardised(&tr.states);
        let mut log_var_grad = vec![0.0; k];
        let loss = match self.method {
            Method::Vae => {
                let mu = self.enc.forward(&tr.states);
                let eps: Vec<f32> = (0..n * k).map(|_| rng.normal()).collect();
                let sigma: Vec<f32> = self.log_var.iter().map(|lv| (0.5 * lv).exp()).collect();
                let z: Vec<f32> = (0..n * k).map(|i| mu[i] + sigma[i % k] * eps[i]).collect();
                let dec = self.aux.as_mut().unwrap();
                let (recon, g) = mse(&dec.forward(&z), &target, n, 1.0);
                let dz = dec.backward(&g);
                let beta = self.cfg.vae_beta;
                let kl: f32 = (0..n * k)
                    .map(|i| 0.5 * (mu[i] * mu[i] + self.log_var[i % k].exp() - self.log_var[i % k] - 1.0))
                    .sum::<f32>()
                    / n as f32;
                let dmu: Vec<f32> = (0..n * k).map(|i| dz[i] + beta * mu[i] / n as f32).collect();
                for i in 0..n * k {
                    log_var_grad[i % k] += dz[i] * eps[i] * 0.5 * sigma[i % k];
                }
                for (g, lv) in log_var_grad.iter_mut().zip(&self.log_var) {
                    *g += beta * 0.5 * (lv.exp() - 1.0);
                }
                self.enc.backward(&dmu);
                recon + beta * kl
            }
            Method::Slowness => {
                // One pass over [s_t; s_{t+1}; s_a; s_b].
                let mut x = tr.states.clone();
                x.extend_from_slice(&tr.next_states);
                x.extend_from_slice(pairs);
                let z = self.enc.forward(&x);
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
                    let gap = self.cfg.slowness_margin - dist;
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
                self.enc.backward(&dz);
                loss
            }
            Method::Predictive | Method::Inverse => {
                let mut x = tr.states.clone();
                x.extend_from_slice(&tr.next_states);
                let z = self.enc.forward(&x);
                let (z0, z1) = z.split_at(n * k);
                let mut dz = vec![0.0; z.len()];
                let beta = if self.method == Method::Inverse { self.cfg.inverse_forward_beta } else { 1.0 };
                // Latent forward model: f(z_t, a_t) ≈ z_{t+1}.
                let f = self.forward_model.as_mut().unwrap();
                let (fwd, g) = mse(&f.forward(&concat(z0, k, &tr.actions, ad)), z1, n, beta);
                let (dz0, _) = split_cols(&f.backward(&g), k, ad);
                for i in 0..n * k {
                    dz[i] += dz0[i];
                    dz[n * k + i] -= g[i];
                }
                let aux = self.aux.as_mut().unwrap();
                let first = if self.method == Method::Predictive {
                    let (recon, g) = mse(&aux.forward(z0), &target, n, 1.0);
                    let d = aux.backward(&g);
                    dz[..n * k].iter_mut().zip(&d).for_each(|(a, b)| *a += b);
                    recon
                } else {
                    let (inv, g) = mse(&aux.forward(&concat(z0, k, z1, k)), &tr.actions, n, 1.0);
                    let (d0, d1) = split_cols(&aux.backward(&g), k, k);
                    dz[..n * k].iter_mut().zip(&d0).for_each(|(a, b)| *a += b);
                    dz[n * k..].iter_mut().zip(&d1).for_each(|(a, b)| *a += b);
                    inv
                };
                self.enc.backward(&dz);
                first + fwd
            }
            Method::Arc | Method::State => unreachable!("not a baseline"),
        };
        (loss, log_var_grad)
    }

    fn batch(&self, data: &Dataset, split: Split, rng: &mut Rng) -> (Transitions, Vec<f32>) {
        let n = self.cfg.pairs_per_step;
        let tr = data.sample_transitions(split, n, rng);
        let pairs =
            if self.method == Method::Slowness { data.sample_states(split, 2 * n, rng) } else { Vec::new() };
        (tr, pairs)
    }

    fn nets(&mut self) -> impl Iterator<Item = &mut Net> {
        std::iter::once(&mut self.enc).chain(self.aux.as_mut()).chain(self.forward_model.as_mut())
    }
}

impl Representation for Baseline {
    fn method(&self) -> Method {
        self.method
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
    fn state(&self) -> Vec<(String, Vec<f32>)> {
        let mut s = self.enc.state("encoder");
        if let Some(n) = &self.aux {
            s.extend(n.state("aux"));
        }
        if let Some(n) = &self.forward_model {
            s.extend(n.state("forward_model"));
        }
        s.push(("log_var".into(), self.log_var.clone()));
        s.extend(adam_state("log_var", &self.log_var_adam));
        if let Some((mean, std)) = &self.norm {
            s.push(("norm_mean".into(), mean.clone()));
            s.push(("norm_std".into(), std.clone()));
        }
        s
    }
    fn restore(&mut self, t: &mut HashMap<String, Vec<f32>>) -> Result<(), String> {
        self.enc.restore(t, "encoder")?;
        if let Some(n) = &mut self.aux {
            n.restore(t, "aux")?;
        }
        if let Some(n) = &mut self.forward_model {
            n.restore(t, "forward_model")?;
        }
        self.log_var = take(t, "log_var", self.k)?;
        restore_adam(t, "log_var", &mut self.log_var_adam)?;
        self.norm = match (t.contains_key("norm_mean"), t.contains_key("norm_std")) {
            (true, true) => Some((take(t, "norm_mean", self.sd)?, take(t, "norm_std", self.sd)?)),
            _ => None,
        };
        Ok(())
    }
    fn refit(&mut self, data: &Dataset, _: Option<PolicyRef>, rng: &mut Rng) -> RefitReport {
        self.take_statistics(data);
        let mut train_loss = f32::NAN;
        for _ in 0..self.cfg.steps_per_refit {
            let (tr, pairs) = self.batch(data, Split::Train, rng);
            let (loss, lv_grad) = self.loss_and_grad(&tr, &pairs, rng);
            train_loss = loss;
            self.nets().for_each(Net::step);
            if self.method == Method::Vae {
                self.log_var_adam.step(&mut self.log_var, &lv_grad);
            }
        }
        let val_loss = self.held_out_loss(data, None, rng);
        RefitReport { train_loss, val_loss }
    }
    fn held_out_loss(&mut self, data: &Dataset, _: Option<PolicyRef>, rng: &mut Rng) -> f32 {
        if !data.has(Split::HeldOut) {
            return f32::NAN;
        }
        self.take_statistics(data);
        let (tr, pairs) = self.batch(data, Split::HeldOut, rng);
        let (loss, _) = self.loss_and_grad(&tr, &pairs, rng);
        self.nets().for_each(Net::discard);
        loss
    }
}
