//! The paper's figure 5, perturbation analysis: from one state of a run's dataset, perturb the
//! factor that matters for control (the car's position, the ant's torso position, the pushed
//! block's position) and, separately, a secondary factor (the car's heading, the ant's joint
//! angles, the end-effector's position); embed both clouds with each representation and project
//! them together to 2-D with classical MDS.
//!
//! The number for the paper's claim, per representation: the **secondary/important spread ratio**,
//! the mean latent distance of the secondary-perturbed states from the unperturbed one divided by
//! that of the important-perturbed states. An actionable representation should move little when
//! only the secondary factor changes, so the claim is that ARC's ratio is the smallest; the raw
//! state's ratio only reflects the perturbation sizes chosen below.

use arcrl_shared::env::ant::joint_limits;
use arcrl_shared::rng::Rng;

/// The two clouds around one base state.
#[derive(Debug, Clone)]
pub struct Perturbations {
    /// The unperturbed state.
    pub base: Vec<f32>,
    /// `n × state_dim`: the important factor perturbed.
    pub important: Vec<f32>,
    /// `n × state_dim`: the secondary factor perturbed.
    pub secondary: Vec<f32>,
    /// What the important factor is.
    pub important_factor: &'static str,
    /// What the secondary factor is.
    pub secondary_factor: &'static str,
}

impl Perturbations {
    /// Base, then the important cloud, then the secondary cloud (`(1 + 2n) × state_dim`).
    pub fn stacked(&self) -> Vec<f32> {
        [self.base.as_slice(), &self.important, &self.secondary].concat()
    }
}

/// `n` perturbations of each factor of `base` for environment `env`. Sizes: the success
/// threshold ε of the task for positions (the scale at which the GCP's goals differ), ±90° of
/// heading for the car, ±0.3 rad per ant joint (within its limits), ±0.3 m of end-effector.
pub fn perturb(env: &str, base: &[f32], n: usize, rng: &mut Rng) -> Result<Perturbations, String> {
    let sd = base.len();
    let mut important = Vec::with_capacity(n * sd);
    let mut secondary = Vec::with_capacity(n * sd);
    let (imp, sec): (&'static str, &'static str) = match (env, sd) {
        ("wheeled" | "wheeled-rooms", 6) => {
            let theta = base[3].atan2(base[2]);
            for _ in 0..n {
                let mut s = base.to_vec();
                s[0] = (s[0] + rng.range(-0.5, 0.5)).clamp(-1.5, 1.5);
                s[1] = (s[1] + rng.range(-0.5, 0.5)).clamp(-1.5, 1.5);
                important.extend_from_slice(&s);
                let mut s = base.to_vec();
                let t = theta + rng.range(-std::f32::consts::FRAC_PI_2, std::f32::consts::FRAC_PI_2);
                (s[2], s[3]) = (t.cos(), t.sin());
                secondary.extend_from_slice(&s);
            }
            ("position (x, y)", "heading θ")
        }
        ("ant", 15) => {
            for _ in 0..n {
                let mut s = base.to_vec();
                s[0] += rng.range(-1.0, 1.0);
                s[1] += rng.range(-1.0, 1.0);
                important.extend_from_slice(&s);
                let mut s = base.to_vec();
                for k in 0..8 {
                    let (lo, hi) = joint_limits(k);
                    s[7 + k] = (s[7 + k] + rng.range(-0.3, 0.3)).clamp(lo, hi);
                }
                secondary.extend_from_slice(&s);
            }
            ("torso position (x, y)", "joint angles")
        }
        ("pusher", 6) => {
            for _ in 0..n {
                let mut s = base.to_vec();
                s[3] += rng.range(-0.3, 0.3);
                s[4] += rng.range(-0.3, 0.3);
                important.extend_from_slice(&s);
                let mut s = base.to_vec();
                for v in &mut s[..3] {
                    *v += rng.range(-0.3, 0.3);
                }
                s[2] = s[2].max(0.0);
                secondary.extend_from_slice(&s);
            }
            ("block position (x, y)", "end-effector position")
        }
        _ => {
            return Err(format!("figure 5 is defined for wheeled, ant and pusher states, not {env} ({sd}-D)"))
        }
    };
    Ok(Perturbations {
        base: base.to_vec(),
        important,
        secondary,
        important_factor: imp,
        secondary_factor: sec,
    })
}

fn dist(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt()
}

