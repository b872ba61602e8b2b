//! TRPO's pieces checked: the Fisher-vector product against finite differences of the KL in f64,
//! the three known bugs of other TRPOs, and a short deterministic learning run.

use arcrl_learner::trainer::Trainer;
use arcrl_learner::trpo::{PolicyBatch, Trpo};
use arcrl_shared::config;
use arcrl_shared::config::TrpoConfig;
use arcrl_shared::nn::gaussian::kl;
use arcrl_shared::nn::{Dense, MlpWork, Parts, Policy};
use arcrl_shared::rng::Rng;

struct Fixture {
    policy: Policy,
    params: Vec<f32>,
    inputs: Vec<f32>,
    actions: Vec<f32>,
    advantages: Vec<f32>,
    rows: usize,
}

/// Samples drawn from the policy, advantages favouring actions close to the mean.
fn fixture() -> Fixture {
    let policy = Policy::gaussian(3, 2, &[8, 6]);
    let mut rng = Rng::new(21);
    let mut params = policy.init(&mut rng);
    // A less trivial mean network than the near-zero initial output layer.
    for p in params.iter_mut().take(policy.mean.num_params()) {
        *p += rng.range(-0.3, 0.3);
    }
    let rows = 64;
    let inputs: Vec<f32> = (0..rows * 3).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut mean = vec![0.0; rows * 2];
    policy.forward(&params, &inputs, rows, &mut MlpWork::default(), &mut mean);
    let (mut actions, mut advantages) = (vec![0.0; rows * 2], vec![0.0; rows]);
    for i in 0..rows {
        let (z0, z1) = (rng.normal(), rng.normal());
        actions[2 * i] = mean[2 * i] + z0;
        actions[2 * i + 1] = mean[2 * i + 1] + z1;
        advantages[i] = 1.0 - 0.5 * (z0 * z0 + z1 * z1) + 0.5 * z0; // prefers small |z| and z0 > 0
    }
    Fixture { policy, params, inputs, actions, advantages, rows }
}

/// The fixture's samples as an on-policy batch over `inputs` (the fixture's, as rows).
fn on_policy_batch<'a>(f: &'a Fixture, inputs: &'a Dense<'a>) -> PolicyBatch<'a> {
    PolicyBatch {
        inputs,
        actions: Parts::single(&f.actions, 2),
        advantages: &f.advantages,
        behaviour_log_prob: None,
    }
}

fn mean_kl_f64(f: &Fixture, p_old: &[f64], p_new: &[f64]) -> f64 {
    let nm = f.policy.mean.num_params();
    let mut total = 0.0;
    for i in 0..f.rows {
        let x: Vec<f64> = f.inputs[i * 3..i * 3 + 3].iter().map(|&v| v as f64).collect();
        let m1 = f.policy.mean.reference_forward_f64(&p_old[..nm], &x);
        let m2 = f.policy.mean.reference_forward_f64(&p_new[..nm], &x);
        for d in 0..2 {
            let (s1, s2) = (p_old[nm + d], p_new[nm + d]);
            let (v1, v2) = ((2.0 * s1).exp(), (2.0 * s2).exp());
            total += s2 - s1 + (v1 + (m1[d] - m2[d]).powi(2)) / (2.0 * v2) - 0.5;
        }
    }
    total / f.rows as f64
}

