//! Physics a user would check by eye, determinism, reset round trips and bad input, per environment.

use arcrl_shared::env::ant::{joint_limits, Ant};
use arcrl_shared::env::nav2d::{Layout, Nav2d};
use arcrl_shared::env::pendulum::{angle_normalize, pendulum_update};
use arcrl_shared::env::{make_env, Env, EnvBatch, EnvConfig, EnvError, ENV_NAMES};
use arcrl_shared::rng::Rng;

fn run(env: &mut dyn Env, actions: impl Fn(usize) -> Vec<f32>, steps: usize) -> Vec<Vec<f32>> {
    let spec = env.spec().clone();
    let goal = vec![0.0; spec.goal_dim];
    let mut s = vec![0.0; spec.state_dim];
    let mut out = Vec::new();
    for t in 0..steps {
        env.step(&actions(t), &goal, &mut s).unwrap();
        out.push(s.clone());
    }
    out
}

#[test]
fn nav2d_wall_stops_the_point_and_the_gap_lets_it_through() {
    let mut env = Nav2d::new(Layout::Wall, &EnvConfig::default()).unwrap();
    // Below the gap: driving right ends exactly at the wall's left face.
    env.reset_to(&[-0.8, -0.5]).unwrap();
    let traj = run(&mut env, |_| vec![1.0, 0.0], 30);
    let wall_face = -env.blocks()[0].x1;
    let last = traj.last().unwrap();
    assert_eq!(last[0], wall_face, "stopped at the wall face");
    assert_eq!(last[1], -0.5);
    // Through the gap (centred at y = 0.5): the point crosses to the right half.
    env.reset_to(&[-0.8, 0.5]).unwrap();
    let last = run(&mut env, |_| vec![1.0, 0.0], 30).pop().unwrap();
    assert!(last[0] > 0.9, "crossed through the gap: {last:?}");
}

#[test]
fn nav2d_rooms_doorways_connect_all_four_rooms() {
    let mut env = Nav2d::new(Layout::Rooms, &EnvConfig::default()).unwrap();
    // Room (−,−) → (+,−) through the doorway at y = −0.5, then up through the doorway at x = 0.5.
    env.reset_to(&[-0.8, -0.5]).unwrap();
    let mut s = run(&mut env, |_| vec![1.0, 0.0], 15).pop().unwrap();
    assert!(s[0] > 0.4, "{s:?}");
    env.reset_to(&[0.5, -0.8]).unwrap();
    s = run(&mut env, |_| vec![0.0, 1.0], 20).pop().unwrap();
    assert!(s[1] > 0.9, "{s:?}");
    // A wall elsewhere stops it: from (−0.8, −0.2) going up hits the horizontal wall.
    env.reset_to(&[-0.8, -0.2]).unwrap();
    s = run(&mut env, |_| vec![0.0, 1.0], 20).pop().unwrap();
    assert!(s[1] < 0.0, "{s:?}");
}

#[test]
fn nav2d_rapier_cross_check_matches_analytic() {
    use arcrl_shared::env::nav2d::rapier_check::Nav2dRapier;
    for layout in [Layout::Wall, Layout::Rooms] {
        let mut analytic = Nav2d::with_radius(layout, &EnvConfig::default(), Nav2dRapier::RADIUS).unwrap();
        let mut physics = Nav2dRapier::new(layout, 2.0);
        let mut rng = Rng::new(3);
        let (mut worst, mut close, mut total) = (0.0f32, 0usize, 0usize);
        for _episode in 0..20 {
            let mut s = vec![0.0; 2];
            analytic.reset(&mut rng, &mut s);
            physics.reset_to(&s);
            let mut a_state = vec![0.0; 2];
            for _ in 0..50 {
                let a = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
                analytic.step(&a, &[0.0, 0.0], &mut a_state).unwrap();
                let p = physics.step(&a);
                let e = (p[0] - a_state[0]).abs().max((p[1] - a_state[1]).abs());
                worst = worst.max(e);
                close += usize::from(e < 0.005);
                total += 1;
                s.copy_from_slice(&a_state);
                // Resync so one contact's small difference does not compound.
                physics.reset_to(&a_state);
            }
        }
        // The ball's rounded contact deflects around wall corners where the analytic point meets a
        // square corner, so a few corner steps differ; everywhere else they agree to 5 mm, and no
        // step differs by the width of a wall (nobody passes a wall the other one stops at).
        let frac = close as f32 / total as f32;
        assert!(frac > 0.95, "{layout:?}: only {frac} of steps agree within 5 mm");
        assert!(worst < 0.1, "{layout:?}: rapier and analytic differ by {worst} m");
    }
}

