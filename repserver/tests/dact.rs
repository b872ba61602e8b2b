//! D_act by GEMM against the general closed form, and φ learning a known distance.

use arcrl_repserver::arc::Phi;
use arcrl_repserver::dact::{dact, dact_general};
use arcrl_shared::nn::Policy;
use arcrl_shared::repr::ReprConfig;
use arcrl_shared::rng::Rng;

#[test]
fn gemm_dact_matches_pairwise_symmetric_kl() {
    let mut rng = Rng::new(5);
    let (sd, ad) = (3, 2);
    let policy = Policy::gaussian(2 * sd, ad, &[16, 8]);
    let mut params = policy.init(&mut rng);
    for p in params.iter_mut() {
        *p += rng.range(-0.5, 0.5); // non-trivial means and σ ≠ 1
    }
    let (n, m) = (45, 7); // more goals than one forward block, not a multiple of it
    let goals: Vec<f32> = (0..n * sd).map(|_| rng.range(-1.0, 1.0)).collect();
    let states: Vec<f32> = (0..m * sd).map(|_| rng.range(-1.0, 1.0)).collect();
    let fast = dact(&policy, &params, &states, &goals);
    let slow = dact_general(&policy, &params, &states, &goals);
    let scale = slow.iter().fold(0.0f32, |a, b| a.max(*b));
    assert!(scale > 0.1, "degenerate test: max D_act {scale}");
    for i in 0..n {
        for j in 0..n {
            let (a, b) = (fast[i * n + j], slow[i * n + j]);
            assert!((a - b).abs() <= 1e-4 * scale + 1e-5, "D[{i},{j}] = {a} by GEMM, {b} by KL");
            assert_eq!(fast[i * n + j], fast[j * n + i], "symmetric");
        }
        assert_eq!(fast[i * n + i], 0.0);
    }
}

#[test]
fn phi_fits_a_euclidean_distance() {
    // Target distance = 3 × the Euclidean distance of 2-D points: φ should reach it almost exactly.
    let mut rng = Rng::new(2);
    let n = 64;
    let states: Vec<f32> = (0..2 * n).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut d = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            let (dx, dy) = (states[2 * i] - states[2 * j], states[2 * i + 1] - states[2 * j + 1]);
            d[i * n + j] = 3.0 * (dx * dx + dy * dy).sqrt();
        }
    }
    let cfg = ReprConfig { steps_per_refit: 1500, pairs_per_step: 256, ..ReprConfig::default() };
    let mut phi = Phi::new(2, &cfg, &mut rng);
    let before = phi.loss(&states, &d);
    phi.fit(&states, &d, &cfg, &mut rng);
    let after = phi.loss(&states, &d);
    assert!(after < 0.02 * before && after < 0.05, "loss {before} → {after}");
}
