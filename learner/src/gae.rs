//! Generalised advantage estimation (Schulman et al. 2016).

/// Advantages and λ-returns for `n_traj` fixed-horizon trajectories stored row after row.
///
/// * `rewards`, `values`: `n_traj × horizon`, the value of each visited state.
/// * `last_values`: V(s_T) of the state after the final step, used to bootstrap: the horizon is a
///   time limit, not a terminal state (the goal task has no terminal states).
/// * `gamma`: discount; `lambda`: GAE trade-off between bias (0) and variance (1).
///
/// Returns `(advantages, returns)` with `returns = advantages + values`, the value targets.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    last_values: &[f32],
    horizon: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = last_values.len();
    assert_eq!(rewards.len(), n * horizon);
    assert_eq!(values.len(), n * horizon);
    let mut adv = vec![0.0; n * horizon];
    for (i, &last_v) in last_values.iter().enumerate() {
        let mut running = 0.0;
        for t in (0..horizon).rev() {
            let k = i * horizon + t;
            let next_v = if t + 1 < horizon { values[k + 1] } else { last_v };
            let delta = rewards[k] + gamma * next_v - values[k];
            running = delta + gamma * lambda * running;
            adv[k] = running;
        }
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// Shifts and scales to zero mean and unit standard deviation (a no-op scale if all are equal).
pub fn normalize(x: &mut [f32]) {
    let n = x.len().max(1) as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let std = var.sqrt().max(1e-8);
    x.iter_mut().for_each(|v| *v = (*v - mean) / std);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lambda_one_gives_discounted_returns_minus_values() {
        let r = [1.0, 0.0, 2.0];
        let v = [0.5, 0.2, 0.1];
        let (adv, ret) = gae(&r, &v, &[0.3], 3, 0.9, 1.0);
        let g2 = 2.0 + 0.9 * 0.3;
        let g1 = 0.0 + 0.9 * g2;
        let g0 = 1.0 + 0.9 * g1;
        for (a, (g, vv)) in adv.iter().zip([g0, g1, g2].iter().zip(&v)) {
            assert!((a - (g - vv)).abs() < 1e-6);
        }
        assert!((ret[0] - g0).abs() < 1e-6);
    }
}