#[test]
fn fisher_vector_product_matches_the_kl_hessian() {
    let f = fixture();
    let n = f.policy.num_params();
    let mut rng = Rng::new(3);
    let u: Vec<f32> = (0..n).map(|_| rng.range(-1.0, 1.0)).collect();
    let v: Vec<f32> = (0..n).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut trpo = Trpo::default();
    let mut mean = vec![0.0; f.rows * 2];
    // The FVP runs on the cached forward pass of the parameters it is evaluated at.
    let mut work_mean = MlpWork::default();
    f.policy.forward(&f.params, &f.inputs, f.rows, &mut work_mean, &mut mean);
    let mut fv = vec![0.0; n];
    trpo.prime(&f.policy, &f.params, &Dense::new(&f.inputs, 3));
    trpo.fvp(&f.policy, &f.params, f.rows, 0.0, &v, &mut fv);
    let ufv: f64 = u.iter().zip(&fv).map(|(a, b)| *a as f64 * *b as f64).sum();
    // uᵀ H v = ∂²/∂a∂b KL(θ, θ + a u + b v) at 0, by central differences in f64.
    let p: Vec<f64> = f.params.iter().map(|&x| x as f64).collect();
    let h = 1e-3;
    let at = |a: f64, b: f64| {
        let q: Vec<f64> =
            p.iter().zip(u.iter().zip(&v)).map(|(p, (u, v))| p + a * *u as f64 + b * *v as f64).collect();
        mean_kl_f64(&f, &p, &q)
    };
    let fd = (at(h, h) - at(h, -h) - at(-h, h) + at(-h, -h)) / (4.0 * h * h);
    assert!((ufv - fd).abs() < 1e-3 * (1.0 + fd.abs()), "uᵀFv = {ufv}, finite differences {fd}");
}

#[test]
fn failed_line_search_restores_parameters_because_kl_is_checked() {
    let f = fixture();
    let mut params = f.params.clone();
    let inputs = Dense::new(&f.inputs, 3);
    let batch = on_policy_batch(&f, &inputs);
    // With δ = 0.03 the quadratic model underestimates this batch's KL slightly: the full step
    // improves the objective but lands just outside the trust region. One line-search try only:
    // it must be refused on KL alone, and the parameters restored.
    let cfg = TrpoConfig { max_kl: 0.03, backtrack_iters: 1, ..TrpoConfig::default() };
    let stats = Trpo::default().step(&f.policy, &mut params, &batch, &cfg);
    assert!(!stats.accepted, "{stats:?}");
    assert!(stats.candidate_surrogate > stats.surrogate_before, "the candidate did improve: {stats:?}");
    assert!(stats.candidate_kl > cfg.max_kl, "and was refused for its KL: {stats:?}");
    assert_eq!(params, f.params, "parameters not restored after a failed line search");
}

#[test]
fn accepted_steps_respect_the_kl_bound_and_move_the_log_std() {
    let f = fixture();
    let mut params = f.params.clone();
    let inputs = Dense::new(&f.inputs, 3);
    let batch = on_policy_batch(&f, &inputs);
    let cfg = TrpoConfig::default();
    let stats = Trpo::default().step(&f.policy, &mut params, &batch, &cfg);
    assert!(stats.accepted && stats.surrogate_after > stats.surrogate_before, "{stats:?}");
    // Independent KL between the old and the new policy on the batch.
    let p_old: Vec<f64> = f.params.iter().map(|&x| x as f64).collect();
    let p_new: Vec<f64> = params.iter().map(|&x| x as f64).collect();
    let kl_new = mean_kl_f64(&f, &p_old, &p_new);
    assert!(kl_new <= cfg.max_kl as f64 * 1.001, "KL {kl_new} exceeds δ = {}", cfg.max_kl);
    assert!(kl_new > 0.1 * cfg.max_kl as f64, "step far inside the trust region: {kl_new}");
    // Advantages favour actions near the mean: σ must shrink, i.e. log σ is part of the step.
    let (_, ls_old) = f.policy.split(&f.params);
    let (_, ls_new) = f.policy.split(&params);
    for d in 0..2 {
        assert!(ls_new[d] < ls_old[d] - 1e-3, "log σ[{d}] not updated: {} → {}", ls_old[d], ls_new[d]);
    }
    // And the reported KL is the one of the closed form on the batch.
    let mut m_old = vec![0.0; f.rows * 2];
    let mut m_new = vec![0.0; f.rows * 2];
    f.policy.forward(&f.params, &f.inputs, f.rows, &mut MlpWork::default(), &mut m_old);
    f.policy.forward(&params, &f.inputs, f.rows, &mut MlpWork::default(), &mut m_new);
    let k: f32 = (0..f.rows)
        .map(|i| kl(&m_old[2 * i..2 * i + 2], ls_old, &m_new[2 * i..2 * i + 2], ls_new))
        .sum::<f32>()
        / f.rows as f32;
    assert!((k - stats.kl).abs() < 1e-4, "reported KL {} vs {k}", stats.kl);
}

