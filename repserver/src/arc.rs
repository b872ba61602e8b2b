//! The ARC embedding φ: a ReLU MLP with a linear output, fitted so that ‖φ(s_i) − φ(s_j)‖₂ ≈
//! T_ij by minimising E[(‖φ(s_i) − φ(s_j)‖ − T_ij)²] over pairs of a target matrix T with Adam
//! (the paper: lr 1e-3, T = D_act). Each refit warm-starts from the previous φ. [`TargetMap`]
//! makes T from D_act (`repr.dact_target`, `repr.dact_normalise`); [`fit_score`] and
//! [`rank_correlation`] say how well φ fits, independent of the target's scale.

use arcrl_shared::nn::{Adam, Dense, Mlp, MlpWork, Rows};
use arcrl_shared::repr::{phi_network, DactNormalise, DactTarget, ReprConfig};
use arcrl_shared::rng::Rng;

/// A chunk of Adam steps that lowers the checked loss by less than this fraction ends a refit
/// with `repr.refit_max_steps` (more steps would mostly chase sampling noise).
pub const CONVERGED_GAIN: f32 = 0.01;

/// φ: network, parameters and optimiser state.
pub struct Phi {
    /// The network: state → latent.
    pub mlp: Mlp,
    /// Flat parameters.
    pub params: Vec<f32>,
    /// Optimiser state, kept across refits (warm start).
    pub adam: Adam,
    work: MlpWork,
    z: Vec<f32>,
    grad_z: Vec<f32>,
    grad: Vec<f32>,
}

impl Phi {
    /// A fresh φ for states of `state_dim`.
    pub fn new(state_dim: usize, cfg: &ReprConfig, rng: &mut Rng) -> Self {
        let mlp = phi_network(state_dim, cfg);
        let params = mlp.init(rng, 1.0);
        let adam = Adam::new(params.len(), cfg.lr);
        Self { mlp, params, adam, work: MlpWork::default(), z: vec![], grad_z: vec![], grad: vec![] }
    }

    /// Embeddings of `states` into `out` (`rows × latent_dim`).
    pub fn embed(&mut self, states: &dyn Rows, out: &mut [f32]) {
        self.mlp.forward_rows(&self.params, states, &mut self.work, out);
    }

    /// ‖φ_i − φ_j‖ of every pair i < j of `states` (`N × state_dim`), in [`upper_pairs`] order.
    pub fn pair_distances(&mut self, states: &[f32]) -> Vec<f32> {
        let n = states.len() / self.mlp.input_dim();
        let mut z = vec![0.0; n * self.mlp.output_dim()];
        self.embed(&Dense::new(states, self.mlp.input_dim()), &mut z);
        latent_pair_distances(&z, self.mlp.output_dim())
    }

    /// Mean squared error (‖φ_i − φ_j‖ − T_ij)² over every pair i < j of `states` (`N × state_dim`)
    /// and their N × N target matrix `t`.
    pub fn loss(&mut self, states: &[f32], t: &[f32]) -> f32 {
        let n = states.len() / self.mlp.input_dim();
        mean_squared_error(&self.pair_distances(states), &upper_pairs(t, n))
    }

    /// `cfg.steps_per_refit` Adam steps on random pairs of the N × N target matrix `t` of
    /// `states`; returns the mean pair loss of the last step.
    pub fn fit(&mut self, states: &[f32], t: &[f32], cfg: &ReprConfig, rng: &mut Rng) -> f32 {
        self.fit_steps(states, t, cfg.steps_per_refit, cfg.pairs_per_step, cfg.states_per_step, rng)
    }

    /// One refit: [`Phi::fit`], or with `cfg.refit_max_steps > 0` chunks of `cfg.steps_per_refit`
    /// steps until `cfg.refit_patience` chunks in a row fail to lower the loss on `check` (states
    /// and target matrix, fixed for the refit) by [`CONVERGED_GAIN`] of the lowest loss so far, or
    /// `refit_max_steps` steps are done. Returns the steps taken.
    pub fn fit_until_converged(
        &mut self,
        train: (&[f32], &[f32]),
        check: (&[f32], &[f32]),
        cfg: &ReprConfig,
        rng: &mut Rng,
    ) -> usize {
        let (states, t) = train;
        if cfg.refit_max_steps == 0 {
            self.fit(states, t, cfg, rng);
            return cfg.steps_per_refit;
        }
        let mut lowest = self.loss(check.0, check.1);
        let (mut steps, mut stalled) = (0, 0);
        while steps < cfg.refit_max_steps {
            let chunk = cfg.steps_per_refit.min(cfg.refit_max_steps - steps);
            self.fit_steps(states, t, chunk, cfg.pairs_per_step, cfg.states_per_step, rng);
            steps += chunk;
            let after = self.loss(check.0, check.1);
            if after.is_nan() {
                break;
            }
            if lowest - after >= CONVERGED_GAIN * lowest {
                (lowest, stalled) = (after, 0);
            } else {
                stalled += 1;
                if stalled >= cfg.refit_patience {
                    break;
                }
            }
        }
        steps
    }

