//! Generalised advantage estimation (Schulman et al. 2016).

/// Advantages and λ-returns for `n` fixed-horizon trajectories stored time-major (the rollout
/// layout: index `t * n + i` is step `t` of trajectory `i`).
///
/// * `rewards`, `values`: `horizon × n`, the value of each visited state.
/// * `last_values`: V(s_T) of the state after the final step, used to bootstrap: the horizon is a
///   time limit, not a terminal state (the goal task has no terminal states).
/// * `gamma`: discount; `lambda`: GAE trade-off between bias (0) and variance (1).
///
/// Writes `advantages` and `returns = advantages + values` (the value targets), both `horizon × n`.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    last_values: &[f32],
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let n = last_values.len();
    let horizon = rewards.len() / n.max(1);
    assert_eq!(rewards.len(), n * horizon);
    assert_eq!(values.len(), n * horizon);
    assert_eq!((advantages.len(), returns.len()), (n * horizon, n * horizon));
    for (i, &last_v) in last_values.iter().enumerate() {
        let mut running = 0.0;
        for t in (0..horizon).rev() {
            let k = t * n + i;
            let next_v = if t + 1 < horizon { values[k + n] } else { last_v };
            let delta = rewards[k] + gamma * next_v - values[k];
            running = delta + gamma * lambda * running;
            advantages[k] = running;
            returns[k] = running + values[k];
        }
    }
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
        // Two trajectories interleaved time-major; the second is all zeros.
        let r = [1.0, 0.0, 0.0, 0.0, 2.0, 0.0];
        let v = [0.5, 0.0, 0.2, 0.0, 0.1, 0.0];
        let (mut adv, mut ret) = ([0.0; 6], [0.0; 6]);
        gae(&r, &v, &[0.3, 0.0], 0.9, 1.0, &mut adv, &mut ret);
        let g2 = 2.0 + 0.9 * 0.3;
        let g1 = 0.0 + 0.9 * g2;
        let g0 = 1.0 + 0.9 * g1;
        for (t, g) in [g0, g1, g2].iter().enumerate() {
            assert!((adv[2 * t] - (g - v[2 * t])).abs() < 1e-6);
            assert!((ret[2 * t] - g).abs() < 1e-6);
            assert_eq!(adv[2 * t + 1], 0.0);
        }
    }
}