#[test]
fn wheeled_drives_straight_at_the_expected_speed_and_turns_in_place() {
    let mut env = make_env("wheeled", &EnvConfig::default()).unwrap();
    env.reset_to(&[-1.0, 0.0, 1.0, 0.0, 0.0, 0.0]).unwrap();
    let traj = run(env.as_mut(), |_| vec![0.5, 0.5], 30);
    let s = traj.last().unwrap();
    // 0.5 × 10 rad/s × 0.1 m = 0.5 m/s forward.
    assert!((s[4] - 0.5).abs() < 0.05, "forward speed {}", s[4]);
    assert!(s[1].abs() < 0.05 && s[3].abs() < 0.05, "drove straight: {s:?}");
    let travelled = s[0] + 1.0;
    assert!((travelled - 0.5 * 1.5).abs() < 0.15, "travelled {travelled} m in 1.5 s");
    // Opposite wheel speeds: yaw in place at (v_r − v_l) / (2 · half-track) = 2.5 rad/s.
    env.reset_to(&[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]).unwrap();
    let s = run(env.as_mut(), |_| vec![-0.5, 0.5], 10).pop().unwrap();
    assert!(s[0].abs() < 0.05 && s[1].abs() < 0.05, "turned in place: {s:?}");
    assert!((s[5].abs() - 2.5).abs() < 0.4, "yaw rate {}", s[5]);
}

#[test]
fn pusher_moves_the_block_and_friction_stops_it() {
    let mut env = make_env("pusher", &EnvConfig::default()).unwrap();
    env.reset_to(&[-0.5, 0.0, 0.06, 0.0, 0.0, 0.1]).unwrap();
    // Push +x for 8 steps (0.8 m of end-effector travel), then lift away and wait.
    let traj = run(env.as_mut(), |t| if t < 8 { vec![1.0, 0.0, 0.0] } else { vec![0.0, 0.0, 1.0] }, 30);
    let after_push = &traj[10];
    let end = traj.last().unwrap();
    assert!(end[3] > 0.1, "block moved: {end:?}");
    assert!((end[3] - traj[25][3]).abs() < 1e-3, "block stopped by friction: {} vs {}", end[3], traj[25][3]);
    assert!((end[5] - 0.1).abs() < 0.01, "block rests on the table: {end:?} (after push {after_push:?})");
}

#[test]
fn ant_random_torques_stay_physical() {
    // The Ant as configured, and a stiffer one (2 substeps, self-contacts), from one start: the
    // physics, not the start distribution, is under test.
    let origin = EnvConfig { start: Some(arcrl_shared::env::Start::Origin), ..Default::default() };
    let stiffer = EnvConfig { solver_substeps: Some(2), self_contacts: Some(true), ..origin.clone() };
    let mut paths = Vec::new();
    for config in [origin, stiffer] {
        let mut ant = Ant::new(&config).unwrap();
        let mut rng = Rng::new(11);
        let mut s = vec![0.0; 15];
        ant.reset(&mut rng, &mut s);
        let (mut worst_pen, mut worst_limit) = (0.0f32, 0.0f32);
        for _ in 0..1000 {
            let a: Vec<f32> = (0..8).map(|_| rng.range(-1.0, 1.0)).collect();
            ant.step(&a, &[0.0; 15], &mut s).unwrap();
            assert!(s.iter().all(|x| x.is_finite()), "NaN in {s:?}");
            worst_pen = worst_pen.max(-ant.lowest_point());
            for k in 0..8 {
                let (lo, hi) = joint_limits(k);
                worst_limit = worst_limit.max(lo - s[7 + k]).max(s[7 + k] - hi);
            }
        }
        eprintln!(
            "ant {config:?}: penetration {worst_pen} m, limit violation {} deg",
            worst_limit.to_degrees()
        );
        assert!(worst_pen < 0.05, "feet sink {worst_pen} m into the floor");
        // MuJoCo's ant.xml (soft limits) overshoots by 8.5° under the same random torques.
        assert!(worst_limit.to_degrees() < 10.0, "joint limit violated by {}°", worst_limit.to_degrees());
        paths.push(s);
    }
    assert_ne!(paths[0], paths[1], "the stiffer Ant's settings changed nothing");
    let zero = EnvConfig { solver_substeps: Some(0), ..Default::default() };
    let err = Ant::new(&zero).err().expect("0 substeps refused").to_string();
    assert!(err.contains("solver_substeps"), "{err}");
}