/// The secondary/important spread ratio of embeddings `z` (`(1 + 2n) × k`, rows as in
/// [`Perturbations::stacked`]).
pub fn spread_ratio(z: &[f32], k: usize, n: usize) -> f32 {
    let base = &z[..k];
    let mean =
        |from: usize| (from..from + n).map(|i| dist(&z[i * k..(i + 1) * k], base)).sum::<f64>() / n as f64;
    (mean(1 + n) / mean(1).max(1e-12)) as f32
}

/// Classical (Torgerson) MDS of the rows of `z` (`m × k`) into 2-D: the top two eigenvectors of
/// the double-centred squared-distance matrix B = −½ J D² J, scaled by √λ (power iteration with
/// deflation; B is m × m, a few hundred points here).
pub fn classical_mds(z: &[f32], k: usize) -> Vec<f32> {
    let m = z.len() / k;
    let mut b = vec![0.0f64; m * m];
    for i in 0..m {
        for j in 0..m {
            b[i * m + j] = dist(&z[i * k..(i + 1) * k], &z[j * k..(j + 1) * k]).powi(2);
        }
    }
    let row_mean: Vec<f64> = (0..m).map(|i| b[i * m..(i + 1) * m].iter().sum::<f64>() / m as f64).collect();
    let all_mean = row_mean.iter().sum::<f64>() / m as f64;
    for i in 0..m {
        for j in 0..m {
            b[i * m + j] = -0.5 * (b[i * m + j] - row_mean[i] - row_mean[j] + all_mean);
        }
    }
    let mut out = vec![0.0f32; m * 2];
    let mut found: Vec<Vec<f64>> = Vec::new();
    for c in 0..2 {
        // A fixed, non-degenerate start keeps the projection deterministic.
        let mut v: Vec<f64> = (0..m).map(|i| 1.0 + ((i * (c + 3)) % 7) as f64).collect();
        let mut lambda = 0.0;
        for _ in 0..500 {
            let mut w: Vec<f64> = (0..m).map(|i| (0..m).map(|j| b[i * m + j] * v[j]).sum()).collect();
            for u in &found {
                let d: f64 = w.iter().zip(u).map(|(a, b)| a * b).sum();
                w.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
            }
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-300 {
                break;
            }
            lambda = norm;
            v = w.into_iter().map(|x| x / norm).collect();
        }
        for i in 0..m {
            out[i * 2 + c] = (v[i] * lambda.max(0.0).sqrt()) as f32;
        }
        found.push(v);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mds_of_planar_points_keeps_their_distances() {
        let mut rng = Rng::new(4);
        // Points on a plane embedded in 4-D (rotated): MDS must recover all pairwise distances.
        let m = 40;
        let mut z = vec![0.0; m * 4];
        for i in 0..m {
            let (a, b) = (rng.range(-3.0, 3.0), rng.range(-1.0, 1.0));
            z[i * 4..(i + 1) * 4].copy_from_slice(&[a + b, a - b, 0.5 * a, 2.0 * b]);
        }
        let y = classical_mds(&z, 4);
        for i in 0..m {
            for j in 0..m {
                let (d4, d2) = (
                    dist(&z[i * 4..i * 4 + 4], &z[j * 4..j * 4 + 4]),
                    dist(&y[i * 2..i * 2 + 2], &y[j * 2..j * 2 + 2]),
                );
                assert!((d4 - d2).abs() < 1e-3 * (1.0 + d4), "pair {i},{j}: {d4} vs {d2}");
            }
        }
    }

    #[test]
    fn perturbations_change_only_their_factor() {
        let mut rng = Rng::new(1);
        let base = [0.2, -0.3, 1.0, 0.0, 0.1, 0.0];
        let p = perturb("wheeled", &base, 10, &mut rng).unwrap();
        for i in 0..10 {
            let (imp, sec) = (&p.important[i * 6..(i + 1) * 6], &p.secondary[i * 6..(i + 1) * 6]);
            assert_eq!(&imp[2..], &base[2..], "position perturbation moved something else");
            assert_eq!(
                (&sec[..2], &sec[4..]),
                (&base[..2], &base[4..]),
                "heading perturbation moved something else"
            );
            assert!((sec[2].hypot(sec[3]) - 1.0).abs() < 1e-5, "heading stays a unit vector");
        }
        // Equal spreads give ratio 1.
        let z = [0.0, 0.0, 1.0, 0.0, 0.0, 1.0];
        assert!((spread_ratio(&z, 2, 1) - 1.0).abs() < 1e-6);
        assert!(perturb("nav2d-wall", &[0.0, 0.0], 3, &mut rng).is_err());
    }
}