    /// `steps` Adam steps of `pairs` random pairs each on the N × N target matrix `t` of
    /// `states`; returns the mean pair loss of the last step. With `subset` in 2..N a step draws
    /// `subset` distinct states first and its pairs among them, so that it runs φ forward and
    /// backward on those rows only (`repr.states_per_step`); otherwise on all N.
    pub fn fit_steps(
        &mut self,
        states: &[f32],
        t: &[f32],
        steps: usize,
        pairs: usize,
        subset: usize,
        rng: &mut Rng,
    ) -> f32 {
        let din = self.mlp.input_dim();
        let n = states.len() / din;
        assert_eq!(t.len(), n * n, "target matrix for {n} states");
        assert!(n >= 2, "φ needs at least two states");
        let m = if (2..n).contains(&subset) { subset } else { n };
        let k = self.mlp.output_dim();
        self.z.resize(m * k, 0.0);
        self.grad_z.resize(m * k, 0.0);
        self.grad.resize(self.params.len(), 0.0);
        let mut pick: Vec<usize> = (0..n).collect();
        let mut rows_buf = Vec::new();
        let b = pairs;
        let mut last = 0.0;
        for _ in 0..steps {
            if m < n {
                // A partial Fisher–Yates shuffle: the first m of `pick` are the step's states.
                for a in 0..m {
                    let c = a + rng.below(n - a);
                    pick.swap(a, c);
                }
                rows_buf.clear();
                for &i in &pick[..m] {
                    rows_buf.extend_from_slice(&states[i * din..(i + 1) * din]);
                }
            }
            let rows = Dense::new(if m < n { &rows_buf[..] } else { states }, din);
            self.mlp.forward_rows(&self.params, &rows, &mut self.work, &mut self.z);
            self.grad_z.iter_mut().for_each(|g| *g = 0.0);
            let mut sum = 0.0f64;
            for _ in 0..b {
                let i = rng.below(m);
                let j = (i + 1 + rng.below(m - 1)) % m;
                let (zi, zj) = (&self.z[i * k..(i + 1) * k], &self.z[j * k..(j + 1) * k]);
                let r = dist(zi, zj);
                // `pick` is the identity when the step uses all states.
                let e = r - t[pick[i] * n + pick[j]];
                sum += (e * e) as f64;
                // d e² / d z_i = 2e (z_i − z_j) / r; the pair mean divides by b.
                let c = 2.0 * e / (r.max(1e-6) * b as f32);
                for t in 0..k {
                    let g = c * (self.z[i * k + t] - self.z[j * k + t]);
                    self.grad_z[i * k + t] += g;
                    self.grad_z[j * k + t] -= g;
                }
            }
            self.mlp.backward(&self.params, &mut self.work, &self.grad_z, &mut self.grad, None);
            self.adam.step(&mut self.params, &self.grad);
            last = (sum / b as f64) as f32;
        }
        last
    }
}

fn dist(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// How one refit turns D_act matrices into targets: [`ReprConfig::dact_target`], then division
/// by the [`ReprConfig::dact_normalise`] divisor, which the refit's training matrix fixes so
/// that its held-out targets are in the same units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetMap {
    /// The transform of each D_act value.
    pub target: DactTarget,
    /// What transformed values are divided by (1 without normalisation).
    pub divisor: f32,
}

impl TargetMap {
    /// The map of a refit whose training D_act matrix is `train` (`n × n`).
    pub fn for_refit(cfg: &ReprConfig, train: &[f32], n: usize) -> Self {
        let target = cfg.dact_target;
        let divisor = match cfg.dact_normalise {
            DactNormalise::None => 1.0,
            DactNormalise::Mean => {
                let off = upper_pairs(train, n);
                let mean = off.iter().map(|&d| target.apply(d) as f64).sum::<f64>() / off.len().max(1) as f64;
                // A policy that ignores its goal gives D_act ≡ 0: nothing to normalise.
                if mean.is_finite() && mean > 1e-12 {
                    mean as f32
                } else {
                    1.0
                }
            }
        };
        Self { target, divisor }
    }

    /// The target matrix of D_act matrix `d`.
    pub fn apply(&self, d: &[f32]) -> Vec<f32> {
        d.iter().map(|&x| self.target.apply(x) / self.divisor).collect()
    }
}

/// The entries i < j of the `n × n` matrix `m`, row by row.
pub fn upper_pairs(m: &[f32], n: usize) -> Vec<f32> {
    assert_eq!(m.len(), n * n, "an {n} × {n} matrix");
    (0..n).flat_map(|i| m[i * n + i + 1..(i + 1) * n].iter().copied()).collect()
}

