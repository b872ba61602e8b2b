//! Categorical densities over `k` logits: log-softmax, log-probability, entropy, KL, sampling and
//! the logit-space derivatives TRPO needs (∇ log p, ∇ H, the Fisher matrix diag p − p pᵀ).
//!
//! An action of a categorical [`super::Policy`] is one `f32` holding the option's index; every
//! function that reads one goes through [`action_index`], which refuses anything else loudly.

use crate::rng::Rng;

/// log Σ_j exp(l_j), shifted by the largest logit so that no exponential overflows.
pub fn log_sum_exp(logits: &[f32]) -> f32 {
    let m = logits.iter().fold(f32::NEG_INFINITY, |m, &l| m.max(l));
    let s: f32 = logits.iter().map(|&l| (l - m).exp()).sum();
    m + s.ln()
}

/// log softmax: `out_j = l_j − log Σ exp(l)`.
pub fn log_softmax(logits: &[f32], out: &mut [f32]) {
    assert_eq!(logits.len(), out.len(), "log_softmax output length");
    let lse = log_sum_exp(logits);
    out.iter_mut().zip(logits).for_each(|(o, l)| *o = l - lse);
}

/// softmax: `out_j = exp(l_j) / Σ exp(l)`.
pub fn softmax(logits: &[f32], out: &mut [f32]) {
    log_softmax(logits, out);
    out.iter_mut().for_each(|o| *o = o.exp());
}

/// The option index an action value names. Panics (in release builds too) unless `action` is an
/// integer in `[0, classes)`: a NaN, a fraction or an out-of-range index means the action did not
/// come from this policy, and silently rounding it would corrupt the log-probabilities.
pub fn action_index(action: f32, classes: usize) -> usize {
    assert!(
        action.is_finite() && action >= 0.0 && action.fract() == 0.0 && (action as usize) < classes,
        "categorical action {action} is not an option index in [0, {classes})"
    );
    action as usize
}

/// log p(a) = l_a − log Σ exp(l).
pub fn log_prob(logits: &[f32], index: usize) -> f32 {
    assert!(index < logits.len(), "option index {index} out of range for {} logits", logits.len());
    logits[index] - log_sum_exp(logits)
}

/// Entropy H(p) = −Σ p_j log p_j = log Σ exp(l) − Σ p_j l_j.
pub fn entropy(logits: &[f32]) -> f32 {
    let lse = log_sum_exp(logits);
    let h: f32 = logits
        .iter()
        .map(|&l| {
            let lp = l - lse;
            -lp.exp() * lp
        })
        .sum();
    // Rounding can leave −1e-8 for a (near) one-hot p; an entropy is never negative.
    h.max(0.0)
}

/// KL(p ‖ q) = Σ p_j (log p_j − log q_j) for p = softmax(`logits_p`), q = softmax(`logits_q`).
pub fn kl(logits_p: &[f32], logits_q: &[f32]) -> f32 {
    assert_eq!(logits_p.len(), logits_q.len(), "KL of categoricals with different class counts");
    let (lse_p, lse_q) = (log_sum_exp(logits_p), log_sum_exp(logits_q));
    let k: f32 = logits_p
        .iter()
        .zip(logits_q)
        .map(|(&lp, &lq)| {
            let log_p = lp - lse_p;
            log_p.exp() * (log_p - (lq - lse_q))
        })
        .sum();
    // KL ≥ 0; rounding can leave a tiny negative value when p ≈ q.
    k.max(0.0)
}

/// Draws an index from softmax(`logits`) by inverting the CDF at one uniform draw of `rng`.
pub fn sample(logits: &[f32], rng: &mut Rng) -> usize {
    let lse = log_sum_exp(logits);
    let u = rng.uniform() as f32;
    let mut cdf = 0.0f32;
    for (j, &l) in logits.iter().enumerate() {
        cdf += (l - lse).exp();
        if u < cdf {
            return j;
        }
    }
    // u lies above the rounded total (Σ p slightly below 1): the last class with p > 0.
    logits.iter().rposition(|&l| (l - lse).exp() > 0.0).unwrap_or(logits.len() - 1)
}

/// The most probable index (the first one on ties): the deterministic action.
pub fn argmax(logits: &[f32]) -> usize {
    assert!(logits.iter().all(|l| !l.is_nan()), "NaN logit: the policy's parameters are not finite");
    let mut best = 0;
    for (j, &l) in logits.iter().enumerate() {
        if l > logits[best] {
            best = j;
        }
    }
    best
}

/// ∂ log p(a) / ∂ l = onehot(a) − p, written to `out`.
pub fn log_prob_grad(logits: &[f32], index: usize, out: &mut [f32]) {
    assert!(index < logits.len(), "option index {index} out of range for {} logits", logits.len());
    softmax(logits, out);
    out.iter_mut().for_each(|o| *o = -*o);
    out[index] += 1.0;
}

/// ∂ H / ∂ l_j = −p_j (log p_j + H), written to `out`.
pub fn entropy_grad(logits: &[f32], out: &mut [f32]) {
    assert_eq!(logits.len(), out.len(), "entropy_grad output length");
    log_softmax(logits, out);
    let h: f32 = out.iter().map(|&lp| -lp.exp() * lp).sum();
    out.iter_mut().for_each(|lp| *lp = -lp.exp() * (*lp + h));
}

/// (diag p − p pᵀ) v = p ⊙ (v − pᵀv), the Fisher matrix of a categorical in logit space (the
/// Hessian of KL(p_old ‖ p_l) at l = l_old), applied to `v` in place, given the probabilities `p`.
pub fn fisher_apply(p: &[f32], v: &mut [f32]) {
    assert_eq!(p.len(), v.len(), "fisher_apply length");
    let pv: f32 = p.iter().zip(v.iter()).map(|(p, v)| p * v).sum();
    v.iter_mut().zip(p).for_each(|(v, p)| *v = p * (*v - pv));
}