#[test]
fn ant_paper_starts_and_goals_are_uniform_in_the_square() {
    // The `ant` preset's settings: start and goal both uniform in the 2 × 2 m square.
    let mut ant = Ant::new(&EnvConfig::default()).unwrap();
    let mut rng = Rng::new(5);
    let (mut s, mut g) = (vec![0.0; 15], vec![0.0; 15]);
    let n = 4000;
    let (mut sums, mut within) = ([0.0f64; 4], 0usize);
    let mut quadrants = [[0usize; 4]; 2];
    for _ in 0..n {
        ant.reset(&mut rng, &mut s);
        ant.sample_goal(&mut rng, &mut g);
        for (k, &v) in [s[0], s[1], g[0], g[1]].iter().enumerate() {
            assert!(v.abs() <= 1.0, "position {v} outside the 2 m square");
            sums[k] += f64::from(v * v);
        }
        let qn = s[3..7].iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((qn - 1.0).abs() < 1e-4, "start quaternion normalised: {qn}");
        assert!(s[3] > 0.95, "start tilt is gym's small noise: w = {}", s[3]);
        quadrants[0][arcrl_shared::env::quadrant(s[0], s[1])] += 1;
        quadrants[1][arcrl_shared::env::quadrant(g[0], g[1])] += 1;
        within += usize::from(ant.success(&s, &g));
    }
    // Uniform on [−1, 1]: E[x²] = 1/3; every quadrant a quarter.
    for m in sums {
        assert!((m / n as f64 - 1.0 / 3.0).abs() < 0.02, "second moment {} (uniform: 1/3)", m / n as f64);
    }
    for q in quadrants.iter().flatten() {
        assert!((*q as f64 / n as f64 - 0.25).abs() < 0.03, "quadrant shares {quadrants:?}");
    }
    // Both positions uniform in the square, ε = 1 per axis: P(|Δx| < 1)² = (3/4)² = 9/16.
    let share = within as f64 / n as f64;
    eprintln!("ant: {share:.3} of start/goal pairs within ε at the start");
    assert!((share - 9.0 / 16.0).abs() < 0.03, "share within ε at the start: {share}");
    // The `ant-5m` settings: gym's start at the origin, goals in the 5 m square.
    let wide =
        EnvConfig { region: Some(5.0), start: Some(arcrl_shared::env::Start::Origin), ..Default::default() };
    let mut ant = Ant::new(&wide).unwrap();
    let mut far = 0;
    for _ in 0..500 {
        ant.reset(&mut rng, &mut s);
        assert_eq!((s[0], s[1]), (0.0, 0.0), "origin start");
        ant.sample_goal(&mut rng, &mut g);
        far += usize::from(g[0].abs() > 1.0 || g[1].abs() > 1.0);
    }
    assert!(far > 300, "goals fill the 5 m square: {far} of 500 outside the 2 m one");
}

#[test]
fn pendulum_matches_the_closed_form_update() {
    let mut env = make_env("pendulum", &EnvConfig::default()).unwrap();
    let (mut th, mut thd) = (2.0f32, -0.5f32);
    env.reset_to(&[th.cos(), th.sin(), thd]).unwrap();
    let mut s = vec![0.0; 3];
    for t in 0..50 {
        let u = ((t as f32) * 0.3).sin() * 3.0; // exceeds the bound: clipped to ±2
        let r = env.step(&[u], &[], &mut s).unwrap().reward;
        let dot_new = (thd + (15.0 * th.sin() + 3.0 * u.clamp(-2.0, 2.0)) * 0.05).clamp(-8.0, 8.0);
        let cost = angle_normalize(th).powi(2) + 0.1 * thd * thd + 0.001 * u.clamp(-2.0, 2.0).powi(2);
        th += dot_new * 0.05;
        thd = dot_new;
        assert!((r + cost).abs() < 1e-4, "reward {r} vs {}", -cost);
        assert!(
            (s[0] - th.cos()).abs() < 1e-4 && (s[1] - th.sin()).abs() < 1e-4 && (s[2] - thd).abs() < 1e-4
        );
    }
    let (t2, d2, _) = pendulum_update(0.0, 0.0, 0.0);
    assert_eq!((t2, d2), (0.0, 0.0), "upright at rest stays");
}