/// ‖z_i − z_j‖ of every pair i < j of the rows of `z` (`n × k`), in [`upper_pairs`] order.
pub fn latent_pair_distances(z: &[f32], k: usize) -> Vec<f32> {
    assert!(k > 0 && z.len().is_multiple_of(k), "{} values are not rows of {k}", z.len());
    let n = z.len() / k;
    let mut out = Vec::with_capacity(n * n.saturating_sub(1) / 2);
    for i in 0..n {
        for j in i + 1..n {
            out.push(dist(&z[i * k..(i + 1) * k], &z[j * k..(j + 1) * k]));
        }
    }
    out
}

/// Mean of (a_p − b_p)² (NaN when empty).
pub fn mean_squared_error(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "paired values");
    let sum: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    (sum / a.len() as f64) as f32
}

/// R² of distances against their targets: 1 − mean (dist − target)² / variance of the targets.
/// 1 is a perfect fit, 0 no better than the constant mean target, whatever the targets' scale.
/// NaN when there are no pairs or the targets are constant.
pub fn fit_score(dist: &[f32], target: &[f32]) -> f32 {
    assert_eq!(dist.len(), target.len(), "paired values");
    let n = target.len() as f64;
    let mean = target.iter().map(|&t| t as f64).sum::<f64>() / n;
    let var = target.iter().map(|&t| (t as f64 - mean).powi(2)).sum::<f64>() / n;
    if target.is_empty() || var <= 0.0 {
        return f32::NAN;
    }
    (1.0 - mean_squared_error(dist, target) as f64 / var) as f32
}

