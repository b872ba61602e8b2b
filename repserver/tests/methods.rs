//! Representations on a small synthetic dataset: every method's objective falls on held-out
//! trajectories when it refits; the dataset's held-out split and file round trip.

use arcrl_repserver::dataset::{self, Dataset, Split, Trajectory};
use arcrl_repserver::methods::{make, PolicyRef};
use arcrl_shared::nn::Policy;
use arcrl_shared::repr::{Method, ReprConfig};
use arcrl_shared::rng::Rng;
use std::sync::Arc;

/// Random walks in the unit square: s_{t+1} = clip(s_t + 0.1 a_t), a_t uniform in [−1, 1]².
fn walks(cfg: &ReprConfig, n: usize, steps: usize, seed: u64) -> Dataset {
    let mut rng = Rng::new(seed);
    let mut data = Dataset::new(2, 2, cfg);
    for k in 0..n {
        let mut s = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        let (mut states, mut actions) = (s.to_vec(), vec![]);
        for _ in 0..steps {
            let a = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            s = [(s[0] + 0.1 * a[0]).clamp(-1.0, 1.0), (s[1] + 0.1 * a[1]).clamp(-1.0, 1.0)];
            states.extend_from_slice(&s);
            actions.extend_from_slice(&a);
        }
        let t = Arc::new(Trajectory { states, actions });
        if cfg.is_held_out(k as u64) {
            data.held_out.push_back(t)
        } else {
            data.train.push_back(t)
        }
    }
    data
}

#[test]
fn every_method_lowers_its_held_out_objective() {
    for method in Method::ALL {
        let cfg = ReprConfig {
            method,
            steps_per_refit: 150,
            pairs_per_step: 128,
            dact_goals: 64,
            dact_states: 16,
            ..ReprConfig::default()
        };
        let data = walks(&cfg, 40, 20, 1);
        let mut rng = Rng::new(7);
        let policy = Policy::gaussian(4, 2, &[32, 32]);
        let params = policy.init(&mut rng);
        let mut repr = make(2, 2, &cfg, &mut rng);
        assert_eq!(repr.method(), method);
        let refit = |r: &mut Box<dyn arcrl_repserver::methods::Representation>, rng: &mut Rng| {
            r.refit(&data, Some(PolicyRef { policy: &policy, params: &params }), rng)
        };
        let before =
            repr.held_out_loss(&data, Some(PolicyRef { policy: &policy, params: &params }), &mut rng);
        let mut last = refit(&mut repr, &mut rng);
        for _ in 0..3 {
            last = refit(&mut repr, &mut rng);
        }
        assert!(last.val_loss.is_finite() && last.train_loss.is_finite(), "{method:?}: {last:?}");
        if method == Method::State {
            assert_eq!(repr.params(), &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0][..], "identity φ");
        } else {
            assert!(last.val_loss < 0.85 * before, "{method:?}: held-out {before} → {}", last.val_loss);
        }
        assert_eq!(repr.encoder().output_dim(), cfg.output_dim(2));
    }
}

#[test]
fn one_in_five_trajectories_is_held_out_and_the_rings_keep_the_newest() {
    let cfg = ReprConfig { dataset_trajectories: 10, ..ReprConfig::default() };
    let held: Vec<u64> = (0..10).filter(|&k| cfg.is_held_out(k)).collect();
    assert_eq!(held, vec![4, 9]);
    let mut data = Dataset::new(2, 2, &cfg);
    let layout = arcrl_shared::rollout::RolloutLayout {
        n_traj: 25,
        n_steps: 3,
        state_dim: 2,
        goal_dim: 2,
        act_dim: 2,
    };
    let payload: Vec<f32> = (0..layout.len()).map(|i| i as f32).collect();
    let view = arcrl_shared::rollout::RolloutView::new(layout, 0, &payload).unwrap();
    assert_eq!(data.ingest(&view), 20);
    assert_eq!((data.train.len(), data.held_out.len(), data.arrived), (8, 2, 25));
    // Trajectory 24 (the newest, held out) has its own states at every step.
    let newest = data.held_out.back().unwrap();
    assert_eq!(&newest.states[..2], &view.states_at(0)[48..50]);
    assert_eq!(&newest.states[6..8], &view.states_at(3)[48..50]);
    assert_eq!(&newest.actions[..2], &view.actions()[48..50]);
}

#[test]
fn dataset_round_trips_and_a_truncated_file_is_refused() {
    let cfg = ReprConfig::default();
    let data = walks(&cfg, 12, 5, 2);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dataset.safetensors");
    dataset::save(&data, &path).unwrap();
    let back = dataset::load(&path, 2, 2, &cfg).unwrap();
    assert_eq!(back.all_states(Split::Train), data.all_states(Split::Train));
    assert_eq!(back.all_states(Split::HeldOut), data.all_states(Split::HeldOut));
    assert!(dataset::load(&path, 3, 2, &cfg).unwrap_err().to_string().contains("dims"));
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = dataset::load(&path, 2, 2, &cfg).unwrap_err().to_string();
    assert!(err.contains("truncated"), "{err}");
}

/// A restored representation continues exactly where the saved one would have: the next refit
/// of both gives bitwise the same parameters (optimiser moments and statistics included).
#[test]
fn restored_state_continues_the_refit_exactly() {
    for method in Method::ALL {
        let cfg = ReprConfig {
            method,
            steps_per_refit: 20,
            pairs_per_step: 64,
            dact_goals: 32,
            dact_states: 8,
            ..ReprConfig::default()
        };
        let data = walks(&cfg, 20, 10, 2);
        let mut rng = Rng::new(3);
        let policy = Policy::gaussian(4, 2, &[16]);
        let params = policy.init(&mut rng);
        let p = || Some(PolicyRef { policy: &policy, params: &params });
        let mut a = make(2, 2, &cfg, &mut rng);
        a.refit(&data, p(), &mut rng);
        let mut tensors: std::collections::HashMap<_, _> = a.state().into_iter().collect();
        let mut b = make(2, 2, &cfg, &mut Rng::new(99));
        b.restore(&mut tensors).unwrap_or_else(|e| panic!("{method:?}: {e}"));
        let (mut ra, mut rb) = (rng.clone(), rng.clone());
        a.refit(&data, p(), &mut ra);
        b.refit(&data, p(), &mut rb);
        assert_eq!(a.params(), b.params(), "{method:?} diverged after restore");

        // A tensor of the wrong size is refused by name.
        let mut broken: std::collections::HashMap<_, _> = a.state().into_iter().collect();
        broken.insert("encoder".into(), vec![0.0; 3]);
        let err = b.restore(&mut broken).unwrap_err();
        assert!(err.contains("encoder"), "{method:?}: {err}");
    }
}