#[test]
fn every_env_is_deterministic_and_resets_to_a_state() {
    for name in ENV_NAMES {
        let mut env = make_env(name, &EnvConfig::default()).unwrap();
        let spec = env.spec().clone();
        let rollout = |env: &mut dyn Env, seed: u64| {
            let mut rng = Rng::new(seed);
            let mut s = vec![0.0; spec.state_dim];
            let mut g = vec![0.0; spec.goal_dim];
            env.reset(&mut rng, &mut s);
            env.sample_goal(&mut rng, &mut g);
            let mut all = s.clone();
            for _ in 0..40 {
                let a: Vec<f32> = (0..spec.action_dim).map(|_| rng.range(-1.0, 1.0)).collect();
                env.step(&a, &g, &mut s).unwrap();
                all.extend_from_slice(&s);
            }
            all
        };
        let a = rollout(env.as_mut(), 5);
        let b = rollout(env.as_mut(), 5);
        assert_eq!(a, b, "{name}: same seed, different trajectory");
        // Reset-to-state round trip: the state read back is the state set, and rolling out from a
        // state reached mid-trajectory reproduces the continuation bitwise.
        let mut rng = Rng::new(9);
        let mut s = vec![0.0; spec.state_dim];
        env.reset(&mut rng, &mut s);
        let goal = vec![0.0; spec.goal_dim];
        let act: Vec<f32> = vec![0.3; spec.action_dim];
        for _ in 0..5 {
            env.step(&act, &goal, &mut s).unwrap();
        }
        let mid = s.clone();
        env.reset_to(&mid).unwrap();
        let mut back = vec![0.0; spec.state_dim];
        env.state(&mut back);
        let err = mid.iter().zip(&back).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        // 1e-2: the Ant's hard joint limits overshoot under load (here by up to 4e-3 rad) and
        // reset_to clamps them in.
        assert!(err < 1e-2, "{name}: reset_to read-back error {err}: {mid:?} vs {back:?}");
        let mut first = vec![0.0; spec.state_dim];
        env.step(&act, &goal, &mut first).unwrap();
        env.reset_to(&mid).unwrap();
        let mut second = vec![0.0; spec.state_dim];
        env.step(&act, &goal, &mut second).unwrap();
        assert_eq!(first, second, "{name}: stepping from a restored state is not reproducible");
    }
}

#[test]
fn bad_actions_are_rejected_with_a_clear_error() {
    for name in ENV_NAMES {
        let mut env = make_env(name, &EnvConfig::default()).unwrap();
        let spec = env.spec().clone();
        let goal = vec![0.0; spec.goal_dim];
        let mut s = vec![0.0; spec.state_dim];
        env.reset(&mut Rng::new(1), &mut s);
        let before = s.clone();
        let err = env.step(&vec![0.0; spec.action_dim + 1], &goal, &mut s).unwrap_err();
        assert!(matches!(err, EnvError::ActionLength { .. }), "{err}");
        assert!(err.to_string().contains("expected"), "{err}");
        let mut nan = vec![0.0; spec.action_dim];
        nan[0] = f32::NAN;
        let err = env.step(&nan, &goal, &mut s).unwrap_err();
        assert!(err.to_string().contains("not finite"), "{err}");
        let mut now = vec![0.0; spec.state_dim];
        env.state(&mut now);
        assert_eq!(before, now, "{name}: a rejected action changed the state");
        let mut bad_state = before.clone();
        bad_state[0] = f32::INFINITY;
        assert!(env.reset_to(&bad_state).is_err());
        assert!(env.reset_to(&before[1..]).is_err());
    }
    assert!(make_env("nav2d-wall", &EnvConfig { epsilon: Some(0.0), ..Default::default() }).is_err());
    let unknown = make_env("nope", &EnvConfig::default()).err().unwrap();
    assert!(unknown.to_string().contains("nav2d-wall"), "{unknown}");
}

