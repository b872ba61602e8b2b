//! The actionable distance (Ghosh et al. 2019, eq. 2):
//!
//!   D_act(s_i, s_j) = E_s[ KL(π(·|s, s_i) ‖ π(·|s, s_j)) + KL(π(·|s, s_j) ‖ π(·|s, s_i)) ],
//!
//! the expectation over M states s of the dataset, for N goal states s_i.
//!
//! With the policy's state-independent Σ = diag(σ²) the symmetric KL is Σ_d (μ_i − μ_j)² / σ_d², so
//! with the "action profile" P_i = [μ(s_m, s_i) / (σ √M)]_{m,d} of each goal, D_act(i, j) = ‖P_i − P_j‖²:
//! one batched forward pass for the profiles and one GEMM P Pᵀ for the whole N × N matrix.
//! [`dact_general`] keeps the general closed form for a state-dependent Σ (and is the test's reference).

use arcrl_shared::nn::gaussian::kl;
use arcrl_shared::nn::gemm::gemm;
use arcrl_shared::nn::{MlpWork, Policy, Rows};
use rayon::prelude::*;

/// concat(s_m, g_i) for row `i · M + m`, goals `i0..i0 + n`.
struct PairInputs<'a> {
    states: &'a [f32],
    goals: &'a [f32],
    sd: usize,
    gd: usize,
    m: usize,
    i0: usize,
    n: usize,
}

impl Rows for PairInputs<'_> {
    fn width(&self) -> usize {
        self.sd + self.gd
    }
    fn len(&self) -> usize {
        self.n * self.m
    }
    fn copy_rows(&self, start: usize, out: &mut [f32]) {
        let (sd, gd) = (self.sd, self.gd);
        for (k, row) in out.chunks_exact_mut(sd + gd).enumerate() {
            let (i, s) = (self.i0 + (start + k) / self.m, (start + k) % self.m);
            row[..sd].copy_from_slice(&self.states[s * sd..(s + 1) * sd]);
            row[sd..].copy_from_slice(&self.goals[i * gd..(i + 1) * gd]);
        }
    }
}

/// Goals per forward block: bounds the activation cache to a few MB while keeping both cores busy.
const GOAL_BLOCK: usize = 40;

/// Action profiles `N × (M · act_dim)`: μ(s_m, g_i) / (σ √M), goals `goals` (`N × goal_dim`),
/// states `states` (`M × state_dim`).
pub fn action_profiles(policy: &Policy, params: &[f32], states: &[f32], goals: &[f32]) -> Vec<f32> {
    gaussian_only(policy);
    let ad = policy.act_dim;
    let sd = state_dim(policy, states, goals);
    let gd = policy.input_dim() - sd;
    let (m, n) = (states.len() / sd, goals.len() / gd.max(1));
    let (_, log_std) = policy.split(params);
    let scale: Vec<f32> = log_std.iter().map(|ls| (-ls).exp() / (m as f32).sqrt()).collect();
    let mut profiles = vec![0.0; n * m * ad];
    let mut work = MlpWork::default();
    for (b, block) in profiles.chunks_mut(GOAL_BLOCK * m * ad).enumerate() {
        let rows = PairInputs { states, goals, sd, gd, m, i0: b * GOAL_BLOCK, n: block.len() / (m * ad) };
        policy.forward_rows(params, &rows, &mut work, block);
        for row in block.chunks_exact_mut(ad) {
            row.iter_mut().zip(&scale).for_each(|(x, s)| *x *= s);
        }
    }
    profiles
}

/// D_act here is the Gaussian closed form (means over σ); a categorical policy has no log σ and
/// its outputs are logits, so the profiles would be silently wrong: refuse it.
fn gaussian_only(policy: &Policy) {
    assert!(
        policy.is_gaussian(),
        "D_act is computed from Gaussian KLs; a categorical policy ({:?}) is not supported",
        policy.head
    );
}

/// The state dimension implied by equal-dimension states and goals (goal space = state space).
fn state_dim(policy: &Policy, states: &[f32], goals: &[f32]) -> usize {
    let din = policy.input_dim();
    assert!(din.is_multiple_of(2), "D_act needs goal space = state space (input {din})");
    let sd = din / 2;
    assert!(
        states.len().is_multiple_of(sd) && goals.len().is_multiple_of(sd),
        "states/goals not rows of {sd}"
    );
    sd
}

/// Output rows per parallel GEMM block.
const GEMM_BLOCK: usize = 128;

/// The N × N actionable-distance matrix of `goals` (`N × state_dim`) averaged over `states`
/// (`M × state_dim`), for the policy at `params` (state-independent Σ; exact up to rounding).
pub fn dact(policy: &Policy, params: &[f32], states: &[f32], goals: &[f32]) -> Vec<f32> {
    let p = action_profiles(policy, params, states, goals);
    let sd = state_dim(policy, states, goals);
    let n = goals.len() / sd;
    let k = p.len() / n.max(1);
    let norms: Vec<f32> = p.chunks_exact(k.max(1)).map(|r| r.iter().map(|x| x * x).sum()).collect();
    let mut d = vec![0.0; n * n];
    d.par_chunks_mut(GEMM_BLOCK * n).enumerate().for_each(|(b, block)| {
        let rows = block.len() / n;
        let a = &p[b * GEMM_BLOCK * k..(b * GEMM_BLOCK + rows) * k];
        gemm(rows, k, n, a, false, &p, true, block, 0.0); // block = P_b Pᵀ
        for (r, row) in block.chunks_exact_mut(n).enumerate() {
            let i = b * GEMM_BLOCK + r;
            for (j, x) in row.iter_mut().enumerate() {
                *x = if i == j { 0.0 } else { (norms[i] + norms[j] - 2.0 * *x).max(0.0) };
            }
        }
    });
    d
}

/// D_act by the general closed form, pair by pair: KL both ways between the Gaussians at every
/// state, whatever Σ is. O(N² M); for tests and for policies with a state-dependent Σ.
pub fn dact_general(policy: &Policy, params: &[f32], states: &[f32], goals: &[f32]) -> Vec<f32> {
    gaussian_only(policy);
    let sd = state_dim(policy, states, goals);
    let (m, n, ad) = (states.len() / sd, goals.len() / sd, policy.act_dim);
    let (_, log_std) = policy.split(params);
    // Means per (goal, state), without any scaling.
    let mut means = vec![0.0; n * m * ad];
    let rows = PairInputs { states, goals, sd, gd: sd, m, i0: 0, n };
    policy.forward_rows(params, &rows, &mut MlpWork::default(), &mut means);
    let mut d = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            let mut sum = 0.0f64;
            for s in 0..m {
                let (a, b) = ((i * m + s) * ad, (j * m + s) * ad);
                let (mi, mj) = (&means[a..a + ad], &means[b..b + ad]);
                sum += (kl(mi, log_std, mj, log_std) + kl(mj, log_std, mi, log_std)) as f64;
            }
            d[i * n + j] = (sum / m as f64) as f32;
        }
    }
    d
}