#[test]
fn nav2d_wall_success_clearly_improves_with_a_fixed_seed() {
    let overrides: Vec<String> =
        ["iterations=40", "trajectories_per_iteration=100", "eval_every=0", "eval_episodes=200", "seed=1"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    let cfg = config::load("nav2d-wall", &overrides).unwrap();
    let mut trainer = Trainer::new(cfg).unwrap();
    let before = trainer.evaluate().unwrap().success_rate;
    for _ in 0..40 {
        trainer.iterate().unwrap();
    }
    let after = trainer.evaluate().unwrap().success_rate;
    let (before, after) = (before.unwrap(), after.unwrap());
    eprintln!("nav2d-wall deterministic success: {before:.2} → {after:.2}");
    assert!(after >= 0.5 && after > before + 0.3, "success {before} → {after}");
}

#[test]
fn config_errors_name_the_key() {
    let e = config::load("nav2d-wall", &["trpo.max_kll=0.1".into()]).unwrap_err().to_string();
    assert!(e.contains("max_kll"), "{e}");
    let e = config::load("nav2d-wall", &["env_config.epsilon=0".into()]).unwrap_err().to_string();
    assert!(e.contains("epsilon"), "{e}");
    let e = config::load("nav2d-wall", &["iterations=\"many\"".into()]).unwrap_err().to_string();
    assert!(e.contains("iterations") || e.contains("integer"), "{e}");
    let e = config::load("nav2d-wall", &["trajectories_per_iteration=0".into()]).unwrap_err().to_string();
    assert!(e.contains("trajectories_per_iteration"), "{e}");
    assert!(config::load("no-such-preset", &[]).unwrap_err().to_string().contains("nav2d-wall"));
}

#[test]
fn evaluation_reports_blocked_pairs_only_where_walls_block() {
    use arcrl_learner::update::{blocked_pairs, Evaluator};
    use arcrl_shared::env::{make_env, nav2d::BLOCKED_DETOUR};
    let cfg = config::load("nav2d-wall", &["eval_blocked_episodes=30".to_string()]).unwrap();
    let (starts, goals) = blocked_pairs(&cfg, 30).unwrap().expect("the wall blocks some pairs");
    let env = make_env("nav2d-wall", &cfg.env_config).unwrap();
    for (s, g) in starts.chunks(2).zip(goals.chunks(2)) {
        assert!(env.detour_ratio(s, g).unwrap() >= BLOCKED_DETOUR, "{s:?} → {g:?}");
        assert!((s[0] < 0.0) != (g[0] < 0.0), "a blocked pair of the wall layout straddles it: {s:?} {g:?}");
    }
    // The same pairs every time (a fixed seed), so evaluations compare like with like.
    assert_eq!(blocked_pairs(&cfg, 30).unwrap().unwrap().0, starts);
    let trainer = Trainer::new(cfg.clone()).unwrap();
    let mut eval = Evaluator::new(&cfg, 20).unwrap();
    let e = eval
        .evaluate(
            &trainer.learner.policy,
            &trainer.learner.params,
            arcrl_shared::rollout::InputMap::StateGoal,
        )
        .unwrap();
    assert!(e.blocked_success_rate.is_some() && e.success_rate.is_some());
    let pendulum = config::load("pendulum", &[]).unwrap();
    assert!(blocked_pairs(&pendulum, 30).unwrap().is_none());
}

#[test]
fn a_log_std_floor_holds_and_the_step_stays_inside_the_trust_region() {
    // The fixture's advantages favour actions near the mean, so an unconstrained step shrinks σ.
    let f = fixture();
    let inputs = Dense::new(&f.inputs, 3);
    let batch = on_policy_batch(&f, &inputs);
    let nm = f.policy.mean.num_params();
    let free_cfg = TrpoConfig { max_kl: 0.05, ..TrpoConfig::default() };
    let mut free = f.params.clone();
    assert!(Trpo::default().step(&f.policy, &mut free, &batch, &free_cfg).accepted);
    let floor = -0.01;
    assert!(
        free[nm..].iter().any(|&ls| ls < floor),
        "the fixture must push log σ below {floor}: {:?}",
        &free[nm..]
    );
    let cfg = TrpoConfig { min_log_std: Some(floor), ..free_cfg.clone() };
    let mut floored = f.params.clone();
    let stats = Trpo::default().step(&f.policy, &mut floored, &batch, &cfg);
    assert!(stats.accepted && stats.kl <= cfg.max_kl, "{stats:?}");
    assert!(floored[nm..].iter().all(|&ls| ls >= floor), "{:?}", &floored[nm..]);
}

// ---- The categorical head ----

/// k = 3 options; the best one depends on which of 4 contexts (one-hot inputs) the row shows.
const CONTEXTS: usize = 4;
const CLASSES: usize = 3;
const BEST: [usize; CONTEXTS] = [0, 1, 2, 1];

fn one_hot(c: usize) -> [f32; CONTEXTS] {
    let mut x = [0.0; CONTEXTS];
    x[c] = 1.0;
    x
}

/// `rows` one-hot contexts (cycling), options drawn from the policy at `params`, and advantages
/// reward − mean reward (reward 1 for the context's best option).
struct Bandit {
    inputs: Vec<f32>,
    actions: Vec<f32>,
    advantages: Vec<f32>,
    rows: usize,
}

fn bandit(policy: &Policy, params: &[f32], rows: usize, rng: &mut Rng) -> Bandit {
    let inputs: Vec<f32> = (0..rows).flat_map(|i| one_hot(i % CONTEXTS)).collect();
    let mut logits = vec![0.0; rows * CLASSES];
    policy.forward(params, &inputs, rows, &mut MlpWork::default(), &mut logits);
    let mut actions = vec![0.0; rows];
    policy.sample(params, &logits, rng, &mut actions);
    let rewards: Vec<f32> =
        (0..rows).map(|i| (actions[i] as usize == BEST[i % CONTEXTS]) as u8 as f32).collect();
    let mean = rewards.iter().sum::<f32>() / rows as f32;
    Bandit { inputs, actions, advantages: rewards.iter().map(|r| r - mean).collect(), rows }
}

fn bandit_batch<'a>(b: &'a Bandit, inputs: &'a Dense<'a>) -> PolicyBatch<'a> {
    PolicyBatch {
        inputs,
        actions: Parts::single(&b.actions, 1),
        advantages: &b.advantages,
        behaviour_log_prob: None,
    }
}