/// Spearman's rank correlation of paired values (ties get their mean rank): 1 when one orders
/// the pairs exactly as the other. Independent of any monotone transform of either, so it is the
/// same against D_act and against every [`TargetMap`] of it. NaN for fewer than two pairs, a
/// constant side or a non-finite value.
pub fn rank_correlation(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "paired values");
    if a.len() < 2 || a.iter().chain(b).any(|x| !x.is_finite()) {
        return f32::NAN;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let m = (a.len() as f64 - 1.0) / 2.0; // the mean rank
    let (mut sab, mut saa, mut sbb) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in ra.iter().zip(&rb) {
        let (x, y) = (x - m, y - m);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa == 0.0 || sbb == 0.0 {
        return f32::NAN;
    }
    (sab / (saa * sbb).sqrt()) as f32
}

/// 0-based ranks of `v`, tied values sharing the mean of their ranks.
fn ranks(v: &[f32]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
    let mut r = vec![0.0; v.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && v[order[end]] == v[order[start]] {
            end += 1;
        }
        let mean = (start + end - 1) as f64 / 2.0;
        order[start..end].iter().for_each(|&i| r[i] = mean);
        start = end;
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_score_is_one_for_a_perfect_fit_zero_for_the_mean_and_scale_free() {
        let t = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(fit_score(&t, &t), 1.0);
        assert!(fit_score(&[2.5; 4], &t).abs() < 1e-6);
        let (noisy, t10) = ([1.2, 1.9, 3.3, 3.8], t.map(|x| 10.0 * x));
        let scaled = noisy.map(|x| 10.0 * x);
        assert!((fit_score(&noisy, &t) - fit_score(&scaled, &t10)).abs() < 1e-5);
        assert!(fit_score(&[], &[]).is_nan() && fit_score(&[1.0, 2.0], &[3.0, 3.0]).is_nan());
    }

    #[test]
    fn rank_correlation_sees_order_only() {
        let a = [0.1, 0.5, 0.2, 0.9, 0.7];
        let squared = a.map(|x| x * x);
        assert!((rank_correlation(&a, &squared) - 1.0).abs() < 1e-6, "monotone transform");
        let reversed = a.map(|x| -x);
        assert!((rank_correlation(&a, &reversed) + 1.0).abs() < 1e-6);
        // Ties share their mean rank: [1, 2, 2, 3] has ranks [0, 1.5, 1.5, 3].
        assert_eq!(ranks(&[1.0, 2.0, 2.0, 3.0]), vec![0.0, 1.5, 1.5, 3.0]);
        let r = rank_correlation(&[1.0, 2.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]);
        assert!(r > 0.9 && r < 1.0, "{r}");
        assert!(rank_correlation(&[1.0], &[2.0]).is_nan());
        assert!(rank_correlation(&[1.0, 1.0], &[1.0, 2.0]).is_nan());
        assert!(rank_correlation(&[1.0, f32::NAN], &[1.0, 2.0]).is_nan());
    }

    #[test]
    fn pairs_are_the_upper_triangle_in_the_same_order() {
        let m = [0.0, 1.0, 2.0, 1.0, 0.0, 3.0, 2.0, 3.0, 0.0];
        assert_eq!(upper_pairs(&m, 3), vec![1.0, 2.0, 3.0]);
        let z = [0.0, 0.0, 1.0, 0.0, 0.0, 2.0];
        assert_eq!(latent_pair_distances(&z, 2), vec![1.0, 2.0, 5f32.sqrt()]);
    }

    #[test]
    fn targets_are_transformed_then_divided_by_the_training_mean() {
        let train = [0.0, 4.0, 16.0, 4.0, 0.0, 36.0, 16.0, 36.0, 0.0];
        let cfg = ReprConfig {
            dact_target: DactTarget::Sqrt,
            dact_normalise: DactNormalise::Mean,
            ..ReprConfig::default()
        };
        let map = TargetMap::for_refit(&cfg, &train, 3);
        assert_eq!(map.divisor, 4.0, "mean of √4, √16, √36");
        assert_eq!(map.apply(&[0.0, 64.0]), vec![0.0, 2.0], "held-out values use the same divisor");
        let paper = TargetMap::for_refit(&ReprConfig::default(), &train, 3);
        assert_eq!(paper.apply(&train), train.to_vec(), "the default is D_act itself");
        let flat = TargetMap::for_refit(&cfg, &[0.0; 4], 2);
        assert_eq!(flat.divisor, 1.0, "a goal-blind policy: nothing to divide by");
    }

    /// `n` random 2-D points and the matrix of their Euclidean distances.
    fn points_and_distances(n: usize, rng: &mut Rng) -> (Vec<f32>, Vec<f32>) {
        let states: Vec<f32> = (0..2 * n).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut t = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                t[i * n + j] = dist(&states[2 * i..2 * i + 2], &states[2 * j..2 * j + 2]);
            }
        }
        (states, t)
    }

    #[test]
    fn refit_max_steps_stops_when_the_checked_loss_stalls_or_at_the_cap() {
        let mut rng = Rng::new(3);
        let (states, t) = points_and_distances(24, &mut rng);
        let base =
            ReprConfig { hidden: vec![32], steps_per_refit: 50, pairs_per_step: 64, ..ReprConfig::default() };
        let mut phi = Phi::new(2, &base, &mut rng);
        assert_eq!(
            phi.fit_until_converged((&states, &t), (&states, &t), &base, &mut rng),
            50,
            "off: one chunk"
        );
        let capped = ReprConfig { refit_max_steps: 120, ..base.clone() };
        let steps = phi.fit_until_converged((&states, &t), (&states, &t), &capped, &mut rng);
        assert!(
            steps == 50 || steps == 100 || steps == 120,
            "chunks of 50, the last cut to the cap: {steps}"
        );
        // A generous cap: the loss stalls (within sampling noise) long before it.
        let long = ReprConfig { refit_max_steps: 100_000, ..base };
        let steps = phi.fit_until_converged((&states, &t), (&states, &t), &long, &mut rng);
        assert!(steps < 100_000, "converged before the cap: {steps}");
    }

    #[test]
    fn refit_patience_lets_that_many_chunks_in_a_row_fall_short() {
        let mut rng = Rng::new(4);
        let (states, t) = points_and_distances(24, &mut rng);
        // A check matrix the training target moves away from: no chunk gains on it.
        let zeros = vec![0.0; t.len()];
        let cfg = ReprConfig {
            hidden: vec![32],
            steps_per_refit: 50,
            pairs_per_step: 64,
            refit_max_steps: 500,
            ..ReprConfig::default()
        };
        for patience in [1, 3] {
            let c = ReprConfig { refit_patience: patience, ..cfg.clone() };
            let mut phi = Phi::new(2, &c, &mut Rng::new(9));
            let steps = phi.fit_until_converged((&states, &t), (&states, &zeros), &c, &mut rng);
            assert_eq!(steps, 50 * patience, "patience {patience}");
        }
    }

    #[test]
    fn steps_on_a_subset_of_the_states_fit_the_whole_matrix() {
        let mut rng = Rng::new(5);
        let (states, t) = points_and_distances(64, &mut rng);
        let cfg = ReprConfig { hidden: vec![32], ..ReprConfig::default() };
        let mut phi = Phi::new(2, &cfg, &mut rng);
        let before = phi.loss(&states, &t);
        // 8 of the 64 states a step: every pair of the matrix is fitted all the same.
        phi.fit_steps(&states, &t, 1500, 256, 8, &mut rng);
        let after = phi.loss(&states, &t);
        assert!(after < 0.1 * before, "loss over all pairs {before} → {after}");
        assert_eq!(phi.z.len(), 8 * 2, "the step ran φ on the subset only");
    }
}