#[test]
fn batch_steps_in_parallel_like_single_envs() {
    let n = 8;
    let mut batch = EnvBatch::new(n, 42, || make_env("nav2d-rooms", &EnvConfig::default())).unwrap();
    let mut states = vec![0.0; n * 2];
    let mut goals = vec![0.0; n * 2];
    batch.reset_all(&mut states, &mut goals);
    let mut singles: Vec<Box<dyn Env>> = Vec::new();
    for i in 0..n {
        let mut e = make_env("nav2d-rooms", &EnvConfig::default()).unwrap();
        e.reset_to(&states[2 * i..2 * i + 2]).unwrap();
        singles.push(e);
    }
    let (mut next, mut rew, mut ok) = (vec![0.0; n * 2], vec![0.0; n], vec![0.0; n]);
    let mut rng = Rng::new(0);
    for _ in 0..30 {
        let actions: Vec<f32> = (0..2 * n).map(|_| rng.range(-1.0, 1.0)).collect();
        batch.step_all(&actions, &goals, &mut next, &mut rew, &mut ok).unwrap();
        for i in 0..n {
            let mut s = vec![0.0; 2];
            let r = singles[i].step(&actions[2 * i..2 * i + 2], &goals[2 * i..2 * i + 2], &mut s).unwrap();
            assert_eq!(&next[2 * i..2 * i + 2], &s[..]);
            assert_eq!(rew[i], r.reward);
        }
    }
    assert!(batch.step_all(&[0.0; 3], &goals, &mut next, &mut rew, &mut ok).is_err());
}

#[test]
fn nav2d_geodesic_goes_through_the_gap_and_the_doorways() {
    let wall = Nav2d::new(Layout::Wall, &EnvConfig::default()).unwrap();
    // Across the wall's lower half: up to the gap's lower corners (±0.05, 0.3) and down again.
    let around = 2.0 * (0.45f32.powi(2) + 0.8f32.powi(2)).sqrt() + 0.1;
    assert!((wall.geodesic([-0.5, -0.5], [0.5, -0.5]) - around).abs() < 1e-3);
    let ratio = wall.detour_ratio(&[-0.5, -0.5], &[0.5, -0.5]).unwrap();
    assert!(ratio > arcrl_shared::env::nav2d::BLOCKED_DETOUR, "{ratio}");
    // Same side, or straight through the gap: the straight line.
    assert!((wall.geodesic([-0.8, -0.5], [-0.2, 0.5]) - (0.36f32 + 1.0).sqrt()).abs() < 1e-4);
    assert!((wall.detour_ratio(&[-0.5, 0.5], &[0.5, 0.5]).unwrap() - 1.0).abs() < 1e-4);
    // Rooms: bottom-left to top-right through two doorways, past the corners (0.05, −0.3) of the
    // vertical wall and (0.3, −0.05) of the horizontal one.
    let rooms = Nav2d::new(Layout::Rooms, &EnvConfig::default()).unwrap();
    let via_doors = 2.0 * (0.55f32.powi(2) + 0.2f32.powi(2)).sqrt() + 0.25 * 2f32.sqrt();
    assert!((rooms.geodesic([-0.5, -0.5], [0.5, 0.5]) - via_doors).abs() < 1e-3);
    // The layout scales with the region.
    let big = Nav2d::new(Layout::Wall, &EnvConfig { region: Some(8.0), ..Default::default() }).unwrap();
    assert!((big.geodesic([-2.0, -2.0], [2.0, -2.0]) - 4.0 * around).abs() < 4e-3);
}