/// The categorical policy of the hierarchical task's shape (2 × 50 tanh), moved away from
/// uniform so that the Fisher matrix is not the same for every row.
fn categorical_policy(seed: u64, spread: f32) -> (Policy, Vec<f32>) {
    let policy = Policy::categorical(CONTEXTS, CLASSES, &[50, 50]);
    let mut rng = Rng::new(seed);
    let mut params = policy.init(&mut rng);
    params.iter_mut().for_each(|p| *p += rng.range(-spread, spread));
    (policy, params)
}

/// softmax probabilities of each context's options, in f64 by the reference forward pass.
fn context_probs(policy: &Policy, params: &[f64]) -> Vec<Vec<f64>> {
    (0..CONTEXTS)
        .map(|c| {
            let x: Vec<f64> = one_hot(c).iter().map(|&v| v as f64).collect();
            let l = policy.mean.reference_forward_f64(params, &x);
            let z: f64 = l.iter().map(|v| v.exp()).sum();
            l.iter().map(|v| v.exp() / z).collect()
        })
        .collect()
}

/// Mean over `rows` (cycling contexts) of KL(p_old ‖ p_new), in f64.
fn categorical_mean_kl_f64(policy: &Policy, p_old: &[f64], p_new: &[f64], rows: usize) -> f64 {
    let (a, b) = (context_probs(policy, p_old), context_probs(policy, p_new));
    let per_context: Vec<f64> =
        (0..CONTEXTS).map(|c| a[c].iter().zip(&b[c]).map(|(p, q)| p * (p.ln() - q.ln())).sum()).collect();
    (0..rows).map(|i| per_context[i % CONTEXTS]).sum::<f64>() / rows as f64
}

