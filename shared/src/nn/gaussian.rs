//! Diagonal-Gaussian densities: log-probability, entropy and KL of the [`super::Policy`] head.

const LOG_2PI: f32 = 1.837_877_1;

/// log N(a; μ, diag(exp(log σ)²)).
pub fn log_prob(action: &[f32], mean: &[f32], log_std: &[f32]) -> f32 {
    let mut lp = 0.0;
    for ((a, m), ls) in action.iter().zip(mean).zip(log_std) {
        let z = (a - m) * (-ls).exp();
        lp += -0.5 * z * z - ls - 0.5 * LOG_2PI;
    }
    lp
}

/// Differential entropy of a diagonal Gaussian: Σ (log σ + ½ log 2πe).
pub fn entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|ls| ls + 0.5 * (LOG_2PI + 1.0)).sum()
}

/// Closed-form KL(N(μ₁, σ₁²) ‖ N(μ₂, σ₂²)) for diagonal Gaussians.
pub fn kl(mean1: &[f32], log_std1: &[f32], mean2: &[f32], log_std2: &[f32]) -> f32 {
    let mut k = 0.0;
    for d in 0..mean1.len() {
        let (v1, v2) = ((2.0 * log_std1[d]).exp(), (2.0 * log_std2[d]).exp());
        let dm = mean1[d] - mean2[d];
        k += log_std2[d] - log_std1[d] + (v1 + dm * dm) / (2.0 * v2) - 0.5;
    }
    k
}
