//! One iteration of entropy-regularised TRPO (Schulman et al. 2015) on a Gaussian or a
//! categorical policy.
//!
//! Objective, maximised under a mean-KL trust region:
//!   L(θ) = mean_i[ π_θ(a_i|x_i) / π_old(a_i|x_i) · Â_i ] + β · H(π_θ),
//! with Â normalised advantages and H the policy entropy: the state-independent Gaussian entropy,
//! or the mean over the batch of the categorical entropies H(p_i). The entropy enters as a term of
//! the objective, not as a reward bonus: with a state-independent σ a per-step bonus β·H is the
//! same for every state and would vanish from the advantages.
//!
//! The step: gradient g of L at θ_old; natural direction s ≈ F⁻¹ g by conjugate gradient on the
//! Fisher-vector product F v = Jᵀ M J v / N (network block, via one JVP and one VJP on the cached
//! forward pass), with M = diag(1/σ²) for a Gaussian (⊕ 2 v for the log-σ block) and
//! M = diag(p) − p pᵀ per row for a categorical (no further block), plus damping; full step
//! √(2δ / sᵀFs) · s; backtracking line search that accepts only when the mean KL(π_old‖π_θ) ≤ δ
//! **and** L improved, and restores θ_old otherwise. A Gaussian's log-σ block is part of θ and
//! of every step.

use crate::cg::{conjugate_gradient, dot};
use arcrl_shared::config::TrpoConfig;
use arcrl_shared::nn::{categorical, gaussian, Head, MlpWork, Parts, Policy, Rows};
use serde::Serialize;
use std::time::Instant;

/// The samples one TRPO step learns from, read in place (e.g. from shared memory).
pub struct PolicyBatch<'a> {
    /// Policy inputs concat(s, g), one row per sample.
    pub inputs: &'a dyn Rows,
    /// Actions taken, `act_dim` per row (unclipped samples of the behaviour policy; for a
    /// categorical, one option index per row).
    pub actions: Parts<'a>,
    /// Normalised advantages, one per row.
    pub advantages: &'a [f32],
    /// log π_behaviour(a|x) per row when the samples may come from an older policy than the one
    /// being improved; the surrogate is then importance-corrected (see `max_importance_weight`).
    pub behaviour_log_prob: Option<Parts<'a>>,
}

impl PolicyBatch<'_> {
    /// Number of samples.
    pub fn rows(&self) -> usize {
        self.inputs.len()
    }
}

/// What a step did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TrpoStats {
    /// Whether a line-search candidate was accepted (else θ was restored).
    pub accepted: bool,
    /// Mean KL(π_old ‖ π_new) of the accepted step (0 if rejected).
    pub kl: f32,
    /// Objective before the step.
    pub surrogate_before: f32,
    /// Objective after the step (= before if rejected).
    pub surrogate_after: f32,
    /// Policy entropy after the step (for a categorical, the mean over the batch).
    pub entropy: f32,
    /// Backtracks taken before acceptance (or `backtrack_iters` if rejected).
    pub backtracks: usize,
    /// Wall time of the Fisher-vector products (ms, total over CG).
    pub fvp_ms: f64,
    /// Mean KL of the last line-search candidate tried (accepted or not): why a step was refused.
    pub candidate_kl: f32,
    /// Objective of the last line-search candidate tried.
    pub candidate_surrogate: f32,
    /// Mean importance weight π_old/π_behaviour after truncation (1 for on-policy samples).
    pub importance_mean: f32,
    /// Fraction of samples whose importance weight was truncated.
    pub importance_clipped: f32,
}

/// Reusable buffers for TRPO steps on one policy shape.
#[derive(Default)]
pub struct Trpo {
    work: MlpWork,
    /// Network outputs at θ_old (means or logits), one row per sample.
    mean_old: Vec<f32>,
    /// Network outputs at a line-search candidate.
    mean_new: Vec<f32>,
    /// softmax of `mean_old` (categorical only): the Fisher-vector product's weights.
    probs_old: Vec<f32>,
    logp_old: Vec<f32>,
    advantages: Vec<f32>,
    grad_out: Vec<f32>,
    tangent: Vec<f32>,
}

impl Trpo {
    /// Caches the forward pass at `params` on `inputs`, so [`Trpo::fvp`] can run at `params`.
    pub fn prime(&mut self, policy: &Policy, params: &[f32], inputs: &dyn Rows) {
        self.mean_old.resize(inputs.len() * policy.output_dim(), 0.0);
        policy.forward_rows(params, inputs, &mut self.work, &mut self.mean_old);
        self.cache_probs(policy);
    }

    /// For a categorical, p_old = softmax of the cached logits (the FVP reuses them every CG step).
    fn cache_probs(&mut self, policy: &Policy) {
        if policy.is_gaussian() {
            return;
        }
        let od = policy.output_dim();
        self.probs_old.resize(self.mean_old.len(), 0.0);
        for (l, p) in self.mean_old.chunks(od).zip(self.probs_old.chunks_mut(od)) {
            categorical::softmax(l, p);
        }
    }