fn to64(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| v as f64).collect()
}

#[test]
fn categorical_fisher_vector_product_matches_the_kl_hessian() {
    let (policy, params) = categorical_policy(31, 0.3);
    let rows = 64;
    let inputs: Vec<f32> = (0..rows).flat_map(|i| one_hot(i % CONTEXTS)).collect();
    let n = policy.num_params();
    assert_eq!(n, policy.mean.num_params(), "no log-σ block");
    let mut rng = Rng::new(4);
    let u: Vec<f32> = (0..n).map(|_| rng.range(-1.0, 1.0)).collect();
    let v: Vec<f32> = (0..n).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut trpo = Trpo::default();
    trpo.prime(&policy, &params, &Dense::new(&inputs, CONTEXTS));
    let mut fv = vec![0.0; n];
    trpo.fvp(&policy, &params, rows, 0.0, &v, &mut fv);
    let ufv: f64 = u.iter().zip(&fv).map(|(a, b)| *a as f64 * *b as f64).sum();
    // uᵀ H v = ∂²/∂a∂b KL(θ, θ + a u + b v) at 0, by central differences in f64.
    let p = to64(&params);
    let h = 1e-3;
    let at = |a: f64, b: f64| {
        let q: Vec<f64> =
            p.iter().zip(u.iter().zip(&v)).map(|(p, (u, v))| p + a * *u as f64 + b * *v as f64).collect();
        categorical_mean_kl_f64(&policy, &p, &q, rows)
    };
    let fd = (at(h, h) - at(h, -h) - at(-h, h) + at(-h, -h)) / (4.0 * h * h);
    assert!(fd.abs() > 1e-3, "a test direction with curvature: {fd}");
    assert!((ufv - fd).abs() < 1e-3 * (1.0 + fd.abs()), "uᵀFv = {ufv}, finite differences {fd}");
    // Damping adds λ v.
    let mut damped = vec![0.0; n];
    trpo.fvp(&policy, &params, rows, 0.5, &v, &mut damped);
    for i in 0..n {
        assert!((damped[i] - fv[i] - 0.5 * v[i]).abs() < 1e-5);
    }
}

#[test]
fn a_categorical_trpo_step_raises_the_best_options_inside_the_trust_region() {
    let (policy, params) = categorical_policy(5, 0.0);
    let b = bandit(&policy, &params, 512, &mut Rng::new(8));
    let inputs = Dense::new(&b.inputs, CONTEXTS);
    let cfg = TrpoConfig::default();
    let mut new = params.clone();
    let stats = Trpo::default().step(&policy, &mut new, &bandit_batch(&b, &inputs), &cfg);
    assert!(stats.accepted && stats.surrogate_after > stats.surrogate_before, "{stats:?}");
    let (p_old, p_new) = (to64(&params), to64(&new));
    let kl_new = categorical_mean_kl_f64(&policy, &p_old, &p_new, b.rows);
    assert!(kl_new <= cfg.max_kl as f64 * 1.001, "KL {kl_new} exceeds δ = {}", cfg.max_kl);
    assert!(kl_new > 0.1 * cfg.max_kl as f64, "step far inside the trust region: {kl_new}");
    assert!((kl_new - stats.kl as f64).abs() < 1e-4, "reported KL {} vs {kl_new}", stats.kl);
    let (before, after) = (context_probs(&policy, &p_old), context_probs(&policy, &p_new));
    for c in 0..CONTEXTS {
        let (pb, pa) = (before[c][BEST[c]], after[c][BEST[c]]);
        assert!(pa > pb + 0.01, "context {c}: p(best) {pb} → {pa}");
    }
    // The reported entropy is the batch's mean entropy after the step.
    let h: f64 =
        (0..b.rows).map(|i| -after[i % CONTEXTS].iter().map(|p| p * p.ln()).sum::<f64>()).sum::<f64>()
            / b.rows as f64;
    assert!((h - stats.entropy as f64).abs() < 1e-4, "reported entropy {} vs {h}", stats.entropy);
}

