"""The environments behind gymnasium: the checker, seeding, the batched vector env against single
environments, hindsight rewards, and bad input raising exceptions that name the problem."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import arcrl

IDS = [e.id for e in arcrl.ENVIRONMENTS]
# Short episodes keep the tests quick; every check below holds at any horizon.
SHORT = ["env_config.horizon=6"]


@pytest.mark.parametrize("env_id", IDS)
def test_every_environment_passes_gymnasiums_checker(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        # Unbounded state spaces and the pendulum's ±2 torque box are what they are.
        warnings.filterwarnings("ignore", message=".*infinity.*")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        check_env(env.unwrapped)
    spec = env.unwrapped.arcrl_spec
    if arcrl.envs.goal_observation_default(spec):
        assert set(env.observation_space.spaces) == {"observation", "desired_goal", "achieved_goal"}
    else:
        assert env.observation_space.shape == (spec["state_dim"],)


def test_the_ids_cover_every_environment_and_downstream_task():
    presets = {e.preset for e in arcrl.ENVIRONMENTS}
    for base in ["nav2d-wall", "nav2d-rooms", "wheeled", "wheeled-rooms", "ant", "pusher", "pendulum"]:
        assert base in presets
    tasks = {gym.make(i).unwrapped.arcrl_spec["task"] for i in IDS}
    assert {"reach-avoid", "waypoints", "room-sequence"} <= tasks


def rollout(env, seed, steps, actions_seed=1):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    out = [obs]
    for _ in range(steps):
        a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, trunc))
        if trunc:
            obs, _ = env.reset()
            out.append(obs)
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return all(same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


@pytest.mark.parametrize("env_id", ["arcrl/Nav2dWall-v0", "arcrl/AntGoal-v0", "arcrl/Pendulum-v0"])
def test_reset_with_a_seed_reproduces_the_episodes_and_other_seeds_differ(env_id):
    env = gym.make(env_id, overrides=SHORT)
    first, again, other = rollout(env, 7, 14), rollout(env, 7, 14), rollout(env, 8, 14)
    assert all(same(a, b) for a, b in zip(first, again))
    assert not same(first[0], other[0])


def test_the_vector_env_replays_single_environments_seeded_seed_plus_i():
    n, steps = 5, 9  # two episodes of 6 steps: the automatic reset happens in between
    venv = arcrl.vector_env("arcrl/Wheeled-v0", n, seed=40, overrides=SHORT)
    singles = [gym.make("arcrl/Wheeled-v0", overrides=SHORT) for _ in range(n)]
    obs, _ = venv.reset()
    single_obs = [e.reset(seed=40 + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(3)
    for t in range(steps):
        for k in obs:
            assert np.array_equal(obs[k], np.stack([o[k] for o in single_obs])), (t, k)
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, rewards, term, trunc, infos = venv.step(actions)
        results = [e.step(actions[i]) for i, e in enumerate(singles)]
        assert np.array_equal(rewards, [r[1] for r in results])
        assert np.array_equal(trunc, [r[3] for r in results]) and not term.any()
        assert np.array_equal(infos["is_success"], [r[4]["is_success"] for r in results])
        single_obs = [r[0] for r in results]
        if trunc.all():
            # Same-step autoreset: the last observation is in the infos, the next episode's first
            # in the observation.
            assert infos["_final_obs"].all()
            for k in obs:
                assert np.array_equal(infos["final_obs"][k], np.stack([o[k] for o in single_obs]))
            single_obs = [e.reset()[0] for e in singles]
        else:
            assert "final_obs" not in infos
    assert t + 1 == steps


def test_gymnasium_make_vec_uses_the_batched_env():
    envs = gym.make_vec("arcrl/Nav2dWall-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, arcrl.ArcrlVectorEnv)
    obs, _ = envs.reset(seed=0)
    assert obs["observation"].shape == (3, 2)
    obs, r, term, trunc, info = envs.step(envs.action_space.sample())
    assert r.shape == (3,) and obs["desired_goal"].shape == (3, 2)


def test_vector_outputs_are_fresh_float32_arrays_of_the_batch():
    venv = arcrl.vector_env("AntGoal-v0", 4, seed=0)
    obs, _ = venv.reset()
    a = np.zeros((4, 8), np.float32)
    o1 = venv.step(a)[0]["observation"]
    o2 = venv.step(a)[0]["observation"]
    for o in (o1, o2):
        assert o.dtype == np.float32 and o.shape == (4, 15) and o.flags.c_contiguous and o.flags.owndata
    assert not np.shares_memory(o1, o2)
    assert venv.observation_space.contains({k: v for k, v in venv.step(a)[0].items()})


def test_threads_are_used_only_where_they_pay():
    ant = arcrl.vector_env("AntGoal-v0", 64, seed=0)
    point = arcrl.vector_env("Nav2dWall-v0", 4, seed=0)
    single_thread = arcrl.vector_env("AntGoal-v0", 64, seed=0, threads=1)
    for v in (ant, point, single_thread):
        v.reset()
        for _ in range(4):
            v.step(v.action_space.sample())
    assert point.parallel is False and single_thread.parallel is False
    import os

    assert ant.parallel is (os.cpu_count() > 1)
    # Threads or not, the same episodes.
    a = np.random.default_rng(0).uniform(-1, 1, (64, 8)).astype(np.float32)
    ant.reset(seed=5), single_thread.reset(seed=5)
    assert same(ant.step(a)[0], single_thread.step(a)[0])


def test_compute_reward_is_the_step_reward_and_relabels():
    env = gym.make("arcrl/Nav2dWall-v0").unwrapped
    obs, _ = env.reset(seed=1)
    eps = env.arcrl_spec["epsilon"]
    for _ in range(10):
        obs, r, *_ = env.step(env.action_space.sample())
        assert np.isclose(env.compute_reward(obs["achieved_goal"], obs["desired_goal"], {}), r)
    # Relabelled with the state reached: reward ε, success.
    assert np.isclose(env.compute_reward(obs["achieved_goal"], obs["achieved_goal"], {}), eps)
    batch = np.stack([obs["achieved_goal"]] * 3)
    far = batch + 1.0
    assert np.allclose(env.compute_reward(batch, far, [{}] * 3), 0.0)
    assert env.goal_success(batch, batch).all() and not env.goal_success(batch, far).any()


def test_reach_avoid_has_a_box_observation_and_its_fixed_goal():
    env = gym.make("arcrl/AntReachAvoid-v0").unwrapped
    obs, _ = env.reset(seed=0)
    assert obs.shape == (15,)
    np.testing.assert_allclose(env.goal[:2], [1.5, 1.5])
    assert np.array_equal(env.reset(seed=3)[0][:2], [-1.5, -1.5])


def test_reach_avoid_says_when_the_body_is_in_the_disc():
    env = gym.make("arcrl/WheeledReachAvoid-v0").unwrapped
    assert env.arcrl_spec["has_forbidden"]
    env.reset(seed=2)  # a heading that drives straight across the disc
    radius = 0.6  # the disc of radius 1 in task units, × 0.6 in the car's 3 m square
    seen = set()
    for _ in range(100):
        obs, r, *_, info = env.step(np.array([1.0, 1.0], np.float32))
        inside = bool(np.hypot(obs[0], obs[1]) < radius)
        assert info["in_forbidden"] == inside
        seen.add(inside)
    assert seen == {True, False}
    nav = gym.make("arcrl/Nav2dWall-v0").unwrapped
    nav.reset(seed=0)
    assert "in_forbidden" not in nav.step(np.zeros(2, np.float32))[4]


def test_overrides_and_presets_by_name():
    env = arcrl.ArcrlEnv("nav2d-rooms", overrides=["env_config.horizon=3"])
    assert env.horizon == 3
    env.reset(seed=0)
    assert [env.step(np.zeros(2, np.float32))[3] for _ in range(3)] == [False, False, True]
    assert "ant-5m" in arcrl.preset_names()


def test_float64_actions_are_converted():
    env = gym.make("arcrl/Nav2dWall-v0").unwrapped
    env.reset(seed=0)
    env.step(np.array([0.5, -0.5]))  # float64
    env.step([0.5, -0.5])  # a list


@pytest.mark.parametrize(
    "action, error, words",
    [
        (np.zeros(3, np.float32), ValueError, "shape (3,)"),
        (np.zeros((1, 2), np.float32), ValueError, "shape (1, 2)"),
        (np.array([1, 0]), TypeError, "dtype int64"),
        (np.array(["a", "b"]), TypeError, "dtype <U1"),
        (np.array([np.nan, 0], np.float32), ValueError, "= NaN is not finite"),
        (np.array([0, np.inf], np.float32), ValueError, "= inf is not finite"),
    ],
)
def test_bad_actions_raise_naming_the_problem(action, error, words):
    env = gym.make("arcrl/Nav2dWall-v0").unwrapped
    obs, _ = env.reset(seed=0)
    with pytest.raises(error) as e:
        env.step(action)
    assert words in str(e.value), str(e.value)
    # Nothing moved: the episode goes on from where it was.
    assert env.step(np.zeros(2, np.float32))[0]["observation"] is not None


def test_strict_actions_refuse_what_is_outside_the_box():
    env = gym.make("arcrl/AntGoal-v0", strict_actions=True).unwrapped
    env.reset(seed=0)
    a = np.zeros(8, np.float32)
    a[3] = 1.5
    with pytest.raises(ValueError, match=r"action\[0, 3\] = 1.5 is outside the action space \[-1, 1\]"):
        env.step(a)
    clipping = gym.make("arcrl/AntGoal-v0").unwrapped
    clipping.reset(seed=0)
    clipping.step(a)  # clipped, as arcrl's learners rely on
    venv = arcrl.vector_env("Nav2dWall-v0", 3, seed=0, strict_actions=True)
    venv.reset()
    bad = np.zeros((3, 2), np.float32)
    bad[2, 1] = -2
    with pytest.raises(ValueError, match=r"action\[2, 1\] = -2"):
        venv.step(bad)


def test_misuse_raises_naming_the_problem():
    env = gym.make("arcrl/Nav2dWall-v0", overrides=["env_config.horizon=2"]).unwrapped
    with pytest.raises(RuntimeError, match="never reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    env.step(np.zeros(2, np.float32))
    with pytest.raises(RuntimeError, match="ended at its horizon of 2 steps; call reset"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(gym.error.Error, match="greater or equal to zero"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match=r"seed 18446744073709551616 is not an integer in \[0, 2\*\*64\)"):
        env.reset(seed=2**64)
    with pytest.raises(ValueError, match="neither a preset"):
        arcrl.ArcrlEnv("no-such-env")
    with pytest.raises(ValueError, match="epsilon"):
        arcrl.ArcrlEnv("nav2d-wall", overrides=["env_config.epsilon=-1"])
    with pytest.raises(ValueError, match="no_such_key"):
        arcrl.ArcrlEnv("nav2d-wall", overrides=["env_config.no_such_key=1"])
    with pytest.raises(ValueError, match="num_envs"):
        arcrl.vector_env("Nav2dWall-v0", 0)
    venv = arcrl.vector_env("Nav2dWall-v0", 2, seed=0)
    venv.reset()
    with pytest.raises(ValueError, match=r"actions of shape \(3, 2\), expected \(2, 2\)"):
        venv.step(np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match="3 seeds for 2 environments"):
        venv.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match=r"achieved_goal: shape \(3,\), expected"):
        env.compute_reward(np.zeros(3, np.float32), np.zeros(2, np.float32), {})
    with pytest.raises(ValueError, match="has no goals"):
        arcrl.ArcrlEnv("pendulum").compute_reward(np.zeros(3, np.float32), np.zeros(3, np.float32))