    /// Fisher-vector product `(F + damping·I) v` at the parameters of the last cached forward pass.
    pub fn fvp(
        &mut self,
        policy: &Policy,
        params: &[f32],
        rows: usize,
        damping: f32,
        v: &[f32],
        out: &mut [f32],
    ) {
        let (w, log_std) = policy.split(params);
        let nm = policy.mean.num_params();
        let od = policy.output_dim();
        self.tangent.resize(rows * od, 0.0);
        policy.mean.jvp(w, &mut self.work, &v[..nm], &mut self.tangent);
        let inv_n = 1.0 / rows as f32;
        match policy.head {
            Head::Gaussian => {
                for row in self.tangent.chunks_mut(od) {
                    for d in 0..od {
                        row[d] *= (-2.0 * log_std[d]).exp() * inv_n;
                    }
                }
            }
            Head::Categorical { .. } => {
                assert_eq!(self.probs_old.len(), rows * od, "fvp before prime/step cached the forward pass");
                for (t, p) in self.tangent.chunks_mut(od).zip(self.probs_old.chunks(od)) {
                    categorical::fisher_apply(p, t);
                    t.iter_mut().for_each(|x| *x *= inv_n);
                }
            }
        }
        policy.mean.backward(w, &mut self.work, &self.tangent, &mut out[..nm], None);
        // The log-σ block of a Gaussian (empty for a categorical).
        for d in 0..policy.head_params() {
            out[nm + d] = 2.0 * v[nm + d];
        }
        out.iter_mut().zip(v).for_each(|(o, x)| *o += damping * x);
    }

    /// Objective, mean KL from π_old and entropy term H of the policy at `params` (forward pass
    /// into `mean_new`).
    fn evaluate(
        &mut self,
        policy: &Policy,
        params: &[f32],
        log_std_old: &[f32],
        batch: &PolicyBatch,
        beta: f32,
    ) -> (f32, f32, f32) {
        let od = policy.output_dim();
        let rows = batch.rows();
        self.mean_new.resize(rows * od, 0.0);
        policy.forward_rows(params, batch.inputs, &mut self.work, &mut self.mean_new);
        let (_, log_std) = policy.split(params);
        let (mut surr, mut kl_sum, mut h_sum) = (0.0f64, 0.0f64, 0.0f64);
        for (i, a) in batch.actions.iter().enumerate() {
            let (m_new, m_old) = (&self.mean_new[i * od..(i + 1) * od], &self.mean_old[i * od..(i + 1) * od]);
            let ratio = (policy.log_prob(params, a, m_new) - self.logp_old[i]).exp();
            surr += (ratio * self.advantages[i]) as f64;
            match policy.head {
                Head::Gaussian => kl_sum += gaussian::kl(m_old, log_std_old, m_new, log_std) as f64,
                Head::Categorical { .. } => {
                    kl_sum += categorical::kl(m_old, m_new) as f64;
                    h_sum += categorical::entropy(m_new) as f64;
                }
            }
        }
        let n = rows as f64;
        let h = match policy.head {
            Head::Gaussian => gaussian::entropy(log_std),
            Head::Categorical { .. } => (h_sum / n) as f32,
        };
        ((surr / n) as f32 + beta * h, (kl_sum / n) as f32, h)
    }