#[test]
fn the_entropy_term_alone_pushes_a_categorical_towards_uniform() {
    // Zero advantages: only β·H is left in the objective, so the step must raise the entropy.
    let (policy, params) = categorical_policy(6, 0.4);
    let mut b = bandit(&policy, &params, 256, &mut Rng::new(2));
    b.advantages.iter_mut().for_each(|a| *a = 0.0);
    let inputs = Dense::new(&b.inputs, CONTEXTS);
    let cfg = TrpoConfig { entropy_coef: 1.0, ..TrpoConfig::default() };
    let mut new = params.clone();
    let stats = Trpo::default().step(&policy, &mut new, &bandit_batch(&b, &inputs), &cfg);
    assert!(stats.accepted && stats.kl <= cfg.max_kl, "{stats:?}");
    let entropy = |p: &[f32]| -> f64 {
        let probs = context_probs(&policy, &to64(p));
        probs.iter().map(|q| -q.iter().map(|p| p * p.ln()).sum::<f64>()).sum::<f64>() / CONTEXTS as f64
    };
    let (h_old, h_new) = (entropy(&params), entropy(&new));
    assert!(h_new > h_old + 1e-3, "entropy {h_old} → {h_new}");
    assert!((stats.surrogate_before as f64 - h_old).abs() < 1e-4, "{stats:?} vs H {h_old}");
    // The Gaussian-only log-σ floor must not touch a categorical's parameters.
    let floored_cfg = TrpoConfig { min_log_std: Some(10.0), ..cfg };
    let mut floored = params.clone();
    Trpo::default().step(&policy, &mut floored, &bandit_batch(&b, &inputs), &floored_cfg);
    assert_eq!(floored, new, "min_log_std changed a categorical step");
}

#[test]
fn a_few_categorical_trpo_steps_learn_the_contextual_bandit() {
    let (policy, mut params) = categorical_policy(7, 0.0);
    let mut rng = Rng::new(12);
    let cfg = TrpoConfig { max_kl: 0.05, ..TrpoConfig::default() };
    let mut trpo = Trpo::default();
    let p_best = |params: &[f32]| -> f64 {
        let probs = context_probs(&policy, &to64(params));
        (0..CONTEXTS).map(|c| probs[c][BEST[c]]).sum::<f64>() / CONTEXTS as f64
    };
    let start = p_best(&params);
    for _ in 0..15 {
        let b = bandit(&policy, &params, 256, &mut rng);
        let inputs = Dense::new(&b.inputs, CONTEXTS);
        let stats = trpo.step(&policy, &mut params, &bandit_batch(&b, &inputs), &cfg);
        assert!(stats.kl <= cfg.max_kl, "{stats:?}");
    }
    let end = p_best(&params);
    eprintln!("contextual bandit: mean p(best option) {start:.3} → {end:.3}");
    assert!((start - 1.0 / CLASSES as f64).abs() < 0.01, "start not near uniform: {start}");
    assert!(end > 0.9, "mean p(best option) {start} → {end}");
    // And the deterministic choice is the best option in every context.
    let inputs: Vec<f32> = (0..CONTEXTS).flat_map(one_hot).collect();
    let mut logits = vec![0.0; CONTEXTS * CLASSES];
    policy.forward(&params, &inputs, CONTEXTS, &mut MlpWork::default(), &mut logits);
    let mut modes = vec![0.0; CONTEXTS];
    policy.mode(&logits, &mut modes);
    assert_eq!(modes, BEST.map(|b| b as f32));
}
