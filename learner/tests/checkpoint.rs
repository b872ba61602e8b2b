//! The learner's checkpoint: a resumed learner continues bitwise where the saved one would have,
//! and a damaged or mismatched checkpoint is refused with an error naming the problem.

use arcrl_learner::checkpoint::{load_learner, save_learner, Counters};
use arcrl_learner::update::{Evaluator, Learner};
use arcrl_shared::config;
use arcrl_shared::env::{make_env, EnvBatch};
use arcrl_shared::rng::Rng;
use arcrl_shared::rollout::{collect, CollectWork, InputMap, RolloutLayout, RolloutView};

/// One batch of `n` trajectories of the current policy, from a fixed seed.
fn batch(learner: &Learner, n: usize, seed: u64) -> (RolloutLayout, Vec<f32>) {
    let cfg = &learner.cfg;
    let mut envs = EnvBatch::new(n, seed, || make_env(&cfg.env, &cfg.env_config)).unwrap();
    let layout = RolloutLayout::for_spec(envs.spec(), n);
    let mut buf = vec![0.0; layout.len()];
    let mut rng = Rng::new(seed);
    collect(
        &mut envs,
        &learner.policy,
        &learner.params,
        InputMap::StateGoal,
        false,
        &mut rng,
        &mut CollectWork::default(),
        &mut buf,
    )
    .unwrap();
    (layout, buf)
}

fn step(learner: &mut Learner, seed: u64) {
    let (layout, buf) = batch(learner, 8, seed);
    let view = RolloutView::new(layout, learner.version, &buf).unwrap();
    learner.update(&[view]);
}

#[test]
fn resumed_learner_continues_bitwise_and_damage_is_refused() {
    let cfg = config::load("nav2d-wall", &["eval_episodes=5".into()]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("learner.safetensors");
    let mut a = Learner::new(cfg.clone()).unwrap();
    let mut ea = Evaluator::new(&cfg, cfg.eval_episodes).unwrap();
    step(&mut a, 1);
    ea.evaluate(&a.policy, &a.params, InputMap::StateGoal).unwrap();
    let counters =
        Counters { discarded: 3, rejected: 1, elapsed_s: 2.5, last_record: Some("{\"x\":1}".into()) };
    save_learner(&path, &a, &ea, &counters).unwrap();

    let (mut b, mut eb, cb) = load_learner(&path, &cfg).unwrap();
    assert_eq!(cb, counters);
    assert_eq!((b.version, b.env_steps), (a.version, a.env_steps));
    step(&mut a, 2);
    step(&mut b, 2);
    assert_eq!(a.params, b.params, "policy diverged after resume");
    assert_eq!(a.value.params, b.value.params, "value function diverged after resume");
    assert_eq!(
        ea.evaluate(&a.policy, &a.params, InputMap::StateGoal).unwrap(),
        eb.evaluate(&b.policy, &b.params, InputMap::StateGoal).unwrap()
    );

    // Truncated: refused, saying so.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = load_learner(&cut, &cfg).err().expect("a truncated checkpoint loaded").to_string();
    assert!(err.contains("truncated"), "{err}");
    // Another environment's checkpoint: refused, naming both.
    let other = config::load("nav2d-rooms", &[]).unwrap();
    let err = load_learner(&path, &other).err().expect("loaded for another env").to_string();
    assert!(err.contains("nav2d-wall") && err.contains("nav2d-rooms"), "{err}");
    // Another network shape: refused, naming the tensor.
    let wider = config::load("nav2d-wall", &["policy_hidden=[8]".into()]).unwrap();
    let err = load_learner(&path, &wider).err().expect("loaded for another shape").to_string();
    assert!(err.contains("policy"), "{err}");
}