#[test]
fn nav2d_blocked_goal_curriculum_draws_goals_behind_the_wall() {
    use arcrl_shared::env::nav2d::BLOCKED_DETOUR;
    let blocked_share = |fraction: Option<f32>| {
        let cfg = EnvConfig { blocked_goal_fraction: fraction, ..Default::default() };
        let mut env = make_env("nav2d-wall", &cfg).unwrap();
        let (mut rng, mut s, mut g) = (Rng::new(5), [0.0; 2], [0.0; 2]);
        let blocked = (0..1000)
            .filter(|_| {
                env.reset(&mut rng, &mut s);
                env.sample_goal(&mut rng, &mut g);
                env.detour_ratio(&s, &g).unwrap() >= BLOCKED_DETOUR
            })
            .count();
        blocked as f32 / 1000.0
    };
    let (uniform, half) = (blocked_share(None), blocked_share(Some(0.5)));
    // Uniform pairs: ~15 % blocked; with 0.5 measured 43 % (from starts near the gap few goals
    // are blocked, and those keep a uniform goal).
    assert!((0.1..0.25).contains(&uniform), "{uniform}");
    assert!(half > uniform + 0.2, "{uniform} → {half}");
    let bad = EnvConfig { blocked_goal_fraction: Some(1.5), ..Default::default() };
    let err = make_env("nav2d-wall", &bad).err().expect("fraction outside [0, 1]").to_string();
    assert!(err.contains("blocked_goal_fraction"), "{err}");
}

#[test]
fn nav2d_curriculum_detour_threshold_selects_goals_further_behind_the_wall() {
    use arcrl_shared::env::nav2d::BLOCKED_DETOUR;
    // Mean detour ratio of the curriculum's goals among pairs that are blocked at all.
    let mean_detour = |detour: Option<f32>| {
        let cfg =
            EnvConfig { blocked_goal_fraction: Some(1.0), blocked_goal_detour: detour, ..Default::default() };
        let mut env = make_env("nav2d-wall", &cfg).unwrap();
        let (mut rng, mut s, mut g) = (Rng::new(9), [0.0; 2], [0.0; 2]);
        let ratios: Vec<f32> = (0..1000)
            .filter_map(|_| {
                env.reset(&mut rng, &mut s);
                env.sample_goal(&mut rng, &mut g);
                env.detour_ratio(&s, &g).filter(|&r| r >= BLOCKED_DETOUR)
            })
            .collect();
        ratios.iter().sum::<f32>() / ratios.len() as f32
    };
    let (default, far) = (mean_detour(None), mean_detour(Some(2.5)));
    assert!(far > default + 0.5, "mean detour {default} → {far}");
    for bad in [0.5, f32::NAN] {
        let cfg = EnvConfig { blocked_goal_detour: Some(bad), ..Default::default() };
        let err = make_env("nav2d-wall", &cfg).err().expect("detour below 1 or NaN").to_string();
        assert!(err.contains("blocked_goal_detour"), "{err}");
    }
}

#[test]
fn the_large_region_task_keeps_the_step_length_and_scales_the_walls() {
    // The shaping task: 8 m square, 0.1 m per full-action step, ε 0.1 m, uniform goals.
    let cfg =
        EnvConfig { region: Some(8.0), step_length: Some(0.1), horizon: Some(150), ..Default::default() };
    let mut env = make_env("nav2d-wall", &cfg).unwrap();
    assert_eq!((env.spec().horizon, env.spec().epsilon), (150, 0.1));
    let big = Nav2d::new(Layout::Wall, &cfg).unwrap();
    assert_eq!(big.half_side(), 4.0);
    // The wall (0.4 m thick) and its gap (y in [1.2, 2.8], 1.6 m wide) scale with the region.
    assert!(
        !big.is_free(0.15, -2.0)
            && !big.is_free(0.0, 3.0)
            && big.is_free(0.0, 2.0)
            && big.is_free(0.25, -2.0)
    );
    env.reset_to(&[-3.0, -3.0]).unwrap();
    let mut s = [0.0; 2];
    let r = env.step(&[1.0, 0.0], &[3.0, 3.0], &mut s).unwrap();
    assert!((s[0] + 2.9).abs() < 1e-6 && (s[1] + 3.0).abs() < 1e-6, "a full step moves 0.1 m: {s:?}");
    assert_eq!((r.reward, r.success), (0.0, false));
    // Inside the ε-box of the goal the sparse reward is ε − ‖s − g‖∞.
    env.reset_to(&[2.95, 3.0]).unwrap();
    let r = env.step(&[0.0, 0.0], &[3.0, 3.0], &mut s).unwrap();
    assert!(r.success && (r.reward - 0.05).abs() < 1e-6, "{r:?}");
    assert_eq!(env.com_dims(), Some([0, 1]));
    for bad in [0.0, -1.0, f32::NAN] {
        let e = make_env("nav2d-wall", &EnvConfig { step_length: Some(bad), ..Default::default() });
        assert!(e.err().expect("a bad step length").to_string().contains("step_length"));
    }
}