    /// One TRPO update of `params` in place.
    pub fn step(
        &mut self,
        policy: &Policy,
        params: &mut [f32],
        batch: &PolicyBatch,
        cfg: &TrpoConfig,
    ) -> TrpoStats {
        let (ad, od) = (policy.act_dim, policy.output_dim());
        let rows = batch.rows();
        assert_eq!(batch.inputs.width(), policy.input_dim(), "input width");
        assert_eq!((batch.actions.len(), batch.actions.width()), (rows, ad), "actions shape");
        assert_eq!(batch.advantages.len(), rows, "advantages length");
        let old = params.to_vec();
        let (w_old, log_std_old) = policy.split(&old);
        let log_std_old = log_std_old.to_vec();

        // Forward at θ_old (cached for the gradient and every FVP).
        self.mean_old.resize(rows * od, 0.0);
        policy.mean.forward_rows(w_old, batch.inputs, &mut self.work, &mut self.mean_old);
        self.cache_probs(policy);
        self.logp_old.clear();
        for (i, a) in batch.actions.iter().enumerate() {
            self.logp_old.push(policy.log_prob(&old, a, &self.mean_old[i * od..(i + 1) * od]));
        }

        // Importance correction for lagged samples: L(θ) = mean[π_θ/π_old · min(π_old/β, ρ̄) · Â]
        // keeps the trust region around π_old while estimating the surrogate under β's data.
        self.advantages.clear();
        self.advantages.extend_from_slice(batch.advantages);
        let (mut w_sum, mut clipped) = (0.0f64, 0usize);
        match &batch.behaviour_log_prob {
            Some(b) => {
                assert_eq!((b.len(), b.width()), (rows, 1), "behaviour_log_prob shape");
                for (i, lb) in b.iter().enumerate() {
                    let w = (self.logp_old[i] - lb[0]).exp();
                    let w = if w > cfg.max_importance_weight {
                        clipped += 1;
                        cfg.max_importance_weight
                    } else {
                        w
                    };
                    w_sum += w as f64;
                    self.advantages[i] *= w;
                }
            }
            None => w_sum = rows as f64,
        }

        // Gradient of L at θ_old: ∇ log π · Â (ratio = 1), plus β ∇H.
        let nm = policy.mean.num_params();
        let mut g = vec![0.0; params.len()];
        self.grad_out.resize(rows * od, 0.0);
        let inv_n = 1.0 / rows as f32;
        let entropy_old = match policy.head {
            Head::Gaussian => {
                // ∂/∂μ = Â (a − μ)/σ², ∂/∂log σ = Â ((a − μ)²/σ² − 1), and ∂H/∂log σ = 1.
                let inv_var: Vec<f32> = log_std_old.iter().map(|ls| (-2.0 * ls).exp()).collect();
                let mut g_log_std = vec![0.0f64; ad];
                for (i, a) in batch.actions.iter().enumerate() {
                    for d in 0..ad {
                        let k = i * ad + d;
                        let diff = a[d] - self.mean_old[k];
                        self.grad_out[k] = self.advantages[i] * diff * inv_var[d] * inv_n;
                        g_log_std[d] += (self.advantages[i] * (diff * diff * inv_var[d] - 1.0)) as f64;
                    }
                }
                policy.mean.backward(w_old, &mut self.work, &self.grad_out, &mut g[..nm], None);
                for d in 0..ad {
                    g[nm + d] = (g_log_std[d] / rows as f64) as f32 + cfg.entropy_coef;
                }
                gaussian::entropy(&log_std_old)
            }
            Head::Categorical { .. } => {
                // At the logits: Â (onehot(a) − p) / N + β ∂H/∂l / N, with ∂H/∂l_j = −p_j (log p_j + H).
                let mut dh = vec![0.0f32; od];
                let mut h_sum = 0.0f64;
                for (i, a) in batch.actions.iter().enumerate() {
                    let (l, go) =
                        (&self.mean_old[i * od..(i + 1) * od], &mut self.grad_out[i * od..(i + 1) * od]);
                    categorical::log_prob_grad(l, categorical::action_index(a[0], od), go);
                    categorical::entropy_grad(l, &mut dh);
                    for (g, h) in go.iter_mut().zip(&dh) {
                        *g = (self.advantages[i] * *g + cfg.entropy_coef * h) * inv_n;
                    }
                    h_sum += categorical::entropy(l) as f64;
                }
                policy.mean.backward(w_old, &mut self.work, &self.grad_out, &mut g, None);
                (h_sum / rows as f64) as f32
            }
        };

        // Natural direction and step length.
        let mut fvp_time = 0.0;
        let (s, residual) = conjugate_gradient(
            |v, out| {
                let t = Instant::now();
                self.fvp(policy, &old, rows, cfg.cg_damping, v, out);
                fvp_time += t.elapsed().as_secs_f64();
            },
            &g,
            cfg.cg_iters,
            1e-10,
        );
        // sᵀ(F + λI)s from CG's residual (b − H s), saving one Fisher-vector product.
        let shs = (dot(&s, &g) - dot(&s, &residual)).max(1e-20);
        let step_len = (2.0 * cfg.max_kl / shs).sqrt();

        let surrogate_before = self.advantages.iter().sum::<f32>() * inv_n + cfg.entropy_coef * entropy_old;
        let mut stats = TrpoStats {
            surrogate_before,
            fvp_ms: fvp_time * 1e3,
            importance_mean: (w_sum / rows as f64) as f32,
            importance_clipped: clipped as f32 / rows as f32,
            ..Default::default()
        };
        let mut frac = 1.0f32;
        for k in 0..cfg.backtrack_iters {
            for i in 0..params.len() {
                params[i] = old[i] + frac * step_len * s[i];
            }
            // The floor is on log σ: a categorical has no such block.
            if let (Some(floor), Head::Gaussian) = (cfg.min_log_std, policy.head) {
                params[nm..].iter_mut().for_each(|ls| *ls = ls.max(floor));
            }
            let (surr, mean_kl, entropy) =
                self.evaluate(policy, params, &log_std_old, batch, cfg.entropy_coef);
            stats.candidate_kl = mean_kl;
            stats.candidate_surrogate = surr;
            if mean_kl.is_finite() && mean_kl <= cfg.max_kl && surr > surrogate_before {
                stats.accepted = true;
                stats.kl = mean_kl;
                stats.surrogate_after = surr;
                stats.backtracks = k;
                stats.entropy = entropy;
                return stats;
            }
            frac *= cfg.backtrack_coef;
        }
        params.copy_from_slice(&old);
        stats.surrogate_after = surrogate_before;
        stats.backtracks = cfg.backtrack_iters;
        stats.entropy = entropy_old;
        stats
    }
}
