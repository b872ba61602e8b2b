//! The categorical head against direct f64 computations and finite differences: log-softmax,
//! log-probability, entropy, KL and the logit-space derivatives TRPO uses; a near-uniform start;
//! refusal of bad action indices; checkpoints of either head.

use arcrl_shared::nn::categorical::{
    action_index, argmax, entropy, entropy_grad, fisher_apply, kl, log_prob, log_prob_grad, log_softmax,
    softmax,
};
use arcrl_shared::nn::checkpoint::{load_policy, save_policy};
use arcrl_shared::nn::{Head, MlpWork, Policy};
use arcrl_shared::rng::Rng;

/// log softmax in f64, the obvious way (no shift: the test logits are small).
fn log_softmax_f64(l: &[f64]) -> Vec<f64> {
    let z: f64 = l.iter().map(|x| x.exp()).sum();
    l.iter().map(|x| x - z.ln()).collect()
}

fn entropy_f64(l: &[f64]) -> f64 {
    log_softmax_f64(l).iter().map(|lp| -lp.exp() * lp).sum()
}

fn kl_f64(lp: &[f64], lq: &[f64]) -> f64 {
    let (a, b) = (log_softmax_f64(lp), log_softmax_f64(lq));
    a.iter().zip(&b).map(|(a, b)| a.exp() * (a - b)).sum()
}

fn logits(rng: &mut Rng, k: usize, scale: f32) -> Vec<f32> {
    (0..k).map(|_| rng.range(-scale, scale)).collect()
}