#[test]
fn nav2d_walls_meet_the_border_without_a_gap() {
    // Sliding along the border must not pass the end of a wall that meets it (it did: the wall's
    // end face and the border's face lay on one line, and both interiors were open).
    for (layout, start, push) in [
        (Layout::Wall, [-0.5, -0.9], [1.0, -1.0]), // along the bottom edge, under the wall
        (Layout::Wall, [-0.5, 0.9], [1.0, 1.0]),   // along the top edge, over it
        (Layout::Rooms, [-0.9, -0.5], [-1.0, 1.0]), // up the left edge, past the horizontal wall
        (Layout::Rooms, [0.5, -0.9], [-1.0, -1.0]), // along the bottom, past the vertical wall
    ] {
        let mut env = Nav2d::new(layout, &EnvConfig::default()).unwrap();
        env.reset_to(&start).unwrap();
        let mut s = start;
        for _ in 0..100 {
            env.step(&push, &[0.0, 0.0], &mut s).unwrap();
        }
        let crossed =
            if layout == Layout::Wall { s[0] > 0.0 } else { s[0] * start[0] < 0.0 || s[1] * start[1] < 0.0 };
        assert!(!crossed, "{layout:?} from {start:?} pushed {push:?} crossed to {s:?}");
        assert!(!env.is_free(0.0, -1.0) || layout == Layout::Rooms, "the wall's foot on the border is wall");
    }
    let wall = Nav2d::new(Layout::Wall, &EnvConfig::default()).unwrap();
    assert!(wall.geodesic([-0.5, -0.99], [0.5, -0.99]) > 2.5, "no shortcut under the wall");
}

#[test]
fn the_ants_limbs_start_at_its_hips_and_follow_its_pose() {
    let mut env = make_env("ant", &EnvConfig::default()).unwrap();
    let mut s = vec![0.0; 15];
    env.reset(&mut Rng::new(4), &mut s);
    let limbs = env.limbs_at(&s).expect("the ant has legs");
    assert_eq!(limbs.len(), 8);
    let r = |p: &[f32; 2]| ((p[0] - s[0]).powi(2) + (p[1] - s[1]).powi(2)).sqrt();
    for (k, [a, b]) in limbs.iter().enumerate() {
        let (ra, rb) = (r(a), r(b));
        // Thighs start at the hips, 0.28 m from the torso's centre (a little less seen from
        // above when the start tilts it); every limb reaches farther out than it starts.
        if k % 2 == 0 {
            assert!((ra - 0.2 * 2f32.sqrt()).abs() < 0.03, "thigh {k} starts {ra} m out");
        }
        assert!(rb > ra + 0.1, "limb {k}: {a:?} → {b:?}");
    }
    // Moved 1 m along x, the body moves with it.
    s[0] += 1.0;
    let moved = env.limbs_at(&s).unwrap();
    assert!((moved[0][0][0] - limbs[0][0][0] - 1.0).abs() < 1e-3);
    assert!(make_env("wheeled", &EnvConfig::default()).unwrap().limbs_at(&[0.0; 6]).is_none());
}

#[test]
fn the_ants_goal_square_follows_the_region() {
    let far = |region: Option<f32>| {
        let mut env = make_env("ant", &EnvConfig { region, ..Default::default() }).unwrap();
        let (mut rng, mut g) = (Rng::new(5), vec![0.0; 15]);
        (0..200)
            .map(|_| {
                env.sample_goal(&mut rng, &mut g);
                g[0].abs().max(g[1].abs())
            })
            .fold(0.0f32, f32::max)
    };
    let (default, large) = (far(None), far(Some(10.0)));
    assert!(default <= 1.0 && default > 0.9, "{default}");
    assert!(large <= 5.0 && large > 4.5, "{large}");
    assert!(make_env("ant", &EnvConfig { region: Some(-1.0), ..Default::default() }).is_err());
}