fn to64(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

#[test]
fn log_softmax_and_log_prob_match_a_direct_computation() {
    let mut rng = Rng::new(1);
    for k in [1, 2, 5, 9] {
        let l = logits(&mut rng, k, 3.0);
        let want = log_softmax_f64(&to64(&l));
        let mut got = vec![0.0; k];
        log_softmax(&l, &mut got);
        let mut p = vec![0.0; k];
        softmax(&l, &mut p);
        for j in 0..k {
            assert!((got[j] as f64 - want[j]).abs() < 1e-5, "log_softmax[{j}] {} vs {}", got[j], want[j]);
            assert!((log_prob(&l, j) as f64 - want[j]).abs() < 1e-5, "log_prob({j})");
            assert!((p[j] as f64 - want[j].exp()).abs() < 1e-6, "softmax[{j}]");
        }
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        // Shifting every logit leaves the distribution alone, even far from 0 (no overflow).
        let shifted: Vec<f32> = l.iter().map(|x| x + 200.0).collect();
        for (j, w) in want.iter().enumerate() {
            assert!((log_prob(&shifted, j) as f64 - w).abs() < 1e-4, "shifted log_prob({j})");
        }
    }
}

#[test]
fn entropy_of_uniform_is_ln_k_and_matches_a_direct_computation() {
    for k in 1..=8 {
        for c in [0.0f32, -3.0, 40.0] {
            let h = entropy(&vec![c; k]);
            assert!((h - (k as f32).ln()).abs() < 1e-5, "k = {k}, logits {c}: H = {h}");
        }
    }
    let mut rng = Rng::new(2);
    for _ in 0..20 {
        let l = logits(&mut rng, 6, 4.0);
        let (h, want) = (entropy(&l) as f64, entropy_f64(&to64(&l)));
        assert!((h - want).abs() < 1e-5, "H {h} vs {want}");
        assert!(h >= 0.0 && h <= 6f64.ln() + 1e-6);
    }
    // A (near) one-hot distribution: entropy ≈ 0, never negative.
    assert!(entropy(&[0.0, 80.0, 0.0]) >= 0.0 && entropy(&[0.0, 80.0, 0.0]) < 1e-6);
}

#[test]
fn kl_with_itself_is_zero_and_kl_is_nonnegative_and_matches_a_direct_computation() {
    let mut rng = Rng::new(3);
    for _ in 0..200 {
        let (p, q) = (logits(&mut rng, 5, 3.0), logits(&mut rng, 5, 3.0));
        assert!(kl(&p, &p).abs() < 1e-6, "KL(p‖p) = {}", kl(&p, &p));
        let (got, want) = (kl(&p, &q) as f64, kl_f64(&to64(&p), &to64(&q)));
        assert!(got >= 0.0, "KL = {got}");
        assert!((got - want).abs() < 1e-5 * (1.0 + want), "KL {got} vs {want}");
    }
    // KL is not symmetric: check the direction is p‖q, Σ p (log p − log q).
    let (p, q) = ([2.0f32, 0.0, 0.0], [0.0f32, 0.0, 0.0]);
    let (pq, qp) = (kl_f64(&to64(&p), &to64(&q)), kl_f64(&to64(&q), &to64(&p)));
    assert!((pq - qp).abs() > 1e-2, "a test pair with KL(p‖q) ≠ KL(q‖p)");
    assert!((kl(&p, &q) as f64 - pq).abs() < 1e-6);
}

/// Central differences in f64 of `f` at `l` along each coordinate.
fn gradient_fd(f: impl Fn(&[f64]) -> f64, l: &[f64]) -> Vec<f64> {
    let h = 1e-5;
    (0..l.len())
        .map(|j| {
            let (mut a, mut b) = (l.to_vec(), l.to_vec());
            a[j] += h;
            b[j] -= h;
            (f(&a) - f(&b)) / (2.0 * h)
        })
        .collect()
}

#[test]
fn log_prob_gradient_is_onehot_minus_p() {
    let mut rng = Rng::new(4);
    for _ in 0..10 {
        let l = logits(&mut rng, 6, 2.0);
        for a in 0..6 {
            let fd = gradient_fd(|x| log_softmax_f64(x)[a], &to64(&l));
            let mut g = vec![0.0; 6];
            log_prob_grad(&l, a, &mut g);
            for j in 0..6 {
                assert!((g[j] as f64 - fd[j]).abs() < 1e-5, "∂log p({a})/∂l_{j}: {} vs {}", g[j], fd[j]);
            }
        }
    }
}

#[test]
fn entropy_gradient_matches_finite_differences() {
    let mut rng = Rng::new(5);
    for _ in 0..10 {
        let l = logits(&mut rng, 7, 3.0);
        let fd = gradient_fd(entropy_f64, &to64(&l));
        let mut g = vec![0.0; 7];
        entropy_grad(&l, &mut g);
        for j in 0..7 {
            assert!((g[j] as f64 - fd[j]).abs() < 1e-5, "∂H/∂l_{j}: {} vs {}", g[j], fd[j]);
        }
        // Shifting all logits does not change H.
        assert!(g.iter().sum::<f32>().abs() < 1e-5);
    }
}

#[test]
fn kl_second_order_expansion_is_the_fisher_matrix() {
    let mut rng = Rng::new(6);
    let eps = 1e-2;
    for _ in 0..20 {
        let l = logits(&mut rng, 5, 2.0);
        // A direction with a non-zero mean shift and a component along p: both terms of
        // diag p − p pᵀ matter (dropping −p pᵀ fails this test).
        let v: Vec<f32> = (0..5).map(|_| rng.range(-1.0, 1.0) + 1.0).collect();
        let mut p = vec![0.0; 5];
        softmax(&l, &mut p);
        let mut fv = v.clone();
        fisher_apply(&p, &mut fv);
        let quad = 0.5 * eps * eps * v.iter().zip(&fv).map(|(a, b)| *a as f64 * *b as f64).sum::<f64>();
        let l64 = to64(&l);
        let moved: Vec<f64> = l64.iter().zip(&v).map(|(l, v)| l + eps * *v as f64).collect();
        let exact = kl_f64(&l64, &moved);
        assert!(exact > 0.0);
        let rel = (exact - quad).abs() / exact;
        // O(ε) from the cubic term: about 1e-3 at ε = 1e-2.
        assert!(rel < 5e-3, "KL {exact} vs ½ε²vᵀFv {quad}: relative error {rel}");
        // The wrong (diagonal-only) Fisher is clearly off for such directions.
        let diag_only =
            0.5 * eps * eps * v.iter().zip(&p).map(|(v, p)| (*v as f64).powi(2) * *p as f64).sum::<f64>();
        assert!((exact - diag_only).abs() / exact > 0.1, "direction too weak to tell −p pᵀ apart");
    }
}

#[test]
fn bad_action_indices_are_refused_loudly() {
    assert_eq!(action_index(0.0, 3), 0);
    assert_eq!(action_index(2.0, 3), 2);
    for bad in [3.0f32, -1.0, 1.5, f32::NAN, f32::INFINITY, 1e20] {
        let r = std::panic::catch_unwind(|| action_index(bad, 3));
        let msg = r.expect_err(&format!("action {bad} accepted"));
        let msg = msg.downcast_ref::<String>().cloned().unwrap_or_default();
        assert!(msg.contains("not an option index in [0, 3)"), "{msg}");
    }
    // Through the policy too: the log-probability of a non-index is not computed.
    let policy = Policy::categorical(2, 3, &[4]);
    let params = policy.init(&mut Rng::new(1));
    assert!(std::panic::catch_unwind(|| policy.log_prob(&params, &[0.5], &[0.0, 0.0, 0.0])).is_err());
}

#[test]
fn a_categorical_policy_starts_near_uniform_and_its_mode_is_the_argmax() {
    let policy = Policy::categorical(4, 5, &[50, 50]);
    assert_eq!((policy.act_dim, policy.output_dim(), policy.classes()), (1, 5, Some(5)));
    assert_eq!(policy.num_params(), policy.mean.num_params(), "no log-σ tail");
    let mut rng = Rng::new(7);
    let params = policy.init(&mut rng);
    let rows = 32;
    let x: Vec<f32> = (0..rows * 4).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut out = vec![0.0; rows * 5];
    policy.forward(&params, &x, rows, &mut MlpWork::default(), &mut out);
    for row in out.chunks(5) {
        assert!((entropy(row) - 5f32.ln()).abs() < 1e-3, "start not near uniform: {row:?}");
    }
    let mut modes = vec![0.0; 2];
    policy.mode(&[0.0, 1.0, 3.0, -1.0, 2.0, 9.0, 0.0, 0.0, 0.0, 0.0], &mut modes);
    assert_eq!(modes, [2.0, 0.0]);
    assert_eq!(argmax(&[1.0, 1.0, 0.5]), 0, "first index on ties");
}

#[test]
fn categorical_checkpoint_round_trips_and_gaussian_checkpoints_still_load_as_gaussian() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("policy.safetensors");
    let policy = Policy::categorical(6, 4, &[50, 50]);
    let params = policy.init(&mut Rng::new(2));
    save_policy(&path, &policy, &params, 9).unwrap();
    let meta = arcrl_shared::nn::checkpoint::load(&path).unwrap().metadata;
    assert_eq!(meta["kind"], "categorical_policy");
    let (p2, params2, version) = load_policy(&path).unwrap();
    assert_eq!((p2, params2, version), (policy, params, 9));

    // A Gaussian with the same network shape keeps its head and its log-σ tail.
    let gauss = Policy::gaussian(6, 4, &[50, 50]);
    let gp = gauss.init(&mut Rng::new(3));
    save_policy(&path, &gauss, &gp, 1).unwrap();
    let (g2, gp2, _) = load_policy(&path).unwrap();
    assert_eq!((g2.head, g2, gp2), (Head::Gaussian, gauss, gp));

    // The shipped pretrained GCPs (written before heads existed) load unchanged, as Gaussians.
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/pretrained");
    let mut seen = 0;
    for entry in std::fs::read_dir(&shipped).unwrap() {
        let file = entry.unwrap().path().join("checkpoints/policy.safetensors");
        if !file.is_file() {
            continue;
        }
        let (p, params, _) = load_policy(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        assert_eq!(p.head, Head::Gaussian, "{}", file.display());
        assert_eq!(p.act_dim, p.mean.output_dim());
        assert_eq!(params.len(), p.num_params());
        seen += 1;
    }
    assert!(seen > 0, "no pretrained policy found under {}", shipped.display());
}

#[test]
fn policies_serialized_before_heads_existed_deserialize_as_gaussian() {
    let gauss = Policy::gaussian(3, 2, &[8]);
    let mut json = serde_json::to_value(&gauss).unwrap();
    json.as_object_mut().unwrap().remove("head");
    let back: Policy = serde_json::from_value(json).unwrap();
    assert_eq!(back, gauss);
    let cat = Policy::categorical(3, 4, &[8]);
    let back: Policy = serde_json::from_str(&serde_json::to_string(&cat).unwrap()).unwrap();
    assert_eq!(back, cat);
}
